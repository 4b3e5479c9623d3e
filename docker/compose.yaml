# MatE scaled out on one Docker host: Redis (append-only file on), the gateway, extraction workers, a trainer.
#   docker compose -f docker/compose.yaml up --build
#   docker compose -f docker/compose.yaml up --scale worker=4          # more extraction workers
#   docker compose -f docker/compose.yaml -f docker/compose.gpu.yaml up  # workers on NVIDIA GPUs
# Workers on other hosts join by pointing MATE_BROKER_URL at this Redis and mounting the same artefact volume
# (docs/SERVICE.md, "Scaling out").

x-service-env: &service-env
  MATE_BROKER_URL: redis://redis:6379/0
  MATE_ARTIFACT_DIR: /data/artifacts
  MATE_API_KEYS: ${MATE_API_KEYS:-}
  MATE_CORS_ORIGINS: ${MATE_CORS_ORIGINS:-}
  MATE_CHECKPOINT: ${MATE_CHECKPOINT:-}
  MATE_DEPTH_MODEL: ${MATE_DEPTH_MODEL:-}
  MATE_RETENTION_S: ${MATE_RETENTION_S:-86400}
  MATE_QUEUE_LIMIT: ${MATE_QUEUE_LIMIT:-100}

x-worker-build: &worker-build
  context: ..
  dockerfile: docker/Dockerfile.worker
  args:
    TORCH_VARIANT: ${TORCH_VARIANT:-cpu}

services:
  redis:
    image: redis:7-alpine
    command: ["redis-server", "--appendonly", "yes", "--appendfsync", "everysec"]
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped

  api:
    build:
      context: ..
      dockerfile: docker/Dockerfile.api
    image: mate-api:latest
    command: ["mate", "api", "--host", "0.0.0.0", "--port", "8000"]
    environment: *service-env
    ports:
      - "${MATE_PORT:-8000}:8000"
    volumes:
      - artifacts:/data/artifacts
    depends_on:
      redis:
        condition: service_healthy
    restart: unless-stopped

  worker:
    build: *worker-build
    image: mate-worker:latest
    command: ["mate", "worker", "--concurrency", "1"]
    environment:
      <<: *service-env
      MATE_DEVICE: ${MATE_DEVICE:-auto}
    volumes:
      - artifacts:/data/artifacts
      - models:/models:ro
    depends_on:
      redis:
        condition: service_healthy
    deploy:
      replicas: ${MATE_WORKERS:-1}
    # Long enough for a running extraction to finish on `docker compose stop` (else it is redelivered).
    stop_grace_period: 2m
    restart: unless-stopped

  trainer:
    build: *worker-build
    image: mate-worker:latest
    command: ["mate", "trainer", "--concurrency", "1"]
    environment:
      <<: *service-env
      MATE_DEVICE: ${MATE_DEVICE:-auto}
      MATE_TRAINING_DATA_DIR: /data/training
    volumes:
      - models:/models
      - training-data:/data/training:ro
    depends_on:
      redis:
        condition: service_healthy
    stop_grace_period: 2m
    restart: unless-stopped

volumes:
  redis-data: {}
  artifacts: {}
  models: {}
  training-data: {}
