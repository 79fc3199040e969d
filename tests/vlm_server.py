"""A scripted OpenAI-compatible HTTP server for the VLM tests (real HTTP on 127.0.0.1).

Each POST to .../chat/completions takes the next scripted response; when the script is used up,
the last entry repeats. Requests (path, headers, JSON body) are recorded."""
from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer


@dataclass
class Reply:
    status: int = 200
    body: bytes | str | dict | None = None
    headers: dict = field(default_factory=dict)
    delay_s: float = 0.0


def completion(text: str, prompt_tokens: int = 100, completion_tokens: int = 2, model: str = "gpt-4o") -> Reply:
    return Reply(body={
        "id": "chatcmpl-test", "object": "chat.completion", "created": int(time.time()), "model": model,
        "choices": [{"index": 0, "finish_reason": "stop",
                     "message": {"role": "assistant", "content": text}}],
        "usage": {"prompt_tokens": prompt_tokens, "completion_tokens": completion_tokens,
                  "total_tokens": prompt_tokens + completion_tokens}})


def error(status: int, message: str, headers: dict | None = None) -> Reply:
    return Reply(status=status, body={"error": {"message": message, "type": "test", "code": None}},
                 headers=headers or {})


class LocalServer:
    """An HTTP server on 127.0.0.1 in a daemon thread, as a context manager (the test servers'
    common part: FakeOpenAI here, FaultServer in _fault_server.py)."""

    def _serve(self, handler, port: int = 0, server_cls=ThreadingHTTPServer) -> None:
        self.httpd = server_cls(("127.0.0.1", port), handler)
        self.httpd.daemon_threads = True
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    @property
    def port(self) -> int:
        return self.httpd.server_address[1]

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/v1"

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.httpd.shutdown()
        self.httpd.server_close()


class FakeOpenAI(LocalServer):
    def __init__(self, script: list[Reply] | None = None, responder=None):
        """`responder(body) -> Reply`, when given, answers every request instead of the script."""
        self.script: list[Reply] = list(script or [completion("1")])
        self.responder = responder
        self.requests: list[dict] = []
        self._lock = threading.Lock()
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *a):  # keep test output clean
                pass

            def do_POST(self):
                n = int(self.headers.get("content-length") or 0)
                raw = self.rfile.read(n)
                body_in = json.loads(raw or b"{}")
                with outer._lock:
                    outer.requests.append({"path": self.path, "headers": {k.lower(): v for k, v in self.headers.items()},
                                           "body": body_in})
                    if outer.responder is not None:
                        r = outer.responder(body_in)
                    else:
                        r = outer.script.pop(0) if len(outer.script) > 1 else outer.script[0]
                if r.delay_s:
                    time.sleep(r.delay_s)
                body = r.body
                if isinstance(body, dict):
                    body = json.dumps(body)
                if isinstance(body, str):
                    body = body.encode()
                body = body or b""
                try:
                    self.send_response(r.status)
                    self.send_header("content-type", "application/json")
                    for k, v in r.headers.items():
                        self.send_header(k, v)
                    self.send_header("content-length", str(len(body)))
                    self.end_headers()
                    self.wfile.write(body)
                except (BrokenPipeError, ConnectionResetError):
                    pass

        self._serve(Handler)
