"""The MatE service: gateway (FastAPI), workers (Celery), job store (Redis), web client."""
