"""``validate``: schemas, file hashes and the dataset's invariants, shard by shard.

Checks: every file matches its schema and the manifest's sha256; episode ids are unique; actions
are valid ids; frames are contiguous, in step order, one per action plus one; HPAC chunks
concatenate to the episode's actions, respect the configured bounds and exist once per record
chunked; IDS and VLN targets match
their chunks; VLN history is ascending and before the current step; every frame reference
resolves. Episodes that carry VLN-CE ground truth are replayed against it (see :mod:`replay`).
Episodes from robot logs are checked step by step (:mod:`navida_data.reports.steps`): the time
between each step's pose and its frame, and the robot's displacement and heading change against
the action, over stated thresholds.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq

from navida_data.core.actions import VALID_ACTIONS, Action, Units
from navida_data.core.grammar import Style, SubAction, render
from navida_data.core.history import history_steps
from navida_data.core.records import row_records
from navida_data.engine import tracked
from navida_data.errors import DatasetError, NavidaError
from navida_data.reports.steps import is_logged, step_checks
from navida_data.sources.images import PixelLimitExceeded, image_header
from navida_data.storage import layout
from navida_data.storage.manifest import load_manifest, require_stage, shard_ids
from navida_data.storage.model import Manifest
from navida_data.storage.schemas import check_schema
from navida_data.storage.shards import iter_batches, read_table, sha256_file, shard_files, table_schema_name

MAX_LISTED = 20
REPLAY_TOLERANCE_M = 0.5
"""Two forward steps. Real R2R-CE val_seen gt deviates from a collision-free replay by up to 0.31 m
(median 0.01 m); a wrong turn unit drifts by metres."""


@dataclass
class Problem:
    check: str
    where: str
    episode: str | None
    message: str


@dataclass
class Report:
    checked: Counter[str] = field(default_factory=Counter)
    problems: list[Problem] = field(default_factory=list)
    replay: list[dict[str, Any]] = field(default_factory=list)

    def add(self, check: str, where: str, episode: str | None, message: str) -> None:
        self.problems.append(Problem(check, where, episode, message))

    @property
    def ok(self) -> bool:
        return not self.problems

    def by_check(self) -> dict[str, int]:
        c: Counter[str] = Counter(p.check for p in self.problems)
        return {k: c.get(k, 0) for k in sorted(set(self.checked) | set(c))}


def _check_files(root: Path, m: Manifest, rep: Report, hashes: bool) -> None:
    for st in m["stages"].values():
        for files in st["files"].values():
            for f in files:
                p = root / f["path"]
                rep.checked["files"] += 1
                if not p.exists():
                    rep.add("files", f["path"], None, "listed in the manifest but missing")
                    continue
                if p.stat().st_size != f["bytes"]:
                    rep.add("files", f["path"], None, f"size {p.stat().st_size} != manifest {f['bytes']}")
                elif hashes and sha256_file(p) != f["sha256"]:
                    rep.add("files", f["path"], None, "sha256 differs from the manifest")


def _read(root: Path, table: str, shard: int, rep: Report) -> list[dict[str, Any]] | None:
    rows: list[dict[str, Any]] = []
    files = shard_files(root, table, shard)
    if not files:
        rep.add("schema", f"{table}/shard-{shard:05d}", None, "shard file is missing")
        return None
    for p in files:
        rel = str(p.relative_to(root))
        rep.checked["schema"] += 1
        try:
            name = table_schema_name(p)
            if name.split("_")[0] != table.split("_")[0]:
                raise DatasetError(f"{rel}: declares table {name!r}")
            rows.extend(read_table(p, name).to_pylist())
        except NavidaError as e:
            rep.add("schema", rel, None, str(e))
            return None
    return rows


def _subs(chunk: dict[str, Any]) -> list[SubAction]:
    return [SubAction(int(s["action"]), int(s["count"])) for s in chunk["sub_actions"]]


def _check_counts(root: Path, m: Manifest, rep: Report) -> dict[str, Any]:
    """Input episodes = ingested + rejected, and rejects.jsonl has a line per reject; the counts."""
    counts = m["stages"]["ingest"]["counts"]
    rejects_path = root / layout.REJECTS
    n_rejects = len(rejects_path.read_text().splitlines()) if rejects_path.exists() else 0
    rep.checked["counts"] += 1
    if counts["input_episodes"] != counts["ingested"] + counts["rejected"] or n_rejects != counts["rejected"]:
        rep.add("counts", layout.MANIFEST, None,
                f"input {counts['input_episodes']} != ingested {counts['ingested']} + rejected "
                f"{counts['rejected']} (rejects.jsonl has {n_rejects} lines)")
    return counts


def validate(root: Path, hashes: bool = True, replay_tolerance_m: float = REPLAY_TOLERANCE_M) -> Report:
    """Validate the dataset at ``root``; never raises on a bad dataset, reports instead."""
    from navida_data.core.replay import replay_episode

    m = load_manifest(root)
    require_stage(m, root, "ingest", "navida-data ingest ...")
    rep = Report()
    _check_files(root, m, rep, hashes)
    chunk_st, vln_st = m["stages"].get("chunk"), m["stages"].get("vln")
    chunk_cfg = chunk_st["config"] if chunk_st else None
    vln_cfg = vln_st["config"] if vln_st else {}
    counts = _check_counts(root, m, rep)
    seen: set[str] = set()
    n_episodes = n_entries = 0
    shards = shard_ids(m)
    for k in tracked(shards, "validate", len(shards)):
        where = f"shard {k}"
        traj = _read(root, "trajectories", k, rep)
        if traj is None:
            continue
        episodes: dict[str, dict[str, Any]] = {}
        for r in traj:
            eid = r["episode_id"]
            n_episodes += 1
            n_entries += len(r["source_episode_ids"])
            rep.checked["episodes"] += 1
            if eid in seen:
                rep.add("episodes", where, eid, "duplicate episode id")
            seen.add(eid)
            episodes[eid] = r
            acts = r["actions"]
            if not acts or any(a not in VALID_ACTIONS for a in acts):
                rep.add("episodes", where, eid, f"empty or unknown action ids: {sorted(set(acts) - VALID_ACTIONS)}")
            if r["num_frames"] not in (0, len(acts) + 1):
                rep.add("episodes", where, eid, f"{r['num_frames']} frames for {len(acts)} actions")
            if r["poses"] is not None and len(r["poses"]) != len(acts) + 1:
                rep.add("episodes", where, eid, f"{len(r['poses'])} poses for {len(acts)} actions")
            if any(not i["text"].strip() for i in r["instructions"]):
                rep.add("episodes", where, eid, "empty instruction text")
            info = json.loads(r["info"]) if r["info"] else {}
            if is_logged(r, info):
                rep.checked["steps"] += 1
                for c in step_checks(r, info):
                    if c["flags"]:
                        rep.add("steps", where, eid, f"step {c['step']} ({Action(c['action']).name}): "
                                + "; ".join(c["flags"]))
            if "gt_locations" in info and r["poses"]:
                rep.checked["replay"] += 1
                res = replay_episode(r, info, replay_tolerance_m)
                rep.replay.append(res)
                if not res["ok"]:
                    rep.add("replay", where, eid, res["message"])
        have: dict[str, int] = {}
        if any(r["num_frames"] for r in traj):
            frames = _iter_frames(root, k, rep)
            if frames is not None:
                _check_frames(frames, episodes, rep, where, have)
        if chunk_cfg is not None:
            chunks = _read(root, "chunks", k, rep)
            if chunks is not None:
                _check_chunks(chunks, episodes, chunk_cfg, rep, where)
                by = {(c["episode_id"], c["task"], c["source_episode_id"], c["instruction_index"]): c["chunks"]
                      for c in chunks}
                for task in ("ids", "vln"):
                    if task in m["stages"]:
                        rows = _read(root, task, k, rep)
                        if rows is not None:
                            _check_samples(task, rows, episodes, by, have, vln_cfg.get("history", 8), rep, where)
    want_rows = counts.get("trajectories", counts["ingested"])
    if n_episodes != want_rows:
        rep.add("counts", layout.MANIFEST, None, f"manifest says {want_rows} trajectories, shards hold {n_episodes}")
    if n_entries != counts["ingested"]:
        rep.add("counts", layout.MANIFEST, None,
                f"manifest says {counts['ingested']} input episodes ingested, shards hold {n_entries} instructions")
    return rep


def _iter_frames(root: Path, shard: int, rep: Report) -> Iterator[dict[str, Any]] | None:
    """The frames of one shard as rows, streamed in batches (a shard may hold 500 MB of images)."""
    files = shard_files(root, "frames", shard)
    if not files:
        rep.add("schema", f"frames/shard-{shard:05d}", None, "shard file is missing")
        return None
    for p in files:
        rep.checked["schema"] += 1
        try:
            check_schema(pq.read_schema(p), "frames", str(p.relative_to(root)))
        except NavidaError as e:
            rep.add("schema", str(p.relative_to(root)), None, str(e))
            return None

    def rows() -> Iterator[dict[str, Any]]:
        for p in files:
            for batch in iter_batches(p, "frames", 512, ["episode_id", "step", "image", "width", "height"]):
                yield from batch.to_pylist()

    return rows()


def _check_frames(frames: Iterable[dict[str, Any]], episodes: dict[str, dict[str, Any]], rep: Report, where: str,
                  have: dict[str, int]) -> None:
    order: list[str] = []
    for f in frames:
        eid = f["episode_id"]
        rep.checked["frames"] += 1
        if not order or order[-1] != eid:
            if eid in have:
                rep.add("frames", where, eid, "frames of the episode are not contiguous")
            order.append(eid)
            have[eid] = 0
        if f["step"] != have[eid]:
            rep.add("frames", where, eid, f"frame step {f['step']} where {have[eid]} was expected")
        have[eid] += 1
        data = (f["image"] or {}).get("bytes")  # a datasets Image struct (nullable, as datasets' own)
        try:
            head = image_header(data) if data else None
        except PixelLimitExceeded:
            head = None
        if head is None or head[1:] != (f["width"], f["height"]):
            rep.add("frames", where, eid, f"frame {f['step']}: image header {head} does not match "
                    f"{f['width']}x{f['height']}")
    for eid, r in episodes.items():
        if have.get(eid, 0) != r["num_frames"]:
            rep.add("frames", where, eid, f"{have.get(eid, 0)} frames stored, trajectory says {r['num_frames']}")
    for eid in have:
        if eid not in episodes:
            rep.add("frames", where, eid, "frames of an episode that is not in this shard's trajectories")


def _check_chunks(chunks: list[dict[str, Any]], episodes: dict[str, dict[str, Any]], cfg: dict[str, Any],
                  rep: Report, where: str) -> None:
    rows_of: dict[tuple[str, str], list[tuple[str, int]]] = {}
    for row in chunks:
        eid, task = row["episode_id"], row["task"]
        rows_of.setdefault((eid, task), []).append((row["source_episode_id"], row["instruction_index"]))
        rep.checked["chunks"] += 1
        ep = episodes.get(eid)
        if ep is None:
            rep.add("chunks", where, eid, "chunks of an episode that is not in this shard")
            continue
        flat: list[int] = []
        for c in row["chunks"]:
            subs = _subs(c)
            if c["start_step"] != len(flat):
                rep.add("chunks", where, eid, f"{task} chunk starts at {c['start_step']}, expected {len(flat)}")
            if not 1 <= len(subs) <= cfg["n"]:
                rep.add("chunks", where, eid, f"{task} chunk has {len(subs)} sub-actions (n = {cfg['n']})")
            for s in subs:
                if not 1 <= s.count <= cfg["max_units"]:
                    rep.add("chunks", where, eid, f"{task} sub-action of {s.count} units (max {cfg['max_units']})")
                if s.action == Action.STOP and s.count != 1:
                    rep.add("chunks", where, eid, f"{task} merges {s.count} STOPs")
            if sum(s.count for s in subs) != c["num_atomic"]:
                rep.add("chunks", where, eid, f"{task} chunk num_atomic {c['num_atomic']} != its sub-actions")
            flat.extend(a for s in subs for a in [s.action] * s.count)
        if flat != list(ep["actions"]):
            rep.add("chunks", where, eid, f"{task} chunks do not concatenate to the episode's actions")
    per_trajectory = cfg.get("ids_per") == "trajectory"
    for eid, ep in episodes.items():
        recs = [tuple(r) for r in row_records(ep)]
        for task in ("vln", "ids"):
            want = recs[:1] if task == "ids" and per_trajectory else recs
            have = rows_of.get((eid, task), [])
            if have != want:
                rep.add("chunks", where, eid, f"{task} chunk rows are for records {have}, expected one per "
                        f"record chunked: {want}")


def _check_samples(task: str, rows: list[dict[str, Any]], episodes: dict[str, dict[str, Any]],
                   chunks: dict[tuple[str, str, str, int], list[dict[str, Any]]], have: dict[str, int], history: int,
                   rep: Report, where: str) -> None:
    ids_seen: set[str] = set()
    for s in rows:
        eid = s["episode_id"]
        rep.checked[task] += 1
        if s["sample_id"] in ids_seen:
            rep.add(task, where, eid, f"duplicate sample id {s['sample_id']}")
        ids_seen.add(s["sample_id"])
        ep = episodes.get(eid)
        cs = chunks.get((eid, task, s["source_episode_id"], s["instruction_index"]))
        if ep is None or cs is None or not 0 <= s["chunk_index"] < len(cs):
            rep.add(task, where, eid, f"sample {s['sample_id']} refers to a missing episode or chunk")
            continue
        c = cs[s["chunk_index"]]
        units = Units(s["forward_m"], s["turn_deg"])
        subs = [SubAction(int(x["action"]), int(x["count"])) for x in s["target"]]
        if subs != _subs(c) or s["start_step"] != c["start_step"] or s["num_atomic"] != c["num_atomic"]:
            rep.add(task, where, eid, f"sample {s['sample_id']} target differs from its chunk")
        styles = [render(subs, units, st) for st in Style]
        if s["target_text"] not in styles:
            rep.add(task, where, eid,
                    f"sample {s['sample_id']} target text {s['target_text']!r} does not render its target")
        t = s["start_step"]
        if task == "ids":
            if s["goal_step"] != t + s["num_atomic"]:
                rep.add(task, where, eid, f"sample {s['sample_id']} goal {s['goal_step']} != start + chunk")
            if len(subs) == 1 and subs[0].action == Action.STOP:
                rep.add(task, where, eid, f"sample {s['sample_id']} is a stop-only IDS triplet")
            want = [t, s["goal_step"]]
        else:
            hist = s["history_steps"]
            if hist != history_steps(t, history):
                rep.add(task, where, eid, f"sample {s['sample_id']} history {hist} != {history_steps(t, history)}")
            if any(b <= a for a, b in zip(hist, hist[1:])) or (t > 0 and any(h >= t for h in hist)):
                rep.add(task, where, eid, f"sample {s['sample_id']} history is not ascending before step {t}")
            want = hist + [t]
        refs = s["frames"]
        if [r["step"] for r in refs] != want or any(r["episode_id"] != eid for r in refs):
            rep.add(task, where, eid, f"sample {s['sample_id']} frame references {refs} != steps {want}")
        n = have.get(eid, 0)
        bad = [r["step"] for r in refs if not 0 <= r["step"] < n]
        if bad:
            rep.add(task, where, eid, f"sample {s['sample_id']} references frames {bad} that do not exist")
        if "images" in s and s["images"] is not None and len(s["images"]) != len(refs):
            rep.add(task, where, eid, f"sample {s['sample_id']} embeds {len(s['images'])} images for {len(refs)} refs")
