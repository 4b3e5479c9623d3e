"""kombu's filesystem transport with messages that appear whole: the broker of the embedded deployment (`mate serve`).

kombu's own writer creates the message file in the queue folder and only then writes to it; its reader takes any
file there whose name ends in `.<queue>.msg`, without the writer's lock. A worker polling between the two reads an
empty message, dies of the JSONDecodeError (Celery calls it unrecoverable), and the job it held is never run: it
stayed `queued` in a web test. Here each message is written under a name the reader skips and then renamed to its
real name, which within one folder is atomic, so the reader sees a message whole or not at all.

Light: imported by the gateway (which sends) and the workers (which read) through `celery_config`'s
`broker_transport`.
"""

from __future__ import annotations

import contextlib
import os
import uuid
from time import monotonic
from typing import Any

from kombu.exceptions import ChannelError
from kombu.transport import filesystem
from kombu.utils.encoding import str_to_bytes
from kombu.utils.json import dumps

PARTIAL_SUFFIX = ".part"  # a name ending so does not end in `.<queue>.msg`: the reader passes it by


class Channel(filesystem.Channel):
    def _put(self, queue: str, payload: Any, **kwargs: Any) -> None:  # type: ignore[override]  # kombu's bases differ
        """Write `payload` for `queue` under a partial name, then rename it to the name the reader looks for."""
        name = f"{round(monotonic() * 1000)}_{uuid.uuid4()}.{queue}.msg"  # kombu's order: oldest first
        final = os.path.join(self.data_folder_out, name)
        partial = final + PARTIAL_SUFFIX
        try:
            with open(partial, "wb") as out:
                out.write(str_to_bytes(dumps(payload)))
            os.replace(partial, final)
        except OSError as exc:
            with contextlib.suppress(OSError):
                os.remove(partial)
            raise ChannelError(f"Cannot add file {final!r} to directory") from exc


class Transport(filesystem.Transport):
    Channel = Channel
