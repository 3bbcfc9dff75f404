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
from typing import Any

import numpy as np
import pyarrow as pa

from navida_data.core.hpac import (
    TASKS,
    Chunk,
    ChunkColumns,
    HPACConfig,
    IdsPer,
    batch_draws,
    chunk_episode,
    hpac_batch,
    stable_seeds,
)
from navida_data.core.records import Record, row_records
from navida_data.engine import EngineLike
from navida_data.errors import ConfigError
from navida_data.stages.runner import StageSpec, run_stages
from navida_data.storage import layout
from navida_data.storage.model import StageResult
from navida_data.storage.schemas import CHUNK, SUB_ACTION, get_schema
from navida_data.storage.shards import FileRecord, ShardWriter, read_shard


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
    values = col.values.slice(off[0], off[-1] - off[0]) if not col.null_count else col.flatten()
    return off - off[0], values


_NUMPY: dict[pa.DataType, type[np.integer[Any]]] = {pa.int8(): np.int8, pa.int32(): np.int32}


def _ints(a: Any, t: pa.DataType) -> pa.Array:
    """An Arrow integer array of ``a`` from its buffer (``pa.array`` of a numpy array imports ``numpy.ma``);
    values out of the type's range go to ``pa.array``, which refuses them."""
    a, dtype = np.asarray(a), _NUMPY[t]
    if a.size and a.dtype != dtype and (a.min() < np.iinfo(dtype).min or a.max() > np.iinfo(dtype).max):
        return pa.array(a, t)
    a = np.ascontiguousarray(a, dtype=dtype)
    return pa.Array.from_buffers(t, len(a), [None, pa.py_buffer(a)])


def _strings(a: pa.Array, pick: np.ndarray | None = None) -> pa.Array:
    """A string array of ``a`` (its items at ``pick``), built in Python: ``Array.take`` and ``cast``
    go through pyarrow.compute, whose import (about 0.2 s of CPU) costs more than these columns."""
    items = a.to_pylist()
    return pa.array(items if pick is None else [items[i] for i in pick.tolist()], pa.string())


def _shard_records(traj: pa.Table) -> tuple[np.ndarray, pa.Array, np.ndarray]:
    """:func:`row_records` of every row of a trajectories table, as columns: the records' row
    offsets, their ``source_episode_id`` (strings) and ``instruction_index`` (int32)."""
    eid = traj["episode_id"].combine_chunks()
    rows = len(eid)
    ins_off, ins = _list_column(traj, "instructions")
    src_off, srcs = _list_column(traj, "source_episode_ids")
    n_ins, n_src = np.diff(ins_off), np.diff(src_off)
    # an instruction's record; a null field falls back to the row's episode id / its position
    ins_row = np.repeat(np.arange(rows), n_ins)
    ins_src = ins.field("source_episode_id")
    if ins_src.null_count:
        eids = eid.to_pylist()
        ins_src = pa.array([eids[r] if x is None else x for x, r in zip(ins_src.to_pylist(), ins_row.tolist())],
                           pa.string())
    ins_idx = ins.field("instruction_index")
    pos = np.arange(len(ins), dtype=np.int32) - ins_off[:-1][ins_row].astype(np.int32)
    if ins_idx.null_count:
        ins_idx = np.array([p if v is None else v for v, p in zip(ins_idx.to_pylist(), pos.tolist())], np.int32)
    else:
        ins_idx = ins_idx.to_numpy().astype(np.int32)
    # candidates: instructions, then source episode ids (index 0), then the row's episode id (index 0)
    src_all = pa.concat_arrays([x if x.type == pa.string() else _strings(x) for x in (ins_src, srcs, eid)])
    idx_all = np.concatenate([ins_idx, np.zeros(len(srcs) + rows, dtype=np.int32)])
    count = np.where(n_ins > 0, n_ins, np.maximum(n_src, 1))
    base = np.where(n_ins > 0, ins_off[:-1],
                    np.where(n_src > 0, len(ins) + src_off[:-1], len(ins) + len(srcs) + np.arange(rows)))
    rec_off = np.concatenate(([0], np.cumsum(count))).astype(np.int64)
    pick = np.repeat(base - rec_off[:-1], count) + np.arange(rec_off[-1], dtype=np.int64)
    return rec_off, _strings(src_all, pick), idx_all[pick]


def chunk_table(traj: pa.Table, cfg: HPACConfig) -> pa.Table:
    """The ``chunks`` table of a trajectories table (columns ``episode_id``, ``source_episode_ids``,
    ``instructions``, ``actions``): the rows :func:`chunk_rows` makes, in the same order, built as
    columns. Each record keeps its own generator, so a row chunks the same in any shard."""
    rec_off, rec_src, rec_idx = _shard_records(traj)
    act_off, act_vals = _list_column(traj, "actions")
    actions = act_vals.to_numpy(zero_copy_only=False)
    # output rows: per trajectory row, its VLN records, then its IDS records (all, or the first)
    n_rec = np.diff(rec_off)
    n_ids = np.minimum(n_rec, 1) if cfg.ids_per == IdsPer.trajectory else n_rec
    per_row = n_rec + n_ids
    out_off = np.concatenate(([0], np.cumsum(per_row))).astype(np.int64)
    rows = np.repeat(np.arange(len(n_rec), dtype=np.int64), per_row)
    q = np.arange(out_off[-1], dtype=np.int64) - out_off[:-1][rows]
    is_ids = q >= n_rec[rows]
    rec = rec_off[:-1][rows] + np.where(is_ids, q - n_rec[rows], q)
    src = _strings(rec_src, rec)
    idx = rec_idx[rec]
    # pyarrow.compute would cost more to import (about 0.2 s of CPU) than these columns take in Python
    task = pa.array(np.where(is_ids, "ids", "vln").tolist(), pa.string())
    prefix = (f"{cfg.seed}\x1f{cfg.draw_task('vln')}\x1f", f"{cfg.seed}\x1f{cfg.draw_task('ids')}\x1f")
    seeds = stable_seeds([f"{prefix[t]}{s}\x1f{i}".encode() for t, s, i in zip(is_ids.tolist(), src.to_pylist(),
                                                                            idx.tolist())])
    lengths = np.diff(act_off)[rows]
    offsets = np.concatenate(([0], np.cumsum(lengths))).astype(np.int64)
    gather = np.arange(offsets[-1], dtype=np.int64) + np.repeat(act_off[:-1][rows] - offsets[:-1], lengths)
    cols = hpac_batch(actions[gather], offsets, batch_draws(seeds, offsets, cfg.generator), cfg.p, cfg.n,
                      cfg.max_units)
    return pa.Table.from_arrays([_strings(traj["episode_id"].combine_chunks(), rows),
                                 task, src, _ints(idx, pa.int32()), _ints(lengths, pa.int32()),
                                 chunk_list_array(cols)], schema=get_schema("chunks"))


def chunk_list_array(cols: ChunkColumns) -> pa.Array:
    """The ``chunks`` column (list of CHUNK structs) of HPAC columns."""
    subs = pa.StructArray.from_arrays([_ints(cols.sub_action, pa.int8()), _ints(cols.sub_count, pa.int8())],
                                      fields=list(SUB_ACTION))
    chunks = pa.StructArray.from_arrays(
        [_ints(cols.start_step, pa.int32()), _ints(cols.num_atomic, pa.int32()),
         pa.ListArray.from_arrays(_ints(cols.sub_offsets, pa.int32()), subs, type=pa.list_(SUB_ACTION))],
        fields=list(CHUNK))
    return pa.ListArray.from_arrays(_ints(cols.chunk_offsets, pa.int32()), chunks, type=pa.list_(CHUNK))


def chunk_counts(table: pa.Table, episodes: int) -> dict[str, int]:
    """The stage's counts of a shard's chunks table."""
    per = np.diff(table["chunks"].combine_chunks().offsets.to_numpy()) if table.num_rows else np.zeros(0, np.int64)
    task = np.array(table["task"].to_pylist(), dtype=object)
    counts = {f"{t}_chunks": int(per[task == t].sum()) for t in TASKS}
    counts["episodes"] = episodes
    counts["records"] = int((task == "vln").sum())
    return counts


def chunk_shard(root: Path, shard: int, cfg: HPACConfig,
                table: str = "chunks") -> tuple[dict[str, list[FileRecord]], dict[str, int]]:
    traj = read_shard(root, "trajectories", shard,
                      columns=["episode_id", "source_episode_ids", "instructions", "actions"])
    out = chunk_table(traj, cfg)
    with ShardWriter(root, table, shard, schema_name="chunks") as w:
        w.write(out)
    return {table: w.records}, chunk_counts(out, traj.num_rows)


def chunk_spec(cfg: HPACConfig, name: str = "") -> StageSpec:
    """The chunk stage as :func:`~navida_data.stages.runner.run_stages` runs it; ``name`` makes a named
    chunking (stage ``chunk_<name>``, table ``chunks_<name>``) beside the default one, for samples
    configs built with ``chunking=name``."""
    if name and not layout.NAME_RE.match(name):
        raise ConfigError(f"chunking name {name!r}: use lower-case letters, digits and _")
    stage = layout.chunk_stage(name)
    return StageSpec(stage, cfg, partial(chunk_shard, table=layout.stage_tables(stage)[0]), ("ingest",),
                     f"chunk {name}".strip())


def run_chunk(root: Path, cfg: HPACConfig, engine: EngineLike = None, *, name: str = "") -> StageResult:
    """Chunk every record of the dataset at ``root`` on ``engine`` (``name``: see :func:`chunk_spec`)."""
    spec = chunk_spec(cfg, name)
    return run_stages(root, [spec], engine)[spec.stage]
