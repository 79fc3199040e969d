"""Backend failure types, so the one retry policy (`retry.py`) can tell what is worth retrying."""
from __future__ import annotations

from ..errors import VLMError


class TransientError(VLMError):
    """A failure that may go away: timeout, 429, 5xx, dropped connection, garbled response body.
    `retry_after` is the server's requested wait in seconds (Retry-After), if it gave one;
    `connection` marks a failure to reach the server at all (refused, DNS, dropped)."""

    def __init__(self, message: str, retry_after: float | None = None, connection: bool = False):
        super().__init__(message)
        self.retry_after = retry_after
        self.connection = connection


class PermanentError(VLMError):
    """A failure that retrying cannot fix (bad request, authentication, no answer on stdin)."""
