"""The one prompt table: the paper's universal prompts (Sec. IV-B), verbatim, plus the answer
format instruction that makes replies machine-readable. Nothing else in EgoLoc writes prompt text.

The separation discriminator is not given in the paper; it is the contact discriminator with the
two states swapped, so that "yes" always means "the frame shows the state after the event".

A named target (`--object "the red mug"`, for scenes with several objects) replaces the words
"the object" in the questions; without it the prompts are the universal ones, verbatim.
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
}

#: how to answer; {n} is the number of tiles in the grid
ANSWER_FORMAT: dict[str, str] = {
    "tile": ("The image is a grid of {n} frames in chronological order, numbered 1 to {n}. "
             "Reply with only the number, or -1 if none of the frames fits."),
    "state": "Reply with only yes or no.",
    "pair": ("The image shows two frames of the video side by side, the earlier one on the left. "
             "Reply with only one word: contact, separation or neither."),
}

#: prefixed when a question is about one of the wearer's hands
HAND_PREFIX = "Look only at the wearer's {hand} hand. "

#: appended once when a reply could not be parsed (the re-ask)
REASK = "Your previous reply could not be read. Answer again with nothing but the answer."

PROMPT_HASH: str = key_hash({"questions": QUESTIONS, "format": ANSWER_FORMAT, "reask": REASK, "hand": HAND_PREFIX})

#: the words of the universal prompts that a named target replaces
UNIVERSAL_TARGET = "the object"


def prompt_hash(target: str | None = None) -> str:
    """The hash recorded in provenance: PROMPT_HASH for the universal prompts."""
    if not target:
        return PROMPT_HASH
    return key_hash({"questions": QUESTIONS, "format": ANSWER_FORMAT, "reask": REASK, "object": str(target)})


def build_prompt(kind: str, event: str, n_tiles: int = 1, target: str | None = None, *,
                 hand: str | None = None) -> str:
    """The full text sent with one image: a hand's name, when given, leads the question; `target`
    names the object ("the red mug")."""
    try:
        question = QUESTIONS[kind][event]
    except KeyError:
        raise ValueError(f"no prompt for kind={kind!r}, event={event!r}") from None
    if target:
        question = question.replace(UNIVERSAL_TARGET, " ".join(str(target).split()))
    lead = HAND_PREFIX.format(hand=hand) if hand is not None else ""
    return f"{lead}{question}. {ANSWER_FORMAT[kind].format(n=n_tiles)}"


def reask_prompt(prompt: str) -> str:
    return f"{prompt}\n{REASK}"
