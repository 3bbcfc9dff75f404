"""Loader benchmark: VLN samples/s per core delivered decoded and resized to 308x252 (W x H).

Three ways over the same VLN samples of one synthetic dataset shaped like R2R (three instructions
per path), in the same run, one thread each (best of 3 rounds):

* ``loader``: :class:`navida_data.train.loader.NavidaDataset` (episode-aligned shards, every
  frame read and decoded once per shard pass, OpenCV), delivering each sample's images as uint8
  tensors; ``loader_batched`` also collates them into batches of 8;
* ``navida``: NaVIDA's own layout, the way its training script reads it: the records of
  ``export navida-jsonl`` (a JSONL of image paths), the history subsampled from the paths as its
  ``convert_example`` does, then every image of every sample opened from its JPEG file with PIL,
  converted to RGB and resized to 308x252 as its collate does;
* ``limit``: decoding every distinct frame the samples reference once, from memory (no resize,
  no sample assembly): what a perfect reader cannot beat; ``limit_resized`` adds the resize.

Ratios: ``loader / navida`` (the goal: at least 5x), ``loader / limit`` (the goal: at least 0.8)
and ``loader / limit_resized`` (how much the sample assembly costs beyond the image work).
Run by ``make bench`` through ``benchmarks/run.py``; ``python benchmarks/bench_loader.py`` alone.
"""

from __future__ import annotations

import json
import os
import time
from itertools import islice
from pathlib import Path
from typing import Any

import cv2
import numpy as np

os.environ.setdefault("NAVIDA_NO_PROGRESS", "1")

SIZE = (308, 252)
BATCH = 8


def _build(tmp: Path, episodes: int) -> Path:
    from navida_data.core.hpac import HPACConfig
    from navida_data.sources.synthetic import SyntheticConfig, SyntheticSource
    from navida_data.stages.chunk import run_chunk
    from navida_data.stages.ingest import IngestConfig, run_ingest
    from navida_data.stages.vln import VLNConfig, run_build_vln

    root = tmp / "loader-bench"
    run_ingest(SyntheticSource(SyntheticConfig(episodes=episodes, seed=0, instructions_per_episode=3)), root,
               IngestConfig(max_episodes=max(episodes // 4, 1)), engine=2)
    run_chunk(root, HPACConfig(), 2)
    run_build_vln(root, VLNConfig(), 2)
    return root


def _uniform_sample_with_ends(data: list[Any], n: int) -> list[Any]:
    if len(data) <= n:
        return data
    return [data[round(i * (len(data) - 1) / (n - 1))] for i in range(n)]


def bench_loader(tmp: Path, episodes: int = 24, max_samples: int = 1500, repeat: int = 3) -> dict[str, float]:
    """Samples/s of the three readers over the same VLN samples (the first ``max_samples``), one
    thread each; every timing is the best of ``repeat`` rounds (the three interleaved per round)."""
    import torch
    from PIL import Image

    from navida_data.export import ExportConfig, export_navida_jsonl
    from navida_data.reader import Reader
    from navida_data.train.loader import LoaderConfig, NavidaDataset, collate

    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    root = _build(tmp, episodes)
    export_navida_jsonl(root, tmp / "navida-export", ExportConfig(configs=("vln",)))
    n = min(max_samples, Reader(root).num_samples("vln"))
    with open(tmp / "navida-export" / "navida_train_data.jsonl", encoding="utf-8") as f:
        recs = [json.loads(line) for _, line in zip(range(n), f)]
    distinct: dict[tuple[str, int], bytes] = {}
    refs = 0
    for s in islice(Reader(root).iter_samples("vln"), n):
        for fr, b in zip(s["frames"], s["images"]):
            distinct.setdefault((fr["episode_id"], fr["step"]), b)
        refs += len(s["frames"])
    blobs = list(distinct.values())

    def ours() -> None:  # the loader's samples (each a list of uint8 tensors), no shuffle
        for s in islice(NavidaDataset(root, LoaderConfig(configs=("vln",), shuffle_buffer=0)), n):
            assert s["images"][0].shape == (3, SIZE[1], SIZE[0])

    def batched() -> None:  # the same, collated into batches of 8 (one copy into the batch tensor)
        batch = []
        for s in islice(NavidaDataset(root, LoaderConfig(configs=("vln",), shuffle_buffer=0)), n):
            batch.append(s)
            if len(batch) == BATCH:
                collate(batch)
                batch = []
        if batch:
            collate(batch)

    def navida() -> None:  # NaVIDA's layout: a JSONL of paths, PIL per image per sample
        for rec in recs:
            paths = rec["conversations"][0]["image"]
            hist = _uniform_sample_with_ends(paths[:-1], 8) if len(paths) > 1 else [paths[-1]]
            imgs = [Image.open(p).convert("RGB").resize(SIZE) for p in [*hist, paths[-1]]]
            assert imgs[0].size == SIZE

    def limit() -> None:  # every distinct frame the same samples reference, decoded once from memory
        for b in blobs:
            cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_COLOR)

    def limit_resized() -> None:  # the same, and resized: the loader's image work without the rest
        for b in blobs:
            cv2.resize(cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_COLOR), SIZE,
                       interpolation=cv2.INTER_LINEAR)

    runs = {"loader": ours, "loader_batched": batched, "navida": navida, "limit": limit,
            "limit_resized": limit_resized}
    best = dict.fromkeys(runs, float("inf"))
    for _ in range(repeat):
        for name, fn in runs.items():
            t = time.perf_counter()
            fn()
            best[name] = min(best[name], time.perf_counter() - t)
    rate = {k: n / v for k, v in best.items()}
    return {"vln_samples": n, "images_per_sample": refs / n, "distinct_frames": len(blobs),
            **{f"{k}_samples_per_s": v for k, v in rate.items()},
            "loader_vs_navida": rate["loader"] / rate["navida"],
            "loader_vs_decode_limit": rate["loader"] / rate["limit"],
            "loader_vs_decode_resize_limit": rate["loader"] / rate["limit_resized"]}


RESULTS = Path(__file__).with_name("results.md")


def append_results(res: dict[str, float], path: Path = RESULTS) -> None:
    """Append the ratios as a row of ``benchmarks/results.md`` (a table, header written once)."""
    import datetime
    import platform

    head = ("| date (UTC) | machine | VLN samples | images/sample | distinct frames | loader samples/s "
            "| batched (8) | NaVIDA layout | decode limit | decode+resize limit | loader / NaVIDA | loader / limit "
            "| loader / decode+resize |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    new = not path.exists() or "loader / NaVIDA" not in path.read_text()
    row = (f"| {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} | {platform.machine()}, {os.cpu_count()} cores "
           f"| {res['vln_samples']} | {res['images_per_sample']:.2f} | {res['distinct_frames']} "
           f"| {res['loader_samples_per_s']:.1f} | {res['loader_batched_samples_per_s']:.1f} "
           f"| {res['navida_samples_per_s']:.1f} | {res['limit_samples_per_s']:.1f} "
           f"| {res['limit_resized_samples_per_s']:.1f} | {res['loader_vs_navida']:.2f}x "
           f"| {res['loader_vs_decode_limit']:.2f}x | {res['loader_vs_decode_resize_limit']:.2f}x |\n")
    with open(path, "a", encoding="utf-8") as f:
        if new:
            f.write("\n## Loader: VLN samples/s per core, decoded and resized to 308x252 "
                    "(`benchmarks/bench_loader.py`, run by `make bench`)\n\n" + head)
        f.write(row)


if __name__ == "__main__":
    import shutil
    import tempfile

    d = Path(tempfile.mkdtemp(prefix="navida-bench-loader-"))
    try:
        r = bench_loader(d)
    finally:
        shutil.rmtree(d, ignore_errors=True)
    append_results(r)
    print(json.dumps(r, indent=2))
