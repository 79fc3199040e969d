"""The VLM endpoint and its settings, checked before any clip starts, and kept to while running:
malformed base URLs, bad EGOLOC_VLM_* values and an unusable EGOLOC_CACHE are one-line errors
(exit 2); an unreachable endpoint or Ray address fails within seconds, naming it without
credentials; a redirect to another origin is a failed call, never followed; a batch whose server
goes away stops instead of failing every clip slowly, and resumes with --skip-existing. Real
HTTP to local servers on ports the OS picks (a test below checks that no test names a port)."""
from __future__ import annotations

import base64
import json
import re
import socket
import threading
import time
from pathlib import Path

import pytest

from _fault_server import FaultServer
from batch_helpers import tiny_clip
from egoloc.runner import NOT_RUN, STOP_AFTER_UNREACHABLE, read_summary
from egoloc.cache import read_json
from egoloc.cli import main
from egoloc.errors import InputError
from egoloc.vlm import VLMClient, VLMRequest, make_backend
from egoloc.vlm.cache import request_key
from egoloc.vlm.endpoint import PROBE_TIMEOUT_S
from egoloc.vlm.prompts import build_prompt
from egoloc.vlm.redact import Scrubber
from vlm_server import FakeOpenAI, Reply, completion

SECRET = "sk-test-ENDPOINT-5150"
PNG = b"\x89PNG\r\n\x1a\n" + bytes(range(64))
FRAMES = [3, 4, 5, 6]
KNOBS = {"EGOLOC_VLM_TIMEOUT": "2", "EGOLOC_VLM_RETRIES": "1", "EGOLOC_VLM_BACKOFF": "0.01",
         "EGOLOC_VLM_MAX_BACKOFF": "0.05"}
REDIRECTS = (301, 302, 303, 307, 308)


@pytest.fixture
def env(monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", SECRET)
    for k, v in KNOBS.items():
        monkeypatch.setenv(k, v)


@pytest.fixture(scope="module")
def clips(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("endpoint-clips")
    for i in range(6):
        tiny_clip(root / f"t{i}", 70 + i)
    return root


def closed_port() -> int:
    """A port nothing listens on (the OS picks it, then it is closed again)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ConnectionCounter:
    """A TCP listener that counts every connection (any protocol) and closes it."""

    def __init__(self):
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(16)
        self.port = self.sock.getsockname()[1]
        self.connections = 0
        self._stop = False
        self.thread = threading.Thread(target=self._accept, daemon=True)

    def _accept(self):
        while not self._stop:
            try:
                c, _ = self.sock.accept()
            except OSError:
                return
            self.connections += 1
            c.close()

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self._stop = True
        self.sock.close()


def one_line_error(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("egoloc: error: "), err[-2000:]
    assert "Traceback" not in err and "internal error" not in err
    return lines[0]


# ---- redirects -------------------------------------------------------------------------------

def _targets(counter_port: int, server_port: int) -> dict[str, str]:
    return {"other port": f"http://127.0.0.1:{counter_port}/v1/chat/completions",
            "other host": f"http://localhost:{server_port}/v1/chat/completions",
            "other scheme": f"https://127.0.0.1:{server_port}/v1/chat/completions",
            "relative, other authority": f"//127.0.0.2:{counter_port}/v1/chat/completions"}


@pytest.mark.parametrize("code", REDIRECTS)
@pytest.mark.parametrize("where", ["other port", "other host", "other scheme", "relative, other authority"])
def test_a_redirect_to_another_origin_is_a_failed_call_never_followed(code, where, env, tmp_path):
    with ConnectionCounter() as other:
        box: dict = {}
        with FakeOpenAI(responder=lambda body: Reply(status=code, headers={"location": box["to"]})) as s:
            box["to"] = _targets(other.port, s.port)[where]
            c = VLMClient(make_backend("openai:gpt-4o", base_url=s.url), cache_dir=tmp_path / "c",
                          sleep=lambda d: None)
            a = c.choose_tile("contact", PNG, FRAMES)
            posts = len(s.requests)
        time.sleep(0.05)
        reached = other.connections
    assert not a.ok and f"refused a redirect (HTTP {code}) from http://127.0.0.1:{s.port}" in a.error, a.error
    shown = {"other port": f"http://127.0.0.1:{other.port}", "other host": f"http://localhost:{s.port}",
             "other scheme": f"https://127.0.0.1:{s.port}",
             "relative, other authority": f"http://127.0.0.2:{other.port}"}[where]
    assert shown in a.error, a.error
    assert posts == 1 and c.stats.retries == 0 and c.stats.calls == 1      # a permanent failure: no retry storm
    assert reached == 0                                                    # nothing went to the other origin
    assert not list((tmp_path / "c").rglob("*.json")) if (tmp_path / "c").exists() else True


def test_a_redirect_within_the_endpoint_is_followed(env, tmp_path):
    with FakeOpenAI() as s:
        s.script = [Reply(status=307, headers={"location": f"{s.url}/chat/completions?moved=1"}), completion("2")]
        c = VLMClient(make_backend("openai:gpt-4o", base_url=s.url), cache_dir=tmp_path / "c")
        a = c.choose_tile("contact", PNG, FRAMES)
    assert a.ok and a.tile == 2, a.error
    assert [r["path"] for r in s.requests] == ["/v1/chat/completions", "/v1/chat/completions?moved=1"]


def test_too_many_redirects_within_the_endpoint_is_one_failed_call(env, tmp_path):
    with FakeOpenAI() as s:
        s.script = [Reply(status=307, headers={"location": f"{s.url}/chat/completions"})]
        c = VLMClient(make_backend("openai:gpt-4o", base_url=s.url), cache_dir=tmp_path / "c", sleep=lambda d: None)
        a = c.choose_tile("contact", PNG, FRAMES)
    assert not a.ok and "too many redirects" in a.error and c.stats.calls == 1


@pytest.mark.parametrize("code", [307, 301])
def test_locate_against_a_redirecting_endpoint_records_the_failure(code, clips, env, tmp_path, capsys):
    out = tmp_path / "out"
    with ConnectionCounter() as other:
        with FakeOpenAI(responder=lambda body: Reply(status=code, headers={
                "location": f"http://127.0.0.1:{other.port}/v1/chat/completions"})) as s:
            rc = main(["locate", str(clips / "t0"), "--out", str(out), "--vlm", "openai:gpt-4o",
                       "--base-url", s.url, "--quiet"])
            posts = len(s.requests)
        time.sleep(0.05)
        reached = other.connections
    capsys.readouterr()
    assert rc == 1 and reached == 0
    res = read_json(out / "result.json")
    st = res["vlm_stats"]
    assert res["status"] == "error" and st["calls"] == st["questions"] == posts and st["retries"] == 0
    errs = [r["error"] for t in res["trials"] for r in t["rounds"] if r.get("error")]
    assert errs and all(f"to another origin, http://127.0.0.1:{other.port}" in e for e in errs), errs
    assert res["provenance"]["vlm"]["endpoint"] == s.url


# ---- base URL, EGOLOC_VLM_*, EGOLOC_CACHE: one line, exit 2, before any clip -----------------

BAD_URLS = ["http://a:b@[::1/v1", "not a url", "file:///etc/passwd", "http://127.0.0.1:99999/v1",
            "ftp://example.com/v1", "ws://127.0.0.1/v1", "http:///v1", "http://:80/v1", "localhost:65536/v1",
            "127.0.0.1/v1", "javascript:alert(1)", "data:text/plain,hi", "http://h:-1/v1", "http://h:abc/v1",
            "http://h:0/v1", "http://[::1/v1", "http://exa mple.com/v1", " http://127.0.0.1/v1", "http://h/\nv1",
            "", "//127.0.0.1/v1"]


@pytest.mark.parametrize("url", BAD_URLS)
def test_a_malformed_base_url_is_one_line_before_any_clip(url, clips, env, tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["locate", str(clips / "t0"), "--out", str(out), "--vlm", "openai:gpt-4o", "--base-url", url])
    line = one_line_error(capsys.readouterr().err)
    assert rc == 2 and "--base-url" in line and not out.exists()


@pytest.mark.parametrize("url", ["http://user:hunter22@[::1/v1", "file://user:hunter22@host/x",
                                 "http://user:hunter22@127.0.0.1:99999/v1"])
def test_the_error_about_a_base_url_never_shows_its_password(url, clips, env, tmp_path, capsys):
    rc = main(["locate", str(clips / "t0"), "--out", str(tmp_path / "o"), "--vlm", "openai:gpt-4o", "--base-url", url])
    line = one_line_error(capsys.readouterr().err)
    assert rc == 2 and "hunter22" not in line


def test_base_urls_from_the_environment_are_checked_too(clips, env, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("OPENAI_BASE_URL", "file:///etc/passwd")
    rc = main(["evaluate", str(clips / "t0"), "--out", str(tmp_path / "ev"), "--vlm", "openai:gpt-4o", "--trials", "1"])
    assert rc == 2 and "OPENAI_BASE_URL" in one_line_error(capsys.readouterr().err)
    monkeypatch.delenv("OPENAI_BASE_URL")
    monkeypatch.setenv("AZURE_OPENAI_API_KEY", SECRET)
    for bad in ("not a url", "http://a:b@[::1", "gopher://x"):
        monkeypatch.setenv("AZURE_OPENAI_ENDPOINT", bad)
        with pytest.raises(InputError, match="AZURE_OPENAI_ENDPOINT"):
            make_backend("azure:dep")


def test_the_missing_key_message_names_no_option_that_does_not_exist(monkeypatch):
    with pytest.raises(InputError) as e:
        make_backend("openai:gpt-4o")
    assert "OPENAI_API_KEY" in str(e.value) and ".env" not in str(e.value) and "--base-url" in str(e.value)


BAD_NUMBERS = ["-1", "abc", "nan", "inf", "-inf", "1e999", "0x10", "--3", "1,5", "many"]
SETTINGS = ["EGOLOC_VLM_RETRIES", "EGOLOC_VLM_BACKOFF", "EGOLOC_VLM_MAX_BACKOFF", "EGOLOC_VLM_TIMEOUT",
            "EGOLOC_VLM_DEADLINE", "EGOLOC_VLM_MAX_BYTES"]
EXTRA_BAD = [("EGOLOC_VLM_RETRIES", "1.5"), ("EGOLOC_VLM_RETRIES", "1000"), ("EGOLOC_VLM_TIMEOUT", "0"),
             ("EGOLOC_VLM_TIMEOUT", "-0.5"), ("EGOLOC_VLM_TIMEOUT", "1e-400"), ("EGOLOC_VLM_BACKOFF", "1e9"),
             ("EGOLOC_VLM_DEADLINE", "1e9"), ("EGOLOC_VLM_MAX_BYTES", "0"), ("EGOLOC_VLM_MAX_BYTES", "1.5"),
             ("EGOLOC_VLM_MAX_BYTES", str(2 << 30))]


@pytest.mark.parametrize("name,value", [(n, v) for n in SETTINGS for v in BAD_NUMBERS] + EXTRA_BAD)
def test_a_bad_vlm_setting_is_one_line_before_any_clip(name, value, clips, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(name, value)
    out = tmp_path / "out"
    rc = main(["locate", str(clips / "t0"), "--out", str(out), "--vlm", "sim"])   # whatever the backend
    line = one_line_error(capsys.readouterr().err)
    assert rc == 2 and name in line and not out.exists()


def test_a_bad_vlm_setting_stops_evaluate_too(clips, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("EGOLOC_VLM_RETRIES", "-1")
    rc = main(["evaluate", str(clips / "t0"), "--out", str(tmp_path / "ev"), "--vlm", "sim", "--trials", "1"])
    assert rc == 2 and "EGOLOC_VLM_RETRIES" in one_line_error(capsys.readouterr().err)


def test_good_vlm_settings_pass(clips, tmp_path, monkeypatch, capsys):
    for name, value in (("EGOLOC_VLM_RETRIES", "0"), ("EGOLOC_VLM_BACKOFF", "0"), ("EGOLOC_VLM_MAX_BACKOFF", "2.5"),
                        ("EGOLOC_VLM_TIMEOUT", " 30 "), ("EGOLOC_VLM_DEADLINE", "0"),
                        ("EGOLOC_VLM_MAX_BYTES", "65536")):
        monkeypatch.setenv(name, value)
    rc = main(["locate", str(clips / "t0"), "--out", str(tmp_path / "out"), "--vlm", "sim", "--quiet", "--no-report"])
    assert rc == 0, capsys.readouterr().err


def _unusable_caches(tmp_path: Path) -> dict[str, Path]:
    f = tmp_path / "a-file"
    f.write_text("x")
    return {"a file": f, "under a file": f / "cache", "under /proc": Path("/proc/self/egoloc-cache")}


@pytest.mark.parametrize("kind", ["a file", "under a file", "under /proc", "read-only"])
@pytest.mark.parametrize("command", ["locate", "evaluate", "track"])
def test_an_unusable_cache_directory_is_one_line_before_any_work(kind, command, clips, tmp_path, monkeypatch,
                                                                capsys):
    import os

    if kind == "read-only":
        if os.geteuid() == 0:
            pytest.skip("root writes into read-only directories")
        cache = tmp_path / "ro"
        cache.mkdir()
        cache.chmod(0o500)
    else:
        cache = _unusable_caches(tmp_path)[kind]
    monkeypatch.setenv("EGOLOC_CACHE", str(cache))
    out = tmp_path / "out"
    args = {"locate": ["locate", str(clips / "t0"), "--out", str(out), "--vlm", "sim"],
            "evaluate": ["evaluate", str(clips / "t0"), "--out", str(out), "--vlm", "sim", "--trials", "1"],
            "track": ["track", str(clips / "t0"), "--out", str(out)]}[command]
    rc = main(args)
    line = one_line_error(capsys.readouterr().err)
    assert rc == 2 and "EGOLOC_CACHE" in line and not out.exists()


@pytest.mark.parametrize("stored", ["[1, 2]", '"x"', "{}", "null", "3", "true", '{"format": 1}',
                                    '{"format": 1, "text": 3}', '{"format": 1, "text": ["3"]}',
                                    '{"format": 1, "text": "3", "prompt_tokens": "many"}',
                                    '{"format": 1, "text": "3", "latency_s": [1]}',
                                    '{"format": 1, "text": "3", "reasked": "yes"}', '{"format": "1", "text": "3"}',
                                    "[" * 100000 + "]" * 100000])
def test_a_cache_entry_of_the_wrong_shape_is_a_miss(stored, env, tmp_path):
    with FakeOpenAI([completion("2")]) as s:
        c = VLMClient(make_backend("openai:gpt-4o", base_url=s.url), cache_dir=tmp_path / "c")
        req = VLMRequest(kind="tile", event="contact", prompt=build_prompt("tile", "contact", len(FRAMES)),
                         image_png=PNG, frames=tuple(FRAMES), trial=0)
        path = c.cache.path(request_key(c.backend, req))
        path.parent.mkdir(parents=True)
        path.write_text(stored)
        a = c.choose_tile("contact", PNG, FRAMES)
    assert a.ok and a.tile == 2 and not a.cached and len(s.requests) == 1
    assert json.loads(path.read_text())["text"] == "2"                 # rewritten by the answer


# ---- the endpoint is checked once, up front ---------------------------------------------------

def test_an_unreachable_endpoint_fails_in_seconds_naming_it_without_credentials(clips, env, tmp_path, capsys):
    port = closed_port()
    url = f"http://user:hunter22@127.0.0.1:{port}/v1"
    for command in (["locate", str(clips), "--out", str(tmp_path / "out"), "--base-url", url],
                    ["locate", str(clips / "t0"), "--out", str(tmp_path / "out1"), "--base-url", url, "--jobs", "2"]):
        t0 = time.perf_counter()
        rc = main([*command, "--vlm", "openai:gpt-4o"])
        wall = time.perf_counter() - t0
        line = one_line_error(capsys.readouterr().err)
        assert rc == 2 and wall < 5 * PROBE_TIMEOUT_S, (rc, wall)
        assert f"http://127.0.0.1:{port}/v1" in line and "hunter22" not in line and "user" not in line
        assert not (tmp_path / "out").exists() and not (tmp_path / "out1").exists()


def test_an_unreachable_endpoint_stops_evaluate_before_any_job(clips, env, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("OPENAI_BASE_URL", f"http://127.0.0.1:{closed_port()}/v1")
    t0 = time.perf_counter()
    rc = main(["evaluate", str(clips / "t0"), "--out", str(tmp_path / "ev"), "--vlm", "openai:gpt-4o", "--trials", "1"])
    assert rc == 2 and time.perf_counter() - t0 < 5 * PROBE_TIMEOUT_S
    assert "cannot reach the VLM endpoint" in one_line_error(capsys.readouterr().err)
    assert not (tmp_path / "ev" / "runs").exists()


def test_a_name_that_does_not_resolve_fails_in_seconds(clips, env, tmp_path, capsys):
    t0 = time.perf_counter()
    rc = main(["locate", str(clips / "t0"), "--out", str(tmp_path / "out"), "--vlm", "openai:gpt-4o",
               "--base-url", "http://no-such-host.invalid/v1"])
    line = one_line_error(capsys.readouterr().err)
    assert rc == 2 and time.perf_counter() - t0 < 5 * PROBE_TIMEOUT_S + 10   # + name resolution
    assert "http://no-such-host.invalid/v1" in line


def test_the_check_is_one_cheap_request_and_any_http_answer_passes(clips, env, tmp_path, capsys):
    """The fault server answers the check with 404: reachable, so the run goes on (and the
    check is one GET, no retries)."""
    with FaultServer("ok") as s:
        rc = main(["locate", str(clips / "t0"), "--out", str(tmp_path / "out"), "--vlm", "openai:gpt-4o",
                   "--base-url", s.url, "--quiet", "--no-report"])
        gets = [r for r in s.requests if r["method"] == "GET"]
    assert rc == 0, capsys.readouterr().err
    assert len(gets) == 1 and gets[0]["path"] == "/v1/models"


# ---- a batch whose server goes away stops, and resumes ---------------------------------------

def test_a_batch_stops_after_consecutive_unreachable_clips_and_resumes(clips, env, tmp_path, capsys):
    out = tmp_path / "out"
    args = ["locate", str(clips), "--out", str(out), "--vlm", "openai:gpt-4o", "--no-report", "--quiet"]
    with FaultServer("drop") as s:       # answers the check, then drops every chat connection
        t0 = time.perf_counter()
        rc = main([*args, "--base-url", s.url])
        wall = time.perf_counter() - t0
        posts = len(s.posts())
    cap = capsys.readouterr()
    assert rc == 1 and wall < 60
    stops = [ln for ln in cap.err.splitlines() if "stopped:" in ln]
    assert len(stops) == 1 and f"{STOP_AFTER_UNREACHABLE} clips in a row could not reach the VLM endpoint" in stops[0]
    assert s.url in stops[0] and "--skip-existing" in stops[0]
    rows = {r["clip"]: r for r in read_summary(out / "summary.csv")}
    assert len(rows) == 6
    failed = [c for c, r in rows.items() if r["status"] == "error"]
    not_run = [c for c, r in rows.items() if r["status"] == NOT_RUN]
    assert len(failed) == STOP_AFTER_UNREACHABLE and len(not_run) == 6 - STOP_AFTER_UNREACHABLE
    assert all(not (out / c).exists() for c in not_run)              # never started: nothing written
    assert posts >= 2 * STOP_AFTER_UNREACHABLE
    assert f"{NOT_RUN}" in cap.out
    log = (out / "batch.log").read_text()
    assert log.count(f"action={NOT_RUN}") == len(not_run)

    with FaultServer("ok") as s2:
        rc2 = main([*args, "--base-url", s2.url, "--skip-existing"])
    capsys.readouterr()
    assert rc2 == 0
    rows = read_summary(out / "summary.csv")
    assert sorted(r["status"] for r in rows) != [] and all(r["status"] != NOT_RUN for r in rows)
    assert all(r["status"] in ("ok", "no_contact", "no_separation") for r in rows), rows


def test_a_parallel_batch_stops_too(env, tmp_path, capsys):
    clips = tmp_path / "clips"
    for i in range(12):
        tiny_clip(clips / f"p{i:02d}", 90 + i)
    out = tmp_path / "out"
    args = ["locate", str(clips), "--out", str(out), "--vlm", "openai:gpt-4o", "--no-report", "--quiet",
            "--jobs", "2"]
    with FaultServer("drop") as s:
        rc = main([*args, "--base-url", s.url])
    cap = capsys.readouterr()
    assert rc == 1 and "stopped:" in cap.err, cap.err[-2000:]
    rows = read_summary(out / "summary.csv")
    statuses = [r["status"] for r in rows]
    assert len(rows) == 12 and set(statuses) == {"error", NOT_RUN}
    assert statuses.count("error") >= STOP_AFTER_UNREACHABLE and statuses.count(NOT_RUN) >= 1
    assert all(not (out / r["clip"]).exists() for r in rows if r["status"] == NOT_RUN)


def test_a_single_unreachable_clip_is_just_a_failed_clip(clips, env, tmp_path, capsys):
    with FaultServer("drop") as s:
        rc = main(["locate", str(clips / "t0"), "--out", str(tmp_path / "o"), "--vlm", "openai:gpt-4o",
                   "--base-url", s.url, "--quiet", "--no-report"])
    capsys.readouterr()
    res = read_json(tmp_path / "o" / "result.json")
    assert rc == 1 and res["status"] == "error" and res["vlm_stats"]["connection_failures"] == res["vlm_stats"]["calls"]
    errs = [r["error"] for t in res["trials"] for r in t["rounds"] if r.get("error")]
    assert errs and all(f"(endpoint {s.url})" in e for e in errs), errs


# ---- Ray ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("address", ["127.0.0.1:{port}", "ray://127.0.0.1:{port}", "no-such-host.invalid:6379",
                                     "just-a-name", "127.0.0.1:99999", "[::1"])
def test_an_unreachable_ray_address_fails_in_seconds(address, clips, tmp_path, capsys):
    pytest.importorskip("ray")
    address = address.format(port=closed_port())
    t0 = time.perf_counter()
    rc = main(["locate", str(clips / "t0"), "--out", str(tmp_path / "o"), "--vlm", "sim", "--executor", "ray",
               "--ray-address", address])
    wall = time.perf_counter() - t0
    line = one_line_error(capsys.readouterr().err)
    assert rc == 2 and wall < 30 and "--ray-address" in line, (rc, wall, line)
    assert not (tmp_path / "o" / "result.json").exists()


# ---- the test corpus itself -------------------------------------------------------------------

def test_no_test_names_a_fixed_port():
    """Servers bind port 0 and tests use the port the OS gave; a literal port would collide
    with whatever else runs on the machine (ports outside 1-65535 are bad-input cases)."""
    pattern = re.compile(r"(?:127\.0\.0\.1|localhost|0\.0\.0\.0|\[::1\]):(\d+)|\bport\s*=\s*(\d+)")
    hits = []
    for f in sorted(Path(__file__).parent.glob("*.py")):
        for n, line in enumerate(f.read_text().splitlines(), 1):
            for m in pattern.finditer(line):
                port = int(m.group(1) or m.group(2))
                if 1 <= port <= 65535:
                    hits.append(f"{f.name}:{n}: {line.strip()}")
    assert hits == [], hits


@pytest.mark.parametrize("port", range(1024, 65536, 997))
def test_port_numbers_survive_scrubbing(port):
    """Four hex digits of the key ("2d45" .. "3530") also occur in port numbers: only the plain key's
    pieces are masked at 4 characters, its encoded forms from 8 on."""
    scrub = Scrubber([SECRET])
    text = f"refused a redirect from http://127.0.0.1:{port}/v1 after 4 retries"
    assert scrub(text) == text


def test_scrubber_fragment_bounds():
    scrub = Scrubber([SECRET])
    hexed = SECRET.encode().hex()
    b64 = base64.b64encode(("user:" + SECRET).encode()).decode()
    for leak in (SECRET, SECRET[-4:], SECRET[3:9], hexed, hexed[10:18], hexed.upper()[:8], b64, b64[8:16]):
        assert "***" in scrub(f"x {leak} y") and leak not in scrub(f"x {leak} y"), leak
    assert scrub(f"x {hexed[10:17]} y") == f"x {hexed[10:17]} y"       # 7 hex digits: 3.5 key characters


# ---- evaluate takes the server flags of locate -----------------------------------------------

def test_evaluate_asks_the_server_of_base_url(clips, env, tmp_path, capsys):
    with FaultServer("ok") as s:
        rc = main(["evaluate", str(clips / "t0"), "--out", str(tmp_path / "ev"), "--vlm", "openai:gpt-4o",
                   "--base-url", s.url, "--timeout", "5", "--methods", "greedy", "--trials", "1", "--quiet"])
        posts = [r for r in s.requests if r["method"] == "POST"]
    assert rc == 0, capsys.readouterr().err
    assert posts and all(r["path"] == "/v1/chat/completions" for r in posts)
    m = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert m["methods"]["greedy"]["vlm_calls_per_video"]["mean"] == len(posts)


def test_evaluate_refuses_server_flags_it_cannot_use(clips, env, tmp_path, capsys):
    closed = f"http://127.0.0.1:{closed_port()}/v1"
    for extra, says in ((["--vlm", "heuristic", "--timeout", "5"], "--timeout applies to the"),
                        (["--vlm", "openai:gpt-4o", "--base-url", closed, "--timeout", "-1"], "must be more than 0"),
                        (["--vlm", "openai:gpt-4o", "--base-url", closed], "cannot reach the VLM endpoint"),
                        (["--vlm", "sim", "--ray-address", "x:1"], "--ray-address needs --executor ray"),
                        (["--vlm", "sim", "--jobs", "0"], "--jobs must be at least 1")):
        rc = main(["evaluate", str(clips / "t0"), "--out", str(tmp_path / "ev"), *extra])
        assert rc == 2, extra
        assert says in one_line_error(capsys.readouterr().err), extra
    assert not (tmp_path / "ev" / "runs").exists()
