"""A real locate output to review: a few small synthetic clips (some with odd names), localized
with the offline judge, and a 20-clip batch made of copies of those result folders (each copy
renamed; its frames are the original clip's)."""
from __future__ import annotations

import http.client
import json
import shutil
import threading
from pathlib import Path

ODD_NAMES = ["<img src=x onerror=alert(1)>", "quote\"s 'n' \u00e9\u6f22", "plain"]


def make_batch(root: Path) -> tuple[Path, Path]:
    """(data folder, locate output folder) with the clips of ODD_NAMES."""
    from egoloc.runner import BatchOptions, run_batch
    from egoloc.localize import LocateConfig
    from egoloc.synth import make_dataset

    data = root / "data"
    paths = make_dataset(data, len(ODD_NAMES), seed=4, fps=10.0, size=(160, 120))
    for p, name in zip(paths, ODD_NAMES):
        p.rename(data / name)
    out = root / "out"
    res = run_batch([str(data)], out, LocateConfig(vlm="heuristic", trials=2),
                    BatchOptions(report=False, quiet=True))
    assert not res.failed, [o.message for o in res.failed]
    return data, out


def replicate(out: Path, dest: Path, n: int) -> list[str]:
    """A batch of `n` clip folders made of copies of `out`'s, renamed (result.json "clip" too)."""
    srcs = sorted(p for p in out.iterdir() if (p / "result.json").is_file())
    dest.mkdir(parents=True, exist_ok=True)
    names = []
    for k in range(n):
        src = srcs[k % len(srcs)]
        name = src.name if k < len(srcs) else f"clip_{k:02d}"
        d = dest / name
        shutil.copytree(src, d)
        r = json.loads((d / "result.json").read_text())
        r["clip"] = name
        (d / "result.json").write_text(json.dumps(r))
        names.append(name)
    shutil.copy(out / "summary.csv", dest / "summary.csv")
    return names


class Running:
    """The review server of an output folder in a daemon thread (port chosen by the system)."""

    def __init__(self, out: Path, reviewer: str = "tester", **kw):
        from egoloc.review.server import ReviewApp, make_server

        self.app = ReviewApp(out, reviewer, **kw)
        self.httpd, self.url = make_server(self.app, "127.0.0.1", 0)
        self.port = self.httpd.server_address[1]
        self.origin = f"http://127.0.0.1:{self.port}"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.httpd.shutdown()
        self.httpd.server_close()

    def request(self, method: str, path: str, body: bytes | None = None, headers: dict | None = None,
                token: bool = True) -> tuple[int, bytes, dict]:
        """A raw request: `path` after the token (or the whole path with token=False)."""
        conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=20)
        full = f"/{self.app.token}/{path}" if token else path
        h = {"Host": f"127.0.0.1:{self.port}"}
        h.update(headers or {})
        conn.putrequest(method, full, skip_host=True, skip_accept_encoding=True)
        for k, v in h.items():
            if v is not None:
                conn.putheader(k, v)
        if body is not None:
            conn.putheader("Content-Length", str(len(body)))
        conn.endheaders(body)
        r = conn.getresponse()
        data = r.read()
        conn.close()
        return r.status, data, dict(r.getheaders())

    def post_review(self, clip_id: int, body: dict, **headers) -> tuple[int, dict]:
        h = {"Origin": self.origin, "Content-Type": "application/json"}
        h.update(headers)
        st, data, _ = self.request("POST", f"api/clip/{clip_id}/review", json.dumps(body).encode(), h)
        return st, json.loads(data)
