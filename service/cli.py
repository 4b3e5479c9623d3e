"""The `mate` entry point: the engine's subcommands plus the service's processes.

The service commands import their stacks inside the command, so `mate extract` never loads FastAPI or Celery and
`mate api` never loads torch.

  mate serve     gateway + an embedded worker on one machine (no Redis needed: the default)
  mate api       the gateway alone (scaled out: many replicas behind a load balancer)
  mate worker    extraction workers (queue `extractions`; one per GPU host, or more)
  mate trainer   training workers (queue `training`)
"""

from __future__ import annotations

import contextlib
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


def _die_with_parent() -> None:
    """In the worker child, before exec: ask Linux to SIGTERM it when `mate serve` dies, even by SIGKILL."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass  # not Linux: stop() still ends it on every ordinary exit


class EmbeddedWorker:
    """`mate worker` as a child of `mate serve`, in a process group of its own (so stopping it stops its pool
    processes too), restarted if it dies while the gateway runs."""

    def __init__(self, concurrency: int | None) -> None:
        self.argv = [sys.executable, "-m", "service.cli", "worker", "--loglevel", "WARNING"]
        if concurrency:
            self.argv += ["--concurrency", str(concurrency)]
        self.process: subprocess.Popen[bytes] | None = None
        self._lock = threading.Lock()  # a restart and a stop never interleave
        self._stopping = False
        self._watcher = threading.Thread(target=self._watch, name="mate-embedded-worker", daemon=True)

    def _spawn(self) -> subprocess.Popen[bytes]:
        return subprocess.Popen(self.argv, start_new_session=True, preexec_fn=_die_with_parent)

    def start(self) -> None:
        with self._lock:
            self.process = self._spawn()
        self._watcher.start()

    def _watch(self) -> None:
        while True:
            process = self.process
            assert process is not None
            code = process.wait()
            time.sleep(1.0)
            with self._lock:
                if self._stopping:
                    return
                click.echo(f"mate serve: the worker exited with {code}; restarting it", err=True)
                self.process = self._spawn()

    def stop(self, grace_s: float = 10.0) -> None:
        with self._lock:
            self._stopping = True
            process = self.process
        if process is None:
            return
        # Celery's warm shutdown: a running job is requeued (late ack) and its pool processes end with it. The
        # whole group, even if the main process is gone already: a pool process must not outlive `mate serve`.
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            process.wait(timeout=grace_s)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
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
