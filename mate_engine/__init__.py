"""MatE engine: photo + region -> tileable PBR material maps (albedo, normal, roughness, height).

Pure PyTorch / NumPy / OpenCV. Never imports the service stack (fastapi, celery, redis, pydantic-settings).
"""

__version__ = "0.1.0"
