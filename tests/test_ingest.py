import json
import os
from pathlib import Path

import pytest

from navida_data.errors import DatasetError, InputError, TooManyRejects
from navida_data.sources.base import Episode
from navida_data.sources.synthetic import SyntheticConfig, SyntheticSource
from navida_data.stages.ingest import IngestConfig, run_ingest
from navida_data.storage import layout
from navida_data.storage.manifest import load_manifest

CFG = SyntheticConfig(episodes=7, seed=2, episodes_per_scene=4)


def tree(root: Path) -> dict[str, bytes]:
    skip = {layout.PROGRESS_DIR}
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.relative_to(root).parts[0] not in skip}


class Interrupted(SyntheticSource):
    def __init__(self, cfg, at):
        super().__init__(cfg)
        self.at = at

    def load(self, i):
        if i == self.at:
            raise KeyboardInterrupt
        return super().load(i)


class Flaky(SyntheticSource):
    """Rejects every episode whose index is in ``bad``."""

    def __init__(self, cfg, bad):
        super().__init__(cfg)
        self.bad = bad

    def load(self, i):
        if i in self.bad:
            raise InputError("ann.jsonl", "broken on purpose", self.episode_id(i), line=i + 1, kind="test")
        return super().load(i)


def test_shards_are_byte_identical_whatever_the_workers(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    run_ingest(SyntheticSource(CFG), a, IngestConfig(max_episodes=3), engine=1)
    run_ingest(SyntheticSource(CFG), b, IngestConfig(max_episodes=3), engine=2)
    ta = tree(a)
    assert ta == tree(b)
    assert sum(k.startswith("frames/") for k in ta) == 3  # 3 + 2 + 2 episodes (as even as 7 at 3 allow)


def test_interrupted_ingest_resumes_to_the_same_bytes(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    run_ingest(SyntheticSource(CFG), a, IngestConfig(max_episodes=3), engine=1)
    with pytest.raises(KeyboardInterrupt):
        run_ingest(Interrupted(CFG, at=5), b, IngestConfig(max_episodes=3), engine=1)
    assert "ingest" not in load_manifest(b)["stages"]  # claimed as a dataset, ingest not recorded
    assert len(list((b / layout.PROGRESS_DIR / "ingest").glob("shard-*.json"))) == 2  # episodes 0-2 and 3-4
    assert not list(b.rglob("*.tmp-*"))
    res = run_ingest(SyntheticSource(CFG), b, IngestConfig(max_episodes=3), engine=1)
    assert res.resumed_shards == 2
    assert tree(a) == tree(b)


def test_counts_add_up_and_rejects_are_reported(tmp_path):
    d = tmp_path / "d"
    with pytest.raises(TooManyRejects, match="2 of 7 input episodes rejected"):
        run_ingest(Flaky(CFG, {1, 4}), d, IngestConfig(max_episodes=3), engine=1)
    m = load_manifest(d)
    c = m["stages"]["ingest"]["counts"]
    assert (c["input_episodes"], c["ingested"], c["rejected"]) == (7, 5, 2)
    assert not m["stages"]["ingest"]["complete"]
    rejects = [json.loads(x) for x in (d / layout.REJECTS).read_text().splitlines()]
    assert [r["episode_id"] for r in rejects] == ["synth-s2-000001", "synth-s2-000004"]
    assert rejects[0]["file"] == "ann.jsonl" and rejects[0]["line"] == 2 and rejects[0]["reason"] == "broken on purpose"
    # allowing more rejects finishes the same dataset without redoing the work
    res = run_ingest(Flaky(CFG, {1, 4}), d, IngestConfig(max_episodes=3, max_reject_fraction=0.5), engine=1)
    assert (res.input_episodes, res.ingested, res.rejected) == (7, 5, 2)
    assert load_manifest(d)["stages"]["ingest"]["complete"]


def test_strict_fails_at_first_bad_episode(tmp_path):
    with pytest.raises(InputError, match=r"ann.jsonl:2 \(episode synth-s2-000001\): broken on purpose"):
        run_ingest(Flaky(CFG, {1}), tmp_path / "d", IngestConfig(strict=True), engine=1)


def test_duplicate_episode_ids_are_rejected(tmp_path):
    class Dup(SyntheticSource):
        def load(self, i):
            ep = super().load(i)
            if i == 2:
                ep = Episode({**ep.row, "episode_id": self.episode_id(0)}, ep.frames, origin="dup.jsonl")
            return ep

    res = run_ingest(Dup(SyntheticConfig(episodes=3, seed=2)), tmp_path / "d",
                     IngestConfig(max_reject_fraction=1.0), engine=1)
    assert res.rejected == 1 and res.rejects[0]["kind"] == "duplicate"
    assert "duplicate episode id" in res.rejects[0]["reason"] and res.rejects[0]["file"] == "dup.jsonl"


def test_refuses_to_mix_datasets(tmp_path):
    d = tmp_path / "d"
    run_ingest(SyntheticSource(SyntheticConfig(episodes=2, seed=1)), d, IngestConfig(), engine=1)
    with pytest.raises(DatasetError, match="--overwrite"):
        run_ingest(SyntheticSource(SyntheticConfig(episodes=2, seed=2)), d, IngestConfig(), engine=1)
    run_ingest(SyntheticSource(SyntheticConfig(episodes=2, seed=2)), d, IngestConfig(), overwrite=True, engine=1)
    assert load_manifest(d)["stages"]["ingest"]["source"]["seed"] == 2


# --- per-shard ingest: planning, duplicates across shards, fingerprints --------------------------

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from navida_data.sources.base import TaskSize  # noqa: E402
from navida_data.stages.ingest import changes, even_sizes, plan_shards  # noqa: E402
from tests.fixtures import navida_line, write_navida  # noqa: E402


def test_plan_shards_closes_by_episodes_and_by_bytes():
    sizes = [TaskSize(1, 60, 4000 * 60)] * 2000
    plan = plan_shards(sizes, 1000, 500 * 2**20, 1_000_000)
    assert [(r.start, r.stop) for r in plan] == [(0, 1000), (1000, 2000)]  # 4 KB frames: the count cap bites
    big = [TaskSize(1, 10, 300)] * 7
    assert [(r.start, r.stop) for r in plan_shards(big, 1000, 1000)] == [(0, 4), (4, 7)]  # the byte cap bites
    assert [(r.start, r.stop) for r in plan_shards(big, 1000, None, 25)] == [(0, 3), (3, 6), (6, 7)]  # frames
    # rejects known at planning never open a shard of their own; no tasks: one empty shard
    mixed = [TaskSize(1), TaskSize(0, 0, 0), TaskSize(1), TaskSize(0, 0, 0)]
    assert [(r.start, r.stop) for r in plan_shards(mixed, 1)] == [(0, 2), (2, 4)]
    assert plan_shards([], 5) == [range(0, 0)]
    unknown = [TaskSize(1, None, None)] * 5  # the synthetic source: by count only
    assert [(r.start, r.stop) for r in plan_shards(unknown, 2, 1, 1)] == [(0, 2), (2, 4), (4, 5)]
    # the fewest shards, as even as episodes allow: 1,800 at 1,000 at most give 900 + 900, not 1,000 + 800;
    # each split's run on its own (90 train at 60 at most: 45 + 45; then 10 val_unseen: one shard)
    eighteen = [TaskSize(1, 60, 4000 * 60)] * 1800
    assert [(r.start, r.stop) for r in plan_shards(eighteen, 1000)] == [(0, 900), (900, 1800)]
    runs = [TaskSize(1, None, None, "train")] * 90 + [TaskSize(1, None, None, "val_unseen")] * 10
    assert [(r.start, r.stop) for r in plan_shards(runs, 60)] == [(0, 45), (45, 90), (90, 100)]
    assert [(r.start, r.stop) for r in plan_shards(unknown, 4)] == [(0, 3), (3, 5)]
    assert even_sizes(1800, 1000) == [900, 900] and even_sizes(16, 3) == [3, 3, 3, 3, 2, 2]
    assert even_sizes(5, 5) == [5] and even_sizes(6, 5) == [3, 3]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 1), st.none() | st.integers(0, 50), st.none() | st.integers(0, 5000)),
                max_size=60),
       st.integers(1, 8), st.none() | st.integers(1, 9000), st.none() | st.integers(1, 90))
def test_plan_shards_properties(raw, max_episodes, max_bytes, max_frames):
    sizes = [TaskSize(e, f, b) if e else TaskSize(0, 0, 0) for e, f, b in raw]  # a known reject has no frames
    plan = plan_shards(sizes, max_episodes, max_bytes, max_frames)
    assert plan[0].start == 0 and plan[-1].stop == len(sizes)
    assert all(a.stop == b.start for a, b in zip(plan, plan[1:]))
    episodes = sum(s.episodes for s in sizes)  # one split here: one run

    def full(part, cap):
        return (sum(s.episodes for s in part) >= cap
                or (max_bytes is not None and sum(s.bytes or 0 for s in part) >= max_bytes)
                or (max_frames is not None and sum(s.frames or 0 for s in part) >= max_frames))

    share = even_sizes(episodes, max_episodes)
    for nth, r in enumerate(plan[:-1]):
        part = sizes[r.start:r.stop]
        cap = share[min(nth, len(share) - 1)]
        assert sum(s.episodes for s in part) >= 1 and sizes[r.stop].episodes == 1  # closed before an episode
        assert full(part, cap)  # a shard closes only when a cap (its share of the episodes) is reached ...
        last = max(i for i, s in enumerate(part) if s.episodes)
        assert not full(part[:last], cap) or not any(s.episodes for s in part[:last])  # ... and not earlier
    assert all(sum(s.episodes for s in sizes[r.start:r.stop]) <= max_episodes for r in plan)  # the cap holds
    assert plan_shards(sizes, max_episodes, max_bytes, max_frames) == plan  # pure
    if max_bytes is None and max_frames is None:  # by count alone: the fewest shards, none more than one apart
        per = [sum(s.episodes for s in sizes[r.start:r.stop]) for r in plan]
        assert len(plan) == max(1, -(-episodes // max_episodes))
        assert max(per) - min(per) <= 1 or episodes == 0


class Rows:
    """A frameless source whose task i yields trajectory id ``ids[i]``: repeated ids across shards."""

    name = "rows"

    def __init__(self, ids):
        self.ids = ids

    def config(self):
        return {"source": self.name, "ids": self.ids}

    def fingerprints(self):
        return {}

    def iter_tasks(self):
        return iter(range(len(self.ids)))

    def count(self):
        return len(self.ids)

    def load(self, i):
        eid = self.ids[i]
        return Episode({"episode_id": eid, "source": "rows", "split": "train", "scene_id": "", "trajectory_id": eid,
                        "source_episode_ids": [f"in{i}"], "instructions": [], "actions": [1, 0], "poses": None,
                        "timestamps_ns": None, "forward_m": 0.25, "turn_deg": 15.0, "num_frames": 0, "info": None},
                       origin="rows.jsonl")


def test_duplicates_across_shards_are_rejected_as_in_one_pass(tmp_path):
    ids = ["a", "b", "c", "a", "d", "b", "b", "e"]
    one = run_ingest(Rows(ids), tmp_path / "one", IngestConfig(max_episodes=100, max_reject_fraction=1.0), engine=1)
    many = run_ingest(Rows(ids), tmp_path / "many", IngestConfig(max_episodes=2, max_reject_fraction=1.0), engine=2)
    assert many.num_shards == 4 and one.num_shards == 1
    assert [r["input_index"] for r in many.rejects] == [3, 5, 6]
    assert many.rejects == one.rejects and many.ingested == one.ingested == 5
    assert (tmp_path / "one" / "rejects.jsonl").read_bytes() == (tmp_path / "many" / "rejects.jsonl").read_bytes()
    # a resume of the finished dataset keeps every shard (the excludes are recorded)
    again = run_ingest(Rows(ids), tmp_path / "many", IngestConfig(max_episodes=2, max_reject_fraction=1.0), engine=1)
    assert again.resumed_shards == 4 and again.rejects == many.rejects


def _navida(root: Path, n: int = 6):
    from navida_data.sources.navida import NavidaConfig, NavidaSource

    lines = [navida_line(f"e{i}", f"v{i}", [1, 2, 0]) for i in range(n)]
    ann, images = write_navida(root, lines, {f"v{i}": 3 for i in range(n)})
    return NavidaSource(NavidaConfig(ann, images)), images


def test_frame_files_are_fingerprinted_and_a_changed_frame_dir_is_refused(tmp_path):
    src, images = _navida(tmp_path / "in")
    d = tmp_path / "d"
    run_ingest(src, d, IngestConfig(max_episodes=2), engine=1)
    fp = load_manifest(d)["stages"]["ingest"]["inputs"]["frames"]
    assert fp.startswith("dirs:6:sha256:")
    f = images / "v4" / "frame_1.jpg"
    f.write_bytes(f.read_bytes() + b"\0")  # same names, another size
    from navida_data.sources.navida import NavidaConfig, NavidaSource

    with pytest.raises(DatasetError, match=r"frames changed \(frame file"):
        run_ingest(NavidaSource(NavidaConfig(src.cfg.annotations, images)), d, IngestConfig(max_episodes=2), engine=1)
    os.utime(f, ns=(1, 1))  # mtimes count too
    assert NavidaSource(NavidaConfig(src.cfg.annotations, images)).frame_fingerprints()["frames"] != fp


def test_a_partial_ingest_of_other_input_or_config_is_refused_naming_what_changed(tmp_path):
    from navida_data.sources.navida import NavidaConfig, NavidaSource

    class Interrupt(NavidaSource):
        def load(self, task):
            if task.row_id == "v3":
                raise KeyboardInterrupt
            return super().load(task)

    src, images = _navida(tmp_path / "in")
    d = tmp_path / "d"
    with pytest.raises(KeyboardInterrupt):
        run_ingest(Interrupt(src.cfg), d, IngestConfig(max_episodes=2), engine=1)
    assert (d / "_progress" / "ingest" / "shard-00000.json").exists()
    with pytest.raises(DatasetError, match=r"partial ingest of another input or config \(max_episodes 2 -> 3\)"):
        run_ingest(src, d, IngestConfig(max_episodes=3), engine=1)
    (images / "v5" / "frame_2.jpg").unlink()
    with pytest.raises(DatasetError, match=r"frames changed .*--overwrite to start over"):
        run_ingest(NavidaSource(NavidaConfig(src.cfg.annotations, images)), d, IngestConfig(max_episodes=2), engine=1)
    res = run_ingest(NavidaSource(NavidaConfig(src.cfg.annotations, images)), d, IngestConfig(max_episodes=2,
                     max_reject_fraction=1.0), engine=1, overwrite=True)
    assert res.resumed_shards == 0 and res.rejected == 1


def test_changes_names_each_changed_field():
    a = {"source": {"seed": 0, "episodes": 3}, "inputs": {"ann.jsonl": "sha256:1", "frames": "x"}, "max_episodes": 2}
    b = {"source": {"seed": 1, "episodes": 3}, "inputs": {"ann.jsonl": "sha256:2", "frames": "y"}, "max_episodes": 2}
    assert changes(a, b) == ["ann.jsonl changed (contents)", "frames changed (frame files: names, sizes or mtimes)",
                             "source.seed 0 -> 1"]


def test_changes_names_another_source_kind_and_added_or_removed_inputs():
    syn = {"source": {"source": "synthetic", "episodes": 3}, "inputs": {}, "max_episodes": 60}
    vln = {"source": {"source": "vlnce", "episodes": "e.json.gz"}, "inputs": {"e.json.gz": "sha256:1"},
           "max_episodes": 1000}
    assert changes(syn, vln) == ["source 'synthetic' -> 'vlnce'"]
    a = {"source": {"source": "navida"}, "inputs": {"a.jsonl": "sha256:1"}}
    b = {"source": {"source": "navida"}, "inputs": {"b.jsonl": "sha256:2"}}
    assert changes(a, b) == ["a.jsonl is no longer an input", "b.jsonl is a new input"]


def test_refusing_another_input_names_every_stage_that_overwrite_removes(tmp_path):
    from navida_data.core.hpac import HPACConfig
    from navida_data.stages.chunk import run_chunk

    d = tmp_path / "d"
    run_ingest(SyntheticSource(SyntheticConfig(episodes=2, seed=1)), d, IngestConfig(), engine=1)
    run_chunk(d, HPACConfig(n=1), 1, name="n1")
    with pytest.raises(DatasetError, match=r"source.seed 1 -> 2\); replacing it removes its stages ingest, chunk_n1:"):
        run_ingest(SyntheticSource(SyntheticConfig(episodes=2, seed=2)), d, IngestConfig(), engine=1)


def test_shard_jobs_carry_no_frame_bytes(tmp_path):
    import pickle

    from navida_data.stages.ingest import _ingest_shard, _ShardJob
    from navida_data.stages.runner import Job

    src, _ = _navida(tmp_path / "in", n=4)
    tasks = tuple(src.iter_tasks())
    job = Job(tmp_path / "d", "ingest", 0, "k", _ShardJob(0, tasks, src, False, 1 << 20), _ingest_shard)
    assert len(pickle.dumps(job)) < 4000


def test_ingest_is_a_stage_of_the_one_runner(tmp_path):
    """One resume path (an unreadable progress record is redone, by ingest and chunk alike), one key
    function over the identity as the entry stores it, one clearing rule (a downstream stage built
    on another ingest, named ones included, loses its files and entry)."""
    import json
    import shutil

    from navida_data.core.hpac import HPACConfig
    from navida_data.stages.chunk import run_chunk
    from navida_data.stages.ingest import identity_of
    from navida_data.stages.runner import stage_key
    from navida_data.storage import layout

    d = tmp_path / "d"
    src = SyntheticSource(SyntheticConfig(episodes=4, seed=1, episodes_per_scene=4))
    run_ingest(src, d, IngestConfig(max_episodes=2), engine=1)
    run_chunk(d, HPACConfig(seed=0), engine=1)
    entry = load_manifest(d)["stages"]["ingest"]
    assert entry["key"] == stage_key(identity_of(entry))
    plan = json.loads((d / layout.PROGRESS_DIR / "ingest" / "plan.json").read_text())
    assert plan == {"key": entry["key"], "identity": identity_of(entry)}
    before = {p.name: p.read_bytes() for p in sorted((d / "trajectories").iterdir())}
    for stage, again in (("ingest", lambda: run_ingest(src, d, IngestConfig(max_episodes=2), engine=1)),
                         ("chunk", lambda: run_chunk(d, HPACConfig(seed=0), engine=1))):
        rec = layout.progress_path(d, stage, 1)
        rec.write_bytes(b"\xff\xfe{")  # not UTF-8: not a record, whatever the stage
        res = again()
        resumed = res.resumed_shards if stage == "ingest" else res["resumed_shards"]
        assert resumed == 1 and json.loads(rec.read_text())["shard"] == 1, stage
    assert {p.name: p.read_bytes() for p in sorted((d / "trajectories").iterdir())} == before
    m = load_manifest(d)
    chunk_files = [{**f, "path": f["path"].replace("chunks/", "chunks_old/", 1)}
                   for f in m["stages"]["chunk"]["files"]["chunks"]]
    named = {**m["stages"]["chunk"], "upstream": {"ingest": "0" * 16}, "files": {"chunks_old": chunk_files}}
    m["stages"]["chunk_old"] = named
    (d / layout.MANIFEST).write_text(json.dumps(m))
    shutil.copytree(d / "chunks", d / "chunks_old")
    run_ingest(src, d, IngestConfig(max_episodes=2), engine=1)
    assert "chunk_old" not in load_manifest(d)["stages"] and not (d / "chunks_old").exists()
    assert "chunk" in load_manifest(d)["stages"] and (d / "chunks").exists()  # built on this ingest: kept


def test_overwrite_clears_by_the_one_rule_named_stages_included(tmp_path, monkeypatch):
    """--overwrite clears through the runner's one rule (``clear_stale``, the ingest replaced): a named
    downstream stage (``chunk_n1``) loses its files, records and entry exactly as under a changed
    ingest key; with an unreadable manifest the stages are found on disk; a user's file refuses it,
    and then nothing is deleted; the result is a fresh ingest's, byte for byte."""
    import shutil

    from navida_data.core.hpac import HPACConfig
    from navida_data.stages import ingest as ingest_mod
    from navida_data.stages import runner
    from navida_data.stages.chunk import run_chunk

    def files(root: Path) -> dict[str, bytes]:
        return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}

    def listing(root: Path) -> list[str]:
        return sorted(str(p.relative_to(root)) for p in root.rglob("*"))

    def dataset(root: Path) -> Path:
        run_ingest(SyntheticSource(SyntheticConfig(episodes=4, seed=1, episodes_per_scene=2)), root,
                   IngestConfig(max_episodes=2), engine=1)
        run_chunk(root, HPACConfig(seed=0), engine=1)
        run_chunk(root, HPACConfig(n=1), engine=1, name="n1")
        return root

    seen: list[tuple[bool, list[str]]] = []

    def spy(root: Path, m, stage, key, keep_own=False, replace=False):  # type: ignore[no-untyped-def]
        out = runner.clear_stale(root, m, stage, key, keep_own=keep_own, replace=replace)
        seen.append((replace, listing(root)))
        return out

    monkeypatch.setattr(ingest_mod, "clear_stale", spy)
    src = SyntheticSource(SyntheticConfig(episodes=4, seed=2, episodes_per_scene=2))
    fresh = tmp_path / "fresh"
    run_ingest(src, fresh, IngestConfig(max_episodes=2), engine=1)
    d = dataset(tmp_path / "d")
    assert "chunk_n1" in load_manifest(d)["stages"] and (d / "chunks_n1").is_dir()
    by_key = tmp_path / "by_key"
    shutil.copytree(d, by_key)
    assert runner.clear_stale(by_key, load_manifest(by_key), "ingest", "0" * 16)  # a changed ingest key
    assert load_manifest(by_key)["stages"] == {}
    seen.clear()
    run_ingest(src, d, IngestConfig(max_episodes=2), overwrite=True, engine=1)
    assert seen[0] == (True, listing(by_key))  # the one rule, and it cleared what a changed key clears
    assert listing(by_key) == sorted([layout.LOCK, layout.MANIFEST, layout.PROGRESS_DIR])
    assert files(d) == files(fresh)

    # an unreadable manifest: the stages are found on disk, named ones and stray progress included
    d2 = dataset(tmp_path / "d2")
    (d2 / layout.MANIFEST).write_text("{not json")
    (d2 / layout.PROGRESS_DIR / "chunk_old").mkdir()
    (d2 / layout.PROGRESS_DIR / "chunk_old" / "shard-00000.json").write_text("{}")
    with pytest.raises(DatasetError, match="invalid JSON"):
        run_ingest(src, d2, IngestConfig(max_episodes=2), engine=1)
    run_ingest(src, d2, IngestConfig(max_episodes=2), overwrite=True, engine=1)
    assert files(d2) == files(fresh)

    # a user's file in the directory: --overwrite is refused and deletes nothing, chunk_n1 included
    d3 = dataset(tmp_path / "d3")
    (d3 / "notes.txt").write_text("mine")
    before = files(d3)
    with pytest.raises(DatasetError, match=r"--overwrite refused.*notes\.txt"):
        run_ingest(src, d3, IngestConfig(max_episodes=2), overwrite=True, engine=1)
    assert files(d3) == before


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["train", "val_unseen"]), st.integers(1, 40)), min_size=1, max_size=6),
       st.integers(1, 12))
def test_plan_shards_splits_each_run_of_a_split_into_the_fewest_even_shards(runs, max_episodes):
    sizes = [TaskSize(1, None, None, split) for split, n in runs for _ in range(n)]
    plan = plan_shards(sizes, max_episodes)
    assert all(len({sizes[i].split for i in r}) == 1 for r in plan)  # one split per shard
    # the maximal runs of one split (neighbouring runs of the same split are one run)
    merged: list[list[int]] = []
    for split, n in runs:
        if merged and sizes[merged[-1][0]].split == split:
            merged[-1][1] += n
        else:
            merged.append([len([t for m in merged for t in range(m[1])]), n])
    at = 0
    for _, n in merged:
        mine = [r for r in plan if at <= r.start < at + n]
        assert sum(len(r) for r in mine) == n and len(mine) == -(-n // max_episodes)
        assert max(map(len, mine)) - min(map(len, mine)) <= 1 and max(map(len, mine)) <= max_episodes
        at += n
