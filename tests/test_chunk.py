import shutil

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navida_data.core.hpac import Generator, HPACConfig, IdsPer, chunk_episode, record_key
from navida_data.core.records import Record, row_records
from navida_data.errors import ConfigError
from navida_data.stages.chunk import chunk_counts, chunk_rows, chunk_table, run_chunk
from navida_data.storage import layout
from navida_data.storage.manifest import load_manifest
from navida_data.storage.schemas import get_schema, to_table
from navida_data.storage.shards import read_shard, shard_files
from tests.test_ingest import tree


def _ins(src, j, text="go"):
    return {"text": text, "language": "en", "instruction_id": f"{src}-{j}", "source_episode_id": src,
            "instruction_index": j}


def _row(instructions, actions=(1, 1, 1, 2, 2, 1, 1, 1, 3, 1, 1, 0), eid="t"):
    return {"episode_id": eid, "source_episode_ids": sorted({i["source_episode_id"] for i in instructions}),
            "instructions": instructions, "actions": list(actions)}


def test_chunk_rows_one_per_task_and_record():
    rows = chunk_rows(_row([_ins("e", 0)]), HPACConfig())
    assert [r["task"] for r in rows] == ["vln", "ids"]
    assert all(sum(c["num_atomic"] for c in r["chunks"]) == 12 for r in rows)
    assert {(r["source_episode_id"], r["instruction_index"]) for r in rows} == {("e", 0)}


def test_records_are_instructions_of_input_episodes():
    # three R2R-CE episodes over one path; a StreamVLN entry with three instructions; a robot log
    assert row_records(_row([_ins("a", 0), _ins("b", 0), _ins("c", 0)])) == [("a", 0), ("b", 0), ("c", 0)]
    assert row_records(_row([_ins("s", 0), _ins("s", 1), _ins("s", 2)])) == [("s", 0), ("s", 1), ("s", 2)]
    assert row_records({"episode_id": "log", "source_episode_ids": ["log"], "instructions": []}) == [("log", 0)]
    # instructions written without record fields (older sources): the row and the position
    assert row_records({"episode_id": "r", "instructions": [{"text": "x"}, {"text": "y"}]}) == [("r", 0), ("r", 1)]


def test_each_record_draws_its_own_chunks_and_ids_per_trajectory_draws_once():
    row = _row([_ins("a", 0), _ins("b", 0), _ins("c", 0)], actions=[1, 1, 2, 2, 1, 1, 3, 3, 1, 1] * 4 + [0])
    cfg = HPACConfig(seed=3)
    rows = chunk_rows(row, cfg)
    for task in ("vln", "ids"):
        mine = [r for r in rows if r["task"] == task]
        assert [(r["source_episode_id"], r["instruction_index"]) for r in mine] == [("a", 0), ("b", 0), ("c", 0)]
        assert len({str(r["chunks"]) for r in mine}) == 3  # independent draws
        for r in mine:  # seeded by (seed, task, record) only
            want = chunk_episode(row["actions"], record_key(r["source_episode_id"], 0), task, cfg)
            assert [c["num_atomic"] for c in r["chunks"]] == [c.num_atomic for c in want]
    dedup = chunk_rows(row, HPACConfig(seed=3, ids_per="trajectory"))
    ids = [r for r in dedup if r["task"] == "ids"]
    assert len(ids) == 1 and ids[0]["source_episode_id"] == "a"
    assert ids[0]["chunks"] == next(r for r in rows if r["task"] == "ids")["chunks"]  # the first record's
    assert [r for r in dedup if r["task"] == "vln"] == [r for r in rows if r["task"] == "vln"]
    shared = chunk_rows(row, HPACConfig(seed=3, shared_chunking=True))
    assert [r["chunks"] for r in shared if r["task"] == "ids"] == [r["chunks"] for r in shared if r["task"] == "vln"]


def test_ids_per_is_validated():
    assert HPACConfig(ids_per="trajectory").ids_per is IdsPer.trajectory
    with pytest.raises(ConfigError, match="ids_per must be one of"):
        HPACConfig(ids_per="episode")


def test_record_key_ignores_everything_but_the_record():
    assert Record("12", 0).key == record_key("12", 0) != record_key("12", 1)


def test_rechunking_with_another_seed_changes_chunks_and_clears_samples(synth_dataset, tmp_path):
    d = tmp_path / "d"
    shutil.copytree(synth_dataset, d)
    before = pq.read_table(shard_files(d, "chunks", 0)[0]).to_pylist()
    run_chunk(d, HPACConfig(seed=99), engine=1)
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
    entry = run_chunk(d, HPACConfig(seed=0), engine=1)
    assert entry["resumed_shards"] == 1
    assert not list(d.rglob("*.tmp-*"))
    assert tree(d) == tree(synth_dataset)


TRAJ_COLUMNS = ["episode_id", "source_episode_ids", "instructions", "actions"]
rows_st = st.lists(st.tuples(  # instructions (source episode, index; None: a field the source left out), actions
    st.lists(st.tuples(st.sampled_from(["a", "b", "c", None]), st.sampled_from([0, 1, 2, None])), max_size=3),
    st.lists(st.sampled_from([0, 1, 1, 2, 3]), max_size=30), st.lists(st.sampled_from(["x", "y"]), max_size=2)),
    max_size=6)
hpac_st = st.builds(HPACConfig, p=st.sampled_from([0.0, 0.7, 1.0]), n=st.integers(1, 4),
                    max_units=st.integers(1, 3), seed=st.integers(0, 9), shared_chunking=st.booleans(),
                    ids_per=st.sampled_from(list(IdsPer)), generator=st.sampled_from(list(Generator)))


def _traj_table(spec):
    rows = [{"episode_id": f"t{k}", "source_episode_ids": srcs, "actions": actions,
             "instructions": [{**_ins(s, j), "source_episode_id": s, "instruction_index": j} for s, j in ins]}
            for k, (ins, actions, srcs) in enumerate(spec)]
    schema = get_schema("trajectories")
    return pa.Table.from_pylist(rows, schema=pa.schema([schema.field(c) for c in TRAJ_COLUMNS])), rows


@settings(max_examples=60, deadline=None)
@given(rows_st, hpac_st)
def test_chunk_table_equals_the_rows_chunked_one_by_one(spec, cfg):
    table, rows = _traj_table(spec)
    want = to_table([c for r in rows for c in chunk_rows(r, cfg)], "chunks")
    got = chunk_table(table, cfg)
    assert got.schema.equals(want.schema, check_metadata=True)
    assert got.equals(want)
    assert chunk_counts(got, len(rows))["records"] == sum(len(ins) or len(srcs) or 1 for ins, _, srcs in spec)


@settings(max_examples=30, deadline=None)
@given(rows_st, hpac_st, st.data())
def test_a_row_chunks_the_same_alone_or_in_any_shard(spec, cfg, data):
    table, _ = _traj_table(spec)
    whole = chunk_table(table, cfg).to_pylist()
    order = data.draw(st.permutations(range(table.num_rows)))
    shuffled = chunk_table(table.take(order) if order else table, cfg).to_pylist()
    for k in range(table.num_rows):
        alone = chunk_table(table.slice(k, 1), cfg).to_pylist()
        assert alone == [c for c in whole if c["episode_id"] == f"t{k}"]
        assert alone == [c for c in shuffled if c["episode_id"] == f"t{k}"]


def test_the_generator_is_in_the_stage_key_so_a_resume_never_mixes(synth_dataset, tmp_path):
    d = tmp_path / "d"
    shutil.copytree(synth_dataset, d)
    assert load_manifest(d)["stages"]["chunk"]["config"]["generator"] == "splitmix64"
    before = [pq.read_table(p) for k in (0, 1) for p in shard_files(d, "chunks", k)]
    entry = run_chunk(d, HPACConfig(generator="pcg64"), engine=1)
    assert entry["resumed_shards"] == 0 and entry["config"]["generator"] == "pcg64"
    old = [pq.read_table(p) for k in (0, 1) for p in shard_files(d, "chunks", k)]
    assert [t.to_pylist() for t in old] != [t.to_pylist() for t in before]
    rows = read_shard(d, "trajectories", 0, columns=TRAJ_COLUMNS).to_pylist()
    assert old[0].to_pylist() == [c for r in rows for c in chunk_rows(r, HPACConfig(generator="pcg64"))]
    assert "ids" not in load_manifest(d)["stages"]
    assert run_chunk(d, HPACConfig(), engine=1)["resumed_shards"] == 0
    assert tree(d / "chunks") == tree(synth_dataset / "chunks")


def test_chunk_table_of_a_sliced_table_is_that_of_its_rows():
    """The list columns are read through their offsets (a slice of a table chunks as its own rows)."""
    rows = [{"episode_id": f"e{i}", "source_episode_ids": [f"s{i}"] if i % 3 else [],
             "instructions": [{"text": "go", "language": "en", "instruction_id": f"i{i}",
                               "source_episode_id": None if i % 4 == 0 else f"s{i}",
                               "instruction_index": None if i % 5 == 0 else 0}] if i % 2 else [],
             "actions": [1, 1, 2, 3, 1, 0][: 2 + i % 5] + [0]} for i in range(40)]
    from navida_data.storage.schemas import get_schema

    schema = get_schema("trajectories")
    t = pa.Table.from_pylist(rows, schema=pa.schema([schema.field(c) for c in rows[0]]))
    part = t.slice(7, 21)
    whole = pa.Table.from_pylist(part.to_pylist(), schema=part.schema)
    assert chunk_table(part, HPACConfig(seed=3)).equals(chunk_table(whole, HPACConfig(seed=3)))
