"""mate_engine.geometry."""
