"""Celery workers: the only part of the service that runs the engine."""
