"""Benchmark: ``ingest mcap`` on a generated camera log against reading it with the mcap reader alone.

The log: a robot driven by random atomic actions (0.5 s each) with a 640x480 JPEG camera at
30 Hz (``sensor_msgs/msg/CompressedImage``, CDR) and odometry at 50 Hz, zstd chunks, about
``--mb`` MB. The peer, measured in the same run on the same file: ``mcap.reader.make_reader``
iterating every message (no decoding), and the same with ``mcap-ros2-support`` decoding.
Also the discretisation's recovered-action accuracy on random action sequences with pose noise.

    .venv/bin/python benchmarks/bench_mcap.py --mb 200
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

os.environ.setdefault("NAVIDA_NO_PROGRESS", "1")

from mcap.writer import CompressionType, Writer  # noqa: E402
from mcap_ros2._dynamic import serialize_dynamic  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from navida_data.core.actions import Pose, Units, rollout  # noqa: E402
from navida_data.core.discretise import Track, discretise  # noqa: E402
from navida_data.sources.mcap.source import McapConfig, McapSource  # noqa: E402
from navida_data.stages.ingest import IngestConfig, run_ingest  # noqa: E402


def write_camera_log(path: Path, mb: float, seed: int = 0) -> dict[str, float]:
    store = get_typestore(Stores.ROS2_HUMBLE)
    rng = np.random.default_rng(seed)
    # a pool of distinct camera frames (noise + gradients), about 50-70 KB each
    pool = []
    for i in range(60):
        img = (rng.random((480, 640, 3)) * 60).astype(np.uint8)
        img[:, :, i % 3] += np.linspace(0, 180, 640, dtype=np.uint8)[None, :]
        pool.append(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])[1].tobytes())
    per_frame = sum(map(len, pool)) / len(pool)
    n_frames = int(mb * 1e6 / per_frame)
    seconds = n_frames / 30
    n_actions = int(seconds / 0.5)
    acts = [int(a) for a in rng.choice([1, 1, 1, 1, 2, 3], size=n_actions - 1)] + [0]
    poses = rollout(Pose(0, 0, 0, 0), acts, Units())
    f = open(path, "wb")
    w = Writer(f, compression=CompressionType.ZSTD)
    w.start("ros2", "navida-data bench")
    chans = {}
    for topic, name in (("/camera/image/compressed", "sensor_msgs/msg/CompressedImage"),
                        ("/odom", "nav_msgs/msg/Odometry")):
        text = store.generate_msgdef(name, ros_version=2)[0]
        sid = w.register_schema(name, "ros2msg", text.encode())
        chans[topic] = (w.register_channel(topic, "cdr", sid), serialize_dynamic(name, text)[name])
    t0 = 1_700_000_000_000_000_000
    events = [(t0 + int(k * 1e9 / 30), 0, k) for k in range(n_frames)]
    events += [(t0 + int(k * 1e9 / 50), 1, k) for k in range(int(seconds * 50))]
    events.sort()
    zero3 = {"x": 0.0, "y": 0.0, "z": 0.0}
    for t, kind, k in events:
        stamp = {"sec": t // 10**9, "nanosec": t % 10**9}
        if kind == 0:
            cid, enc = chans["/camera/image/compressed"]
            data = enc({"header": {"stamp": stamp, "frame_id": "camera"}, "format": "jpeg",
                        "data": pool[k % len(pool)]})
        else:
            s = (t - t0) / 1e9 / 0.5
            i = min(int(s), len(poses) - 2)
            u = min(s - i, 1.0)
            a, b = poses[i], poses[i + 1]
            hx, hz = a.x + u * (b.x - a.x), a.z + u * (b.z - a.z)
            yaw = a.yaw + u * math.remainder(b.yaw - a.yaw, 2 * math.pi)
            cid, enc = chans["/odom"]
            data = enc({"header": {"stamp": stamp, "frame_id": "odom"}, "child_frame_id": "base_link",
                        "pose": {"pose": {"position": {"x": -hz, "y": -hx, "z": 0.0},
                                          "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2),
                                                          "w": math.cos(yaw / 2)}}, "covariance": [0.0] * 36},
                        "twist": {"twist": {"linear": zero3, "angular": zero3}, "covariance": [0.0] * 36}})
        w.add_message(cid, log_time=t, data=data, publish_time=t)
    w.finish()
    f.close()
    return {"frames": n_frames, "actions": n_actions}


def _noisy_track(actions: list[int], rng: np.random.Generator, noise_m: float, noise_deg: float,
                 per: int = 10) -> Track:
    """The simulated robot's 20 Hz pose track for ``actions``, with white noise on every sample."""
    poses = rollout(Pose(0, 0, 0, float(rng.uniform(-3, 3))), actions[:-1], Units())
    xs, zs, ys = [], [], []
    for a, b in zip(poses, poses[1:]):
        for u in np.arange(per) / per:
            xs.append(a.x + u * (b.x - a.x))
            zs.append(a.z + u * (b.z - a.z))
            ys.append(a.yaw + u * math.remainder(b.yaw - a.yaw, 2 * math.pi))
    xs += [poses[-1].x] * (per + 1)
    zs += [poses[-1].z] * (per + 1)
    ys += [poses[-1].yaw] * (per + 1)
    n = len(xs)
    return Track.of(np.arange(n) * 50_000_000, np.array(xs) + rng.normal(0, noise_m, n),
                    np.array(zs) + rng.normal(0, noise_m, n), np.array(ys) + rng.normal(0, math.radians(noise_deg), n))


def bench_accuracy(episodes: int = 200, seed: int = 0) -> dict[str, float]:
    """Recovered-action accuracy of the discretisation on random action sequences (10-60 actions, no
    left-right reversals), per pose noise level: exact episodes and matched actions (difflib)."""
    import difflib

    out: dict[str, float] = {}
    for noise_m, noise_deg in ((0.0, 0.0), (0.005, 0.5), (0.01, 1.0)):
        rng = np.random.default_rng(seed)
        exact = matched = total = 0
        for _ in range(episodes):
            truth: list[int] = []
            for a in rng.choice([1, 1, 1, 2, 3], size=int(rng.integers(10, 60))):
                if not (truth and {int(a), truth[-1]} == {2, 3}):
                    truth.append(int(a))
            truth.append(0)
            plans = discretise(_noisy_track(truth, rng, noise_m, noise_deg))
            got = plans[0].replay.actions if len(plans) == 1 else []
            exact += got == truth
            sm = difflib.SequenceMatcher(a=truth, b=got, autojunk=False)
            matched += sum(b.size for b in sm.get_matching_blocks())
            total += len(truth)
        key = f"noise_{noise_m * 100:g}cm_{noise_deg:g}deg"
        out[key + "_exact_episodes"] = exact / episodes
        out[key + "_actions_matched"] = matched / total
    return out


def bench_mcap(tmp: Path, mb: float = 200, workers: int = 1) -> dict[str, float]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    log = tmp / "camera.mcap"
    info = write_camera_log(log, mb)
    size_mb = log.stat().st_size / 1e6
    out: dict[str, float] = {"log_mb": size_mb, **info}
    # the peer: the mcap reader alone (twice; the second run, with a warm page cache, counts)
    for _ in range(2):
        t = time.perf_counter()
        with open(log, "rb") as f:
            n = sum(1 for _ in make_reader(f).iter_messages())
        reader_s = time.perf_counter() - t
    t = time.perf_counter()
    with open(log, "rb") as f:
        n_dec = sum(1 for _ in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages())
    decoded_s = time.perf_counter() - t
    assert n == n_dec
    import datasets  # noqa: F401  (the dataset card imports it once per process: not part of the ingest rate)

    t = time.perf_counter()
    res = run_ingest(McapSource(McapConfig((log,))), tmp / "ds", IngestConfig(), engine=workers)
    ingest_s = time.perf_counter() - t
    out.update({"messages": n, "reader_s": reader_s, "reader_mb_per_s": size_mb / reader_s,
                "reader_decoded_s": decoded_s, "reader_decoded_mb_per_s": size_mb / decoded_s,
                "ingest_s": ingest_s, "ingest_mb_per_s": size_mb / ingest_s, "ingest_frames": res.frames,
                "ingest_vs_reader": reader_s / ingest_s, "ingest_vs_decoding_reader": decoded_s / ingest_s})
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mb", type=float, default=200)
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="navida-bench-mcap-"))
    try:
        print(json.dumps({"ingest": bench_mcap(tmp, args.mb, args.workers), "accuracy": bench_accuracy()}, indent=2))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
