"""The data model in one place: the rows sources emit and the JSON a dataset directory holds.

Everything here is a :class:`~typing.TypedDict`, so the objects stay the plain dicts that Arrow
(``to_table``) and ``json`` read and write, while mypy checks every key a module reads. The Arrow
schemas in :mod:`navida_data.storage.schemas` stay the single source of truth of the tables;
``tests/test_model.py`` checks that the row types here name exactly their columns, and that a
built dataset's ``manifest.json`` and progress records have exactly the keys typed here.

On disk::

    manifest.json                      Manifest: one StageEntry per stage run
    _progress/<stage>/shard-K.json     ProgressRecord (chunk, ids, vln) or IngestShardRecord
    _progress/ingest/plan.json         IngestPlan: what a (partial) ingest is of, to refuse mixing
    rejects.jsonl                      one RejectRecord per rejected input episode
    trajectories/*.parquet             TrajectoryRow (with Instruction and PoseRow inside)
"""

import json  # no `from __future__ import annotations`: TypedDict must see NotRequired at runtime
from collections.abc import Sequence
from typing import Any, NotRequired, TypedDict


class PoseRow(TypedDict):
    """A pose on the floor, Habitat convention (``y`` up, ``yaw`` about +y)."""

    x: float
    y: float
    z: float
    yaw: float


class Instruction(TypedDict):
    """One instruction = one annotation record (NaVIDA's JSONL line): ``instruction_index`` of the
    input episode ``source_episode_id``. Robot logs leave the last two null."""

    text: str
    language: str
    instruction_id: str
    source_episode_id: str | None
    instruction_index: int | None


class TrajectoryRow(TypedDict):
    """One row of the ``trajectories`` table: one trajectory and the records that share it."""

    episode_id: str
    source: str
    split: str
    scene_id: str
    trajectory_id: str | None
    source_episode_ids: list[str]
    instructions: list[Instruction]
    actions: list[int]
    poses: list[PoseRow] | None
    timestamps_ns: list[int] | None
    forward_m: float
    turn_deg: float
    num_frames: int
    info: str | None


def pose_row(p: Any) -> PoseRow:
    """The row of a pose object with ``x``, ``y``, ``z`` and ``yaw`` (e.g. :class:`navida_data.core.actions.Pose`)."""
    return {"x": p.x, "y": p.y, "z": p.z, "yaw": p.yaw}


def instruction(text: str, instruction_id: str, source_episode_id: str | None = None,
                instruction_index: int | None = None, language: str = "en") -> Instruction:
    return {"text": text, "language": language, "instruction_id": instruction_id,
            "source_episode_id": source_episode_id, "instruction_index": instruction_index}


def trajectory_row(*, episode_id: str, source: str, split: str, trajectory_id: str | None,
                   source_episode_ids: Sequence[str], instructions: Sequence[Instruction],
                   actions: Sequence[int], num_frames: int, forward_m: float, turn_deg: float,
                   scene_id: str = "", poses: Sequence[PoseRow] | None = None,
                   timestamps_ns: Sequence[int] | None = None,
                   info: dict[str, Any] | None = None) -> TrajectoryRow:
    """A trajectory row; ``info`` (source-specific facts) is stored as its JSON text."""
    return {"episode_id": episode_id, "source": source, "split": split, "scene_id": scene_id,
            "trajectory_id": trajectory_id, "source_episode_ids": list(source_episode_ids),
            "instructions": list(instructions), "actions": list(actions),
            "poses": None if poses is None else list(poses),
            "timestamps_ns": None if timestamps_ns is None else list(timestamps_ns),
            "forward_m": forward_m, "turn_deg": turn_deg, "num_frames": num_frames,
            "info": None if info is None else json.dumps(info)}


class FileEntry(TypedDict):
    """One written file: its path relative to the dataset root, rows, bytes and sha256."""

    path: str
    rows: int
    bytes: int
    sha256: str


Files = dict[str, list[FileEntry]]
"""A stage's files by table name, in shard order."""


class StageEntry(TypedDict):
    """A stage's entry in ``manifest.json`` (``stages[name]``).

    ``key`` hashes the stage's config and its upstream keys (the input fingerprints for ingest):
    a rerun with the same key resumes, another key starts the stage over. ``counts`` are summed
    over shards; ingest's also holds ``rejects_by_kind`` (reason -> count).
    """

    complete: bool
    key: str
    config: dict[str, Any]
    counts: dict[str, Any]
    files: Files
    upstream: NotRequired[dict[str, str]]
    """Sample stages: the key of each stage they were built on."""
    source: NotRequired[dict[str, Any]]
    """Ingest: the source's resolved config."""
    inputs: NotRequired[dict[str, str]]
    """Ingest: fingerprints of the input files and frame directories."""
    num_shards: NotRequired[int]
    """Ingest: the dataset's shard count, which every later stage keeps."""
    shard_splits: NotRequired[list[str | None]]
    """Ingest: the split of each shard's episodes (``mixed`` for several, None for none), as the
    shard jobs wrote them: the dataset card maps each split to its files from it."""
    incomplete_reason: NotRequired[str]
    logs: NotRequired[list[dict[str, Any]]]
    """Ingest of robot logs: per log, the topics and clock used, notes, steps trimmed and every damaged
    region (file, byte offset, kind, what was lost, how many messages)."""


class StageResult(StageEntry):
    """What a stage run returns: its manifest entry, and how many shards a resume kept."""

    resumed_shards: int


class Manifest(TypedDict):
    """``manifest.json``: versions and one entry per stage; no clock times, so it is reproducible."""

    format_version: int
    schema_version: int
    package: str
    package_version: str
    stages: dict[str, StageEntry]


class ProgressRecord(TypedDict):
    """``_progress/<stage>/shard-K.json`` of a sample stage, written after the shard's files."""

    key: str
    shard: int
    counts: dict[str, int]
    files: Files


class RejectRecord(TypedDict):
    """One line of ``rejects.jsonl``: where the rejected input episode was and why."""

    input_index: int
    """0-based position of the episode among the episodes (records) of ``file``, the input it was
    read from (``line`` is the 1-based line of a JSON Lines file); for the synthetic world and robot
    logs, which have no input records, the episode's 0-based position in the source's order."""
    episode_id: str | None
    file: str | None
    line: int | None
    kind: str
    reason: str


class IngestShardRecord(TypedDict):
    """``_progress/ingest/shard-K.json``: what one ingest shard job read, kept and rejected."""

    key: str
    shard: int
    input_start: int
    input_end: int
    episodes: list[str]
    """Trajectory ids written, in order."""
    loaded: list[str]
    """Trajectory ids the shard's input gave before cross-shard duplicates were excluded."""
    exclude: list[str]
    """Ids excluded because an earlier shard holds them."""
    frames_rows: int
    entries: int
    """Input episodes kept."""
    input_entries: int
    """Input episodes covered (kept + rejected)."""
    rejects: list[RejectRecord]
    frameless: int
    split: NotRequired[str | None]
    """The split of the shard's trajectories (``mixed`` for several, None when it has none)."""
    entries_with_frames: int
    """Input episodes kept in trajectories that have frames."""
    input: NotRequired[str | None]
    """The mixture input the shard's episodes come from (None: one source)."""
    files: Files


class IngestPlan(TypedDict):
    """``_progress/ingest/plan.json``, written before the first shard job: the identity (source
    config, input fingerprints, shard sizes) and key of the ingest under way, so a rerun with other
    input or config is refused, naming what changed, instead of mixing shards."""

    key: str
    identity: dict[str, Any]
