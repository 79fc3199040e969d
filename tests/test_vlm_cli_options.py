"""`egoloc locate --detail/--timeout/--temperature`: the options reach the HTTP request the real
OpenAI client sends to a local server, enter the provenance, and bad values are one-line errors."""
from __future__ import annotations

import json

import pytest

from egoloc.cli import main
from batch_helpers import tiny_clip
from vlm_server import FakeOpenAI, Reply, completion


def _respond(body):
    text = body["messages"][0]["content"][0]["text"]
    return completion("yes" if "yes or no" in text else "2")


@pytest.mark.parametrize("detail", ["none", "low"])
def test_options_reach_the_request(tmp_path, detail):
    clip = tiny_clip(tmp_path / "k", 3)
    with FakeOpenAI(responder=_respond) as s:
        rc = main(["locate", str(clip), "--out", str(tmp_path / "o"), "--vlm", "openai:gpt-4o", "--base-url", s.url,
                   "--detail", detail, "--temperature", "0.7", "--timeout", "9", "--quiet", "--no-report"])
    assert rc == 0
    assert s.requests
    for r in s.requests:
        image = r["body"]["messages"][0]["content"][1]["image_url"]
        assert ("detail" not in image) if detail == "none" else image["detail"] == detail
        assert r["body"]["temperature"] == 0.7
    res = json.loads((tmp_path / "o" / "result.json").read_text())
    assert res["provenance"]["vlm"]["params"]["detail"] == detail
    assert res["provenance"]["vlm"]["params"]["temperature"] == 0.7


def test_timeout_applies_per_request(tmp_path, monkeypatch):
    monkeypatch.setenv("EGOLOC_VLM_RETRIES", "1")
    monkeypatch.setenv("EGOLOC_VLM_BACKOFF", "0.01")
    clip = tiny_clip(tmp_path / "k", 3)
    with FakeOpenAI([Reply(body=completion("2").body, delay_s=2.0)]) as s:
        rc = main(["locate", str(clip), "--out", str(tmp_path / "o"), "--vlm", "openai:gpt-4o", "--base-url", s.url,
                   "--timeout", "0.3", "--quiet", "--no-report"], )
    res = json.loads((tmp_path / "o" / "result.json").read_text())
    assert rc == 1 and res["status"] == "error"          # every call timed out: a recorded failure, no crash
    assert any("timeout after 0.3 s" in (r.get("error") or "") for t in res["trials"] for r in t["rounds"])


@pytest.mark.parametrize("argv,needle", [
    (["--detail", "ultra"], "invalid choice"),
    (["--temperature", "3"], "--temperature must be between 0 and 2"),
    (["--timeout", "0"], "--timeout"),
    (["--timeout", "inf"], "at most 3600 seconds"),          # no wait without end: the deadline is twice it
    (["--timeout", "1e12"], "at most 3600 seconds"),
    (["--timeout", "nan"], "must be more than 0"),
    (["--vlm", "heuristic", "--detail", "low"], "--detail applies to the openai: and azure: backends only"),
    (["--vlm", "sim", "--temperature", "0.2", "--timeout", "5"], "--timeout/--temperature apply to"),
])
def test_bad_options_are_one_line_errors(tmp_path, capsys, argv, needle):
    clip = tiny_clip(tmp_path / "k", 3)
    base = ["--vlm", "openai:gpt-4o", "--base-url", "http://egoloc-test.invalid/v1"] if "--vlm" not in argv else []
    try:
        rc = main(["locate", str(clip), "--out", str(tmp_path / "o"), *base, *argv])
    except SystemExit as e:   # argparse's own usage errors
        rc = e.code
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and needle in err[0], err


def test_base_url_without_vlm_means_that_server_without_a_key(tmp_path, monkeypatch, capsys):
    for k in ("OPENAI_API_KEY", "AZURE_OPENAI_API_KEY", "AZURE_OPENAI_ENDPOINT", "OPENAI_BASE_URL"):
        monkeypatch.delenv(k, raising=False)
    clip = tiny_clip(tmp_path / "k", 3)
    with FakeOpenAI(responder=_respond) as s:
        rc = main(["locate", str(clip), "--out", str(tmp_path / "o"), "--base-url", s.url, "--no-report"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert s.requests                  # the questions went to the server, not to the offline judge
    header = next(line for line in err.splitlines() if line.startswith("egoloc: 1 clip -> "))
    assert "vlm openai:gpt-4o at http://127.0.0.1:" in header, header
    res = json.loads((tmp_path / "o" / "result.json").read_text())
    assert res["vlm"] == "openai:gpt-4o" and res["vlm_calls"] == len(s.requests)
