"""ExtractionPipeline: image + region -> rectified -> latents -> sampled -> MaterialMaps (issue 4)."""
