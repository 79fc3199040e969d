"""The HTTP endpoint of a VLM server: checking a base URL, naming it without credentials, and
keeping every request on it (redirects to another origin are refused, never followed)."""
from __future__ import annotations

import re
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


class RedirectRefused(Exception):
    """The server answered with a redirect to another origin; nothing was sent there."""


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
