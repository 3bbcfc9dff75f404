"""``ingest vlnce``: R2R-CE and RxR-CE episodes with their ground truth, frames optional.

``SPLIT.json.gz`` holds ``episodes`` (start position, start rotation quaternion x, y, z, w,
instruction, trajectory id); ``SPLIT_gt.json.gz`` maps ``str(episode_id)`` to ``{actions,
forward_steps, locations}``. Poses are the start pose (Habitat, y up; yaw about +y from the
quaternion) rolled out through the actions at ``turn_deg``; the gt locations are kept so
``validate`` can replay the episode against them. Episodes of one trajectory with the same start
and actions are one row with several instructions.

Frames, when given, come from ``FRAMES/<episode_id>/frame_<k>.jpg`` (NaVIDA style) or from
JanusVLN's renders ``FRAMES/<episode_id>/step_<kkkk>_<action>.png``, whose names carry the action
taken at that frame and must agree with the gt actions.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from navida_data.core.actions import Pose, Units, rollout, yaw_from_quaternion
from navida_data.errors import ConfigError, InputError
from navida_data.sources.base import Episode, Frame, Group, Loaded, PlannedSource, fingerprint_file
from navida_data.sources.frames import FrameCheck, fit_frames, list_numbered, read_frames, safe_dir
from navida_data.sources.options import option
from navida_data.sources.records import check_actions, check_id, check_text, check_vector, freeze, load_json, shorten
from navida_data.storage.model import instruction, pose_row, trajectory_row

NAVIDA_FRAME = re.compile(r"frame_(\d+)\.jpe?g")
JANUS_FRAME = re.compile(r"step_(\d+)_(move_forward|turn_left|turn_right|stop)\.png")
JANUS_ACTIONS = {"stop": 0, "move_forward": 1, "turn_left": 2, "turn_right": 3}
R2R_LANGUAGE = "en"


@dataclass(frozen=True)
class VLNCEEpisode:
    file: str
    episode_id: str
    trajectory_id: str
    scene_id: str
    start_position: list[float]
    start_rotation: list[float]
    text: Any
    language: str
    instruction_id: str
    geodesic_distance: float | None
    goal: list[float] | None
    gt: dict[str, Any] | None

    @property
    def line(self) -> None:
        return None


@dataclass(frozen=True)
class VLNCEConfig:
    """episodes / gt: the split's json.gz files; frames: optional frame root; languages: RxR
    languages to keep (R2R has none and is always kept); turn_deg / forward_m: the units of the
    gt actions."""

    episodes: Path = option(help="SPLIT.json.gz of R2R-CE or RxR-CE.", path="file")
    gt: Path = option(help="SPLIT_gt.json.gz (actions, forward_steps, locations).", path="file")
    frames: Path | None = option(None, help="Frames: <episode_id>/frame_<k>.jpg or JanusVLN's "
                                            "<episode_id>/step_<kkkk>_<action>.png.", path="dir")
    languages: tuple[str, ...] = option(("en-US", "en-IN"), help="RxR languages to keep, comma-separated.")
    turn_deg: float = option(15.0, help="Degrees per TURN action in the gt.", gt=0.0, le=180.0)
    forward_m: float = option(0.25, help="Metres per FORWARD action in the gt.", gt=0.0)
    check: FrameCheck = option(default_factory=FrameCheck, group=True)

    def __post_init__(self) -> None:
        for opt, p in (("--episodes", self.episodes), ("--gt", self.gt)):
            if not p.is_file():
                raise ConfigError(f"{opt} {p}: no such file")
        if self.frames is not None and not self.frames.is_dir():
            raise ConfigError(f"--frames {self.frames}: no such directory")
        Units(self.forward_m, self.turn_deg)

    @property
    def split(self) -> str:
        name = self.episodes.name
        for suffix in (".json.gz", ".json"):
            if name.endswith(suffix):
                return name[: -len(suffix)]
        return name


class VLNCESource(PlannedSource):
    name = "vlnce"

    def __init__(self, cfg: VLNCEConfig) -> None:
        super().__init__()
        self.cfg = cfg

    def config(self) -> dict[str, Any]:
        c = self.cfg
        return {"source": self.name, "episodes": str(c.episodes), "gt": str(c.gt),
                "frames": None if c.frames is None else str(c.frames), "languages": list(c.languages),
                "turn_deg": c.turn_deg, "forward_m": c.forward_m, "max_pixels": c.check.max_pixels,
                "verify_images": c.check.verify}

    def fingerprints(self) -> dict[str, str]:
        return {str(p): fingerprint_file(p) for p in (self.cfg.episodes, self.cfg.gt)}

    def _plan(self) -> Iterator[tuple[str, str, Any, Any] | InputError]:
        file = str(self.cfg.episodes)
        doc = load_json(self.cfg.episodes)
        gt = load_json(self.cfg.gt)
        if not isinstance(doc, dict) or not isinstance(doc.get("episodes"), list):
            raise InputError(file, "expected an object with an 'episodes' list", kind="invalid_json")
        if not isinstance(gt, dict):
            raise InputError(str(self.cfg.gt), "expected an object mapping episode ids to ground truth",
                             kind="invalid_json")
        for i, ep in enumerate(doc["episodes"]):
            try:
                item = self._episode(i, ep, gt, file)
            except InputError as e:
                yield e
                continue
            acts = item.gt.get("actions") if item.gt is not None else None
            sig = (freeze(acts), tuple(item.start_position), tuple(item.start_rotation))
            yield item.episode_id, f"{self.cfg.split}-traj{item.trajectory_id}", sig, item

    def _episode(self, i: int, ep: Any, gt: dict[str, Any], file: str) -> VLNCEEpisode:
        """One entry of ``episodes``, its fields checked (the rest is checked with its gt on a worker)."""
        if not isinstance(ep, dict) or "episode_id" not in ep:
            raise InputError(file, f"episode entry {i} has no episode_id", f"#{i}", kind="invalid_record")
        eid = check_id(ep["episode_id"], "episode_id", file, f"#{i}")
        ins = ep.get("instruction")
        if ins is None:
            ins = {}
        if not isinstance(ins, dict):
            raise InputError(file, f"instruction must be an object, got {shorten(ins)}", eid, kind="invalid_record")
        lang = ins.get("language") or ep.get("language") or R2R_LANGUAGE
        if not isinstance(lang, str):
            raise InputError(file, f"instruction language must be a string, got {shorten(lang)}", eid,
                             kind="invalid_record")
        if lang != R2R_LANGUAGE and self.cfg.languages and lang not in self.cfg.languages:
            raise InputError(file, f"language {lang} not in --languages {','.join(self.cfg.languages)}", eid,
                             kind="filtered_language")
        missing = [k for k in ("trajectory_id", "start_position", "start_rotation", "scene_id") if k not in ep]
        if missing:
            raise InputError(file, f"missing field(s) {missing}", eid, kind="invalid_record")
        trajectory = check_id(ep["trajectory_id"], "trajectory_id", file, eid)
        scene = check_id(ep["scene_id"], "scene_id", file, eid)
        position = check_vector(ep["start_position"], 3, "start_position", file, eid)
        rotation = check_vector(ep["start_rotation"], 4, "start_rotation", file, eid)
        info = ep.get("info")
        if info is None:
            info = {}
        if not isinstance(info, dict):
            raise InputError(file, f"info must be an object, got {shorten(info)}", eid, kind="invalid_record")
        geodesic = info.get("geodesic_distance")
        if geodesic is not None and (isinstance(geodesic, bool) or not isinstance(geodesic, int | float)
                                     or not math.isfinite(geodesic)):
            raise InputError(file, f"info.geodesic_distance must be a finite number, got {shorten(geodesic)}", eid,
                             kind="invalid_record")
        goals = ep.get("goals") or [{}]
        if not isinstance(goals, list) or not isinstance(goals[0], dict):
            raise InputError(file, f"goals must be a list of objects, got {shorten(goals)}", eid,
                             kind="invalid_record")
        goal = goals[0].get("position")
        if goal is not None:
            goal = check_vector(goal, 3, "goals[0].position", file, eid)
        g = gt.get(eid)
        if not isinstance(g, dict):
            raise InputError(str(self.cfg.gt), "no ground truth for the episode", eid, kind="missing_gt")
        iid = ins.get("instruction_id", eid)
        return VLNCEEpisode(file, eid, trajectory, scene, position, rotation, ins.get("instruction_text"), lang,
                            check_id(iid, "instruction.instruction_id", file, eid), geodesic, goal, g)

    def _check_gt(self, ep: VLNCEEpisode) -> list[int]:
        gt_file = str(self.cfg.gt)
        if ep.gt is None:
            raise InputError(gt_file, "no ground truth for the episode", ep.episode_id, kind="missing_gt")
        actions = check_actions(ep.gt.get("actions"), gt_file, ep.episode_id)
        n_fwd = actions.count(1)
        locs = ep.gt.get("locations")
        steps = ep.gt.get("forward_steps", n_fwd)
        if isinstance(steps, bool) or not isinstance(steps, int) or steps != n_fwd:
            raise InputError(gt_file, f"forward_steps {shorten(steps)} != {n_fwd} FORWARD actions",
                             ep.episode_id, kind="invalid_gt")
        if not isinstance(locs, list) or len(locs) != n_fwd + 1:
            raise InputError(gt_file, f"{len(locs) if isinstance(locs, list) else 'no'} locations for {n_fwd} "
                             f"FORWARD actions (expected forward_steps + 1)", ep.episode_id, kind="invalid_gt")
        for k, loc in enumerate(locs):
            check_vector(loc, 3, f"locations[{k}]", gt_file, ep.episode_id)
        return actions

    def _listing(self, ep: VLNCEEpisode, d: Path, actions: list[int]) -> list[Path]:
        """The frame files of one episode's folder, checked against the gt without reading them:
        JanusVLN names must carry the gt action of their frame."""
        try:
            names = set(os.listdir(d))
        except OSError as e:
            raise InputError(ep.file, f"cannot list frame directory {d} (from episode_id {ep.episode_id!r}): "
                             f"{e.strerror or e}", ep.episode_id, kind="unreadable_frames") from None
        if any(JANUS_FRAME.fullmatch(n) for n in names):
            found = list_numbered(d, JANUS_FRAME, ep.file, ep.episode_id, f"episode_id {ep.episode_id!r}")
            for k, (_, p, m) in enumerate(found):
                want = actions[k] if k < len(actions) else None
                got = JANUS_ACTIONS[m.group(2)]
                if want is not None and got != want:
                    raise InputError(ep.file, f"frame {p.name} says {m.group(2)} but gt action {k} is {want}; "
                                     f"frames and gt disagree", ep.episode_id, kind="frames_disagree")
        else:
            found = list_numbered(d, NAVIDA_FRAME, ep.file, ep.episode_id, f"episode_id {ep.episode_id!r}")
        if len(found) not in (len(actions), len(actions) + 1):
            raise InputError(ep.file, f"{len(found)} frames in {d} for {len(actions)} actions (expected N or N + 1)",
                             ep.episode_id, kind="frame_count")
        return [p for _, p, _ in found]

    def _frames(self, eps: list[VLNCEEpisode], actions: list[int]) -> tuple[list[Frame], list[InputError]]:
        """The trajectory's frames, read once, and the episodes rejected on the way.

        Every episode's folder that is given is checked (each episode has its own render); an episode
        whose folder disagrees with the gt is rejected on its own. The frames are read from the first
        folder that passes; episodes without a folder share them.
        """
        assert self.cfg.frames is not None
        root = self.cfg.frames
        bad: list[InputError] = []
        listed: list[tuple[VLNCEEpisode, Path, list[Path]]] = []
        for ep in eps:
            try:
                d = safe_dir(root, ep.episode_id, ep.file, ep.episode_id, "episode_id")
                if d.is_dir():
                    listed.append((ep, d, self._listing(ep, d, actions)))
            except InputError as e:
                bad.append(e)
        for ep, d, files in listed:
            try:
                frames = read_frames(files, root, ep.file, ep.episode_id, self.cfg.check)
                return fit_frames(frames, len(actions), ep.file, ep.episode_id, str(d)), bad
            except InputError as e:
                bad.append(e)
        if not bad:
            first = eps[0]
            raise InputError(first.file, f"no frame directory for episode(s) {[e.episode_id for e in eps]} in {root}",
                             first.episode_id, kind="missing_frames")
        return [], bad

    def frame_dirs(self, task: Group) -> list[Path]:
        if self.cfg.frames is None:
            return []
        return [self.cfg.frames / ep.episode_id for ep in task.entries]

    def load_group(self, task: Group) -> Loaded:
        eps: list[VLNCEEpisode] = list(task.entries)
        units = Units(self.cfg.forward_m, self.cfg.turn_deg)
        rejects: list[InputError] = []
        good: list[VLNCEEpisode] = []
        actions: list[int] = []
        for ep in eps:  # each episode carries its own gt record: check them one by one
            try:
                actions = self._check_gt(ep)
                check_text(ep.text, ep.file, ep.episode_id)
                good.append(ep)
            except InputError as e:
                rejects.append(e)
        if not good:
            return Loaded(None, rejects, len(eps))
        first = good[0]
        actions = self._check_gt(first)
        frames: list[Frame] = []
        if self.cfg.frames is not None:
            try:
                frames, bad = self._frames(good, actions)
            except InputError as e:
                return Loaded(None, rejects + [InputError(e.file, e.reason, ep.episode_id, None, e.kind)
                                               for ep in good], len(eps))
            rejects += bad
            gone = {e.episode for e in bad}
            good = [ep for ep in good if ep.episode_id not in gone]
            if not frames:  # every folder given failed: the rest have no frames either
                rejects += [InputError(ep.file, f"no frame folder of its own, and the trajectory's failed: "
                                       f"{bad[0].reason}", ep.episode_id, None, bad[0].kind) for ep in good]
                good = []
            if not good:
                return Loaded(None, rejects, len(eps))
            first = good[0]
        instructions = [instruction(check_text(ep.text, ep.file, ep.episode_id), ep.episode_id, ep.episode_id, 0,
                                    language=ep.language) for ep in good]
        x, y, z = (float(v) for v in first.start_position)
        start = Pose(x, y, z, yaw_from_quaternion(*(float(v) for v in first.start_rotation)))
        poses = rollout(start, actions, units)
        assert first.gt is not None
        info = {"gt_locations": first.gt["locations"], "geodesic_distance": first.geodesic_distance,
                "goal": first.goal, "episode_ids": [ep.episode_id for ep in eps]}
        row = trajectory_row(episode_id=task.row_id, source=self.name, split=self.cfg.split,
                             scene_id=first.scene_id, trajectory_id=first.trajectory_id,
                             source_episode_ids=[i["instruction_id"] for i in instructions],
                             instructions=instructions, actions=actions, poses=[pose_row(p) for p in poses],
                             num_frames=len(frames), forward_m=units.forward_m, turn_deg=units.turn_deg, info=info)
        return Loaded(Episode(row, frames, origin=first.file), rejects, len(eps))
