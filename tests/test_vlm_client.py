"""VLMClient machinery shared by every backend: response cache (replay, resume, scoping,
damage), retry policy, rate limiting, accounting, the human backend and the spec registry."""
from __future__ import annotations

import io
import json
import random

import pytest
from hypothesis import given, strategies as st

from egoloc.errors import InputError
from egoloc.vlm import (CallStats, MinIntervalLimiter, RetryPolicy, VLMClient, default_vlm_spec, make_backend,
                        price_for)
from egoloc.vlm.cache import ResponseCache
from egoloc.vlm.errors import PermanentError, TransientError
from egoloc.vlm.retry import call_with_retry
from vlm_server import FakeOpenAI, completion, error

PNG = b"\x89PNG\r\n\x1a\nfake-image"
GRIDS = [(b"grid-%d" % i, [10 * i, 10 * i + 1, 10 * i + 2, 10 * i + 3]) for i in range(6)]


@pytest.fixture
def key(monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "sk-client-test")


def ask_all(c: VLMClient):
    return ([c.choose_tile("contact", g, f, trial=t) for g, f in GRIDS for t in (0, 1)]
            + [c.judge_state("separation", g, f[0]) for g, f in GRIDS])


def test_replay_makes_zero_backend_calls(key, tmp_path):
    answers = [completion(str(i % 4 + 1)) for i in range(12)] + [completion("yes")] * 6
    with FakeOpenAI(answers) as s:
        c1 = VLMClient(make_backend("openai:gpt-4o", base_url=s.url), cache_dir=tmp_path / "vc")
        first = ask_all(c1)
        url = s.url
    assert all(a.ok for a in first) and c1.stats.calls == 18 and c1.stats.cache_hits == 0
    # the server is gone: a replay that called the backend would fail
    c2 = VLMClient(make_backend("openai:gpt-4o", base_url=url), cache_dir=tmp_path / "vc", max_retries=0)
    second = ask_all(c2)
    assert c2.stats.calls == 0 and c2.stats.cache_hits == 18 and c2.stats.prompt_tokens == 0
    assert c2.stats.cost_usd == 0
    assert [(a.ok, getattr(a, "tile", None), getattr(a, "value", None), a.raw) for a in second] == \
           [(a.ok, getattr(a, "tile", None), getattr(a, "value", None), a.raw) for a in first]
    assert all(a.cached for a in second)


def test_killed_batch_resumes_without_repaying(key, tmp_path):
    with FakeOpenAI([completion("2")]) as s:
        b = make_backend("openai:gpt-4o", base_url=s.url)
        c = VLMClient(b, cache_dir=tmp_path / "vc")
        for g, f in GRIDS[:3]:                      # "killed" after three questions
            c.choose_tile("contact", g, f)
        c2 = VLMClient(make_backend("openai:gpt-4o", base_url=s.url), cache_dir=tmp_path / "vc")
        for g, f in GRIDS:
            assert c2.choose_tile("contact", g, f).tile == 2
    assert len(s.requests) == 6 and c2.stats.cache_hits == 3 and c2.stats.calls == 3


def test_cache_key_covers_image_prompt_params_trial_and_model(key, tmp_path):
    with FakeOpenAI([completion("1")]) as s:
        def client(**kw):
            return VLMClient(make_backend(kw.pop("spec", "openai:gpt-4o"), base_url=s.url, **kw),
                             cache_dir=tmp_path / "vc")
        client().choose_tile("contact", PNG, [1, 2])
        assert client().choose_tile("contact", PNG, [1, 2]).cached
        assert not client().choose_tile("contact", PNG + b"x", [1, 2]).cached          # image bytes
        assert not client().choose_tile("separation", PNG, [1, 2]).cached              # prompt
        assert not client().choose_tile("contact", PNG, [1, 2], trial=1).cached        # trial
        assert not client(temperature=0.5).choose_tile("contact", PNG, [1, 2]).cached  # sampling params
        assert not client(spec="openai:gpt-4o-mini").choose_tile("contact", PNG, [1, 2]).cached
        assert not client().choose_tile("contact", PNG, [1, 3]).cached                 # frames shown
    assert len(s.requests) == 7


def test_cache_files_are_sharded_json_with_the_raw_text(key, tmp_path):
    with FakeOpenAI([completion("Answer: 3", prompt_tokens=50, completion_tokens=3)]) as s:
        VLMClient(make_backend("openai:gpt-4o", base_url=s.url), cache_dir=tmp_path / "vc").choose_tile(
            "contact", PNG, [1, 2, 3])
    (f,) = list((tmp_path / "vc").rglob("*.json"))
    assert len(f.parent.name) == 2 and len(f.stem) == 62
    d = json.loads(f.read_text())
    assert d["text"] == "Answer: 3" and d["prompt_tokens"] == 50 and d["completion_tokens"] == 3
    assert "sk-client-test" not in f.read_text() and not list((tmp_path / "vc").rglob("*.tmp"))


def test_damaged_cache_entry_is_a_miss_and_rewritten(key, tmp_path):
    with FakeOpenAI([completion("2")]) as s:
        mk = lambda: VLMClient(make_backend("openai:gpt-4o", base_url=s.url), cache_dir=tmp_path / "vc")
        mk().choose_tile("contact", PNG, [1, 2])
        (f,) = list((tmp_path / "vc").rglob("*.json"))
        f.write_text("{trunc")
        a = mk().choose_tile("contact", PNG, [1, 2])
        assert a.ok and not a.cached and len(s.requests) == 2
        assert mk().choose_tile("contact", PNG, [1, 2]).cached


def test_use_cache_false_neither_reads_nor_writes(key, tmp_path):
    with FakeOpenAI([completion("1")]) as s:
        c = VLMClient(make_backend("openai:gpt-4o", base_url=s.url), cache_dir=tmp_path / "vc", use_cache=False)
        c.choose_tile("contact", PNG, [1, 2])
        c.choose_tile("contact", PNG, [1, 2])
    assert len(s.requests) == 2 and not (tmp_path / "vc").exists()


def test_default_cache_dir_is_under_egoloc_cache(key, tmp_path, monkeypatch):
    monkeypatch.setenv("EGOLOC_CACHE", str(tmp_path / "root"))
    assert ResponseCache().root == tmp_path / "root" / "vlm"


def test_stats_reset_and_rate_limiter(key, tmp_path):
    calls = []

    class Limiter:
        def acquire(self):
            calls.append(1)

    with FakeOpenAI([error(500, "x"), completion("1")]) as s:
        c = VLMClient(make_backend("openai:gpt-4o", base_url=s.url), cache_dir=tmp_path / "vc",
                      rate_limiter=Limiter(), sleep=lambda d: None)
        c.choose_tile("contact", PNG, [1, 2])
        c.choose_tile("contact", PNG, [1, 2])           # cache hit: no limiter, no call
    assert len(calls) == 2                             # one per attempt, retries included
    old = c.reset_stats()
    assert isinstance(old, CallStats) and old.calls == 2 and old.retries == 1 and old.cache_hits == 1
    assert old.questions == 2 and set(old.to_dict()) >= {"calls", "cache_hits", "failures", "retries",
                                                         "prompt_tokens", "completion_tokens", "latency_s", "cost_usd"}
    assert c.stats == CallStats()
    assert CallStats.from_dict(old.to_dict()).add(old).calls == 4


def test_min_interval_limiter_spaces_calls():
    now = [0.0]
    slept = []
    lim = MinIntervalLimiter(4.0, clock=lambda: now[0], sleep=slept.append)
    for _ in range(3):
        lim.acquire()
    assert slept == [pytest.approx(0.25), pytest.approx(0.5)]


@given(st.integers(min_value=0, max_value=20), st.floats(min_value=0, max_value=1e4) | st.none(),
       st.floats(min_value=0.001, max_value=5), st.floats(min_value=0.01, max_value=60))
def test_backoff_delay_is_bounded(retry, retry_after, backoff, cap):
    d = RetryPolicy(backoff_s=backoff, max_backoff_s=cap).delay(retry, retry_after, random.Random(retry))
    assert 0 <= d <= cap
    if retry_after is not None:
        assert d >= min(cap, retry_after) - 1e-9


def test_call_with_retry_bounds_attempts_and_stops_on_permanent():
    seen = []

    def flaky():
        seen.append(1)
        raise TransientError("503", retry_after=None)

    out = call_with_retry(flaky, RetryPolicy(max_retries=2), sleep=lambda d: None)
    assert out.value is None and len(seen) == 3 and out.retries == 2 and "3 attempts" in out.error

    def denied():
        seen.append(2)
        raise PermanentError("401")

    seen.clear()
    out = call_with_retry(denied, RetryPolicy(max_retries=5), sleep=lambda d: None)
    assert len(seen) == 1 and "401" in out.error
    with pytest.raises(ZeroDivisionError):           # bugs are not swallowed by the policy itself
        call_with_retry(lambda: 1 / 0, RetryPolicy(), sleep=lambda d: None)


# ---- human ------------------------------------------------------------------------------------
def test_human_answers_from_stdin(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))   # the images of a backend with no output folder
    monkeypatch.setattr("sys.stdin", io.StringIO("3\ny\n"))
    c = VLMClient(make_backend("human"), cache_dir=tmp_path / "vc")
    a = c.choose_tile("contact", PNG, [5, 6, 7, 8])
    s = c.judge_state("contact", PNG, 7)
    assert a.ok and a.tile == 3 and a.frame == 7 and s.ok and s.value is True
    err = capsys.readouterr().err
    assert "Grasping the object" in err and "obvious contact" in err and "answer (a number 1..4, or -1)" in err
    assert "answer (yes or no)" in err and "question 2" in err and "[5, 6, 7, 8]" not in err
    shown = [w for w in err.split() if w.endswith(".png")]
    assert shown and open(shown[0], "rb").read() == PNG
    monkeypatch.setattr("sys.stdin", io.StringIO(""))  # cached: no question asked again
    assert c.choose_tile("contact", PNG, [5, 6, 7, 8]).cached


def test_human_eof_and_nonsense_are_failures_not_crashes(tmp_path, monkeypatch):
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))   # the images of a backend with no output folder
    monkeypatch.setattr("sys.stdin", io.StringIO(""))
    c = VLMClient(make_backend("human"), cache_dir=tmp_path / "vc")
    a = c.choose_tile("contact", PNG, [5, 6])
    assert not a.ok and "standard input is closed" in a.error and c.stats.retries == 0
    monkeypatch.setattr("sys.stdin", io.StringIO("banana\n2\n"))  # re-asked once
    a = c.choose_tile("contact", PNG, [5, 6])
    assert a.ok and a.tile == 2 and c.stats.reasks == 1
    monkeypatch.setattr("sys.stdin", io.StringIO("maybe\nperhaps\n"))
    s = c.judge_state("separation", PNG, 5)
    assert not s.ok and s.raw == "perhaps" and "yes or no" in s.error


# ---- registry ---------------------------------------------------------------------------------
def test_default_spec_follows_the_key(monkeypatch, tmp_path):
    assert default_vlm_spec() == "heuristic"
    env = tmp_path / ".env"
    env.write_text("OPENAI_API_KEY=sk-from-file\n")
    assert default_vlm_spec(env_file=env) == "openai:gpt-4o"
    monkeypatch.setenv("OPENAI_API_KEY", "sk-x")
    assert default_vlm_spec() == "openai:gpt-4o"


@pytest.mark.parametrize("spec,msg", [("", "unknown VLM backend"), ("gpt4", "unknown VLM backend"),
                                      ("azure", "deployment"), ("hf", "local model directory"),
                                      ("human:x", "no options"), ("hf:/nonexistent/model", "no such model directory")])
def test_bad_specs_are_input_errors(spec, msg):
    with pytest.raises(InputError, match=msg):
        make_backend(spec)


def test_spec_and_provenance(tmp_path):
    b = make_backend("sim:tau=0.2")
    assert b.spec == "sim:tau=0.2" and b.name == "sim"
    d = VLMClient(b, cache_dir=tmp_path).describe()
    assert d["backend"] == "sim" and d["spec"] == "sim:tau=0.2" and d["params"]["tau"] == 0.2
    assert len(d["prompt_hash"]) == 16 and d["simulated"] is True


def test_price_table():
    assert price_for("gpt-4o") == (2.5, 10.0)
    assert price_for("gpt-4o-2024-08-06") == (2.5, 10.0)
    assert price_for("gpt-4o-mini") == (0.15, 0.6)
    assert price_for("llava:7b") is None and price_for("") is None


def test_bad_event_is_a_programming_error(tmp_path):
    c = VLMClient(make_backend("human"), cache_dir=tmp_path)
    with pytest.raises(ValueError):
        c.choose_tile("grasp", PNG, [1])
    with pytest.raises(ValueError):
        c.choose_tile("contact", PNG, [])


def test_client_is_thread_safe(tmp_path):
    """Batch code may share one client between threads: counters and cache stay consistent."""
    import json as _json
    from concurrent.futures import ThreadPoolExecutor

    from egoloc.clip import Clip
    from egoloc.vlm import ClipContext

    clip_dir = tmp_path / "clip"
    clip_dir.mkdir()
    (clip_dir / "annotation.json").write_text(_json.dumps({"contact_frame": 50, "separation_frame": 90}))
    c = VLMClient(make_backend("sim:tau=0,lapse=0"), cache_dir=tmp_path / "vc")
    c.bind(ClipContext(Clip(path=clip_dir, name="clip", fps=30.0, width=8, height=8, num_frames=120, is_dir=True)))
    jobs = [(b"g%d" % i, list(range(i, i + 4))) for i in range(40, 60)]
    with ThreadPoolExecutor(4) as ex:
        answers = list(ex.map(lambda j: c.choose_tile("contact", j[0], j[1]), jobs * 2))
    assert all(a.ok for a in answers)
    assert [a.frame for a in answers[:20]] == [max(f[0], 50) if f[-1] >= 50 else None for _, f in jobs]
    assert c.stats.questions == 40 and c.stats.calls + c.stats.cache_hits == 40 and c.stats.calls >= 20
