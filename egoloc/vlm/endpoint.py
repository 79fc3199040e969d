"""The HTTP endpoint of a VLM server: checking a base URL, naming it without credentials,
keeping every request on it (redirects to another origin are refused, never followed), and
bounding each request in time and size (`bounded`, `limit_transports`)."""
from __future__ import annotations

import re
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Iterator
from urllib.parse import urlsplit, urlunsplit

from ..errors import InputError

SCHEMES = ("http", "https")
DEFAULT_PORTS = {"http": 80, "https": 443}
PROBE_TIMEOUT_S = 5.0      # the pre-flight request: seconds to connect and get any HTTP answer


def check_base_url(url: str, what: str = "--base-url") -> str:
    """`url` if it is an http(s) URL with a host and a valid port, else InputError naming `what`
    (the URL is shown without its credentials)."""
    shown = safe_url(url) if isinstance(url, str) else repr(url)
    if not isinstance(url, str) or not url.strip():
        raise InputError(f"{what} is empty")
    if url != url.strip() or any(ord(c) < 33 or ord(c) == 127 for c in url):
        raise InputError(f"{what} {shown!r}: spaces or control characters in the URL")
    try:
        parts = urlsplit(url)
        port = parts.port
        host = parts.hostname
    except ValueError as e:
        raise InputError(f"{what} {shown!r}: not a valid URL ({e})") from None
    if parts.scheme.lower() not in SCHEMES:
        got = f"scheme {parts.scheme!r}" if parts.scheme else "no scheme"
        raise InputError(f"{what} {shown!r}: use an http:// or https:// URL ({got})")
    if not host:
        raise InputError(f"{what} {shown!r}: no host name in the URL")
    if port == 0:
        raise InputError(f"{what} {shown!r}: port 0 is not a valid port")
    return url


def safe_url(url: str | None) -> str | None:
    """A URL without user:password, query or fragment (for messages, provenance, cache scope);
    works on malformed URLs too (whatever precedes an '@' in the authority is dropped)."""
    if not url:
        return None
    try:
        parts = urlsplit(url)
    except ValueError:
        head, sep, rest = url.partition("//")
        rest = re.split(r"[?#]", rest, maxsplit=1)[0]
        auth, slash, path = rest.partition("/")
        return head + sep + auth.rpartition("@")[2] + slash + path
    netloc = parts.netloc.rpartition("@")[2]
    return urlunsplit((parts.scheme, netloc, parts.path.rstrip("/"), "", ""))


def url_credentials(url: str | None) -> list[str]:
    """The user name and password written into a URL (they are secrets too)."""
    if not url:
        return []
    try:
        parts = urlsplit(url)
        out = [parts.username or "", parts.password or ""]
    except ValueError:
        return []
    if parts.username and parts.password:
        out.append(f"{parts.username}:{parts.password}")    # HTTP Basic, as sent (and base64-scrubbed)
    return [s for s in out if s]


def origin(url) -> str:
    """scheme://host:port of an httpx URL (default ports written out)."""
    scheme = (url.scheme or "").lower()
    host = url.host or ""
    if ":" in host:
        host = f"[{host}]"
    port = url.port or DEFAULT_PORTS.get(scheme)
    return f"{scheme}://{host}:{port}"


class ReplyRefused(Exception):
    """A reply EgoLoc does not read on (a failed call without retries)."""


class RedirectRefused(ReplyRefused):
    """The server answered with a redirect to another origin; nothing was sent there."""


def refuse_encoded_replies(response) -> None:
    """An httpx response hook: requests ask for `Accept-Encoding: identity`, so that the size cap
    counts what is decoded; a compressed reply (a few kB that may unpack to gigabytes) is refused
    before its body is read."""
    enc = (response.headers.get("content-encoding") or "").strip().lower()
    if enc and enc != "identity":
        raise ReplyRefused(f"refused a compressed reply (Content-Encoding: {safe_header(enc)}) that was not "
                           f"asked for: its size cannot be bounded before it is unpacked")


def safe_header(value: str, n: int = 40) -> str:
    return "".join(c if 32 <= ord(c) < 127 else "?" for c in value[:n])


def refuse_cross_origin_redirects(response) -> None:
    """An httpx response hook: raise RedirectRefused for a redirect (any 3xx with a Location)
    whose target is another scheme, host or port. It runs before the client builds the next
    request, so neither the body (frame images) nor the headers go to the other origin.
    Redirects within the same origin are followed as usual."""
    if not response.has_redirect_location:
        return
    src = response.request.url
    loc = response.headers.get("location", "")
    try:
        dst = origin(src.join(loc))
    except Exception:       # an unparseable Location: not followed either
        dst = None
    if dst != origin(src):
        target = dst or f"an unreadable location {safe_url(loc)!r}"
        raise RedirectRefused(f"refused a redirect (HTTP {response.status_code}) from {origin(src)} to another "
                              f"origin, {target}: requests go only to the configured endpoint (give the final "
                              f"address as the base URL)")


# ---- a deadline and a size cap on each request ------------------------------------------------
# The client's own timeout applies to each read or write: a server that sends a byte now and then,
# or a body without end, is never cut off by it. `bounded` sets, for the requests this thread makes
# within it, one deadline for everything (connect, send, headers, body) and a cap on the bytes
# received; `limit_transports` makes an httpx client's connections keep them. A breach ends the
# request with the transport's own timeout or read error, and is recorded in the `Budget`.

_local = threading.local()


@dataclass
class Budget:
    seconds: float              # the deadline, from the start of `bounded`
    max_bytes: int              # the most bytes received (headers and body)
    deadline: float = 0.0       # time.monotonic() at the deadline
    received: int = 0
    breach: str | None = None   # "deadline" | "size"

    def message(self) -> str:
        if self.breach == "size":
            return f"reply larger than {self.max_bytes} bytes (EGOLOC_VLM_MAX_BYTES)"
        return f"no whole reply within the {self.seconds:g} s deadline (EGOLOC_VLM_DEADLINE)"


@contextmanager
def bounded(seconds: float, max_bytes: int) -> Iterator[Budget]:
    b = Budget(float(seconds), int(max_bytes), time.monotonic() + float(seconds))
    prev = getattr(_local, "budget", None)
    _local.budget = b
    try:
        yield b
    finally:
        _local.budget = prev


def _limit(timeout: float | None, exc) -> tuple[float | None, Budget | None]:
    """The timeout for one operation under the current `Budget` (`exc` once it is spent)."""
    b = getattr(_local, "budget", None)
    if b is None:
        return timeout, None
    left = b.deadline - time.monotonic()
    if left <= 0:
        b.breach = "deadline"
        raise exc(b.message())
    return (left if timeout is None or left < timeout else timeout), b


class _Stream:
    """A network stream whose reads and writes keep the current thread's `Budget`."""

    def __init__(self, inner, core):
        self._inner, self._core = inner, core

    def _io(self, fn, timeout, exc, *args):
        t, b = _limit(timeout, exc)
        try:
            return fn(*args, t)
        except exc:
            if b is not None and t is not None and (timeout is None or t < timeout):
                b.breach = "deadline"
            raise

    def read(self, max_bytes: int, timeout: float | None = None) -> bytes:
        data = self._io(self._inner.read, timeout, self._core.ReadTimeout, max_bytes)
        b = getattr(_local, "budget", None)
        if b is not None:
            b.received += len(data)
            if b.received > b.max_bytes:
                b.breach = "size"
                raise self._core.ReadError(b.message())
        return data

    def write(self, buffer: bytes, timeout: float | None = None) -> None:
        self._io(self._inner.write, timeout, self._core.WriteTimeout, buffer)

    def close(self) -> None:
        self._inner.close()

    def start_tls(self, ssl_context, server_hostname=None, timeout=None):
        t, _ = _limit(timeout, self._core.ConnectTimeout)
        return _Stream(self._inner.start_tls(ssl_context, server_hostname, t), self._core)

    def get_extra_info(self, info: str):
        return self._inner.get_extra_info(info)


class _Backend:
    """A network backend whose connections keep the current thread's `Budget`."""

    def __init__(self, inner, core):
        self._inner, self._core = inner, core

    def _timeout(self, timeout):
        return _limit(timeout, self._core.ConnectTimeout)[0]

    def connect_tcp(self, host, port, timeout=None, local_address=None, socket_options=None):
        return _Stream(self._inner.connect_tcp(host, port, self._timeout(timeout), local_address, socket_options),
                       self._core)

    def connect_unix_socket(self, path, timeout=None, socket_options=None):
        return _Stream(self._inner.connect_unix_socket(path, self._timeout(timeout), socket_options), self._core)

    def sleep(self, seconds: float) -> None:
        self._inner.sleep(seconds)


def limit_transports(client) -> int:
    """Make every connection pool of the httpx `client` (its transport and its proxy mounts) keep
    the `bounded` limits; the number of pools changed (0: this httpx has another layout)."""
    n = 0
    for t in [getattr(client, "_transport", None), *(getattr(client, "_mounts", None) or {}).values()]:
        pool = getattr(t, "_pool", None)
        inner = getattr(pool, "_network_backend", None)
        if inner is None:
            continue
        core = sys.modules.get(type(pool).__module__.split(".")[0])
        if core is None or not hasattr(core, "ReadTimeout"):
            continue
        if not isinstance(inner, _Backend):
            pool._network_backend = _Backend(inner, core)
        n += 1
    return n
