"""The paper's IDS data ablations as pure functions: the MCQ form and action noise.

* MCQ (the paper's appendix): the IDS question with four options, the true chunk and three
  distractor chunks of the same record's chunking (distinct texts), the true position drawn; the
  answer is its letter.
* Noise (the release's ``noise_action``): before chunking, each non-STOP action is replaced, with
  probability 0.7, by a uniform draw from 1..3 (one draw per action, a second when replaced).

Both draw from a generator per (seed, variant, record) from a stable hash, like HPAC.
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import StrEnum

import numpy as np

from navida_data.core.actions import Action

MCQ_PROMPT = (
    "Imagine you are a robot programmed for navigation tasks. You have been given an image of current view "
    "and an image of the goal view. Analyze the two images to predict the navigation action that would move "
    "the robot from the current viewpoint to the goal view. Select the correct answer from the four options "
    "(A, B, C, or D). Options: \n A. {} \n B. {} \n C. {} \n D. {}"
)
"""The paper's MCQ prompt (appendix), without its ``<image>`` placeholders as the release's prompts."""

LETTERS = "ABCD"
NOISE_P = 0.7


class IdsVariant(StrEnum):
    """IDS sample variants: the release's (plain), multiple choice (mcq), noised actions (noised)."""

    plain = "plain"
    mcq = "mcq"
    noised = "noised"


def noise_actions(actions: Sequence[int], rng: np.random.Generator, p: float = NOISE_P) -> list[int]:
    """The release's ``noise_action`` over an episode: each non-STOP action replaced, with
    probability ``p``, by a uniform draw from 1..3 (which may equal it)."""
    out = []
    for a in actions:
        if rng.random() < p and a != Action.STOP:
            out.append(int(rng.integers(1, 4)))
        else:
            out.append(int(a))
    return out


def mcq_options(true_text: str, pool: Sequence[str], rng: np.random.Generator) -> tuple[list[str], int] | None:
    """Four options (the true text at a drawn position, three distinct others from ``pool``, in
    the pool's order of first appearance before the draw) and the true index; None when the pool
    has fewer than three texts other than the true one."""
    others = [t for t in dict.fromkeys(pool) if t != true_text]
    if len(others) < 3:
        return None
    picks = [others[int(i)] for i in rng.choice(len(others), size=3, replace=False)]
    pos = int(rng.integers(4))
    return picks[:pos] + [true_text] + picks[pos:], pos


def mcq_prompt(options: Sequence[str]) -> str:
    return MCQ_PROMPT.format(*options)
