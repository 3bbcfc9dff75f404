"""Turn a recorded pose track into VLN-CE atomic actions (pure; no I/O).

A track is a time-ordered sequence of poses on the floor, already in the project's Habitat
convention (see :mod:`navida_data.core.actions`: ``x``/``z`` is the floor, ``yaw`` about +y, TURN_LEFT
adds to ``yaw``). Discretisation has two steps:

1. :func:`split_track` cuts the track into segments at time gaps longer than ``max_gap_s``
   (default: the larger of 0.5 s and 5x the median sampling interval) and at backward motion
   (movement against the recorded heading) of more than ``backward_m`` (5 cm); the backward
   stretch itself belongs to no segment, since VLN-CE has no backward action.
2. :func:`replay` runs a closed-loop simulated VLN-CE agent along one segment. The agent starts
   at the first pose with its recorded heading. At each step it looks at the *target*: the first
   track point after its anchor that is at least one forward step (``forward_m``) away from it;
   when there is none (the end of the translation), the target heading is the recorded heading of
   the last pose. When the bearing to the target is more than half a turn unit off the agent's
   heading it turns by one unit towards it (TURN_LEFT / TURN_RIGHT) and re-anchors on the track
   point, among those still at its place, whose recorded heading is closest to its own; otherwise
   it moves forward by ``forward_m`` and re-anchors on the track point nearest to its new position
   (searching forward only). When the target heading is the final one and within half a unit, it
   emits STOP.
   A segment over which the agent emits nothing but STOP (standing still, or turning by less
   than half a unit) yields no episode.

The result keeps, for each action ``k``, the track index the agent was anchored to before it
(``anchors[k]``; ``len(actions) + 1`` of them, the last after STOP), so observation ``k`` is the
image nearest in time to ``times[anchors[k]]`` and the episode records the *recorded* poses at
the anchors rather than the quantised ones. ``max_deviation_m`` is the largest distance of the
agent from the track polyline over the replay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from navida_data.core.actions import Action, Units, heading, wrap_angle

DEFAULT_MIN_GAP_S = 0.5
GAP_MEDIAN_FACTOR = 5.0
BACKWARD_M = 0.05
FORWARD_TOLERANCE_M = 1e-6
"""A track point this much short of one step away still counts as a step ahead (rounding)."""
YAW_TIE_M_PER_RAD = 0.02
"""When re-anchoring, one radian of heading difference weighs as much as 2 cm of distance."""


@dataclass(frozen=True)
class Track:
    """Poses in time order: ``t_ns`` (n,) int64, ``x``, ``z``, ``yaw`` (n,) float64 (Habitat)."""

    t_ns: np.ndarray
    x: np.ndarray
    z: np.ndarray
    yaw: np.ndarray

    def __len__(self) -> int:
        return len(self.t_ns)

    def slice(self, a: int, b: int) -> Track:
        return Track(self.t_ns[a:b], self.x[a:b], self.z[a:b], self.yaw[a:b])

    @staticmethod
    def of(t_ns: object, x: object, z: object, yaw: object) -> Track:
        return Track(np.asarray(t_ns, dtype=np.int64), np.asarray(x, dtype=np.float64),
                     np.asarray(z, dtype=np.float64), np.asarray(yaw, dtype=np.float64))

    def path_length(self) -> float:
        if len(self) < 2:
            return 0.0
        return float(np.hypot(np.diff(self.x), np.diff(self.z)).sum())


@dataclass(frozen=True)
class Segment:
    """Track indices ``[start, end)`` of one segment, and why it ended."""

    start: int
    end: int
    ended_by: str
    """"gap", "backward" or "end"."""


def gap_threshold_s(t_ns: np.ndarray, max_gap_s: float | None = None) -> float:
    """The gap that splits a track: ``max_gap_s`` when given, else max(0.5 s, 5 x median interval)."""
    if max_gap_s is not None:
        return max_gap_s
    if len(t_ns) < 2:
        return DEFAULT_MIN_GAP_S
    med = float(np.median(np.diff(t_ns))) / 1e9
    return max(DEFAULT_MIN_GAP_S, GAP_MEDIAN_FACTOR * med)


def split_track(track: Track, max_gap_s: float | None = None, backward_m: float = BACKWARD_M) -> list[Segment]:
    """Segments of the track, cut at time gaps and at backward motion over ``backward_m``."""
    n = len(track)
    if n == 0:
        return []
    gap = gap_threshold_s(track.t_ns, max_gap_s)
    cuts: list[tuple[int, int, str]] = []  # (end of a segment, start of the next, reason)
    dt = np.diff(track.t_ns) / 1e9
    for g in np.nonzero(dt > gap)[0]:
        cuts.append((int(g) + 1, int(g) + 1, "gap"))
    # backward motion: displacement against the heading at the step's start
    if n >= 2:
        hx, hz = -np.sin(track.yaw[:-1]), -np.cos(track.yaw[:-1])
        along = np.diff(track.x) * hx + np.diff(track.z) * hz
        i = 0
        while i < n - 1:
            if along[i] >= 0:
                i += 1
                continue
            j = i
            total = 0.0
            while j < n - 1 and along[j] <= 0 and not dt[j] > gap:
                total -= along[j]
                j += 1
            if total > backward_m:
                cuts.append((i + 1, j, "backward"))  # keep pose i in the earlier segment, resume at pose j
            i = max(j, i + 1)
    cuts.sort()
    out: list[Segment] = []
    start = 0
    for end, nxt, why in cuts:
        if end < start:  # a gap inside a backward stretch
            start = max(start, nxt)
            continue
        if end > start:
            out.append(Segment(start, end, why))
        start = max(start, nxt)
    if start < n:
        out.append(Segment(start, n, "end"))
    return out


@dataclass
class Replay:
    actions: list[int]
    anchors: list[int]
    """Track index of the anchor before each action, and one after the last (len(actions) + 1)."""
    agent: list[tuple[float, float, float]]
    """The agent's own (x, z, yaw) before each action and after the last."""
    max_deviation_m: float
    converged: bool = True

    @property
    def moved(self) -> bool:
        return any(a != Action.STOP for a in self.actions)


def _seg_dist(px: float, pz: float, x: np.ndarray, z: np.ndarray) -> float:
    """Distance from (px, pz) to the polyline through (x, z)."""
    if len(x) == 1:
        return math.hypot(px - x[0], pz - z[0])
    ax, az, bx, bz = x[:-1], z[:-1], x[1:], z[1:]
    dx, dz = bx - ax, bz - az
    ll = dx * dx + dz * dz
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where(ll > 0, ((px - ax) * dx + (pz - az) * dz) / np.where(ll > 0, ll, 1.0), 0.0)
    u = np.clip(u, 0.0, 1.0)
    return float(np.min(np.hypot(ax + u * dx - px, az + u * dz - pz)))


def _first_ahead(xs: np.ndarray, zs: np.ndarray, j: int, ax: float, az: float, fwd: float) -> int | None:
    """The first index after ``j`` at least ``fwd`` from (ax, az), searched in blocks; None if none."""
    n = len(xs)
    start, block = j + 1, 64
    while start < n:
        stop = min(n, start + block)
        far = np.nonzero(np.hypot(xs[start:stop] - ax, zs[start:stop] - az) >= fwd)[0]
        if len(far):
            return start + int(far[0])
        start, block = stop, min(block * 2, 1 << 14)
    return None


def replay(track: Track, units: Units = Units(), max_steps: int | None = None) -> Replay:
    """The closed-loop replay of one segment (see the module docstring)."""
    n = len(track)
    if n == 0:
        raise ValueError("empty track")
    xs, zs, yaws = track.x, track.z, track.yaw
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(xs), np.diff(zs)))])  # arc length
    fwd = units.forward_m
    turn = math.radians(units.turn_deg)
    half = turn / 2 + 1e-9
    ax, az, th = float(xs[0]), float(zs[0]), float(yaws[0])
    j = 0
    actions: list[int] = []
    anchors: list[int] = [0]
    agent = [(ax, az, th)]
    dev = 0.0
    if max_steps is None:
        max_steps = int(4 * s[-1] / fwd + (2 * math.pi / turn) * (2 + s[-1] / fwd) + 64)
    converged = False
    for _ in range(max_steps):
        k = _first_ahead(xs, zs, j, ax, az, fwd - FORWARD_TOLERANCE_M)
        if k is not None:
            bearing = math.atan2(-(xs[k] - ax), -(zs[k] - az))  # the yaw that faces the target
        else:
            bearing = float(yaws[-1])
        err = wrap_angle(bearing - th)
        if abs(err) > half:
            a = Action.TURN_LEFT if err > 0 else Action.TURN_RIGHT
            th = wrap_angle(th + (turn if err > 0 else -turn))
            # re-anchor among the track points still at the agent's place (a turn in place goes on over
            # time): the one whose recorded heading is closest to the agent's new heading
            hi = j + 1
            while hi < n and math.hypot(xs[hi] - ax, zs[hi] - az) < fwd / 2:
                hi += 1
            diff = np.abs((yaws[j:hi] - th + math.pi) % (2 * math.pi) - math.pi)
            j = j + int(np.argmin(diff))
        elif k is None:
            actions.append(int(Action.STOP))
            anchors.append(j)
            agent.append((ax, az, th))
            converged = True
            break
        else:
            a = Action.FORWARD
            hx, hz = heading(th)
            ax, az = ax + fwd * hx, az + fwd * hz
            # re-anchor on the nearest track point, searching forward up to two steps past the target
            hi = min(n, int(np.searchsorted(s, s[k] + 2 * fwd, side="right")) + 1)
            # ties (a robot standing while it turns) go to the recorded heading closest to the agent's
            cost = np.hypot(xs[j:hi] - ax, zs[j:hi] - az) + YAW_TIE_M_PER_RAD * np.abs(
                (yaws[j:hi] - th + math.pi) % (2 * math.pi) - math.pi)
            j = j + int(np.argmin(cost))
            lo = max(0, int(np.searchsorted(s, s[j] - 2 * fwd)) - 1)
            hi = min(n, int(np.searchsorted(s, s[j] + 2 * fwd, side="right")) + 1)
            dev = max(dev, _seg_dist(ax, az, xs[lo:hi], zs[lo:hi]))
        actions.append(int(a))
        anchors.append(j)
        agent.append((ax, az, th))
    return Replay(actions, anchors, agent, dev, converged=converged)


@dataclass(frozen=True)
class EpisodePlan:
    """One episode of a track: its segment, the replay, and whether it is kept."""

    segment: Segment
    replay: Replay
    path_length_m: float


def discretise(track: Track, units: Units = Units(), max_gap_s: float | None = None,
               backward_m: float = BACKWARD_M) -> list[EpisodePlan]:
    """Split the track and replay each segment; segments without motion are left out."""
    out = []
    for seg in split_track(track, max_gap_s, backward_m):
        sub = track.slice(seg.start, seg.end)
        rep = replay(sub, units)
        if not rep.moved and rep.converged:
            continue
        rep.anchors = [a + seg.start for a in rep.anchors]
        out.append(EpisodePlan(seg, rep, sub.path_length()))
    return out


def nearest_frames(anchor_t_ns: np.ndarray, frame_t_ns: np.ndarray, max_offset_ns: float) -> np.ndarray:
    """Index of the frame nearest in time to each anchor time, -1 when the nearest is further than
    ``max_offset_ns`` (``frame_t_ns`` sorted ascending)."""
    if len(frame_t_ns) == 0:
        return np.full(len(anchor_t_ns), -1, dtype=np.int64)
    i = np.searchsorted(frame_t_ns, anchor_t_ns)
    lo = np.clip(i - 1, 0, len(frame_t_ns) - 1)
    hi = np.clip(i, 0, len(frame_t_ns) - 1)
    pick = np.where(np.abs(frame_t_ns[hi] - anchor_t_ns) < np.abs(anchor_t_ns - frame_t_ns[lo]), hi, lo)
    off = np.abs(frame_t_ns[pick] - anchor_t_ns)
    return np.where(off <= max_offset_ns, pick, -1).astype(np.int64)
