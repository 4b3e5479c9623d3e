"""The embedded broker's messages appear whole: a worker polling the queue folder while the gateway writes a job never
reads a half-written message (kombu's own filesystem transport lets it, and the worker dies of it)."""

from __future__ import annotations

import json
from pathlib import Path
from queue import Empty
from typing import Any

import pytest
from kombu import Connection
from kombu.transport import filesystem

from service.worker import atomic_filesystem
from service.worker.celery_config import ATOMIC_FILESYSTEM


def channel_on(folder: Path, transport: Any) -> Any:
    options = {
        "data_folder_in": str(folder / "queue"),
        "data_folder_out": str(folder / "queue"),
        "processed_folder": str(folder / "processed"),
    }
    for name in ("queue", "processed"):
        (folder / name).mkdir(parents=True, exist_ok=True)
    return Connection("filesystem://", transport=transport, transport_options=options).channel()


def read_now(channel: Any, queue: str) -> Any:
    try:
        return channel._get(queue)
    except Empty:
        return None


def test_a_message_being_written_is_not_read(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    channel = channel_on(tmp_path, ATOMIC_FILESYSTEM)
    seen: list[Any] = []
    rename = atomic_filesystem.os.replace

    def read_then_rename(src: str, dst: str) -> None:  # a worker polls just before the message is in place
        seen.append(read_now(channel, "extractions"))
        rename(src, dst)

    monkeypatch.setattr(atomic_filesystem.os, "replace", read_then_rename)
    channel._put("extractions", {"body": "job 1"})
    assert seen == [None]
    assert read_now(channel, "extractions") == {"body": "job 1"}
    assert read_now(channel, "extractions") is None
    assert not list((tmp_path / "queue").iterdir())  # no partial file left behind


def test_kombus_own_transport_hands_a_half_written_message_to_a_reader(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Why the transport above exists: kombu creates the file, then writes it, and its reader does not wait."""
    channel = channel_on(tmp_path, filesystem.Transport)
    errors: list[Exception] = []
    lock = filesystem.lock

    def read_then_lock(f: Any, flags: int) -> None:  # the file exists, empty, before it is locked and written
        try:
            read_now(channel, "extractions")
        except json.JSONDecodeError as exc:
            errors.append(exc)
        lock(f, flags)

    monkeypatch.setattr(filesystem, "lock", read_then_lock)
    channel._put("extractions", {"body": "job 1"})
    assert len(errors) == 1  # the reader took the empty file: that message is gone
    assert read_now(channel, "extractions") is None


def test_the_embedded_deployment_uses_it(tmp_path: Path) -> None:
    from service.settings import Settings
    from service.worker.celery_config import celery_config

    settings = Settings(artifact_dir=tmp_path, broker_url=None)  # no broker URL: embedded
    assert settings.embedded
    conf = celery_config(settings)
    assert conf["broker_url"] == "filesystem://" and conf["broker_transport"] == ATOMIC_FILESYSTEM
