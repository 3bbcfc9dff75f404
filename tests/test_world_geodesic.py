"""Shortest paths under the environment's motion and collision rules."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navida_data.core.actions import Action, Pose, Units
from navida_data.sources.synthetic import SyntheticConfig, SyntheticSource
from navida_data.train.env import NavEnv, NavEpisode, episode_geodesic_m
from navida_data.train.metrics import dedup, path_length
from navida_data.world import render as render_mod
from navida_data.world.geodesic import blocked, blocked_mask, geodesic_m


def _room(rows: int = 24, cols: int = 24) -> np.ndarray:
    grid = np.zeros((rows, cols), np.int8)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = 1
    return grid


@settings(max_examples=200, deadline=None)
@given(st.floats(-0.04, 6.04), st.floats(-0.04, 6.04))
def test_the_mask_is_the_collision_rule(x, z):
    """blocked() is constant on 5 cm cells, so the precomputed mask answers as the env's own rule."""
    grid = _room()
    grid[5:9, 10] = 1
    grid[14, 3:12] = 2
    mask = blocked_mask(grid)
    r, c = math.floor(z / 0.05) + 1, math.floor(x / 0.05) + 1
    if min(abs(v / 0.05 - round(v / 0.05)) for v in (x, z)) < 1e-6:
        return                                            # exactly on a cell boundary: float rounding decides
    assert mask[r, c] == bool(blocked(grid, np.array(x), np.array(z)))


def test_straight_and_around_a_wall():
    grid = _room()
    # 2.0 m straight ahead (yaw 0 walks towards -z): 8 steps end exactly on the goal, 7 end 0.25 m short
    assert geodesic_m(grid, (3.0, 4.0), 0.0, (3.0, 2.0)) == pytest.approx(2.0)
    # a goal off every heading still comes within 0.25 m in about the straight-line distance
    g = geodesic_m(grid, (1.0, 1.0), 0.0, (4.3, 3.1))
    assert math.hypot(3.3, 2.1) - 0.25 <= g <= math.hypot(3.3, 2.1) + 0.25
    walled = grid.copy()
    walled[12, 1:20] = 1                                  # a wall between start and goal, open at the right
    d = geodesic_m(walled, (1.5, 4.5), 0.0, (1.5, 1.5))
    assert d > 2 * math.hypot(3.6, 1.5)                   # must go round the end of the wall (x ~ 5.1 m)
    assert geodesic_m(walled, (1.5, 4.5), 0.0, (1.5, 1.5), bound_steps=10) == math.inf


def _val_episodes(monkeypatch):
    """The val_unseen trajectories of the default build (pipelines/synthetic.toml), without their frames."""
    monkeypatch.setattr(render_mod.Renderer, "render_jpeg", lambda self, pose, quality=90: b"")
    src = SyntheticSource(SyntheticConfig(episodes=240, seed=0, episodes_per_scene=10, val_every=10))
    for i in src.iter_tasks():
        if src.split_of(i) == "val_unseen":
            yield src.load(i).row


def test_geodesic_is_never_longer_than_the_gt_path(monkeypatch):
    """On every val_unseen episode of the default build: the stored geodesic is at most the gt path's
    length and at least the straight line less the goal radius, and the environment's distance at the
    start agrees with it (it measures to the goal point, not to within 0.25 m of it)."""
    n, ratios = 0, []
    for row in _val_episodes(monkeypatch):
        info = json.loads(row["info"])
        p0 = row["poses"][0]
        pts = np.array([[p["x"], p["y"], p["z"]] for p in row["poses"]])
        gt = path_length(dedup(pts))
        geo = info["geodesic_distance"]
        gx, _, gz = info["goal"]
        assert geo <= gt + 1e-9, row["episode_id"]
        assert geo >= math.hypot(gx - p0["x"], gz - p0["z"]) - 0.25, row["episode_id"]
        ep = NavEpisode(row["episode_id"], 0, "", row["scene_id"], Pose(p0["x"], 0.0, p0["z"], p0["yaw"]),
                        (gx, 0.0, gz), tuple(row["actions"]), dedup(pts), geo, Units())
        d0 = NavEnv(ep).distance_to_goal()
        assert episode_geodesic_m(ep) == geo               # the environment scores with the same value
        assert -0.05 <= d0 - geo <= 0.6, row["episode_id"]
        assert sum(a == Action.FORWARD for a in ep.gt_actions) * 0.25 == pytest.approx(gt)
        ratios.append(gt / geo)
        n += 1
    assert n == 20
    assert max(ratios) > 1.0                           # some gt paths are longer than the shortest
