"""The one prompt table: the paper's universal prompts (Sec. IV-B), verbatim, plus the answer
format instruction that makes replies machine-readable. Nothing else in EgoLoc writes prompt text.

The separation discriminator is not given in the paper; it is the contact discriminator with the
two states swapped, so that "yes" always means "the frame shows the state after the event".

A named target (`--object "the red mug"`, for scenes with several objects) replaces the words
"the object" in the questions; without it the prompts are the universal ones, verbatim.

The per-frame state question ("frames", docs/state-question.md) asks, for each numbered tile,
whether the named hand is free, holding (or touching) an object and which one, or not visible;
the names of objects already named in the clip are offered back (egoloc.vlm.objects).

Views (`--view ego|third`): the camera is worn ("the wearer's right hand") or not ("the person's
right hand", named from the person's own point of view, not the image's left or right).
"""
from __future__ import annotations

from ..cache import key_hash

#: the question itself, per request kind and event (the paper's wording)
QUESTIONS: dict[str, dict[str, str]] = {
    "tile": {
        "contact": "Choose the number that is closest to the moment when 'Grasping the object' started",
        "separation": "Choose the number that is closest to the moment when 'Grasping the object' ended",
    },
    "state": {
        "contact": "Determine whether the hand and the object are in obvious contact rather than separation",
        "separation": "Determine whether the hand and the object are in obvious separation rather than contact",
    },
    "pair": {
        "change": "Between the first and the second frame, determine whether the hand started touching an object "
                  "(contact), stopped touching an object (separation), or neither",
    },
    "frames": {
        "state": "For each numbered frame, determine whether the hand is touching or holding an object, "
                 "and which object",
    },
}

#: how to answer; {n} is the number of tiles in the grid
ANSWER_FORMAT: dict[str, str] = {
    "tile": ("The image is a grid of {n} frames in chronological order, numbered 1 to {n}. "
             "Reply with only the number, or -1 if none of the frames fits."),
    "state": "Reply with only yes or no.",
    "pair": ("The image shows two frames of the video side by side, the earlier one on the left. "
             "Reply with only one word: contact, separation or neither."),
    "frames": ("The image is a grid of {n} frames in chronological order, numbered 1 to {n}. "
               "Reply with exactly one line per frame, in order, each one of: "
               "'N: free' (touching nothing), 'N: holding <short name of the object>' (touching or holding it) "
               "or 'N: not visible' (the hand cannot be seen); for example '1: free' and '2: holding red mug'."),
}

#: prefixed when a question is about one of the wearer's hands
HAND_PREFIX = "Look only at the wearer's {hand} hand. "

VIEWS = ("ego", "third")
#: the hand prefix per view: in third view the camera is not worn
HAND_PREFIXES: dict[str, str] = {
    "ego": HAND_PREFIX,
    "third": "Look only at the person's {hand} hand (their own {hand}, not the {hand} side of the image). ",
}

#: appended to a per-frame state question once objects have been named in the clip
NAMES_OFFERED = "Objects named before: {names}. Use the same name for the same object."

#: appended once when a reply could not be parsed (the re-ask)
REASK = "Your previous reply could not be read. Answer again with nothing but the answer."

#: the questions of the paper's task; their hash is the one provenance has always recorded
PAPER_KINDS = ("tile", "state", "pair")


def _paper(table: dict) -> dict:
    return {k: table[k] for k in PAPER_KINDS}


PROMPT_HASH: str = key_hash({"questions": _paper(QUESTIONS), "format": _paper(ANSWER_FORMAT), "reask": REASK,
                             "hand": HAND_PREFIX})
#: the per-frame state question's own hash (recorded by what asks it)
FRAMES_PROMPT_HASH: str = key_hash({"question": QUESTIONS["frames"], "format": ANSWER_FORMAT["frames"],
                                    "names": NAMES_OFFERED, "hands": HAND_PREFIXES, "reask": REASK})

#: the words of the universal prompts that a named target replaces
UNIVERSAL_TARGET = "the object"


def prompt_hash(target: str | None = None, view: str = "ego") -> str:
    """The hash recorded in provenance: PROMPT_HASH for the universal prompts in ego view."""
    check_view(view)
    if not target and view == "ego":
        return PROMPT_HASH
    material = {"questions": _paper(QUESTIONS), "format": _paper(ANSWER_FORMAT), "reask": REASK, "object": str(target)}
    if view != "ego":
        material.update(view=view, hand=HAND_PREFIXES[view])
    return key_hash(material)


def check_view(view: str) -> None:
    if view not in VIEWS:
        raise ValueError(f"view must be one of {', '.join(VIEWS)} (got {view!r})")


def build_prompt(kind: str, event: str, n_tiles: int = 1, target: str | None = None, *,
                 hand: str | None = None, view: str = "ego", names: tuple[str, ...] = ()) -> str:
    """The full text sent with one image: a hand's name, when given, leads the question (worded
    for the `view`); `target` names the object ("the red mug"); `names` are the objects already
    named in the clip, offered back by a per-frame state question."""
    try:
        question = QUESTIONS[kind][event]
    except KeyError:
        raise ValueError(f"no prompt for kind={kind!r}, event={event!r}") from None
    check_view(view)
    if target:
        question = question.replace(UNIVERSAL_TARGET, " ".join(str(target).split()))
    lead = HAND_PREFIXES[view].format(hand=hand) if hand is not None else ""
    text = f"{lead}{question}. {ANSWER_FORMAT[kind].format(n=n_tiles)}"
    if names and kind == "frames":
        text += " " + NAMES_OFFERED.format(names=", ".join(names))
    return text


def reask_prompt(prompt: str) -> str:
    return f"{prompt}\n{REASK}"
