import json
import shutil

import pyarrow as pa
import pyarrow.parquet as pq

from navida_data.reports.validate import validate
from navida_data.storage.schemas import get_schema
from navida_data.storage.shards import shard_files


def copy(src, tmp_path):
    d = tmp_path / "d"
    shutil.copytree(src, d)
    return d


def rewrite(path, fn):
    t = pq.read_table(path)
    rows = fn(t.to_pylist())
    schema = pq.read_schema(path)
    pq.write_table(pa.Table.from_pylist(rows, schema=schema), path)


def test_clean_dataset_validates(synth_dataset):
    rep = validate(synth_dataset)
    assert rep.ok, rep.problems
    assert rep.checked["ids"] > 0 and rep.checked["vln"] > 0 and rep.checked["frames"] > 0


def test_detects_hash_mismatch_and_broken_chunks(synth_dataset, tmp_path):
    d = copy(synth_dataset, tmp_path)
    p = shard_files(d, "chunks", 0)[0]

    def drop_last_chunk(rows):
        rows[0]["chunks"] = rows[0]["chunks"][:-1]
        return rows

    rewrite(p, drop_last_chunk)
    rep = validate(d)
    checks = {pr.check for pr in rep.problems}
    assert "files" in checks and "chunks" in checks
    assert any("do not concatenate" in pr.message and pr.episode for pr in rep.problems)


def test_detects_bad_history_and_dangling_reference(synth_dataset, tmp_path):
    d = copy(synth_dataset, tmp_path)

    def corrupt(rows):
        s = next(r for r in rows if len(r["history_steps"]) > 2)
        s["history_steps"] = list(reversed(s["history_steps"]))
        rows[0]["frames"][-1]["step"] = 10_000
        return rows

    rewrite(shard_files(d, "vln", 0)[0], corrupt)
    rep = validate(d, hashes=False)
    msgs = [pr.message for pr in rep.problems if pr.check == "vln"]
    assert any("not ascending" in m for m in msgs)
    assert any("do not exist" in m for m in msgs)


def test_detects_schema_drift_and_count_mismatch(synth_dataset, tmp_path):
    d = copy(synth_dataset, tmp_path)
    p = shard_files(d, "ids", 1)[0]
    t = pq.read_table(p).drop(["prompt"])
    pq.write_table(t, p)
    m = json.loads((d / "manifest.json").read_text())
    m["stages"]["ingest"]["counts"]["rejected"] = 3
    (d / "manifest.json").write_text(json.dumps(m))
    rep = validate(d, hashes=False)
    assert any(pr.check == "schema" and "missing column 'prompt'" in pr.message for pr in rep.problems)
    assert any(pr.check == "counts" for pr in rep.problems)
    assert get_schema("ids").field("prompt") is not None


def test_detects_a_chunk_row_for_the_wrong_record(synth_dataset, tmp_path):
    d = copy(synth_dataset, tmp_path)

    def mislabel(rows):
        r = next(r for r in rows if r["task"] == "ids")
        r["source_episode_id"] = "someone-else"
        return rows

    rewrite(shard_files(d, "chunks", 0)[0], mislabel)
    rep = validate(d, hashes=False)
    assert any(pr.check == "chunks" and "expected one per record chunked" in pr.message for pr in rep.problems)
    assert any(pr.check == "ids" and "missing episode or chunk" in pr.message for pr in rep.problems)
