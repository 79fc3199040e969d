"""VLM fault injection through whole `egoloc locate` and `egoloc evaluate` runs: the real openai
client against a local misbehaving OpenAI-compatible server (tests/_fault_server.py) that is slow
beyond the timeout, rate-limits with Retry-After, fails with 500, drops connections, truncates
bodies, sends empty choices, refusals, huge numbers and garbage.

Each run must end in bounded time without a crash or traceback, with the failures recorded in
result.json (or the evaluation's per-job files), and a restart must not ask again any question
the server already answered (the server counts every request)."""
from __future__ import annotations

import os
import shutil
import subprocess
import time

import pytest

from egoloc_command import EGOLOC
from _fault_server import FAULTS, FaultServer, chaos, first_attempts_fail
from egoloc.runner import comparable, read_summary
from egoloc.cache import read_json
from egoloc.cli import main

SECRET = "sk-test-SECRET-123"
TIMEOUT_S = 1.0          # a loaded CI machine may take some tenths of a second for a good reply
KNOBS = {"EGOLOC_VLM_TIMEOUT": str(TIMEOUT_S), "EGOLOC_VLM_RETRIES": "1", "EGOLOC_VLM_BACKOFF": "0.01",
         "EGOLOC_VLM_MAX_BACKOFF": "0.05"}
LOCATE = ["--vlm", "openai:gpt-4o", "--no-report", "--no-artifacts", "--quiet"]

# what each fault must leave in the recorded error of the failed localizer call
ERROR_TEXT = {
    "slow": f"timeout after {TIMEOUT_S:g} s", "429": "HTTP 429", "500": "HTTP 500", "drop": "connection error",
    "truncated": "connection error", "empty_choices": "without choices", "refusal": "unreadable reply",
    "refusal_field": "unreadable reply", "huge": "out of range", "garbage": "unreadable response body",
    "wrong_json": "without choices",
}
REASKED = {"refusal", "refusal_field", "huge"}       # a reply that came but does not parse: re-asked once


LOST: list[str] = []            # answered questions asked again after a restart (must stay empty)


@pytest.fixture(scope="module", autouse=True)
def _summary(request):
    """One line at the end of the module: faults injected and survived, answers lost."""
    from _fault_server import TOTALS

    before = dict(TOTALS)
    yield
    tr = request.config.pluginmanager.get_plugin("terminalreporter")
    cm = request.config.pluginmanager.get_plugin("capturemanager")
    if tr is not None and cm is not None:
        with cm.global_and_fixture_disabled():
            tr.write_line(f"\nfault injection: {TOTALS['requests'] - before['requests']} requests, "
                          f"{TOTALS['faults'] - before['faults']} faults injected and survived, "
                          f"{len(LOST)} answers lost")


@pytest.fixture(scope="module")
def clips(synth_factory, tmp_path_factory):
    """Two tiny rendered RGB-D clips (160x120, 20 frames) in one folder."""
    root = tmp_path_factory.mktemp("fault-clips")
    for seed in (0, 1):
        shutil.copytree(synth_factory(seed=seed, fps=10.0, duration_s=2.0), root / f"c{seed}")
    return root


@pytest.fixture(scope="module")
def clean(clips, tmp_path_factory):
    """The results of an uninterrupted run against a healthy server, per clip, and the cache it
    left (its tracks are copied into each test's cache: the motion stage is not tested here)."""
    tmp = tmp_path_factory.mktemp("clean")
    mp = pytest.MonkeyPatch()
    mp.setenv("EGOLOC_CACHE", str(tmp / "cache"))
    mp.setenv("OPENAI_API_KEY", SECRET)
    for k, v in KNOBS.items():
        mp.setenv(k, v)
    try:
        out = {}
        with FaultServer("ok") as s:
            for c in ("c0", "c1"):
                assert main(["locate", str(clips / c), "--out", str(tmp / c), "--base-url", s.url, *LOCATE]) == 0
                out[c] = read_json(tmp / c / "result.json")
            assert s.faults_served() == 0
    finally:
        mp.undo()
    assert all(r["status"] == "ok" for r in out.values())
    return out, tmp / "cache" / "track"


@pytest.fixture
def env(clean, tmp_path, monkeypatch):
    """A fake key, short timeouts/backoff, and this test's own cache with the clean run's tracks."""
    cache = tmp_path / "egoloc-cache"
    shutil.copytree(clean[1], cache / "track")
    monkeypatch.setenv("EGOLOC_CACHE", str(cache))
    monkeypatch.setenv("OPENAI_API_KEY", SECRET)
    for k, v in KNOBS.items():
        monkeypatch.setenv(k, v)
    return cache


def same(result: dict) -> dict:
    """What two runs of the same questions must agree on (not timings, cost, tokens, cache use)."""
    r = comparable(result, strict=False)
    for k in ("prompt_tokens", "completion_tokens"):
        r.pop(k, None)
    r.get("provenance", {}).get("vlm", {}).pop("endpoint", None)    # the server's port
    return r


def diff(a, b, path="") -> list[str]:
    """The key paths where two JSON values differ (for readable assertion messages)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b), key=str) for d in diff(a.get(k), b.get(k), f"{path}.{k}")]
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in diff(x, y, f"{path}[{i}]")]
    return [] if a == b else [f"{path}: {a!r} != {b!r}"[:300]]


def no_traceback(text: str) -> None:
    assert "Traceback" not in text and "internal error" not in text, text[-3000:]


# ---- one fault, always: every call fails, the run still ends, quickly, with the failure recorded ----

@pytest.mark.parametrize("fault", FAULTS)
def test_locate_survives_a_server_that_always(fault, clips, env, tmp_path, capsys):
    root = clips
    out = tmp_path / "out"
    with FaultServer(fault, hang_s=TIMEOUT_S + 1.5) as s:
        t0 = time.perf_counter()
        rc = main(["locate", str(root / "c0"), "--out", str(out), "--base-url", s.url, *LOCATE])
        wall = time.perf_counter() - t0
    cap = capsys.readouterr()
    no_traceback(cap.err + cap.out)
    assert rc == 1                                       # the documented status of a failed clip
    assert cap.err == ""                                 # --quiet: nothing but errors, and none here
    assert "c0: error" in cap.out
    res = read_json(out / "result.json")
    assert res["status"] == "error" and res["contact_frame"] is None and res["separation_frame"] is None
    st = res["vlm_stats"]
    assert st["failures"] == st["questions"] >= 1 and st["cache_hits"] == 0
    errs = [r["error"] for t in res["trials"] for r in t["rounds"] if r.get("error")]
    assert errs and all(ERROR_TEXT[fault] in e for e in errs), errs
    assert any("every localizer call failed" in w for w in res["warnings"])
    # bounded: each question is tried exactly twice (1 retry, or 1 re-ask), nothing more
    posts = [r for r in s.requests if r["method"] == "POST"]
    assert len(posts) == 2 * st["questions"] and st["calls"] == len(posts)
    assert st["reasks" if fault in REASKED else "retries"] == st["questions"]
    assert wall < 10 + len(posts) * (TIMEOUT_S + 0.5), wall
    # failures are never cached: the cache holds no answer
    assert not list((env / "vlm").rglob("*.json")) if (env / "vlm").exists() else True


@pytest.mark.parametrize("fault", FAULTS)
def test_one_bad_attempt_per_question_changes_nothing(fault, clips, clean, env, tmp_path, capsys):
    """Every question's first attempt meets the fault, the retry (or re-ask) is answered: the run
    finds exactly what the uninterrupted run against a healthy server found."""
    root = clips
    out = tmp_path / "out"
    with FaultServer(first_attempts_fail(fault), hang_s=TIMEOUT_S + 1.5) as s:
        rc = main(["locate", str(root / "c0"), "--out", str(out), "--base-url", s.url, *LOCATE])
    cap = capsys.readouterr()
    no_traceback(cap.err + cap.out)
    assert rc == 0, cap.out
    res = read_json(out / "result.json")
    assert same(res) == same(clean[0]["c0"]), diff(same(res), same(clean[0]["c0"]))
    st = res["vlm_stats"]
    assert st["failures"] == 0 and st["calls"] == 2 * st["questions"] == 2 * clean[0]["c0"]["vlm_stats"]["questions"]
    assert s.modes() == {fault: st["questions"], "ok": st["questions"]}


# ---- mixed faults over a batch and an evaluation, then a restart against a healthy server ----------

def _run(args: list[str], env: dict, timeout: float = 120) -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.perf_counter()
    p = subprocess.run([*EGOLOC, *args], env=env, capture_output=True, text=True, timeout=timeout)
    return p, time.perf_counter() - t0


def test_chaotic_batch_then_restart_asks_nothing_answered_again(clips, clean, env, tmp_path):
    root = clips
    out = tmp_path / "out"
    penv = dict(os.environ)
    with FaultServer(chaos(seed=3, p_fault=0.5), hang_s=TIMEOUT_S + 1.5) as s:
        p, wall = _run(["locate", str(root), "--out", str(out), "--base-url", s.url,
                        "--vlm", "openai:gpt-4o", "--no-report", "--no-artifacts"], penv)
        first = list(s.requests)
        answered = set(s.answered)
    no_traceback(p.stderr + p.stdout)
    assert p.returncode in (0, 1), p.stderr[-2000:]
    assert wall < 90, wall
    faults = sum(r["mode"] in FAULTS for r in first)
    assert faults >= 5 and answered, (faults, len(answered))
    rows = {r["clip"]: r for r in read_summary(out / "summary.csv")}
    assert set(rows) == {"c0", "c1"}
    recorded = 0
    for c in ("c0", "c1"):
        res = read_json(out / c / "result.json")
        assert rows[c]["status"] == res["status"] in ("ok", "error", "no_contact", "no_separation")
        recorded += res["vlm_stats"]["failures"] + res["vlm_stats"]["retries"] + res["vlm_stats"]["reasks"]
    assert recorded >= 1                    # the faults show in result.json

    # restart the server (healthy now, same address: the response cache is scoped to the endpoint)
    # and the batch: only questions never answered are asked
    with FaultServer("ok", port=s.port) as s2:
        p2, _ = _run(["locate", str(root), "--out", str(out), "--base-url", s2.url,
                      "--vlm", "openai:gpt-4o", "--no-report", "--no-artifacts"], penv)
        again = [r["key"] for r in s2.requests if r["key"] in answered]
    LOST.extend(again)
    no_traceback(p2.stderr + p2.stdout)
    assert p2.returncode == 0, p2.stderr[-2000:]
    assert again == [], f"{len(again)} answered questions asked again"
    hits = 0
    for c in ("c0", "c1"):
        res = read_json(out / c / "result.json")
        assert same(res) == same(clean[0][c]), diff(same(res), same(clean[0][c]))      # as if nothing had gone wrong
        hits += res["vlm_stats"]["cache_hits"]
    assert hits >= 1                                 # the paid answers were replayed


def test_chaotic_evaluation_then_restart(clips, env, tmp_path, capsys, monkeypatch):
    root = clips
    out = tmp_path / "eval"
    args = ["evaluate", str(root), "--out", str(out), "--vlm", "openai:gpt-4o", "--methods", "egoloc,tpivot",
            "--trials", "1"]
    with FaultServer(chaos(seed=11, p_fault=0.6), hang_s=TIMEOUT_S + 1.5) as s:
        monkeypatch.setenv("OPENAI_BASE_URL", s.url)    # evaluate takes the endpoint from the environment
        t0 = time.perf_counter()
        rc = main(args)
        wall = time.perf_counter() - t0
        answered = set(s.answered)
        faults = s.faults_served()
    cap = capsys.readouterr()
    no_traceback(cap.err + cap.out)
    assert rc in (0, 1) and wall < 90, (rc, wall)
    assert faults >= 5 and answered
    m = read_json(out / "metrics.json")
    assert set(m["methods"]) == {"egoloc", "tpivot"} and m["videos"] == 2
    rows = read_summary(out / "per_video.csv")
    assert len(rows) == 4 and all(r["status"] in ("ok", "error", "no_contact", "no_separation") for r in rows)
    jobs = sorted(out.glob("runs/*/*.json"))           # finished jobs are saved, failed ones are not
    assert len(jobs) == sum(r["status"] != "error" for r in rows)
    failed = sum(r["status"] == "error" for r in rows) + sum(
        read_json(j)["stats"]["failures"] + read_json(j)["stats"]["retries"] + read_json(j)["stats"]["reasks"]
        for j in jobs)
    assert failed >= 1                                  # the faults are recorded

    with FaultServer("ok", port=s.port) as s2:
        assert s2.url == s.url
        rc2 = main(args + ["--no-resume"])               # recompute every job: answers come from the cache
        again = [r["key"] for r in s2.requests if r["key"] in answered]
    LOST.extend(again)
    cap = capsys.readouterr()
    no_traceback(cap.err + cap.out)
    assert rc2 == 0 and again == []
    m2 = read_json(out / "metrics.json")
    assert not m2["failures"]
    rows = read_summary(out / "per_video.csv")
    assert [r["status"] for r in rows] == ["ok"] * 4
    jobs = sorted(out.glob("runs/*/*.json"))
    assert len(jobs) == 4 and sum(read_json(j)["stats"]["cache_hits"] for j in jobs) >= 1
