"""A misbehaving OpenAI-compatible chat-completions server on 127.0.0.1 (real HTTP, a thread).

Every POST is recorded (path, Host, Authorization, a key of the question = sha256 of the prompt
text + image URL, the mode it was served with). The mode of each request comes from `policy`,
a function (request number, question base key, attempt number of that question, re-asks
included) -> mode; `FaultServer(mode)`
serves one mode always. The good answer is a deterministic function of the question key, so two
runs that ask the same questions get the same answers (a re-ask gets its question's answer).

Modes:
  ok             a valid answer ("3" for a tile question, "Yes"/"No" for a state question)
  slow           sleeps `hang_s` (beyond the client's timeout) and then answers
  429            HTTP 429 with Retry-After: `retry_after`
  500            HTTP 500
  drop           closes the connection without a response
  truncated      200, a Content-Length of the full body, half the body, then the connection closes
  empty_choices  200 with "choices": []
  refusal        200, content "I'm sorry, but I can't help with that."
  refusal_field  200, content null and a "refusal" field (the new API shape)
  huge           200, content "987654321987654321987654321" and usage token counts of 10**15
  garbage        200, content-type application/json, body of random bytes
  wrong_json     200, a JSON body that is not a completion ({"foo": [1, 2]})
Echo modes (key hygiene: the caller's key quoted back in every shape a careless server might):
  401_echo, 500_echo   an error whose message repeats the Authorization header
  400_masked     400, the key masked the way the OpenAI API does it ("sk-te***...-123": head and tail)
  403_tail       403, only the key's last 8 characters
  502_html       502, a text/html page (not JSON) quoting the header
  200_echo       200, a valid answer that quotes the bearer token ("authorised with Bearer sk-...")
  200_b64        200, a valid answer that quotes the key base64-encoded
  200_fields     200, a valid answer with the key in finish_reason, model and system_fingerprint
Disguised echoes (a valid answer that quotes the key in a form a plain search misses):
  200_percent    200, a valid answer quoting the key fully percent-encoded (%73%6B%2D...)
  200_chunks     200, a valid answer quoting the key in 3-character chunks separated by spaces
  200_fullwidth  200, a valid answer quoting the key in fullwidth letters (NFKC gives it back)
  200_zero_width 200, a valid answer quoting the key with zero-width spaces between its characters
Stream modes (written on the raw socket; the size and time limits of a request):
  endless        200, a chunked body that never ends (until the client hangs up)
  big            200, a valid completion of `big_bytes` bytes (Content-Length): the answer, then padding
  drip_body      200, valid headers, then the body one byte every `drip_s` seconds
  drip_headers   the status line, then header bytes one every `drip_s` seconds, without end

`by_question(fn)` makes a policy from the order in which questions first arrive: fn(question
index, attempt) -> mode, the same whatever the prompts and images are (no hash luck).
"""
from __future__ import annotations

import base64
import hashlib
import json
import random
import re
import socket
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Callable

from egoloc.vlm.prompts import REASK
from vlm_server import LocalServer

FAULTS = ("slow", "429", "500", "drop", "truncated", "empty_choices", "refusal", "refusal_field", "huge",
          "garbage", "wrong_json")
ECHO = ("401_echo", "500_echo", "400_masked", "403_tail", "502_html", "200_echo", "200_b64", "200_fields")
DISGUISED = ("200_percent", "200_chunks", "200_fullwidth", "200_zero_width")
STREAMS = ("endless", "big", "drip_body", "drip_headers")
MODES = ("ok",) + FAULTS + ECHO + DISGUISED + STREAMS


def disguise(key: str, how: str) -> str:
    """The key as a careless server might quote it: percent-encoded, chunked, fullwidth, zero-width."""
    if how == "percent":
        return "".join(f"%{b:02X}" for b in key.encode())
    if how == "chunks":
        return " ".join(key[i:i + 3] for i in range(0, len(key), 3))
    if how == "fullwidth":
        return "".join(chr(ord(c) + 0xFEE0) if "!" <= c <= "~" else c for c in key)
    if how == "zero_width":
        return "\u200b".join(key)
    raise ValueError(how)

Policy = Callable[[int, str, int], str]

#: process-wide counts over every server of a test session (for the reliability summary)
TOTALS = {"requests": 0, "faults": 0}


def question_key(body: dict) -> tuple[str, str, str, int]:
    """(key, base, kind, tiles) of one request body: key = sha256 of prompt + image as sent;
    base = the same without the re-ask suffix (a question and its re-ask share it); kind
    'tile'|'state'; the number of tiles."""
    text, url = "", ""
    try:
        for part in body["messages"][0]["content"]:
            if part.get("type") == "text":
                text = part["text"]
            elif part.get("type") == "image_url":
                url = part["image_url"]["url"]
    except (KeyError, IndexError, TypeError, AttributeError):
        pass
    key = hashlib.sha256((text + "\0" + url).encode()).hexdigest()
    base_text = text[: -len("\n" + REASK)] if text.endswith("\n" + REASK) else text
    base = hashlib.sha256((base_text + "\0" + url).encode()).hexdigest()
    m = re.search(r"numbered 1 to (\d+)", text)
    return key, base, ("tile" if m else "state"), int(m.group(1)) if m else 1


def good_answer(key: str, kind: str, n: int) -> str:
    h = int(key[:8], 16)
    if kind == "tile":
        return str(h % n + 1)
    return "Yes." if h % 2 else "No."


def completion(content, *, refusal=None, prompt_tokens=900, completion_tokens=2) -> dict:
    return {"id": "chatcmpl-fault", "object": "chat.completion", "created": int(time.time()), "model": "gpt-4o",
            "choices": [{"index": 0, "finish_reason": "stop",
                         "message": {"role": "assistant", "content": content, "refusal": refusal}}],
            "usage": {"prompt_tokens": prompt_tokens, "completion_tokens": completion_tokens,
                      "total_tokens": prompt_tokens + completion_tokens}}


def constant(mode: str) -> Policy:
    return lambda n, key, attempt: mode


def first_attempts_fail(mode: str, k: int = 1) -> Policy:
    """Each question's first k attempts get `mode`, later ones are answered."""
    return lambda n, key, attempt: mode if attempt < k else "ok"


class by_question:
    """A policy by question order: fn(index of the question in order of first arrival, attempt)."""

    def __init__(self, fn: Callable[[int, int], str]):
        self.fn = fn
        self.order: dict[str, int] = {}
        self._lock = threading.Lock()

    def __call__(self, n: int, key: str, attempt: int) -> str:
        with self._lock:
            idx = self.order.setdefault(key, len(self.order))
        return self.fn(idx, attempt)


def chaos(seed: int, p_fault: float = 0.5, faults=FAULTS) -> Policy:
    """Each request independently: a random fault with probability p_fault, else ok,
    deterministic in (seed, question order, attempt): the same schedule whatever the prompts and
    images are."""
    def pick(question: int, attempt: int) -> str:
        r = random.Random(f"{seed}:{question}:{attempt}")
        return r.choice(faults) if r.random() < p_fault else "ok"
    return by_question(pick)


class _Server(ThreadingHTTPServer):
    daemon_threads = True

    def handle_error(self, request, client_address):   # a client killed mid-request is expected here
        pass


class FaultServer(LocalServer):
    def __init__(self, policy: Policy | str = "ok", *, hang_s: float = 2.0, retry_after: str = "0.05",
                 port: int = 0, latency_s: float = 0.0, drip_s: float = 0.5, big_bytes: int = 64 << 20,
                 get_mode: str | None = None):
        self.policy: Policy = constant(policy) if isinstance(policy, str) else policy
        self.hang_s = hang_s
        self.latency_s = latency_s            # every answer takes this long (a real API's latency)
        self.retry_after = retry_after
        self.requests: list[dict] = []
        self.attempts: dict[str, int] = {}
        self.answered: set[str] = set()       # question keys that got a valid answer
        self.drip_s, self.big_bytes = drip_s, big_bytes
        self.get_mode = get_mode              # a stream mode for GET (the pre-flight) too; None: 404
        self.served_s: list[float] = []       # how long each stream-mode request held its connection
        self._stop = threading.Event()        # ends the endless modes when the server closes
        self._lock = threading.Lock()
        outer = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *a):
                pass

            def do_GET(self):
                outer._record(self, None, "get")
                if outer.get_mode in STREAMS:
                    self._stream(outer.get_mode, "1")
                    return
                self._send(404, b'{"error": {"message": "not here"}}')

            def do_POST(self):
                n = int(self.headers.get("content-length") or 0)
                raw = self.rfile.read(n)
                try:
                    body = json.loads(raw or b"{}")
                except ValueError:
                    body = {}
                key, base, kind, tiles = question_key(body)
                with outer._lock:
                    attempt = outer.attempts.get(base, 0)
                    outer.attempts[base] = attempt + 1
                    idx = len(outer.requests)
                mode = outer.policy(idx, base, attempt)
                assert mode in MODES, mode
                with outer._lock:
                    TOTALS["requests"] += 1
                    TOTALS["faults"] += mode != "ok"
                outer._record(self, body, mode, key=key, kind=kind, base=base)
                try:
                    self._serve(mode, key, base, kind, tiles)
                except (BrokenPipeError, ConnectionResetError, OSError):
                    pass

            def _send(self, status, data: bytes, headers=None, length=None):
                self.send_response(status)
                self.send_header("content-type", "application/json")
                for k, v in (headers or {}).items():
                    self.send_header(k, v)
                self.send_header("content-length", str(len(data) if length is None else length))
                self.end_headers()
                self.wfile.write(data)
                self.wfile.flush()

            def _echo(self, mode, answer):
                auth = self.headers.get("authorization") or ""
                key = auth.split()[-1] if auth.split() else ""
                status = int(mode[:3])
                if status == 200:
                    d = completion({"200_echo": f"Request authorised with {auth}. Answer: {answer}",
                                    "200_b64": f"token={base64.b64encode(key.encode()).decode()} Answer: {answer}",
                                    "200_fields": answer}.get(mode) or
                                   f"Request authorised with {disguise(key, mode[4:])}. Answer: {answer}")
                    if mode == "200_fields":
                        d["choices"][0]["finish_reason"] = f"stop ({key})"
                        d["model"] = key
                        d["system_fingerprint"] = auth
                    self._send(200, json.dumps(d).encode())
                    return
                if mode == "502_html":
                    self.send_response(502)
                    data = f"<html><body><h1>Bad gateway</h1><p>upstream said: {auth}</p></body></html>".encode()
                    self.send_header("content-type", "text/html")
                    self.send_header("x-echo", auth)
                    self.send_header("content-length", str(len(data)))
                    self.end_headers()
                    self.wfile.write(data)
                    return
                msg = {"400_masked": f"Incorrect API key provided: {key[:5]}{'*' * 20}{key[-4:]}.",
                       "403_tail": f"Key ending in ...{key[-8:]} is not allowed.",
                       }.get(mode, f"Incorrect API key provided: {auth} (echoed by a careless server)")
                self._send(status, json.dumps({"error": {"message": msg, "type": "invalid_request_error"}}).encode(),
                           {"x-echo": auth})

            def _raw(self, data: bytes) -> None:
                self.wfile.write(data)
                self.wfile.flush()

            def _stream(self, mode, answer):
                """The stream modes, on the raw socket, until done, the client hangs up or the server stops."""
                t0 = time.perf_counter()
                self.close_connection = True
                try:
                    if mode == "drip_headers":
                        self._raw(b"HTTP/1.1 200 OK\r\ncontent-type: application/json\r\nx-drip: ")
                        while not outer._stop.wait(outer.drip_s):
                            self._raw(b"a")
                    elif mode == "endless":
                        self._raw(b"HTTP/1.1 200 OK\r\ncontent-type: application/json\r\n"
                                  b"transfer-encoding: chunked\r\n\r\n")
                        chunk = b"x" * 65536
                        frame = b"%x\r\n%s\r\n" % (len(chunk), chunk)
                        self._raw(b'5\r\n{"a":\r\n')
                        while not outer._stop.is_set():
                            self._raw(frame)
                    else:
                        body = json.dumps(completion(answer)).encode()
                        if mode == "big":
                            pad = outer.big_bytes - len(body)
                            head, tail = body.split(b'", "refusal"', 1)
                            body = head + b" " + b"x" * max(0, pad) + b'", "refusal"' + tail
                        self._raw(b"HTTP/1.1 200 OK\r\ncontent-type: application/json\r\ncontent-length: %d\r\n\r\n"
                                  % len(body))
                        if mode == "big":
                            for i in range(0, len(body), 1 << 20):
                                self._raw(body[i:i + (1 << 20)])
                        else:
                            for i in range(len(body)):
                                if outer._stop.wait(outer.drip_s):
                                    break
                                self._raw(body[i:i + 1])
                finally:
                    with outer._lock:
                        outer.served_s.append(time.perf_counter() - t0)
                    self._hangup()

            def _hangup(self):
                self.close_connection = True
                try:
                    self.connection.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass

            def _serve(self, mode, key, base, kind, tiles):
                if mode in ("ok", "slow"):
                    time.sleep(outer.hang_s if mode == "slow" else outer.latency_s)
                    data = json.dumps(completion(good_answer(base, kind, tiles))).encode()
                    self._send(200, data)
                    if mode == "ok":
                        with outer._lock:
                            outer.answered.add(key)
                elif mode == "429":
                    self._send(429, b'{"error": {"message": "Rate limit reached", "type": "requests"}}',
                               {"retry-after": outer.retry_after})
                elif mode == "500":
                    self._send(500, b'{"error": {"message": "The server had an error", "type": "server_error"}}')
                elif mode == "drop":
                    self._hangup()
                elif mode == "truncated":
                    data = json.dumps(completion(good_answer(base, kind, tiles))).encode()
                    self._send(200, data[: len(data) // 2], length=len(data))
                    self._hangup()
                elif mode == "empty_choices":
                    d = completion("1")
                    d["choices"] = []
                    self._send(200, json.dumps(d).encode())
                elif mode == "refusal":
                    self._send(200, json.dumps(completion("I'm sorry, but I can't help with that.")).encode())
                elif mode == "refusal_field":
                    self._send(200, json.dumps(completion(None, refusal="I can't assist with this request.")).encode())
                elif mode == "huge":
                    d = completion("987654321987654321987654321", prompt_tokens=10**15, completion_tokens=10**15)
                    self._send(200, json.dumps(d).encode())
                elif mode == "garbage":
                    self._send(200, bytes(random.Random(key).getrandbits(8) for _ in range(300)))
                elif mode in ECHO or mode in DISGUISED:
                    self._echo(mode, good_answer(base, kind, tiles))
                elif mode == "wrong_json":
                    self._send(200, b'{"foo": [1, 2]}')
                elif mode in STREAMS:
                    self._stream(mode, good_answer(base, kind, tiles))

        self._serve(Handler, port, _Server)   # port: restart at the same address

    def __exit__(self, *exc):
        self._stop.set()
        return super().__exit__(*exc)

    def _record(self, h, body, mode, key=None, kind=None, base=None):
        with self._lock:
            self.requests.append({"path": h.path, "method": h.command, "mode": mode, "key": key, "base": base,
                                  "kind": kind,
                                  "host": h.headers.get("host"), "authorization": h.headers.get("authorization"),
                                  "model": (body or {}).get("model"), "t": time.time()})

    def posts(self) -> list[dict]:
        """The chat-completion requests (not the pre-flight GET)."""
        return [r for r in self.requests if r["method"] == "POST"]

    def modes(self) -> dict[str, int]:
        """How many chat-completion requests got each mode."""
        out: dict[str, int] = {}
        for r in self.posts():
            out[r["mode"]] = out.get(r["mode"], 0) + 1
        return out

    def faults_served(self) -> int:
        return sum(1 for r in self.requests if r["mode"] in FAULTS)
