import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from navida_data.core.actions import Pose, Units, forward_positions, yaw_from_quaternion
from navida_data.core.hpac import HPACConfig
from navida_data.errors import DatasetError
from navida_data.reports.stats import collect
from navida_data.reports.validate import validate
from navida_data.sources.vlnce import VLNCEConfig, VLNCESource
from navida_data.stages.chunk import run_chunk
from navida_data.stages.ids import IDSConfig, run_build_ids
from navida_data.stages.ingest import IngestConfig, run_ingest
from navida_data.stages.vln import VLNConfig, run_build_vln
from navida_data.storage.shards import shard_files
from tests.conftest import R2R_VAL_SEEN
from tests.fixtures import write_frames_for, write_vlnce_subset

pytestmark = pytest.mark.skipif(not R2R_VAL_SEEN.exists(), reason="shared R2R-CE data not present")
LOOSE = IngestConfig(max_reject_fraction=1.0)


@pytest.fixture(scope="module")
def val_seen(tmp_path_factory):
    out = tmp_path_factory.mktemp("vs") / "d"
    src = VLNCESource(VLNCEConfig(R2R_VAL_SEEN / "val_seen.json.gz", R2R_VAL_SEEN / "val_seen_gt.json.gz"))
    res = run_ingest(src, out, IngestConfig(), engine=2)
    run_chunk(out, HPACConfig(), engine=2)
    return res, out


def test_all_of_val_seen_ingests_chunks_and_validates(val_seen):
    res, out = val_seen
    assert (res.input_episodes, res.ingested, res.rejected) == (778, 778, 0)
    m = json.loads((out / "manifest.json").read_text())
    assert m["stages"]["ingest"]["counts"]["trajectories"] == 259  # 3 instructions per R2R path (one has 4)
    rep = validate(out)
    assert rep.ok, rep.problems[:3]
    assert len(rep.replay) == 259
    mx = max(r["max_m"] for r in rep.replay)
    mean = float(np.mean([r["mean_m"] for r in rep.replay]))
    assert mx < 0.35 and mean < 0.02, (mx, mean)  # measured: 0.310 m max, 0.0137 m mean
    s = collect(out)
    assert s["episodes"] == {"vlnce/val_seen": 259}
    assert 0.60 <= s["vln"]["fraction_3_to_5"] <= 0.78


def _chunks_by_record(root):
    return {(r["task"], r["source_episode_id"], r["instruction_index"]): r["chunks"]
            for p in sorted((root / "chunks").glob("*.parquet")) for r in pq.read_table(p).to_pylist()}


def test_instructions_are_kept_verbatim(val_seen):
    _, out = val_seen
    with __import__("gzip").open(R2R_VAL_SEEN / "val_seen.json.gz") as f:
        raw = {str(e["episode_id"]): e["instruction"]["instruction_text"] for e in json.load(f)["episodes"]}
    got = {i["source_episode_id"]: i["text"] for p in sorted((out / "trajectories").glob("*.parquet"))
           for r in pq.read_table(p).to_pylist() for i in r["instructions"]}
    assert got == raw
    assert sum(t.endswith(" ") for t in got.values()) == 778  # every R2R-CE instruction ends in a space


def test_a_subset_of_the_split_chunks_exactly_as_the_whole_split(val_seen, tmp_path):
    _, whole = val_seen
    ep, gt = write_vlnce_subset(R2R_VAL_SEEN, tmp_path / "in", 12)
    ep, gt = ep.rename(ep.with_name("vs12.json.gz")), gt.rename(gt.with_name("vs12_gt.json.gz"))
    out = tmp_path / "out"
    run_ingest(VLNCESource(VLNCEConfig(ep, gt)), out, LOOSE, engine=1)
    run_chunk(out, HPACConfig(), engine=1)
    sub, full = _chunks_by_record(out), _chunks_by_record(whole)
    assert len(sub) == 2 * 12  # one vln and one ids chunking per record
    assert all(sub[k] == full[k] for k in sub)  # seeded by (seed, task, record) only, not by the file name


def test_poses_come_from_the_start_quaternion(val_seen):
    _, out = val_seen
    row = pq.read_table(shard_files(out, "trajectories", 0)[0]).slice(0, 1).to_pylist()[0]
    info = json.loads(row["info"])
    p0 = row["poses"][0]
    assert [p0["x"], p0["y"], p0["z"]] == info["gt_locations"][0]
    assert p0["yaw"] == pytest.approx(yaw_from_quaternion(-0.0, 0.9659258262890683, -0.0, -0.25881904510252063))
    assert len(row["poses"]) == len(row["actions"]) + 1 and row["num_frames"] == 0


def test_build_without_frames_says_the_dataset_has_none(val_seen):
    _, out = val_seen
    with pytest.raises(DatasetError, match="has no frames"):
        run_build_ids(out, IDSConfig(), engine=1)
    with pytest.raises(DatasetError, match="has no frames"):
        run_build_vln(out, VLNConfig(), engine=1)


def test_wrong_turn_unit_is_named(tmp_path):
    ep, gt = write_vlnce_subset(R2R_VAL_SEEN, tmp_path / "in", 9)
    out = tmp_path / "out30"
    run_ingest(VLNCESource(VLNCEConfig(ep, gt, turn_deg=30)), out, LOOSE, engine=1)
    rep = validate(out, hashes=False)
    msgs = [p.message for p in rep.problems if p.check == "replay"]
    assert msgs and all("wrong turn unit" in m and "--turn-deg 15" in m for m in msgs)


def test_thirty_degree_data_replayed_at_fifteen_is_named(tmp_path):
    def to_30(eps, gt):  # make the gt 30-degree data: locations of the actions executed at 30 deg
        for e in eps:
            g = gt[str(e["episode_id"])]
            start = Pose(*e["start_position"], yaw_from_quaternion(*e["start_rotation"]))
            g["locations"] = forward_positions(start, g["actions"], Units(turn_deg=30)).tolist()

    ep, gt = write_vlnce_subset(R2R_VAL_SEEN, tmp_path / "in", 6, edit=to_30)
    out = tmp_path / "out"
    run_ingest(VLNCESource(VLNCEConfig(ep, gt)), out, LOOSE, engine=1)
    msgs = [p.message for p in validate(out, hashes=False).problems]
    assert msgs and all("wrong turn unit" in m and "--turn-deg 30" in m for m in msgs)
    assert validate(out, hashes=False, replay_tolerance_m=100).ok


def _first_ids(ep_path):
    import gzip

    with gzip.open(ep_path) as f:
        return json.load(f)["episodes"]


@pytest.mark.parametrize("style", ["navida", "janus"])
def test_frames_from_navida_or_janusvln_directories(tmp_path, style):
    ep, gt = write_vlnce_subset(R2R_VAL_SEEN, tmp_path / "in", 6)  # two trajectories of three episodes
    eps = _first_ids(ep)
    gtd = json.loads(__import__("gzip").open(gt).read())
    frames = tmp_path / "frames"
    # frames exist for one episode of each trajectory (a renderer saves one folder per episode)
    for e in (eps[1], eps[3]):
        write_frames_for(frames, str(e["episode_id"]), gtd[str(e["episode_id"])]["actions"], style)
    out = tmp_path / "out"
    res = run_ingest(VLNCESource(VLNCEConfig(ep, gt, frames)), out, LOOSE, engine=1)
    assert (res.ingested, res.rejected) == (6, 0)
    run_chunk(out, HPACConfig(), engine=1)
    ids = run_build_ids(out, IDSConfig(), engine=1)
    vln = run_build_vln(out, VLNConfig(), engine=1)
    chunks = pq.read_table(shard_files(out, "chunks", 0)[0]).to_pylist()
    n_ids = sum(len([c for c in r["chunks"] if c["sub_actions"] != [{"action": 0, "count": 1}]])
                for r in chunks if r["task"] == "ids")
    n_vln = sum(len(r["chunks"]) for r in chunks if r["task"] == "vln")
    assert len([r for r in chunks if r["task"] == "ids"]) == 6  # one chunking per record (episode)
    assert ids["counts"]["samples"] == n_ids  # IDS per record, as the release
    assert vln["counts"]["samples"] == n_vln  # each instruction with its own chunks
    assert validate(out).ok
    s = collect(out)
    assert s["episodes"] == {"vlnce/val_seen": 2} and s["samples"] == {"ids": n_ids, "vln": n_vln}
    # --ids-per trajectory: IDS chunks drawn once per trajectory (its first record), VLN unchanged
    from tests.test_cli import ok

    ok("chunk", out, "--ids-per", "trajectory", "--workers", "1")
    ok("build-ids", out, "--workers", "1")
    ok("build-vln", out, "--workers", "1")
    chunks = pq.read_table(shard_files(out, "chunks", 0)[0]).to_pylist()
    ids_rows = [r for r in chunks if r["task"] == "ids"]
    assert [r["source_episode_id"] for r in ids_rows] == [str(eps[0]["episode_id"]), str(eps[3]["episode_id"])]
    dedup = sum(len([c for c in r["chunks"] if c["sub_actions"] != [{"action": 0, "count": 1}]]) for r in ids_rows)
    assert collect(out)["samples"] == {"ids": dedup, "vln": n_vln} and validate(out).ok
    assert 2.5 * dedup < n_ids < 3.5 * dedup


def test_janusvln_names_that_disagree_with_gt_reject_the_trajectory(tmp_path):
    ep, gt = write_vlnce_subset(R2R_VAL_SEEN, tmp_path / "in", 3)
    e = _first_ids(ep)[0]
    gtd = json.loads(__import__("gzip").open(gt).read())
    actions = list(gtd[str(e["episode_id"])]["actions"])
    write_frames_for(tmp_path / "frames", str(e["episode_id"]), actions, "janus")
    d = tmp_path / "frames" / str(e["episode_id"])
    k = next(i for i, a in enumerate(actions) if a == 1)
    (d / f"step_{k:04d}_move_forward.png").rename(d / f"step_{k:04d}_turn_left.png")
    res = run_ingest(VLNCESource(VLNCEConfig(ep, gt, tmp_path / "frames")), tmp_path / "out", LOOSE, engine=1)
    assert res.rejected == 3 and res.ingested == 0  # all three instructions of the trajectory
    assert all(r["kind"] == "frames_disagree" and "says turn_left but gt action" in r["reason"] for r in res.rejects)


def test_janusvln_every_episode_folder_is_checked(tmp_path):
    # a renderer saves one folder per episode: a mislabelled frame in any of them rejects that episode
    ep, gt = write_vlnce_subset(R2R_VAL_SEEN, tmp_path / "in", 3)
    eps = [str(e["episode_id"]) for e in _first_ids(ep)]
    gtd = json.loads(__import__("gzip").open(gt).read())
    actions = list(gtd[eps[0]]["actions"])
    for e in eps:
        write_frames_for(tmp_path / "frames", e, actions, "janus")
    d = tmp_path / "frames" / eps[2]
    k = next(i for i, a in enumerate(actions) if a == 1)
    (d / f"step_{k:04d}_move_forward.png").rename(d / f"step_{k:04d}_turn_left.png")
    res = run_ingest(VLNCESource(VLNCEConfig(ep, gt, tmp_path / "frames")), tmp_path / "out", LOOSE, engine=1)
    assert (res.ingested, res.rejected) == (2, 1)
    assert res.rejects[0]["episode_id"] == eps[2] and res.rejects[0]["kind"] == "frames_disagree"
    assert f"step_{k:04d}_turn_left.png says turn_left" in res.rejects[0]["reason"]
    traj = pq.read_table(shard_files(tmp_path / "out", "trajectories", 0)[0]).to_pylist()
    assert traj[0]["source_episode_ids"] == eps[:2] and traj[0]["num_frames"] == len(actions) + 1


def test_missing_frames_reject_every_instruction_of_the_trajectory(tmp_path):
    ep, gt = write_vlnce_subset(R2R_VAL_SEEN, tmp_path / "in", 6)
    eps = _first_ids(ep)
    gtd = json.loads(__import__("gzip").open(gt).read())
    write_frames_for(tmp_path / "frames", str(eps[0]["episode_id"]), gtd[str(eps[0]["episode_id"])]["actions"])
    res = run_ingest(VLNCESource(VLNCEConfig(ep, gt, tmp_path / "frames")), tmp_path / "out", LOOSE, engine=1)
    assert (res.ingested, res.rejected) == (3, 3)
    assert {r["episode_id"] for r in res.rejects} == {str(e["episode_id"]) for e in eps[3:]}
    assert all(r["kind"] == "missing_frames" for r in res.rejects)


def test_gt_errors_and_language_filter(tmp_path):
    def edit(eps, gt):
        gt.pop(str(eps[0]["episode_id"]))                              # no gt
        g1 = gt[str(eps[3]["episode_id"])]
        g1["forward_steps"] += 1                                       # inconsistent gt
        eps[6]["instruction"]["instruction_text"] = " "                # empty instruction
        for e in eps[9:12]:                                            # an RxR language we do not keep
            e["instruction"]["language"] = "hi-IN"
        eps[12]["instruction"]["language"] = "en-IN"

    ep, gt = write_vlnce_subset(R2R_VAL_SEEN, tmp_path / "in", 15, edit=edit)
    res = run_ingest(VLNCESource(VLNCEConfig(ep, gt)), tmp_path / "out",
                     IngestConfig(max_reject_fraction=0.25), engine=1)
    kinds = {r["episode_id"]: r["kind"] for r in res.rejects}
    assert res.input_episodes == 15 == res.ingested + res.rejected
    assert sorted(kinds.values()) == ["empty_instruction", "filtered_language", "filtered_language",
                                      "filtered_language", "invalid_gt", "missing_gt"]
    # 3 bad episodes of 15 = 20% (< 25%); the 3 filtered by --languages are a selection, not bad input
    traj = pq.read_table(shard_files(tmp_path / "out", "trajectories", 0)[0]).to_pylist()
    langs = {i["language"] for t in traj for i in t["instructions"]}
    assert langs == {"en", "en-IN"}
