"""Shortest paths under the closed-loop environment's own motion and collision rules.

The agent moves only by FORWARD steps of ``forward_m`` along its heading; turns change the heading by
``turn_deg`` and cost no path length, so from any position the next forward step can go along any
heading of the episode's heading set (the start yaw plus multiples of ``turn_deg``). A step is taken
only if its end point is free for the agent (:func:`blocked`: the disc of ``AGENT_RADIUS_M``, checked
at its centre and the four corners of its bounding square, on the floor plan's grid), exactly as
:class:`navida_data.train.env.NavEnv` steps.

The search is a breadth-first search over the agent's exact positions, one layer per forward step
(numpy over the whole layer). Positions closer than ``MERGE_M`` to a position already reached (same
cell of a ``MERGE_M`` grid) are dropped; every kept position is reached exactly by a real action
sequence, so each distance found is the length of a path the agent can walk. ``geodesic_m`` prunes
with the straight-line bound (a state that cannot reach the goal within ``bound_steps`` is not
expanded), which keeps the search to an ellipse around start and goal.
"""

from __future__ import annotations

import math

import numpy as np

from navida_data.world.floorplan import CELL_M

AGENT_RADIUS_M = 0.1
MERGE_M = 0.02
GOAL_RADIUS_M = 0.25
"""The reference planner stops within this distance of the goal (``planner.STOP_RADIUS_M``)."""


def blocked(grid: np.ndarray, x: np.ndarray, z: np.ndarray, radius: float = AGENT_RADIUS_M) -> np.ndarray:
    """Whether the agent's disc at (x, z) overlaps a non-free cell or leaves the plan (vectorised)."""
    shape = np.shape(x)
    x = np.atleast_1d(np.asarray(x, np.float64))
    z = np.atleast_1d(np.asarray(z, np.float64))
    rows, cols = grid.shape
    out = np.zeros(x.shape, bool)
    for ox, oz in ((0.0, 0.0), (-radius, -radius), (radius, -radius), (-radius, radius), (radius, radius)):
        rr = np.floor((z + oz) / CELL_M).astype(np.int64)
        cc = np.floor((x + ox) / CELL_M).astype(np.int64)
        inside = (rr >= 0) & (rr < rows) & (cc >= 0) & (cc < cols)
        hit = ~inside
        hit[inside] = grid[rr[inside], cc[inside]] != 0
        out |= hit
    return out.reshape(shape)


def headings(yaw0: float, turn_deg: float) -> np.ndarray:
    """(n, 2) forward unit steps (dx, dz) of the heading set ``yaw0 + k * turn_deg``."""
    n = max(1, round(360.0 / turn_deg))
    yaws = yaw0 + np.radians(turn_deg) * np.arange(n)
    return np.stack([-np.sin(yaws), -np.cos(yaws)], axis=1)


BLOCK_M = 0.05
""":func:`blocked` is constant on the cells of this grid: the cells a disc of radius 0.1 m touches on the
0.25 m grid change only where x or z crosses a multiple of 0.25 m or 0.25 m +- 0.1 m, all multiples of 0.05 m."""


def blocked_mask(grid: np.ndarray, radius: float = AGENT_RADIUS_M) -> np.ndarray:
    """:func:`blocked` on every ``BLOCK_M`` cell, evaluated at the cell's centre (padded by one blocked ring)."""
    rows, cols = grid.shape
    nr, nc = int(round(rows * CELL_M / BLOCK_M)), int(round(cols * CELL_M / BLOCK_M))
    zz, xx = np.meshgrid((np.arange(nr) + 0.5) * BLOCK_M, (np.arange(nc) + 0.5) * BLOCK_M, indexing="ij")
    return np.pad(blocked(grid, xx, zz, radius), 1, constant_values=True)


class _Layers:
    """Breadth-first layers of exact positions, de-duplicated on a ``merge_m`` grid."""

    def __init__(self, grid: np.ndarray, steps: np.ndarray, merge_m: float) -> None:
        self.grid, self.steps, self.merge = grid, steps, merge_m
        rows, cols = grid.shape
        self.shape = (int(math.ceil(rows * CELL_M / merge_m)) + 1, int(math.ceil(cols * CELL_M / merge_m)) + 1)
        self.seen = np.zeros(self.shape, bool)
        self.owner = np.zeros(self.shape, np.int64)
        self.mask = blocked_mask(grid)

    def keys(self, pts: np.ndarray) -> np.ndarray:
        r = np.clip((pts[:, 1] / self.merge).astype(np.int64), 0, self.shape[0] - 1)
        c = np.clip((pts[:, 0] / self.merge).astype(np.int64), 0, self.shape[1] - 1)
        return r * self.shape[1] + c

    def mark(self, pts: np.ndarray) -> np.ndarray:
        """The points of ``pts`` in cells not seen before (one per cell), marking them seen."""
        if len(pts) == 0:
            return pts
        k = self.keys(pts)
        fresh = ~self.seen.flat[k]
        pts, k = pts[fresh], k[fresh]
        idx = np.arange(len(k))
        self.owner.flat[k] = idx            # one point per cell: the last write wins
        first = self.owner.flat[k] == idx
        self.seen.flat[k] = True
        return pts[first]

    def expand(self, frontier: np.ndarray) -> np.ndarray:
        cand = (frontier[:, None, :] + self.steps[None, :, :]).reshape(-1, 2)
        r = np.floor(cand[:, 1] / BLOCK_M).astype(np.int64) + 1
        c = np.floor(cand[:, 0] / BLOCK_M).astype(np.int64) + 1
        rows, cols = self.mask.shape
        inside = (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
        cand, r, c = cand[inside], r[inside], c[inside]
        return self.mark(cand[~self.mask[r, c]])


def _search(layers: _Layers, start: tuple[float, float], goal: tuple[float, float], forward_m: float,
            goal_radius_m: float, bound_steps: int) -> int | None:
    gx, gz = goal
    frontier = layers.mark(np.array([start], np.float64))
    for depth in range(bound_steps + 1):
        if len(frontier) == 0:
            break
        d = np.hypot(frontier[:, 0] - gx, frontier[:, 1] - gz)
        if (d < goal_radius_m).any():
            return depth
        # prune: positions that cannot come within the radius in the steps left
        frontier = layers.expand(frontier[(d - goal_radius_m) <= (bound_steps - depth) * forward_m + 1e-9])
    return None


def geodesic_m(grid: np.ndarray, start: tuple[float, float], yaw0: float, goal: tuple[float, float],
               forward_m: float = 0.25, turn_deg: float = 15.0, goal_radius_m: float = GOAL_RADIUS_M,
               bound_steps: int = 2000, merge_m: float = MERGE_M) -> float:
    """Length (m) of the shortest forward-step path from ``start`` (heading set of ``yaw0``) that ends within
    ``goal_radius_m`` of ``goal`` (x, z); ``inf`` if none within ``bound_steps`` steps. A coarse pass
    (0.05 m merging) bounds the fine pass (``merge_m``), which keeps the fine pass small."""
    steps = headings(yaw0, turn_deg) * forward_m
    coarse = _search(_Layers(grid, steps, max(merge_m, 0.05)), start, goal, forward_m, goal_radius_m, bound_steps)
    if coarse is not None:
        bound_steps = coarse
    fine = _search(_Layers(grid, steps, merge_m), start, goal, forward_m, goal_radius_m, bound_steps)
    best = fine if fine is not None else coarse
    return math.inf if best is None else best * forward_m


class DistanceField:
    """Distance (m) to a goal point under the motion rules, from anywhere: a backward search from the goal
    (the motion is reversible: a step along heading h undone by one along h + 180 deg, which the heading
    set holds), then, for a query point, the best of ``steps * forward_m + |query - p|`` over the reached
    positions p in the query's 3x3 ``merge_m`` cells (Euclidean from the goal where none is reached)."""

    def __init__(self, grid: np.ndarray, goal: tuple[float, float], yaw0: float, forward_m: float = 0.25,
                 turn_deg: float = 15.0, merge_m: float = 0.1) -> None:
        self.goal, self.forward_m = goal, forward_m
        layers = _Layers(grid, headings(yaw0, turn_deg) * forward_m, merge_m)
        self.shape, self.merge = layers.shape, merge_m
        self.depth = np.full(self.shape, -1, np.int32)
        self.point = np.zeros(self.shape + (2,), np.float64)
        frontier = layers.mark(np.array([goal], np.float64))
        depth = 0
        while len(frontier):
            k = layers.keys(frontier)
            self.depth.flat[k] = depth
            self.point.reshape(-1, 2)[k] = frontier
            frontier = layers.expand(frontier)
            depth += 1

    def __call__(self, x: float, z: float) -> float:
        r0, c0 = int(z / self.merge), int(x / self.merge)
        r_lo, r_hi = max(r0 - 1, 0), min(r0 + 2, self.shape[0])
        c_lo, c_hi = max(c0 - 1, 0), min(c0 + 2, self.shape[1])
        dep = self.depth[r_lo:r_hi, c_lo:c_hi]
        ok = dep >= 0
        if not ok.any():
            return math.hypot(x - self.goal[0], z - self.goal[1])
        pts = self.point[r_lo:r_hi, c_lo:c_hi][ok]
        cand = dep[ok] * self.forward_m + np.hypot(pts[:, 0] - x, pts[:, 1] - z)
        return float(cand.min())
