"""The human backend as a person meets it: images under the output folder (never the cache, with
or without --no-cache), a numbered question with the VLM's own text and no frame numbers the VLM
is not told, one "yes or no" wording; and a "-1" on the clip's last grid reported as not found."""
from __future__ import annotations

import io
import re

import pytest

from egoloc.cli import main
from egoloc.localize import LocateConfig, locate_clip
from egoloc.vlm import VLMClient
from egoloc.vlm.human import IMAGE_FOLDER, HumanBackend
from batch_helpers import tiny_clip
from test_localize_helpers import make_clip, make_track, v_speed

N, TC, TS = 60, 20, 40


class Person(io.StringIO):
    """stdin of a person who reads the question just printed: `tile(n_tiles)` for a grid, "yes"
    for a state question (the hint tells which)."""

    def __init__(self, err: io.StringIO, tile=lambda n: "2"):
        super().__init__()
        self.err, self.tile = err, tile

    def readline(self, *a):
        last = self.err.getvalue().rsplit("[egoloc human]", 1)[-1]
        if "answer (yes or no)>" in last:
            return "yes\n"
        m = re.search(r"a number 1\.\.(\d+), or -1", last)
        assert m, last
        return self.tile(int(m.group(1))) + "\n"


def _run(tmp_path, tile, use_cache=True, cfg=None):
    clip = make_clip(tmp_path / "c", N, TC, TS)
    err = io.StringIO()
    b = HumanBackend(stdin=Person(err, tile), stderr=err)
    res = locate_clip(clip, tmp_path / "o", cfg or LocateConfig(), VLMClient(b, use_cache=use_cache),
                      track=make_track(v_speed(N, (TC, TS))))
    return res, err.getvalue()


@pytest.mark.parametrize("use_cache", [True, False])
def test_images_go_under_the_output_folder_never_the_cache(tmp_path, use_cache):
    res, err = _run(tmp_path, lambda n: "2", use_cache=use_cache)
    shown = re.findall(r"image: (\S+)", err)
    assert shown and all(p.startswith(str(tmp_path / "o" / IMAGE_FOLDER)) for p in shown)
    assert all((tmp_path / "o" / IMAGE_FOLDER / p.rsplit("/", 1)[-1]).is_file() for p in shown)
    assert not list((tmp_path / "egoloc-cache").rglob("*.png"))     # nothing of it in the cache


def test_questions_are_counted_and_show_no_frame_numbers(tmp_path):
    cfg = LocateConfig(sampling="adaptive")     # asks state questions too
    res, err = _run(tmp_path, lambda n: "2", cfg=cfg)
    asked = res["vlm_calls"]
    heads = re.findall(r"\[egoloc human\] question (\d+) of at most (\d+): (\w+), (.*)", err)
    assert [int(k) for k, _, _, _ in heads] == list(range(1, asked + 1))
    assert all(int(n) == cfg.question_budget() for k, n, _, _ in heads)      # a bound: never grows with k
    n_tiles = cfg.n_adj ** 2 if cfg.sampling != "fast" else 9
    assert {w for _, _, _, w in heads} <= {f"a grid of {n} frames" for n in range(1, n_tiles + 1)} | {"one frame"}
    # the frame numbers of the clip are not shown (the VLM is not told them either)
    frames = {f for t in res["trials"] for r in t["rounds"] for f in r["grid_frames"]}
    body = re.sub(r"image: \S+", "", err)
    assert not re.search(r"frames? \[|frame \d", body)
    assert not any(re.search(rf"\b{f}\b", line) for f in frames if f > n_tiles for line in body.splitlines()
                   if "question" not in line), body
    # the hint says what the prompt asks: "yes or no"
    assert "y or n" not in err and "Reply with only yes or no" in err and "answer (yes or no)>" in err


def test_minus_one_on_the_last_grid_is_not_a_found_last_frame(tmp_path):
    # contact: the perfect answer; separation: "none of the tiles" every time, up to the clip's end
    def tile(n):
        return tile.next.pop(0) if tile.next else "-1"
    tile.next = []
    clip = make_clip(tmp_path / "c", N, TC, TS)
    err = io.StringIO()

    class P(Person):
        def readline(self, *a):
            last = self.err.getvalue().rsplit("[egoloc human]", 1)[-1]
            if "contact, a grid" in last:
                return "1\n"
            return super().readline()

    b = HumanBackend(stdin=P(err, tile), stderr=err)
    res = locate_clip(clip, tmp_path / "o", LocateConfig(), VLMClient(b), track=make_track(v_speed(N, (TC, TS))))
    last = [r for r in res["trials"][0]["rounds"] if r["event"] == "separation"][-1]
    assert last["answer_none"] and last["grid_frames"][-1] == N - 1
    assert res["separation_frame"] is None and res["status"] == "no_separation"
    assert res["contact_frame"] is not None
    assert any("separation: not found" in w for w in res["warnings"])


def test_minus_one_everywhere_finds_no_contact(tmp_path):
    # enough questions for the grids to move, after each "-1", up to the clip's end
    res, _ = _run(tmp_path, lambda n: "-1", cfg=LocateConfig(sampling="adaptive", max_calls_per_event=40))
    assert res["trials"][0]["rounds"][-1]["grid_frames"][-1] == N - 1
    assert res["status"] == "no_contact" and res["contact_frame"] is None
    assert any("contact: not found" in w for w in res["warnings"])


def test_cli_human_writes_images_under_out_with_no_cache(tmp_path, monkeypatch, capsys):
    clip = tiny_clip(tmp_path / "k", 3)
    err = io.StringIO()
    monkeypatch.setattr("sys.stdin", Person(err, lambda n: "1"))
    monkeypatch.setattr("sys.stderr", err)
    rc = main(["locate", str(clip), "--out", str(tmp_path / "o"), "--vlm", "human", "--no-cache", "--no-report"])
    assert rc == 0, err.getvalue()
    pngs = list((tmp_path / "o" / IMAGE_FOLDER).glob("*.png"))
    assert pngs and re.search(r"question 1 of at most \d+:", err.getvalue())
    assert not list((tmp_path / "egoloc-cache").rglob("*.png"))


def test_methods_says_where_the_human_images_go(capsys):
    assert main(["methods"]) == 0                 # locate --help points there for each backend
    out = " ".join(capsys.readouterr().out.split())
    assert f"in {IMAGE_FOLDER}/" in out and "human" in out


@pytest.mark.parametrize("answers", ["2", "-1", "9", "1", "5"])
def test_the_question_count_never_passes_its_bound(tmp_path, answers):
    cfg = LocateConfig()                          # fast sampling: a third question only on disagreement
    res, err = _run(tmp_path, lambda n: answers if int(answers) <= n else str(n), cfg=cfg)
    heads = re.findall(r"\[egoloc human\] question (\d+)( of at most (\d+))?:", err)
    assert len(heads) == res["vlm_calls"] <= cfg.question_budget()
    assert all(n == str(cfg.question_budget()) for _, _, n in heads)


def test_every_interaction_shows_the_count_without_a_bound(tmp_path):
    from egoloc.vlm.base import ClipContext, VLMRequest

    assert LocateConfig(interactions="all").question_budget() is None     # the events are what it finds
    err = io.StringIO()
    b = HumanBackend(image_dir=tmp_path, stdin=io.StringIO("yes\n"), stderr=err)
    b.bind(ClipContext(None, None, out_dir=tmp_path, questions=None))
    b.complete(VLMRequest(kind="state", event="contact", prompt="Is the hand touching?", image_png=b"png",
                          frames=(3,)))
    assert "question 1: contact, one frame" in err.getvalue()


def test_evaluate_shows_a_person_no_truth_and_keeps_the_images_under_out(tmp_path, monkeypatch, capsys):
    # the progress line after a clip must not tell the person answering the next one the truth,
    # and the images lie under the evaluation's output folder, not in a temporary one
    data = tmp_path / "d"
    for k in range(2):
        tiny_clip(data / f"c{k}", k)
    err = io.StringIO()
    monkeypatch.setattr("sys.stdin", Person(err, lambda n: "1"))
    monkeypatch.setattr("sys.stderr", err)
    monkeypatch.setenv("EGOLOC_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "o"
    rc = main(["evaluate", str(data), "--out", str(out), "--vlm", "human", "--jobs", "1", "--trials", "1",
               "--methods", "egoloc"])
    assert rc == 0, err.getvalue()
    said = err.getvalue() + capsys.readouterr().out
    progress = re.findall(r"\[\d+/\d+\] c\d[^\n]*", said)
    assert len(progress) == 2 and not any("gt" in ln or "true" in ln for ln in progress), progress
    assert list(out.rglob(f"{IMAGE_FOLDER}/*/*.png"))
