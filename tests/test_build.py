"""The library's build: every stage of a pipeline in order, one lock, progress reported per stage."""

from __future__ import annotations

from pathlib import Path

import pytest

from navida_data.errors import TooManyRejects
from navida_data.stages.build import build
from navida_data.storage import layout
from navida_data.storage.manifest import load_manifest

PIPELINE = """[ingest]
source = "synthetic"
episodes = 4
episodes_per_scene = 2
[ingest.shards]
max_episodes = 2
[chunk]
seed = 3
[ids]
[vln]
history = 4
[engine]
workers = 1
"""


def test_build_runs_every_stage_in_order_and_reports_each(tmp_path: Path) -> None:
    p = tmp_path / "p.toml"
    p.write_text(PIPELINE)
    seen: list[tuple[str, str, int]] = []
    res = build(p, tmp_path / "d", on_stage=lambda s, entry, resumed: seen.append((s, entry["key"], resumed)))
    m = load_manifest(tmp_path / "d")
    assert [s for s, _, _ in seen] == ["ingest", "chunk", "ids", "vln"]
    assert all(key == m["stages"][s]["key"] for s, key, _ in seen)
    assert res.ingest.ingested == 4 and res.ingest.num_shards == 2
    assert list(res.stages) == ["chunk", "ids", "vln"]
    assert res.stages["vln"]["config"]["history"] == 4 and res.stages["chunk"]["config"]["seed"] == 3
    assert res.stages["ids"]["counts"]["samples"] == sum(f["rows"] for f in m["stages"]["ids"]["files"]["ids"])
    # a second build of the same pipeline resumes every shard of every stage
    seen.clear()
    build(p, tmp_path / "d", on_stage=lambda s, entry, resumed: seen.append((s, entry["key"], resumed)))
    assert [r for _, _, r in seen] == [2, 2, 2, 2]
    assert not (tmp_path / "d" / layout.LOCK).read_bytes()


def test_the_engine_argument_is_the_one_every_stage_takes(tmp_path: Path) -> None:
    from navida_data.engine import EngineConfig, LocalEngine
    from navida_data.pipeline import load_pipeline
    from navida_data.stages.build import engine_for, run_pipeline

    p = tmp_path / "p.toml"
    p.write_text(PIPELINE)
    pl = load_pipeline(p)
    assert engine_for(pl) == EngineConfig("local", 1)
    assert engine_for(pl, "ray", 4) == EngineConfig("ray", 4) and engine_for(pl, workers=2).kind == "local"
    keys = []
    for i, eng in enumerate((EngineConfig("local", 1), 2, LocalEngine(1))):
        run_pipeline(pl, tmp_path / f"d{i}", engine=eng)
        keys.append(load_manifest(tmp_path / f"d{i}")["stages"]["vln"]["files"])
    assert keys[0] == keys[1] == keys[2]


def test_a_builds_stages_share_its_workers_and_the_lock_is_free_when_it_returns(tmp_path: Path) -> None:
    import multiprocessing as mp

    from navida_data.pipeline import load_pipeline
    from navida_data.stages.build import run_pipeline
    from navida_data.storage.dataset_dir import dataset_lock

    p = tmp_path / "p.toml"
    p.write_text(PIPELINE)
    workers: dict[str, set[int]] = {}
    run_pipeline(load_pipeline(p), tmp_path / "d", engine=2,
                 on_stage=lambda s, entry, resumed: workers.setdefault(s, {c.pid for c in mp.active_children()}))
    assert len(workers["ingest"]) == 2 and workers["ingest"] == workers["chunk"] == workers["ids"] == workers["vln"]
    assert mp.active_children() == []                  # joined before the build returned
    with dataset_lock(tmp_path / "d"):                 # no worker holds the writer lock's descriptor
        pass
    assert (tmp_path / "d" / "vln").is_dir()


def test_too_many_rejects_reports_the_ingest_entry_then_raises(tmp_path: Path) -> None:
    ann = tmp_path / "a.jsonl"
    ann.write_text('{"episode_id": "1", "video_id": "v", "instruction": "go", "actions": [9]}\n')
    (tmp_path / "img").mkdir()
    p = tmp_path / "p.toml"
    p.write_text(f'[ingest]\nsource = "navida"\nannotations = "{ann}"\nimages = "{tmp_path / "img"}"\n[chunk]\n')
    seen: list[str] = []
    with pytest.raises(TooManyRejects):
        build(p, tmp_path / "d", on_stage=lambda s, entry, resumed: seen.append(f"{s}:{entry['complete']}"))
    assert seen == ["ingest:False"]


def _files(root: Path) -> dict[str, bytes]:
    """Every file of a dataset (shards, progress records, manifest, card), but its lock."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != layout.LOCK}


def _stage_by_stage(pl, out: Path) -> None:  # type: ignore[no-untyped-def]
    """The pipeline's stages one at a time, as the stage commands run them."""
    from navida_data.stages.chunk import run_chunk
    from navida_data.stages.ids import run_build_ids
    from navida_data.stages.ingest import ingest_stage
    from navida_data.stages.vln import run_build_vln

    ingest_stage(pl.source, out, pl.ingest, False, 1)
    run_chunk(out, pl.chunk, 1)
    run_build_ids(out, pl.ids, 1)
    run_build_vln(out, pl.vln, 1)


@pytest.mark.parametrize("variant", ["plain", "noised"])
def test_the_sample_stages_as_one_job_per_shard_write_what_the_stage_commands_write(tmp_path: Path,
                                                                                    variant: str) -> None:
    """A build takes each shard through chunk, ids and vln in one job; the bytes are those of the
    stages run one at a time (noised IDS re-chunks with the chunking's config, not yet recorded)."""
    from navida_data.pipeline import load_pipeline
    from navida_data.stages.build import run_pipeline

    p = tmp_path / "p.toml"
    p.write_text(PIPELINE.replace("[ids]\n", f'[ids]\nvariant = "{variant}"\n'))
    pl = load_pipeline(p)
    _stage_by_stage(pl, tmp_path / "staged")
    for workers in (1, 2):
        res = run_pipeline(pl, tmp_path / f"built{workers}", engine=workers)
        assert _files(tmp_path / f"built{workers}") == _files(tmp_path / "staged"), workers
        assert [res.stages[s]["resumed_shards"] for s in ("chunk", "ids", "vln")] == [0, 0, 0]


def test_a_build_and_the_stage_commands_resume_each_others_shards(tmp_path: Path) -> None:
    from navida_data.pipeline import load_pipeline
    from navida_data.stages.build import run_pipeline
    from navida_data.stages.chunk import run_chunk
    from navida_data.stages.ids import run_build_ids
    from navida_data.stages.ingest import ingest_stage
    from navida_data.stages.vln import run_build_vln

    p = tmp_path / "p.toml"
    p.write_text(PIPELINE)
    pl = load_pipeline(p)
    d = tmp_path / "d"
    run_pipeline(pl, d)
    before = _files(d)
    assert run_chunk(d, pl.chunk)["resumed_shards"] == 2
    assert run_build_ids(d, pl.ids)["resumed_shards"] == 2 and run_build_vln(d, pl.vln)["resumed_shards"] == 2
    assert _files(d) == before
    # a dataset chunked by the command: the build keeps the chunks and makes the samples
    e = tmp_path / "e"
    ingest_stage(pl.source, e, pl.ingest, False, 1)
    run_chunk(e, pl.chunk)
    res = run_pipeline(pl, e, engine=2)
    assert [res.stages[s]["resumed_shards"] for s in ("chunk", "ids", "vln")] == [2, 0, 0]
    assert _files(e) == before


def test_a_build_interrupted_within_a_shards_job_resumes_each_stage_where_it_stopped(tmp_path: Path,
                                                                                     monkeypatch) -> None:
    """Shard 1's job dies in its IDS step: its chunks are recorded, shard 0 is whole; a rerun keeps
    those, builds the rest, and ends with the bytes of a build never interrupted."""
    from navida_data.pipeline import load_pipeline
    from navida_data.stages import ids as ids_module
    from navida_data.stages.build import run_pipeline

    p = tmp_path / "p.toml"
    p.write_text(PIPELINE)
    pl = load_pipeline(p)
    run_pipeline(pl, tmp_path / "whole")
    real = ids_module.ids_shard

    def dies_on_shard_1(root, shard, cfg, hpac=None):  # type: ignore[no-untyped-def]
        if shard == 1:
            raise KeyboardInterrupt
        return real(root, shard, cfg, hpac)

    monkeypatch.setattr(ids_module, "ids_shard", dies_on_shard_1)
    d = tmp_path / "d"
    with pytest.raises(KeyboardInterrupt):
        run_pipeline(pl, d)
    assert "ids" not in load_manifest(d)["stages"] and "chunk" not in load_manifest(d)["stages"]
    assert (d / layout.PROGRESS_DIR / "chunk" / "shard-00001.json").is_file()
    monkeypatch.setattr(ids_module, "ids_shard", real)
    res = run_pipeline(pl, d)
    assert [res.stages[s]["resumed_shards"] for s in ("chunk", "ids", "vln")] == [2, 1, 1]
    assert _files(d) == _files(tmp_path / "whole")


def test_run_stages_checks_every_upstream_before_it_clears_anything(tmp_path: Path) -> None:
    """A stage after the one it is built on, and a missing upstream: refused before any output goes."""
    from navida_data.core.hpac import HPACConfig
    from navida_data.errors import DatasetError
    from navida_data.stages.chunk import chunk_spec
    from navida_data.stages.ids import IDSConfig, ids_spec
    from navida_data.stages.runner import run_stages

    p = tmp_path / "p.toml"
    p.write_text(PIPELINE)
    d = tmp_path / "d"
    build(p, d)
    before = _files(d)
    with pytest.raises(ValueError, match="must come before it"):
        run_stages(d, [ids_spec(IDSConfig()), chunk_spec(HPACConfig(seed=4))])
    with pytest.raises(DatasetError, match="chunk_x"):  # ids on a named chunking never made
        run_stages(d, [chunk_spec(HPACConfig(seed=4)), ids_spec(IDSConfig(chunking="x"))])
    assert _files(d) == before
