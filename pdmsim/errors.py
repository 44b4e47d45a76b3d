"""The one error type for bad input: the command prints its message on one line and exits 2."""


class InputError(ValueError):
    """Bad input (file, field, agent...). ``str(err)`` is a one-line message saying where."""

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))
