"""Loader benchmark: samples/s per core delivered decoded and resized to 308x252 (W x H).

Over one synthetic dataset shaped like R2R (three instructions per path), in the same run, one
thread each, CPU time (best of 5 rounds, the ways interleaved per round):

* ``loader``: :class:`navida_data.train.loader.NavidaDataset` over its VLN samples (episode-aligned
  shards, every frame read and decoded once per worker pass, OpenCV), delivering each sample's
  images as uint8 tensors; ``loader_batched`` also collates them into batches of 8;
* ``mix``: the same loader over VLN and IDS mixed (its default interleave), one epoch, no shuffle
  buffer (as ``loader``); ``mix_shuffled`` the same with the default shuffle buffer (1,024
  samples: the frames of a sample held back stay decoded until it is delivered);
* ``navida``: NaVIDA's own layout, the way its training script reads it: the records of
  ``export navida-jsonl`` (a JSONL of image paths), the history subsampled from the paths as its
  ``convert_example`` does, then every image of every sample opened from its JPEG file with PIL,
  converted to RGB and resized to 308x252 as its collate does;
* ``limit``: decoding every distinct frame the delivered samples reference once, from memory, to RGB
  as the loader must deliver it (no resize, no sample assembly): what a perfect reader cannot beat;
  ``limit_resized`` adds the resize (the loader's own minimum work), for the VLN samples and for the
  mix's samples.

Ratios: ``loader / navida`` (the goal: at least 5x), ``loader / limit_resized`` and
``mix / mix_limit_resized`` (the goal: at least 0.8 each) and ``loader / limit``.
Run by ``make bench`` through ``benchmarks/run.py`` (``--only loader``); ``python benchmarks/bench_loader.py`` alone.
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
    from navida_data.stages.ids import IDSConfig, run_build_ids
    from navida_data.stages.ingest import IngestConfig, run_ingest
    from navida_data.stages.vln import VLNConfig, run_build_vln

    root = tmp / "loader-bench"
    run_ingest(SyntheticSource(SyntheticConfig(episodes=episodes, seed=0, instructions_per_episode=3)), root,
               IngestConfig(max_episodes=max(episodes // 4, 1)), engine=2)
    run_chunk(root, HPACConfig(), 2)
    run_build_vln(root, VLNConfig(), 2)
    run_build_ids(root, IDSConfig(), 2)
    return root


def _uniform_sample_with_ends(data: list[Any], n: int) -> list[Any]:
    if len(data) <= n:
        return data
    return [data[round(i * (len(data) - 1) / (n - 1))] for i in range(n)]


def _distinct_frames(root: Path, sample_ids: set[str]) -> list[bytes]:
    """The encoded bytes of every distinct frame the given samples reference, each once."""
    from navida_data.reader import Reader

    distinct: dict[tuple[str, int], bytes] = {}
    r = Reader(root)
    for c in ("vln", "ids"):
        for s in r.iter_samples(c):
            if s["sample_id"] in sample_ids:
                for fr, b in zip(s["frames"], s["images"]):
                    distinct.setdefault((fr["episode_id"], fr["step"]), b)
    return list(distinct.values())


def bench_loader(tmp: Path, episodes: int = 24, max_samples: int = 1500, repeat: int = 5) -> dict[str, float]:
    """Samples/s of the readers over the same samples (VLN: the first ``max_samples``; the mix:
    one epoch of VLN and IDS), one thread each; every timing is the best of ``repeat`` rounds."""
    import torch
    from PIL import Image

    from navida_data.export import ExportConfig, export_navida_jsonl
    from navida_data.train.loader import LoaderConfig, NavidaDataset, collate

    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    root = _build(tmp, episodes)
    export_navida_jsonl(root, tmp / "navida-export", ExportConfig(configs=("vln",)))
    vln_cfg = LoaderConfig(configs=("vln",), shuffle_buffer=0, split=None)
    mix_cfg, shuffled_cfg = LoaderConfig(split=None, shuffle_buffer=0), LoaderConfig(split=None)
    vln = [(s["sample_id"], len(s["images"])) for s in islice(NavidaDataset(root, vln_cfg), max_samples)]
    vln_ids, mix_ids = [i for i, _ in vln], [s["sample_id"] for s in NavidaDataset(root, mix_cfg)]
    n, n_mix = len(vln_ids), len(mix_ids)
    with open(tmp / "navida-export" / "navida_train_data.jsonl", encoding="utf-8") as f:
        recs = [json.loads(line) for _, line in zip(range(n), f)]
    blobs, mix_blobs = _distinct_frames(root, set(vln_ids)), _distinct_frames(root, set(mix_ids))

    def ours() -> None:  # the loader's samples (each a list of uint8 tensors), no shuffle
        for s in islice(NavidaDataset(root, vln_cfg), n):
            assert s["images"][0].shape == (3, SIZE[1], SIZE[0])

    def batched() -> None:  # the same, collated into batches of 8 (one copy into the batch tensor)
        batch = []
        for s in islice(NavidaDataset(root, vln_cfg), n):
            batch.append(s)
            if len(batch) == BATCH:
                collate(batch)
                batch = []
        if batch:
            collate(batch)

    def mix() -> None:  # one epoch of VLN and IDS mixed
        assert sum(1 for _ in NavidaDataset(root, mix_cfg)) == n_mix

    def mix_shuffled() -> None:  # the same, shuffled within the default buffer
        assert sum(1 for _ in NavidaDataset(root, shuffled_cfg)) == n_mix

    def navida() -> None:  # NaVIDA's layout: a JSONL of paths, PIL per image per sample
        for rec in recs:
            paths = rec["conversations"][0]["image"]
            hist = _uniform_sample_with_ends(paths[:-1], 8) if len(paths) > 1 else [paths[-1]]
            imgs = [Image.open(p).convert("RGB").resize(SIZE) for p in [*hist, paths[-1]]]
            assert imgs[0].size == SIZE

    rgb = getattr(cv2, "IMREAD_COLOR_RGB", cv2.IMREAD_COLOR)  # the loader's output: RGB, decoded as the loader does

    def decode_all(bs: list[bytes], resize: bool) -> None:
        for b in bs:
            img = cv2.imdecode(np.frombuffer(b, np.uint8), rgb)
            if resize:
                cv2.resize(img, SIZE, interpolation=cv2.INTER_LINEAR)

    runs = {"loader": ours, "loader_batched": batched, "mix": mix, "mix_shuffled": mix_shuffled, "navida": navida,
            "limit": lambda: decode_all(blobs, False), "limit_resized": lambda: decode_all(blobs, True),
            "mix_limit_resized": lambda: decode_all(mix_blobs, True)}
    best = dict.fromkeys(runs, float("inf"))
    for _ in range(repeat):
        for name, fn in runs.items():
            t = time.process_time()  # CPU time: one thread each, and on a shared machine the per-core rate
            fn()
            best[name] = min(best[name], time.process_time() - t)
    rate = {k: (n_mix if k.startswith("mix") else n) / v for k, v in best.items()}
    return {"vln_samples": n, "mix_samples": n_mix, "images_per_sample": sum(k for _, k in vln) / n,
            "distinct_frames": len(blobs), "mix_distinct_frames": len(mix_blobs),
            **{f"{k}_samples_per_s": v for k, v in rate.items()},
            "loader_vs_navida": rate["loader"] / rate["navida"],
            "loader_vs_decode_limit": rate["loader"] / rate["limit"],
            "loader_vs_decode_resize_limit": rate["loader"] / rate["limit_resized"],
            "mix_vs_decode_resize_limit": rate["mix"] / rate["mix_limit_resized"],
            "mix_shuffled_vs_decode_resize_limit": rate["mix_shuffled"] / rate["mix_limit_resized"]}


RESULTS = Path(__file__).with_name("results.md")


def append_results(res: dict[str, float], path: Path = RESULTS) -> None:
    """Append the ratios as a row of ``benchmarks/results.md`` (a table, header written once)."""
    import datetime
    import platform

    head = ("| date (UTC) | machine | load | VLN samples | images/sample | distinct frames | loader samples/s "
            "| batched (8) | NaVIDA layout | decode limit | decode+resize limit | loader / NaVIDA | loader / limit "
            "| loader / decode+resize | mix samples | mix distinct frames | mix samples/s | mix decode+resize limit "
            "| mix / decode+resize | mix shuffled (1,024) / decode+resize |\n" + "|---" * 20 + "|\n")
    new = not path.exists() or "| mix shuffled (1,024) / decode+resize |" not in path.read_text()
    load = f"{os.getloadavg()[0]:.1f}" if hasattr(os, "getloadavg") else "-"
    row = (f"| {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} | {platform.machine()}, {os.cpu_count()} cores "
           f"| {load} | {res['vln_samples']} | {res['images_per_sample']:.2f} | {res['distinct_frames']} "
           f"| {res['loader_samples_per_s']:.1f} | {res['loader_batched_samples_per_s']:.1f} "
           f"| {res['navida_samples_per_s']:.1f} | {res['limit_samples_per_s']:.1f} "
           f"| {res['limit_resized_samples_per_s']:.1f} | {res['loader_vs_navida']:.2f}x "
           f"| {res['loader_vs_decode_limit']:.2f}x | {res['loader_vs_decode_resize_limit']:.2f}x "
           f"| {res['mix_samples']} | {res['mix_distinct_frames']} | {res['mix_samples_per_s']:.1f} "
           f"| {res['mix_limit_resized_samples_per_s']:.1f} | {res['mix_vs_decode_resize_limit']:.2f}x "
           f"| {res['mix_shuffled_vs_decode_resize_limit']:.2f}x |\n")
    with open(path, "a", encoding="utf-8") as f:
        if new:
            f.write("\n## Loader: samples/s per core, decoded and resized to 308x252, VLN alone and VLN + IDS mixed "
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
