# Overlay: run the extraction workers and the trainer on NVIDIA GPUs (needs the NVIDIA Container Toolkit).
#   TORCH_VARIANT=cu128 docker compose -f docker/compose.yaml -f docker/compose.gpu.yaml up --build
services:
  worker:
    environment:
      MATE_DEVICE: cuda
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]
  trainer:
    environment:
      MATE_DEVICE: cuda
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: all
              capabilities: [gpu]
