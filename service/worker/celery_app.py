"""The workers' Celery app (`celery -A service.worker.celery_app:app worker`, `mate worker`, `mate trainer`) and
their heartbeat, which /readyz reads from the job store. Configuration: service.worker.celery_config.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from typing import Any

from celery.signals import worker_init, worker_ready, worker_shutdown

from service.settings import EXTRACT_QUEUE, Settings, get_settings
from service.worker.celery_config import EXTRACT_TASK, TRAIN_TASK, make_celery

log = logging.getLogger(__name__)

__all__ = ["EXTRACT_TASK", "TRAIN_TASK", "app"]

# `celery -A service.worker.celery_app:app worker` and `mate worker` use this one.
app = make_celery(get_settings())


@worker_init.connect
def _preload_engine_code(**_: Any) -> None:
    """Import the engine's code (torch, diffusers) once in the parent, so each forked child starts its first job
    without a many-second import. Code only: the model is loaded by each child on its first job (engine.py)."""
    if get_settings().preload_engine:
        started = time.perf_counter()
        from service.worker import engine

        engine.preload()
        log.info("engine code imported in %.1f s", time.perf_counter() - started)


# ---------------------------------------------------------------------------------------------------------------
# Heartbeat: the worker's main process writes "alive, consuming these queues" to the job store every few seconds.


class Heartbeat:
    def __init__(self, settings: Settings, name: str, queues: list[str]) -> None:
        self.settings = settings
        self.name = name
        self.queues = queues
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mate-heartbeat", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        from service.jobs import open_store

        store = open_store(self.settings)
        while not self._stop.is_set():
            try:
                store.heartbeat(self.name, self.queues, time.time())
            except Exception:  # a store hiccup must not kill the worker; readiness shows it
                log.warning("heartbeat failed", exc_info=True)
            self._stop.wait(self.settings.heartbeat_interval_s)
        try:
            store.forget_worker(self.name)
        except Exception:
            log.warning("could not remove the heartbeat", exc_info=True)
        store.close()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


_heartbeat: Heartbeat | None = None


def worker_name(sender: Any) -> str:
    return str(getattr(sender, "hostname", None) or f"{socket.gethostname()}:{os.getpid()}")


@worker_ready.connect
def _start_heartbeat(sender: Any = None, **_: Any) -> None:
    global _heartbeat
    try:
        queues = sorted(q.name for q in sender.task_consumer.queues)
    except AttributeError:
        queues = [EXTRACT_QUEUE]
    _heartbeat = Heartbeat(get_settings(), worker_name(sender), queues)
    _heartbeat.start()


@worker_shutdown.connect
def _stop_heartbeat(**_: Any) -> None:
    if _heartbeat is not None:
        _heartbeat.stop()
