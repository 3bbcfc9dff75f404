"""``ingest navida``: NaVIDA's release layout.

Annotations are JSON Lines ``{episode_id, video_id, instruction, actions}`` (actions end in STOP);
frames are ``IMAGES/<video_id>/frame_<step>.jpg``, sorted numerically, N or N + 1 of them for N
actions (the last is duplicated when there are N). Lines that share a ``video_id`` and actions
are one trajectory with several instructions.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from navida_data.core.actions import Units
from navida_data.errors import ConfigError, InputError
from navida_data.sources.base import Episode, Group, Loaded, PlannedSource, fingerprint_file
from navida_data.sources.frames import FrameCheck, fit_frames, list_numbered, read_frames, safe_dir
from navida_data.sources.options import option
from navida_data.sources.records import check_actions, check_id, check_text, freeze, iter_jsonl, require
from navida_data.storage.model import instruction, trajectory_row

FRAME_RE = re.compile(r"frame_(\d+)\.jpe?g")


@dataclass(frozen=True)
class Line:
    file: str
    line: int
    episode_id: str
    video_id: str
    instruction: Any
    actions: Any


@dataclass(frozen=True)
class NavidaConfig:
    """annotations: the JSONL file; images: the directory holding ``<video_id>/frame_<k>.jpg``;
    dataset_name: recorded as the source (``navida/<name>``); check: image checks."""

    annotations: Path = option(help="JSON Lines of {episode_id, video_id, instruction, actions}.", path="file")
    images: Path = option(help="Directory of <video_id>/frame_<step>.jpg.", path="dir")
    dataset_name: str = option("r2r", help="Name recorded as the source (navida/<name>).", min_length=1)
    check: FrameCheck = option(default_factory=FrameCheck, group=True)

    def __post_init__(self) -> None:
        if not self.annotations.is_file():
            raise ConfigError(f"--annotations {self.annotations}: no such file")
        if not self.images.is_dir():
            raise ConfigError(f"--images {self.images}: no such directory")


class NavidaSource(PlannedSource):
    name = "navida"

    def __init__(self, cfg: NavidaConfig) -> None:
        super().__init__()
        self.cfg = cfg

    def config(self) -> dict[str, Any]:
        return {"source": self.name, "annotations": str(self.cfg.annotations), "images": str(self.cfg.images),
                "dataset_name": self.cfg.dataset_name, "max_pixels": self.cfg.check.max_pixels,
                "verify_images": self.cfg.check.verify}

    def fingerprints(self) -> dict[str, str]:
        return {str(self.cfg.annotations): fingerprint_file(self.cfg.annotations)}

    def _plan(self) -> Iterator[tuple[str, str, Any, Any] | InputError]:
        file = str(self.cfg.annotations)
        for no, rec in iter_jsonl(self.cfg.annotations):
            if isinstance(rec, InputError):
                yield rec
                continue
            raw_id = rec.get("episode_id", "")
            label = str(raw_id) if isinstance(raw_id, str | int) and not isinstance(raw_id, bool) else None
            try:
                require(rec, ("episode_id", "video_id", "instruction", "actions"), file, label or None, no)
                eid = check_id(rec["episode_id"], "episode_id", file, None, no)
                video = check_id(rec["video_id"], "video_id", file, eid, no)
            except InputError as e:
                yield e
                continue
            yield eid, video, freeze(rec["actions"]), Line(file, no, eid, video, rec["instruction"], rec["actions"])

    def frame_dirs(self, task: Group) -> list[Path]:
        return [self.cfg.images / task.entries[0].video_id]

    def load_group(self, task: Group) -> Loaded:
        lines: list[Line] = list(task.entries)
        first = lines[0]
        rejects: list[InputError] = []
        try:
            actions = check_actions(first.actions, first.file, first.episode_id, first.line)
            d = safe_dir(self.cfg.images, first.video_id, first.file, first.episode_id, "video_id")
            found = list_numbered(d, FRAME_RE, first.file, first.episode_id, f"video_id {first.video_id!r}")
            frames = read_frames([p for _, p, _ in found], self.cfg.images, first.file, first.episode_id,
                                 self.cfg.check)
            frames = fit_frames(frames, len(actions), first.file, first.episode_id, str(d))
        except InputError as e:
            # every line of the trajectory fails the same way, each named by its own line and episode
            return Loaded(None, [InputError(e.file, e.reason, ln.episode_id, ln.line, e.kind) for ln in lines],
                          len(lines))
        instructions = []
        for ln in lines:
            try:
                instructions.append(instruction(check_text(ln.instruction, ln.file, ln.episode_id, ln.line),
                                                ln.episode_id, ln.episode_id, 0))
            except InputError as e:
                rejects.append(e)
        if not instructions:
            return Loaded(None, rejects, len(lines))
        units = Units()
        row = trajectory_row(episode_id=task.row_id, source=f"navida/{self.cfg.dataset_name}", split="train",
                             trajectory_id=task.trajectory,
                             source_episode_ids=[i["instruction_id"] for i in instructions],
                             instructions=instructions, actions=actions, num_frames=len(frames),
                             forward_m=units.forward_m, turn_deg=units.turn_deg)
        return Loaded(Episode(row, frames, origin=first.file), rejects, len(lines))
