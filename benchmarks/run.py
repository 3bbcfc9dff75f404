"""Benchmarks (``make bench``): render rate, ingest throughput, HPAC throughput, a full build.

Not part of the test suite; the numbers depend on the machine. Run from the project root.
Set ``NAVIDA_SHARED`` when ``../shared`` is elsewhere; ``--quick`` skips the full build.
"""

from __future__ import annotations

import argparse
import gzip
import json
import math
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

os.environ.setdefault("NAVIDA_NO_PROGRESS", "1")

from bench_loader import append_results, bench_loader  # noqa: E402  (beside this file)
from bench_mcap import bench_accuracy, bench_mcap  # noqa: E402  (beside this file)

from navida_data.actions import Pose  # noqa: E402
from navida_data.hpac import HPACConfig, chunk_episode  # noqa: E402
from navida_data.ingest import IngestConfig, run_ingest  # noqa: E402
from navida_data.sources.synthetic import SyntheticConfig, SyntheticSource  # noqa: E402
from navida_data.sources.vlnce import VLNCEConfig, VLNCESource  # noqa: E402
from navida_data.world.floorplan import generate_floorplan  # noqa: E402
from navida_data.world.planner import walkable  # noqa: E402
from navida_data.world.render import Renderer  # noqa: E402

SHARED = Path(os.environ.get("NAVIDA_SHARED", Path(__file__).resolve().parents[2] / "shared"))


def bench_render(n: int = 400) -> dict[str, float]:
    plan = generate_floorplan(np.random.default_rng(0))
    r = Renderer(plan)
    cells = np.argwhere(walkable(plan))
    rng = np.random.default_rng(1)
    poses = [Pose((c + 0.5) * 0.25, 0, (rr + 0.5) * 0.25, math.radians(15 * int(rng.integers(24))))
             for rr, c in cells[rng.integers(len(cells), size=n)]]
    t = time.perf_counter()
    size = sum(len(r.render_jpeg(p)) for p in poses)
    dt = time.perf_counter() - t
    return {"frames": n, "seconds": dt, "frames_per_s_one_core": n / dt, "mean_jpeg_bytes": size / n}


def bench_synthetic(tmp: Path, episodes: int, workers: int) -> dict[str, float]:
    out = tmp / f"synth-{workers}"
    t = time.perf_counter()
    res = run_ingest(SyntheticSource(SyntheticConfig(episodes=episodes, seed=0)), out, IngestConfig(workers=workers))
    dt = time.perf_counter() - t
    return {"episodes": episodes, "workers": workers, "seconds": dt, "frames": res.frames,
            "frames_per_s": res.frames / dt}


def bench_vlnce(tmp: Path) -> dict[str, float] | None:
    d = SHARED / "data" / "r2r-ce" / "val_seen"
    if not d.exists():
        return None
    t = time.perf_counter()
    res = run_ingest(VLNCESource(VLNCEConfig(d / "val_seen.json.gz", d / "val_seen_gt.json.gz")), tmp / "vs",
                     IngestConfig(workers=2))
    return {"input_episodes": res.input_episodes, "seconds": time.perf_counter() - t}


def bench_hpac(repeat: int = 20) -> dict[str, float] | None:
    p = SHARED / "data" / "r2r-ce" / "val_seen" / "val_seen_gt.json.gz"
    if not p.exists():
        return None
    with gzip.open(p) as f:
        gt = json.load(f)
    n = 0
    t = time.perf_counter()
    for r in range(repeat):
        for eid, g in gt.items():
            chunk_episode(g["actions"], f"{eid}-{r}", "ids", HPACConfig())
            n += len(g["actions"])
    dt = time.perf_counter() - t
    return {"actions": n, "seconds": dt, "actions_per_s": n / dt}


def bench_build(tmp: Path) -> dict[str, float]:
    import subprocess
    import sys

    out = tmp / "build"
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "navida_data", "build", "pipelines/synthetic.toml", "--out", str(out)],
                   check=True, capture_output=True)
    dt = time.perf_counter() - t
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    return {"seconds": dt, "bytes": size}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="skip the full default build")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="navida-bench-"))
    results: dict[str, object] = {}
    try:
        results["render"] = bench_render()
        results["synthetic_ingest_1_worker"] = bench_synthetic(tmp, 40, 1)
        results["synthetic_ingest_2_workers"] = bench_synthetic(tmp, 40, 2)
        results["vlnce_val_seen_ingest"] = bench_vlnce(tmp)
        results["hpac"] = bench_hpac()
        results["loader"] = bench_loader(tmp)
        append_results(results["loader"])
        results["mcap_ingest_vs_reader"] = bench_mcap(tmp, 20 if args.quick else 200)
        results["mcap_recovered_actions"] = bench_accuracy(50 if args.quick else 200)
        if not args.quick:
            results["default_build"] = bench_build(tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    t = Table(title=f"navida-data benchmarks ({os.cpu_count()} cores)", title_justify="left")
    t.add_column("benchmark")
    t.add_column("result")
    for k, v in results.items():
        t.add_row(k, "skipped (no shared data)" if v is None else ", ".join(
            f"{a}={b:.4g}" if isinstance(b, float) else f"{a}={b}" for a, b in v.items()))  # type: ignore[union-attr]
    Console().print(t)
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
