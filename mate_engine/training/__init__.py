"""mate_engine.training."""
