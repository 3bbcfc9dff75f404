"""Shortest-path trajectories with VLN-CE kinematics (0.25 m forward, 15 deg turns, STOP at goal).

A geodesic distance field to the goal is computed on the cells with enough clearance; the agent
looks ahead along the descending path to the farthest point it can see, turns toward it when it
is more than half a turn off, walks forward otherwise, and stops within ``STOP_RADIUS_M``.
"""

from __future__ import annotations

import math

import numpy as np

from navida_data.core.actions import Action, Pose, Units, wrap_angle
from navida_data.lazy import lazy
from navida_data.world.floorplan import CELL_M, FloorPlan

cv2 = lazy("cv2")  # OpenCV loads on first use: importing this module (for options, --help) does not

CLEARANCE_CELLS = 2.0
STOP_RADIUS_M = 0.25
REACHED_M = 0.3
REAIM_M = 0.2
REAIM_HYSTERESIS = math.radians(4.0)
MAX_STEPS = 500


def walkable(plan: FloorPlan) -> np.ndarray:
    """Cells whose centre is at least ``CLEARANCE_CELLS`` from any obstacle."""
    free = (plan.grid == 0).astype(np.uint8)
    return cv2.distanceTransform(free, cv2.DIST_L2, 5) >= CLEARANCE_CELLS


_MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1))


def geodesic(ok: np.ndarray, goal: tuple[int, int]) -> np.ndarray:
    """8-connected shortest distance (in cells) from every walkable cell to ``goal`` (inf where none);
    a diagonal step needs both cells beside it walkable.

    Bellman-Ford on the whole grid at once: every cell takes the least of its neighbours' distance
    plus the step until nothing changes. Each distance is the same float sum along the same shortest
    path as Dijkstra's (it solves the same equations, whose solution is unique), at a fraction of the
    cost of a Python priority queue."""
    rows, cols = ok.shape
    pad = np.zeros((rows + 2, cols + 2), bool)
    pad[1:-1, 1:-1] = ok
    src_ok = pad.copy()  # where a step may start: walkable cells and the goal itself
    src_ok[goal[0] + 1, goal[1] + 1] = True
    dist = np.full((rows + 2, cols + 2), np.inf)
    dist[goal[0] + 1, goal[1] + 1] = 0.0
    moves = []
    for dr, dc in _MOVES:  # into each cell from its neighbour (r + dr, c + dc), at the step's length
        allowed = ok & src_ok[1 + dr:rows + 1 + dr, 1 + dc:cols + 1 + dc]
        if dr and dc:
            allowed &= pad[1 + dr:rows + 1 + dr, 1:cols + 1] & pad[1:rows + 1, 1 + dc:cols + 1 + dc]
        step = np.where(allowed, math.sqrt(2) if dr and dc else 1.0, np.inf)
        moves.append(((slice(1 + dr, rows + 1 + dr), slice(1 + dc, cols + 1 + dc)), step))
    inner = dist[1:-1, 1:-1]
    best = inner.copy()
    while True:
        for src, step in moves:
            np.minimum(best, dist[src] + step, out=best)
        if np.array_equal(best, inner):
            break
        inner[:] = best
    out = np.where(ok, inner, np.inf)
    out[goal] = 0.0
    return out


def _line_clear(ok: np.ndarray, x0: float, z0: float, x1: float, z1: float) -> bool:
    n = max(2, int(math.hypot(x1 - x0, z1 - z0) / (CELL_M * 0.4)) + 1)
    xs = np.linspace(x0, x1, n) / CELL_M
    zs = np.linspace(z0, z1, n) / CELL_M
    return bool(ok[zs.astype(int), xs.astype(int)].all())


def _descend(dist: np.ndarray, r: int, c: int, limit: int) -> list[tuple[int, int]]:
    path = [(r, c)]
    rows, cols = dist.shape
    for _ in range(limit):
        best = (dist[r, c], r, c)
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                rr, cc = r + dr, c + dc
                if 0 <= rr < rows and 0 <= cc < cols and dist[rr, cc] < best[0]:
                    best = (dist[rr, cc], rr, cc)
        if best[1:] == (r, c):
            break
        r, c = best[1], best[2]
        path.append((r, c))
    return path


def waypoints(ok: np.ndarray, dist: np.ndarray, x: float, z: float) -> list[tuple[float, float]]:
    """The descending grid path from (x, z) to the goal, string-pulled to visible waypoints."""
    r, c = int(z // CELL_M), int(x // CELL_M)
    path = _descend(dist, r, c, ok.size)
    pts = [((pc + 0.5) * CELL_M, (pr + 0.5) * CELL_M) for pr, pc in path]
    out: list[tuple[float, float]] = []
    cur = (x, z)
    i = 0
    while i < len(pts) - 1:
        j = len(pts) - 1
        while j > i + 1 and not _line_clear(ok, cur[0], cur[1], pts[j][0], pts[j][1]):
            j -= 1
        cur = pts[j]
        out.append(cur)
        i = j
    return out or [pts[-1]]


def follow(plan: FloorPlan, ok: np.ndarray, dist: np.ndarray, start: Pose, goal_xz: tuple[float, float],
           units: Units = Units()) -> tuple[list[int], list[Pose]] | None:
    """Actions and poses (one per frame) from ``start`` to the goal; ``None`` if the agent gets stuck.

    The agent aims at each waypoint (to within half a turn), walks, and re-aims only when its
    lateral miss at the waypoint would exceed ``REAIM_M``; it moves on within ``REACHED_M`` of a
    waypoint and stops within ``STOP_RADIUS_M`` of the goal.
    """
    x, z, yaw = start.x, start.z, start.yaw
    turn = math.radians(units.turn_deg)
    actions: list[int] = []
    poses = [Pose(x, 0.0, z, yaw)]
    wps = waypoints(ok, dist, x, z)
    wps[-1] = goal_xz
    k = 0
    aiming = True
    for _ in range(MAX_STEPS):
        tx, tz = wps[k]
        d = math.hypot(tx - x, tz - z)
        last = k == len(wps) - 1
        if last and d < STOP_RADIUS_M:
            actions.append(int(Action.STOP))
            poses.append(poses[-1])
            return actions, poses
        if not last and d < REACHED_M:
            k += 1
            aiming = True
            continue
        diff = wrap_angle(math.atan2(-(tx - x), -(tz - z)) - yaw)
        off = abs(diff) > turn / 2 + 1e-9
        drifting = abs(diff) > turn / 2 + REAIM_HYSTERESIS and d * math.sin(min(abs(diff), math.pi / 2)) > REAIM_M
        if off and (aiming or drifting or abs(diff) > math.pi / 2):
            a = Action.TURN_LEFT if diff > 0 else Action.TURN_RIGHT
            yaw = wrap_angle(yaw + (turn if a == Action.TURN_LEFT else -turn))
        else:
            aiming = False
            a = Action.FORWARD
            nx, nz = x - units.forward_m * math.sin(yaw), z - units.forward_m * math.cos(yaw)
            rr, cc = int(nz // CELL_M), int(nx // CELL_M)
            if plan.grid[rr, cc] != 0:
                return None
            x, z = nx, nz
        actions.append(int(a))
        poses.append(Pose(x, 0.0, z, yaw))
    return None
