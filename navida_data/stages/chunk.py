"""The chunk stage: HPAC chunks of every record, for VLN and for IDS, one table per shard.

A *record* is one instruction of one input episode (NaVIDA's release makes one JSONL line of it,
and chunks and samples each line with its own draws). A trajectory row stores its frames once but
stands for one or more records: VLN chunks are drawn per record, IDS chunks per record too unless
``ids_per = trajectory`` (then once, for the row's first record). A row without instructions (a
robot log) has one record per input episode, instruction index 0.

A shard is chunked as columns (:func:`chunk_table`): the records' seeds, draws and HPAC run as
numpy over the whole shard (:func:`navida_data.core.hpac.hpac_batch`) and the chunks become Arrow
arrays directly; :func:`chunk_rows` is the same result as row dicts, one trajectory row at a time.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from navida_data.core.hpac import (
    TASKS,
    Chunk,
    ChunkColumns,
    HPACConfig,
    IdsPer,
    batch_draws,
    chunk_episode,
    hpac_batch,
    record_key,
    record_seeds,
)
from navida_data.errors import ConfigError
from navida_data.stages.runner import EngineLike, run_stage
from navida_data.storage import layout
from navida_data.storage.model import StageResult
from navida_data.storage.schemas import CHUNK, SUB_ACTION, get_schema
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


def _list_column(table: pa.Table, name: str) -> tuple[np.ndarray, pa.Array]:
    """A list column's offsets (from 0) and flat values."""
    col = table[name].combine_chunks()
    off = col.offsets.to_numpy().astype(np.int64)
    return off - off[0], col.flatten()


def shard_records(traj: pa.Table) -> list[list[Record]]:
    """:func:`row_records` of every row of a trajectories table, read column-wise."""
    ids = traj["episode_id"].to_pylist()
    ins_off, ins = _list_column(traj, "instructions")
    src_off, srcs = _list_column(traj, "source_episode_ids")
    ins_src = ins.field("source_episode_id").to_pylist()
    ins_idx = ins.field("instruction_index").to_pylist()
    src_all = srcs.to_pylist()
    out = []
    for r, eid in enumerate(ids):
        lo, hi = int(ins_off[r]), int(ins_off[r + 1])
        if lo == hi:
            out.append([Record(str(e), 0) for e in (src_all[int(src_off[r]):int(src_off[r + 1])] or [eid])])
            continue
        out.append([Record(str(eid) if ins_src[k] is None else str(ins_src[k]),
                           j if ins_idx[k] is None else int(ins_idx[k])) for j, k in enumerate(range(lo, hi))])
    return out


def chunk_table(traj: pa.Table, cfg: HPACConfig) -> pa.Table:
    """The ``chunks`` table of a trajectories table (columns ``episode_id``, ``source_episode_ids``,
    ``instructions``, ``actions``): the rows :func:`chunk_rows` makes, in the same order, built as
    columns. Each record keeps its own generator, so a row chunks the same in any shard."""
    recs = shard_records(traj)
    act_off, act_vals = _list_column(traj, "actions")
    actions = act_vals.to_numpy(zero_copy_only=False)
    ep: list[str] = []
    task_col: list[str] = []
    src: list[str] = []
    idx: list[int] = []
    row_of: list[int] = []
    task_of: list[bool] = []
    keys_of: dict[str, list[str]] = {t: [] for t in TASKS}
    for r, eid in enumerate(traj["episode_id"].to_pylist()):
        for t in TASKS:
            for rec in (recs[r][:1] if t == "ids" and cfg.ids_per == IdsPer.trajectory else recs[r]):
                ep.append(eid)
                task_col.append(t)
                src.append(rec.source_episode_id)
                idx.append(rec.instruction_index)
                row_of.append(r)
                task_of.append(t == "ids")
                keys_of[t].append(record_key(rec.source_episode_id, rec.instruction_index))
    rows = np.asarray(row_of, dtype=np.int64)
    is_ids = np.asarray(task_of, dtype=bool)
    seeds = np.empty(len(rows), dtype=np.uint64)
    for t, mask in (("vln", ~is_ids), ("ids", is_ids)):
        seeds[mask] = record_seeds(keys_of[t], t, cfg)
    lengths = np.diff(act_off)[rows] if len(rows) else np.zeros(0, dtype=np.int64)
    offsets = np.concatenate(([0], np.cumsum(lengths))).astype(np.int64)
    gather = np.arange(offsets[-1], dtype=np.int64) + np.repeat(act_off[:-1][rows] - offsets[:-1], lengths)
    cols = hpac_batch(actions[gather], offsets, batch_draws(seeds, offsets, cfg.generator), cfg.p, cfg.n,
                      cfg.max_units)
    return pa.Table.from_arrays([pa.array(ep, pa.string()), pa.array(task_col, pa.string()),
                                 pa.array(src, pa.string()), pa.array(idx, pa.int32()),
                                 pa.array(lengths.astype(np.int32), pa.int32()), chunk_list_array(cols)],
                                schema=get_schema("chunks"))


def chunk_list_array(cols: ChunkColumns) -> pa.Array:
    """The ``chunks`` column (list of CHUNK structs) of HPAC columns."""
    subs = pa.StructArray.from_arrays([pa.array(cols.sub_action, pa.int8()), pa.array(cols.sub_count, pa.int8())],
                                      fields=list(SUB_ACTION))
    chunks = pa.StructArray.from_arrays(
        [pa.array(cols.start_step, pa.int32()), pa.array(cols.num_atomic, pa.int32()),
         pa.ListArray.from_arrays(pa.array(cols.sub_offsets, pa.int32()), subs, type=pa.list_(SUB_ACTION))],
        fields=list(CHUNK))
    return pa.ListArray.from_arrays(pa.array(cols.chunk_offsets, pa.int32()), chunks, type=pa.list_(CHUNK))


def chunk_counts(table: pa.Table, episodes: int) -> dict[str, int]:
    """The stage's counts of a shard's chunks table."""
    per = pc.list_value_length(table["chunks"])
    counts = {f"{t}_chunks": int(pc.sum(pc.filter(per, pc.equal(table["task"], t))).as_py() or 0) for t in TASKS}
    counts["episodes"] = episodes
    counts["records"] = int(pc.sum(pc.equal(table["task"], "vln")).as_py() or 0)
    return counts


def chunk_shard(root: Path, shard: int, cfg: HPACConfig,
                table: str = "chunks") -> tuple[dict[str, list[FileRecord]], dict[str, int]]:
    traj = read_shard(root, "trajectories", shard,
                      columns=["episode_id", "source_episode_ids", "instructions", "actions"])
    out = chunk_table(traj, cfg)
    with ShardWriter(root, table, shard, schema_name="chunks") as w:
        w.write(out)
    return {table: w.records}, chunk_counts(out, traj.num_rows)


def run_chunk(root: Path, cfg: HPACConfig, engine: EngineLike = None, *, name: str = "") -> StageResult:
    """Chunk every record of the dataset at ``root`` on ``engine``. ``name`` makes a
    named chunking (stage ``chunk_<name>``, table ``chunks_<name>``) beside the default one, for
    samples configs built with ``chunking=name``."""
    if name and not layout.NAME_RE.match(name):
        raise ConfigError(f"chunking name {name!r}: use lower-case letters, digits and _")
    stage = layout.chunk_stage(name)
    return run_stage(root, stage, cfg, partial(chunk_shard, table=layout.stage_tables(stage)[0]),
                     engine, f"chunk {name}".strip(), upstream=("ingest",))
