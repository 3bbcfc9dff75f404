"""The closed-loop environment over the synthetic world."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from navida_data.core.actions import Action, rollout
from navida_data.errors import DatasetError
from navida_data.storage.shards import read_shard
from navida_data.train.env import NavEnv, iter_episodes
from navida_data.world.floorplan import CELL_M


def test_episodes_of_a_split(synth_val_dataset):
    eps = list(iter_episodes(synth_val_dataset, "val_unseen"))
    assert [e.episode_id for e in eps] == ["synth-s0-000004", "synth-s0-000005"]
    assert {e.scene_id for e in eps} == {"synth-s0-scene0002"}
    with pytest.raises(DatasetError, match="no trajectories of split 'val_seen'"):
        list(iter_episodes(synth_val_dataset, "val_seen"))


def test_views_are_the_ingested_frames(synth_val_dataset):
    """Same renderer, settings and encoding as ingest: the start view equals the stored frame 0, and
    replaying the gt actions reproduces every stored frame."""
    ep = next(iter_episodes(synth_val_dataset, "val_unseen"))
    frames = [f for k in range(3) for f in read_shard(synth_val_dataset, "frames", k).to_pylist()]
    stored = [f["image"]["bytes"] for f in frames if f["episode_id"] == ep.episode_id]
    env = NavEnv(ep)
    views = [env.reset()]
    for a in ep.gt_actions:
        v = env.step(a)
        if v is not None:
            views.append(v)
    assert views == stored[:len(views)] and len(views) == len(ep.gt_actions)
    assert cv2.imdecode(np.frombuffer(views[0], np.uint8), cv2.IMREAD_COLOR).shape == (240, 320, 3)


def test_kinematics_and_step_limit(synth_val_dataset):
    ep = next(iter_episodes(synth_val_dataset, "val_unseen"))
    env = NavEnv(ep, max_steps=5)
    acts = [int(Action.TURN_LEFT), int(Action.FORWARD), int(Action.TURN_RIGHT), int(Action.FORWARD)]
    for a in acts:
        env.step(a)
    expect = rollout(ep.start, acts, ep.units)[-1]
    if env.collisions == 0:
        assert (env.pose.x, env.pose.z) == pytest.approx((expect.x, expect.z))
    assert env.pose.yaw == pytest.approx(expect.yaw)
    assert env.step(int(Action.FORWARD)) is None and env.done and not env.stopped
    with pytest.raises(RuntimeError):
        env.step(int(Action.FORWARD))


def test_walls_stop_the_agent(synth_val_dataset):
    ep = next(iter_episodes(synth_val_dataset, "val_unseen"))
    env = NavEnv(ep)
    for _ in range(200):                       # straight ahead until long past the first wall
        env.step(int(Action.FORWARD))
    assert env.collisions > 0 and not env.done
    grid = env.plan.grid
    for x, _, z in env.positions:
        assert grid[int(z // CELL_M), int(x // CELL_M)] == 0     # never inside a wall
    moved = np.linalg.norm(np.diff(np.array(env.positions), axis=0), axis=1)
    assert set(np.round(moved, 6)) <= {0.0, 0.25}
    assert math.isfinite(env.distance_to_goal())
