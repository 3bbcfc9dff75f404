"""``ingest streamvln``: StreamVLN's layout.

``annotations.json`` is a list of ``{id, video, instructions[], actions}`` where ``actions[0]``
is a -1 placeholder and the action taken at frame k is ``actions[k + 1]``; STOP is never
recorded (it is appended for the last frame) and ``len(actions) == len(frames)``. Frames are
``ROOT/<video>/rgb/<n>.jpg``, 1-based in some sets and 0-based in DAgger: sorted numerically.
Each entry is one input episode with all its instructions (one VLN sample per instruction).
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from navida_data.core.actions import Action, Units
from navida_data.errors import ConfigError, InputError
from navida_data.sources.base import Episode, Group, Loaded, PlannedSource, fingerprint_file
from navida_data.sources.frames import FrameCheck, fit_frames, list_numbered, read_frames, safe_dir
from navida_data.sources.options import option
from navida_data.sources.records import check_actions, check_id, check_text, freeze, load_json, require, shorten
from navida_data.storage.model import Instruction, instruction, trajectory_row

FRAME_RE = re.compile(r"(\d+)\.(?:jpe?g|png)")


@dataclass(frozen=True)
class Entry:
    file: str
    index: int
    record: dict[str, Any]

    @property
    def line(self) -> None:
        return None

    @property
    def episode_id(self) -> str:
        return str(self.record.get("id", f"#{self.index}"))


@dataclass(frozen=True)
class StreamVLNConfig:
    """annotations: ``annotations.json``; root: the directory holding ``<video>/rgb/``;
    min_actions: skip entries whose ``actions`` list (placeholder included, i.e. its frames) is
    shorter, as StreamVLN's loader does with 4 (default 0: every entry is kept)."""

    annotations: Path = option(help="annotations.json: [{id, video, instructions, actions}].", path="file")
    root: Path = option(help="Directory holding <video>/rgb/<n>.jpg.", path="dir")
    check: FrameCheck = option(default_factory=FrameCheck, group=True)
    min_actions: int = option(0, help="Skip entries with fewer actions entries (StreamVLN's loader uses 4); "
                                      "0 keeps all.", ge=0)

    def __post_init__(self) -> None:
        if self.min_actions < 0:
            raise ConfigError(f"--min-actions must be >= 0, got {self.min_actions}")
        if not self.annotations.is_file():
            raise ConfigError(f"--annotations {self.annotations}: no such file")
        if not self.root.is_dir():
            raise ConfigError(f"--root {self.root}: no such directory")


def convert_actions(raw: Any, file: str, episode: str) -> list[int]:
    """StreamVLN actions (``[-1, a_0, ..., a_{M-2}]``) to atomic actions ending in STOP (length M)."""
    if not isinstance(raw, list) or not raw:
        raise InputError(file, "actions must be a non-empty list", episode, kind="invalid_record")
    if raw[0] != -1:
        raise InputError(file, f"actions[0] is {shorten(raw[0])}, expected the -1 placeholder of the StreamVLN layout",
                         episode, kind="invalid_record")
    rest = list(raw[1:])
    if Action.STOP in rest:
        i = rest.index(Action.STOP) + 1
        raise InputError(file, f"STOP (0) recorded at index {i} of actions; the StreamVLN layout never records STOP",
                         episode, kind="unknown_action")
    return check_actions(rest + [int(Action.STOP)], file, episode)


class StreamVLNSource(PlannedSource):
    name = "streamvln"

    def __init__(self, cfg: StreamVLNConfig) -> None:
        super().__init__()
        self.cfg = cfg

    def config(self) -> dict[str, Any]:
        return {"source": self.name, "annotations": str(self.cfg.annotations), "root": str(self.cfg.root),
                "max_pixels": self.cfg.check.max_pixels, "verify_images": self.cfg.check.verify,
                "min_actions": self.cfg.min_actions}

    def fingerprints(self) -> dict[str, str]:
        return {str(self.cfg.annotations): fingerprint_file(self.cfg.annotations)}

    def _plan(self) -> Iterator[tuple[str, str, Any, Any] | InputError]:
        file = str(self.cfg.annotations)
        doc = load_json(self.cfg.annotations)
        if not isinstance(doc, list):
            raise InputError(file, f"expected a JSON list of episodes, got {type(doc).__name__}", kind="invalid_json")
        for i, rec in enumerate(doc):
            if not isinstance(rec, dict):
                yield InputError(file, f"entry {i} is not a JSON object", f"#{i}", kind="invalid_record")
                continue
            raw_id = rec.get("id")
            label = str(raw_id) if isinstance(raw_id, str | int) and not isinstance(raw_id, bool) else f"#{i}"
            try:
                require(rec, ("id", "video", "instructions", "actions"), file, label, None)
                eid = check_id(rec["id"], "id", file, f"#{i}")
                video = check_id(rec["video"], "video", file, eid)
            except InputError as err:
                yield err
                continue
            acts = rec["actions"]
            if isinstance(acts, list) and len(acts) < self.cfg.min_actions:
                yield InputError(file, f"{len(acts)} actions entries, fewer than --min-actions {self.cfg.min_actions} "
                                 f"(StreamVLN's loader skips them)", eid, kind="filtered_min_actions")
                continue
            yield eid, video, freeze(acts), Entry(file, i, rec)

    def frame_dirs(self, task: Group) -> list[Path]:
        return [self.cfg.root / str(task.entries[0].record["video"]) / "rgb"]

    def load_group(self, task: Group) -> Loaded:
        entries: list[Entry] = list(task.entries)
        first = entries[0]
        file, eid = first.file, first.episode_id
        try:
            actions = convert_actions(first.record["actions"], file, eid)
            video = str(first.record["video"])
            vdir = safe_dir(self.cfg.root, video, file, eid, "video")
            if not vdir.exists():  # released sets annotate episodes whose frames were never shipped
                raise InputError(file, f"no frame folder {vdir} (video {video!r}): the entry's frames are not in this "
                                 f"release", eid, kind="frames_not_released")
            d = vdir / "rgb"
            found = list_numbered(d, FRAME_RE, file, eid, f"video {video!r}")
            if len(found) != len(actions):
                raise InputError(file, f"{len(found)} frames in {d} for {len(actions)} actions entries; the StreamVLN "
                                 f"layout needs len(actions) == len(frames)", eid, kind="frame_count")
            frames = read_frames([p for _, p, _ in found], self.cfg.root, file, eid, self.cfg.check)
            frames = fit_frames(frames, len(actions), file, eid, str(d))
        except InputError as e:
            return Loaded(None, [InputError(e.file, e.reason, en.episode_id, None, e.kind) for en in entries],
                          len(entries))
        instructions: list[Instruction] = []
        kept: list[str] = []
        rejects: list[InputError] = []
        for en in entries:
            texts = en.record["instructions"]
            if isinstance(texts, str):  # StreamVLN's loader wraps a single instruction into a list
                texts = [texts]
            try:
                if not isinstance(texts, list) or not texts:
                    raise InputError(file, "no instructions", en.episode_id, kind="empty_instruction")
                mine = [instruction(check_text(t, file, en.episode_id, what=f"instruction {j}"),
                                    f"{en.episode_id}-{j}", en.episode_id, j) for j, t in enumerate(texts)]
            except InputError as e:
                rejects.append(e)
                continue
            instructions.extend(mine)
            kept.append(en.episode_id)
        if not instructions:
            return Loaded(None, rejects, len(entries))
        units = Units()
        row = trajectory_row(episode_id=task.row_id if len(entries) > 1 or "#" in task.row_id else eid,
                             source=self.name, split="train", trajectory_id=task.trajectory, source_episode_ids=kept,
                             instructions=instructions, actions=actions, num_frames=len(frames),
                             forward_m=units.forward_m, turn_deg=units.turn_deg)
        return Loaded(Episode(row, frames, origin=file), rejects, len(entries))
