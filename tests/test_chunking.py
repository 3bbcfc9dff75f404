import shutil

import pyarrow.parquet as pq

from navida_data import layout
from navida_data.chunking import chunk_rows, run_chunk
from navida_data.hpac import HPACConfig
from navida_data.manifest import load_manifest
from navida_data.shards import shard_files
from tests.test_ingest import tree


def test_chunk_rows_one_per_task():
    rows = chunk_rows("e", [1, 1, 1, 2, 2, 0], HPACConfig())
    assert [r["task"] for r in rows] == ["vln", "ids"]
    assert all(sum(c["num_atomic"] for c in r["chunks"]) == 6 for r in rows)


def test_rechunking_with_another_seed_changes_chunks_and_clears_samples(synth_dataset, tmp_path):
    d = tmp_path / "d"
    shutil.copytree(synth_dataset, d)
    before = pq.read_table(shard_files(d, "chunks", 0)[0]).to_pylist()
    run_chunk(d, HPACConfig(seed=99), workers=1)
    after = pq.read_table(shard_files(d, "chunks", 0)[0]).to_pylist()
    assert before != after
    m = load_manifest(d)
    assert "ids" not in m["stages"] and "vln" not in m["stages"]
    assert not (d / "ids").exists()


def test_interrupted_stage_resumes(synth_dataset, tmp_path):
    d = tmp_path / "d"
    shutil.copytree(synth_dataset, d)
    # shard 1 never finished: its progress record and files are gone, a temporary file is left
    layout.progress_path(d, "chunk", 1).unlink()
    for p in shard_files(d, "chunks", 1):
        p.rename(p.with_name(p.name + ".tmp-123"))
    entry = run_chunk(d, HPACConfig(seed=0), workers=1)
    assert entry["resumed_shards"] == 1
    assert not list(d.rglob("*.tmp-*"))
    assert tree(d) == tree(synth_dataset)
