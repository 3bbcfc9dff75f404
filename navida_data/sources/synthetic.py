"""``ingest synthetic``: episodes from the embedded procedural world, deterministic per seed."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from navida_data.core.actions import Action, Pose, Units
from navida_data.errors import ConfigError, InputError
from navida_data.sources.base import Episode, Frame, TaskSize
from navida_data.sources.options import option
from navida_data.storage.model import instruction, pose_row, trajectory_row
from navida_data.world import render as render_mod
from navida_data.world.floorplan import CELL_M
from navida_data.world.geodesic import geodesic_m as motion_geodesic_m
from navida_data.world.instructions import describe
from navida_data.world.planner import follow, geodesic
from navida_data.world.scene import build_scene, scene_rng

MIN_GEODESIC_M, MAX_GEODESIC_M = 3.0, 11.0
MIN_ACTIONS = 8


@dataclass(frozen=True)
class SyntheticConfig:
    """episodes: how many; seed: world seed; episodes_per_scene: episodes sharing one floor plan;
    instructions_per_episode: templated instructions per path; val_every: every k-th scene is
    split ``val_unseen`` (0 disables)."""

    episodes: int = option(200, help="Episodes to generate.", ge=1)
    seed: int = option(0, help="Seed; the same seed gives byte-identical shards.")
    episodes_per_scene: int = option(10, help="Episodes per procedural floor plan.", ge=1)
    instructions_per_episode: int = option(1, help="Instructions per episode.", ge=1,
                                           flags=("--instructions-per-episode", "--instructions"))
    val_every: int = option(10, help="Every k-th scene is split val_unseen (0: none).", ge=0)

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ConfigError(f"--episodes must be >= 1, got {self.episodes}")
        if self.episodes_per_scene < 1 or self.instructions_per_episode < 1:
            raise ConfigError("episodes_per_scene and instructions_per_episode must be >= 1")
        if self.val_every < 0:
            raise ConfigError(f"--val-every must be >= 0, got {self.val_every}")


class SyntheticSource:
    name = "synthetic"

    def __init__(self, cfg: SyntheticConfig) -> None:
        self.cfg = cfg

    def config(self) -> dict[str, Any]:
        """The source's identity: its config and the version of the frames it renders."""
        return {"source": self.name, "render_version": render_mod.RENDER_VERSION, **asdict(self.cfg)}

    def fingerprints(self) -> dict[str, str]:
        return {}

    def count(self) -> int:
        return self.cfg.episodes

    def iter_tasks(self) -> Iterator[int]:
        return iter(range(self.cfg.episodes))

    def split_of(self, i: int) -> str:
        """Every ``val_every``-th scene is ``val_unseen``, the rest ``train``."""
        cfg = self.cfg
        scene = i // cfg.episodes_per_scene
        return "val_unseen" if cfg.val_every and scene % cfg.val_every == cfg.val_every - 1 else "train"

    def task_sizes(self) -> list[TaskSize]:
        """One episode per task, with its split (so that shards hold one split each)."""
        return [TaskSize(1, None, None, self.split_of(i)) for i in range(self.cfg.episodes)]

    def episode_id(self, i: int) -> str:
        return f"synth-s{self.cfg.seed}-{i:06d}"

    def load(self, i: int) -> Episode:
        cfg = self.cfg
        scene = i // cfg.episodes_per_scene
        plan, ok, renderer = build_scene(cfg.seed, scene)
        rng = scene_rng(cfg.seed, "episode", i)
        units = Units()
        cells = np.argwhere(ok)
        eid = self.episode_id(i)
        for _attempt in range(40):
            sr, sc = cells[int(rng.integers(len(cells)))]
            dist = geodesic(ok, (int(sr), int(sc)))
            d_m = dist * CELL_M
            cand = np.argwhere((d_m >= MIN_GEODESIC_M) & (d_m <= MAX_GEODESIC_M))
            if len(cand) == 0:
                continue
            other_room = [c for c in cand if plan.rooms_of[c[0], c[1]] != plan.rooms_of[sr, sc]]
            pool = other_room if other_room and rng.random() < 0.8 else list(cand)
            gr, gc = pool[int(rng.integers(len(pool)))]
            # plan from the start towards the goal: the field is computed to the goal
            to_goal = geodesic(ok, (int(gr), int(gc)))
            yaw = math.radians(15.0 * int(rng.integers(24)))
            start = Pose((sc + 0.5) * CELL_M, 0.0, (sr + 0.5) * CELL_M, math.atan2(math.sin(yaw), math.cos(yaw)))
            goal = ((gc + 0.5) * CELL_M, (gr + 0.5) * CELL_M)
            res = follow(plan, ok, to_goal, start, goal, units)
            if res is not None and len(res[0]) >= MIN_ACTIONS:
                break
        else:  # pragma: no cover - floor plans always have reachable pairs
            raise InputError("<synthetic>", "no reachable start/goal pair after 40 tries", eid)
        actions, poses = res
        frames: list[Frame] = []
        last = b""
        for k, p in enumerate(poses):
            if k > 0 and p == poses[k - 1]:
                data = last
            else:
                data = renderer.render_jpeg(p)
            last = data
            frames.append(Frame(k, data, "jpeg", render_mod.WIDTH, render_mod.HEIGHT))
        texts = [describe(plan, actions, poses, units.turn_deg, scene_rng(cfg.seed, "instruction", i, j))
                 for j in range(cfg.instructions_per_episode)]
        split = self.split_of(i)
        row = trajectory_row(
            episode_id=eid, source=self.name, split=split, scene_id=f"synth-s{cfg.seed}-scene{scene:04d}",
            trajectory_id=eid, source_episode_ids=[eid],
            instructions=[instruction(t, f"{eid}-{j}", eid, j) for j, t in enumerate(texts)],
            actions=actions, poses=[pose_row(p) for p in poses], num_frames=len(frames),
            forward_m=units.forward_m, turn_deg=units.turn_deg,
            info={"goal": [goal[0], 0.0, goal[1]], "geodesic_distance": motion_geodesic_m(
                plan.grid, (start.x, start.z), start.yaw, goal, units.forward_m, units.turn_deg,
                bound_steps=sum(a == Action.FORWARD for a in actions))})
        return Episode(row, frames)
