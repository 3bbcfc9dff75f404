"""Every malformed field of every source is a reject naming its file, line/episode and field; never a
traceback, never a hang; the counts always add up. Explicit cases from issue 6 (items 6, 7), then
hypothesis property tests putting arbitrary JSON values in every field of each source (item 9)."""

from __future__ import annotations

import gzip
import json
import math
import tempfile
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from navida_data.sources.navida import NavidaConfig, NavidaSource
from navida_data.sources.streamvln import StreamVLNConfig, StreamVLNSource
from navida_data.sources.vlnce import VLNCEConfig, VLNCESource
from navida_data.stages.ingest import IngestConfig, run_ingest
from tests.fixtures import write_navida, write_streamvln

LOOSE = IngestConfig(max_reject_fraction=1.0)
MISSING = object()
"""A field left out of the record."""


# --- VLN-CE records, written in the split's on-disk form ---------------------------------------------

def vlnce_episode(eid: Any = 1) -> dict[str, Any]:
    return {"episode_id": eid, "trajectory_id": 7, "scene_id": "scene/a.glb", "start_position": [1.0, 0.1, -2.0],
            "start_rotation": [0.0, 0.38, 0.0, 0.92], "instruction": {"instruction_text": "walk to the door"},
            "info": {"geodesic_distance": 1.5}, "goals": [{"position": [1.0, 0.1, -2.25]}]}


def vlnce_gt() -> dict[str, Any]:
    return {"actions": [1, 2, 0], "forward_steps": 1, "locations": [[1.0, 0.1, -2.0], [0.9, 0.1, -2.2]]}


def write_vlnce(root: Path, episodes: list[Any], gt: dict[str, Any]) -> tuple[Path, Path]:
    root.mkdir(parents=True, exist_ok=True)
    ep, g = root / "val.json.gz", root / "val_gt.json.gz"
    with gzip.open(ep, "wt") as f:
        json.dump({"episodes": episodes}, f)
    with gzip.open(g, "wt") as f:
        json.dump(gt, f)
    return ep, g


def ingest_vlnce(root: Path, episodes: list[Any], gt: dict[str, Any]):  # type: ignore[no-untyped-def]
    ep, g = write_vlnce(root / "in", episodes, gt)
    return run_ingest(VLNCESource(VLNCEConfig(ep, g)), root / "out", LOOSE, engine=1), str(ep), str(g)


@pytest.mark.parametrize(("change", "kind", "text"), [
    ({"instruction": "walk to the door"}, "invalid_record", "instruction must be an object"),
    ({"info": "far"}, "invalid_record", "info must be an object"),
    ({"start_position": "abc"}, "invalid_record", "start_position must be a list of 3 numbers, got 'abc'"),
    ({"start_position": [[1], [2], [3]]}, "invalid_record", "start_position must be a list of 3 numbers"),
    ({"start_position": [1.0, math.nan, 0.0]}, "non_finite", "start_position is not finite"),
    ({"start_rotation": [0.0, math.inf, 0.0, 1.0]}, "non_finite", "start_rotation is not finite"),
    ({"goals": [{"position": [0.0, -math.inf, 0.0]}]}, "non_finite", "goals[0].position is not finite"),
    ({"info": {"geodesic_distance": math.nan}}, "invalid_record", "info.geodesic_distance must be a finite"),
    ({"episode_id": [2]}, "invalid_record", "episode_id must be a string or an integer"),
    ({"instruction": {"instruction_text": ["go"]}}, "invalid_record", "instruction must be a string"),
])
def test_malformed_vlnce_fields_are_rejects(tmp_path, change, kind, text):
    bad = {**vlnce_episode(2), **change}
    res, ep, _ = ingest_vlnce(tmp_path, [vlnce_episode(1), bad], {"1": vlnce_gt(), "2": vlnce_gt()})
    assert (res.input_episodes, res.ingested, res.rejected) == (2, 1, 1)
    r = res.rejects[0]
    assert r["kind"] == kind and text in r["reason"] and r["file"] == ep, r


@pytest.mark.parametrize(("change", "kind", "text"), [
    ({"locations": [[1.0, 0.1, -2.0], [math.nan, 0.1, -2.2]]}, "non_finite", "locations[1] is not finite"),
    ({"locations": [[1.0, 0.1, -2.0], "x"]}, "invalid_record", "locations[1] must be a list of 3 numbers"),
    ({"actions": [1, [2], 0]}, "unknown_action", "unknown action id [2] at index 1 of actions"),
    ({"forward_steps": "1"}, "invalid_gt", "forward_steps '1' != 1 FORWARD actions"),
])
def test_malformed_or_non_finite_ground_truth_is_a_reject(tmp_path, change, kind, text):
    res, _, g = ingest_vlnce(tmp_path, [vlnce_episode(1), vlnce_episode(2)],
                             {"1": vlnce_gt(), "2": {**vlnce_gt(), **change}})
    assert (res.ingested, res.rejected) == (1, 1)
    r = res.rejects[0]
    assert r["kind"] == kind and text in r["reason"] and r["file"] == g and r["episode_id"] == "2", r


def test_a_good_vlnce_record_is_ingested_with_finite_poses(tmp_path):
    res, _, _ = ingest_vlnce(tmp_path, [vlnce_episode(1)], {"1": vlnce_gt()})
    assert (res.ingested, res.rejected) == (1, 0)


# --- property tests --------------------------------------------------------------------------------------

SPECIAL = st.sampled_from(["", " ", "\x00", "v0\x00", "x" * 300, "\ud800", "../..", "/etc", ".", "v0/..", "é漢字",
                           -1, 0, 1, 2**70, -(2**63), 1e308, -0.0, True, False])
SCALARS = (st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True, allow_infinity=True)
           | st.text(max_size=8) | SPECIAL)
JSON = st.recursive(SCALARS, lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=4), c, max_size=3),
                    max_leaves=8)


def field(good: Any) -> st.SearchStrategy[Any]:
    """The good value, an arbitrary JSON value, or the field left out."""
    return st.one_of(st.just(good), st.just(good), JSON, st.just(MISSING))


def record(goods: dict[str, Any]) -> st.SearchStrategy[dict[str, Any]]:
    return st.fixed_dictionaries({k: field(v) for k, v in goods.items()})


def materialise(fields: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in fields.items() if v is not MISSING}


def suspects(fields: dict[str, Any], goods: dict[str, Any]) -> set[str]:
    """Fields whose value is not the known-good one (a changed nested value counts for its parent)."""
    return {k for k, v in fields.items() if v is MISSING or json.dumps(v, sort_keys=True) != json.dumps(goods[k])}


TOKENS = {"episode_id": ("episode_id", "episode id"), "video_id": ("video_id",), "instruction": ("instruction",),
          "actions": ("action",), "id": ("id",), "video": ("video",), "instructions": ("instruction",),
          "trajectory_id": ("trajectory_id",), "scene_id": ("scene_id",), "start_position": ("start_position",),
          "start_rotation": ("start_rotation",), "info": ("info",), "goals": ("goals",),
          "gt.actions": ("action",), "gt.forward_steps": ("forward_steps",), "gt.locations": ("locations",),
          "gt": ("ground truth",), "record": ("entry", "object", "missing field")}


def names_a_suspect(reason: str, sus: set[str]) -> bool:
    return any(tok in reason for s in sus for tok in TOKENS.get(s, (s,)))


def check_result(res: Any, n: int) -> None:
    assert res.input_episodes == n == res.ingested + res.rejected
    assert len(res.rejects) == res.rejected
    for r in res.rejects:
        assert r["file"] and (r["line"] is not None or r["episode_id"] is not None), r
        assert r["reason"] and "\n" not in r["reason"] and len(r["reason"]) < 1000, r


PROPERTY = settings(max_examples=25, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                           HealthCheck.data_too_large])

NAVIDA_GOOD = {"episode_id": 0, "video_id": "v0", "instruction": "walk past the sofa", "actions": [1, 2, 0]}


@pytest.fixture(scope="module")
def navida_images(tmp_path_factory: pytest.TempPathFactory) -> Path:
    _, images = write_navida(tmp_path_factory.mktemp("nav"), [], {"v0": 4})
    return images


@pytest.mark.timeout(180)
@PROPERTY
@given(st.lists(record(NAVIDA_GOOD), min_size=1, max_size=4))
def test_navida_records_with_arbitrary_fields(navida_images, recs):
    with tempfile.TemporaryDirectory() as tmp:
        ann = Path(tmp) / "ann.jsonl"
        goods = [{**NAVIDA_GOOD, "episode_id": f"e{i}"} for i in range(len(recs))]
        fields = [{**f, "episode_id": f"e{i}"} if f["episode_id"] == 0 else f for i, f in enumerate(recs)]
        ann.write_text("".join(json.dumps(materialise(f)) + "\n" for f in fields))
        res = run_ingest(NavidaSource(NavidaConfig(ann, navida_images)), Path(tmp) / "out", LOOSE, engine=1)
    check_result(res, len(recs))
    ids = [str(f.get("episode_id")) for f in fields]
    rejected = {r["line"]: r for r in res.rejects}
    for i, f in enumerate(fields):
        sus = suspects(f, goods[i])
        r = rejected.get(i + 1)
        if r is None:
            continue
        assert r["file"] == str(ann) and r["line"] == i + 1
        assert names_a_suspect(r["reason"], sus) or (r["kind"] == "duplicate" and ids.count(ids[i]) > 1), (r, f)
        if not sus:
            assert r["kind"] == "duplicate", (r, f)


STREAMVLN_GOOD = {"id": 0, "video": "v0", "instructions": ["go to the kitchen"], "actions": [-1, 1, 2]}


@pytest.fixture(scope="module")
def streamvln_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    _, root = write_streamvln(tmp_path_factory.mktemp("svln"), [], {"v0": 3})
    return root


@pytest.mark.timeout(180)
@PROPERTY
@given(st.lists(st.one_of(record(STREAMVLN_GOOD), record(STREAMVLN_GOOD), JSON), min_size=1, max_size=4))
def test_streamvln_entries_with_arbitrary_fields(streamvln_root, recs):
    fields = [_with(f, "id", 0, i) for i, f in enumerate(recs)]
    goods = [{**STREAMVLN_GOOD, "id": i} for i in range(len(recs))]
    entries = [materialise(f) if _is_record(f) else f for f in fields]
    with tempfile.TemporaryDirectory() as tmp:
        ann = Path(tmp) / "annotations.json"
        ann.write_text(json.dumps(entries))
        res = run_ingest(StreamVLNSource(StreamVLNConfig(ann, streamvln_root)), Path(tmp) / "out", LOOSE, engine=1)
        accepted = ingested_ids(Path(tmp) / "out")
    check_result(res, len(recs))
    labels = [_label(e, i, "id") for i, e in enumerate(entries)]
    for r in res.rejects:
        assert r["file"] == str(ann) and r["episode_id"] is not None
        cands = [i for i, lab in enumerate(labels) if lab == r["episode_id"]]
        assert cands, r
        sus = set().union(*(_suspects_of(fields[i], goods[i]) for i in cands))
        assert names_a_suspect(r["reason"], sus) or r["kind"] == "duplicate", (r, [entries[i] for i in cands])
    for i, f in enumerate(fields):
        if not _suspects_of(f, goods[i]) and labels.count(labels[i]) == 1:
            assert labels[i] in accepted, (f, res.rejects)


VLNCE_GOOD = {k: v for k, v in vlnce_episode(0).items()}
GT_GOOD = vlnce_gt()


@pytest.mark.timeout(180)
@PROPERTY
@given(st.lists(st.tuples(st.one_of(record(VLNCE_GOOD), record(VLNCE_GOOD), JSON),
                          st.one_of(record(GT_GOOD), record(GT_GOOD), JSON)), min_size=1, max_size=4))
def test_vlnce_episodes_and_gt_with_arbitrary_fields(pairs):
    recs = [(_with(_with(e, "episode_id", 0, i), "trajectory_id", 7, i), g) for i, (e, g) in enumerate(pairs)]
    goods = [{**VLNCE_GOOD, "episode_id": i, "trajectory_id": i} for i in range(len(pairs))]
    episodes = [materialise(e) if _is_record(e) else e for e, _ in recs]
    gt = {str(i): materialise(g) if _is_record(g) else g for i, (_, g) in enumerate(recs)}
    with tempfile.TemporaryDirectory() as tmp:
        res, ep_file, gt_file = ingest_vlnce(Path(tmp), episodes, gt)
        accepted = ingested_ids(Path(tmp) / "out")
    check_result(res, len(pairs))
    labels = [_label(e, i, "episode_id") for i, e in enumerate(episodes)]

    def suspects_of(i: int) -> set[str]:
        e, g = recs[i]
        sus = _suspects_of(e, goods[i]) | {f"gt.{k}" for k in _suspects_of(g, GT_GOOD)}
        if not _is_record(g) or labels[i] != str(i):  # no usable gt, or it is looked up under another id
            sus |= {"gt", *(f"gt.{k}" for k in GT_GOOD)}
        return sus

    for r in res.rejects:
        assert r["file"] in (ep_file, gt_file) and r["episode_id"] is not None, r
        cands = [i for i, lab in enumerate(labels) if lab == r["episode_id"]]
        assert cands, r
        sus = set().union(*(suspects_of(i) for i in cands))
        assert names_a_suspect(r["reason"], sus) or r["kind"] == "duplicate", (r, [recs[i] for i in cands])
    for i in range(len(recs)):
        if not suspects_of(i) and labels.count(labels[i]) == 1:
            assert labels[i] in accepted, (recs[i], res.rejects)


def _with(f: Any, key: str, good: Any, value: Any) -> Any:
    """``f`` with its good ``key`` replaced by a per-record value (unique ids)."""
    if _is_record(f) and type(f[key]) is type(good) and f[key] == good:
        return {**f, key: value}
    return f


def _is_record(v: Any) -> bool:
    return isinstance(v, dict) and (set(v) == set(STREAMVLN_GOOD) or set(v) == set(VLNCE_GOOD)
                                    or set(v) == set(GT_GOOD))


def _suspects_of(f: Any, goods: dict[str, Any]) -> set[str]:
    if not _is_record(f) or set(f) != set(goods):
        return {"record"}
    return suspects(f, goods)


def _label(e: Any, i: int, key: str) -> str:
    if isinstance(e, dict) and key in e and isinstance(e[key], str | int) and not isinstance(e[key], bool):
        return str(e[key])
    return f"#{i}"


def ingested_ids(out: Path) -> set[str]:
    """The input episode ids the trajectory shards stand for."""
    import pyarrow.parquet as pq

    ids: set[str] = set()
    for p in sorted((out / "trajectories").glob("*.parquet")):
        for row in pq.read_table(p, columns=["source_episode_ids"]).to_pylist():
            ids.update(row["source_episode_ids"])
    return ids
