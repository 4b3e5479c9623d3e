"""Checkpoints: safetensors weights + config.json + model card, versioned and hashed (issue 4)."""
