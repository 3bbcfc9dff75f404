import json

import datasets
import pyarrow.parquet as pq
import pytest
import yaml
from huggingface_hub import DatasetCard

from navida_data.sources.base import TaskSize
from navida_data.stages.ingest import plan_shards
from navida_data.storage.manifest import load_manifest
from tests.conftest import build_synthetic


@pytest.fixture(scope="module")
def with_val(tmp_path_factory):
    """8 synthetic episodes, one per scene, every 3rd scene val_unseen (episodes 2 and 5), shards of 3."""
    return build_synthetic(tmp_path_factory.mktemp("splits") / "d", episodes=8, seed=4, episodes_per_scene=1,
                           val_every=3)


def test_shards_hold_one_split_each():
    sizes = [TaskSize(1, None, None, s) for s in ["train", "train", "val", "train", "train", "train", "train"]]
    assert plan_shards(sizes, 3) == [range(0, 2), range(2, 3), range(3, 6), range(6, 7)]
    assert plan_shards([TaskSize()] * 4, 3) == [range(0, 3), range(3, 4)]  # no split known: sizes only


def test_each_split_loads_on_its_own_and_train_holds_no_val_episode(with_val):
    d = with_val
    val = {f"synth-s4-{i:06d}" for i in (2, 5)}
    for config in ("vln", "ids", "trajectories", "chunks"):
        train = datasets.load_dataset(str(d), config, split="train")
        held = datasets.load_dataset(str(d), config, split="val_unseen")
        assert set(held["episode_id"]) == val
        assert not set(train["episode_id"]) & val
    total = sum(pq.read_metadata(p).num_rows for p in (d / "vln").glob("*.parquet"))
    assert len(datasets.load_dataset(str(d), "vln", split="train")) + len(
        datasets.load_dataset(str(d), "vln", split="val_unseen")) == total


def test_card_is_a_hub_dataset_card(with_val):
    card = DatasetCard.load(with_val / "README.md")
    meta = card.data.to_dict()
    assert meta["license"] == "apache-2.0" and meta["language"] == ["en"] and meta["pretty_name"]
    assert meta["size_categories"] == ["n<1K"] and "robotics" in meta["task_categories"]
    vln = next(c for c in meta["configs"] if c["config_name"] == "vln")
    assert [s["split"] for s in vln["data_files"]] == ["train", "val_unseen"]
    infos = {i["config_name"]: i for i in meta["dataset_info"]}
    assert {s["name"] for s in infos["vln"]["splits"]} == {"train", "val_unseen"}
    feats = datasets.Features._from_yaml_list(infos["vln"]["features"])
    assert isinstance(feats["frames"], datasets.List) and feats["prompt"] == datasets.Value("string")
    assert "@article{zhu2025navida" in card.text and "## License" in card.text
    assert 'load_dataset(PATH, "frames"' in card.text  # the snippet that resolves frame references
    assert yaml.safe_load(card.content.split("---")[1])["configs"] == meta["configs"]


def test_the_card_snippet_resolves_a_samples_frames(with_val):
    card = DatasetCard.load(with_val / "README.md")
    code = card.text.split("```python\n")[1].split("```")[0].replace("PATH", repr(str(with_val)))
    ns: dict = {}
    exec(code, ns)  # noqa: S102 - the card's own snippet, run as a user would
    assert len(ns["pil"]) == len(ns["sample"]["frames"]) and ns["pil"][0].size == (320, 240)


def test_real_source_license_is_stated_per_source(tmp_path):
    from navida_data.storage.manifest import LICENSES, card_data

    m = load_manifest(tmp_path, required=False)
    m["stages"]["ingest"] = {"complete": True, "source": {"source": "vlnce"},
                             "files": {"trajectories": [], "frames": []}}
    data = card_data(m, {})
    assert data.license == "other" and data.to_dict()["license_name"] == "vlnce-source-terms"
    assert "Matterport3D" in LICENSES["vlnce"][1]
    assert json.loads(json.dumps(data.to_dict()))["license"] == "other"
