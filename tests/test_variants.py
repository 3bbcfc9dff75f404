import shutil

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from navida_data.core.grammar import SubAction, expand
from navida_data.core.hpac import HPACConfig, episode_rng, record_key
from navida_data.core.variants import IdsVariant, mcq_options, noise_actions
from navida_data.errors import ConfigError
from navida_data.export import ExportConfig, export_messages
from navida_data.reader import Reader
from navida_data.stages.chunk import run_chunk
from navida_data.stages.ids import IDSConfig, run_build_ids
from navida_data.stages.vln import VLNConfig, run_build_vln
from navida_data.storage.card import card_metadata
from navida_data.storage.manifest import load_manifest
from navida_data.storage.shards import read_shard


@given(st.lists(st.integers(0, 3), max_size=60), st.integers(0, 2**32))
def test_noise_keeps_stop_and_length(actions, seed):
    a = noise_actions(actions, np.random.default_rng(seed))
    assert len(a) == len(actions) and all(0 <= x <= 3 for x in a)
    assert [i for i, x in enumerate(actions) if x == 0] == [i for i, x in enumerate(a) if x == 0]
    assert a == noise_actions(actions, np.random.default_rng(seed))
    assert noise_actions(actions, np.random.default_rng(seed), p=0.0) == actions


def test_noise_rate():
    a = noise_actions([1] * 20000, np.random.default_rng(0))
    changed = sum(x != 1 for x in a) / len(a)
    assert abs(changed - 0.7 * 2 / 3) < 0.02  # replaced w.p. 0.7 by one of 1..3, two of which differ


def test_mcq_options():
    opts, pos = mcq_options("a", ["b", "a", "c", "b", "d", "e"], np.random.default_rng(1))
    assert len(set(opts)) == 4 and opts[pos] == "a" and set(opts) <= set("abcde")
    assert mcq_options("a", ["b", "a", "c", "b", "d", "e"], np.random.default_rng(1)) == (opts, pos)
    assert mcq_options("a", ["a", "b", "c", "b"], np.random.default_rng(1)) is None


@pytest.fixture(scope="module")
def variants(synth_dataset, tmp_path_factory):
    root = tmp_path_factory.mktemp("variants") / "d"
    shutil.copytree(synth_dataset, root)
    ids_before = {p.name: p.read_bytes() for p in (root / "ids").iterdir()}
    run_chunk(root, HPACConfig(n=1, p=1.0), engine=1, name="n1")
    run_build_vln(root, VLNConfig(chunking="n1"), engine=1)
    run_build_ids(root, IDSConfig(chunking="n1"), engine=1)
    run_build_ids(root, IDSConfig(variant=IdsVariant.mcq, seed=5), engine=1)
    run_build_ids(root, IDSConfig(variant=IdsVariant.noised, seed=5), engine=1)
    run_build_ids(root, IDSConfig(sources=("r2r", "rxr")), engine=1)
    return root, ids_before


def test_named_chunkings_and_variants_sit_side_by_side(variants):
    root, ids_before = variants
    r = Reader(root)
    assert r.configs == ["ids", "vln", "ids_mcq", "ids_n1", "ids_noised", "ids_r2r_rxr", "vln_n1"]
    assert {p.name: p.read_bytes() for p in (root / "ids").iterdir()} == ids_before  # the default is untouched
    names = [c["config_name"] for c in card_metadata(load_manifest(root))["configs"]]
    assert {"chunks_n1", "ids_n1", "vln_n1", "ids_mcq", "ids_noised"} <= set(names)
    assert "ids_r2r_rxr" not in names  # the card declares only configs that hold rows (it has none)
    for c in read_shard(root, "chunks_n1", 0).to_pylist():  # n = 1, p = 1: the greedy merge
        assert all(len(ch["sub_actions"]) == 1 for ch in c["chunks"])
    n1 = list(r.iter_samples("vln_n1", images=False))
    assert n1 and all(len(s["target"]) == 1 for s in n1)
    assert r.num_samples("ids_r2r_rxr") == 0  # synthetic trajectories: VLN only
    assert load_manifest(root)["stages"]["ids_r2r_rxr"]["counts"]["trajectories_of_other_sources"] == 6


def test_mcq_samples(variants):
    root, _ = variants
    r = Reader(root)
    plain = {s["sample_id"]: s for s in r.iter_samples("ids", images=False)}
    mcq = list(r.iter_samples("ids_mcq", decode=False))
    assert mcq
    for s in mcq:
        assert s["target_text"] in "ABCD" and len(s["target_text"]) == 1
        assert "Select the correct answer from the four options (A, B, C, or D). Options: \n A. " in s["prompt"]
        opts = s["prompt"].split("Options: \n A. ")[1].replace(" \n B. ", "|").replace(" \n C. ", "|") \
            .replace(" \n D. ", "|").split("|")
        assert len(set(opts)) == 4 and opts["ABCD".index(s["target_text"])] == plain[s["sample_id"]]["target_text"]
        assert len(s["images"]) == 2
    counts = load_manifest(root)["stages"]["ids_mcq"]["counts"]
    assert counts["samples"] + counts["dropped_fewer_than_3_distractors"] == len(plain)


def test_noised_samples(variants):
    root, _ = variants
    traj = {t["episode_id"]: t for k in range(2) for t in read_shard(root, "trajectories", k).to_pylist()}
    noised = list(Reader(root).iter_samples("ids_noised", images=False))
    plain = list(Reader(root).iter_samples("ids", images=False))
    assert [s["target_text"] for s in noised] != [s["target_text"] for s in plain]
    by_record: dict = {}
    for s in noised:
        by_record.setdefault((s["episode_id"], s["source_episode_id"], s["instruction_index"]), []).append(s)
    for (eid, src, j), ss in by_record.items():
        want = noise_actions(traj[eid]["actions"], episode_rng(5, "ids-noise", record_key(src, j)))
        for s in ss:  # each target is the noised actions it covers; the frames are the true ones
            assert [int(x) for x in expand([SubAction(t["action"], t["count"]) for t in s["target"]])] == \
                want[s["start_step"]:s["goal_step"]]
            assert [f["step"] for f in s["frames"]] == [s["start_step"], s["goal_step"]]


def test_variants_are_reproducible(variants, synth_dataset, tmp_path):
    root, _ = variants
    again = tmp_path / "again"
    shutil.copytree(synth_dataset, again)
    run_build_ids(again, IDSConfig(variant=IdsVariant.mcq, seed=5), engine=2)
    run_build_ids(again, IDSConfig(variant=IdsVariant.noised, seed=5), engine=2)
    for c in ("ids_mcq", "ids_noised"):
        a, b = sorted((root / c).iterdir()), sorted((again / c).iterdir())
        assert [p.read_bytes() for p in a] == [p.read_bytes() for p in b]
    run_build_ids(again, IDSConfig(variant=IdsVariant.mcq, seed=6), engine=1)
    assert [p.read_bytes() for p in sorted((again / "ids_mcq").iterdir())] != \
        [p.read_bytes() for p in sorted((root / "ids_mcq").iterdir())]


def test_variant_configs_export_and_errors(variants, tmp_path):
    root, _ = variants
    res = export_messages(root, tmp_path / "m", ExportConfig(configs=("ids_mcq",), relative_paths=True))
    assert res["records"]["ids_mcq"] == Reader(root).num_samples("ids_mcq")
    with pytest.raises(ConfigError, match="not a valid"):
        IDSConfig(sources=("R2R!",))
    with pytest.raises(ConfigError, match="chunking name"):
        run_chunk(root, HPACConfig(), engine=1, name="Bad Name")
