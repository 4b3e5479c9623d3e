"""Errors that carry a user's mistake back to them: the CLI exits 2 with the message, the service answers 422."""

from __future__ import annotations

import re
from collections.abc import Callable

_REFERENCE = re.compile(r"`([A-Za-z_][A-Za-z0-9_]*)`")


class InputError(ValueError):
    """Bad user input, described in one line that says what is wrong and how to mend it.

    `field` names the offending input by its contract name (for example "mask", "quad", "steps"; the options are
    those of mate_engine.options) so each front end can point at it in its own words. The message never names a
    CLI flag or an HTTP field: where it speaks of another input it writes its contract name in backticks
    (`quad`), and `worded` lets the CLI turn that into `--quad` and the API into `quad` or `options.rectify`.
    """

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.field = field

    def worded(self, name: Callable[[str], str] = str) -> str:
        """The message with every `input` reference replaced by `name(input)`; the default: the bare name."""
        return _REFERENCE.sub(lambda m: name(m.group(1)), self.message)

    def __str__(self) -> str:
        message = self.worded()
        return f"{self.field}: {message}" if self.field else message


class Canceled(RuntimeError):
    """Raised between diffusion steps when the caller's cancellation check says stop."""
