import shutil
from collections import Counter

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch.utils.data import DataLoader

import navida_data.train.loader as loader_mod
from navida_data.core.hpac import HPACConfig
from navida_data.errors import ConfigError, DatasetError
from navida_data.reader import Decode, Reader
from navida_data.sources.synthetic import SyntheticConfig, SyntheticSource
from navida_data.stages.chunk import run_chunk
from navida_data.stages.ids import IDSConfig, run_build_ids
from navida_data.stages.ingest import IngestConfig, run_ingest
from navida_data.stages.vln import VLNConfig, run_build_vln
from navida_data.storage.schemas import image_bytes
from navida_data.storage.shards import WriterConfig, read_shard
from navida_data.train import LoaderConfig, NavidaDataset, NavidaLoader, collate
from navida_data.train.loader import batches_of, rank_positions, round_robin, shuffled, worker_span
from tests.conftest import build_synthetic

SMALL = Decode(size=(32, 24))


@pytest.fixture(scope="module")
def four_shards(tmp_path_factory):
    return build_synthetic(tmp_path_factory.mktemp("loader") / "d", episodes=4, shard_episodes=1)


@pytest.fixture(scope="module")
def one_shard(tmp_path_factory):
    """Four episodes in one shard whose frames span several row groups; every scene ``train``."""
    root = tmp_path_factory.mktemp("loader1") / "d"
    run_ingest(SyntheticSource(SyntheticConfig(episodes=4, seed=1, episodes_per_scene=2, val_every=0,
                                               instructions_per_episode=3)), root,
               IngestConfig(max_episodes=4, writer=WriterConfig(row_group_bytes=150_000)), engine=1)
    run_chunk(root, HPACConfig(seed=1), 1)
    run_build_ids(root, IDSConfig(), 1)
    run_build_vln(root, VLNConfig(), 1)
    return root


def _ids(root, split=None, configs=("ids", "vln")):
    r = Reader(root)
    return sorted(s["sample_id"] for c in configs for s in r.iter_samples(c, images=False, columns=["split"])
                  if split is None or s["split"] == split)


def _epoch(root, epoch=0, **kw):
    ds = NavidaDataset(root, LoaderConfig(decode=SMALL, **kw))
    ds.set_epoch(epoch)
    return [s["sample_id"] for s in ds]


def test_the_package_names_the_loader():
    import navida_data.train as t

    assert (t.NavidaDataset, t.LoaderConfig, t.collate) == (NavidaDataset, LoaderConfig, collate)


# 1. splits


def test_split_defaults_to_train_and_reads_one_split(synth_val_dataset, monkeypatch):
    train, val = _ids(synth_val_dataset, "train"), _ids(synth_val_dataset, "val_unseen")
    assert train and val
    assert sorted(_epoch(synth_val_dataset)) == train
    assert sorted(_epoch(synth_val_dataset, split="val_unseen")) == val
    assert sorted(_epoch(synth_val_dataset, split=None)) == sorted(train + val)
    assert NavidaDataset(synth_val_dataset).num_samples() == {
        c: len(_ids(synth_val_dataset, "train", (c,))) for c in ("vln", "ids")}
    # without the trajectories' split per shard, the rows' split column says the same
    monkeypatch.setattr(loader_mod, "shard_splits", lambda root, m: {})
    assert sorted(_epoch(synth_val_dataset, split="val_unseen")) == val
    with pytest.raises(ConfigError, match="split 'test'.*a rank would get nothing"):
        NavidaDataset(synth_val_dataset, LoaderConfig(split="test"))


# 2. equal parts per rank


@pytest.mark.parametrize("world,nw,drop_last", [(2, 2, False), (3, 0, False), (3, 2, True), (5, 0, True)])
def test_every_rank_gets_the_same_number_of_batches(four_shards, world, nw, drop_last):
    every = _ids(four_shards)
    n = len(every)
    got, steps = [], set()
    for rank in range(world):
        ds = NavidaDataset(four_shards, LoaderConfig(rank=rank, world_size=world, shuffle_buffer=16, seed=3,
                                                     decode=SMALL, drop_last=drop_last))
        loader = NavidaLoader(ds, batch_size=5, num_workers=nw)
        batches = []
        for b in loader:
            assert b["images"].shape[0] == int(b["num_images"].sum())
            batches.append(b["sample_id"])
        steps.add((len(batches), len(loader), ds.num_batches(5, nw), sum(map(len, batches))))
        got += [s for b in batches for s in b]
    assert len(steps) == 1 and len({*list(steps)[0][:3]}) == 1, steps
    m = n // world if drop_last else -(-n // world)
    assert len(got) == world * m
    if drop_last:  # each sample at most once; n % world dropped
        assert len(set(got)) == len(got) and set(got) <= set(every) and n - len(got) == n % world
    else:  # each sample once, and world * m - n of them padded once more
        assert set(got) == set(every) and len(got) - n == world * m - n < world


def test_a_rank_that_would_get_nothing_is_an_error_at_construction(four_shards):
    n = len(_ids(four_shards))
    NavidaDataset(four_shards, LoaderConfig(rank=n - 1, world_size=n))
    with pytest.raises(ConfigError, match=f"{n} samples .* {n + 1} ranks: a rank would get nothing"):
        NavidaDataset(four_shards, LoaderConfig(rank=0, world_size=n + 1))


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 300), st.integers(1, 9), st.integers(1, 4), st.integers(1, 7), st.booleans(), st.booleans())
def test_rank_and_worker_parts(n, world, nw, bs, drop_last, dl_batches):
    if n < world:
        return
    ranks = [rank_positions(n, world, r, drop_last) for r in range(world)]
    flat = np.concatenate(ranks)
    assert len({len(r) for r in ranks}) == 1
    if drop_last:
        assert len(set(flat.tolist())) == len(flat) == n - n % world
    else:
        assert set(flat.tolist()) == set(range(n)) and len(flat) - n < world
    m = len(ranks[0])
    spans = [worker_span(m, nw, w) for w in range(nw)]
    assert spans[0][0] == 0 and spans[-1][1] == m and all(a[1] == b[0] for a, b in zip(spans, spans[1:]))
    sizes = [b - a for a, b in spans]
    assert max(sizes) - min(sizes) <= 1
    owners = list(round_robin([batches_of(s, bs, dl_batches) for s in sizes]))
    assert Counter(owners) == Counter({w: batches_of(s, bs, dl_batches) for w, s in enumerate(sizes) if s >= (
        bs if dl_batches else 1)})


# 3. epochs reach persistent workers


def test_set_epoch_reaches_persistent_workers(four_shards):
    ds = NavidaDataset(four_shards, LoaderConfig(shuffle_buffer=8, seed=5, decode=SMALL))
    loader = DataLoader(ds, batch_size=4, num_workers=1, persistent_workers=True, collate_fn=collate)
    orders = []
    for epoch in range(3):
        ds.set_epoch(epoch)
        orders.append([s for b in loader for s in b["sample_id"]])
    assert orders[0] != orders[1] != orders[2]
    assert orders == [_epoch(four_shards, e, shuffle_buffer=8, seed=5) for e in range(3)]


# 4. mixing without re-reading or re-decoding frames


def test_mixing_reads_each_frames_row_group_and_decodes_each_frame_once(one_shard, monkeypatch):
    groups = pq.ParquetFile(sorted((one_shard / "frames").glob("*.parquet"))[0]).metadata.num_row_groups
    assert groups >= 3
    refs = {s["sample_id"]: {(f["episode_id"], f["step"]) for f in s["frames"]} for c in ("ids", "vln")
            for s in Reader(one_shard).iter_samples(c, images=False, columns=[])}
    reads: Counter[tuple[str, int]] = Counter()
    decodes = [0]
    real_init, real_read, real_decode = pq.ParquetFile.__init__, pq.ParquetFile.read_row_group, cv2.imdecode

    def init(self, source, *a, **kw):
        self._path = str(source)
        real_init(self, source, *a, **kw)

    def read_row_group(self, i, *a, **kw):
        if "frames" in self._path:
            reads[(self._path, i)] += 1
        return real_read(self, i, *a, **kw)

    def imdecode(*a, **kw):
        decodes[0] += 1
        return real_decode(*a, **kw)

    monkeypatch.setattr(pq.ParquetFile, "__init__", init)
    monkeypatch.setattr(pq.ParquetFile, "read_row_group", read_row_group)
    monkeypatch.setattr(cv2, "imdecode", imdecode)
    for ratio in (None, (1.0, 0.3)):  # IDS behind VLN: the frames VLN has left must still be there
        for seed in range(3):
            reads.clear()
            decodes[0] = 0
            got = _epoch(one_shard, seed=seed, shuffle_buffer=4, ratio=ratio)
            if ratio is None:
                assert sorted(got) == _ids(one_shard)
            assert reads and max(reads.values()) == 1 and len(reads) <= groups
            assert decodes[0] == len(set().union(*(refs[s] for s in got)))


def test_decoded_images_equal_opencv_decode_of_the_stored_bytes(four_shards):
    frames = [read_shard(four_shards, "frames", k) for k in range(4)]
    lookup = {(e, s): b for t in frames
              for e, s, b in zip(t.column("episode_id").to_pylist(), t.column("step").to_pylist(),
                                 image_bytes(t.column("image")))}
    refs = {s["sample_id"]: s["frames"] for c in ("ids", "vln")
            for s in Reader(four_shards).iter_samples(c, images=False, columns=[])}
    for dec in (Decode(size=None), Decode()):
        ds = NavidaDataset(four_shards, LoaderConfig(rank=1, world_size=3, shuffle_buffer=0, decode=dec))
        n, want = 0, {}
        for s in list(ds):  # all held: an image still referred to is never written over
            for ref, img in zip(refs[s["sample_id"]], s["images"], strict=True):
                key = (ref["episode_id"], ref["step"])
                if key not in want:
                    bgr = cv2.imdecode(np.frombuffer(lookup[key], np.uint8), cv2.IMREAD_COLOR)
                    if dec.size is not None:
                        bgr = cv2.resize(bgr, dec.size, interpolation=cv2.INTER_LINEAR)
                    want[key] = torch.from_numpy(np.ascontiguousarray(bgr[:, :, ::-1])).permute(2, 0, 1)
                assert img.dtype == torch.uint8 and torch.equal(img, want[key])
            n += 1
        assert n == ds.samples_per_rank() > 0
    assert s["images"][0].shape == (3, 252, 308)


def test_embedded_images_are_decoded_as_the_reader_does(tmp_path):
    root = build_synthetic(tmp_path / "e", episodes=2, shard_episodes=1, embed=True)
    r = Reader(root)
    want = {s["sample_id"]: s["images"] for c in ("ids", "vln") for s in r.iter_samples(c, decode=SMALL)}
    got = {s["sample_id"]: s["images"] for s in NavidaDataset(root, LoaderConfig(decode=SMALL, shuffle_buffer=4))}
    assert got.keys() == want.keys()
    assert all(torch.equal(x, torch.from_numpy(y).permute(2, 0, 1))
               for k in got for x, y in zip(got[k], want[k], strict=True))


# 5. mid-epoch resume


@pytest.mark.parametrize("nw,bs", [(0, 4), (2, 3)])
def test_resume_after_k_batches_gives_the_rest_of_the_epoch(four_shards, tmp_path, nw, bs):
    def loader(rank=0, world=1):
        ds = NavidaDataset(four_shards, LoaderConfig(rank=rank, world_size=world, shuffle_buffer=8, seed=2,
                                                     decode=SMALL))
        ds.set_epoch(1)
        return NavidaLoader(ds, batch_size=bs, num_workers=nw)

    whole = [tuple(b["sample_id"]) for b in loader()]
    assert len(whole) == len(loader()) > 4
    for k in (1, 5, len(whole) - 1):
        first = loader()
        head = []
        for b in first:
            head.append(tuple(b["sample_id"]))
            if len(head) == k:
                break
        torch.save(first.state_dict(), tmp_path / "state.pt")
        del first  # killed: a new process starts from the saved state
        again = loader()
        again.load_state_dict(torch.load(tmp_path / "state.pt"))
        assert len(again) == len(whole) - k
        rest = [tuple(b["sample_id"]) for b in again]
        assert Counter(head + rest) == Counter(whole), k
        if nw == 0:
            assert head + rest == whole
        assert [tuple(b["sample_id"]) for b in again] == whole  # the next iteration is the whole epoch again
    # the state of one rank is every rank's
    ranks = [loader(r, 2) for r in range(2)]
    states = []
    for ld in ranks:
        it = iter(ld)
        next(it)
        next(it)
        states.append(ld.state_dict())
    assert states[0] == states[1]


def test_resume_refuses_another_layout(four_shards):
    ds = NavidaDataset(four_shards, LoaderConfig(decode=SMALL))
    state = NavidaLoader(ds, batch_size=2, num_workers=2).state_dict()
    with pytest.raises(ConfigError, match="2 worker"):
        NavidaLoader(NavidaDataset(four_shards, LoaderConfig(decode=SMALL)), batch_size=2).load_state_dict(state)
    with pytest.raises(ConfigError, match="another dataset or world size"):
        NavidaLoader(NavidaDataset(four_shards, LoaderConfig(decode=SMALL, seed=1)), batch_size=2,
                     num_workers=2).load_state_dict(state)


# 6. missing files found at construction


@pytest.mark.parametrize("table", ["ids", "frames"])
def test_missing_files_are_found_at_construction(four_shards, tmp_path, table):
    root = tmp_path / "d"
    shutil.copytree(four_shards, root)
    (root / table / "shard-00002-000.parquet").unlink()
    with pytest.raises(DatasetError, match=f"shard 2 of table '{table}' is missing"):
        NavidaDataset(root)
    NavidaDataset(root, LoaderConfig(configs=("vln",))) if table == "ids" else None


# mixing, shuffling


def test_seeded_shuffle_and_mixing(four_shards):
    a = _epoch(four_shards, seed=1, shuffle_buffer=8)
    assert a == _epoch(four_shards, seed=1, shuffle_buffer=8) != _epoch(four_shards, seed=2, shuffle_buffer=8)
    assert a != _epoch(four_shards, 1, seed=1, shuffle_buffer=8)
    assert sorted(a) == _ids(four_shards)
    ds = NavidaDataset(four_shards, LoaderConfig(shuffle_buffer=0))
    assert ds.num_samples() == {c: Reader(four_shards).num_samples(c) for c in ("vln", "ids")}
    # a ratio: every VLN sample once, IDS drawn 1:2 (cycled where a shard has fewer)
    n_vln = Reader(four_shards).num_samples("vln")
    kinds: Counter[str] = Counter()
    for seed in range(8):
        mixed = _epoch(four_shards, seed=seed, ratio=(1.0, 0.5), shuffle_buffer=8)
        assert len([s for s in mixed if ":vln:" in s]) == n_vln == len({s for s in mixed if ":vln:" in s})
        kinds.update(sid.split(":")[1] for sid in mixed)
    assert 0.4 < kinds["ids"] / kinds["vln"] < 0.6
    assert len(_epoch(four_shards, configs=("vln",))) == n_vln


def test_shuffled_is_a_permutation():
    rng = np.random.default_rng(0)
    out = list(shuffled(range(100), 10, rng))
    assert sorted(out) == list(range(100)) and out != list(range(100))
    assert list(shuffled(range(5), 10, np.random.default_rng(0))) != []


def test_bad_configs():
    with pytest.raises(ConfigError, match="ratio"):
        LoaderConfig(ratio=(1.0,))
    with pytest.raises(ConfigError, match="rank"):
        LoaderConfig(rank=2, world_size=2)
    with pytest.raises(ConfigError, match="split"):
        LoaderConfig(split="")
