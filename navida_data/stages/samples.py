"""Shared parts of the sample builders: shard inputs, frame lookup and writing."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from navida_data.core.actions import Units
from navida_data.core.grammar import Style, SubAction, render
from navida_data.errors import DatasetError
from navida_data.storage.manifest import load_manifest
from navida_data.storage.shards import WriterConfig, read_shard

if TYPE_CHECKING:
    from navida_data.reader import ShardFrames


@dataclass(frozen=True)
class SampleConfig:
    """embed_images: write the images into the samples (Hugging Face ``Image``) instead of
    (episode_id, step) references; style: text style of the targets."""

    embed_images: bool = False
    style: Style = Style.navida


def writer_config(root: Path) -> WriterConfig:
    """Sample tables get row groups of the dataset's ``row_group_bytes`` (the ingest's writer config):
    a sample builder then holds at most one row group of output, however big the shard (embedded
    images repeat each frame in up to ``history + 1`` samples, so a shard's output is many times its
    frames)."""
    writer = load_manifest(root)["stages"]["ingest"].get("config", {}).get("writer", {})
    return WriterConfig(row_group_bytes=int(writer.get("row_group_bytes", WriterConfig.row_group_bytes)))


def load_inputs(root: Path, shard: int, task: str, chunks_table: str = "chunks"
                ) -> tuple[list[dict[str, Any]], dict[str, list[dict[str, Any]]]]:
    """The shard's trajectory rows and, per row, its ``task`` chunk rows (one per record chunked,
    in record order)."""
    traj = read_shard(root, "trajectories", shard, columns=[
        "episode_id", "source", "split", "trajectory_id", "source_episode_ids", "instructions", "num_frames",
        "actions", "forward_m", "turn_deg"]).to_pylist()
    by_ep: dict[str, list[dict[str, Any]]] = {}
    for c in read_shard(root, chunks_table, shard).to_pylist():
        if c["task"] == task:
            by_ep.setdefault(c["episode_id"], []).append(c)
    for row in traj:
        if row["episode_id"] not in by_ep:
            raise DatasetError(f"{root}: shard {shard} has no {task} chunks for episode {row['episode_id']}; "
                               f"run `navida-data chunk {root}` again")
        if row["num_frames"] == 0:
            raise DatasetError(
                f"{root}: episode {row['episode_id']} has no frames, and {task} samples need images; "
                f"ingest the source with its frames (e.g. `navida-data ingest vlnce ... --frames DIR`). "
                f"chunk, stats and validate work without frames")
        if row["num_frames"] != len(row["actions"]) + 1:
            raise DatasetError(f"{root}: episode {row['episode_id']} has {row['num_frames']} frames for "
                               f"{len(row['actions'])} actions (expected actions + 1)")
    return traj, by_ep


def subs_of(chunk: dict[str, Any]) -> list[SubAction]:
    return [SubAction(int(s["action"]), int(s["count"])) for s in chunk["sub_actions"]]


def target_fields(chunk: dict[str, Any], units: Units, style: Style) -> dict[str, Any]:
    subs = subs_of(chunk)
    return {"target_text": render(subs, units, style),
            "target": [{"action": s.action, "count": s.count} for s in subs]}


def shard_frames(root: Path, shard: int) -> ShardFrames:
    """The frames of one shard, read by row group (imported here: only ``--embed-images`` needs the
    reader and its OpenCV)."""
    from navida_data.reader import ShardFrames

    return ShardFrames(root, shard, None)


def embed_images(samples: list[dict[str, Any]], frames: ShardFrames) -> None:
    """Add each sample's ``images`` (Hugging Face ``Image`` structs) from the shard's frames."""
    for s in samples:
        s["images"] = [{"bytes": b, "path": f"{r['episode_id']}/frame_{r['step']}"}
                       for r, b in zip(s["frames"], frames.get(s["frames"], s["sample_id"]))]


def dump_config(cfg: SampleConfig) -> str:
    return json.dumps({"embed_images": cfg.embed_images, "style": cfg.style.value})
