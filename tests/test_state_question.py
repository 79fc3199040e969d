"""The per-frame state question (DESIGN section 9, docs/state-question.md) through the client: a
malformed or partial answer is re-asked once, then a recorded failure; object names are offered
back and resolved; the prompts per view; the human backend's display; the offline judge's
"not visible" where the detector lost the hand; `--view` on locate, and the paper's prompts
and their hash unchanged."""
from __future__ import annotations

import io

import pytest

from batch_helpers import tiny_clip
from egoloc.vlm.base import Backend, ClipContext, VLMReply
from egoloc.vlm.client import VLMClient
from egoloc.vlm.prompts import FRAMES_PROMPT_HASH, PROMPT_HASH, build_prompt, prompt_hash

PNG = b"\x89PNG grid"


class Scripted(Backend):
    """Replies in order; records the prompts it got."""

    name, model = "scripted", "scripted"

    def __init__(self, *replies: str):
        self.replies, self.prompts = list(replies), []

    def complete(self, req):
        self.prompts.append(req.prompt)
        return VLMReply(text=self.replies.pop(0))


def _client(*replies):
    b = Scripted(*replies)
    return VLMClient(b, use_cache=False, max_retries=0), b


def test_malformed_answer_is_reasked_once_then_a_recorded_failure():
    c, b = _client("1: free\n2: maybe", "1: free")          # a word that is no state; then a partial answer
    ans = c.frame_states(PNG, [10, 11], hand="right")
    assert not ans.ok and not ans.states and len(b.prompts) == 2
    assert "unreadable reply after one re-ask" in ans.error and "no answer for frame 2" in ans.error
    assert b.prompts[1].endswith("Answer again with nothing but the answer.")
    assert c.stats.failures == 1 and c.stats.reasks == 1


def test_partial_answer_then_a_whole_one_is_read():
    c, b = _client("1: free", "1: free\n2: holding the red mug")
    ans = c.frame_states(PNG, [10, 14])
    assert ans.ok and [(s.frame, s.state, s.object) for s in ans.states] == \
        [(10, "free", None), (14, "holding", "red mug")]
    assert len(b.prompts) == 2


def test_object_names_are_offered_back_and_resolved_to_the_first_name():
    c, b = _client("1: holding red mug\n2: holding red mug", "1: holding mug\n2: holding blue cup\n3: free")
    first = c.frame_states(PNG, [0, 1], hand="left")
    second = c.frame_states(PNG, [2, 3, 4], hand="left")
    assert "Objects named before" not in b.prompts[0]
    assert "Objects named before: red mug." in b.prompts[1]
    assert [s.object for s in first.states] == ["red mug", "red mug"]
    assert [s.object for s in second.states] == ["red mug", "blue cup", None]   # "mug" is the red mug
    assert c.objects.names == ("red mug", "blue cup")


def test_names_start_afresh_per_clip(tmp_path):
    from egoloc.clip import load_clip

    c, b = _client("1: holding red mug", "1: holding red mug")
    clip = load_clip(tiny_clip(tmp_path / "k", 3))
    c.bind(ClipContext(clip))
    c.frame_states(PNG, [0])
    c.bind(ClipContext(clip))
    c.frame_states(PNG, [0])
    assert "Objects named before" not in b.prompts[1]


def test_prompts_per_view_and_the_paper_prompts_unchanged():
    ego = build_prompt("frames", "state", 4, hand="right")
    third = build_prompt("frames", "state", 4, hand="right", view="third")
    assert "the wearer's right hand" in ego and "the person's right hand" in third and "wearer" not in third
    assert "'N: free'" in ego and "'N: not visible'" in ego and "numbered 1 to 4" in ego
    assert build_prompt("pair", "change", hand="left", view="third").startswith("Look only at the person's left hand")
    assert build_prompt("tile", "contact", 4, hand="left") == build_prompt("tile", "contact", 4, hand="left", view="ego")
    # the hash provenance records for the paper's prompts is what it was before the state question
    assert PROMPT_HASH == "cef4b0697ff4927c" and prompt_hash("the red mug") == "24e7650ec5150dfa"
    assert prompt_hash(None, "third") not in (PROMPT_HASH, prompt_hash("the red mug"))
    assert len(FRAMES_PROMPT_HASH) == 16 and FRAMES_PROMPT_HASH != PROMPT_HASH
    with pytest.raises(ValueError):
        build_prompt("frames", "state", 2, view="side")


def test_human_answers_each_tile_and_equals_repeats():
    from egoloc.vlm.human import HumanBackend

    err = io.StringIO()
    b = HumanBackend(stdin=io.StringIO("free\n=\nholding red mug\nnot visible\n"), stderr=err)
    ans = VLMClient(b, use_cache=False, max_retries=0).frame_states(PNG, [103, 104, 105, 106], hand="right")
    assert ans.ok and [(s.state, s.object) for s in ans.states] == \
        [("free", None), ("free", None), ("holding", "red mug"), ("not_visible", None)]
    shown = err.getvalue()
    assert "the state of each of 4 frames" in shown and "frame 4 of 4>" in shown and "image: " in shown
    assert "the wearer's right hand" in shown and "103" not in shown      # the question, no clip frame numbers


def test_human_end_of_input_is_a_recorded_failure():
    from egoloc.vlm.human import HumanBackend

    c = VLMClient(HumanBackend(stdin=io.StringIO("free\n"), stderr=io.StringIO()), use_cache=False, max_retries=0)
    ans = c.frame_states(PNG, [0, 1])
    assert not ans.ok and "standard input is closed" in ans.error


def test_locate_records_the_view_only_when_third(tmp_path):
    from egoloc.cache import read_json
    from egoloc.cli import main

    clip = tiny_clip(tmp_path / "kitchen", 3)
    for view in ("ego", "third"):
        out = tmp_path / view
        argv = ["locate", str(clip), "--out", str(out), "--vlm", "sim:tau=0,lapse=0", "--quiet"]
        assert main(argv + (["--view", view] if view == "third" else [])) == 0
        prov = read_json(out / "result.json")["provenance"]
        if view == "ego":
            assert prov["prompts"] == {"object": None, "hash": PROMPT_HASH} and "view" not in prov["params"]
        else:
            assert prov["prompts"]["view"] == "third" and prov["prompts"]["hash"] == prompt_hash(None, "third")
            assert prov["params"]["view"] == "third"


def test_bad_view_is_a_usage_error(tmp_path, capsys):
    from egoloc.cli import main

    clip = tiny_clip(tmp_path / "kitchen", 3)
    with pytest.raises(SystemExit) as e:
        main(["locate", str(clip), "--out", str(tmp_path / "o"), "--view", "side"])
    assert e.value.code == 2 and "Traceback" not in capsys.readouterr().err


def test_offline_judge_says_not_visible_where_the_detector_lost_the_hand(tmp_path):
    import numpy as np

    from egoloc.clip import load_clip
    from egoloc.motion import compute_track
    from egoloc.synth import render_clip
    from egoloc.vlm.heuristic import HeuristicBackend

    p = render_clip(tmp_path / "lost", seed=1, scene="lost", fps=5.0, size=(64, 48))
    clip = load_clip(p)
    lost = np.load(p / "gt" / "masks_lost.npy")
    c = VLMClient(HeuristicBackend(), use_cache=False)
    c.bind(ClipContext(clip, compute_track(clip, mode="3d")))
    seen = np.isfinite(np.load(p / "gt" / "hand_right_cam0.npy")).all(axis=1)
    frames = [int(f) for f in np.nonzero(lost)[0][:6]] + [int(f) for f in np.nonzero(~lost & seen)[0][:6]]
    ans = c.frame_states(PNG, frames, hand="right")
    assert ans.ok, ans.error
    for s in ans.states:
        assert (s.state == "not_visible") == bool(lost[s.frame]), s
        if s.state == "holding":
            assert s.object.endswith(" object")                 # "<colour> object"


def test_evaluate_passes_the_view_to_every_method(tmp_path):
    from egoloc.cache import read_json
    from egoloc.cli import main

    tiny_clip(tmp_path / "data" / "a", 3)
    for view in ("ego", "third"):
        argv = ["evaluate", str(tmp_path / "data"), "--out", str(tmp_path / view), "--methods", "greedy",
                "--vlm", "sim:tau=0,lapse=0", "--trials", "1"]
        assert main(argv + ["--view", view]) == 0
        params = read_json(tmp_path / view / "metrics.json")["methods"]["greedy"]["params"]
        assert params.get("view") == (None if view == "ego" else "third")


def test_a_per_frame_answer_gets_room_for_every_tile():
    from egoloc.vlm.base import VLMRequest, reply_tokens
    from egoloc.vlm.openai_backend import OpenAIBackend

    frames = VLMRequest(kind="frames", event="state", prompt="p", image_png=PNG, frames=tuple(range(16)))
    tile = VLMRequest(kind="tile", event="contact", prompt="p", image_png=PNG, frames=tuple(range(16)))
    assert reply_tokens(tile, 64) == 64 and reply_tokens(frames, None) is None
    assert reply_tokens(frames, 16) >= 16 * 8 and reply_tokens(frames, 10_000) == 10_000
    b = OpenAIBackend("gpt-4o", base_url="http://vlm.invalid/v1", env={"OPENAI_API_KEY": "x"})
    assert b.request_body(tile)["max_tokens"] == 64
    assert b.request_body(frames)["max_tokens"] == reply_tokens(frames, 64) > 64


def test_object_names_are_scrubbed_like_any_reply_text():
    key = "sk-proj-Abc123Def456Ghi789Jkl012Mno345"

    class Leaky(Scripted):
        def secrets(self):
            return (key,)

    b = Leaky(f"1: holding {key} mug\n2: holding the red mug, which the wearer lifts very slowly now")
    c = VLMClient(b, use_cache=False, max_retries=0)
    ans = c.frame_states(PNG, [0, 1])
    assert ans.ok and all(key not in (s.object or "") and "Abc123" not in (s.object or "") for s in ans.states)
    assert key not in ans.raw and ans.states[0].object == "mug"
    assert ans.states[1].object == "mug"          # "red mug" ends with the words of the first name: that object
    assert all(len(n) <= 40 and len(n.split()) <= 4 for n in c.objects.names)
