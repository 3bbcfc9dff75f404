"""The paper's training mixture in one dataset: several inputs (kind, files, name, split) in one
pipeline, here the shared R2R-CE val_seen (read in place, no frames), a generated RxR-CE-format
split (multilingual, two languages dropped, with frames) and a generated NaVIDA-layout input."""

from __future__ import annotations

import gzip
import json
from collections import Counter
from pathlib import Path

import datasets
import pyarrow.parquet as pq
import pytest

from navida_data.errors import ConfigError, DatasetError
from navida_data.pipeline import load_pipeline
from navida_data.stages.build import build, run_pipeline
from navida_data.storage.manifest import load_manifest
from navida_data.storage.shards import shard_files
from tests.conftest import R2R_VAL_SEEN
from tests.fixtures import navida_line, write_frames_for, write_navida, write_vlnce_subset

pytestmark = pytest.mark.skipif(not R2R_VAL_SEEN.exists(), reason="shared R2R-CE data not present")
LANGS = ["en-US", "hi-IN", "en-IN", "te-IN"]


def make_inputs(tmp: Path) -> dict[str, Path]:
    def rxr(eps, gt):  # RxR-CE: a language and an instruction id per episode
        for k, ep in enumerate(eps):
            ep["instruction"] = {**ep["instruction"], "language": LANGS[k % 4], "instruction_id": f"rxr-{k}"}

    ep, gt = write_vlnce_subset(R2R_VAL_SEEN, tmp / "rxr", 8, edit=rxr)
    with gzip.open(gt) as f:
        for eid, g in json.load(f).items():
            write_frames_for(tmp / "rxr" / "frames", eid, g["actions"])
    lines = [navida_line(i, f"v{i}", [1, 1, 2, 1, 3, 1, 1, 0], text=f"walk past sofa {i}") for i in range(4)]
    ann, images = write_navida(tmp / "envdrop", lines, {f"v{i}": 9 for i in range(4)})
    return {"rxr_ep": ep, "rxr_gt": gt, "rxr_frames": tmp / "rxr" / "frames", "ann": ann, "images": images}


def pipeline(tmp: Path, p: dict[str, Path], names=("r2r", "rxr", "envdrop"), rxr_langs=("en-US", "en-IN")) -> Path:
    blocks = {
        "r2r": f'[[inputs]]\nname = "r2r"\nsource = "vlnce"\nepisodes = "{R2R_VAL_SEEN / "val_seen.json.gz"}"\n'
               f'gt = "{R2R_VAL_SEEN / "val_seen_gt.json.gz"}"\n',
        "rxr": f'[[inputs]]\nname = "rxr"\nsplit = "train"\nsource = "vlnce"\nepisodes = "{p["rxr_ep"]}"\n'
               f'gt = "{p["rxr_gt"]}"\nframes = "{p["rxr_frames"]}"\nlanguages = {json.dumps(list(rxr_langs))}\n',
        "envdrop": f'[[inputs]]\nname = "envdrop"\nsplit = "train"\nsource = "navida"\nannotations = "{p["ann"]}"\n'
                   f'images = "{p["images"]}"\ndataset_name = "envdrop"\n',
    }
    path = tmp / f"mix-{len(list(tmp.glob('mix-*.toml')))}.toml"
    path.write_text('[ingest]\nmax_reject_fraction = 1.0\n[ingest.shards]\nmax_episodes = 300\n'
                    + "".join(blocks[n] for n in names) + "[chunk]\nseed = 5\n[ids]\n[vln]\n[engine]\nworkers = 1\n")
    return path


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mixture")
    p = make_inputs(tmp)
    out = tmp / "d"
    res = build(pipeline(tmp, p), out)
    return tmp, p, out, res


def _traj(root: Path) -> list[dict]:
    return [r for k in range(load_manifest(root)["stages"]["ingest"]["num_shards"]) for f in
            shard_files(root, "trajectories", k) for r in pq.read_table(f).to_pylist()]


def test_shards_hold_one_input_and_one_split_and_rows_name_both(mixed):
    _, _, out, _ = mixed
    m = load_manifest(out)
    by_shard = {}
    for k in range(m["stages"]["ingest"]["num_shards"]):
        rows = [r for f in shard_files(out, "trajectories", k) for r in pq.read_table(f).to_pylist()]
        by_shard[k] = {(r["source"], r["split"]) for r in rows}
        assert len(by_shard[k]) == 1, by_shard[k]
        assert all(r["episode_id"].startswith(r["source"].split("/")[1] + "/") for r in rows)
    assert set().union(*by_shard.values()) == {("vlnce/r2r", "val_seen"), ("vlnce/rxr", "train"),
                                               ("navida/envdrop", "train")}


def test_per_source_and_per_split_counts_add_up(mixed):
    _, _, out, res = mixed
    counts = load_manifest(out)["stages"]["ingest"]["counts"]
    by = counts["by_input"]
    assert set(by) == {"r2r", "rxr", "envdrop"}
    assert by["r2r"]["input_episodes"] == 778 and by["rxr"]["input_episodes"] == 8 and by["envdrop"]["ingested"] == 4
    assert by["rxr"]["ingested"] == 4 and counts["rejects_by_kind"]["filtered_language"] == 4  # hi-IN, te-IN dropped
    for key in ("input_episodes", "ingested", "rejected", "trajectories", "frames"):
        assert sum(c[key] for c in by.values()) == counts[key], key
    traj = _traj(out)
    per = Counter((r["source"], r["split"]) for r in traj)
    assert per[("vlnce/r2r", "val_seen")] == by["r2r"]["trajectories"]
    assert per[("vlnce/rxr", "train")] + per[("navida/envdrop", "train")] == by["rxr"]["trajectories"] + 4
    # samples: every input with frames gives them; the frameless R2R-CE input is counted, not an error
    vln = load_manifest(out)["stages"]["vln"]["counts"]
    assert vln["trajectories_without_frames"] == by["r2r"]["trajectories"] and vln["samples"] > 0


def test_load_dataset_gives_each_split_of_every_config(mixed):
    _, _, out, _ = mixed
    traj = _traj(out)
    want = Counter(r["split"] for r in traj)
    for split, n in want.items():
        assert len(datasets.load_dataset(str(out), "trajectories", split=split)) == n
    for config in ("ids", "vln", "frames"):
        ds = datasets.load_dataset(str(out), config, split="train")
        assert len(ds) > 0 and {e.split("/")[0] for e in set(ds["episode_id"])} == {"rxr", "envdrop"}
    assert len(datasets.load_dataset(str(out), "chunks", split="val_seen")) > 0
    from huggingface_hub import DatasetCard

    declared = {c["config_name"]: [d["split"] for d in c["data_files"]]
                for c in DatasetCard.load(out / "README.md").data.to_dict()["configs"]}
    assert declared["trajectories"] == declared["chunks"] == ["train", "val_seen"]
    for config, splits in declared.items():  # every split of every config loads, with its rows
        for split in splits:
            assert len(datasets.load_dataset(str(out), config, split=split)) > 0, (config, split)
    card = (out / "README.md").read_text()
    for name, kind in (("r2r", "vlnce"), ("rxr", "vlnce"), ("envdrop", "navida")):
        assert f"| {name} ({kind}" in card
    assert "778 input episodes" in card and "8 input episodes" in card


def test_each_record_is_chunked_as_in_a_dataset_of_its_input_alone(mixed):
    tmp, p, out, _ = mixed
    alone = tmp / "alone"
    build(pipeline(tmp, p, names=("rxr",)), alone)

    def chunks(root):  # the rxr records (R2R-CE's val_seen has records of the same ids)
        return {(r["source_episode_id"], r["instruction_index"], r["task"]): r["chunks"]
                for f in sorted((root / "chunks").glob("*.parquet")) for r in pq.read_table(f).to_pylist()
                if r["episode_id"].startswith("rxr/")}

    mine, theirs = chunks(out), chunks(alone)
    assert len(theirs) == 8 and mine == theirs  # 4 records kept, a VLN and an IDS chunking each


def test_sources_selects_by_input_name(mixed):
    from navida_data.stages.ids import IDSConfig, run_build_ids

    _, _, out, _ = mixed
    run_build_ids(out, IDSConfig(sources=("envdrop",)), engine=1)
    eps = {r["episode_id"].split("/")[0] for f in (out / "ids_envdrop").glob("*.parquet")
           for r in pq.read_table(f, columns=["episode_id"]).to_pylist()}
    assert eps == {"envdrop"}


def test_adding_an_input_ingests_only_it_and_changing_one_is_refused_naming_it(mixed):
    tmp, p, _, _ = mixed
    out = tmp / "grow"
    first = build(pipeline(tmp, p, names=("rxr", "envdrop")), out)
    shards = first.ingest.num_shards
    grown = build(pipeline(tmp, p, names=("rxr", "envdrop", "r2r")), out)
    assert grown.ingest.resumed_shards == shards and grown.ingest.num_shards > shards
    for stage in ("chunk", "ids", "vln"):  # only the new input's shards are built downstream too
        assert grown.stages[stage]["resumed_shards"] == shards, stage
    assert {r["source"] for r in _traj(out)} == {"vlnce/rxr", "navida/envdrop", "vlnce/r2r"}
    with pytest.raises(DatasetError, match=r"inputs\.rxr\.languages"):
        build(pipeline(tmp, p, names=("rxr", "envdrop", "r2r"), rxr_langs=("en-US",)), out)


def test_input_tables_are_checked(tmp_path):
    bad = tmp_path / "p.toml"
    bad.write_text('[[inputs]]\nsource = "synthetic"\n[chunk]\n')
    with pytest.raises(ConfigError, match=r"\[inputs.0\] name: missing"):
        load_pipeline(bad)
    bad.write_text('[[inputs]]\nname = "a"\nsource = "synthetic"\n[[inputs]]\nname = "a"\nsource = "synthetic"\n'
                   '[chunk]\n')
    with pytest.raises(ConfigError, match="repeated: a"):
        load_pipeline(bad)
    bad.write_text('[[inputs]]\nname = "a"\nsource = "synthetic"\nstrict = true\n[chunk]\n')
    with pytest.raises(ConfigError, match=r"strict: set in \[ingest\]"):
        load_pipeline(bad)
    ok = tmp_path / "ok.toml"
    ok.write_text('[[inputs]]\nname = "a"\nsource = "synthetic"\nepisodes = 2\n[[inputs]]\nname = "b"\n'
                  'source = "synthetic"\nepisodes = 2\nseed = 1\nsplit = "val_seen"\n[chunk]\n[engine]\nworkers = 1\n')
    res = run_pipeline(load_pipeline(ok), tmp_path / "d")
    assert res.ingest.ingested == 4


def test_the_shipped_mixture_pipeline_is_valid():
    from navida_data.sources.mixture import MixtureSource

    shipped = Path(__file__).resolve().parents[1] / "pipelines" / "mixture.toml"
    if not (shipped.parent / "../../shared/data/r2r-ce").exists():
        pytest.skip("the shipped pipelines read ../../shared/data (a checkout beside shared/)")
    pl = load_pipeline(shipped)
    assert isinstance(pl.source, MixtureSource) and [i.name for i in pl.source.inputs] == ["r2r", "world"]
    assert pl.ids is not None and pl.vln is not None
