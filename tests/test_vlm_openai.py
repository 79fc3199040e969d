"""openai/azure backends with the real openai client over real HTTP to a local scripted
OpenAI-compatible server: answers, 429/500/timeouts/garbled bodies, retries, key hygiene."""
from __future__ import annotations

import base64
import logging
import time

import pytest

from egoloc.errors import InputError
from egoloc.vlm import VLMClient, make_backend
from egoloc.vlm.prompts import REASK
from vlm_server import FakeOpenAI, Reply, completion, error

SECRET = "sk-test-9f8e7d6c5b4a-DO-NOT-LEAK"
PNG = b"\x89PNG\r\n\x1a\n" + bytes(range(256))
FRAMES = [10, 11, 12, 13]


@pytest.fixture
def key(monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", SECRET)
    return SECRET


def client_for(server, tmp_path, *, spec="openai:gpt-4o", sleeps=None, **kw):
    backend = make_backend(spec, base_url=server.url, timeout=kw.pop("timeout", 5.0))
    rec = sleeps if sleeps is not None else []
    return VLMClient(backend, cache_dir=tmp_path / "vlm-cache", sleep=rec.append, **kw)


def test_good_answer_request_shape_and_accounting(key, tmp_path):
    with FakeOpenAI([completion("The answer is 3.", prompt_tokens=800, completion_tokens=5)]) as s:
        c = client_for(s, tmp_path)
        a = c.choose_tile("contact", PNG, FRAMES, trial=0)
    assert a.ok and a.tile == 3 and a.frame == 12 and not a.none and not a.cached and a.raw == "The answer is 3."
    (req,) = s.requests
    assert req["path"].endswith("/chat/completions")
    assert req["headers"]["authorization"] == f"Bearer {SECRET}"
    body = req["body"]
    assert body["model"] == "gpt-4o" and body["temperature"] == 0.0 and body["max_tokens"] == 64
    text, image = body["messages"][0]["content"]
    assert "Choose the number that is closest to the moment when 'Grasping the object' started" in text["text"]
    assert image["image_url"]["detail"] == "high"
    url = image["image_url"]["url"]
    assert url.startswith("data:image/png;base64,") and base64.b64decode(url.split(",", 1)[1]) == PNG
    st = c.stats
    assert (st.calls, st.cache_hits, st.failures, st.retries) == (1, 0, 0, 0)
    assert (st.prompt_tokens, st.completion_tokens) == (800, 5)
    assert st.cost_usd == pytest.approx((800 * 2.5 + 5 * 10.0) / 1e6)
    assert st.latency_s > 0 and c.describe()["model"] == "gpt-4o" and not c.simulated
    assert c.describe()["endpoint"] == s.url


def test_state_question(key, tmp_path):
    with FakeOpenAI([completion("Yes."), completion("no")]) as s:
        c = client_for(s, tmp_path)
        yes = c.judge_state("contact", PNG, 12)
        no = c.judge_state("separation", PNG, 40)
    assert yes.ok and yes.value is True and no.ok and no.value is False
    assert "obvious contact rather than separation" in s.requests[0]["body"]["messages"][0]["content"][0]["text"]
    assert "obvious separation rather than contact" in s.requests[1]["body"]["messages"][0]["content"][0]["text"]


def test_429_honours_retry_after_then_succeeds(key, tmp_path):
    sleeps: list[float] = []
    with FakeOpenAI([error(429, "slow down", {"Retry-After": "3"}), completion("2")]) as s:
        c = client_for(s, tmp_path, sleeps=sleeps, backoff_s=0.01)
        a = c.choose_tile("contact", PNG, FRAMES)
    assert a.ok and a.tile == 2 and len(s.requests) == 2
    assert sleeps == [pytest.approx(3.0)]
    assert c.stats.retries == 1 and c.stats.calls == 2


def test_retry_after_is_capped(key, tmp_path):
    sleeps: list[float] = []
    with FakeOpenAI([error(429, "later", {"Retry-After": "3600"}), completion("1")]) as s:
        c = client_for(s, tmp_path, sleeps=sleeps, max_backoff_s=2.0)
        assert c.choose_tile("contact", PNG, FRAMES).tile == 1
    assert sleeps == [2.0]


def test_500_is_retried_with_exponential_backoff_and_bounded(key, tmp_path):
    sleeps: list[float] = []
    with FakeOpenAI([error(500, "boom")]) as s:
        c = client_for(s, tmp_path, sleeps=sleeps, max_retries=3, backoff_s=1.0, max_backoff_s=30.0)
        a = c.choose_tile("contact", PNG, FRAMES)
    assert not a.ok and a.tile is None and "HTTP 500" in a.error and "4 attempts" in a.error
    assert len(s.requests) == 4 and c.stats.retries == 3 and c.stats.failures == 1
    for i, d in enumerate(sleeps):                      # 1, 2, 4 s, each with +-25 % jitter
        assert 0.75 * 2 ** i <= d <= 1.25 * 2 ** i
    with FakeOpenAI([error(503, "busy"), completion("4")]) as s2:   # failures are not cached: a rerun retries
        c2 = VLMClient(make_backend("openai:gpt-4o", base_url=s2.url), cache_dir=tmp_path / "vlm-cache",
                       sleep=lambda d: None)
        a2 = c2.choose_tile("contact", PNG, FRAMES)
    assert a2.ok and a2.tile == 4 and c2.stats.cache_hits == 0 and len(s2.requests) == 2


def test_timeout_is_retried(key, tmp_path):
    # the first reply would come after 6 s: a run well under that (10x the 0.3 s timeout) gave up on it
    with FakeOpenAI([Reply(delay_s=6.0, body="{}"), completion("3")]) as s:
        c = client_for(s, tmp_path, timeout=0.3, max_retries=2)
        t0 = time.perf_counter()
        a = c.choose_tile("separation", PNG, FRAMES)
        took = time.perf_counter() - t0
    assert a.ok and a.tile == 3 and c.stats.retries == 1 and took < 3.0


def test_malformed_json_body_is_retried_then_recorded(key, tmp_path):
    with FakeOpenAI([Reply(body="{this is not json"), completion("1")]) as s:
        c = client_for(s, tmp_path)
        assert c.choose_tile("contact", PNG, FRAMES).tile == 1
    with FakeOpenAI([Reply(body="<html>gateway</html>")]) as s:
        c = client_for(s, tmp_path, max_retries=1)
        a = c.choose_tile("separation", PNG, FRAMES)
    assert not a.ok and "unreadable response body" in a.error and len(s.requests) == 2


def test_out_of_range_is_reasked_once_then_a_failure(key, tmp_path):
    with FakeOpenAI([completion("7")]) as s:
        c = client_for(s, tmp_path)
        a = c.choose_tile("contact", PNG, FRAMES)
        assert not a.ok and a.raw == "7" and "out of range 1..4" in a.error
        assert len(s.requests) == 2 and c.stats.reasks == 1 and c.stats.failures == 1
        assert REASK in s.requests[1]["body"]["messages"][0]["content"][0]["text"]
        c.choose_tile("contact", PNG, FRAMES)              # not cached: asked again
        assert len(s.requests) == 4


def test_reask_recovers_and_is_cached_under_the_question(key, tmp_path):
    with FakeOpenAI([completion("I think it is one of them"), completion("2")]) as s:
        c = client_for(s, tmp_path)
        a = c.choose_tile("contact", PNG, FRAMES)
        assert a.ok and a.tile == 2 and len(s.requests) == 2
        again = c.choose_tile("contact", PNG, FRAMES)
    assert again.cached and again.tile == 2 and len(s.requests) == 2


def test_minus_one_means_none(key, tmp_path):
    with FakeOpenAI([completion("-1")]) as s:
        a = client_for(s, tmp_path).choose_tile("contact", PNG, FRAMES)
    assert a.ok and a.none and a.tile is None and a.frame is None


def test_auth_error_is_not_retried_and_the_key_is_scrubbed(key, tmp_path):
    with FakeOpenAI([error(401, f"Incorrect API key provided: {SECRET}")]) as s:
        c = client_for(s, tmp_path)
        a = c.choose_tile("contact", PNG, FRAMES)
    assert not a.ok and "HTTP 401" in a.error and SECRET not in a.error and "***" in a.error
    assert len(s.requests) == 1 and c.stats.retries == 0


def test_connection_refused_is_a_recorded_failure(key, tmp_path):
    with FakeOpenAI() as s:
        url = s.url
    c = VLMClient(make_backend("openai:gpt-4o", base_url=url, timeout=1.0), cache_dir=tmp_path / "c",
                  max_retries=1, sleep=lambda d: None)
    a = c.choose_tile("contact", PNG, FRAMES)
    assert not a.ok and "connection" in a.error.lower() and c.stats.calls == 2


def test_key_never_reaches_files_logs_or_output(key, tmp_path, capfd, caplog):
    caplog.set_level(logging.DEBUG)
    script = [completion("3"), error(429, "x", {"Retry-After": "0"}), completion("yes"),
              error(401, f"bad key {SECRET}"), completion("7"), completion("9")]
    with FakeOpenAI(script) as s:
        c = client_for(s, tmp_path)
        answers = [c.choose_tile("contact", PNG, FRAMES), c.judge_state("contact", PNG, 12),
                   c.choose_tile("separation", PNG, FRAMES), c.choose_tile("contact", PNG, FRAMES, trial=1)]
    assert [a.ok for a in answers] == [True, True, False, False]
    written = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert any(p.suffix == ".json" for p in written)
    for p in written:
        assert SECRET.encode() not in p.read_bytes(), p
    out, err = capfd.readouterr()
    assert SECRET not in out + err + caplog.text
    assert SECRET not in repr(answers) + repr(c.describe()) + repr(c.stats.to_dict())
    assert SECRET not in repr(c.backend.params()) + c.backend.cache_scope()


def test_keyless_local_server_and_missing_key(tmp_path, monkeypatch):
    with pytest.raises(InputError, match="OPENAI_API_KEY"):
        make_backend("openai:gpt-4o")
    with FakeOpenAI([completion("2")]) as s:
        monkeypatch.setenv("OPENAI_BASE_URL", s.url)               # e.g. a local vLLM or Ollama
        b = make_backend("openai:llava:7b", detail="low", temperature=0.2, top_p=0.9)
        a = VLMClient(b, cache_dir=tmp_path / "c").choose_tile("contact", PNG, FRAMES)
    assert a.ok and a.tile == 2 and b.model == "llava:7b" and b.price_per_mtok is None
    body = s.requests[0]["body"]
    assert body["model"] == "llava:7b" and body["temperature"] == 0.2 and body["top_p"] == 0.9
    assert body["messages"][0]["content"][1]["image_url"]["detail"] == "low"


def test_env_file_supplies_the_key(tmp_path):
    env = tmp_path / "my.env"
    env.write_text(f'# a comment\nexport OPENAI_API_KEY="{SECRET}"\n')
    with FakeOpenAI([completion("1")]) as s:
        b = make_backend("openai:gpt-4o", base_url=s.url, env_file=env)
        assert VLMClient(b, cache_dir=tmp_path / "c").choose_tile("contact", PNG, FRAMES).ok
    assert s.requests[0]["headers"]["authorization"] == f"Bearer {SECRET}"
    with pytest.raises(InputError, match="cannot read env file"):
        make_backend("openai:gpt-4o", env_file=tmp_path / "absent.env")


def test_bad_http_options():
    with pytest.raises(InputError, match="--detail"):
        make_backend("openai:gpt-4o", base_url="http://127.0.0.1/v1", detail="ultra")
    with pytest.raises(InputError, match="--timeout"):
        make_backend("openai:gpt-4o", base_url="http://127.0.0.1/v1", timeout=0)


def test_azure_deployment(tmp_path, monkeypatch):
    with pytest.raises(InputError, match="AZURE_OPENAI_ENDPOINT"):
        make_backend("azure:my-gpt4o")
    with FakeOpenAI([completion("4")]) as s:
        monkeypatch.setenv("AZURE_OPENAI_ENDPOINT", s.url.rsplit("/v1", 1)[0])
        monkeypatch.setenv("AZURE_OPENAI_API_KEY", SECRET)
        monkeypatch.setenv("OPENAI_API_VERSION", "2024-10-21")
        b = make_backend("azure:my-gpt4o")
        a = VLMClient(b, cache_dir=tmp_path / "c").choose_tile("contact", PNG, FRAMES)
    assert a.ok and a.tile == 4 and b.name == "azure"
    req = s.requests[0]
    assert "/openai/deployments/my-gpt4o/chat/completions" in req["path"] and "api-version=2024-10-21" in req["path"]
    assert req["headers"]["api-key"] == SECRET
    assert SECRET not in repr(VLMClient(b).describe()) + b.cache_scope()


def test_egoloc_locate_through_a_compatible_server_leaks_no_key(key, tmp_path, capfd):
    import json

    import cv2
    import numpy as np

    from egoloc.cli import main

    clip = tmp_path / "clip"
    (clip / "color").mkdir(parents=True)
    (clip / "masks").mkdir()
    for i in range(30):
        m = np.zeros((48, 64), np.uint8)
        cv2.circle(m, (int(10 + 40 * abs(np.sin(np.pi * i / 29))), 24), 6, 255, -1)
        img = np.full((48, 64, 3), 90, np.uint8)
        img[m > 0] = (180, 140, 120)
        cv2.imwrite(str(clip / "color" / f"{i:06d}.png"), img)
        cv2.imwrite(str(clip / "masks" / f"{i:06d}.png"), m)
    (clip / "clip.json").write_text(json.dumps({"fps": 30.0, "width": 64, "height": 48}))

    def respond(body):
        text = body["messages"][0]["content"][0]["text"]
        return completion("Yes." if "yes or no" in text else "The answer is 2.", prompt_tokens=300)

    with FakeOpenAI(responder=respond) as s:
        rc = main(["locate", str(clip), "--out", str(tmp_path / "out"), "--vlm", "openai:gpt-4o",
                   "--base-url", s.url, "--hands", "masks", "--mode", "2d", "--no-report", "--quiet"])
    out, err = capfd.readouterr()
    assert rc == 0, err
    res = json.loads((tmp_path / "out" / "result.json").read_text())
    assert res["status"] == "ok" and res["vlm"] == "openai:gpt-4o" and res["contact_frame"] is not None
    assert res["vlm_calls"] == len(s.requests) > 0 and res["prompt_tokens"] == 300 * len(s.requests)
    assert res["provenance"]["vlm"]["endpoint"] == s.url
    wrong = [(i, r["headers"].get("authorization")) for i, r in enumerate(s.requests)
             if r["headers"].get("authorization") != f"Bearer {SECRET}"]
    assert not wrong, (wrong, len(s.requests))
    for p in [*tmp_path.rglob("*")]:
        if p.is_file():
            assert SECRET.encode() not in p.read_bytes(), p
    assert SECRET not in out + err


def test_a_batch_never_reuses_a_backend_built_with_another_key(tmp_path, monkeypatch):
    """A batch keeps one backend per process only when it loads a model: an HTTP backend built
    for an earlier run at the same address (a reused port, a long-lived process) must not answer
    with the key of that time."""
    from egoloc.stages import client_for

    with FakeOpenAI(responder=lambda body: completion("2")) as s:
        for k in ("sk-first-1111aaaa2222", "sk-second-3333bbbb4444"):
            monkeypatch.setenv("OPENAI_API_KEY", k)
            c = client_for("openai:gpt-4o", base_url=s.url, use_cache=False, shared=True)
            assert c.choose_tile("contact", PNG, FRAMES).ok
            assert s.requests[-1]["headers"]["authorization"] == f"Bearer {k}"
