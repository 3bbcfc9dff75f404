"""The action grammar: sub-actions rendered as text, and model output parsed back.

NaVIDA's release text is ``forward 75 cm``, ``turn left 30 degree``, ``turn right 15 degree``
and ``stop``, sub-actions joined by ``", "``. NaVILA (``The next action is move forward 75
cm.``) and StreamVLN (one arrow per atomic action) are available as render styles.

Two readers: :func:`parse` is strict (it validates data and raises on text outside the
grammar); :func:`read_model_output` is the release evaluator's lenient reading, for anything
that scores what a model wrote.
"""

from __future__ import annotations

import math
import random
import re
from collections.abc import Iterable, Sequence
from enum import StrEnum
from typing import NamedTuple

from navida_data.core.actions import Action, Units
from navida_data.errors import GrammarError

MAX_UNITS_PER_SUBACTION = 3
"""NaVIDA's evaluator executes at most this many atomic steps per sub-action."""


class SubAction(NamedTuple):
    """``count`` repetitions of one atomic ``action``."""

    action: int
    count: int  # type: ignore[assignment]  # shadows tuple.count on purpose: the schema's field name


class Style(StrEnum):
    """Text styles of the action grammar."""

    navida = "navida"
    navila = "navila"
    streamvln = "streamvln"


SEPARATOR = ", "
_ARROWS = {Action.FORWARD: "↑", Action.TURN_LEFT: "←", Action.TURN_RIGHT: "→", Action.STOP: "STOP"}


def expand(subs: Iterable[SubAction]) -> list[int]:
    """The atomic actions of a sequence of sub-actions."""
    out: list[int] = []
    for s in subs:
        out.extend([int(s.action)] * int(s.count))
    return out


def canonical(subs: Iterable[SubAction]) -> list[SubAction]:
    """The same atomic actions in the fewest sub-actions: runs of one action merged, each sub-action up to
    ``MAX_UNITS_PER_SUBACTION`` steps (``forward 25 cm, forward 75 cm`` -> ``forward 75 cm, forward 25 cm``;
    a stop stays one)."""
    out: list[SubAction] = []
    for a in expand(subs):
        if out and out[-1].action == a and a != Action.STOP and out[-1].count < MAX_UNITS_PER_SUBACTION:
            out[-1] = SubAction(a, out[-1].count + 1)
        else:
            out.append(SubAction(a, 1))
    return out


def _phrase(sub: SubAction, units: Units) -> str:
    a, n = Action(sub.action), int(sub.count)
    if a == Action.STOP:
        return "stop"
    if a == Action.FORWARD:
        return f"forward {_fmt(n * units.forward_m * 100)} cm"
    side = "left" if a == Action.TURN_LEFT else "right"
    return f"turn {side} {_fmt(n * units.turn_deg)} degree"


def _fmt(value: float) -> str:
    r = round(value)
    return str(int(r)) if abs(value - r) < 1e-6 else f"{value:g}"


def render(subs: Sequence[SubAction], units: Units = Units(), style: Style = Style.navida) -> str:
    """Render sub-actions as text in ``style``."""
    if not subs:
        raise ValueError("cannot render an empty chunk")
    if style == Style.streamvln:
        return "".join(_ARROWS[Action(a)] for a in expand(subs))
    text = SEPARATOR.join(_phrase(s, units) for s in subs)
    if style == Style.navila:
        text = text.replace("forward", "move forward")
        return f"The next action is {text}."
    return text


_INT = re.compile(r"-?\d+")


def parse(text: str, units: Units = Units()) -> list[SubAction]:
    """Parse NaVIDA-style action text strictly (for validating data, not for scoring a model).

    Split on ``", "``; each piece is read by its keyword (``stop``, ``forward``, ``left``,
    ``right``) and its first integer; a movement executes ``min(3, round(value / unit))``
    atomic steps. Raises :class:`GrammarError` on a piece it cannot read, or on a movement that
    rounds to zero steps. Scoring a model's output uses :func:`read_model_output` instead.
    """
    if not isinstance(text, str) or not text.strip():
        raise GrammarError(str(text), "empty text")
    out: list[SubAction] = []
    for piece in text.strip().rstrip(".").split(SEPARATOR):
        p = piece.strip().lower()
        if p == "stop" or (p.startswith("stop") and not _INT.search(p)):
            out.append(SubAction(int(Action.STOP), 1))
            continue
        if "forward" in p:
            action, unit = Action.FORWARD, units.forward_m * 100
        elif "left" in p:
            action, unit = Action.TURN_LEFT, units.turn_deg
        elif "right" in p:
            action, unit = Action.TURN_RIGHT, units.turn_deg
        else:
            raise GrammarError(text, f"no action keyword in {piece!r}")
        m = _INT.search(p)
        if m is None:
            raise GrammarError(text, f"no number in {piece!r}")
        value = int(m.group())
        steps = min(MAX_UNITS_PER_SUBACTION, round(value / unit))
        if steps <= 0:
            raise GrammarError(text, f"{piece!r} is less than half a step of {unit:g}")
        out.append(SubAction(int(action), steps))
    return out


RELEASE_EVAL_SEED = 41
"""The seed NaVIDA's evaluator gives Python's ``random`` before an evaluation run."""

RELEASE_EXECUTED_SUBACTIONS = 2
"""NaVIDA's evaluator executes only the first ``select_action_idx = 2`` sub-actions of a chunk."""

_ANSWER = re.compile(r"<answer>(.*?)</answer>")


class ModelReading(NamedTuple):
    """What NaVIDA's evaluator executes for one model output.

    ``actions`` are the atomic actions in order (the agent's pending list); ``subactions`` the
    executed sub-actions they came from (a random fallback is one atomic step); ``random_draws``
    how many sub-actions fell back to a random action.
    """

    actions: list[int]
    subactions: list[SubAction]
    random_draws: int


def _read_piece(piece: str, units: Units) -> tuple[int | None, float | None]:
    """The evaluator's ``extract_result``: (action, amount) of one sub-action, or (None, None)."""
    m = _ANSWER.search(piece)
    p = (m.group(1) if m else piece).strip().lower()
    if "stop" in p:
        return int(Action.STOP), None
    for keyword, action, unit in (("forward", Action.FORWARD, units.forward_m * 100),
                                  ("left", Action.TURN_LEFT, units.turn_deg),
                                  ("right", Action.TURN_RIGHT, units.turn_deg)):
        if keyword in p:
            n = _INT.search(p)
            return int(action), (unit if n is None else float(n.group()))
    return None, None


def read_model_output(text: str, units: Units = Units(), rng: random.Random | int = RELEASE_EVAL_SEED,
                      max_subactions: int = RELEASE_EXECUTED_SUBACTIONS) -> ModelReading:
    """Read a model's output leniently, exactly as NaVIDA's released evaluator (``src/eval/eval.py``).

    Use this to score a model; validating data uses the strict :func:`parse`. The rules:

    - the whole text is stripped, then split on ``", "`` (comma and space only);
    - each piece is reduced to the text inside its ``<answer>...</answer>`` when it holds both
      tags (the split comes first, as in the release), stripped and lower-cased;
    - ``"stop"`` anywhere in the piece means STOP (``forward 25 cm then stop`` is STOP), else the
      first of ``"forward"``, ``"left"``, ``"right"`` found as a substring picks the action;
    - the amount is the first signed integer (``forward 37.5 cm`` reads 37); no number means
      one unit (``turn right`` is one 15-degree turn);
    - a movement executes ``min(3, round(amount / unit))`` atomic steps (Python's round, so
      ``forward 12 cm`` is zero steps, ``forward 38 cm`` two);
    - only the first ``max_subactions`` (the release's ``select_action_idx = 2``) pieces are
      executed, in order;
    - a piece with no keyword, or zero or fewer steps (empty text, ``forward 12 cm``,
      ``forward -25 cm``), becomes one action drawn uniformly from FORWARD, TURN_LEFT,
      TURN_RIGHT with ``rng.randint(1, 3)``.

    ``rng`` is a :class:`random.Random` that the draws advance (pass one generator seeded with
    :data:`RELEASE_EVAL_SEED` through a whole evaluation to draw as the release does), or an int
    seed for a fresh generator, so a reading is deterministic either way. The one departure:
    an amount too large for a float (hundreds of digits) executes 3 steps (0 if negative), where
    the release raises ``OverflowError``.
    """
    if max_subactions < 1:
        raise ValueError(f"max_subactions must be at least 1, got {max_subactions}")
    gen = random.Random(rng) if isinstance(rng, int) else rng
    actions: list[int] = []
    subs: list[SubAction] = []
    draws = 0
    pieces = [_read_piece(p, units) for p in str(text).strip().split(SEPARATOR)]
    for action, amount in pieces[:max_subactions]:
        steps = 0
        if action == Action.STOP:
            steps = 1
        elif action is not None and amount is not None:
            unit = units.forward_m * 100 if action == Action.FORWARD else units.turn_deg
            ratio = amount / unit
            if math.isinf(ratio):
                steps = MAX_UNITS_PER_SUBACTION if ratio > 0 else 0
            else:
                steps = min(MAX_UNITS_PER_SUBACTION, round(ratio))
        if action is None or steps <= 0:
            action, steps = gen.randint(1, 3), 1
            draws += 1
        subs.append(SubAction(int(action), steps))
        actions.extend([int(action)] * steps)
    return ModelReading(actions, subs, draws)
