"""The chunk stage: HPAC chunks of every record, for VLN and for IDS, one table per shard.

A *record* is one instruction of one input episode (NaVIDA's release makes one JSONL line of it,
and chunks and samples each line with its own draws). A trajectory row stores its frames once but
stands for one or more records: VLN chunks are drawn per record, IDS chunks per record too unless
``ids_per = trajectory`` (then once, for the row's first record). A row without instructions (a
robot log) has one record per input episode, instruction index 0.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

from navida_data.core.hpac import TASKS, Chunk, HPACConfig, IdsPer, chunk_episode, record_key
from navida_data.errors import ConfigError
from navida_data.stages.runner import EngineLike, run_stage
from navida_data.storage import layout
from navida_data.storage.model import StageResult
from navida_data.storage.schemas import to_table
from navida_data.storage.shards import FileRecord, ShardWriter, read_shard


class Record(NamedTuple):
    """One annotation record: instruction ``instruction_index`` of input episode ``source_episode_id``."""

    source_episode_id: str
    instruction_index: int

    @property
    def key(self) -> str:
        return record_key(self.source_episode_id, self.instruction_index)


def row_records(row: dict[str, Any]) -> list[Record]:
    """The records of a trajectory row, in the order of its instructions."""
    ins = row.get("instructions") or []
    if not ins:
        return [Record(str(e), 0) for e in (row.get("source_episode_ids") or [row["episode_id"]])]
    out = []
    for j, i in enumerate(ins):
        src, idx = i.get("source_episode_id"), i.get("instruction_index")
        out.append(Record(str(row["episode_id"]) if src is None else str(src), j if idx is None else int(idx)))
    return out


def task_records(row: dict[str, Any], task: str, cfg: HPACConfig) -> list[Record]:
    """The records that get a chunking for ``task``."""
    recs = row_records(row)
    return recs[:1] if task == "ids" and cfg.ids_per == IdsPer.trajectory else recs


def chunk_rows(row: dict[str, Any], cfg: HPACConfig) -> list[dict[str, Any]]:
    """The ``chunks`` rows of one trajectory row: per task, one per record it chunks."""
    actions = row["actions"]
    out = []
    for task in TASKS:
        for rec in task_records(row, task, cfg):
            chunks = chunk_episode(actions, rec.key, task, cfg)
            out.append({"episode_id": row["episode_id"], "task": task, "source_episode_id": rec.source_episode_id,
                        "instruction_index": rec.instruction_index, "num_actions": len(actions),
                        "chunks": [chunk_to_dict(c) for c in chunks]})
    return out


def chunk_to_dict(c: Chunk) -> dict[str, Any]:
    return {"start_step": c.start_step, "num_atomic": c.num_atomic,
            "sub_actions": [{"action": s.action, "count": s.count} for s in c.sub_actions]}


def chunk_shard(root: Path, shard: int, cfg: HPACConfig,
                table: str = "chunks") -> tuple[dict[str, list[FileRecord]], dict[str, int]]:
    traj = read_shard(root, "trajectories", shard,
                      columns=["episode_id", "source_episode_ids", "instructions", "actions"]).to_pylist()
    rows: list[dict[str, Any]] = []
    for r in traj:
        rows.extend(chunk_rows(r, cfg))
    with ShardWriter(root, table, shard, schema_name="chunks") as w:
        w.write(to_table(rows, "chunks"))
    counts = {f"{t}_chunks": sum(len(r["chunks"]) for r in rows if r["task"] == t) for t in TASKS}
    counts["episodes"] = len(traj)
    counts["records"] = sum(1 for r in rows if r["task"] == "vln")
    return {table: w.records}, counts


def run_chunk(root: Path, cfg: HPACConfig, engine: EngineLike = None, *, name: str = "") -> StageResult:
    """Chunk every record of the dataset at ``root`` on ``engine``. ``name`` makes a
    named chunking (stage ``chunk_<name>``, table ``chunks_<name>``) beside the default one, for
    samples configs built with ``chunking=name``."""
    if name and not layout.NAME_RE.match(name):
        raise ConfigError(f"chunking name {name!r}: use lower-case letters, digits and _")
    stage = layout.chunk_stage(name)
    return run_stage(root, stage, cfg, partial(chunk_shard, table=layout.stage_tables(stage)[0]),
                     engine, f"chunk {name}".strip(), upstream=("ingest",))
