"""mate_engine.synth."""
