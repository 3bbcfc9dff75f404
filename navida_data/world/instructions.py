"""Templated English instructions that name the turns, rooms, doors and landmarks on a path."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from navida_data.core.actions import Action, Pose
from navida_data.world.floorplan import FloorPlan

NEAR_M = 1.4


def _segments(actions: Sequence[int], turn_deg: float) -> list[tuple[str, float, int, int]]:
    """(kind, amount, first step, end step) runs: ('turn', signed degrees) or ('walk', metres)."""
    segs: list[tuple[str, float, int, int]] = []
    i = 0
    while i < len(actions) and actions[i] != Action.STOP:
        j = i
        if actions[i] == Action.FORWARD:
            while j < len(actions) and actions[j] == Action.FORWARD:
                j += 1
            segs.append(("walk", 0.25 * (j - i), i, j))
        else:
            net = 0.0
            while j < len(actions) and actions[j] in (Action.TURN_LEFT, Action.TURN_RIGHT):
                net += turn_deg if actions[j] == Action.TURN_LEFT else -turn_deg
                j += 1
            segs.append(("turn", net, i, j))
        i = j
    # merge walks separated by small corrections
    merged: list[tuple[str, float, int, int]] = []
    for s in segs:
        if s[0] == "turn" and abs(s[1]) < 25 and merged and merged[-1][0] == "walk":
            continue
        if s[0] == "walk" and merged and merged[-1][0] == "walk":
            k, amt, a, _ = merged[-1]
            merged[-1] = (k, amt + s[1], a, s[3])
            continue
        merged.append(s)
    return merged


def _turn_phrase(deg: float, rng: np.random.Generator) -> str:
    side = "left" if deg > 0 else "right"
    a = abs(deg)
    if a >= 150:
        return str(rng.choice(["turn around", "turn all the way around", "make a u-turn"]))
    if a >= 60:
        return str(rng.choice([f"turn {side}", f"make a {side} turn", f"take a {side}"]))
    return str(rng.choice([f"bear {side}", f"veer slightly {side}", f"turn slightly {side}"]))


def _metres(d: float) -> str:
    r = max(0.5, round(d * 2) / 2)
    return f"{r:g} meter" + ("" if r == 1 else "s")


def _landmarks_near(plan: FloorPlan, pts: Sequence[Pose], skip: set[str]) -> list[str]:
    out: list[str] = []
    for lm in plan.landmarks:
        if lm.name in skip:
            continue
        cx, cz = lm.centre_m
        if min(math.hypot(p.x - cx, p.z - cz) for p in pts) < NEAR_M:
            out.append(lm.name)
    return out


def describe(plan: FloorPlan, actions: Sequence[int], poses: Sequence[Pose], turn_deg: float,
             rng: np.random.Generator) -> str:
    """One instruction for the path; deterministic for a given generator state."""
    goal = poses[-1]
    final_lm = None
    best = NEAR_M + 0.4
    for lm in plan.landmarks:
        d = math.hypot(goal.x - lm.centre_m[0], goal.z - lm.centre_m[1])
        if d < best:
            best, final_lm = d, lm.name
    used: set[str] = {final_lm} if final_lm else set()
    clauses: list[str] = []
    room = plan.room_at(poses[0].x, poses[0].z)
    for kind, amount, a, b in _segments(actions, turn_deg):
        if kind == "turn":
            if abs(amount) >= 25:
                clauses.append(_turn_phrase(amount, rng))
            continue
        seg = poses[a:b + 1]
        rooms = [plan.room_at(p.x, p.z) for p in seg]
        entered = [r for r in rooms if r >= 0 and r != room]
        verb = str(rng.choice(["walk forward", "go straight", "walk", "head forward", "continue"]))
        text = f"{verb} about {_metres(amount)}" if rng.random() < 0.6 else verb
        passed = _landmarks_near(plan, seg, used)
        if passed:
            used.update(passed)
            text += f" past {passed[0]}"
        if entered:
            new = entered[-1]
            target = plan.rooms[new].name
            text += str(rng.choice([f" through the doorway into {target}", f" into {target}",
                                    f" and enter {target}"]))
            room = new
        clauses.append(text)
    if final_lm:
        clauses.append(str(rng.choice([f"stop next to {final_lm}", f"wait by {final_lm}",
                                       f"stop in front of {final_lm}"])))
    elif room >= 0:
        clauses.append(str(rng.choice([f"stop in {plan.rooms[room].name}",
                                       f"wait there in {plan.rooms[room].name}", "stop there"])))
    else:
        clauses.append("stop there")
    sentences: list[str] = []
    i = 0
    while i < len(clauses):
        group = clauses[i:i + 2]
        joined = str(rng.choice([" and ", ", then "])).join(group) if len(group) == 2 else group[0]
        sentences.append(joined[0].upper() + joined[1:] + ".")
        i += 2
    return " ".join(sentences)
