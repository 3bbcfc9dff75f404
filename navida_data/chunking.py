"""The chunk stage: HPAC chunks of every episode, for VLN and for IDS, one table per shard."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from navida_data.hpac import TASKS, Chunk, HPACConfig, chunk_episode
from navida_data.schemas import to_table
from navida_data.shards import FileRecord, ShardWriter, read_shard
from navida_data.stage import EngineLike, run_stage


def chunk_rows(episode_id: str, actions: list[int], cfg: HPACConfig) -> list[dict[str, Any]]:
    """The ``chunks`` rows (one per task) of one episode."""
    rows = []
    for task in TASKS:
        chunks = chunk_episode(actions, episode_id, task, cfg)
        rows.append({"episode_id": episode_id, "task": task, "num_actions": len(actions),
                     "chunks": [chunk_to_dict(c) for c in chunks]})
    return rows


def chunk_to_dict(c: Chunk) -> dict[str, Any]:
    return {"start_step": c.start_step, "num_atomic": c.num_atomic,
            "sub_actions": [{"action": s.action, "count": s.count} for s in c.sub_actions]}


def chunk_shard(root: Path, shard: int, cfg: HPACConfig) -> tuple[dict[str, list[FileRecord]], dict[str, int]]:
    traj = read_shard(root, "trajectories", shard, columns=["episode_id", "actions"])
    rows: list[dict[str, Any]] = []
    for eid, actions in zip(traj.column("episode_id").to_pylist(), traj.column("actions").to_pylist()):
        rows.extend(chunk_rows(eid, actions, cfg))
    with ShardWriter(root, "chunks", shard) as w:
        w.write(to_table(rows, "chunks"))
    counts = {f"{t}_chunks": sum(len(r["chunks"]) for r in rows if r["task"] == t) for t in TASKS}
    counts["episodes"] = len(traj)
    return {"chunks": w.records}, counts


def run_chunk(root: Path, cfg: HPACConfig, engine: EngineLike = None,
        *, workers: int | None = None) -> dict[str, Any]:
    """``workers`` is a shorthand for a local engine with that many processes."""
    return run_stage(root, "chunk", cfg, chunk_shard, engine if workers is None else workers, "chunk")
