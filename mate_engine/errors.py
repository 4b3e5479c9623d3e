"""Errors that carry a user's mistake back to them: the CLI exits 2 with the message, the service answers 422."""


class InputError(ValueError):
    """Bad user input, described in one line that says what is wrong and how to mend it.

    `field` names the offending input (for example "mask", "quad", "options.steps") so the HTTP layer can point at it.
    """

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.field = field

    def __str__(self) -> str:
        return f"{self.field}: {self.message}" if self.field else self.message


class Canceled(RuntimeError):
    """Raised between diffusion steps when the caller's cancellation check says stop."""
