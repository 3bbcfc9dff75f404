import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navida_data.storage import columns
from navida_data.storage.schemas import CHUNK, FRAME_REF, HF_IMAGE, SUB_ACTION, get_schema
from navida_data.storage.shards import shard_files


@pytest.mark.parametrize("name", ["trajectories", "chunks", "ids", "vln"])
def test_tables_equal_pyarrows_conversion_and_slices_keep_their_sizes(synth_dataset, name):
    schema = get_schema(name)
    rows = pq.read_table(shard_files(synth_dataset, name, 0)[0]).to_pylist()
    cols = {f.name: [r[f.name] for r in rows] for f in schema}
    want = pa.Table.from_pylist(rows, schema=schema)
    got = columns.table(cols, schema)
    if name == "trajectories":  # nullable columns hold None: left to pyarrow
        assert got is None
        return
    assert got is not None and got.equals(want) and got.schema.equals(schema, check_metadata=True)
    for lo, n in ((0, 1), (1, 3), (2, len(rows) - 2)):  # a shard writer's roll-over and row groups see nbytes
        assert got.slice(lo, n).nbytes == pa.Table.from_pylist(rows[lo:lo + n], schema=schema).nbytes
    assert columns.rows(cols) == rows


def test_flat_list_columns_equal_nested_ones():
    t = pa.list_(FRAME_REF)
    nested = [[{"episode_id": "a", "step": 0}, {"episode_id": "a", "step": 3}], [], [{"episode_id": "é", "step": 1}]]
    flat = columns.Flat([2, 0, 1], {"episode_id": ["a", "a", "é"], "step": [0, 3, 1]})
    assert columns.array(t, flat).equals(pa.array(nested, t)) and columns.array(t, nested).equals(pa.array(nested, t))
    assert columns.pylist(flat) == nested
    chunk = pa.list_(CHUNK)
    value = [[{"start_step": 0, "num_atomic": 3, "sub_actions": [{"action": 1, "count": 3}]}]]
    assert columns.array(chunk, value).equals(pa.array(value, chunk))
    img = [[{"bytes": b"\xff\xd8", "path": "e/frame_0"}]]
    assert columns.array(pa.list_(HF_IMAGE), img).equals(pa.array(img, pa.list_(HF_IMAGE)))


@pytest.mark.parametrize("t, values", [
    (pa.int8(), [1, 200]), (pa.int32(), [1, None]), (pa.int32(), [1.5]), (pa.int32(), [True]),
    (pa.string(), ["a", None]), (pa.string(), [b"a"]), (pa.float64(), ["1"]), (pa.list_(SUB_ACTION), [None]),
    (pa.list_(SUB_ACTION), [[{"action": 1}]]), (pa.binary(), ["a"]),
])
def test_values_it_does_not_build_are_left_to_pyarrow(t, values):
    assert columns.table({"x": values}, pa.schema([("x", t)])) is None


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.text(max_size=8), st.integers(-2**31, 2**31 - 1), st.floats(allow_nan=False),
                          st.lists(st.tuples(st.integers(-128, 127), st.integers(-128, 127)), max_size=4),
                          st.binary(max_size=6)), max_size=12))
def test_any_rows_build_as_pyarrow_builds_them(rows):
    schema = pa.schema([("s", pa.string()), ("i", pa.int32()), ("f", pa.float64()), ("subs", pa.list_(SUB_ACTION)),
                        ("b", pa.binary())])
    dicts = [{"s": s, "i": i, "f": f, "subs": [{"action": a, "count": c} for a, c in subs], "b": b}
             for s, i, f, subs, b in rows]
    got = columns.table({f.name: [d[f.name] for d in dicts] for f in schema}, schema)
    assert got is not None and got.equals(pa.Table.from_pylist(dicts, schema=schema))


@pytest.mark.parametrize("name", ["chunks", "ids", "vln"])
def test_slice_sizes_computed_at_once_equal_each_slices_nbytes(synth_dataset, name):
    schema = get_schema(name)
    rows = pq.read_table(shard_files(synth_dataset, name, 0)[0]).to_pylist()
    t = columns.table({f.name: [r[f.name] for r in rows] for f in schema}, schema)
    for counts in ([len(rows)], [1] * len(rows), [2, len(rows) - 3, 1]):
        off, want = 0, []
        for n in counts:
            want.append(t.slice(off, n).nbytes)
            off += n
        assert columns.slice_nbytes(t, counts) == want
    assert columns.slice_nbytes(t, [0, len(rows)]) is None  # an empty slice: ask the slice
    assert columns.slice_nbytes(pa.Table.from_pylist(rows[:2], schema=schema), [1, 1]) in (None, [
        pa.Table.from_pylist(rows[:1], schema=schema).nbytes, pa.Table.from_pylist(rows[1:2], schema=schema).nbytes])


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.text(max_size=5), st.lists(st.integers(0, 3), min_size=1, max_size=3),
                          st.lists(st.text(max_size=3), max_size=3)), min_size=1, max_size=10),
       st.data())
def test_slice_sizes_of_any_table(rows, data):
    schema = pa.schema([("s", pa.string()), ("l", pa.list_(pa.int8())), ("ls", pa.list_(pa.string()))])
    t = columns.table({"s": [r[0] for r in rows], "l": [r[1] for r in rows], "ls": [r[2] for r in rows]}, schema)
    cuts = sorted(data.draw(st.sets(st.integers(1, len(rows) - 1), max_size=len(rows) - 1)) if len(rows) > 1 else [])
    bounds = [0, *cuts, len(rows)]
    counts = [b - a for a, b in zip(bounds, bounds[1:])]
    assert columns.slice_nbytes(t, counts) == [t.slice(a, b - a).nbytes for a, b in zip(bounds, bounds[1:])]
