"""Robot logs with continuous motion and damage: each step's observation is the image taken when the
robot was at that step's pose, and what cannot be read is on record (issue 18)."""

import functools
import json
import math
import struct

import numpy as np
import pyarrow.parquet as pq
import pytest

from navida_data.core.actions import Action, Pose, Units, rollout
from navida_data.errors import InputError
from navida_data.reports.steps import step_checks
from navida_data.sources.mcap.source import McapConfig, McapSource
from navida_data.sources.mcap.topics import ros_to_habitat
from navida_data.stages.ingest import IngestConfig, run_ingest
from tests.conftest import SHARED
from tests.mcap_logs import (
    ARC,
    SINE,
    TURN_IN_PLACE,
    chunk_offsets,
    corrupt_chunk,
    motion,
    robot_at,
    write_log,
    write_motion_log,
)

TURTLEBOT = SHARED / "data" / "mcap" / "nav2_turtlebot_odom.mcap"
LINE = [("line", 2.0, 0.5)]


def ingest(tmp_path, log, name="d", **kw):
    src = McapSource(McapConfig((log,), **kw))
    out = tmp_path / name
    res = run_ingest(src, out, IngestConfig(max_reject_fraction=1.0), engine=1)
    rows = pq.read_table(out / "trajectories").to_pylist()
    return src, res, rows, out


def rejects(out):
    return [json.loads(x) for x in (out / "rejects.jsonl").read_text().splitlines()]


def letters(actions):
    return "".join("SFLR"[a] for a in actions)


@functools.cache
def _images() -> dict[bytes, int]:
    from tests.mcap_logs import jpeg_for

    return {jpeg_for(i): i for i in range(600)}


def frame_index(out, eid):
    """The image index (tests.mcap_logs.jpeg_for) of each stored frame of an episode."""
    t = pq.read_table(out / "frames").to_pylist()
    rows = sorted((r for r in t if r["episode_id"] == eid), key=lambda r: r["step"])
    return [_images()[r["image"]["bytes"]] for r in rows]  # a datasets Image struct since schema v3


# -- 1. a header clock that steps back or forward --------------------------------------------------

@pytest.mark.parametrize("jump_s", [-3.0, 3.0], ids=["back", "forward"])
def test_a_header_clock_that_jumps_falls_back_to_the_log_time(tmp_path, jump_s):
    poses = motion(LINE)
    mid = poses[len(poses) // 2][0]
    log = tmp_path / "clock.mcap"
    write_motion_log(log, poses, header=lambda t: t + int(jump_s * 1e9) if t >= mid else t)
    src, res, rows, out = ingest(tmp_path, log)
    plan = src.log_plans()[0]
    assert plan.clock == "log"
    assert any(("step back" if jump_s < 0 else "jump forward") in n and "log clock used" in n for n in plan.notes)
    assert [letters(r["actions"]) for r in rows] == ["F" * 8 + "S"] and res.rejected == 0
    assert len(set(frame_index(out, rows[0]["episode_id"]))) == 9  # a new view at every step
    assert not [c for c in step_checks(rows[0], json.loads(rows[0]["info"])) if c["flags"]]
    with pytest.raises(InputError, match="header stamps of /odom .* log time at message 50; use --clock log"):
        McapSource(McapConfig((log,), clock="header")).tasks()


# -- 2. turns in place, arcs, sinusoids -------------------------------------------------------------

def check_steps_follow_the_robot(poses, rows, out, units=Units()):
    """Each step's frame is the image taken at the step's time, the stored pose is the robot's then,
    a turn's two frames differ and show the robot turning its way, and the replay stays on the path."""
    cam = {t: i for i, (t, *_rest) in enumerate(poses[::2])}
    cam_t = np.array(sorted(cam))
    for r in rows:
        info = json.loads(r["info"])
        idx = frame_index(out, r["episode_id"])
        assert len(idx) == len(r["actions"]) + 1
        for k, (t, img) in enumerate(zip(r["timestamps_ns"], idx)):
            assert abs(int(cam_t[img]) - t) <= 50_000_000  # the nearest frame of a 10 Hz camera
            x, y, yaw = robot_at(poses, t)
            hx, _, hz, hyaw = ros_to_habitat(x, y, 0.0, yaw)
            p = r["poses"][k]
            assert math.hypot(p["x"] - hx, p["z"] - hz) < 0.01
            assert abs(math.remainder(p["yaw"] - hyaw, 2 * math.pi)) < 0.01
        for k, a in enumerate(r["actions"]):
            if a in (Action.TURN_LEFT, Action.TURN_RIGHT):
                assert idx[k] != idx[k + 1], f"turn {k} of {r['episode_id']} shows one view"
                turned = math.remainder(r["poses"][k + 1]["yaw"] - r["poses"][k]["yaw"], 2 * math.pi)
                assert (turned > 0) == (a == Action.TURN_LEFT)
        assert not [c for c in step_checks(r, info) if c["flags"]]
        # the rollout of the actions is the agent, and it stays within the stated bound of the logged path
        a0 = info["agent_poses"][0]
        roll = rollout(Pose(a0[0], 0.0, a0[1], a0[2]), r["actions"], units)
        track = np.array([ros_to_habitat(x, y, 0.0, yaw)[::2] for _, x, y, yaw in poses])
        for q in roll:
            assert np.min(np.hypot(track[:, 0] - q.x, track[:, 1] - q.z)) <= 0.2
        last, end = r["poses"][-1], roll[-1]
        assert math.hypot(last["x"] - end.x, last["z"] - end.z) <= 0.2
        assert abs(math.remainder(last["yaw"] - end.yaw, 2 * math.pi)) <= math.radians(units.turn_deg) / 2 + 1e-6


def test_a_turn_in_place_off_the_grid_gets_one_view_per_turn(tmp_path):
    poses = motion(TURN_IN_PLACE)
    log = tmp_path / "turn.mcap"
    write_motion_log(log, poses)
    _, _, rows, out = ingest(tmp_path, log)
    assert [letters(r["actions"]) for r in rows] == ["F" * 9 + "L" * 6 + "F" * 8 + "S"]
    check_steps_follow_the_robot(poses, rows, out)


@pytest.mark.parametrize("moves", [ARC, SINE], ids=["arc", "sine"])
def test_continuous_motion_keeps_frames_with_their_poses(tmp_path, moves):
    poses = motion(moves)
    log = tmp_path / "drive.mcap"
    write_motion_log(log, poses)
    _, res, rows, out = ingest(tmp_path, log)
    assert res.rejected == 0 and len(rows) == 1
    turns = sum(a in (2, 3) for a in rows[0]["actions"])
    assert turns >= 10
    check_steps_follow_the_robot(poses, rows, out)


def test_real_turtlebot_final_rotation_gives_distinct_turns_and_the_last_pose_agrees(tmp_path):
    _, _, rows, _ = ingest(tmp_path, TURTLEBOT)
    r = rows[-1]
    acts, ts, poses = r["actions"], r["timestamps_ns"], r["poses"]
    tail = len(acts) - 1
    while tail > 0 and acts[tail - 1] in (2, 3):
        tail -= 1
    turns = acts[tail:-1]
    assert len(turns) >= 9 and len(set(turns)) == 1  # the final ~159 degree rotation
    assert len(set(ts[tail:len(acts)])) == len(turns) + 1  # each turn at its own time
    yaws = [p["yaw"] for p in poses[tail:len(acts)]]
    assert len({round(y, 3) for y in yaws}) == len(yaws)
    info = json.loads(r["info"])
    a0 = info["agent_poses"][0]
    end = rollout(Pose(a0[0], 0.0, a0[1], a0[2]), acts, Units())[-1]
    assert abs(math.remainder(poses[-1]["yaw"] - end.yaw, 2 * math.pi)) <= math.radians(7.5) + 1e-6
    assert math.hypot(poses[-1]["x"] - end.x, poses[-1]["z"] - end.z) <= 0.2
    assert not [c for c in step_checks(r, info) if c["flags"] and c["step"] >= tail]


# -- 3. steps without an image are trimmed, not the episode rejected --------------------------------

def test_steps_without_an_image_are_trimmed_and_the_episode_split_at_a_gap(tmp_path):
    poses = motion([("line", 4.0, 0.5)])
    t0 = poses[0][0]
    log = tmp_path / "holes.mcap"
    # no image for the first 0.6 s: the steps at 0 and 0.5 s have none
    write_motion_log(log, poses, drop_frames=(t0, t0 + 600_000_000))
    src, res, rows, out = ingest(tmp_path, log)
    assert res.rejected == 0 and len(rows) == 1
    info = json.loads(rows[0]["info"])
    assert info["steps_trimmed"] == {"start": 2, "end": 0}
    plan = src.log_plans()[0]
    assert plan.trimmed_steps == 2 and "2 steps without an image trimmed" in " ".join(plan.notes)
    assert letters(rows[0]["actions"]) == "F" * 14 + "S"
    log2 = tmp_path / "gap.mcap"
    write_motion_log(log2, poses, drop_frames=(t0 + 3_000_000_000, t0 + 4_000_000_000))
    src, res, rows, out = ingest(tmp_path, log2, name="d2")
    # the steps at 3 and 3.5 s have no image: the episode is split there
    assert res.rejected == 0 and [letters(r["actions"]) for r in rows] == ["F" * 5 + "S", "F" * 8 + "S"]
    assert [json.loads(r["info"])["steps_trimmed"] for r in rows] == [{"start": 0, "end": 11}, {"start": 8, "end": 0}]
    assert src.log_plans()[0].trimmed_steps == 2
    log3 = tmp_path / "blind.mcap"  # images only after the robot has arrived: nothing to save
    write_motion_log(log3, poses, drop_frames=(t0, poses[-1][0] - 500_000_000))
    _, res, rows, out = ingest(tmp_path, log3, name="d3")
    assert rows == [] and [r["kind"] for r in rejects(out)] == ["missing_frames"]
    assert "no step of the episode has an image" in rejects(out)[0]["reason"]


# -- 4. damage on record --------------------------------------------------------------------------

def test_truncation_and_skipped_chunks_are_in_the_manifest_and_the_report(tmp_path):
    from navida_data.reports.site.build import ReportConfig, build_report

    full = tmp_path / "full.mcap"
    write_log(full, "cdr_odom")
    cut = tmp_path / "cut.mcap"
    data = full.read_bytes()
    cut.write_bytes(data[:int(len(data) * 0.8)])
    _, _, _, out = ingest(tmp_path, cut)
    (logrec,) = json.loads((out / "manifest.json").read_text())["stages"]["ingest"]["logs"]
    (dmg,) = logrec["damage"]
    assert dmg["kind"] == "truncated" and dmg["file"] == str(cut) and 0 < dmg["lost_bytes"] <= len(data) * 0.2
    assert dmg["offset"] + dmg["lost_bytes"] == int(len(data) * 0.8)
    bad = tmp_path / "bad.mcap"
    off = corrupt_chunk(full, bad, len(chunk_offsets(full)) - 3)
    _, _, rows, out2 = ingest(tmp_path, bad, name="d2")
    (dmg,) = json.loads((out2 / "manifest.json").read_text())["stages"]["ingest"]["logs"][0]["damage"]
    assert dmg["kind"] == "corrupt_chunk" and dmg["offset"] == off and dmg["messages"] > 0
    assert set(dmg["by_topic"]) <= {"/odom", "/cmd_vel", "/camera/image/compressed"} and dmg["lost_ns"]
    assert sum(dmg["by_topic"].values()) == dmg["messages"]
    site = tmp_path / "site"
    build_report(out2, site, ReportConfig(episodes=10))
    page = (site / "episodes" / f"{rows[-1]['episode_id']}.html").read_text()
    assert "/odom" in page and "header clock" in page and f"byte {off}" in page and "per-step" in page.lower()
    assert f"byte {off}" in (site / "index.html").read_text()


# -- 5. NaN and inf pose fields ------------------------------------------------------------------

@pytest.mark.parametrize("field_", ["yaw", "x"])
@pytest.mark.parametrize("value", [float("nan"), float("inf")], ids=["nan", "inf"])
def test_non_finite_pose_fields_reject_their_span_with_a_reason(tmp_path, field_, value):
    poses = motion([("line", 4.0, 0.5)])
    for i in range(80, 83):
        t, x, y, yaw = poses[i]
        poses[i] = (t, value if field_ == "x" else x, y, value if field_ == "yaw" else yaw)
    log = tmp_path / "nan.mcap"
    write_motion_log(log, poses)
    _, res, rows, out = ingest(tmp_path, log)
    (rej,) = [r for r in rejects(out) if r["kind"] == "non_finite_pose"]
    assert "poses 80..82" in rej["reason"] and ("z" if field_ == "x" else "yaw") in rej["reason"]
    assert res.ingested == 2  # the driving before and after the span
    for r in rows:
        assert all(math.isfinite(v) for p in r["poses"] for v in p.values())


# -- 6. a damaged record length ------------------------------------------------------------------

def test_a_damaged_record_length_resynchronises_at_the_next_chunk(tmp_path):
    full = tmp_path / "full.mcap"
    d = write_log(full, "cdr_odom")
    offs = chunk_offsets(full)
    data = bytearray(full.read_bytes())
    which = offs[len(offs) // 2]
    (length,) = struct.unpack_from("<Q", data, which + 1)
    struct.pack_into("<Q", data, which + 1, length - 700)  # lands inside the chunk's own data
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    src, _, rows, out = ingest(tmp_path, bad)
    (prob,) = src.log_plans()[0].problems
    assert prob.kind == "corrupt_record" and prob.offset == which
    assert f"byte {offs[len(offs) // 2 + 1]}" in prob.message  # the next chunk
    assert src.log_plans()[0].span_ns[1] == d.poses[-1][0]  # the rest of the file is read
    per_chunk = len(d.poses) / len(offs)
    assert src.log_plans()[0].pose_samples >= len(d.poses) - 2 * per_chunk


# -- 7. JSON odometry ---------------------------------------------------------------------------

def test_json_planar_odometry_is_found_without_pose_fields(tmp_path):
    poses = motion(LINE)
    log = tmp_path / "json.mcap"
    write_motion_log(log, poses, odom="json")
    src, _, rows, _ = ingest(tmp_path, log)
    assert (src.log_plans()[0].pose_topic, src.log_plans()[0].pose_kind) == ("/robot/odom2d", "planar_json")
    assert [letters(r["actions"]) for r in rows] == ["F" * 8 + "S"]


def test_a_json_topic_without_planar_fields_is_named_in_the_error(tmp_path):
    from tests.mcap_logs import _Log

    log = tmp_path / "other.mcap"
    w = _Log(log)
    w.json_channel("/robot/state", "State")
    for i in range(5):
        w.write("/robot/state", 1000 + i, {"px": 1.0, "py": 2.0, "heading": 0.1})
    w.close()
    with pytest.raises(InputError, match=r"JSON topic /robot/state has fields heading, px, py, not x,y,theta / "
                                         r"x,y,yaw: give --pose-fields"):
        McapSource(McapConfig((log,))).tasks()


def test_the_card_declares_only_configs_that_hold_rows(tmp_path):
    from navida_data.core.hpac import HPACConfig
    from navida_data.stages.chunk import run_chunk
    from navida_data.stages.ids import IDSConfig, run_build_ids
    from navida_data.stages.vln import VLNConfig, run_build_vln
    from navida_data.storage.card import card_metadata
    from navida_data.storage.manifest import load_manifest

    blind = tmp_path / "blind.mcap"
    write_motion_log(blind, motion(LINE), camera=False)  # no camera
    _, _, _, out = ingest(tmp_path, blind)
    run_chunk(out, HPACConfig(seed=0), engine=1)
    names = [c["config_name"] for c in card_metadata(load_manifest(out))["configs"]]
    assert names == ["trajectories", "chunks"]
    log = tmp_path / "mute.mcap"
    write_motion_log(log, motion(LINE))  # a camera, no instruction
    _, _, _, out = ingest(tmp_path, log, name="d2")
    run_chunk(out, HPACConfig(seed=0), engine=1)
    run_build_ids(out, IDSConfig(), engine=1)
    run_build_vln(out, VLNConfig(), engine=1)
    names = [c["config_name"] for c in card_metadata(load_manifest(out))["configs"]]
    assert names == ["ids", "trajectories", "frames", "chunks"]
