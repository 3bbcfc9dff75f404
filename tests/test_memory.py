"""Bounded memory: the peak memory of every stage (ingest, chunk, build-ids, build-vln, and both
sample builders with ``--embed-images``) does not grow with the number of episodes, on the local
engine and on Ray.

What is measured is a stage's working memory: the growth of the resident set of the process the
work runs in, from just before the work (after returning free memory to the system: ``gc``,
``malloc_trim``, Arrow's pool) to its peak (``VmHWM``, reset to the current size first through
``/proc/self/clear_refs``). Local engine, 1 worker: the whole stage runs in this process. Ray: each
job is measured the same way in the Ray worker that runs it (the largest job counts), and the
driver's part in this process.

Two cases, each at a small input and at a 4x larger one:

- ``more shards``: a fixed shard size (10 episodes), so 4x the episodes is 4x the shards, not
  bigger ones (every stage);
- ``bigger shard``: one shard of 4x the episodes, where reading frames by row group (and writing by
  row group) is what keeps ingest and the embedded-image sample builders flat.

Episodes carry long instructions and 10 KB frames so that a stage holding a whole shard's or the
whole dataset's rows or frames grows several times over the bound (``NOTES``: verified by making
build-vln read the whole frames shard, and chunk every shard).
"""

from __future__ import annotations

import ctypes
import gc
import json
import os
import re
import sys
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pytest

from navida_data.engine import Engine, LocalEngine
from navida_data.pipeline import load_pipeline
from navida_data.stages.chunk import run_chunk
from navida_data.stages.ids import run_build_ids
from navida_data.stages.ingest import run_ingest
from navida_data.stages.vln import run_build_vln

BOUND = 1.25
SLACK = 16 * 2**20  # the noise floor: allocator arenas, Arrow's pool, caches that creep with jobs run
SMALL, FACTOR = 20, 4
ACTIONS = [1, 1, 2, 1, 3, 1, 1, 1, 2, 2, 1, 3, 1, 1, 2, 1, 1, 3, 3, 1] * 3 + [0]
MiB = 2**20


def _status(key: str) -> int:
    return int(re.search(rf"^{key}:\s+(\d+) kB", Path("/proc/self/status").read_text(), re.M).group(1)) * 1024  # type: ignore[union-attr]


def _measured(fn: Callable[[], Any]) -> tuple[Any, int]:
    """``fn()`` and its working memory in this process: the peak of anonymous resident memory over
    what it was when ``fn`` started, after free memory was returned to the system (so that memory a
    previous step left free does not hide this one's)."""
    gc.collect()
    pa.default_memory_pool().release_unused()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # pragma: no cover - not glibc
        pass
    base = _status("RssAnon")
    Path("/proc/self/clear_refs").write_text("5")  # VmHWM := VmRSS
    res = fn()
    # VmHWM counts file pages too (libraries' code, faulted in as new code runs; they only grow):
    # taken off at their final size
    return res, _status("VmHWM") - _status("RssFile") - _status("RssShmem") - base


@dataclass(frozen=True)
class _Measured:
    """A job function that also returns its working memory, measured where it runs (a Ray worker)."""

    fn: Callable[[Any], Any]

    def __call__(self, job: Any) -> tuple[Any, int]:
        return _measured(lambda: self.fn(job))


class MeasuredEngine:
    """An engine whose jobs report their working memory; ``peak`` is the largest since reset."""

    def __init__(self, inner: Engine) -> None:
        self.inner, self.name, self.peak = inner, inner.name, 0

    def map(self, fn: Callable[[Any], Any], jobs: Iterable[Any]) -> Iterator[Any]:
        for res, grew in self.inner.map(_Measured(fn), jobs):
            self.peak = max(self.peak, grew)
            yield res


def _frames(n: int) -> list[bytes]:
    rng = np.random.default_rng(0)
    out = []
    for k in range(n):
        img = rng.integers(0, 255, (84, 112, 3), dtype=np.uint8)
        cv2.putText(img, str(k), (2, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
        assert ok
        out.append(buf.tobytes())
    return out


def _input(root: Path, episodes: int, shard_episodes: int, frames: list[bytes], phrases: int = 1) -> Path:
    """A NaVIDA-layout input: ``episodes`` episodes whose frame files are hard links to one set, with
    instructions of ``phrases`` phrases (about 70 characters each)."""
    tpl = root / "tpl"
    if not tpl.exists():
        tpl.mkdir(parents=True)
        for k, b in enumerate(frames):
            (tpl / f"frame_{k}.jpg").write_bytes(b)
    d = root / f"in-{episodes}"
    lines = []
    for i in range(episodes):
        v = d / "images" / f"v{i}"
        v.mkdir(parents=True)
        for k in range(len(ACTIONS) + 1):
            os.link(tpl / f"frame_{k}.jpg", v / f"frame_{k}.jpg")
        text = " ".join(f"walk past the sofa number {i}, turn at lamp {j} and stop by the door" for j in range(phrases))
        lines.append(json.dumps({"episode_id": f"e{i}", "video_id": f"v{i}", "instruction": text, "actions": ACTIONS}))
    (d / "annotations.jsonl").write_text("\n".join(lines) + "\n")
    p = d / "p.toml"
    p.write_text('[ingest]\nsource = "navida"\nannotations = "annotations.jsonl"\nimages = "images"\n'
                 f'[ingest.shards]\nmax_episodes = {shard_episodes}\nrow_group_bytes = {2**20}\n'
                 '[chunk]\nseed = 1\n[ids]\n[vln]\n')
    return p


def _stages(p: Path, out: Path, engine: Engine) -> dict[str, int]:
    """Run every stage; the working memory of each (bytes): here, and in the engine's workers."""
    pl = load_pipeline(p)
    assert pl.ids is not None and pl.vln is not None
    eng = MeasuredEngine(engine) if engine.name == "ray" else engine
    steps: list[tuple[str, Callable[[], Any]]] = [
        ("ingest", lambda: run_ingest(pl.source, out, pl.ingest, engine=eng)),
        ("chunk", lambda: run_chunk(out, pl.chunk, eng)),
        ("build-ids", lambda: run_build_ids(out, pl.ids, eng)),
        ("build-vln", lambda: run_build_vln(out, pl.vln, eng)),
        ("build-ids --embed-images", lambda: run_build_ids(out, replace(pl.ids, embed_images=True), eng)),
        ("build-vln --embed-images", lambda: run_build_vln(out, replace(pl.vln, embed_images=True), eng)),
    ]
    grew = {}
    for name, step in steps:
        if isinstance(eng, MeasuredEngine):  # Ray: the jobs, each in its worker
            eng.peak = 0
            step()
            grew[name] = eng.peak
        else:  # local, 1 worker: the whole stage in one process
            grew[name] = _measured(step)[1]
    return grew


# case: (episodes per shard (None: one shard), instruction phrases, stages checked). A shard's rows are
# held while it is built, by design (a shard is capped at --shard-episodes); its frames are not.
CASES = {"more shards": (10, 60, ("ingest", "chunk", "build-ids", "build-vln", "build-ids --embed-images",
                                  "build-vln --embed-images")),
         "bigger shard": (None, 1, ("ingest", "build-ids --embed-images", "build-vln --embed-images"))}


def _check(tmp: Path, engine: Engine) -> None:
    frames = _frames(len(ACTIONS) + 1)
    # imports, lazy set-up, allocator pools grown to the working size (in every Ray worker: 2 shards)
    _stages(_input(tmp / "warm-up", SMALL, SMALL // 2, frames, 60), tmp / "warm-up" / "out", engine)
    report = []
    bad = []
    for case, (shard, phrases, stages) in CASES.items():
        grew = {}
        for n in (SMALL, SMALL * FACTOR):
            p = _input(tmp / case.replace(" ", "-"), n, shard or n, frames, phrases)
            grew[n] = _stages(p, tmp / case.replace(" ", "-") / f"out-{n}", engine)
        for s in stages:
            lo, hi = grew[SMALL][s], grew[SMALL * FACTOR][s]
            ratio = hi / max(lo, 1)
            report.append(f"{case:12} {s:26} {lo / MiB:6.1f} -> {hi / MiB:6.1f} MiB  x{ratio:.2f}")
            if hi > BOUND * lo + SLACK:
                bad.append(report[-1])
    print(f"\nworking memory, {SMALL} -> {SMALL * FACTOR} episodes ({engine.name}):\n" + "\n".join(report))
    assert not bad, (f"working memory grew more than {BOUND}x (+ {SLACK // MiB} MiB) with {FACTOR}x the "
                     "episodes:\n" + "\n".join(bad))


pytestmark = [pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc (Linux)"), pytest.mark.slow]


def test_working_memory_of_every_stage_does_not_grow_with_episodes_local(tmp_path):
    _check(tmp_path, LocalEngine(1))


@pytest.mark.ray
def test_working_memory_of_every_stage_does_not_grow_with_episodes_ray(tmp_path):
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'navida-data[ray]')")
    from ray import cloudpickle

    from navida_data.engine import RayEngine

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the measuring wrapper runs in the workers
    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        _check(tmp_path, RayEngine(2))
    finally:
        if started:
            ray.shutdown()
