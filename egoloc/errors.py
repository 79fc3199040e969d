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


class Interrupted(KeyboardInterrupt):
    """A signal (SIGTERM from timeout, systemd or Kubernetes; SIGINT) asked the run to stop.
    A KeyboardInterrupt, so every path that handles Ctrl-C handles it; the exit status is
    128 + the signal's number (143 for SIGTERM, 130 for SIGINT)."""

    def __init__(self, signum: int):
        super().__init__(f"signal {signum}")
        self.signum = int(signum)
