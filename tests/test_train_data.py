"""The training data's frame cache (navida_data.train.data.frame_cache)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from navida_data.errors import DatasetError
from navida_data.reader import Decode, Reader, decode_image
from navida_data.storage.schemas import image_bytes_array
from navida_data.storage.shards import read_shard
from navida_data.train.data import frame_cache

DECODE = Decode((32, 16), "area")


def _frames(root: Path) -> dict[tuple[str, int], bytes]:
    out = {}
    for shard in range(Reader(root).num_shards):
        t = read_shard(root, "frames", shard, columns=["episode_id", "step", "image"])
        blobs = image_bytes_array(t.column("image"))
        for j, (e, s) in enumerate(zip(t.column("episode_id").to_pylist(), t.column("step").to_pylist())):
            out[(e, int(s))] = blobs[j].as_py()
    return out


def test_frames_decoded_once_each_in_key_order(synth_dataset: Path) -> None:
    frames = _frames(synth_dataset)
    needed = set(list(frames)[::3])                      # a subset, spread over both shards
    images, index = frame_cache(synth_dataset, "train", DECODE, None, needed)
    assert sorted(index) == sorted(needed) and sorted(index.values()) == list(range(len(needed)))
    assert images.shape == (len(needed), 16, 32, 3)
    for key, i in index.items():
        np.testing.assert_array_equal(images[i], decode_image(frames[key], DECODE))


def test_workers_give_the_same_array_and_cache(synth_dataset: Path, tmp_path: Path) -> None:
    needed = set(_frames(synth_dataset))
    one, index1 = frame_cache(synth_dataset, "train", DECODE, tmp_path / "a", needed)
    two, index2 = frame_cache(synth_dataset, "train", DECODE, tmp_path / "b", needed, workers=2)
    assert index1 == index2
    np.testing.assert_array_equal(one, two)
    files_a, files_b = sorted((tmp_path / "a").iterdir()), sorted((tmp_path / "b").iterdir())
    assert [p.name for p in files_a] == [p.name for p in files_b] and len(files_a) == 2
    assert all(a.read_bytes() == b.read_bytes() for a, b in zip(files_a, files_b))


def test_the_cache_is_read_back_memory_mapped(synth_dataset: Path, tmp_path: Path) -> None:
    needed = set(_frames(synth_dataset))
    first, index = frame_cache(synth_dataset, "train", DECODE, tmp_path, needed, workers=2)
    again, index2 = frame_cache(synth_dataset, "train", DECODE, tmp_path, set(list(needed)[:5]))
    assert isinstance(again, np.memmap) and index2 == index
    np.testing.assert_array_equal(first, again)


def test_a_frame_missing_from_the_table_is_an_error(synth_dataset: Path) -> None:
    needed = {*list(_frames(synth_dataset))[:4], ("no-such-episode", 0)}
    for workers in (1, 2):
        with pytest.raises(DatasetError, match="1 frames that samples of split 'train' use are missing"):
            frame_cache(synth_dataset, "train", DECODE, None, needed, workers)
