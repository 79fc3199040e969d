"""Secrets and traffic: the API key comes from the environment (or a .env file the user names)
only; it never reaches results, caches, reports, logs or the terminal, even when the server
echoes it back in an error and the openai client logs at debug level; no connection goes
anywhere but the configured endpoint."""
from __future__ import annotations

import base64
import json
import os
import shutil
import socket
import subprocess
from pathlib import Path

import pytest

from egoloc_command import EGOLOC
from _fault_server import FaultServer, by_question
from egoloc.cli import main
from egoloc.vlm import VLMClient, make_backend
from vlm_server import FakeOpenAI, Reply, completion, error

SECRET = "sk-test-SECRET-123"
KNOBS = {"EGOLOC_VLM_TIMEOUT": "2", "EGOLOC_VLM_RETRIES": "1", "EGOLOC_VLM_BACKOFF": "0.01",
         "EGOLOC_VLM_MAX_BACKOFF": "0.05"}


def needles(secret: str) -> list[bytes]:
    """The secret as it could appear in a file: raw, base64 (an image-like blob), in a header."""
    raw = secret.encode()
    return [raw, base64.b64encode(raw), raw[8:]]


def scan(paths: list[Path], secret: str) -> list[str]:
    """Every file under `paths` (and the file itself) that holds the secret in any form."""
    hits, seen = [], 0
    for root in paths:
        files = [root] if root.is_file() else [p for p in root.rglob("*") if p.is_file()]
        for p in files:
            seen += 1
            data = p.read_bytes()
            if any(n in data for n in needles(secret)):
                hits.append(str(p))
    assert seen > 0, f"nothing to scan under {paths}"
    return hits


@pytest.fixture(scope="module")
def clips(synth_factory, tmp_path_factory):
    root = tmp_path_factory.mktemp("secret-clips")
    for seed in (0, 1):
        shutil.copytree(synth_factory(seed=seed, fps=10.0, duration_s=2.0), root / f"c{seed}")
    return root


def _echo_schedule(question: int, attempt: int) -> str:
    """First attempt: a 500 that echoes the Authorization header (retried); then every third
    question, from the second on, a 401 that echoes it (permanent), the others answered. By
    question order, so the run gets both echoes whatever its prompts and images are."""
    if attempt == 0:
        return "500_echo"
    return "401_echo" if question % 3 == 1 else "ok"


def echo_policy():
    return by_question(_echo_schedule)


def test_the_key_never_reaches_any_output(clips, tmp_path):
    out, cache = tmp_path / "out", tmp_path / "cache"
    env = dict(os.environ, OPENAI_API_KEY=SECRET, EGOLOC_CACHE=str(cache), OPENAI_LOG="debug",
               EGOLOC_DEBUG="", **KNOBS)
    with FaultServer(echo_policy()) as s:
        p = subprocess.run([*EGOLOC, "locate", str(clips), "--out", str(out), "--vlm", "openai:gpt-4o",
                            "--base-url", s.url, "--segment-mp4"], env=env, capture_output=True, timeout=180)
        reqs = s.posts()
    assert p.returncode in (0, 1), p.stderr[-3000:]
    assert b"Traceback" not in p.stderr
    # the secret did travel, to the configured endpoint, as the bearer token ...
    modes = {r["mode"] for r in reqs}
    assert {"500_echo", "401_echo", "ok"} <= modes and len(reqs) >= 6
    assert all(r["authorization"] == f"Bearer {SECRET}" for r in reqs)
    assert all(r["host"] == f"127.0.0.1:{s.port}" and r["path"] == "/v1/chat/completions" for r in reqs)
    # ... and the echoes were recorded, scrubbed
    results = sorted(out.glob("*/result.json"))
    text = "".join(r.read_text() for r in results)
    assert "Incorrect API key provided: Bearer ***" in text
    # nowhere: results, run stamps, grids, frames, plots, reports, segment videos, summary,
    # batch.log, the response cache, the track cache, stdout, stderr (with the client at debug)
    assert (cache / "vlm").is_dir() and list((cache / "vlm").rglob("*.json"))
    assert (out / "summary.csv").exists() and (out / "report.html").exists()
    assert scan([out, cache], SECRET) == []
    assert not any(n in p.stdout + p.stderr for n in needles(SECRET)), p.stderr[-2000:]


def test_credentials_in_the_base_url_are_never_recorded(clips, tmp_path, monkeypatch, capsys):
    url_secret = "sk-url-SECRET-456"
    out, cache = tmp_path / "out", Path(os.environ["EGOLOC_CACHE"])
    monkeypatch.setenv("OPENAI_API_KEY", SECRET)
    for k, v in KNOBS.items():
        monkeypatch.setenv(k, v)
    with FaultServer("ok") as s:
        url = s.url.replace("http://", f"http://user:{url_secret}@")
        rc = main(["locate", str(clips / "c0"), "--out", str(out), "--vlm", "openai:gpt-4o", "--base-url", url])
        assert s.requests and all(r["host"] == f"127.0.0.1:{s.port}" for r in s.requests)
    cap = capsys.readouterr()
    assert rc == 0, cap.err[-3000:]
    for secret in (url_secret, SECRET):
        assert scan([out, cache], secret) == []
        assert secret not in cap.out + cap.err


class Recorder:
    """Where this process opens connections and what it resolves."""

    def __init__(self, monkeypatch):
        self.connects: list = []
        self.lookups: list = []
        real_connect, real_create, real_gai = socket.socket.connect, socket.create_connection, socket.getaddrinfo
        rec = self

        def connect(sock, address):
            rec.connects.append(address)
            return real_connect(sock, address)

        def create_connection(address, *a, **kw):
            rec.connects.append(address)
            return real_create(address, *a, **kw)

        def getaddrinfo(host, *a, **kw):
            rec.lookups.append(host)
            return real_gai(host, *a, **kw)

        monkeypatch.setattr(socket.socket, "connect", connect)
        monkeypatch.setattr(socket, "create_connection", create_connection)
        monkeypatch.setattr(socket, "getaddrinfo", getaddrinfo)


def test_no_connection_goes_anywhere_but_the_configured_endpoint(clips, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("OPENAI_API_KEY", SECRET)
    for k, v in KNOBS.items():
        monkeypatch.setenv(k, v)
    with FaultServer(lambda n, k, a: "500" if a == 0 else "ok") as s:
        monkeypatch.setenv("OPENAI_BASE_URL", s.url)            # evaluate reads the endpoint from here
        mp = pytest.MonkeyPatch()
        rec = Recorder(mp)
        try:
            rc1 = main(["locate", str(clips / "c0"), "--out", str(tmp_path / "loc"), "--vlm", "openai:gpt-4o",
                        "--base-url", s.url, "--quiet"])
            rc2 = main(["evaluate", str(clips / "c1"), "--out", str(tmp_path / "ev"), "--vlm", "openai:gpt-4o",
                        "--methods", "egoloc,tpivot", "--trials", "1"])
        finally:
            mp.undo()
        served = len(s.requests)
    assert rc1 == rc2 == 0
    capsys.readouterr()
    assert served >= 6 and rec.connects                         # the recorder saw the real traffic
    dests = {(str(a[0]), int(a[1])) for a in rec.connects if isinstance(a, tuple)}
    assert dests == {("127.0.0.1", s.port)}, dests
    assert not [a for a in rec.connects if not isinstance(a, tuple)]   # no unix sockets either
    assert set(rec.lookups) <= {"127.0.0.1"}, set(rec.lookups)
    assert scan([tmp_path / "loc", tmp_path / "ev", Path(os.environ["EGOLOC_CACHE"])], SECRET) == []


def test_the_key_comes_from_the_environment_or_a_named_env_file_only(clips, tmp_path, monkeypatch, capsys):
    stray = "sk-stray-DOTENV-789"
    for d in (tmp_path / "home", tmp_path / "cwd", clips / "c0"):
        d.mkdir(exist_ok=True)
    for d in (tmp_path / "home", tmp_path / "cwd"):
        (d / ".env").write_text(f"OPENAI_API_KEY={stray}\n")
    (clips / "c0" / ".env").write_text(f"OPENAI_API_KEY={stray}\n")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.chdir(tmp_path / "cwd")
    for k, v in KNOBS.items():
        monkeypatch.setenv(k, v)
    from egoloc.vlm import VLMClient, default_vlm_spec, make_backend

    try:
        # no key in the environment: .env files lying around are not read
        assert default_vlm_spec() == "heuristic"
        with FaultServer("ok") as s:
            assert main(["locate", str(clips / "c0"), "--out", str(tmp_path / "o1"), "--vlm", "openai:gpt-4o",
                         "--base-url", s.url, "--quiet", "--no-report"]) == 0
            sent = {r["authorization"] for r in s.requests}
        assert sent == {"Bearer not-needed"}                         # a keyless local server, not the stray key

        named = tmp_path / "secrets" / "egoloc.env"
        named.parent.mkdir()
        named.write_text(f"# the user's file\nexport OPENAI_API_KEY='{SECRET}'\n")
        assert default_vlm_spec(named) == "openai:gpt-4o"
        with FaultServer("ok") as s:
            c = VLMClient(make_backend("openai:gpt-4o", base_url=s.url, env_file=named), cache_dir=tmp_path / "vc")
            assert c.choose_tile("contact", b"\x89PNG-not-really", [1, 2, 3, 4]).ok
            monkeypatch.setenv("OPENAI_API_KEY", "sk-env-WINS-000")     # the environment wins over the file
            c2 = VLMClient(make_backend("openai:gpt-4o", base_url=s.url, env_file=named), use_cache=False)
            assert c2.choose_tile("contact", b"\x89PNG-other", [1, 2, 3, 4]).ok
            sent = [r["authorization"] for r in s.requests]
        assert sent == [f"Bearer {SECRET}", "Bearer sk-env-WINS-000"]
        assert scan([tmp_path / "vc", tmp_path / "o1"], SECRET) == []
    finally:
        (clips / "c0" / ".env").unlink()
    capsys.readouterr()


# ---- every echo shape, every status: scrubbed before anything parses, stores or shows it -------

ECHO_KEY = "sk-proj-Qm3vT9wLx2Zq8Rk7Jc4Y"


def pieces(key: str) -> list[str]:
    """What must never appear: the key, its tail (last 4 and 8 characters), a middle stretch,
    its base64 form (raw and as HTTP Basic credentials)."""
    return [key, key[-4:], key[-8:], key[8:20], base64.b64encode(key.encode()).decode(),
            base64.b64encode(f"user:{key}".encode()).decode()[:-4]]


SHAPES = {
    "raw": lambda k: k,
    "bearer": lambda k: f"Bearer {k}",
    "masked like the OpenAI API": lambda k: f"{k[:5]}{'*' * 20}{k[-4:]}",
    "tail only": lambda k: f"...{k[-4:]}",
    "last eight": lambda k: f"key ending in {k[-8:]}",
    "middle": lambda k: f"part {k[8:20]} of it",
    "json-quoted": lambda k: json.dumps({"authorization": f"Bearer {k}"}),
    "base64": lambda k: base64.b64encode(k.encode()).decode(),
    "basic credentials": lambda k: "Basic " + base64.b64encode(f"user:{k}".encode()).decode(),
    "url": lambda k: f"https://proxy.example/?api_key={k}&x=1",
    "twice, glued": lambda k: k + k,
}
STATUSES = (200, 400, 401, 403, 429, 500, 503)


@pytest.mark.parametrize("status", STATUSES)
@pytest.mark.parametrize("shape", sorted(SHAPES))
def test_no_echo_shape_survives_in_any_reply(shape, status, tmp_path, monkeypatch, capfd):
    monkeypatch.setenv("OPENAI_API_KEY", ECHO_KEY)
    echo = SHAPES[shape](ECHO_KEY)
    if status == 200:
        reply = completion(f"Request authorised with {echo}. Answer: 2")
    elif status == 503:                            # a gateway's HTML page, not JSON
        reply = Reply(status=status, body=f"<html><p>upstream: {echo}</p></html>", headers={"x-echo": echo})
    else:
        reply = error(status, f"Incorrect API key provided: {echo}", {"retry-after": "0", "x-echo": echo})
    with FakeOpenAI([reply]) as s:
        c = VLMClient(make_backend("openai:gpt-4o", base_url=s.url), cache_dir=tmp_path / "vc", max_retries=1,
                      sleep=lambda d: None)
        a = c.choose_tile("contact", b"\x89PNG-echo", [1, 2, 3, 4])
        st = c.judge_state("contact", b"\x89PNG-echo", 3)
    assert s.requests[0]["headers"]["authorization"] == f"Bearer {ECHO_KEY}"     # the key did travel
    if status == 200:
        assert a.ok and a.tile == 2 and "***" in a.raw, a
    else:
        assert not a.ok and f"HTTP {status}" in a.error and ("***" in a.error or status == 503), a
    seen = repr(a) + repr(st) + "".join(p.read_text() for p in (tmp_path / "vc").rglob("*.json"))
    out, err = capfd.readouterr()
    for piece in pieces(ECHO_KEY):
        assert piece not in seen + out + err, (piece, seen[:500])


def _every_echo(question: int, attempt: int) -> str:
    """Question k's first attempt gets echo shape k (mod their number), the retry is answered:
    every shape is served in one run, by question order (no hash luck)."""
    from _fault_server import ECHO

    return ECHO[question % len(ECHO)] if attempt == 0 else "ok"


def scan_pieces(paths: list[Path], key: str, extra: bytes = b"") -> list[str]:
    """Files (and `extra` output) holding any piece of the key: the 4-character tail is looked
    for in text files only (by chance it turns up in a few MB of image bytes). Text files are also
    read decoded (JSON and percent escapes, NFKC, without spaces or zero-width characters), so a
    disguised key is found too."""
    from egoloc.vlm.redact import normal_form

    hits = []
    text_suffixes = {".json", ".html", ".csv", ".log", ".txt", ".md", ".svg"}
    for root in paths:
        for p in [p for p in root.rglob("*") if p.is_file()]:
            data = p.read_bytes()
            ps = pieces(key) if p.suffix in text_suffixes else [x for x in pieces(key) if len(x) >= 8]
            if p.suffix in text_suffixes:
                data += normal_form(data.decode("utf-8", "replace"))[0].encode()
            if any(x.encode() in data for x in ps):
                hits.append(str(p))
    if any(x.encode() in extra for x in pieces(key)):
        hits.append("<stdout/stderr>")
    return hits


def test_no_echo_shape_reaches_any_output_of_a_whole_run(clips, tmp_path):
    from _fault_server import ECHO

    out, cache = tmp_path / "out", tmp_path / "cache"
    env = dict(os.environ, OPENAI_API_KEY=ECHO_KEY, EGOLOC_CACHE=str(cache), OPENAI_LOG="debug",
               EGOLOC_DEBUG="", **KNOBS)
    with FaultServer(by_question(_every_echo)) as s:
        p = subprocess.run([*EGOLOC, "locate", str(clips), "--out", str(out), "--vlm", "openai:gpt-4o",
                            "--base-url", s.url, "--segment-mp4", "--trials", "2"], env=env, capture_output=True,
                           timeout=240)
        modes = s.modes()
    assert p.returncode in (0, 1), p.stderr[-3000:]
    assert b"Traceback" not in p.stderr
    assert set(ECHO) <= set(modes), modes                         # every shape was served
    results = "".join(r.read_text() for r in out.glob("*/result.json"))
    assert "Bearer ***" in results and "Answer: " in results       # the 200 echoes were kept, scrubbed
    assert (out / "report.html").exists() and list((cache / "vlm").rglob("*.json"))
    assert scan_pieces([out, cache], ECHO_KEY, p.stdout + p.stderr) == []
