"""mate_engine.evaluation."""
