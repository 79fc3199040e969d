"""The local review server: a page and a small JSON API over one output folder (stdlib only).

Security, because the server writes files and a browser runs other pages beside it:

- it binds 127.0.0.1 unless told otherwise;
- every URL starts with a random per-run token (`/<token>/...`); without it nothing is served, so
  another page cannot guess where to send requests;
- the Host header must name this server (127.0.0.1, localhost, [::1] or the bound address, with
  its port): a DNS-rebinding page reaches it under its own name and is refused;
- a request that carries an Origin (every cross-site request does, and every POST must) must come
  from the server's own origin; a writing request must also be `application/json` (no HTML form can
  send that without a CORS preflight, which is never answered);
- clips are addressed by their place in the queue, never by name or path; a file under a clip's
  folder is served only when it resolves (symlinks followed) inside OUT;
- everything the page shows arrives as JSON and is put into the page as text (textContent), under a
  Content-Security-Policy that allows only this server's own scripts and images.
"""
from __future__ import annotations

import errno
import hmac
import json
import secrets
import socket
import sys
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, unquote, urlsplit

from ..errors import InputError
from ..inputs import parse_json_input
from .frames import FrameSource
from .store import ReviewError, ReviewItem, apply_update, detail, inside, load_output, summary

STATIC = Path(__file__).with_name("static")
STATIC_FILES = {"app.js": "text/javascript; charset=utf-8", "app.css": "text/css; charset=utf-8",
                "favicon.svg": "image/svg+xml"}
FAVICON = "/favicon.ico"   # what a browser asks for without a token: the icon, never a 404 in the log
MAX_BODY = 64 * 1024
CSP = ("default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self'; connect-src 'self'; "
       "base-uri 'none'; form-action 'none'; frame-ancestors 'none'")
FILE_TYPES = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}


class ReviewApp:
    """What the server serves: the queue of one output folder and its frame sources."""

    def __init__(self, out: str | Path, reviewer: str, data: str | Path | None = None, token: str | None = None):
        self.out = Path(out).resolve()
        self.reviewer = reviewer
        self.items: list[ReviewItem] = load_output(self.out, data)
        self.token = token or secrets.token_urlsafe(24)
        cache = self.out / ".review" / "frames"
        self.cache_dir = cache if (not (self.out / ".review").exists() or inside(self.out, self.out / ".review")) else None
        self._sources: dict[int, FrameSource] = {}
        self._lock = threading.Lock()

    def source(self, i: int) -> FrameSource | None:
        item = self.items[i]
        if item.source is None:
            return None
        with self._lock:
            if i not in self._sources:
                self._sources[i] = FrameSource(item.source, self.cache_dir)
            return self._sources[i]


def allowed_hosts(host: str, port: int) -> set[str]:
    names = {"127.0.0.1", "localhost", "[::1]"}
    h = host.strip("[]")
    if h in ("", "0.0.0.0", "::"):
        for n in {socket.gethostname(), socket.getfqdn()}:
            names.add(n.lower())
            try:
                names.update(a[4][0] for a in socket.getaddrinfo(n, None))
            except OSError:
                pass
    else:
        names.add(f"[{h}]" if ":" in h else h.lower())
    return {f"{n}:{port}" for n in names}


class _Handler(BaseHTTPRequestHandler):
    server_version = "egoloc-review"
    sys_version = ""
    app: ReviewApp            # set on the subclass made by make_server
    hosts: set[str]

    def log_message(self, fmt, *args):  # quiet: the terminal shows the URL, not every thumbnail
        pass

    # ---- responses -----------------------------------------------------------------------
    def _send(self, status: int, body: bytes, ctype: str, cache: bool = False) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Content-Security-Policy", CSP)
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("X-Frame-Options", "DENY")
        self.send_header("Referrer-Policy", "no-referrer")
        self.send_header("Cross-Origin-Resource-Policy", "same-origin")
        self.send_header("Cache-Control", "private, max-age=3600" if cache else "no-store")
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: int, obj) -> None:
        # <, > and & only occur inside strings: escaped, no response can be read as markup
        text = json.dumps(obj, ensure_ascii=True).replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")
        self._send(status, text.encode(), "application/json")

    def _error(self, status: int, msg: str) -> None:
        self._json(status, {"error": msg})

    # ---- checks --------------------------------------------------------------------------
    def _route(self) -> list[str] | None:
        """The path's parts after the token, or None (and a response sent) when refused."""
        host = (self.headers.get("Host") or "").lower()
        if host not in self.hosts:
            self._error(HTTPStatus.FORBIDDEN, "unexpected Host header")
            return None
        origin = self.headers.get("Origin")
        if origin is not None and origin.lower() not in {f"http://{h}" for h in self.hosts}:
            self._error(HTTPStatus.FORBIDDEN, "cross-origin request refused")
            return None
        site = self.headers.get("Sec-Fetch-Site")
        if site is not None and site not in ("same-origin", "none"):
            self._error(HTTPStatus.FORBIDDEN, "cross-site request refused")
            return None
        path = urlsplit(self.path).path
        if path == FAVICON and self.command in ("GET", "HEAD"):
            self._send(200, (STATIC / "favicon.svg").read_bytes(), STATIC_FILES["favicon.svg"], cache=True)
            return None
        parts = path.split("/")
        if len(parts) == 2 and hmac.compare_digest(parts[1].encode(), self.app.token.encode()):
            self.send_response(HTTPStatus.MOVED_PERMANENTLY)
            self.send_header("Location", f"/{self.app.token}/")
            self.send_header("Content-Length", "0")
            self.end_headers()
            return None
        if len(parts) < 3 or parts[0] != "" or not hmac.compare_digest(parts[1].encode(), self.app.token.encode()):
            self._error(HTTPStatus.NOT_FOUND, "not found")
            return None
        return [unquote(p) for p in parts[2:]]

    def _item(self, s: str) -> int | None:
        if not s.isdigit() or int(s) >= len(self.app.items):
            self._error(HTTPStatus.NOT_FOUND, "no such clip")
            return None
        return int(s)

    # ---- methods -------------------------------------------------------------------------
    def do_HEAD(self):
        self.do_GET()

    def do_GET(self):
        parts = self._route()
        if parts is None:
            return
        app = self.app
        if parts == [""]:
            return self._send(200, (STATIC / "index.html").read_bytes(), "text/html; charset=utf-8")
        if len(parts) == 2 and parts[0] == "static" and parts[1] in STATIC_FILES:
            return self._send(200, (STATIC / parts[1]).read_bytes(), STATIC_FILES[parts[1]],
                              cache=parts[1] == "favicon.svg")
        if parts[:1] != ["api"]:
            return self._error(HTTPStatus.NOT_FOUND, "not found")
        api = parts[1:]
        if api == ["clips"]:
            return self._json(200, {"reviewer": app.reviewer, "out": str(app.out),
                                    "clips": [summary(it, i) for i, it in enumerate(app.items)]})
        if len(api) >= 2 and api[0] == "clip":
            i = self._item(api[1])
            if i is None:
                return
            if len(api) == 2:
                return self._json(200, detail(app.items[i], i))
            if len(api) == 4 and api[2] == "frame":
                return self._frame(i, api[3])
            if len(api) >= 4 and api[2] == "file":
                return self._file(i, "/".join(api[3:]))
        return self._error(HTTPStatus.NOT_FOUND, "not found")

    def do_POST(self):
        parts = self._route()
        if parts is None:
            return
        if self.headers.get("Origin") is None:
            return self._error(HTTPStatus.FORBIDDEN, "a writing request must carry its Origin")
        ctype = (self.headers.get("Content-Type") or "").split(";")[0].strip().lower()
        if ctype != "application/json":
            return self._error(HTTPStatus.UNSUPPORTED_MEDIA_TYPE, "expected application/json")
        try:
            n = int(self.headers.get("Content-Length") or 0)
        except ValueError:
            n = -1
        if not 0 < n <= MAX_BODY:
            return self._error(HTTPStatus.REQUEST_ENTITY_TOO_LARGE if n > MAX_BODY else HTTPStatus.BAD_REQUEST,
                               "bad request body size")
        if len(parts) != 4 or parts[:2] != ["api", "clip"] or parts[3] != "review":
            return self._error(HTTPStatus.NOT_FOUND, "not found")
        i = self._item(parts[2])
        if i is None:
            return
        try:
            body = parse_json_input(self.rfile.read(n).decode("utf-8"), "body")
        except (UnicodeDecodeError, InputError):      # not UTF-8, not JSON, nested absurdly deep
            return self._error(HTTPStatus.BAD_REQUEST, "body is not JSON")
        item = self.app.items[i]
        try:
            apply_update(item, body, self.app.reviewer)
        except ReviewError as e:
            return self._error(HTTPStatus.UNPROCESSABLE_ENTITY, str(e))
        except OSError as e:
            return self._error(HTTPStatus.INTERNAL_SERVER_ERROR, f"could not save: {e.strerror or e}")
        return self._json(200, {"saved": True, "clip": summary(item, i), "detail": detail(item, i)})

    # ---- frames and files ----------------------------------------------------------------
    def _frame(self, i: int, name: str) -> None:
        stem = name[:-4] if name.endswith(".jpg") else name
        if not stem.isdigit():
            return self._error(HTTPStatus.NOT_FOUND, "bad frame")
        src = self.app.source(i)
        if src is None:
            return self._error(HTTPStatus.NOT_FOUND, "this clip's frames are not available (moved?)")
        q = parse_qs(urlsplit(self.path).query)
        try:
            w = int((q.get("w") or ["320"])[0])
        except ValueError:
            w = 320
        try:
            data = src.jpeg(int(stem), w)
        except IndexError as e:
            return self._error(HTTPStatus.NOT_FOUND, str(e))
        except Exception as e:  # an unreadable frame is shown as missing, the server goes on
            return self._error(HTTPStatus.INTERNAL_SERVER_ERROR, " ".join(f"{type(e).__name__}: {e}".split()))
        self._send(200, data, "image/jpeg", cache=True)

    def _file(self, i: int, rel: str) -> None:
        item = self.app.items[i]
        p = item.out_dir / rel
        if ".." in Path(rel).parts or Path(rel).is_absolute() or not inside(self.app.out, p):
            return self._error(HTTPStatus.FORBIDDEN, "outside the output folder")
        if p.suffix.lower() not in FILE_TYPES or not p.is_file():
            return self._error(HTTPStatus.NOT_FOUND, "not found")
        self._send(200, p.read_bytes(), FILE_TYPES[p.suffix.lower()], cache=True)


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = False

    def handle_error(self, request, client_address):
        """A request that failed: a client that went away is no news; anything else is one line on
        stderr (never a traceback over the URL the terminal shows)."""
        e = sys.exc_info()[1]
        if isinstance(e, (ConnectionError, TimeoutError)) or (isinstance(e, OSError) and e.errno in _GONE):
            return
        msg = " ".join(f"{type(e).__name__}: {e}".split())[:300]
        print(f"review: a request from {client_address[0]} failed ({msg})", file=sys.stderr, flush=True)


_GONE = {errno.EPIPE, errno.ECONNRESET, errno.ECONNABORTED, errno.ESHUTDOWN}


class _Server6(_Server):
    address_family = socket.AF_INET6


def make_server(app: ReviewApp, host: str = "127.0.0.1", port: int = 0) -> tuple[ThreadingHTTPServer, str]:
    """Bind (port 0: a free one) and return the server and the page's URL (with the token)."""
    cls = _Server6 if ":" in host else _Server
    handler = type("Handler", (_Handler,), {"app": app})
    srv = cls((host, port), handler)
    real_port = srv.server_address[1]
    handler.hosts = allowed_hosts(host, real_port)
    shown = "127.0.0.1" if host in ("", "0.0.0.0") else (f"[{host}]" if ":" in host else host)
    if host == "::":
        shown = "[::1]"
    return srv, f"http://{shown}:{real_port}/{app.token}/"


def serve(app: ReviewApp, host: str, port: int, open_browser: bool, stream=None) -> None:
    srv, url = make_server(app, host, port)
    out = stream or sys.stdout
    print(f"review: {len(app.items)} clip(s) of {app.out}", file=sys.stderr)
    if host not in ("127.0.0.1", "localhost", "::1"):
        print(f"review: listening on {host}: whoever can reach this machine and knows the URL can change the "
              f"review", file=sys.stderr)
    print(url, file=out, flush=True)
    if open_browser:
        import webbrowser

        threading.Thread(target=webbrowser.open, args=(url,), daemon=True).start()
    try:   # Ctrl-C or SIGTERM ends it through the command line's handler: exit status 130 or 143
        srv.serve_forever(poll_interval=0.25)
    finally:
        srv.server_close()
