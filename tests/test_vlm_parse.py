"""The one answer parser: the reply shapes real models produce, and that it never raises."""
from __future__ import annotations

import pytest
from hypothesis import given, settings, strategies as st

from egoloc.vlm.parse import parse_state, parse_tile
from egoloc.vlm.prompts import PROMPT_HASH, QUESTIONS, build_prompt, reask_prompt


@pytest.mark.parametrize("text,tile", [
    ("3", 3), (" 3\n", 3), ("3.", 3), ("The answer is 3.", 3), ("Answer: 2", 2), ('{"answer": 3}', 3),
    ('{"number": "3"}', 3), ('{"Tile": 4}', 4), ("```json\n{\"answer\": 2}\n```", 2), ("**3**", 3),
    ("#3", 3), ("Tile 4", 4), ("I choose 1.", 1), ("Number 3", 3), ("3.0", 3),
    ("The grid has 4 frames; the answer is 2", 2),
    ("Tile 2 shows the hand far away and tile 3 shows contact. Final answer: 3", 3),
    ("Looking at frames 1-4, I would pick 4", 4),
    ("<think>maybe 1 or 2</think>2", 2),
    ("2\n\nExplanation: in frame 2 the hand touches; in frame 1 it does not.", 2),
    ("**4**\nTiles 1-3 show the hand approaching.", 4),
])
def test_tile_numbers(text, tile):
    p = parse_tile(text, 4)
    assert p.ok and p.tile == tile and not p.none, (text, p)


@pytest.mark.parametrize("text", ["-1", "Answer: -1", '{"answer": -1}', "None of them", "none",
                                  "I can't see the hand touching the object in any frame, so -1."])
def test_tile_none(text):
    p = parse_tile(text, 4)
    assert p.ok and p.none and p.tile is None


@pytest.mark.parametrize("text,why", [
    ("7", "out of range"), ("0", "out of range"), ("Answer: 12", "out of range"), ('{"answer": 5}', "out of range"),
    ("", "empty"), ("   ", "empty"), ("I can't help with that.", "declined"),
    ("I'm sorry, but I cannot determine which of the 4 frames shows it.", "declined"),
    ("2 or 3", "several"), ("Tile 2 or tile 3, hard to say", "several"), ("maybe the hand", "no number"),
])
def test_tile_failures(text, why):
    p = parse_tile(text, 4)
    assert not p.ok and p.tile is None and why in p.error


@pytest.mark.parametrize("text,contact_q,separation_q", [
    # plain yes/no answers the question asked (separation question: yes = in obvious separation)
    ("Yes", True, True), ("yes.", True, True), ("No", False, False), ("no.", False, False),
    ("**Yes**", True, True), ("True", True, True), ("false", False, False), ("y", True, True), ("n", False, False),
    ('{"answer": "yes"}', True, True), ('{"answer": false}', False, False), ("Answer: no", False, False),
    ("Yes, the hand is holding the cup.", True, True), ("No, there is a gap between them.", False, False),
    # a statement of the state means the same whichever question was asked
    ("They are in contact.", True, False), ("The hand is touching the object", True, False),
    ("The hand is not in contact with the object", False, True), ("They are separated.", False, True),
    ("No contact is visible", False, True), ('{"contact": true}', True, False), ('{"separated": true}', False, True),
    ("They are not separated", True, False), ("Contact.", True, False), ("Separation", False, True),
])
def test_state_answers(text, contact_q, separation_q):
    pc, ps = parse_state(text, "contact"), parse_state(text, "separation")
    assert pc.ok and pc.value is contact_q, (text, pc)
    assert ps.ok and ps.value is separation_q, (text, ps)


@pytest.mark.parametrize("text", ["", "I cannot tell from this image.", "maybe", "Hmm, either yes or no",
                                  "in contact rather than separation or separated"])
def test_state_failures(text):
    p = parse_state(text, "contact")
    assert not p.ok and p.value is None and p.error


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=300), st.integers(min_value=1, max_value=16))
def test_tile_parser_never_raises(text, n):
    p = parse_tile(text, n)
    assert p.ok in (True, False)
    if p.ok:
        assert p.none != (p.tile is not None)
        assert p.none or 1 <= p.tile <= n
    else:
        assert p.error and p.tile is None


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet=st.sampled_from(list("0123456789-., {}\":answerTilYesNo*#\n")), max_size=60),
       st.integers(min_value=1, max_value=16))
def test_tile_parser_on_answer_like_text(text, n):
    p = parse_tile(text, n)
    assert (p.ok and (p.none or 1 <= p.tile <= n)) or (not p.ok and p.error)


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=300), st.sampled_from(["contact", "separation"]))
def test_state_parser_never_raises(text, event):
    p = parse_state(text, event)
    assert (p.ok and isinstance(p.value, bool)) or (not p.ok and p.value is None and p.error)


@given(st.integers(min_value=1, max_value=16), st.integers(min_value=-3, max_value=40))
def test_bare_number_round_trip(n, v):
    p = parse_tile(str(v), n)
    if v == -1:
        assert p.ok and p.none
    elif 1 <= v <= n:
        assert p.ok and p.tile == v
    else:
        assert not p.ok


def test_prompts_are_the_papers_verbatim():
    assert build_prompt("tile", "contact", 4).startswith(
        "Choose the number that is closest to the moment when 'Grasping the object' started")
    assert build_prompt("tile", "separation", 9).startswith(
        "Choose the number that is closest to the moment when 'Grasping the object' ended")
    assert build_prompt("state", "contact").startswith(
        "Determine whether the hand and the object are in obvious contact rather than separation")
    assert "1 to 9" in build_prompt("tile", "contact", 9) and "-1" in build_prompt("tile", "contact", 9)
    assert "yes or no" in build_prompt("state", "separation")
    assert QUESTIONS["state"]["separation"] != QUESTIONS["state"]["contact"]
    assert reask_prompt("Q").startswith("Q\n")
    assert len(PROMPT_HASH) == 16
    with pytest.raises(ValueError):
        build_prompt("tile", "grasp")


# ---- the per-frame state question ------------------------------------------------------------

from egoloc.vlm.parse import TileState, parse_frame_states, states_text  # noqa: E402


def _states(text, n):
    p = parse_frame_states(text, n)
    return [(s.state, s.object) for s in p.states] if p.ok else p.error


@pytest.mark.parametrize("text", [
    "1: free\n2: holding red mug\n3: not visible",
    "1. Free\n2. Holding the red mug.\n3. Not visible",
    "**1**: free; **2**: holding: The Red Mug; **3**: hand not visible",
    "Frame 1 - free\nFrame 2 - touching red mug (left side)\nFrame 3 - out of view",
    '{"1": "free", "2": "holding red mug", "3": "not visible"}',
    '```json\n[{"frame": 1, "state": "free"}, {"frame": 2, "state": "holding", "object": "red mug"},'
    ' {"frame": 3, "state": "not visible"}]\n```',
    '{"answers": ["free", "holding red mug", "not visible"]}',
    "free\nholding red mug\nnot visible",
])
def test_frame_states_read_every_form(text):
    assert _states(text, 3) == [("free", None), ("holding", "red mug"), ("not_visible", None)]


@pytest.mark.parametrize("text, why", [
    ("1: free\n2: holding red mug", "no answer for frame 3"),                     # partial
    ("1: free\n3: free", "no answer for frame 2"),
    ("1: free\n2: free\n2: holding mug\n3: free", "two different answers for frame 2"),
    ("1: free\n2: free\n3: free\n4: free", "out of range"),
    ("1: free\n2: maybe\n3: free", "frame 2"),                                    # no state
    ("1: free\n2: holding\n3: free", "frame 2"),                                  # holding what?
    ("free\nfree", "no numbered answers"),                                        # two lines for three tiles
    ("", "empty reply"),
    ("I'm sorry, I cannot help with that.", "declined"),
    ('{"1": "free", "two": "free", "3": "free"}', "no numbered answers"),
])
def test_frame_states_partial_or_malformed_is_a_failure_with_its_reason(text, why):
    p = parse_frame_states(text, 3)
    assert not p.ok and not p.states and why in p.error, p.error


def test_frame_states_repeated_same_answer_and_holding_nothing():
    assert _states("1: free\n1: free\n2: holding nothing", 2) == [("free", None), ("free", None)]


def test_frame_states_object_names_are_bounded_and_scrubbed():
    long = "holding " + "very " * 30 + "big red mug"
    (st, name), = _states(f"1: {long}", 1)
    assert st == "holding" and len(name) <= 40 and len(name.split()) <= 4
    (st, name), = _states("1: holding The `RED` mug!!", 1)
    assert name == "red mug"
    assert not parse_frame_states(None, 2).ok and not parse_frame_states(12345, 1).ok


def test_states_text_reads_back_to_the_same_answer():
    states = (TileState("free"), TileState("holding", "red mug"), TileState("not_visible"))
    assert parse_frame_states(states_text(states), 3).states == states


@settings(max_examples=150, deadline=None)
@given(st.text(max_size=300), st.integers(1, 12))
def test_frame_states_never_raises_and_is_all_or_nothing(text, n):
    p = parse_frame_states(text, n)
    assert (p.ok and len(p.states) == n and p.error is None) or (not p.ok and not p.states and p.error)


@pytest.mark.parametrize("word", ["frame", "tile", "image", "picture", "no"])
def test_an_object_named_like_a_tile_marker_keeps_its_name(word):
    # "holding black frame" then "2: free": the marker never reaches across the line end
    assert _states(f"1: holding black {word}\n2: free\n3: holding screw", 3) == [
        ("holding", f"black {word}"), ("free", None), ("holding", "screw")]
