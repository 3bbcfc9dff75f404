"""The one per-shard stage runner: ingest, chunk, build-ids and build-vln all run through it.

A stage supplies its key (:func:`stage_key` of what determines its output), its jobs (one per
shard: a picklable function of (root, shard, params) that writes the shard's files and returns
them with the record's other fields) and a reduce step (its manifest entry from the shards'
records, in shard order). The runner keeps a shard whose progress record (written after its
files) has the stage's key and the fields its job expects and whose files are on disk unchanged
(:func:`kept_record`, the one resume path), runs the other jobs on the engine, and clears stale
outputs by one rule (:func:`clear_stale`). Ingest's key, jobs and reduce are in
:mod:`navida_data.stages.ingest`; :func:`run_stages` is those of the sample stages, which are pure
functions of (input shard, frozen config, seed): it runs one or more of them (a build: chunk, ids and
vln) as one job per shard (:class:`ChainJob`), each stage's shard after the one it is built on.

A sample stage's manifest entry records its key (of its config and its upstream stages' keys); each
of its shard jobs has its own key (:func:`shard_key`): of the config and of what its shard is made
from, the same-numbered shard of each upstream stage (:func:`shard_bases`: the key that shard's
record was made under and its files' sha256). So when a mixture is extended with an input, whose
ingest shards of the other inputs keep their own per-input keys, a sample stage rebuilds only the
new input's shards; in a dataset of one source an upstream shard's key is its stage's key, so any
change upstream rebuilds every shard, as the stage key says.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Mapping, Sequence
from contextlib import closing
from dataclasses import asdict, dataclass, is_dataclass
from pathlib import Path
from typing import Any

from navida_data.engine import Engine, EngineLike, make_engine, tracked
from navida_data.storage import layout, safefs
from navida_data.storage.card import write_card
from navida_data.storage.dataset_dir import dataset_lock
from navida_data.storage.manifest import load_manifest, require_stage, save_manifest, shard_ids
from navida_data.storage.model import Manifest, ProgressRecord, StageEntry, StageResult
from navida_data.storage.shards import FileRecord, file_matches, remove_shard_files, remove_stale_tmp, write_json_atomic
from navida_data.storage.state import load_ingest_record, load_progress

ShardFn = Callable[[Path, int, Any], tuple[dict[str, list[FileRecord]], dict[str, int]]]
"""A sample stage's shard function: (root, shard, config) -> (files per table, counts)."""
JobFn = Callable[[Path, int, Any], tuple[dict[str, list[FileRecord]], dict[str, Any]]]
"""A job's function: (root, shard, params) -> (files per table, the record's other fields)."""
HINTS = {"ingest": "navida-data ingest ...", "chunk": "navida-data chunk DIR"}


def hint_of(stage: str) -> str:
    """The command that makes a named stage."""
    if stage.startswith("chunk_"):
        return f"navida-data chunk DIR --name {stage[len('chunk_'):]}"
    return stage


def stage_key(doc: Any) -> str:
    """A stage's key: the first 16 hex digits of the SHA-256 of ``doc`` as sorted JSON."""
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:16]


def shard_bases(root: Path, stage: str, entry: StageEntry) -> dict[int, dict[str, Any]]:
    """What a downstream shard depends on of each shard of ``stage`` (a finished stage, its manifest
    entry ``entry``), by shard: the key the shard's record was made under (an ingest shard of a
    mixture: its input's own key; the stage's key where the record is missing or not valid) and the
    sha256 of the shard's files as the manifest lists them."""
    files: dict[int, list[str]] = {}
    for fs in entry["files"].values():
        for f in fs:
            files.setdefault(layout.shard_of(Path(f["path"])), []).append(f["sha256"])
    out = {}
    for k, sha in files.items():
        path = layout.progress_path(root, stage, k)
        rec: Mapping[str, Any] | None = load_ingest_record(path) if stage == "ingest" else load_progress(path)
        key = rec["key"] if rec is not None and rec["shard"] == k else entry["key"]
        out[k] = {"key": key, "files": sha}
    return out


def shard_key(stage: str, config: Mapping[str, Any], upstream: Mapping[str, Any]) -> str:
    """A sample stage's shard job's key: of the stage, its config and the upstream shards' bases
    (:func:`shard_bases`)."""
    return stage_key({"stage": stage, "config": config, "upstream_shards": upstream})


@dataclass(frozen=True)
class Job:
    """One shard of a stage: ``fn(root, shard, params)`` writes its files. A kept record must carry
    ``expect``'s fields with these values (ingest: the shard's span of the input)."""

    root: Path
    stage: str
    shard: int
    key: str
    params: Any
    fn: JobFn
    expect: tuple[tuple[str, Any], ...] = ()

    def accepts(self, rec: Mapping[str, Any]) -> bool:
        return rec.get("key") == self.key and all(rec.get(k) == v for k, v in self.expect)


def _run_job(job: Job) -> dict[str, Any]:
    for t in layout.stage_tables(job.stage):  # parts an interrupted run left behind
        remove_shard_files(job.root, t, job.shard)
    files, fields = job.fn(job.root, job.shard, job.params)
    rec = {**fields, "key": job.key, "shard": job.shard,
           "files": {t: [f.to_dict() for f in fs] for t, fs in files.items()}}
    write_json_atomic(layout.progress_path(job.root, job.stage, job.shard), rec)
    return rec


def kept_record(job: Job) -> dict[str, Any] | None:
    """The shard's progress record if it is a valid record (:mod:`navida_data.storage.state`: absent,
    unreadable, not JSON or not of the record's model is no record), the job accepts it and its files
    are on disk unchanged."""
    path = layout.progress_path(job.root, job.stage, job.shard)
    rec: Mapping[str, Any] | None = load_ingest_record(path) if job.stage == "ingest" else load_progress(path)
    if rec is None or rec["shard"] != job.shard or not job.accepts(rec):
        return None
    if not all(file_matches(job.root, f) for fs in rec["files"].values() for f in fs):
        return None
    return dict(rec)


def run_jobs(jobs: Sequence[Job], engine: Engine, desc: str,
             known: Mapping[int, dict[str, Any]] | None = None) -> tuple[dict[int, dict[str, Any]], int]:
    """Every job's record, by shard: kept (from ``known``, the records of this run so far, else from
    disk) or made on ``engine``; and how many were kept."""
    records: dict[int, dict[str, Any]] = {}
    todo = []
    for job in jobs:
        rec = known.get(job.shard) if known is not None and job.shard in known else kept_record(job)
        if rec is not None and job.accepts(rec):
            records[job.shard] = rec
        else:
            todo.append(job)
    if todo:
        with closing(tracked(engine.map(_run_job, todo), desc, len(todo))) as results:
            for rec in results:
                records[rec["shard"]] = rec
    return records, len(jobs) - len(todo)


def _remove_outputs(root: Path, stage: str) -> None:
    """A stage's tables, its progress folder and its top-level files (:data:`~layout.STAGE_FILES`);
    nothing of another name: a stage found only on disk may be any name in ``_progress``."""
    if layout.is_stage(stage):
        for t in layout.stage_tables(stage):
            safefs.remove_tree(root / t)
        for f in layout.STAGE_FILES.get(stage, ()):
            safefs.unlink(root / f)
    safefs.remove_tree(root / layout.PROGRESS_DIR / stage)


def stages_on_disk(root: Path) -> list[str]:
    """The stages with outputs in ``root`` whether or not the manifest records them (it may be
    unreadable): the stage of every table folder, named ones included, and every entry of
    ``_progress`` (sorted)."""
    found = set()
    for e in _entries(root):
        if e.name in layout.TABLES or layout.NAMED_TABLE_RE.match(e.name):
            found.add(layout.table_stage(e.name))
    found.update(e.name for e in _entries(root / layout.PROGRESS_DIR))
    return sorted(found)


def _entries(d: Path) -> list[os.DirEntry[str]]:
    try:
        return list(os.scandir(d))
    except OSError:  # absent, or not a folder
        return []


def clear_stale(root: Path, m: Manifest, stage: str, key: str, keep_own: bool = False,
                replace: bool = False) -> bool:
    """The one clearing rule, before a stage runs with ``key``: when the stage's recorded key is
    another, or ``replace`` (``--overwrite``: the stage is stale whatever it records), the stage and
    everything downstream of it (named stages included) lose their files, progress records and
    manifest entries; else only the downstream stages recorded as built on another key of it do.
    ``replace`` is ingest's, on which every stage is built: the stages found on disk only
    (:func:`stages_on_disk`) go too, and ``m`` is the dataset's new manifest (the old one may be
    unreadable), saved whatever was cleared. ``keep_own``: the stage keeps its own outputs even
    under another key (a mixture extended with inputs: its shards are checked one by one against
    their inputs' keys), and the downstream stages built on its other key lose only their manifest
    entries: their shards stay for their next run, which keeps those whose own upstream shards are
    unchanged (:func:`shard_key`). Returns whether anything was cleared (the manifest is then saved;
    the dataset card is written once, by :func:`publish` when the stage ends)."""
    if replace and (stage != "ingest" or keep_own):
        raise ValueError("only ingest is replaced, and then keeps nothing of its own")
    stages = m["stages"]
    old = stages.get(stage)
    if replace or (old is not None and old.get("key") != key and not keep_own):
        gone: tuple[str, ...] = (stage, *layout.downstream(stage, stages))
    else:
        gone = tuple(s for s in layout.downstream(stage, stages)
                     if s in stages and (stages[s].get("upstream") or {}).get(stage) != key)
    if replace:
        safefs.check_owned_entries(root)  # no link is followed (checked when the lock was taken, too)
        gone += tuple(s for s in stages_on_disk(root) if s not in gone)
        if not (root / layout.PROGRESS_DIR).is_dir():
            safefs.remove_tree(root / layout.PROGRESS_DIR)  # a file under the folder's name
    for s in gone:
        if not keep_own:
            _remove_outputs(root, s)
        stages.pop(s, None)
    if gone or replace:
        save_manifest(root, m)  # the card is written once, when the stage ends
    return bool(gone)


def publish(root: Path, m: Manifest) -> None:
    """Save the manifest, then the dataset card made from it."""
    save_manifest(root, m)
    write_card(root, m)


@dataclass(frozen=True)
class _Counted:
    """A sample stage's shard function as a job function: its counts are the record's ``counts``."""

    fn: ShardFn

    def __call__(self, root: Path, shard: int, params: Any) -> tuple[dict[str, list[FileRecord]], dict[str, Any]]:
        files, counts = self.fn(root, shard, params)
        return files, {"counts": counts}


@dataclass(frozen=True)
class StageSpec:
    """One sample stage as :func:`run_stages` runs it: ``fn(root, shard, params)`` writes a shard of
    ``stage``, which is built on the stages ``upstream``; ``params`` as a dict is what the stage's key and
    manifest entry record (:meth:`config_dict`), ``desc`` its name on a progress bar."""

    stage: str
    params: Any
    fn: ShardFn
    upstream: tuple[str, ...]
    desc: str = ""

    def config_dict(self) -> dict[str, Any]:
        p = self.params
        return asdict(p) if is_dataclass(p) and not isinstance(p, type) else dict(p)


def run_stages(root: Path, specs: Sequence[StageSpec], engine: EngineLike = None) -> dict[str, StageResult]:
    """Run the sample stages ``specs`` (each after the ones it is built on) as ONE job per shard: a
    worker runs a shard through every stage in turn, with no barrier between stages, and the stages'
    manifest entries are recorded together when every shard is done; returns them by stage. Each stage's
    shards, progress records, keys and entries are those that running the stages one at a time gives: a
    shard is kept or rebuilt per stage by the same rule (:func:`kept_record` of the job's
    :func:`shard_key`), so either way resumes the other's work.
    The whole run holds the dataset's writer lock (see :mod:`navida_data.storage.dataset_dir`)."""
    load_manifest(root)  # a dataset, before anything is created in it
    with dataset_lock(root):
        return _run_locked(root, specs, engine)


@dataclass(frozen=True)
class _Link:
    """One stage of a :class:`ChainJob`: its job's fields, less the shard and the key."""

    stage: str
    config: Mapping[str, Any]
    params: Any
    fn: ShardFn
    upstream: tuple[str, ...]


@dataclass(frozen=True)
class ChainJob:
    """One shard through the stages ``links``, in order. ``bases`` is the shard's base (:func:`shard_bases`)
    in each upstream stage outside the chain; ``done`` the records of the first links, kept already."""

    root: Path
    shard: int
    links: tuple[_Link, ...]
    bases: Mapping[str, Any]
    done: tuple[dict[str, Any], ...] = ()

    @property
    def stage(self) -> str:
        """How an error names the job's stages (:func:`~navida_data.engine.describe_job`)."""
        return "/".join(link.stage for link in self.links)

    def job(self, i: int, made: Sequence[Mapping[str, Any]]) -> Job:
        """Link ``i``'s job, its key of its upstream shards: outside the chain, ``bases``; in it, the records
        ``made`` (of links ``0..i-1``)."""
        link, inner = self.links[i], {lk.stage: rec for lk, rec in zip(self.links, made)}
        ups = {u: _base_of(inner[u], u) if u in inner else self.bases.get(u) for u in link.upstream}
        return Job(self.root, link.stage, self.shard, shard_key(link.stage, link.config, ups), link.params,
                   _Counted(link.fn))


def _base_of(rec: Mapping[str, Any], stage: str) -> dict[str, Any]:
    """A shard's base (:func:`shard_bases`) from its own progress record in ``stage``: the key it was made
    under, and its files' sha256 in the order the stage's manifest entry lists them."""
    files = rec["files"]
    return {"key": rec["key"], "files": [f["sha256"] for t in layout.stage_tables(stage) for f in files.get(t, [])]}


def _run_chain(job: ChainJob) -> tuple[list[dict[str, Any]], list[bool]]:
    """Every link's record of ``job``'s shard, and whether it was kept: the kept ones given, then each
    link run, or kept where a link before it was rebuilt unchanged (its key is then the same)."""
    made, kept = list(job.done), [True] * len(job.done)
    for i in range(len(made), len(job.links)):
        j = job.job(i, made)
        rec = kept_record(j) if i > len(job.done) else None
        kept.append(rec is not None)
        made.append(rec if rec is not None else _run_job(j))
    return made, kept


def _run_locked(root: Path, specs: Sequence[StageSpec], engine: EngineLike) -> dict[str, StageResult]:
    m = load_manifest(root)
    names = [spec.stage for spec in specs]
    keys: dict[str, str] = {}
    outside: dict[str, StageEntry] = {}
    links = []
    for i, spec in enumerate(specs):  # every key and upstream checked before anything is cleared
        for u in spec.upstream:
            if u in names[i:]:
                raise ValueError(f"stage {spec.stage} is built on {u}, which must come before it in {names}")
            if u not in keys and u not in outside:
                outside[u] = require_stage(m, root, u, HINTS.get(u, hint_of(u)))
        config = spec.config_dict()
        upstream = {u: keys[u] if u in keys else outside[u]["key"] for u in spec.upstream}
        keys[spec.stage] = stage_key({"stage": spec.stage, "config": config, "upstream": upstream})
        links.append((_Link(spec.stage, config, spec.params, spec.fn, spec.upstream), upstream))
    for spec in specs:
        clear_stale(root, m, spec.stage, keys[spec.stage])
        remove_stale_tmp(root, layout.stage_tables(spec.stage))
    shards = shard_ids(m)
    bases = {u: shard_bases(root, u, e) for u, e in outside.items()}
    chain = tuple(link for link, _ in links)
    records: dict[int, tuple[list[dict[str, Any]], list[bool]]] = {}
    todo = []
    for k in shards:
        base = {u: b.get(k) for u, b in bases.items()}
        done: list[dict[str, Any]] = []
        while len(done) < len(chain) and (rec := kept_record(ChainJob(root, k, chain, base).job(len(done), done))):
            done.append(rec)
        if len(done) == len(chain):
            records[k] = done, [True] * len(chain)
        else:
            todo.append(ChainJob(root, k, chain, base, tuple(done)))
    desc = " + ".join(spec.desc or spec.stage for spec in specs)
    with closing(tracked(make_engine(engine).map(_run_chain, todo), desc, len(todo))) as results:
        for recs, kept in results:
            records[recs[0]["shard"]] = recs, kept
    m = load_manifest(root)
    out: dict[str, StageResult] = {}
    for i, (spec, (link, upstream)) in enumerate(zip(specs, links)):
        ordered: list[ProgressRecord] = [records[k][0][i] for k in shards]  # type: ignore[misc]
        counts: dict[str, int] = {}
        for r in ordered:
            for c, v in r["counts"].items():
                counts[c] = counts.get(c, 0) + v
        tables = layout.stage_tables(spec.stage)
        entry: StageEntry = {"complete": True, "key": keys[spec.stage], "config": dict(link.config),
                             "upstream": upstream, "counts": counts,
                             "files": {t: [f for r in ordered for f in r["files"].get(t, [])] for t in tables}}
        m["stages"][spec.stage] = entry
        out[spec.stage] = StageResult(**entry, resumed_shards=sum(records[k][1][i] for k in shards))
    publish(root, m)
    return out
