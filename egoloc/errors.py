"""Error types. An InputError is the user's problem (bad file, bad option): the CLI prints its
one-line message and exits with status 2, never a traceback."""
from __future__ import annotations


class EgoLocError(Exception):
    """Base class of EgoLoc's own errors."""


class InputError(EgoLocError):
    """Bad input: a missing, unreadable or inconsistent file, or a nonsense option.

    The message is one line and names the file (or option) and the problem."""

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))


class VLMError(EgoLocError):
    """A VLM call failed after its bounded retries (recorded as a failure, never a crash)."""
