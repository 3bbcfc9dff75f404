"""Issue 19: the renderer per frame against the renderer before it (``benchmarks/old_render.py``), same run.

Both render the poses of the default build's first episodes (one scene per 10 episodes), one
OpenCV thread (as ingest's workers run), CPU time of this process; old and new alternate scene by
scene so that a change of load hits both.
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from benchmarks import old_render
from benchmarks.common import Context, Result
from navida_data.core.actions import Action, Pose
from navida_data.sources.synthetic import SyntheticConfig, SyntheticSource
from navida_data.world import render
from navida_data.world.scene import load_scene

GOAL_RATIO = 10.0
LIMIT_MS = 4.0


def _cpu_ms(fn, poses: list[Pose]) -> float:
    fn(poses[0])
    t = time.process_time()
    for p in poses:
        fn(p)
    return (time.process_time() - t) * 1e3


def bench_render(ctx: Context) -> list[Result]:
    cv2.setNumThreads(1)
    n_scenes = 2 if ctx.quick else 6
    src = SyntheticSource(SyntheticConfig(episodes=10 * n_scenes))
    ms = {"old": 0.0, "new": 0.0, "old jpeg": 0.0, "new jpeg": 0.0}
    frames = 0
    change: dict[int, float] = {}
    for scene in range(n_scenes):
        rows = [src.load(i).row for i in range(10 * scene, 10 * scene + (2 if ctx.quick else 4))]
        poses = [Pose(**p) for r in rows for p in r["poses"]]
        plan = load_scene(rows[0]["scene_id"])[0]
        new, old = render.Renderer(plan), old_render.Renderer(plan)
        ms["old"] += _cpu_ms(old.render, poses)
        ms["new"] += _cpu_ms(new.render, poses)
        ms["old jpeg"] += _cpu_ms(old.render_jpeg, poses)
        ms["new jpeg"] += _cpu_ms(new.render_jpeg, poses)
        frames += len(poses)
        for r in rows:
            imgs = [new.render(Pose(**p)).astype(np.int16) for p in r["poses"]]
            for k, a in enumerate(r["actions"]):
                if a != Action.STOP:
                    mad = float(np.abs(imgs[k + 1] - imgs[k]).mean())
                    change[a] = min(change.get(a, mad), mad)
    per = {k: v / frames for k, v in ms.items()}
    steps = ", ".join(f"{Action(a).name} {v:.2f}" for a, v in sorted(change.items()))
    note = (f"{frames} frames of {n_scenes} scenes, 320x240, CPU ms per frame, 1 OpenCV thread; smallest mean "
            f"absolute pixel change of a step: {steps}")
    ratio = per["old"] / per["new"]
    return [
        Result("render ms/frame vs old renderer", per["new"], "ms", "old renderer (same run)", per["old"], ratio,
               f">= {GOAL_RATIO:g}x", ratio >= GOAL_RATIO, note=note),
        Result("render ms/frame vs 4 ms limit", per["new"], "ms", "limit", LIMIT_MS, LIMIT_MS / per["new"],
               f"<= {LIMIT_MS:g} ms", per["new"] <= LIMIT_MS),
        Result("render + JPEG ms/frame vs old", per["new jpeg"], "ms", "old renderer + JPEG (same run)",
               per["old jpeg"], per["old jpeg"] / per["new jpeg"]),
    ]


BENCHMARKS = [bench_render]
