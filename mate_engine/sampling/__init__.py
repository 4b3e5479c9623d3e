"""mate_engine.sampling."""
