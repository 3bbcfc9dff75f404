import os

import pyarrow.parquet as pq
import pytest

from navida_data.storage.schemas import to_table
from navida_data.storage.shards import ShardWriter, WriterConfig, read_shard, sha256_file, shard_files


def frames(n, start=0, size=1000):
    return to_table({"episode_id": ["e"] * n, "step": list(range(start, start + n)),
                     "image": [{"bytes": os.urandom(size), "path": None} for _ in range(n)], "format": ["jpeg"] * n,
                     "width": [4] * n, "height": [3] * n}, "frames")


def test_rolls_over_by_rows_and_bytes(tmp_path):
    with ShardWriter(tmp_path, "frames", 0, WriterConfig(max_rows=25, max_bytes=10**9, row_group_bytes=10**9)) as w:
        for i in range(6):
            w.write(frames(10, 10 * i))
    assert [r.rows for r in w.records] == [20, 20, 20]
    with ShardWriter(tmp_path, "frames", 1, WriterConfig(max_rows=10**9, max_bytes=15_000)) as w:
        for i in range(4):
            w.write(frames(10, 10 * i))
    assert [r.rows for r in w.records] == [10, 10, 10, 10]
    assert read_shard(tmp_path, "frames", 1).column("step").to_pylist() == list(range(40))
    for r in w.records:
        assert sha256_file(tmp_path / r.path) == r.sha256


def test_images_uncompressed_other_columns_zstd(tmp_path):
    with ShardWriter(tmp_path, "frames", 0) as w:
        w.write(frames(5))
    md = pq.ParquetFile(shard_files(tmp_path, "frames", 0)[0]).metadata.row_group(0)
    comp = {md.column(i).path_in_schema: md.column(i).compression for i in range(md.num_columns)}
    assert comp["image.bytes"] == "UNCOMPRESSED" and comp["image.path"] == "UNCOMPRESSED"
    enc = {md.column(i).path_in_schema: md.column(i).encodings for i in range(md.num_columns)}
    assert "RLE_DICTIONARY" not in enc["image.bytes"] and "PLAIN" in enc["image.bytes"]
    assert comp["episode_id"] == "ZSTD" and comp["step"] == "ZSTD"


def test_row_groups_split_by_bytes(tmp_path):
    with ShardWriter(tmp_path, "frames", 0, WriterConfig(row_group_bytes=20_000)) as w:
        for i in range(5):
            w.write(frames(10, 10 * i))
    assert pq.ParquetFile(shard_files(tmp_path, "frames", 0)[0]).metadata.num_row_groups >= 2


def test_abort_leaves_nothing(tmp_path):
    with pytest.raises(RuntimeError):
        with ShardWriter(tmp_path, "frames", 0) as w:
            w.write(frames(3))
            w._flush()
            raise RuntimeError("interrupted")
    assert list((tmp_path / "frames").iterdir()) == []
