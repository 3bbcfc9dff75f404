"""The action grammar: sub-actions rendered as text, and model output parsed back.

NaVIDA's release text is ``forward 75 cm``, ``turn left 30 degree``, ``turn right 15 degree``
and ``stop``, sub-actions joined by ``", "``. NaVILA (``The next action is move forward 75
cm.``) and StreamVLN (one arrow per atomic action) are available as render styles.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from enum import StrEnum
from typing import NamedTuple

from navida_data.actions import Action, Units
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
    """Parse NaVIDA-style model output the way NaVIDA's evaluator does.

    Split on ``", "``; each piece is read by its keyword (``stop``, ``forward``, ``left``,
    ``right``) and its first integer; a movement executes ``min(3, round(value / unit))``
    atomic steps. Raises :class:`GrammarError` on a piece it cannot read, or on a movement that
    rounds to zero steps.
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
