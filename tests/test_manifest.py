import json
from pathlib import Path
from typing import Any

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
    assert plan_shards(sizes, 3) == [range(0, 2), range(2, 3), range(3, 5), range(5, 7)]  # 4 train: 2 + 2
    assert plan_shards([TaskSize()] * 4, 3) == [range(0, 2), range(2, 4)]  # no split known: sizes only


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
    assert "@article{zhu2026navida" in card.text and "## License" in card.text
    assert "eprint        = {2601.18188}" in card.text and "archivePrefix = {arXiv}" in card.text
    assert 'load_dataset(PATH, "frames"' in card.text  # the snippet that resolves frame references
    assert yaml.safe_load(card.content.split("---")[1])["configs"] == meta["configs"]


def _build_kind(kind: str, tmp: Path) -> Path:
    """A small dataset of each kind the suite builds, through every stage its data allows."""
    from navida_data.core.hpac import HPACConfig
    from navida_data.stages.chunk import run_chunk
    from navida_data.stages.ids import IDSConfig, run_build_ids
    from navida_data.stages.ingest import IngestConfig, run_ingest
    from navida_data.stages.vln import VLNConfig, run_build_vln
    from tests import fixtures
    from tests.conftest import R2R_VAL_SEEN

    out, samples = tmp / "d", True
    if kind == "synthetic-embedded":
        return build_synthetic(out, episodes=3, embed=True)
    if kind == "mixture":  # two inputs, two splits, through a pipeline
        from navida_data.stages.build import build
        from tests.test_runner import pipeline

        build(pipeline(tmp, ("a", "b")), out)
        return out
    if kind == "navida":
        from navida_data.sources.navida import NavidaConfig, NavidaSource

        ann, images = fixtures.write_navida(tmp / "in", [fixtures.navida_line(1, "v1", [1, 1, 2, 1, 3, 1, 0])],
                                            {"v1": 7})
        src: Any = NavidaSource(NavidaConfig(ann, images))
    elif kind == "streamvln":
        from navida_data.sources.streamvln import StreamVLNConfig, StreamVLNSource

        ann, root = fixtures.write_streamvln(tmp / "in", [fixtures.streamvln_entry(1, "v1", [1, 1, 2, 1, 3, 1])],
                                             {"v1": 7})
        src = StreamVLNSource(StreamVLNConfig(ann, root))
    elif kind.startswith("vlnce"):
        from navida_data.sources.vlnce import VLNCEConfig, VLNCESource

        if not R2R_VAL_SEEN.exists():
            pytest.skip("shared R2R-CE data not present")
        ep, gt = fixtures.write_vlnce_subset(R2R_VAL_SEEN, tmp / "in", 2)
        frames = None
        if kind == "vlnce-janus":
            frames = tmp / "frames"
            for eid, g in json.loads(__import__("gzip").open(gt).read()).items():
                fixtures.write_frames_for(frames, eid, g["actions"], style="janus")
        samples = frames is not None
        src = VLNCESource(VLNCEConfig(ep, gt, frames))
    else:
        from navida_data.sources.mcap.source import McapConfig, McapSource
        from tests.conftest import SHARED
        from tests.mcap_logs import write_log

        log = tmp / "robot.mcap"
        if kind == "mcap-camera":
            write_log(log, "cdr_odom")
        else:  # a real log without a camera topic
            log = SHARED / "data" / "mcap" / "nav2_turtlebot_odom.mcap"
            if not log.exists():
                pytest.skip("shared MCAP data not present")
        samples = kind == "mcap-camera"
        src = McapSource(McapConfig((log,)))
    run_ingest(src, out, IngestConfig(max_reject_fraction=1.0), engine=1)
    run_chunk(out, HPACConfig(), engine=1)
    if samples:
        run_build_ids(out, IDSConfig(), engine=1)
        run_build_vln(out, VLNConfig(), engine=1)
    return out


KINDS = ["synthetic", "synthetic-embedded", "navida", "streamvln", "vlnce", "vlnce-janus", "mcap-camera",
         "mcap-no-camera", "mixture"]


@pytest.mark.parametrize("kind", KINDS)
def test_the_card_snippet_runs_and_every_declared_config_loads(kind, with_val, tmp_path):
    """On every kind of dataset: the snippet runs as written (its split and configs exist), and every
    config and split the card declares loads (none that holds no rows is declared)."""
    root = with_val if kind == "synthetic" else _build_kind(kind, tmp_path)
    card = DatasetCard.load(root / "README.md")
    code = card.text.split("```python\n")[1].split("```")[0].replace("PATH", repr(str(root)))
    ns: dict = {}
    exec(code, ns)  # noqa: S102 - the card's own snippet, run as a user would
    meta = card.data.to_dict()
    declared = {c["config_name"]: [d["split"] for d in c["data_files"]] for c in meta["configs"]}
    has_frames = kind not in ("vlnce", "mcap-no-camera")
    assert ("frames" in declared) == has_frames
    assert ("vln" in declared) == (has_frames and kind != "mcap-camera")  # robot logs hold no instruction
    if has_frames:
        import PIL.Image

        assert ns["images"] and all(isinstance(im, PIL.Image.Image) for im in ns["images"])
        if "sample" in ns:
            assert len(ns["images"]) == len(ns["sample"]["frames"])
    else:
        assert ns["actions"][-1] == 0
    for config, splits in declared.items():
        for split in splits:
            ds = datasets.load_dataset(str(root), config, split=split)
            assert len(ds) > 0, (config, split)
            if config == "trajectories":
                assert ds.features["actions"].feature.names == ["STOP", "FORWARD", "TURN_LEFT", "TURN_RIGHT"]


def test_real_source_license_is_stated_per_source(tmp_path):
    from navida_data.storage.card import LICENSES, card_data

    m = load_manifest(tmp_path, required=False)
    m["stages"]["ingest"] = {"complete": True, "source": {"source": "vlnce"},
                             "files": {"trajectories": [], "frames": []}}
    data = card_data(m, {})
    assert data.license == "other" and data.to_dict()["license_name"] == "vlnce-source-terms"
    assert data.to_dict()["license_link"] == "https://github.com/jacobkrantz/VLN-CE"
    assert "Matterport3D" in LICENSES["vlnce"][1]
    assert json.loads(json.dumps(data.to_dict()))["license"] == "other"


# ---- the card without `datasets`: checked byte for byte against what the two libraries write

def class_labelled(schema):
    """``datasets``' features of ``schema`` with every field whose Arrow metadata names its classes
    (``names``) as a ``ClassLabel`` of those names: what the card declares for actions."""
    def walk(feature, field):
        names = json.loads(field.metadata[b"names"]) if field.metadata and b"names" in field.metadata else None
        if names and isinstance(feature, datasets.Value):
            return datasets.ClassLabel(names=names)
        if isinstance(feature, datasets.List):
            inner = field.type.value_field
            if names:
                inner = inner.with_metadata({b"names": field.metadata[b"names"]})
            return datasets.List(walk(feature.feature, inner))
        if isinstance(feature, dict):
            return {k: walk(v, field.type.field(k)) for k, v in feature.items()}
        return feature

    feats = datasets.Features.from_arrow_schema(schema)
    return datasets.Features({f.name: walk(feats[f.name], f) for f in schema})


def hub_card_text(m, shard_split):
    """The card as huggingface_hub's DatasetCard and datasets' DatasetInfosDict write it (the way
    navida-data wrote it before it built the YAML itself): the reference of the fast path."""
    from datasets.info import DatasetInfosDict
    from huggingface_hub import DatasetCard, DatasetCardData

    from navida_data.storage import layout
    from navida_data.storage.card import _card_configs, _schema_name, _size_category, _split_order, card_text
    from navida_data.storage.schemas import get_schema

    stages = m.get("stages", {})
    configs, infos, samples = [], {}, 0
    for table, stage in _card_configs(m):
        st = stages.get(stage)
        if not st or not st["complete"]:
            continue
        by_split = {}
        for f in st["files"][table]:
            if f["rows"]:  # only configs and splits that hold rows load
                by_split.setdefault(shard_split.get(layout.shard_of(Path(f["path"])), "train"), []).append(f)
        if not by_split:
            continue
        order = _split_order(set(by_split))
        configs.append({"config_name": table, "data_files": [
            {"split": sp, "path": [f["path"] for f in by_split[sp]]} for sp in order]})
        split_infos = {sp: datasets.SplitInfo(sp, num_bytes=sum(f["bytes"] for f in by_split[sp]),
                                              num_examples=sum(f["rows"] for f in by_split[sp])) for sp in order}
        size = sum(f["bytes"] for fs in by_split.values() for f in fs)
        infos[table] = datasets.DatasetInfo(
            features=class_labelled(get_schema(_schema_name(m, table))),
            splits=datasets.SplitDict(split_infos), download_size=size, dataset_size=size, config_name=table)
        if table in ("ids", "vln"):
            samples += sum(i.num_examples for i in split_infos.values())
    from navida_data.storage.card import LICENSES
    from navida_data.storage.manifest import source_kind

    kind = source_kind(m)
    license_id, _, link = LICENSES.get(kind, ("other", "", ""))
    extra = {"license_name": f"{kind}-source-terms", "license_link": link or "README.md#license"} \
        if license_id == "other" else {}
    data = DatasetCardData(
        **extra, license=license_id, language=["en"], task_categories=["robotics", "image-text-to-text"],
        size_categories=[_size_category(samples)], pretty_name=f"NaVIDA training data ({kind})",
        tags=["navida", "vision-language-navigation", "inverse-dynamics"], configs=configs)
    DatasetInfosDict(infos).to_dataset_card_data(data)
    body = card_text(m, shard_split).split("\n---\n\n", 1)[1]
    return str(DatasetCard(f"---\n{data.to_yaml()}\n---\n\n" + body))


@pytest.mark.parametrize("name", ["trajectories", "frames", "chunks", "ids", "vln", "ids_embedded", "vln_embedded"])
def test_card_features_are_what_datasets_derives_from_each_schema(name):
    from navida_data.storage.schemas import SCHEMAS, card_features

    assert set(SCHEMAS) == {"trajectories", "frames", "chunks", "ids", "vln", "ids_embedded", "vln_embedded"}
    schema = SCHEMAS[name]
    assert card_features(schema) == class_labelled(schema)._to_yaml_list()
    if name in ("trajectories", "chunks", "ids", "vln"):
        assert "class_label" in json.dumps(card_features(schema))


def test_card_features_follow_arrow_types_without_feature_metadata():
    import pyarrow as pa

    from navida_data.storage.schemas import HF_IMAGE, card_features

    schema = pa.schema([("a", pa.float32()), ("b", pa.list_(pa.float64())), ("c", pa.bool_()),
                        ("d", pa.list_(pa.list_(pa.int16()))), ("e", HF_IMAGE), ("f", pa.large_string())])
    assert card_features(schema) == datasets.Features.from_arrow_schema(schema)._to_yaml_list()


def _manifest_variants(m):
    """Manifests covering each card shape: as built, before ingest, one config only, named configs,
    embedded images, an incomplete stage, a mixed-split shard."""
    import copy

    out = [m, load_manifest(Path("/nonexistent"), required=False)]
    one = copy.deepcopy(m)
    one["stages"] = {"ingest": {**one["stages"]["ingest"], "files": {**one["stages"]["ingest"]["files"],
                                                                      "frames": []}}}
    out.append(one)
    named = copy.deepcopy(m)
    for stage, base, table, base_table in (("ids_mcq", "ids", "ids_mcq", "ids"), ("vln_n1", "vln", "vln_n1", "vln"),
                                           ("chunk_n1", "chunk", "chunks_n1", "chunks")):
        src = named["stages"][base]
        files = [{**f, "path": f["path"].replace(f"{base_table}/", f"{table}/")} for f in src["files"][base_table]]
        named["stages"][stage] = {**src, "files": {table: files}}
    out.append(named)
    emb = copy.deepcopy(m)
    emb["stages"]["vln"]["config"] = {**emb["stages"]["vln"]["config"], "embed_images": True}
    emb["stages"]["ids"]["config"] = {**emb["stages"]["ids"]["config"], "embed_images": True}
    out.append(emb)
    part = copy.deepcopy(m)
    part["stages"]["vln"]["complete"] = False
    part["stages"]["ingest"]["source"] = {"source": "mcap"}
    out.append(part)
    return out


def test_card_is_byte_identical_to_what_huggingface_hub_and_datasets_write(with_val, synth_dataset):
    from navida_data.storage.card import card_metadata, card_text, shard_splits

    checked = 0
    for root in (with_val, synth_dataset):
        m = load_manifest(root)
        splits = shard_splits(root, m)
        variants = _manifest_variants(m)
        assert {"ids_mcq", "vln_n1", "chunks_n1"} <= {c["config_name"] for c in card_metadata(variants[3])["configs"]}
        assert isinstance(card_metadata(variants[2])["dataset_info"], dict)  # one config: a mapping, not a list
        for variant in variants:
            for split_of in (splits, {}, {0: "mixed", 1: "val_seen"}):
                assert card_text(variant, split_of) == hub_card_text(variant, split_of)
                checked += 1
        assert (root / "README.md").read_text() == hub_card_text(m, splits)
    assert checked == 36


def test_the_card_is_written_once_per_stage_from_the_recorded_splits(tmp_path, monkeypatch):
    """Ingest records each shard's split in its entry; the card maps splits to files from it, once
    per stage, without opening a trajectories shard."""
    import pyarrow.parquet as pq

    from navida_data.core.hpac import HPACConfig
    from navida_data.sources.synthetic import SyntheticConfig, SyntheticSource
    from navida_data.stages import runner
    from navida_data.stages.chunk import run_chunk
    from navida_data.stages.ingest import IngestConfig, run_ingest
    from navida_data.storage import card

    d = tmp_path / "d"
    cards = []
    real_write = runner.write_card
    monkeypatch.setattr(runner, "write_card", lambda root, m: (cards.append(root), real_write(root, m)))

    def no_reading(*a, **k):
        raise AssertionError("the card read a trajectories shard")

    monkeypatch.setattr(card, "_read_shard_splits", no_reading)
    run_ingest(SyntheticSource(SyntheticConfig(episodes=6, seed=0, episodes_per_scene=2, val_every=3)), d,
               IngestConfig(max_episodes=2), engine=1)
    m = load_manifest(d)
    want = [sorted(set(pq.read_table(d / f["path"]).column("split").to_pylist()))
            for f in m["stages"]["ingest"]["files"]["trajectories"]]
    assert [[s] for s in m["stages"]["ingest"]["shard_splits"]] == want and ["val_unseen"] in want
    run_chunk(d, HPACConfig(seed=0), engine=1)
    run_chunk(d, HPACConfig(seed=1), engine=1)  # another config: cleared, then made again
    assert len(cards) == 3
    assert "split: val_unseen" in (d / "README.md").read_text()


def test_hub_features_frames_are_images_and_actions_are_named(with_val):
    import PIL.Image

    frames = datasets.load_dataset(str(with_val), "frames", split="train")
    assert isinstance(frames.features["image"], datasets.Image)
    assert isinstance(frames[0]["image"], PIL.Image.Image) and frames[0]["image"].size == (320, 240)
    # without the card too: the Parquet files' own feature metadata makes `datasets` decode them
    plain = datasets.load_dataset("parquet", data_files=str(next((with_val / "frames").glob("*.parquet"))),
                                  split="train")
    assert isinstance(plain.features["image"], datasets.Image)
    names = ["STOP", "FORWARD", "TURN_LEFT", "TURN_RIGHT"]
    ids = datasets.load_dataset(str(with_val), "ids", split="train")
    assert ids.features["target"].feature["action"].names == names
    chunks = datasets.load_dataset(str(with_val), "chunks", split="train")
    assert chunks.features["chunks"].feature["sub_actions"].feature["action"].names == names
    traj = datasets.load_dataset(str(with_val), "trajectories", split="train")
    assert traj.features["actions"].feature.int2str(traj[0]["actions"][-1]) == "STOP"


def test_a_dataset_of_the_previous_schema_is_refused_with_the_fix(tmp_path):
    from navida_data.errors import DatasetError

    (tmp_path / "manifest.json").write_text(json.dumps({**load_manifest(tmp_path, required=False),
                                                        "schema_version": 2}))
    with pytest.raises(DatasetError, match=r"schema v2 .*frames.image is a datasets Image struct.*--overwrite"):
        load_manifest(tmp_path)


def test_a_mixtures_inputs_are_in_pipeline_order_in_the_manifest_and_the_card(tmp_path):
    """``counts.by_input``, ``source.inputs`` and the card's License rows follow the pipeline's order
    (c, a, b), not the names'; every other object of the manifest keeps its keys sorted."""
    from navida_data.pipeline import load_pipeline
    from navida_data.stages.ingest import run_ingest
    from navida_data.storage.manifest import canonical
    from tests.test_runner import pipeline

    pl = load_pipeline(pipeline(tmp_path, ("c", "a", "b")))
    d = tmp_path / "d"
    run_ingest(pl.source, d, pl.ingest, engine=1)
    text = (d / "manifest.json").read_text()
    ingest = json.loads(text)["stages"]["ingest"]
    assert list(ingest["counts"]["by_input"]) == list(ingest["source"]["inputs"]) == ["c", "a", "b"]
    assert list(load_manifest(d)["stages"]["ingest"]["counts"]["by_input"]) == ["c", "a", "b"]
    assert json.loads(text) == canonical(json.loads(text))
    assert list(ingest) == sorted(ingest) and list(ingest["counts"]) == sorted(ingest["counts"])
    card = (d / "README.md").read_text()
    rows = [line.split(" (")[0].lstrip("| ") for line in card.splitlines() if line.startswith("| ")
            and "(synthetic" in line]
    assert rows == ["c", "a", "b"]
