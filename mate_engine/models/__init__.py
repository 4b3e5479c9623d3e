"""mate_engine.models."""
