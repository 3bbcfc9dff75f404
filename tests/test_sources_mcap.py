import json
import math
import shutil

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navida_data.core.actions import heading
from navida_data.core.discretise import BACK_TUBE
from navida_data.core.hpac import HPACConfig
from navida_data.errors import InputError
from navida_data.sources.mcap.source import McapConfig, McapSource
from navida_data.sources.mcap.topics import encode_raw, quaternion_yaw, ros_to_habitat
from navida_data.stages.chunk import run_chunk
from navida_data.stages.ingest import IngestConfig, run_ingest
from tests.conftest import SHARED
from tests.mcap_logs import TRUTH, chunk_offsets, corrupt_chunk, drive, image_for, jpeg_for, write_log

TURTLEBOT = SHARED / "data" / "mcap" / "nav2_turtlebot_odom.mcap"
ROSBAG2 = SHARED / "data" / "mcap" / "rosbag2_base_msgs"


def ingest(tmp_path, *logs, name="d", max_reject_fraction=0.0, **kw):
    src = McapSource(McapConfig(tuple(logs), **kw))
    out = tmp_path / name
    res = run_ingest(src, out, IngestConfig(max_reject_fraction=max_reject_fraction), engine=1)
    rows = pq.read_table(out / "trajectories").to_pylist()
    return src, res, rows, out


def frames_of(out, eid):
    t = pq.read_table(out / "frames").to_pylist()
    return [r["image"]["bytes"] for r in sorted((r for r in t if r["episode_id"] == eid), key=lambda r: r["step"])]


# -- the project's convention ------------------------------------------------------------------------

@settings(max_examples=50, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(-5, 5), st.floats(-5, 5))
def test_ros_to_habitat_keeps_the_direction_of_motion(yaw, x, y):
    # a robot at (x, y) facing yaw moves 1 m forward in ROS: (cos yaw, sin yaw)
    hx0, hy0, hz0, hyaw = ros_to_habitat(x, y, 0.3, yaw)
    hx1, _, hz1, _ = ros_to_habitat(x + math.cos(yaw), y + math.sin(yaw), 0.3, yaw)
    dx, dz = heading(hyaw)  # where the Habitat agent faces
    assert hy0 == 0.3  # ROS z (up) is Habitat y (up)
    assert math.isclose(hx1 - hx0, dx, abs_tol=1e-9) and math.isclose(hz1 - hz0, dz, abs_tol=1e-9)
    # turning left (counter-clockwise from above) increases yaw in both frames
    assert math.isclose(math.remainder(ros_to_habitat(x, y, 0, yaw + 0.1)[3] - hyaw, 2 * math.pi), 0.1, abs_tol=1e-9)


def test_quaternion_yaw():
    for yaw in (-3.0, -1.0, 0.0, 0.5, 2.9):
        assert math.isclose(quaternion_yaw(0, 0, math.sin(yaw / 2), math.cos(yaw / 2)), yaw, abs_tol=1e-12)


def test_raw_images_honour_step_and_encoding():
    img = image_for(3)  # BGR
    rgb = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    h, w = img.shape[:2]
    step = w * 3 + 5
    data = np.zeros((h, step), np.uint8)
    data[:, :w * 3] = rgb.reshape(h, -1)
    back = cv2.imdecode(np.frombuffer(encode_raw(h, w, "rgb8", step, data.tobytes()), np.uint8), cv2.IMREAD_COLOR)
    assert np.abs(back.astype(int) - img.astype(int)).mean() < 4
    mono = encode_raw(h, w, "mono8", w, np.full(h * w, 128, np.uint8).tobytes())
    assert cv2.imdecode(np.frombuffer(mono, np.uint8), cv2.IMREAD_COLOR).shape == (h, w, 3)
    with pytest.raises(ValueError, match="yuv422"):
        encode_raw(h, w, "yuv422", w * 2, b"\0" * (h * w * 2))
    with pytest.raises(ValueError, match="needs"):
        encode_raw(h, w, "rgb8", w * 3, b"\0" * 10)


# -- the real logs ---------------------------------------------------------------------------------

def test_real_turtlebot_log_two_episodes_at_the_gap(tmp_path):
    src, res, rows, out = ingest(tmp_path, TURTLEBOT)
    plan = src.log_plans()[0]
    assert (plan.pose_topic, plan.clock, plan.image_topic) == ("/odom", "header", None)
    assert res.ingested == 2 and res.rejected == 0 and len(rows) == 2
    infos = [json.loads(r["info"]) for r in rows]
    assert infos[0]["ended_by"] == "gap"
    total = sum(i["path_length_m"] for i in infos)
    assert 33.5 < total < 34.3  # 34.3 m in all, 0.66 m of it crossed during the gap
    for r, i in zip(rows, infos):
        fwd = r["actions"].count(1)
        assert abs(fwd * 0.25 - i["path_length_m"]) <= 0.1 * i["path_length_m"]
        assert i["max_deviation_m"] <= BACK_TUBE * 0.25 + 0.01  # forward steps land within the tube
        assert r["actions"][-1] == 0 and r["num_frames"] == 0
        assert len(r["poses"]) == len(r["timestamps_ns"]) == len(r["actions"]) + 1
        assert r["timestamps_ns"] == sorted(r["timestamps_ns"]) and r["instructions"] == []
    # the gap of 1.76 s lies between the episodes
    gap = (rows[1]["timestamps_ns"][0] - rows[0]["timestamps_ns"][-1]) / 1e9
    assert gap >= 1.76
    run_chunk(out, HPACConfig(seed=0), engine=1)
    from navida_data.reports.stats import collect

    stats = collect(out)
    assert "FORWARD" in json.dumps(stats) and stats


def test_real_rosbag2_directory_without_pose_topic_lists_its_topics(tmp_path):
    with pytest.raises(InputError) as e:
        McapSource(McapConfig((ROSBAG2,))).tasks()
    msg = str(e.value)
    assert "no usable pose topic" in msg
    for t in ("/one_shot/string (std_msgs/msg/String", "/one_shot/twist (geometry_msgs/msg/Twist",
              "/one_shot/vector3 (geometry_msgs/msg/Vector3"):
        assert t in msg


# -- generated logs --------------------------------------------------------------------------------

KINDS = [
    ("cdr_odom", {"compression": "zstd"}, {}),
    ("raw_tf", {"compression": "lz4"}, {}),
    ("foxglove_json", {"compression": "none"}, {}),
    ("planar_json", {"compression": "zstd"}, {"pose_fields": ("x", "y", "theta")}),
    ("cdr_odom", {"compression": "lz4", "summary": False}, {}),
    ("cdr_odom", {"empty_schema": True}, {}),
]


@pytest.mark.parametrize(("kind", "write", "read"), KINDS,
                         ids=["cdr-zstd", "raw-tf-lz4", "foxglove-json", "planar-json", "no-summary", "empty-schema"])
def test_generated_logs_recover_the_true_actions_and_images(tmp_path, kind, write, read):
    log = tmp_path / "robot.mcap"
    d = write_log(log, kind, **write)
    src, res, rows, out = ingest(tmp_path, log, **read)
    assert [r["actions"] for r in rows] == list(TRUTH)
    assert [r["timestamps_ns"] for r in rows] == d.anchors_ns
    assert src.log_plans()[0].clock == ("log" if kind == "planar_json" else "header")
    frames = dict(d.frames)
    for r, anchors in zip(rows, d.anchors_ns):
        got = frames_of(out, r["episode_id"])
        assert len(got) == r["num_frames"] == len(r["actions"]) + 1
        for img, t in zip(got, anchors):
            if kind == "raw_tf":  # encoded to JPEG once by the reader
                back = cv2.imdecode(np.frombuffer(img, np.uint8), cv2.IMREAD_COLOR)
                assert np.abs(back.astype(int) - image_for(frames[t]).astype(int)).mean() < 8
            else:
                assert img == jpeg_for(frames[t])
    if kind == "raw_tf":  # the TF chain odom -> base_footprint -> base_link carries the static height
        assert all(math.isclose(p["y"], 0.1) for r in rows for p in r["poses"])


def test_truncated_log_is_read_as_far_as_it_goes(tmp_path):
    full = tmp_path / "full.mcap"
    write_log(full, "cdr_odom")
    cut = tmp_path / "cut.mcap"
    data = full.read_bytes()
    cut.write_bytes(data[:int(len(data) * 0.8)])
    src, res, rows, _ = ingest(tmp_path, cut)
    assert [p.kind for p in src.log_plans()[0].problems] == ["truncated"]
    assert rows[0]["actions"] == TRUTH[0]  # the first episode lies wholly before the cut
    assert len(rows) == 2 and len(rows[1]["actions"]) < len(TRUTH[1])


def test_corrupt_chunk_is_skipped_and_reported(tmp_path):
    full = tmp_path / "full.mcap"
    write_log(full, "cdr_odom")
    n = len(chunk_offsets(full))
    bad = tmp_path / "bad.mcap"
    off = corrupt_chunk(full, bad, n - 3)  # a chunk in the second episode
    src, res, rows, out = ingest(tmp_path, bad, max_reject_fraction=1.0)
    (prob,) = src.log_plans()[0].problems
    assert prob.kind == "corrupt_chunk" and prob.offset == off and "skipped" in prob.message
    assert rows[0]["actions"] == TRUTH[0]
    # the rest is kept: the second episode is split at the hole, and its end survives
    assert len(rows) >= 2
    d = drive()
    plan = src.log_plans()[0]
    assert plan.span_ns[1] == d.poses[-1][0] and 0.8 * len(d.poses) < plan.pose_samples < len(d.poses)


def test_episode_too_far_from_the_track_is_rejected(tmp_path):
    log = tmp_path / "robot.mcap"
    write_log(log, "cdr_odom")
    _, res, rows, out = ingest(tmp_path, log, forward_m=1.5, max_deviation_m=0.05, max_reject_fraction=1.0)
    reasons = [json.loads(x) for x in (out / "rejects.jsonl").read_text().splitlines()]
    assert res.ingested + res.rejected == res.input_episodes
    assert any(r["kind"] == "deviation" and "--max-deviation-m" in r["reason"] for r in reasons)


def test_instruction_topic_and_logs_as_one_dataset(tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b"
    write_log(a, "cdr_odom", instruction="Walk to the door.")
    b.mkdir()
    write_log(b / "b_0.mcap", "cdr_odom")
    (b / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  storage_identifier: mcap\n"
                                     "  relative_file_paths:\n  - b_0.mcap\n")
    src, res, rows, _ = ingest(tmp_path, a, b, instruction_topic="/instruction")
    assert [r["episode_id"] for r in rows] == ["a-000", "a-001", "b-000", "b-001"]
    assert [r["instructions"][0]["text"] if r["instructions"] else None for r in rows] == [
        "Walk to the door.", "Walk to the door.", None, None]


def test_end_to_end_ids_triplets_show_the_logged_images(tmp_path):
    from navida_data.stages.ids import IDSConfig, run_build_ids

    log = tmp_path / "robot.mcap"
    d = write_log(log, "cdr_odom")
    _, _, rows, out = ingest(tmp_path, log)
    run_chunk(out, HPACConfig(seed=0), engine=1)
    run_build_ids(out, IDSConfig(), engine=1)
    ids = pq.read_table(out / "ids").to_pylist()
    assert ids
    frames = dict(d.frames)
    by_ep = {r["episode_id"]: i for i, r in enumerate(rows)}
    for s in ids:
        anchors = d.anchors_ns[by_ep[s["episode_id"]]]
        for ref in s["frames"]:
            img = frames_of(out, ref["episode_id"])[ref["step"]]
            assert img == jpeg_for(frames[anchors[ref["step"]]])
        assert s["frames"][-1]["step"] == s["goal_step"]


def test_rosbag2_copy_with_unused_topics_reads(tmp_path):
    shutil.copytree(ROSBAG2, tmp_path / "bag")
    write_log(tmp_path / "bag" / "extra.mcap", "cdr_odom")
    # metadata.yaml lists only base_msgs_0.mcap: the extra file is not part of the bag
    with pytest.raises(InputError, match="no usable pose topic"):
        McapSource(McapConfig((tmp_path / "bag",))).tasks()


def test_cli_ingest_mcap_prints_the_topics_and_vln_skips_episodes_without_instruction(tmp_path):
    from typer.testing import CliRunner

    from navida_data.cli.main import app

    log = tmp_path / "robot.mcap"
    write_log(log, "cdr_odom")
    out = tmp_path / "d"
    runner = CliRunner()
    res = runner.invoke(app, ["ingest", "mcap", str(log), "--out", str(out), "--workers", "1"],
                        env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert "poses from /odom (odometry), images from /camera/image/compressed, header clock" in res.output
    assert "pose candidates" not in res.output  # one pose topic only
    for cmd in (["chunk", str(out), "--workers", "1"], ["build-vln", str(out), "--workers", "1"]):
        res = runner.invoke(app, cmd, env={"COLUMNS": "200"})
        assert res.exit_code == 0, res.output
    assert "episodes_without_instructions" in res.output and "2" in res.output
    bad = runner.invoke(app, ["ingest", "mcap", str(ROSBAG2), "--out", str(tmp_path / "e")])
    assert bad.exit_code != 0


def test_pipeline_file_with_the_mcap_source(tmp_path):
    from navida_data.errors import ConfigError
    from navida_data.pipeline import load_pipeline

    log = tmp_path / "robot.mcap"
    write_log(log, "planar_json")
    p = tmp_path / "p.toml"
    p.write_text('[ingest]\nsource = "mcap"\nlogs = ["robot.mcap"]\npose_fields = ["x", "y", "theta"]\n'
                 'instruction = "Go."\n[chunk]\n')
    pipe = load_pipeline(p)
    assert isinstance(pipe.source, McapSource) and pipe.source.cfg.logs == (log,)
    assert pipe.source.cfg.pose_fields == ("x", "y", "theta")
    p.write_text('[ingest]\nsource = "mcap"\nlogs = ["robot.mcap"]\nclock = "gps"\n[chunk]\n')
    with pytest.raises(ConfigError, match="clock"):
        load_pipeline(p)
    # the shipped pipeline of the real log loads (where the shared data sits beside the checkout)
    from pathlib import Path

    shipped = Path(__file__).resolve().parents[1] / "pipelines" / "turtlebot_mcap.toml"
    if (shipped.parent / "../../shared/data/mcap").is_dir():
        assert isinstance(load_pipeline(shipped).source, McapSource)


def test_in_place_cdr_pose_reading_equals_full_decoding():
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from navida_data.sources.mcap.decode import cdr_pose
    from navida_data.sources.mcap.topics import pose_sample

    kinds = {"/odom": "odometry", "/amcl_pose": "pose_with_covariance"}
    n = 0
    with open(TURTLEBOT, "rb") as f:
        for _, ch, msg, dec in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=list(kinds)):
            fast = cdr_pose(kinds[ch.topic], msg.data)
            assert fast is not None and fast == pose_sample(kinds[ch.topic], dec)
            n += 1
            if n >= 150 and ch.topic == "/amcl_pose":
                break
    assert cdr_pose("odometry", b"\x00\x01\x00\x00" + b"\x00" * 10) is None  # too short: decode it fully


def test_decoders_for_idl_custom_and_empty_schemas():
    from mcap.records import Channel, Schema
    from mcap_ros2._dynamic import serialize_dynamic

    from navida_data.sources.mcap.decode import Unsupported, decoder_for

    idl = ("module my_msgs { module msg { struct Waypoint { double x; double y; string label; }; }; };\n")
    text = "float64 x\nfloat64 y\nstring label\n"
    data = serialize_dynamic("my_msgs/msg/Waypoint", text)["my_msgs/msg/Waypoint"]({"x": 1.5, "y": -2.0,
                                                                                     "label": "door"})
    ch = Channel(id=1, topic="/wp", message_encoding="cdr", schema_id=1, metadata={})
    for encoding, body in (("ros2idl", idl), ("ros2msg", text)):  # rosbags for IDL, mcap-ros2 for the custom msg
        m = decoder_for(ch, Schema(id=1, name="my_msgs/msg/Waypoint", encoding=encoding, data=body.encode()))(data)
        assert (m.x, m.y, m.label) == (1.5, -2.0, "door")
    with pytest.raises(Unsupported, match="not a standard ROS 2 message"):
        decoder_for(ch, Schema(id=1, name="my_msgs/msg/Waypoint", encoding="ros2msg", data=b""))
    with pytest.raises(Unsupported, match="message encoding"):
        decoder_for(Channel(id=2, topic="/p", message_encoding="protobuf", schema_id=1, metadata={}), None)


def test_clock_option_and_a_fixed_instruction(tmp_path):
    log = tmp_path / "robot.mcap"
    d = write_log(log, "cdr_odom")
    src, _, rows, _ = ingest(tmp_path, log, clock="log", instruction="Go to the kitchen.")
    assert src.log_plans()[0].clock == "log" and [r["actions"] for r in rows] == list(TRUTH)
    assert [r["timestamps_ns"] for r in rows] == d.anchors_ns  # the generated log times = its stamps
    assert all(r["instructions"][0]["text"] == "Go to the kitchen." for r in rows)
    planar = tmp_path / "planar.mcap"
    write_log(planar, "planar_json")
    with pytest.raises(InputError, match="without a header stamp; use --clock log"):
        McapSource(McapConfig((planar,), pose_fields=("x", "y", "theta"), clock="header")).tasks()


# -- episode building without a file ---------------------------------------------------------------

def test_episodes_are_built_from_a_track_without_a_file(tmp_path):
    """build_episodes is a pure function of (pose track, image times, instructions, config): the
    driven robot's samples in memory give the true actions, the image nearest each step and the
    instruction rule; a gap in the images trims and splits an episode; and a log file written from
    the same samples plans to the same rows."""
    from navida_data.core.discretise import Track
    from navida_data.sources.mcap.source import BuiltEpisode, ImageTimes, PoseTrack, build_episodes

    d = drive()
    t = np.array([p[0] for p in d.poses], dtype=np.int64)
    hab = np.array([ros_to_habitat(x, y, 0.0, yaw) for _, x, y, yaw in d.poses], dtype=np.float64)
    poses = PoseTrack(Track(t, hab[:, 0], hab[:, 2], hab[:, 3]), hab[:, 1], t)
    images = ImageTimes("/cam", np.array([f[0] for f in d.frames], dtype=np.int64))
    cfg = McapConfig((tmp_path / "never-read.mcap",))  # a config alone reads no file
    said = [(int(t[0]) - 1, "Go to the kitchen."), (d.anchors_ns[1][0] - 1, "Now the hall.")]
    kw = {"stem": "drv", "file": "drv.mcap", "clock": "header", "info": {"log": "drv.mcap"}}
    built = build_episodes(poses, images, said, cfg, **kw)
    assert all(isinstance(b, BuiltEpisode) for b in built.items) and built.episodes == len(TRUTH)
    assert [b.row["actions"] for b in built.items] == list(TRUTH)
    assert [b.row["timestamps_ns"] for b in built.items] == d.anchors_ns
    frame_at = dict(d.frames)
    index_of = {i: k for k, (_, i) in enumerate(d.frames)}
    for b, anchors in zip(built.items, d.anchors_ns):
        assert list(b.frames) == [index_of[frame_at[a]] for a in anchors]
        assert json.loads(b.row["info"])["log"] == "drv.mcap"
    assert [[i["text"] for i in b.row["instructions"]] for b in built.items] == [["Go to the kitchen."],
                                                                                ["Now the hall."]]
    assert [b.frames for b in build_episodes(poses, None, [], cfg, **kw).items] == [(), ()]  # no camera
    # the first two images of the first episode missing: its first steps are trimmed, noted, counted
    later = ImageTimes("/cam", images.t_ns[images.t_ns > d.anchors_ns[0][1]])
    cut = build_episodes(poses, later, [], cfg, **kw)
    assert cut.trimmed_steps > 0 and cut.notes and cut.notes[0].startswith("drv-000: ")
    assert cut.items[0].row["actions"] == TRUTH[0][cut.trimmed_steps:]
    # the same samples written to a log and planned: the same rows, the file's info aside
    log = tmp_path / "drv.mcap"
    write_log(log, "cdr_odom")
    src = McapSource(McapConfig((log,)))
    plan, planned = src.plan_log(log, "drv")
    strip = [{k: v for k, v in b.row.items() if k not in ("info", "instructions")} for b in built.items]
    assert [{k: v for k, v in e.row.items() if k not in ("info", "instructions")} for e in planned] == strip
    assert plan.episodes == 2 and plan.clock == "header" and src.log_plans()[0].episodes == 2
