"""The ingest stage: a source's episodes into episode-aligned trajectory and frame shards.

Planning (in the main process, a pass over the annotations and the frame directories' listings)
gives the tasks in input order; :func:`plan_shards` assigns them to shards, closing a shard at a
task boundary once it holds its even share of its split's episodes (the fewest shards of at most
``max_episodes``: 1,800 give 900 + 900), or, where the source knows its frame files before loading
them, ``max_rows`` frames or ``max_bytes`` of frame files. Each shard is then one job
of the one stage runner (:mod:`navida_data.stages.runner`: ingest supplies its key, the hash of its
identity, its jobs and its reduce, :func:`_finish`): it loads its own episodes and writes its own
trajectories and frames files, then the runner its progress record, so frame bytes never travel
between processes and the shards are the same whatever the engine or the number of workers.
Rejects and counts are reduced from the shards' records in shard order. An interrupted ingest
resumes: a shard whose record matches is kept; a changed input, frame directory or config is
refused, naming what changed.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa

from navida_data.core.options import option
from navida_data.engine import EngineLike, make_engine
from navida_data.errors import ConfigError, DatasetError, InputError, NavidaError, TooManyRejects
from navida_data.sources.base import Episode, Loaded, Source, TaskSize, input_position
from navida_data.sources.images import single_threaded_cv2
from navida_data.sources.mixture import MixtureSource
from navida_data.stages.runner import Job, clear_stale, publish, run_jobs, stage_key
from navida_data.storage import columns, layout, safefs
from navida_data.storage.dataset_dir import writing
from navida_data.storage.layout import DEFAULT_SHARD_EPISODES
from navida_data.storage.manifest import load_manifest, new_manifest
from navida_data.storage.model import IngestPlan, IngestShardRecord, Manifest, RejectRecord, StageEntry, TrajectoryRow
from navida_data.storage.schemas import get_schema, image_structs, to_table
from navida_data.storage.shards import (
    FileRecord,
    ShardWriter,
    WriterConfig,
    remove_stale_tmp,
    write_bytes_atomic,
    write_json_atomic,
)
from navida_data.storage.state import load_plan
from navida_data.words import plural

FILTERED = frozenset({"filtered_language", "filtered_min_actions", "no_motion"})
"""Reject kinds of input episodes that a filter of the source's config left out on purpose."""
NOT_COUNTED_AS_REJECTS = FILTERED | {"frames_not_released"}
"""Reject kinds that are selections asked for (--languages, --min-actions), known properties of
released data (a StreamVLN entry whose frame folder was never shipped) or not episodes at all (a
robot log's stretch without motion), not bad input: they are listed
in rejects.jsonl so every input episode is accounted for, but not held against
--max-reject-fraction."""

PLAN_FILE = "plan.json"


@dataclass(frozen=True)
class IngestConfig:
    """strict: fail at the first bad episode; max_reject_fraction: fail when more episodes than
    this are rejected; max_episodes and writer: shard sizes. Each field is an option declared once
    (:mod:`navida_data.core.options`): the pipeline's ``[ingest]`` / ``[ingest.shards]`` keys and the
    ``ingest`` subcommands' options come from it. Where the shard jobs run is not part of the config:
    every stage takes an engine (see :func:`navida_data.engine.make_engine`)."""

    strict: bool = option(False, help="Fail at the first bad episode.")
    max_reject_fraction: float = option(0.01, ge=0.0, le=1.0,
                                        help="Fail when more than this fraction of episodes is rejected.")
    max_episodes: int = option(DEFAULT_SHARD_EPISODES, ge=1, table="shards", flags=("--shard-episodes",),
                               help="Episodes per shard at most (each split in the fewest such shards, as "
                                    "equal as episodes allow).")
    writer: WriterConfig = option(default_factory=WriterConfig, group=True)

    def __post_init__(self) -> None:
        if not 0.0 <= self.max_reject_fraction <= 1.0:
            raise ConfigError(f"--max-reject-fraction must be in [0, 1], got {self.max_reject_fraction}")
        if self.max_episodes < 1:
            raise ConfigError(f"max_episodes must be >= 1, got {self.max_episodes}")


@dataclass
class IngestResult:
    input_episodes: int
    ingested: int
    rejected: int
    num_shards: int
    frames: int
    rejects: list[RejectRecord]
    reason_counts: dict[str, int]
    resumed_shards: int = 0
    trajectories_without_frames: int = 0


def _runs(sizes: Sequence[TaskSize]) -> list[range]:
    """The tasks in runs of one split (a task of no split, None, joins the run it falls in)."""
    out: list[range] = []
    start = 0
    split: str | None = None
    for i, s in enumerate(sizes):
        if s.split is not None and split is not None and s.split != split:
            out.append(range(start, i))
            start, split = i, None
        if s.episodes and s.split is not None:
            split = s.split
    out.append(range(start, len(sizes)))
    return out


def even_sizes(episodes: int, max_episodes: int) -> list[int]:
    """The episodes of each shard when ``episodes`` go into the fewest shards of at most
    ``max_episodes``, as even as episodes allow: 1,800 at 1,000 at most give [900, 900], not
    [1000, 800]; 16 at 3 give [3, 3, 3, 3, 2, 2]."""
    if episodes <= max_episodes:
        return [max_episodes]  # one shard (a run of rejects only: none)
    k = -(-episodes // max_episodes)
    q, r = divmod(episodes, k)
    return [q + 1] * r + [q] * (k - r)


def plan_shards(sizes: Sequence[TaskSize], max_episodes: int, max_bytes: int | None = None,
                max_frames: int | None = None) -> list[range]:
    """Assign tasks (in input order) to shards: consecutive task ranges covering every task.

    Each run of one split's tasks is cut into the fewest shards of at most ``max_episodes`` episodes,
    as even as episodes allow (:func:`even_sizes`: equal shards keep every worker busy to the end). A
    shard closes before a task once it holds its share of its run's episodes, or ``max_frames``
    frames, or ``max_bytes`` of frame files (the last two only count where a task's size is known;
    the shards after one they close take the shares that are left), or when the task is of another
    split than the shard's episodes (so each shard holds one split and the card can map every split
    to its own files). A shard never closes before it holds an episode, so rejects known at planning
    join the next episode's shard. No tasks give one empty shard.
    """
    if max_episodes < 1:
        raise ValueError("max_episodes must be >= 1")
    run_of = [0] * len(sizes)
    shares: list[list[int]] = []
    for n, run in enumerate(_runs(sizes)):
        shares.append(even_sizes(sum(sizes[i].episodes for i in run), max_episodes))
        for i in run:
            run_of[i] = n
    out: list[range] = []
    start = episodes = frames = nbytes = nth = 0
    split: str | None = None
    for i, s in enumerate(sizes):
        share = shares[run_of[start]]
        full = (episodes >= share[min(nth, len(share) - 1)]
                or (max_frames is not None and frames >= max_frames)
                or (max_bytes is not None and nbytes >= max_bytes)
                or (s.split is not None and split is not None and s.split != split))
        if episodes and full and s.episodes:
            out.append(range(start, i))
            nth = nth + 1 if run_of[i] == run_of[start] else 0
            start, episodes, frames, nbytes, split = i, 0, 0, 0, None
        episodes += s.episodes
        frames += s.frames or 0
        nbytes += s.bytes or 0
        if s.episodes and s.split is not None:
            split = s.split
    out.append(range(start, len(sizes)))
    return out


def input_fingerprints(source: Source) -> dict[str, str]:
    """The source's input files, and its frame directories' listings where it has them."""
    frames = getattr(source, "frame_fingerprints", None)
    return {**source.fingerprints(), **(frames() if frames is not None else {})}


def entry_config(cfg: IngestConfig) -> dict[str, Any]:
    """The ``config`` the ingest entry records."""
    return {"max_episodes": cfg.max_episodes, "writer": asdict(cfg.writer),
            "max_reject_fraction": cfg.max_reject_fraction, "strict": cfg.strict}


def identity_of(entry: Mapping[str, Any]) -> dict[str, Any]:
    """The ingest's identity (what its key is the hash of: the source's config, its input
    fingerprints, the shard sizes) from what an ingest entry records, as it records it; the same
    function reads a new ingest's and an earlier one's."""
    conf = entry.get("config") or {}
    return {"source": entry.get("source", {}), "inputs": entry.get("inputs", {}), "writer": conf.get("writer"),
            "max_episodes": conf.get("max_episodes")}


def _identity(source: Source, cfg: IngestConfig) -> dict[str, Any]:
    return identity_of({"source": source.config(), "inputs": input_fingerprints(source), "config": entry_config(cfg)})


def changes(before: dict[str, Any], after: dict[str, Any]) -> list[str]:
    """What differs between two ingest identities, one phrase per changed field (only the source
    kind when that differs: the other fields of another source mean nothing side by side)."""
    def flat(doc: Any, prefix: str) -> dict[str, Any]:
        if isinstance(doc, dict):
            return {k: v for key, val in doc.items()
                    for k, v in flat(val, f"{prefix}.{key}" if prefix else key).items()}
        return {prefix: doc}

    kinds = [(d.get("source") or {}).get("source") if isinstance(d.get("source"), dict) else None
             for d in (before, after)]
    if kinds[0] != kinds[1]:
        return [f"source {kinds[0]!r} -> {kinds[1]!r}"]
    a, b = flat(before, ""), flat(after, "")
    out = []
    for k in sorted(set(a) | set(b)):
        if a.get(k) != b.get(k):
            if k.startswith("inputs."):
                name = k[len("inputs."):]
                if k not in a:
                    out.append(f"{name} is a new input")
                elif k not in b:
                    out.append(f"{name} is no longer an input")
                else:
                    what = "frame files: names, sizes or mtimes" if name == "frames" else "contents"
                    out.append(f"{name} changed ({what})")
            else:
                out.append(f"{k} {a.get(k)!r} -> {b.get(k)!r}")
    return out or ["the ingest key changed"]


def _load(source: Source, task: Any) -> Loaded:
    try:
        res = source.load(task)
    except InputError as e:
        return Loaded(None, [e], 1)
    if isinstance(res, Episode):
        return Loaded(res, [], len(res.row["source_episode_ids"]))
    return res


@dataclass(frozen=True)
class _ShardJob:
    """One ingest shard's params: tasks ``start .. start + len(tasks)`` of the plan, minus the
    trajectory ids an earlier shard already holds (``exclude``: duplicates across shards)."""

    start: int
    tasks: tuple[Any, ...]
    source: Source
    strict: bool
    row_group_bytes: int
    exclude: tuple[str, ...] = ()
    input: str | None = None
    """The mixture input of the shard's tasks (a shard never holds two)."""


def _frames_table(ep: Episode) -> pa.Table:
    """One episode's frames as a ``frames`` table, built from buffers (:mod:`~navida_data.storage.columns`:
    one join of the image bytes instead of ``pa.array`` over them, which was most of the Arrow time of
    an ingest); the same table as ``to_table`` of the columns."""
    fs = ep.frames
    schema = get_schema("frames")
    cols: dict[str, list[Any]] = {
        "episode_id": [ep.episode_id] * len(fs), "step": [f.step for f in fs], "image": [f.image for f in fs],
        "format": [f.format for f in fs], "width": [f.width for f in fs], "height": [f.height for f in fs]}
    built = columns.table(cols, schema)
    if built is not None:
        return built
    try:
        arrays = [image_structs(cols[f.name]) if f.name == "image" else pa.array(cols[f.name], f.type) for f in schema]
        return pa.Table.from_arrays(arrays, schema=schema)
    except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError):  # pragma: no cover - a source bug: say what
        return to_table({**cols, "image": [{"bytes": b, "path": None} for b in cols["image"]]}, "frames")


def split_of_rows(rows: Sequence[TrajectoryRow]) -> str | None:
    """The split of a shard's rows: the one they share, ``mixed`` for several, None for no rows
    (plan_shards gives each shard one split where the source knows them before loading)."""
    splits = {str(r["split"]) for r in rows}
    return None if not splits else splits.pop() if len(splits) == 1 else "mixed"


def _ingest_shard(root: Path, shard: int, job: _ShardJob) -> tuple[dict[str, list[FileRecord]], dict[str, Any]]:
    """Load the shard's episodes one at a time, stream their frames to the shard's frames file and
    write its trajectories file (the runner then writes its progress record)."""
    single_threaded_cv2()
    source = job.source
    frames = ShardWriter(root, "frames", shard, WriterConfig(
        max_rows=2**62, max_bytes=2**62, row_group_bytes=job.row_group_bytes))
    rows: list[TrajectoryRow] = []
    rejects: list[RejectRecord] = []
    loaded: list[str] = []
    seen = set(job.exclude)
    entries = input_entries = frame_rows = with_frames = 0
    try:
        for i, task in enumerate(job.tasks):
            n_input = job.start + i
            res = _load(source, task)
            ep = res.episode
            errors = list(res.rejects)
            if ep is not None:
                loaded.append(ep.episode_id)
                if ep.episode_id in seen:
                    errors += [InputError(ep.origin or source.name, f"duplicate episode id {ep.episode_id!r}", sid,
                                          kind="duplicate") for sid in ep.row["source_episode_ids"]]
                    ep = None
            kept = len(ep.row["source_episode_ids"]) if ep is not None else 0
            if kept + len(errors) != res.entries:  # pragma: no cover - a source bug, never bad input
                raise NavidaError(f"source {source.name} accounted for {kept} + {len(errors)} of {res.entries} "
                                  f"input episodes in task {n_input}")
            if errors and job.strict:
                raise errors[0]
            if ep is not None:
                seen.add(ep.episode_id)
                rows.append(ep.row)
                if ep.frames:
                    frames.write(_frames_table(ep))
                    frame_rows += len(ep.frames)
                    with_frames += kept
                entries += kept
            rejects.extend(e.to_record(input_position(task, e, n_input)) for e in errors)
            input_entries += res.entries
        frame_files = frames.close()
    except BaseException:
        frames.abort()
        raise
    with ShardWriter(root, "trajectories", shard, WriterConfig(max_rows=2**62, max_bytes=2**62)) as w:
        w.write(to_table(rows, "trajectories"))
    fields = {"input_start": job.start, "input_end": job.start + len(job.tasks),
              "episodes": [r["episode_id"] for r in rows], "loaded": loaded, "exclude": list(job.exclude),
              "frames_rows": frame_rows, "entries": entries, "input_entries": input_entries, "rejects": rejects,
              "entries_with_frames": with_frames, "input": job.input,
              "frameless": sum(1 for r in rows if r["num_frames"] == 0), "split": split_of_rows(rows)}
    return {"trajectories": w.records, "frames": frame_files}, fields


def _shard_input(source: Source, tasks: list[Any], span: range) -> int | None:
    """The mixture input a shard's tasks come from (None: not a mixture, or no tasks)."""
    if not isinstance(source, MixtureSource) or not len(span):
        return None
    return int(tasks[span.start].index)


def _input_identity(source: Any, i: int, cfg: IngestConfig) -> dict[str, Any]:
    """What a shard of mixture input ``i`` depends on: that input alone (its config and files) and
    the shard sizes, so the shards of the other inputs stay valid when an input is added."""
    return {"input": source.inputs[i].name, "source": source.input_config(i), "inputs": source.input_fingerprints(i),
            "writer": asdict(cfg.writer), "max_episodes": cfg.max_episodes}


def _extends(old: StageEntry, identity: dict[str, Any]) -> bool:
    """Whether ``identity`` is the mixture of a finished ingest (``old``) with inputs added: every
    earlier input unchanged (options and files), the shard sizes the same."""
    before, after = old.get("source", {}), identity["source"]
    if before.get("source") != "mixture" or after.get("source") != "mixture":
        return False
    conf = old.get("config", {})
    if conf.get("writer") != identity["writer"] or conf.get("max_episodes") != identity["max_episodes"]:
        return False
    new_inputs, fps = after["inputs"], identity["inputs"]
    for name, spec in before.get("inputs", {}).items():
        mine = {k: v for k, v in old.get("inputs", {}).items() if k.startswith(f"{name}:")}
        if new_inputs.get(name) != spec or mine != {k: v for k, v in fps.items() if k.startswith(f"{name}:")}:
            return False
    return len(new_inputs) > len(before.get("inputs", {}))


def _by_input(source: Source, records: list[IngestShardRecord]) -> dict[str, Any]:
    """A mixture's counts per input (``by_input``), in input order; nothing for one source."""
    if not isinstance(source, MixtureSource):
        return {}
    out: dict[str, dict[str, int]] = {i.name: {"input_episodes": 0, "ingested": 0, "rejected": 0, "trajectories": 0,
                                               "frames": 0} for i in source.inputs}
    for r in records:
        c = out.get(r.get("input") or "")
        if c is None:
            continue
        c["input_episodes"] += r["input_entries"]
        c["ingested"] += r["entries"]
        c["rejected"] += len(r["rejects"])
        c["trajectories"] += len(r["episodes"])
        c["frames"] += r["frames_rows"]
    return {"by_input": out}


def _check_same_input(root: Path, m: Manifest, identity: dict[str, Any], key: str) -> bool:
    """Refuse a dataset, finished or partial, made from another input, frame files or config; returns
    whether the ingest extends the dataset's mixture with inputs (its shards then stay, one by one)."""
    plan_path = root / layout.PROGRESS_DIR / "ingest" / PLAN_FILE
    old = m["stages"].get("ingest")
    extends = old is not None and bool(old.get("complete")) and _extends(old, identity)
    if old and old.get("key") != key and not extends:
        before = identity_of(old)
        order = {s: i for i, s in enumerate(layout.STAGES)}
        stages = sorted(m["stages"], key=lambda s: (order.get(s, len(order)), s))
        raise DatasetError(f"{root} holds a dataset ingested from another input or config "
                           f"({'; '.join(changes(before, identity))}); replacing it removes its stages "
                           f"{', '.join(stages)}: pass --overwrite to do that, or choose another --out")
    plan = load_plan(plan_path)  # None when missing or not a valid plan: written anew below
    of_old = extends and old is not None and plan is not None and plan["key"] == old["key"]
    if plan is not None and plan["key"] != key and not of_old:
        raise DatasetError(f"{root} holds a partial ingest of another input or config "
                           f"({'; '.join(changes(plan['identity'], identity))}); resuming would mix "
                           f"them: pass --overwrite to start over, or choose another --out")
    plan_doc: IngestPlan = {"key": key, "identity": identity}
    write_json_atomic(plan_path, plan_doc)
    return extends


def run_ingest(source: Source, root: Path, cfg: IngestConfig, overwrite: bool = False,
               engine: EngineLike = None) -> IngestResult:
    """Ingest ``source`` into ``root`` on ``engine`` (default: local, one process per core); resumes an
    interrupted ingest of the same input and config.

    ``root`` must be new, empty or a dataset; the whole ingest holds the dataset's writer lock (see
    :mod:`navida_data.storage.dataset_dir`). ``overwrite`` replaces the dataset: every stage's outputs
    go by the runner's one clearing rule (:func:`~navida_data.stages.runner.clear_stale`), once the
    input is read and before anything is written; files that are not the dataset's refuse it.
    """
    with writing(root, overwrite):
        return _ingest_locked(source, root, cfg, engine, overwrite)


def _ingest_locked(source: Source, root: Path, cfg: IngestConfig, engine: EngineLike,
                   overwrite: bool) -> IngestResult:
    eng = make_engine(engine)
    list_dirs = getattr(source, "list_frame_dirs", None)
    if list_dirs is not None:  # the planning pass's listings, on the engine's workers
        list_dirs(eng)
    identity = _identity(source, cfg)
    key = stage_key(identity)
    m = new_manifest() if overwrite else load_manifest(root, required=False)
    if overwrite:  # the one clearing rule, the stage replaced: every stage goes (the old manifest may be unreadable)
        clear_stale(root, m, "ingest", key, replace=True)
    extends = _check_same_input(root, m, identity, key)
    clear_stale(root, m, "ingest", key, keep_own=extends)
    remove_stale_tmp(root, layout.STAGE_TABLES["ingest"])
    tasks = list(source.iter_tasks())
    sizes_of = getattr(source, "task_sizes", None)
    sizes: list[TaskSize] = sizes_of() if sizes_of is not None else [TaskSize() for _ in tasks]
    plan = plan_shards(sizes, cfg.max_episodes, cfg.writer.max_bytes, cfg.writer.max_rows)
    for stale in sorted((root / layout.PROGRESS_DIR / "ingest").glob("shard-*.json"))[len(plan):]:
        safefs.unlink(stale)

    inputs = [_shard_input(source, tasks, span) for span in plan]
    keys = [key if i is None else stage_key(_input_identity(source, i, cfg)) for i in inputs]

    def jobs(excludes: Sequence[tuple[str, ...] | None]) -> list[Job]:
        out = []
        for k, (span, ex, i) in enumerate(zip(plan, excludes, inputs)):
            expect: tuple[tuple[str, Any], ...] = (("input_start", span.start), ("input_end", span.stop))
            if ex is not None:
                expect += (("exclude", list(ex)),)
            name = source.inputs[i].name if i is not None and isinstance(source, MixtureSource) else None
            params = _ShardJob(span.start, tuple(tasks[span.start:span.stop]), source, cfg.strict,
                               cfg.writer.row_group_bytes, ex or (), name)
            out.append(Job(root, "ingest", k, keys[k], params, _ingest_shard, expect))
        return out

    desc = f"ingest {source.name}"
    records, resumed = run_jobs(jobs([None] * len(plan)), eng, desc)
    # a trajectory id that an earlier shard holds is a duplicate: its shard is rewritten without it
    # (rare; the same result as a single pass in input order)
    seen: set[str] = set()
    excludes = []
    for k in range(len(plan)):
        excludes.append(tuple(sorted(set(records[k]["loaded"]) & seen)))
        seen.update(records[k]["loaded"])
    records, _ = run_jobs(jobs(excludes), eng, f"{desc} (duplicates)", known=records)
    return _finish(root, source, cfg, key, [records[k] for k in range(len(plan))], m,  # type: ignore[misc]
                   resumed=resumed)


def _finish(root: Path, source: Source, cfg: IngestConfig, key: str, records: list[IngestShardRecord],
            m: Manifest, resumed: int) -> IngestResult:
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
    if n_input == 0:
        raise InputError(", ".join(input_fingerprints(source)) or source.name,
                         "nothing to ingest: the input holds no episodes", kind="empty_input")
    if n_input != ingested + len(rejects):  # pragma: no cover - an internal invariant
        raise NavidaError(f"ingest counts do not add up: {n_input} != {ingested} + {len(rejects)}")
    exceeded = n_input > 0 and len(counted) / n_input > cfg.max_reject_fraction
    entry: StageEntry = {
        "complete": not exceeded, "key": key, "source": source.config(), "inputs": input_fingerprints(source),
        "config": entry_config(cfg),
        "num_shards": len(records), "shard_splits": [r.get("split") for r in records],
        "counts": {"input_episodes": n_input, "ingested": ingested, "rejected": len(rejects),
                   "trajectories": sum(len(r["episodes"]) for r in records),
                   "annotated_with_frames": sum(r.get("entries_with_frames", 0) for r in records),
                   "frames": result.frames, "trajectories_without_frames": result.trajectories_without_frames,
                   "rejects_by_kind": dict(sorted(reasons.items())), **_by_input(source, records)},
        "files": {t: [f for rec in records for f in rec["files"][t]] for t in layout.STAGE_TABLES["ingest"]},
    }
    log_report = getattr(source, "log_report", None)
    if log_report is not None:
        entry["logs"] = log_report()
    if exceeded:
        entry["incomplete_reason"] = (f"{len(counted):,} of {plural(n_input, 'input episode')} were rejected, more "
                                      f"than --max-reject-fraction {cfg.max_reject_fraction:g} allows; reasons in "
                                      f"{layout.REJECTS}")
    m["stages"]["ingest"] = entry  # stale downstream stages were cleared before the run
    publish(root, m)
    if exceeded:
        raise TooManyRejects(len(counted), n_input, cfg.max_reject_fraction, str(root / layout.REJECTS))
    return result


OnStage = Callable[[str, StageEntry, int], None]
"""``on_stage(stage, manifest entry, shards resumed)``."""


def ingest_stage(source: Source, out: Path, cfg: IngestConfig, overwrite: bool = False,
                 engine: EngineLike = None, on_stage: OnStage | None = None) -> IngestResult:
    """:func:`~navida_data.stages.ingest.run_ingest`, reporting the ingest entry to ``on_stage``
    also when the reject fraction was exceeded (then :class:`TooManyRejects` propagates)."""
    try:
        res = run_ingest(source, out, cfg, overwrite, engine)
    except TooManyRejects:
        if on_stage is not None:
            on_stage("ingest", load_manifest(out)["stages"]["ingest"], 0)
        raise
    if on_stage is not None:
        on_stage("ingest", load_manifest(out)["stages"]["ingest"], res.resumed_shards)
    return res
