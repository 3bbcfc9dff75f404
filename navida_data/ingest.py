"""The ingest stage: stream a source's episodes into episode-aligned trajectory and frame shards.

Episodes are loaded on a process pool in input order and written by one writer, so shard
contents never depend on the number of workers. A shard closes at an episode boundary once it
holds ``max_rows`` frames or ``max_bytes`` of frame data (or ``max_episodes`` episodes); its
progress record (files, input range, rejects, episode ids) is written after its files, so an
interrupted ingest resumes after the last complete shard and ends with the same bytes.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import shutil
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from navida_data import layout
from navida_data.dataset_dir import writing
from navida_data.engine import default_workers, ordered_map, tracked
from navida_data.errors import ConfigError, DatasetError, InputError, NavidaError, TooManyRejects
from navida_data.manifest import load_manifest, save_manifest
from navida_data.schemas import to_table
from navida_data.shards import (
    ShardWriter,
    WriterConfig,
    file_matches,
    remove_shard_files,
    remove_stale_tmp,
    write_bytes_atomic,
    write_json_atomic,
)
from navida_data.sources.base import Episode, Loaded, Source

NOT_COUNTED_AS_REJECTS = frozenset({"filtered_language", "no_motion"})
"""Reject kinds that are selections asked for (e.g. --languages) or not episodes at all (a robot log's
stretch without motion), not bad input: they are listed
in rejects.jsonl so every input episode is accounted for, but not held against
--max-reject-fraction."""


@dataclass(frozen=True)
class IngestConfig:
    """workers: processes loading episodes; strict: fail at the first bad episode;
    max_reject_fraction: fail when more episodes than this are rejected; shard sizes."""

    workers: int = 0
    strict: bool = False
    max_reject_fraction: float = 0.01
    max_episodes: int = 10_000
    writer: WriterConfig = field(default_factory=WriterConfig)

    def __post_init__(self) -> None:
        if not 0.0 <= self.max_reject_fraction <= 1.0:
            raise ConfigError(f"--max-reject-fraction must be in [0, 1], got {self.max_reject_fraction}")
        if self.max_episodes < 1:
            raise ConfigError(f"max_episodes must be >= 1, got {self.max_episodes}")

    def resolved_workers(self) -> int:
        return self.workers if self.workers > 0 else default_workers()


@dataclass
class IngestResult:
    input_episodes: int
    ingested: int
    rejected: int
    num_shards: int
    frames: int
    rejects: list[dict[str, Any]]
    reason_counts: dict[str, int]
    resumed_shards: int = 0
    trajectories_without_frames: int = 0


def _key(source: Source, cfg: IngestConfig) -> str:
    doc = {"source": source.config(), "inputs": source.fingerprints(), "writer": asdict(cfg.writer),
           "max_episodes": cfg.max_episodes}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]


def _load(args: tuple[Source, Any]) -> Loaded:
    source, task = args
    try:
        res = source.load(task)
    except InputError as e:
        return Loaded(None, [e], 1)
    if isinstance(res, Episode):
        return Loaded(res, [], len(res.row["source_episode_ids"]))
    return res


class _ShardState:
    def __init__(self, root: Path, shard: int, input_start: int, wcfg: WriterConfig) -> None:
        self.root, self.shard, self.input_start = root, shard, input_start
        self.input_end = input_start
        for t in layout.STAGE_TABLES["ingest"]:
            remove_shard_files(root, t, shard)
        self.frames = ShardWriter(root, "frames", shard, WriterConfig(
            max_rows=2**62, max_bytes=2**62, row_group_bytes=wcfg.row_group_bytes))
        self.rows: list[dict[str, Any]] = []
        self.rejects: list[dict[str, Any]] = []
        self.entries = 0
        self.input_entries = 0
        self.frame_rows = 0
        self.frame_bytes = 0

    def add(self, ep: Episode) -> None:
        self.rows.append(ep.row)
        if ep.frames:
            cols: dict[str, list[Any]] = {
                "episode_id": [ep.episode_id] * len(ep.frames), "step": [f.step for f in ep.frames],
                "image": [f.image for f in ep.frames], "format": [f.format for f in ep.frames],
                "width": [f.width for f in ep.frames], "height": [f.height for f in ep.frames]}
            self.frames.write(to_table(cols, "frames"))
            self.frame_rows += len(ep.frames)
            self.frame_bytes += sum(len(f.image) for f in ep.frames)

    def full(self, cfg: IngestConfig) -> bool:
        return (len(self.rows) >= cfg.max_episodes or self.frame_rows >= cfg.writer.max_rows
                or self.frame_bytes >= cfg.writer.max_bytes)

    def close(self, key: str) -> dict[str, Any]:
        frames = self.frames.close()
        with ShardWriter(self.root, "trajectories", self.shard, WriterConfig(max_rows=2**62, max_bytes=2**62)) as w:
            w.write(to_table(self.rows, "trajectories"))
        record = {"key": key, "shard": self.shard, "input_start": self.input_start, "input_end": self.input_end,
                  "episodes": [r["episode_id"] for r in self.rows], "frames_rows": self.frame_rows,
                  "entries": self.entries, "input_entries": self.input_entries,
                  "rejects": self.rejects, "frameless": sum(1 for r in self.rows if r["num_frames"] == 0),
                  "files": {"trajectories": [f.to_dict() for f in w.records],
                            "frames": [f.to_dict() for f in frames]}}
        write_json_atomic(layout.progress_path(self.root, "ingest", self.shard), record)
        return record

    def abort(self) -> None:
        self.frames.abort()


def _valid_record(root: Path, rec: dict[str, Any], key: str) -> bool:
    if rec.get("key") != key:
        return False
    return all(file_matches(root, f) for files in rec["files"].values() for f in files)


def _resume_records(root: Path, key: str) -> list[dict[str, Any]]:
    out = []
    for k in itertools.count():
        p = layout.progress_path(root, "ingest", k)
        if not p.exists():
            break
        try:
            rec = json.loads(p.read_text())
        except json.JSONDecodeError:
            break
        if not _valid_record(root, rec, key):
            break
        out.append(rec)
    return out


def _changes(old: dict[str, Any], source: Source, cfg: IngestConfig) -> list[str]:
    """What differs between a recorded ingest stage and this one (for the refusal message)."""
    def flat(doc: Any, prefix: str) -> dict[str, Any]:
        if isinstance(doc, dict):
            return {k: v for key, val in doc.items() for k, v in flat(val, f"{prefix}.{key}").items()}
        return {prefix: doc}

    before = {**flat(old.get("source", {}), "source"), **flat(old.get("inputs", {}), "input"),
              **flat(old.get("config", {}).get("writer", {}), "shards"),
              "shards.max_episodes": old.get("config", {}).get("max_episodes")}
    after = {**flat(source.config(), "source"), **flat(source.fingerprints(), "input"),
             **flat(asdict(cfg.writer), "shards"), "shards.max_episodes": cfg.max_episodes}
    out = []
    for k in sorted(set(before) | set(after)):
        if before.get(k) != after.get(k):
            out.append(f"{k} changed (the file's contents)" if k.startswith("input.")
                       else f"{k} {before.get(k)!r} -> {after.get(k)!r}")
    return out or ["the ingest key changed"]


def run_ingest(source: Source, root: Path, cfg: IngestConfig, overwrite: bool = False) -> IngestResult:
    """Ingest ``source`` into ``root``; resumes an interrupted ingest of the same input and config.

    ``root`` must be new, empty or a dataset; the whole ingest holds the dataset's writer lock (see
    :mod:`navida_data.dataset_dir`). ``overwrite`` replaces what the dataset owns.
    """
    with writing(root, overwrite):
        return _ingest_locked(source, root, cfg)


def _ingest_locked(source: Source, root: Path, cfg: IngestConfig) -> IngestResult:
    key = _key(source, cfg)
    m = load_manifest(root, required=False)
    old = m["stages"].get("ingest")
    if old and old.get("key") != key:
        stages = [s for s in layout.STAGES if s in m["stages"]]
        raise DatasetError(f"{root} holds a dataset ingested from another input or config "
                           f"({'; '.join(_changes(old, source, cfg))}); replacing it removes its stages "
                           f"{', '.join(stages)}: pass --overwrite to do that, or choose another --out")
    remove_stale_tmp(root, layout.STAGE_TABLES["ingest"])
    done = _resume_records(root, key)
    # anything after the resumable prefix is stale
    for stale in sorted((root / layout.PROGRESS_DIR / "ingest").glob("shard-*.json"))[len(done):]:
        stale.unlink()
    start = done[-1]["input_end"] if done else 0
    records = list(done)
    seen: set[str] = {e for r in done for e in r["episodes"]}
    tasks: Iterator[Any] = itertools.islice(source.iter_tasks(), start, None)
    total = source.count()
    state = _ShardState(root, len(records), start, cfg.writer)
    results = ordered_map(_load, ((source, t) for t in tasks), cfg.resolved_workers())
    n_input = start
    try:
        for res in tracked(results, f"ingest {source.name}", None if total is None else total - start):
            ep = res.episode
            rejects = list(res.rejects)
            if ep is not None and ep.episode_id in seen:
                rejects += [InputError(ep.origin or source.name, f"duplicate episode id {ep.episode_id!r}", sid,
                                       kind="duplicate") for sid in ep.row["source_episode_ids"]]
                ep = None
            kept = len(ep.row["source_episode_ids"]) if ep is not None else 0
            if kept + len(rejects) != res.entries:  # pragma: no cover - a source bug, never bad input
                raise NavidaError(f"source {source.name} accounted for {kept} + {len(rejects)} of {res.entries} "
                                  f"input episodes in task {n_input}")
            if rejects and cfg.strict:
                raise rejects[0]
            if ep is not None:
                if state.full(cfg) and state.rows:
                    records.append(state.close(key))
                    state = _ShardState(root, len(records), n_input, cfg.writer)
                seen.add(ep.episode_id)
                state.add(ep)
                state.entries += kept
            state.rejects.extend({"input_index": n_input, **e.to_record()} for e in rejects)
            state.input_entries += res.entries
            n_input += 1
            state.input_end = n_input
    except BaseException:
        state.abort()
        raise
    if state.rows or state.rejects or not records:
        records.append(state.close(key))
    else:
        state.abort()
    return _finish(root, source, cfg, key, records, m, resumed=len(done))


def _finish(root: Path, source: Source, cfg: IngestConfig, key: str, records: list[dict[str, Any]],
            m: dict[str, Any], resumed: int) -> IngestResult:
    rejects = [r for rec in records for r in rec["rejects"]]
    write_bytes_atomic(root / layout.REJECTS, "".join(json.dumps(r, sort_keys=True) + "\n" for r in rejects).encode())
    ingested = sum(r["entries"] for r in records)
    n_input = sum(r["input_entries"] for r in records)
    counted = [r for r in rejects if r["kind"] not in NOT_COUNTED_AS_REJECTS]
    reasons: dict[str, int] = {}
    for r in rejects:
        reasons[r["kind"]] = reasons.get(r["kind"], 0) + 1
    result = IngestResult(n_input, ingested, len(rejects), len(records),
                          sum(r["frames_rows"] for r in records), rejects, reasons, resumed,
                          sum(r.get("frameless", 0) for r in records))
    if n_input != ingested + len(rejects):  # pragma: no cover - an internal invariant
        raise NavidaError(f"ingest counts do not add up: {n_input} != {ingested} + {len(rejects)}")
    frames_expected = bool(result.frames) or "missing_frames" in reasons
    exceeded = n_input > 0 and len(counted) / n_input > cfg.max_reject_fraction
    # stages built on this very ingest (same key) stay; anything else downstream is stale
    kept = {s: st for s, st in m["stages"].items()
            if s != "ingest" and st.get("upstream", {}).get("ingest") == key}
    m["stages"] = {**kept, "ingest": {
        "complete": not exceeded, "key": key, "source": source.config(), "inputs": source.fingerprints(),
        "config": {"max_episodes": cfg.max_episodes, "writer": asdict(cfg.writer),
                   "max_reject_fraction": cfg.max_reject_fraction, "strict": cfg.strict},
        "num_shards": len(records),
        "counts": {"input_episodes": n_input, "ingested": ingested, "rejected": len(rejects),
                   "trajectories": sum(len(r["episodes"]) for r in records),
                   "annotated_with_frames": n_input - reasons.get("missing_frames", 0) if frames_expected else 0,
                   "frames": result.frames, "trajectories_without_frames": result.trajectories_without_frames,
                   "rejects_by_kind": dict(sorted(reasons.items()))},
        "files": {t: [f for rec in records for f in rec["files"][t]] for t in layout.STAGE_TABLES["ingest"]},
    }}
    for stage in layout.DOWNSTREAM["ingest"]:
        if stage in kept:
            continue
        for t in layout.STAGE_TABLES[stage]:
            shutil.rmtree(root / t, ignore_errors=True)
        shutil.rmtree(root / layout.PROGRESS_DIR / stage, ignore_errors=True)
    save_manifest(root, m)
    if exceeded:
        raise TooManyRejects(len(counted), n_input, cfg.max_reject_fraction, str(root / layout.REJECTS))
    return result

