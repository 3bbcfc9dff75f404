"""Shared parts of the sample builders: shard inputs, frame lookup, and the shard's sample columns.

A sample stage gathers a shard's samples as columns (:class:`SampleColumns`: a list per column, the
list columns flat) and writes them in batches of episodes, each episode's rows as one write, so the
shard files are the same as writing one table per episode.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pyarrow as pa

from navida_data.core.actions import Units
from navida_data.core.grammar import Style, SubAction, render
from navida_data.errors import DatasetError
from navida_data.storage import columns
from navida_data.storage.manifest import load_manifest
from navida_data.storage.schemas import get_schema, to_table
from navida_data.storage.shards import ShardWriter, WriterConfig, read_shard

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
                ) -> tuple[list[dict[str, Any]], dict[str, list[dict[str, Any]]], int]:
    """The shard's trajectory rows and, per row, its ``task`` chunk rows (one per record chunked,
    in record order); and how many trajectories were left out for having no frames: in a mixture
    an input without frames (VLN-CE episodes with no renders) gives no samples, counted; in a
    dataset of one source a trajectory without frames is an error naming the fix."""
    mixture = load_manifest(root)["stages"]["ingest"].get("source", {}).get("source") == "mixture"
    frameless = 0
    traj = read_shard(root, "trajectories", shard, columns=[
        "episode_id", "source", "split", "trajectory_id", "source_episode_ids", "instructions", "num_frames",
        "actions", "forward_m", "turn_deg"]).to_pylist()
    by_ep: dict[str, list[dict[str, Any]]] = {}
    for c in chunk_rows(read_shard(root, chunks_table, shard), task):
        by_ep.setdefault(c["episode_id"], []).append(c)
    if mixture:
        frameless = sum(1 for row in traj if row["num_frames"] == 0)
        traj = [row for row in traj if row["num_frames"] > 0]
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
    return traj, by_ep, frameless


def chunk_rows(chunks: pa.Table, task: str) -> list[dict[str, Any]]:
    """The ``task`` rows of a chunks table as dicts, their ``chunks`` as dicts of ``start_step``,
    ``num_atomic`` and ``subs`` (the (action, count) pairs, as :func:`chunk_subs` gives them), read from
    the columns' buffers: ``to_pylist`` of the nested sub-action structs cost a sample command 45 ms a
    1,000-episode shard, more than its sample loop."""
    wanted = [i for lo, hi in _runs(chunks.column("task").to_pylist(), task) for i in range(lo, hi)]
    if not wanted:
        return []
    lists = chunks.column("chunks").combine_chunks()
    offsets = lists.offsets.to_numpy().tolist()          # absolute indices into lists.values
    start, num, subs = lists.values.flatten()
    start_l, num_l = start.to_numpy().tolist(), num.to_numpy().tolist()
    sub_offsets = subs.offsets.to_numpy().tolist()
    action, count = subs.values.flatten()
    action_l, count_l = action.to_numpy().tolist(), count.to_numpy().tolist()
    seen: dict[tuple[tuple[int, int], ...], tuple[tuple[int, int], ...]] = {}
    names = [n for n in chunks.column_names if n != "chunks"]
    cols = {n: chunks.column(n).to_pylist() for n in names}
    out = []
    for i in wanted:
        row: dict[str, Any] = {n: cols[n][i] for n in names}
        items = []
        for k in range(offsets[i], offsets[i + 1]):
            lo, hi = sub_offsets[k], sub_offsets[k + 1]
            pairs = tuple(zip(action_l[lo:hi], count_l[lo:hi]))
            items.append({"start_step": start_l[k], "num_atomic": num_l[k], "subs": seen.setdefault(pairs, pairs)})
        row["chunks"] = items
        out.append(row)
    return out


def _runs(values: list[Any], wanted: Any) -> list[tuple[int, int]]:
    """The [lo, hi) ranges of consecutive items equal to ``wanted``."""
    out: list[tuple[int, int]] = []
    lo = None
    for i, v in enumerate(values):
        if v == wanted and lo is None:
            lo = i
        elif v != wanted and lo is not None:
            out.append((lo, i))
            lo = None
    if lo is not None:
        out.append((lo, len(values)))
    return out


def subs_of(chunk: dict[str, Any]) -> list[SubAction]:
    return [SubAction(a, c) for a, c in chunk_subs(chunk)]


def target_fields(chunk: dict[str, Any], units: Units, style: Style) -> dict[str, Any]:
    subs = subs_of(chunk)
    return {"target_text": render(subs, units, style),
            "target": [{"action": s.action, "count": s.count} for s in subs]}


@lru_cache(maxsize=65536)
def target_text(subs: tuple[tuple[int, int], ...], forward_m: float, turn_deg: float, style: Style) -> str:
    """:func:`render` of a chunk's (action, count) pairs, cached: a dataset has few distinct chunks."""
    return render([SubAction(a, c) for a, c in subs], Units(forward_m, turn_deg), style)


def chunk_subs(chunk: dict[str, Any]) -> tuple[tuple[int, int], ...]:
    """A chunk's (action, count) pairs: its ``subs`` as :func:`chunk_rows` reads them, or from its
    ``sub_actions`` structs (a chunk row as ``to_pylist`` or :func:`~navida_data.core.hpac.chunk_to_dict` gives it)."""
    subs = chunk.get("subs")
    if subs is not None:
        return subs  # type: ignore[no-any-return]
    return tuple((int(s["action"]), int(s["count"])) for s in chunk["sub_actions"])


@lru_cache(maxsize=65536)
def _unzip(subs: tuple[tuple[int, int], ...]) -> tuple[tuple[int, ...], tuple[int, ...]]:
    return tuple(a for a, _ in subs), tuple(c for _, c in subs)


class SampleColumns:
    """One shard's samples of schema ``schema_name`` as columns, written to ``writer`` in batches
    of whole episodes (one write per episode, as a table per episode would be).

    Scalar columns are lists in :attr:`cols`; the list columns are flat: ``target`` (sub-actions),
    ``frames`` (frame references), ``history_steps`` and ``images``, each as row lengths and item
    columns. A batch is written once it holds ``batch_rows`` samples or ``batch_bytes`` of images.
    """

    LISTS = ("target", "frames", "history_steps", "images")

    def __init__(self, schema_name: str, writer: ShardWriter | None = None, batch_rows: int = 16384,
                 batch_bytes: int = 64 * 2**20) -> None:
        self.schema_name, self.schema, self.writer = schema_name, get_schema(schema_name), writer
        # images held at once: no more than the writer's row group (the dataset's row_group_bytes)
        self.batch_rows = batch_rows
        self.batch_bytes = min(batch_bytes, writer.cfg.row_group_bytes) if writer is not None else batch_bytes
        self.names = [f.name for f in self.schema if f.name not in self.LISTS]
        self.rows = 0
        self._reset()

    def _reset(self) -> None:
        self.cols: dict[str, list[Any]] = {n: [] for n in self.names}
        self.target_len: list[int] = []
        self.target_action: list[int] = []
        self.target_count: list[int] = []
        self.frames_len: list[int] = []
        self.frames_episode: list[str] = []
        self.frames_step: list[int] = []
        self.history_len: list[int] = []
        self.history: list[int] = []
        self.images_len: list[int] = []
        self.images_bytes: list[bytes] = []
        self.images_path: list[str] = []
        self.image_bytes = 0
        self.episode_rows: list[int] = []
        self._episode_start = 0

    def add_target(self, subs: tuple[tuple[int, int], ...]) -> None:
        actions, counts = _unzip(subs)
        self.target_len.append(len(subs))
        self.target_action.extend(actions)
        self.target_count.extend(counts)

    def add_frames(self, episode_id: str, steps: list[int]) -> None:
        self.frames_len.append(len(steps))
        self.frames_episode.extend([episode_id] * len(steps))
        self.frames_step.extend(steps)

    def add_images(self, images: list[bytes], paths: list[str]) -> None:
        self.images_len.append(len(images))
        self.images_bytes.extend(images)
        self.images_path.extend(paths)
        self.image_bytes += sum(map(len, images))

    def __len__(self) -> int:
        return len(self.cols["sample_id"])

    def end_episode(self) -> None:
        """Close the current episode's rows; write the batch when it is full."""
        n = len(self) - self._episode_start
        self.episode_rows.append(n)
        self._episode_start = len(self)
        if len(self) >= self.batch_rows or self.image_bytes >= self.batch_bytes:
            self.flush()

    def columns(self) -> dict[str, Any]:
        out: dict[str, Any] = dict(self.cols)
        out["target"] = columns.Flat(self.target_len, {"action": self.target_action, "count": self.target_count})
        out["frames"] = columns.Flat(self.frames_len, {"episode_id": self.frames_episode, "step": self.frames_step})
        out["history_steps"] = columns.Flat(self.history_len, self.history)
        out["images"] = columns.Flat(self.images_len, {"bytes": self.images_bytes, "path": self.images_path})
        return {f.name: out[f.name] for f in self.schema}

    def table(self) -> pa.Table:
        """The gathered rows as a table of the schema (built from buffers; pyarrow's own conversion,
        with its errors, for values the buffer builder does not take, such as a None)."""
        cols = self.columns()
        t = columns.table(cols, self.schema)
        return t if t is not None else to_table({k: columns.pylist(v) for k, v in cols.items()}, self.schema_name)

    def row_dicts(self) -> list[dict[str, Any]]:
        """The gathered rows as dicts (for the pure per-row functions and their tests)."""
        return columns.rows(self.columns())

    def flush(self) -> None:
        if self.writer is None or not len(self):
            self.episode_rows = []
            return
        t = self.table()
        counts = [n for n in self.episode_rows if n]
        sizes: list[int] | list[None] = columns.slice_nbytes(t, counts) or [None] * len(counts)
        off = 0
        for n, size in zip(counts, sizes):
            self.writer.write(t.slice(off, n), size)
            off += n
        self.rows += len(self)
        self._reset()


def shard_frames(root: Path, shard: int) -> ShardFrames:
    """The frames of one shard, read by row group (imported here: only ``--embed-images`` needs the
    reader and its OpenCV)."""
    from navida_data.reader import ShardFrames

    return ShardFrames(root, shard, None)


def embed_images(out: SampleColumns, row: int, item: int, frames: ShardFrames) -> None:
    """Add the ``images`` (Hugging Face ``Image`` structs) of the samples gathered since row ``row``
    (their frame references start at item ``item``) from the shard's frames."""
    eps, steps = out.frames_episode, out.frames_step
    for i in range(row, len(out)):
        n = out.frames_len[i]
        refs = [{"episode_id": eps[j], "step": steps[j]} for j in range(item, item + n)]
        paths = [f"{r['episode_id']}/frame_{r['step']}" for r in refs]
        out.add_images(frames.get(refs, out.cols["sample_id"][i]), paths)
        item += n


def dump_config(cfg: SampleConfig) -> str:
    return json.dumps({"embed_images": cfg.embed_images, "style": cfg.style.value})
