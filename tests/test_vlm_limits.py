"""Each VLM request is bounded in time and size, and no disguise of the key is kept.

Against the fault server (tests/_fault_server.py) on loopback, with the real openai client:
the key echoed percent-encoded, in 3-character chunks, in fullwidth letters and with zero-width
spaces; a chunked body without end; a 64 MB body; a slow drip in the body and in the headers.
Each is a failed call under the normal retry policy (or an answer, scrubbed), never a hang, a
crash or a stored copy. Whole clips against the endless and dripping servers end within the
deadline times the attempts, with about the memory of a run against a healthy server. A key an
HTTP header cannot carry is one line and exit 2 before any request."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from egoloc_command import EGOLOC
from _fault_server import DISGUISED, FaultServer, by_question, disguise
from egoloc.cli import main
from egoloc.vlm import VLMClient, make_backend
from egoloc.vlm.cache import FORMAT, ResponseCache, request_key
from egoloc.vlm.redact import KEPT_CHARS, Scrubber, kept_text, normal_form

KEY = "sk-proj-Qm3vT9wLx2Zq8Rk7Jc4Y"
DISGUISES = ("percent", "chunks", "fullwidth", "zero_width")
KNOBS = {"EGOLOC_VLM_TIMEOUT": "2", "EGOLOC_VLM_RETRIES": "1", "EGOLOC_VLM_BACKOFF": "0.01",
         "EGOLOC_VLM_MAX_BACKOFF": "0.05"}
DEADLINE_S = 4.0            # the default: twice EGOLOC_VLM_TIMEOUT


def pieces(key: str) -> list[str]:
    return [key, key[-4:], key[-8:], key[8:20]]


def leaks(text: str, key: str = KEY) -> list[str]:
    """The pieces of the key in `text` or in any decoding of it (escapes, NFKC, no spaces)."""
    norm = normal_form(text)[0]
    return [p for p in pieces(key) if p in text or p in norm]


@pytest.fixture
def knobs(monkeypatch, tmp_path):
    monkeypatch.setenv("OPENAI_API_KEY", KEY)
    monkeypatch.setenv("EGOLOC_CACHE", str(tmp_path / "cache"))
    for k, v in KNOBS.items():
        monkeypatch.setenv(k, v)
    for k in ("EGOLOC_VLM_DEADLINE", "EGOLOC_VLM_MAX_BYTES"):
        monkeypatch.delenv(k, raising=False)


def client(url: str, tmp_path: Path, **kw) -> VLMClient:
    return VLMClient(make_backend("openai:gpt-4o", base_url=url), cache_dir=tmp_path / "vc", sleep=lambda d: None,
                     **kw)


# ---- the scrubber sees through disguises; what is kept is short ---------------------------------

@pytest.mark.parametrize("how", DISGUISES + ("backslash", "double percent"))
def test_the_scrubber_masks_every_disguise_and_keeps_the_rest_readable(how):
    if how == "backslash":
        shown = "".join(f"\\x{b:02x}" for b in KEY.encode())
    elif how == "double percent":
        shown = "".join(f"%25{b:02X}" for b in KEY.encode())
    else:
        shown = disguise(KEY, how)
    assert KEY not in shown and leaks(shown)            # a disguise, and one that decodes to the key
    out = Scrubber([KEY])(f"Request authorised with {shown}. Answer: 2")
    assert out == "Request authorised with ***. Answer: 2", out
    assert leaks(out) == []


def test_text_without_the_key_is_left_alone():
    s = Scrubber([KEY])
    for text in ("The answer is 3.", "Yes, the hand touches the cup.", "100% sure: tile 4", "a\\nb %zz \u200b end",
                 "ｆｕｌｌｗｉｄｔｈ ３"):
        assert s(text) == text


def test_kept_text_is_scrubbed_and_short():
    text = "x" * 5000 + disguise(KEY, "chunks")
    for t in (text, disguise(KEY, "percent") + "y" * 5000):
        k = kept_text(t, Scrubber([KEY]))
        assert len(k) <= KEPT_CHARS and leaks(k) == []
    assert kept_text("Yes.", None) == "Yes."


# ---- disguised echoes through the real client: answered, scrubbed, never cached whole -------------

@pytest.mark.parametrize("how", DISGUISES)
def test_a_disguised_echo_in_a_normal_answer_is_scrubbed_everywhere(how, knobs, tmp_path, capfd):
    with FaultServer(f"200_{how}") as s:
        c = client(s.url, tmp_path)
        a = c.choose_tile("contact", b"\x89PNG-echo", [1, 2, 3, 4])
        st = c.judge_state("contact", b"\x89PNG-echo", 3)
        assert s.posts()[0]["authorization"] == f"Bearer {KEY}"        # the key did travel
    assert a.ok and 1 <= a.tile <= 4 and st.ok, (a, st)
    assert "***" in a.raw and "Answer:" in a.raw, a.raw
    entries = [json.loads(p.read_text()) for p in (tmp_path / "vc").rglob("*.json")]
    assert len(entries) == 2 and all(e["format"] == FORMAT and e["answer"] in ("1", "2", "3", "4", "Yes", "No")
                                     and len(e["text"]) <= KEPT_CHARS for e in entries), entries
    out, err = capfd.readouterr()
    seen = repr(a) + repr(st) + json.dumps(entries) + out + err
    assert leaks(seen) == [], seen[:800]
    # a second client replays both answers from the cache, without asking
    with FaultServer("500", port=s.port) as s2:                        # the cache is scoped to the endpoint
        c2 = client(s2.url, tmp_path)
        a2 = c2.choose_tile("contact", b"\x89PNG-echo", [1, 2, 3, 4])
        assert a2.cached and a2.tile == a.tile and not s2.posts()


def test_an_old_cache_entry_is_scrubbed_on_read_and_written_again(knobs, tmp_path):
    """A format-1 entry holds the whole reply; it still answers, and its file is rewritten short
    and scrubbed."""
    from egoloc.vlm.base import VLMRequest
    from egoloc.vlm.prompts import build_prompt

    with FaultServer("500") as s:
        c = client(s.url, tmp_path)
        req = VLMRequest(kind="tile", event="contact", prompt=build_prompt("tile", "contact", 4, None),
                         image_png=b"\x89PNG-old", frames=(1, 2, 3, 4))
        key = request_key(c.backend, req)
        path = ResponseCache(tmp_path / "vc").path(key)
        path.parent.mkdir(parents=True)
        old = {"format": 1, "text": "z" * 3000 + f" key {disguise(KEY, 'percent')} Answer: 3", "prompt_tokens": 9,
               "completion_tokens": 1, "latency_s": 0.1, "reasked": False, "created": 1.0}
        path.write_text(json.dumps(old))
        a = c.choose_tile("contact", b"\x89PNG-old", [1, 2, 3, 4])
        assert not s.posts()
    assert a.ok and a.cached and a.tile == 3 and leaks(a.raw) == [] and len(a.raw) <= KEPT_CHARS
    new = json.loads(path.read_text())
    assert new["format"] == FORMAT and new["answer"] == "3" and new["prompt_tokens"] == 9
    assert len(new["text"]) <= KEPT_CHARS and leaks(path.read_text()) == []


# ---- size and time: a breach is a failed call, retried as usual, in bounded time and memory ------

def _ask(url: str, tmp_path: Path):
    c = client(url, tmp_path, max_retries=1)
    t0 = time.perf_counter()
    a = c.choose_tile("contact", b"\x89PNG-limits", [1, 2, 3, 4])
    return a, time.perf_counter() - t0, c.stats


@pytest.mark.parametrize("mode,text", [("endless", "reply larger than 1048576 bytes"),
                                       ("big", "reply larger than 1048576 bytes"),
                                       ("drip_body", f"within the {DEADLINE_S:g} s deadline"),
                                       ("drip_headers", f"within the {DEADLINE_S:g} s deadline")])
def test_a_reply_too_big_or_too_slow_is_a_failed_call(mode, text, knobs, tmp_path):
    with FaultServer(mode, drip_s=0.2) as s:
        a, wall, st = _ask(s.url, tmp_path)
        posts = len(s.posts())
    assert not a.ok and text in a.error and "gave up after 2 attempts" in a.error, a
    assert posts == 2 and st.retries == 1 and st.connection_failures == 0
    assert wall < 2 * (DEADLINE_S + 1.0), wall
    assert not (tmp_path / "vc").exists() or not list((tmp_path / "vc").rglob("*.json"))


def test_the_limits_are_settings(knobs, tmp_path, monkeypatch):
    monkeypatch.setenv("EGOLOC_VLM_DEADLINE", "1")
    with FaultServer("drip_body", drip_s=0.1) as s:
        a, wall, _ = _ask(s.url, tmp_path)
    assert not a.ok and "within the 1 s deadline" in a.error and wall < 2 * 2.0, (a, wall)
    # a body larger than the default cap is read when the cap allows it; what is kept stays short
    monkeypatch.setenv("EGOLOC_VLM_MAX_BYTES", str(8 << 20))
    monkeypatch.setenv("EGOLOC_VLM_DEADLINE", "30")
    with FaultServer("big", big_bytes=4 << 20) as s:
        a, _, _ = _ask(s.url, tmp_path)
    assert a.ok and 1 <= a.tile <= 4 and len(a.raw) <= KEPT_CHARS, a.raw[:100]
    assert all(len(json.loads(p.read_text())["text"]) <= KEPT_CHARS for p in (tmp_path / "vc").rglob("*.json"))


def test_the_endpoint_check_keeps_its_deadline(knobs):
    """The pre-flight request: a drip is no answer (one line, within the probe's seconds); a
    reply past the size cap is an answer (the server is there)."""
    from egoloc.errors import InputError

    with FaultServer("ok", get_mode="drip_headers", drip_s=0.1) as s:
        b = make_backend("openai:gpt-4o", base_url=s.url)
        t0 = time.perf_counter()
        with pytest.raises(InputError, match="did not answer within 1 s"):
            b.check_endpoint(timeout_s=1.0)
        assert time.perf_counter() - t0 < 3.0
    with FaultServer("ok", get_mode="endless") as s:
        make_backend("openai:gpt-4o", base_url=s.url).check_endpoint(timeout_s=5.0)


def test_a_compressed_reply_is_refused(knobs, tmp_path):
    from vlm_server import FakeOpenAI, Reply, completion

    body = completion("3").body
    with FakeOpenAI([Reply(body=body, headers={"content-encoding": "gzip"})]) as s:
        a, _, _ = _ask(s.url, tmp_path)
        sent = s.requests[0]["headers"].get("accept-encoding")
    assert sent == "identity"
    assert not a.ok and "compressed reply" in a.error and "gave up" not in a.error, a     # not retried


# ---- whole clips: bounded in time and memory ------------------------------------------------------

@pytest.fixture(scope="module")
def clip(synth_factory, tmp_path_factory):
    root = tmp_path_factory.mktemp("limits-clip")
    return Path(shutil.copytree(synth_factory(seed=0, fps=10.0, duration_s=2.0), root / "c0"))


PEAK = ("import resource, subprocess, sys; p = subprocess.run(sys.argv[1:]); "
        "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, file=sys.stderr); sys.exit(p.returncode)")


def _locate(clip: Path, out: Path, server: FaultServer, env: dict) -> tuple[subprocess.CompletedProcess, float, int]:
    """One `egoloc locate` run: the process, its wall time, its peak RSS in MB."""
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", PEAK, *EGOLOC, "locate", str(clip), "--out", str(out),
                        "--vlm", "openai:gpt-4o", "--base-url", server.url, "--no-artifacts"],
                       env=env, capture_output=True, text=True, timeout=300)
    wall = time.perf_counter() - t0
    return p, wall, int(p.stderr.strip().splitlines()[-1]) // 1024


def test_a_clip_against_an_endless_or_dripping_server_ends_within_its_deadlines(clip, tmp_path):
    # a 1 s timeout, so the default deadline is 2 s: a byte every 0.5 s (the drips) never trips
    # the timeout between two reads, only the deadline
    env = {**os.environ, "OPENAI_API_KEY": KEY, "EGOLOC_CACHE": str(tmp_path / "cache"), **KNOBS,
           "EGOLOC_VLM_TIMEOUT": "1"}
    deadline_s = 2.0
    for k in ("EGOLOC_VLM_DEADLINE", "EGOLOC_VLM_MAX_BYTES"):
        env.pop(k, None)
    with FaultServer("ok") as s:                      # the baseline (and the track, cached for the others)
        p, _, base_mb = _locate(clip, tmp_path / "ok", s, env)
    assert p.returncode == 0, p.stderr[-2000:]
    for mode in ("endless", "drip_body", "drip_headers"):
        if (tmp_path / "cache" / "vlm").exists():
            shutil.rmtree(tmp_path / "cache" / "vlm")
        with FaultServer(mode) as s:
            p, wall, mb = _locate(clip, tmp_path / mode, s, env)
            posts = len(s.posts())
        assert p.returncode == 1 and "Traceback" not in p.stderr, (mode, p.stderr[-2000:])
        res = json.loads((tmp_path / mode / "result.json").read_text())
        st = res["vlm_stats"]
        assert res["status"] == "error" and st["failures"] == st["questions"] >= 1, (mode, st)
        assert st["calls"] == posts == 2 * st["questions"], (mode, st, posts)    # one retry each, no more
        # the deadline times the attempts, plus the run's own work (the track is cached)
        assert wall < 20 + posts * (deadline_s + 0.5), (mode, wall, posts)
        assert mb <= base_mb + 100, (mode, mb, base_mb)
        raws = [r.get("raw") or "" for t in res["trials"] for r in t["rounds"]]
        assert all(len(r) <= KEPT_CHARS for r in raws)


def test_a_64_mb_reply_is_not_stored(clip, tmp_path):
    """With the cap raised so that it is read, a 64 MB answer leaves a result.json of a few kB."""
    env = dict(os.environ, OPENAI_API_KEY=KEY, EGOLOC_CACHE=str(tmp_path / "cache"), **KNOBS,
               EGOLOC_VLM_MAX_BYTES=str(80 << 20), EGOLOC_VLM_DEADLINE="60")
    with FaultServer("big") as s:
        p, _, _ = _locate(clip, tmp_path / "out", s, env)
    assert p.returncode in (0, 1) and "Traceback" not in p.stderr, p.stderr[-2000:]
    res = tmp_path / "out" / "result.json"
    assert res.stat().st_size < 200_000, res.stat().st_size
    sizes = [p.stat().st_size for p in (tmp_path / "cache" / "vlm").rglob("*.json")]
    assert sizes and max(sizes) < 2000, sizes


def test_no_disguised_echo_reaches_any_output_of_a_whole_run(synth_factory, tmp_path):
    """Every question answered with the key quoted in one of the disguises (by question order):
    result.json, report.html, summary.csv and the cache hold no piece of it, read decoded too."""
    from test_secrets import scan_pieces

    clips = tmp_path / "clips"
    for seed in (0, 1):
        shutil.copytree(synth_factory(seed=seed, fps=10.0, duration_s=2.0), clips / f"c{seed}")
    out, cache = tmp_path / "out", tmp_path / "cache"
    env = dict(os.environ, OPENAI_API_KEY=KEY, EGOLOC_CACHE=str(cache), OPENAI_LOG="debug", **KNOBS)
    with FaultServer(by_question(lambda q, a: DISGUISED[q % len(DISGUISED)])) as s:
        p = subprocess.run([*EGOLOC, "locate", str(clips), "--out", str(out), "--vlm", "openai:gpt-4o",
                            "--base-url", s.url], env=env, capture_output=True, timeout=240)
        modes = s.modes()
    assert p.returncode == 0 and b"Traceback" not in p.stderr, p.stderr[-3000:]
    assert set(modes) == set(DISGUISED), modes                     # every disguise was served
    results = "".join(r.read_text() for r in out.glob("*/result.json"))
    assert results.count("Request authorised with ***. Answer: ") >= len(DISGUISED)     # kept, scrubbed
    assert (out / "report.html").exists() and list((cache / "vlm").rglob("*.json"))
    assert scan_pieces([out, cache], KEY, p.stdout + p.stderr) == []


# ---- the key itself ---------------------------------------------------------------------------------

@pytest.mark.parametrize("bad,what", [("sk-test-ÄBC-123", "a non-ASCII character"),
                                      ("sk-test-\u200bABC", "a non-ASCII character"),
                                      ("sk-test-\nABC", "a line break"), ("sk-test-\x01ABC", "a control character"),
                                      ("sk-test-ABC ", "a space")])
def test_a_key_an_http_header_cannot_carry_is_one_line_before_any_request(bad, what, clip, tmp_path, monkeypatch,
                                                                         capsys):
    monkeypatch.setenv("OPENAI_API_KEY", bad)
    with FaultServer("ok") as s:
        rc = main(["locate", str(clip), "--out", str(tmp_path / "out"), "--vlm", "openai:gpt-4o", "--base-url", s.url])
        assert not s.requests
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("egoloc: error: OPENAI_API_KEY"), err
    assert what in lines[0] and "Traceback" not in err and bad.strip() not in err
    assert not (tmp_path / "out").exists()


def test_an_azure_key_is_checked_too(monkeypatch):
    from egoloc.errors import InputError

    monkeypatch.setenv("AZURE_OPENAI_ENDPOINT", "https://example.invalid/")
    monkeypatch.setenv("AZURE_OPENAI_API_KEY", "ключ-secret")
    with pytest.raises(InputError, match="AZURE_OPENAI_API_KEY holds a non-ASCII character"):
        make_backend("azure:my-deployment")
