import shutil

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest

from navida_data.core.hpac import HPACConfig
from navida_data.errors import DatasetError
from navida_data.reader import DEFAULT_SIZE, Decode, Reader, ShardFrames, decode_image
from navida_data.sources.synthetic import SyntheticConfig, SyntheticSource
from navida_data.stages.chunk import run_chunk
from navida_data.stages.ids import IDSConfig, run_build_ids
from navida_data.stages.ingest import IngestConfig, run_ingest
from navida_data.stages.vln import VLNConfig, run_build_vln
from navida_data.storage.schemas import image_bytes
from navida_data.storage.shards import WriterConfig, read_shard, shard_files


def _frames(root, shard):
    t = read_shard(root, "frames", shard, columns=["episode_id", "step", "image"])
    return {(e, s): b for e, s, b in zip(t.column("episode_id").to_pylist(), t.column("step").to_pylist(),
                                         image_bytes(t.column("image")))}


def test_samples_in_shard_order_with_their_frames(synth_dataset):
    r = Reader(synth_dataset)
    assert r.configs == ["ids", "vln"] and r.num_shards == 2
    for config in ("ids", "vln"):
        got = list(r.iter_samples(config))
        want = [row for k in range(r.num_shards) for row in read_shard(synth_dataset, config, k).to_pylist()]
        assert [s["sample_id"] for s in got] == [w["sample_id"] for w in want]
        assert len(got) == r.num_samples(config) == sum(r.shard_samples(config).values())
        for k in range(r.num_shards):
            lookup = _frames(synth_dataset, k)
            for s in r.iter_samples(config, shards=[k]):
                assert s["images"] == [lookup[(f["episode_id"], f["step"])] for f in s["frames"]]
    no_images = next(r.iter_samples("vln", images=False, columns=["prompt"]))
    assert "images" not in no_images and set(no_images) == {"sample_id", "frames", "prompt"}


def test_decoded_image_equals_opencv_decode_of_the_stored_bytes(synth_dataset):
    r = Reader(synth_dataset)
    raw = next(r.iter_samples("vln", shards=[1]))
    full = next(r.iter_samples("vln", shards=[1], decode=Decode(size=None)))
    resized = next(r.iter_samples("vln", shards=[1], decode=True))
    for b, a, c in zip(raw["images"], full["images"], resized["images"]):
        bgr = cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_COLOR)
        assert np.array_equal(a, bgr[:, :, ::-1])
        want = cv2.resize(bgr, DEFAULT_SIZE, interpolation=cv2.INTER_LINEAR)[:, :, ::-1]
        assert c.shape == (252, 308, 3) and c.dtype == np.uint8 and np.array_equal(c, want)


def test_a_frame_is_decoded_once_per_shard_pass(synth_dataset):
    seen: dict[tuple[str, int], int] = {}
    for s in Reader(synth_dataset).iter_samples("vln", shards=[0], decode=True):
        for f, img in zip(s["frames"], s["images"]):
            key = (f["episode_id"], f["step"])
            assert seen.setdefault(key, id(img)) == id(img)  # the same array, not a second decode
    assert len(seen) > 10


def test_embedded_shards_give_the_same_images(synth_dataset, tmp_path):
    emb = tmp_path / "emb"
    shutil.copytree(synth_dataset, emb)
    run_build_ids(emb, IDSConfig(embed_images=True), 1)
    run_build_vln(emb, VLNConfig(embed_images=True), 1)
    a, b = Reader(synth_dataset), Reader(emb)
    assert b.is_embedded("ids") and not a.is_embedded("ids")
    for config in ("ids", "vln"):
        for x, y in zip(a.iter_samples(config, decode=True), b.iter_samples(config, decode=True), strict=True):
            assert x["sample_id"] == y["sample_id"]
            assert all(np.array_equal(i, j) for i, j in zip(x["images"], y["images"], strict=True))
    one = next(b.iter_samples("ids", images=False))
    assert "images" not in one


def test_frames_are_read_once_by_row_group(tmp_path):
    root = tmp_path / "d"
    run_ingest(SyntheticSource(SyntheticConfig(episodes=2, seed=3, episodes_per_scene=2)), root,
               IngestConfig(max_episodes=4, writer=WriterConfig(row_group_bytes=40_000)), engine=1)
    run_chunk(root, HPACConfig(), 1)
    run_build_vln(root, VLNConfig(), 1)
    groups = sum(pq.ParquetFile(p).metadata.num_row_groups for p in shard_files(root, "frames", 0))
    assert groups >= 2  # one per episode here
    frames = ShardFrames(root, 0, None)
    lookup = _frames(root, 0)
    for s in Reader(root).iter_samples("vln", images=False):
        assert frames.get(s["frames"], s["sample_id"]) == [lookup[(f["episode_id"], f["step"])] for f in s["frames"]]
        assert len(frames.frames) <= 2  # only the episodes in use are held
    assert frames.reads == groups


def test_sample_by_id_and_errors(synth_dataset, tmp_path):
    r = Reader(synth_dataset)
    s = r.sample("synth-s0-000004:vln:00:003", decode=True)
    assert s["config"] == "vln" and len(s["images"]) == len(s["frames"])
    assert s["images"][0].shape == (252, 308, 3)
    with pytest.raises(DatasetError, match="no sample with id"):
        r.sample("nope:ids:000")
    with pytest.raises(DatasetError, match="unknown samples config 'chunks'"):
        list(r.iter_samples("chunks"))
    with pytest.raises(DatasetError, match="no shard 7"):
        list(r.iter_samples("ids", shards=[7]))
    with pytest.raises(DatasetError, match="cannot be decoded"):
        decode_image(b"not an image")
    only_ids = tmp_path / "only"
    run_ingest(SyntheticSource(SyntheticConfig(episodes=2, seed=0)), only_ids, IngestConfig(), engine=1)
    run_chunk(only_ids, HPACConfig(), 1)
    run_build_ids(only_ids, IDSConfig(), 1)
    with pytest.raises(DatasetError, match="run `navida-data build-vln"):
        list(Reader(only_ids).iter_samples("vln"))
