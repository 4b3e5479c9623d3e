"""The `mate` entry point: the engine's subcommands plus the service's processes.

The service commands import their stacks inside the command, so `mate extract` never loads FastAPI or Celery and
`mate api` never loads torch.

  mate serve     gateway + an embedded worker on one machine (no Redis needed: the default)
  mate api       the gateway alone (scaled out: many replicas behind a load balancer)
  mate worker    extraction workers (queue `extractions`; one per GPU host, or more)
  mate trainer   training workers (queue `training`)
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import click

from mate_engine.cli import engine

main = click.Group(
    name="mate",
    help=engine.help,
    commands=dict(engine.commands),
    context_settings={"help_option_names": ["-h", "--help"]},
)
main = click.version_option(package_name="mate")(main)

_host = click.option("--host", default="127.0.0.1", show_default=True, help="Address to listen on.")
_port = click.option("--port", default=8000, show_default=True, type=click.IntRange(1, 65535), help="TCP port.")
_concurrency = click.option(
    "--concurrency",
    type=click.IntRange(1, 256),
    default=None,
    help="Worker processes (default MATE_CONCURRENCY, 1). One per GPU is the usual choice.",
)
_loglevel = click.option(
    "--loglevel", default="INFO", show_default=True, type=click.Choice(["DEBUG", "INFO", "WARNING", "ERROR"])
)


def _run_celery_worker(queue: str, concurrency: int | None, loglevel: str) -> None:
    from service.settings import get_settings
    from service.worker.celery_app import app

    settings = get_settings()
    n = concurrency or settings.concurrency
    app.worker_main(
        [
            "worker",
            "--pool=prefork",
            f"--concurrency={n}",
            f"--queues={queue}",
            f"--hostname={queue}-{os.getpid()}@%h",
            "--without-gossip",
            "--without-mingle",
            f"--loglevel={loglevel}",
        ]
    )


@main.command("worker")
@_concurrency
@_loglevel
def worker_command(concurrency: int | None, loglevel: str) -> None:
    """Run extraction workers (Celery, queue `extractions`) against MATE_BROKER_URL."""
    from service.settings import EXTRACT_QUEUE

    _run_celery_worker(EXTRACT_QUEUE, concurrency, loglevel)


@main.command("trainer")
@_concurrency
@_loglevel
def trainer_command(concurrency: int | None, loglevel: str) -> None:
    """Run training workers (Celery, queue `training`): each task is one `mate train` run."""
    from service.settings import TRAINING_QUEUE

    _run_celery_worker(TRAINING_QUEUE, concurrency, loglevel)


@main.command("api")
@_host
@_port
@click.option("--workers", type=click.IntRange(1, 64), default=1, show_default=True, help="Gateway processes.")
def api_command(host: str, port: int, workers: int) -> None:
    """Run the HTTP gateway alone (no worker): the jobs go to MATE_BROKER_URL."""
    import uvicorn

    uvicorn.run("service.api.app:create_app", factory=True, host=host, port=port, workers=workers, log_level="info")


class EmbeddedWorker:
    """`mate worker` as a child process of `mate serve`, restarted if it dies while the gateway runs."""

    def __init__(self, concurrency: int | None) -> None:
        self.argv = [sys.executable, "-m", "service.cli", "worker", "--loglevel", "WARNING"]
        if concurrency:
            self.argv += ["--concurrency", str(concurrency)]
        self.process: subprocess.Popen[bytes] | None = None
        self._stopping = threading.Event()
        self._watcher = threading.Thread(target=self._watch, name="mate-embedded-worker", daemon=True)

    def start(self) -> None:
        self.process = subprocess.Popen(self.argv)
        self._watcher.start()

    def _watch(self) -> None:
        while not self._stopping.is_set():
            assert self.process is not None
            code = self.process.wait()
            if self._stopping.is_set():
                return
            click.echo(f"mate serve: the worker exited with {code}; restarting it", err=True)
            time.sleep(1.0)
            if not self._stopping.is_set():
                self.process = subprocess.Popen(self.argv)

    def stop(self, grace_s: float = 10.0) -> None:
        self._stopping.set()
        process = self.process
        if process is None or process.poll() is not None:
            return
        process.send_signal(signal.SIGTERM)  # Celery's warm shutdown: the running job is requeued (late ack)
        try:
            process.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


@main.command("serve")
@_host
@_port
@_concurrency
def serve_command(host: str, port: int, concurrency: int | None) -> None:
    """Gateway + an embedded worker on this machine. With no MATE_BROKER_URL (the default) there is no Redis: the
    jobs go through a folder queue and a SQLite file under MATE_ARTIFACT_DIR."""
    import uvicorn

    from service.api.app import create_app
    from service.settings import get_settings

    settings = get_settings()
    mode = "embedded (no Redis)" if settings.embedded else f"broker {settings.broker_url}"
    click.echo(f"mate serve: http://{host}:{port}  {mode}, artefacts in {settings.artifact_dir}", err=True)
    app = create_app(settings)
    worker = EmbeddedWorker(concurrency)
    worker.start()
    try:
        uvicorn.run(app, host=host, port=port, log_level="info")
    finally:
        worker.stop()


if __name__ == "__main__":
    main()
