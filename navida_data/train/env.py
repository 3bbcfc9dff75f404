"""Closed-loop navigation in the synthetic world, with VLN-CE kinematics.

An episode is a trajectory row of a dataset built from the synthetic source (``scene_id``
``synth-s{seed}-scene{k}``): the environment rebuilds its floor plan and renderer exactly as ingest
did (:func:`navida_data.world.scene.load_scene`), resets the agent to the episode's start pose
and renders every view as ingest stored its frames (320x240 JPEG, quality 90).

Kinematics: FORWARD moves 0.25 m along the heading, TURN_LEFT/RIGHT turn 15 degrees (the episode's
own units), STOP ends the episode. Collision: a forward step whose end point (a disc of
``AGENT_RADIUS_M``) overlaps a wall or a landmark is not taken; the agent stays where it is, as
VLN-CE's simulator without sliding. The episode also ends after ``max_steps`` atomic actions (500,
VLN-CE's limit). Distances to the goal are geodesic under these same motion and collision rules
(:class:`navida_data.world.geodesic.DistanceField`), as VLN-CE's ``DistanceToGoal`` measures them on the
navmesh; the episode's ``geodesic_m`` (SPL's shortest-path length) is the shortest forward-step path that
ends within 0.25 m of the goal, as the reference planner's do (:func:`navida_data.world.geodesic.geodesic_m`),
so never longer than the gt path; the environment computes it from the floor plan
(:func:`episode_geodesic_m`), whatever the dataset stored.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from navida_data.core.actions import Action, Pose, Units, heading, wrap_angle
from navida_data.errors import DatasetError
from navida_data.storage.manifest import load_manifest, shard_ids
from navida_data.storage.shards import read_shard
from navida_data.train.metrics import EpisodeMetrics, dedup, episode_metrics
from navida_data.world.geodesic import AGENT_RADIUS_M, DistanceField, blocked, geodesic_m
from navida_data.world.scene import check_render_version, load_scene

MAX_STEPS = 500
__all__ = ["AGENT_RADIUS_M", "MAX_STEPS", "NavEnv", "NavEpisode", "iter_episodes"]
VIEW_CACHE = 512


@dataclass(frozen=True)
class NavEpisode:
    """One evaluation episode: an instruction over a trajectory row, with its ground truth."""

    episode_id: str
    instruction_index: int
    instruction: str
    scene_id: str
    start: Pose
    goal: tuple[float, float, float]
    gt_actions: tuple[int, ...]
    gt_locations: np.ndarray       # (k, 3): start, then one position per forward step
    geodesic_m: float
    units: Units

    @property
    def key(self) -> str:
        return f"{self.episode_id}:{self.instruction_index:02d}"


def iter_episodes(root: Path, split: str) -> Iterator[NavEpisode]:
    """Every (trajectory, instruction) of ``split`` in the dataset, in shard order."""
    m = load_manifest(root)
    if "ingest" not in m["stages"]:
        raise DatasetError(f"{root}: no ingest stage in the manifest; build the dataset first")
    check_render_version(m["stages"]["ingest"].get("source", {}), str(root))
    cols = ["episode_id", "split", "scene_id", "instructions", "actions", "poses", "forward_m", "turn_deg", "info"]
    found = False
    for shard in shard_ids(m):
        for row in read_shard(root, "trajectories", shard, columns=cols).to_pylist():
            if row["split"] != split:
                continue
            found = True
            eid = row["episode_id"]
            if not row["poses"]:
                raise DatasetError(f"{root}: episode {eid}: field poses is empty; closed-loop evaluation needs "
                                   f"the start pose")
            info = json.loads(row["info"] or "{}")
            if "goal" not in info or "geodesic_distance" not in info:
                raise DatasetError(f"{root}: episode {eid}: field info has no goal/geodesic_distance; closed-loop "
                                   f"evaluation needs a synthetic-world dataset")
            p0 = row["poses"][0]
            gx, gy, gz = (float(v) for v in info["goal"])
            pts = np.array([[p["x"], p["y"], p["z"]] for p in row["poses"]], np.float64)
            for j, ins in enumerate(row["instructions"]):
                yield NavEpisode(eid, j, ins["text"], row["scene_id"], Pose(p0["x"], p0["y"], p0["z"], p0["yaw"]),
                                 (gx, gy, gz), tuple(row["actions"]), dedup(pts),
                                 float(info["geodesic_distance"]), Units(row["forward_m"], row["turn_deg"]))
    if not found:
        raise DatasetError(f"{root}: no trajectories of split {split!r}")


def episode_geodesic_m(episode: NavEpisode) -> float:
    """The episode's shortest-path length under the environment's rules, computed here from its floor plan
    (not read from the dataset, so a dataset built by an older version is scored the same way)."""
    gx, _, gz = episode.goal
    u = episode.units
    bound = sum(a == Action.FORWARD for a in episode.gt_actions)
    return _geodesic(episode.scene_id, episode.start.x, episode.start.z, episode.start.yaw, gx, gz, u.forward_m,
                     u.turn_deg, bound)


@lru_cache(maxsize=256)
def _geodesic(scene_id: str, x: float, z: float, yaw: float, gx: float, gz: float, forward_m: float,
              turn_deg: float, bound: int) -> float:
    return geodesic_m(load_scene(scene_id)[0].grid, (x, z), yaw, (gx, gz), forward_m, turn_deg, bound_steps=bound)


@lru_cache(maxsize=64)
def _goal_field(scene_id: str, gx: float, gz: float, yaw: float, forward_m: float, turn_deg: float) -> DistanceField:
    """One field per (scene, goal, heading set): every policy evaluated on an episode shares it."""
    return DistanceField(load_scene(scene_id)[0].grid, (gx, gz), yaw, forward_m, turn_deg)


class NavEnv:
    """One episode at a time: ``reset`` then ``step`` until ``done``."""

    def __init__(self, episode: NavEpisode, max_steps: int = MAX_STEPS, render: bool = True) -> None:
        """``render=False``: views are not rendered (``observe`` returns empty bytes), for a policy that
        never looks (the baselines): the episode's motion, collisions and metrics are the same."""
        self.episode = episode
        self.max_steps = max_steps
        self.render = render
        self.plan, _walkable, self.renderer = load_scene(episode.scene_id)
        gx, _, gz = episode.goal
        u = episode.units
        self._goal_field = _goal_field(episode.scene_id, gx, gz, episode.start.yaw % math.radians(u.turn_deg),
                                       u.forward_m, u.turn_deg)
        self._views: dict[tuple[float, float, float], bytes] = {}
        self.reset()

    def reset(self) -> bytes:
        self.pose = self.episode.start
        self.steps = 0
        self.stopped = False
        self.collisions = 0
        self.positions = [self._xyz()]
        self.distances = [self.distance_to_goal()]
        return self.observe()

    @property
    def done(self) -> bool:
        return self.stopped or self.steps >= self.max_steps

    def _xyz(self) -> tuple[float, float, float]:
        return (self.pose.x, self.pose.y, self.pose.z)

    def observe(self) -> bytes:
        """The current view, rendered and encoded exactly as ingest stores frames (JPEG bytes); a pose seen
        before in this episode (a collision, turning back) reuses its view; empty with ``render=False``."""
        if not self.render:
            return b""
        key = (self.pose.x, self.pose.z, self.pose.yaw)
        view = self._views.get(key)
        if view is None:
            if len(self._views) >= VIEW_CACHE:
                self._views.pop(next(iter(self._views)))
            view = self._views[key] = self.renderer.render_jpeg(self.pose)
        return view

    def distance_to_goal(self) -> float:
        """Geodesic distance (m) from the agent to the goal under the motion rules (see the module docstring)."""
        return self._goal_field(self.pose.x, self.pose.z)

    def _blocked(self, x: float, z: float) -> bool:
        return bool(blocked(self.plan.grid, np.array(x), np.array(z)))

    def step(self, action: int) -> bytes | None:
        """Apply one atomic action; returns the new view, or ``None`` once the episode is over."""
        if self.done:
            raise RuntimeError("step() after the episode ended; call reset()")
        u = self.episode.units
        p = self.pose
        if action == Action.STOP:
            self.stopped = True
        elif action == Action.FORWARD:
            dx, dz = heading(p.yaw)
            nx, nz = p.x + u.forward_m * dx, p.z + u.forward_m * dz
            if self._blocked(nx, nz):
                self.collisions += 1
            else:
                self.pose = Pose(nx, p.y, nz, p.yaw)
        elif action in (Action.TURN_LEFT, Action.TURN_RIGHT):
            turn = math.radians(u.turn_deg) * (1 if action == Action.TURN_LEFT else -1)
            self.pose = Pose(p.x, p.y, p.z, wrap_angle(p.yaw + turn))
        else:
            raise ValueError(f"unknown action id {action}")
        self.steps += 1
        self.positions.append(self._xyz())
        self.distances.append(self.distance_to_goal())
        return None if self.done else self.observe()

    def metrics(self) -> EpisodeMetrics:
        e = self.episode
        return episode_metrics(e.key, np.array(self.positions), e.gt_locations, self.distances, episode_geodesic_m(e),
                               self.stopped, self.steps)
