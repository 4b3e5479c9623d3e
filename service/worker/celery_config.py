"""The Celery configuration, built from settings with what long GPU jobs need (docs/DESIGN.md section 6).

- acks_late + reject_on_worker_lost: a job whose worker dies goes back to the queue instead of vanishing;
  the redelivery counter in the job record (Jobs.begin) stops a poisonous job from looping forever.
- prefetch multiplier 1: a worker holds only the job it runs, so a long job never strands others behind it.
- hard time limit below the broker's visibility timeout: Redis never hands a still-running job to a second worker.
- prefork pool: time limits and revoke work there, and the model loads in each child on its first job.
- no result backend: results are files on the artefact volume; the job record lives in the job store.

Scaled out, the broker is Redis (MATE_BROKER_URL). Embedded (`mate serve`), it is kombu's filesystem transport
under the artefact folder, with messages renamed into place whole (`service.worker.atomic_filesystem`): the same
tasks, the same worker command, no server.

Light: the gateway imports it to send tasks by name (service.worker.celery_app is the workers' app).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from celery import Celery

from service.settings import EXTRACT_QUEUE, TRAINING_QUEUE, Settings

ATOMIC_FILESYSTEM = "service.worker.atomic_filesystem:Transport"
EXTRACT_TASK = "mate.extract"
TRAIN_TASK = "mate.train"


def broker_folders(settings: Settings) -> dict[str, Path]:
    """The filesystem transport's folders (embedded mode): messages in/out, and the control (broadcast) folder."""
    root = settings.state_dir / "broker"
    return {"queue": root / "queue", "control": root / "control", "processed": root / "processed"}


def celery_config(settings: Settings) -> dict[str, Any]:
    transport: str | None = None  # the broker URL's scheme decides
    if settings.embedded:
        folders = broker_folders(settings)
        broker = "filesystem://"
        transport = ATOMIC_FILESYSTEM
        transport_options: dict[str, Any] = {
            "data_folder_in": str(folders["queue"]),
            "data_folder_out": str(folders["queue"]),
            "control_folder": str(folders["control"]),
            "processed_folder": str(folders["processed"]),
            "polling_interval": 0.1,
        }
    else:
        broker = str(settings.broker_url)
        transport_options = {
            "visibility_timeout": settings.visibility_timeout_s,
            # kombu looks for the unacked messages of dead workers only every interval x throttle seconds (10 x 10
            # by default), so a job whose worker died came back up to 100 s after its visibility timeout; scan on
            # every tick instead (one ZRANGE on a small sorted set).
            "unacked_restore_interval": max(1, min(10, settings.visibility_timeout_s // 4)),
            "unacked_restore_throttle": 1,
        }
    return {
        "broker_url": broker,
        "broker_transport": transport,
        "broker_transport_options": transport_options,
        "broker_connection_retry_on_startup": True,
        "result_backend": None,
        "task_ignore_result": True,
        "task_serializer": "json",
        "accept_content": ["json"],
        "task_acks_late": True,
        "task_reject_on_worker_lost": True,
        "worker_prefetch_multiplier": 1,
        "task_time_limit": settings.job_time_limit_s,
        "task_soft_time_limit": settings.soft_time_limit_s,
        "worker_pool": "prefork",
        "worker_concurrency": settings.concurrency,
        "task_default_queue": EXTRACT_QUEUE,
        "task_routes": {EXTRACT_TASK: {"queue": EXTRACT_QUEUE}, TRAIN_TASK: {"queue": TRAINING_QUEUE}},
        "worker_hijack_root_logger": False,
        "worker_send_task_events": False,
        "task_send_sent_event": False,
    }


def make_celery(settings: Settings, with_tasks: bool = True) -> Celery:
    """A Celery app for these settings. The gateway makes one without tasks (it only sends them by name)."""
    if settings.embedded:  # the filesystem transport needs its folders before the first message
        for folder in broker_folders(settings).values():
            folder.mkdir(parents=True, exist_ok=True)
    app = Celery("mate", include=["service.worker.tasks"] if with_tasks else [])
    app.conf.update(celery_config(settings))
    return app
