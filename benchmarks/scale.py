"""Issue 8's benchmarks: ingest against the copy limit, sample building against NaVIDA's release
loop, scaling 2 workers vs 1, Ray vs local, HPAC rate, peak RSS against input size, storage
against the unique frame bytes, and an extrapolation to the paper's scale.

The input is NaVIDA's release layout generated with the real R2R-CE action sequences of the
shared val_seen gt (cycled to the size asked) and one 320x240 JPEG per frame (about 4-8 KB, each
distinct). It is generated once into ``benchmarks/.cache/`` and reused by later runs.
"""

from __future__ import annotations

import copy
import gzip
import json
import os
import random
import re
import shutil
import subprocess
import sys
import time
from multiprocessing import Pool
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from benchmarks.common import ROOT, SHARED, Context, Result, run_cli

CACHE = ROOT / "benchmarks" / ".cache"
W, H = 320, 240


def _gt_actions() -> list[list[int]]:
    p = SHARED / "data" / "r2r-ce" / "val_seen" / "val_seen_gt.json.gz"
    with gzip.open(p) as f:
        gt = json.load(f)
    out = []
    for k in sorted(gt, key=lambda x: int(x) if x.isdigit() else x):
        a = [int(x) for x in gt[k]["actions"]]
        if a and a[-1] == 0 and len(a) >= 2:
            out.append(a)
    return out


def _episode_frames(args: tuple[Path, int, int]) -> int:
    import cv2

    d, seed, n = args
    d.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    base = np.zeros((H, W, 3), np.uint8)
    c0, c1 = rng.integers(0, 255, 3), rng.integers(0, 255, 3)
    for y in range(H):
        base[y] = (c0 * (1 - y / H) + c1 * y / H).astype(np.uint8)
    size = 0
    for k in range(n):
        img = base.copy()
        x = int(rng.integers(0, W - 60))
        cv2.rectangle(img, (x, 60), (x + 60, 180), tuple(int(v) for v in rng.integers(0, 255, 3)), -1)
        cv2.putText(img, f"{seed}:{k}", (8, H - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.9, (255, 255, 255), 2)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
        data = buf.tobytes()
        (d / f"frame_{k}.jpg").write_bytes(data)
        size += len(data)
    return size


def navida_input(ctx: Context, n: int) -> tuple[Path, Path]:
    """(annotations of the first ``n`` episodes, images dir) of the generated input."""
    total = 300 if ctx.quick else 2000
    root = CACHE / f"navida-r2r-{total}"
    images = root / "images"
    done = root / "done.json"
    if not done.exists():
        actions = _gt_actions()
        shutil.rmtree(root, ignore_errors=True)
        lines = []
        jobs = []
        for i in range(total):
            a = actions[i % len(actions)]
            lines.append({"episode_id": f"ep{i:05d}", "video_id": f"v{i:05d}",
                          "instruction": f"walk down the hall and stop at door {i}", "actions": a})
            jobs.append((images / f"v{i:05d}", i, len(a) + 1))
        with Pool(len(os.sched_getaffinity(0))) as pool:
            pool.map(_episode_frames, jobs, chunksize=16)
        (root / "all.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
        done.write_text(json.dumps({"episodes": total}))
    ann = root / f"ann-{n}.jsonl"
    if not ann.exists():
        with open(root / "all.jsonl") as f:
            ann.write_text("".join(next(f) for _ in range(n)))
    return ann, images


def _files_of(ann: Path, images: Path) -> list[Path]:
    out = []
    for line in ann.read_text().splitlines():
        rec = json.loads(line)
        d = images / rec["video_id"]
        out += [d / f"frame_{k}.jpg" for k in range(len(rec["actions"]) + 1)]
    return out


def copy_limit(files: list[Path], out: Path) -> tuple[float, int, float]:
    """Read the JPEG files and write their bytes into one Parquet file with pyarrow: (s, bytes, CPU s)."""
    t, cpu = time.perf_counter(), time.process_time()
    schema = pa.schema([("path", pa.string()), ("image", pa.binary())])
    total = 0
    with pq.ParquetWriter(out, schema, compression="none") as w:
        for i in range(0, len(files), 2048):
            batch = files[i:i + 2048]
            data = [p.read_bytes() for p in batch]
            total += sum(map(len, data))
            w.write_table(pa.table({"path": [str(p) for p in batch], "image": data}, schema=schema))
    return time.perf_counter() - t, total, time.process_time() - cpu


def _ingest(ctx: Context, n: int, workers: int, out: Path, engine: str = "local", *extra: object) -> Any:
    ann, images = navida_input(ctx, n)
    return run_cli("ingest", "navida", "--annotations", ann, "--images", images, "--out", out,
                   "--workers", workers, "--engine", engine, "--max-reject-fraction", 1.0, *extra)


def _manifest(d: Path) -> dict[str, Any]:
    return dict(json.loads((d / "manifest.json").read_text()))


def _size(d: Path, tables: tuple[str, ...]) -> int:
    return sum(p.stat().st_size for t in tables for p in (d / t).glob("*.parquet"))


INGEST_ROUNDS = 2
"""How many times benchmark 1 measures the copy limit and each ingest (interleaved; the best counts)."""


def bench_ingest(ctx: Context) -> list[Result]:
    """1 (ingest vs copy limit; also with the full decode check), 3 (ingest scaling), 7 (storage)."""
    n = 300 if ctx.quick else 2000
    ann, images = navida_input(ctx, n)
    files = _files_of(ann, images)
    nbytes = sum(p.stat().st_size for p in files)
    load = os.getloadavg()[0]
    # the copy and the two ingests, interleaved, INGEST_ROUNDS times; the best of each is compared (on a shared
    # machine another process's burst slows one measurement, not all of them)
    copies, ones, twos = [], [], []
    for _ in range(INGEST_ROUNDS):
        copies.append(copy_limit(files, ctx.tmp / "copy.parquet"))
        (ctx.tmp / "copy.parquet").unlink()
        for d in (ctx.tmp / f"ing1-{n}", ctx.tmp / f"ing2-{n}"):
            shutil.rmtree(d, ignore_errors=True)
        ones.append(_ingest(ctx, n, 1, ctx.tmp / f"ing1-{n}"))
        twos.append(_ingest(ctx, n, 2, ctx.tmp / f"ing2-{n}"))
    copy_s, _, copy_cpu = min(copies)
    one, two = min(ones, key=lambda x: x.seconds), min(twos, key=lambda x: x.seconds)
    full = _ingest(ctx, n, 2, ctx.tmp / f"ingf-{n}", "local", "--verify-images", "full")
    rounds = (f"{INGEST_ROUNDS} rounds, best of each: copy {', '.join(f'{c[0]:.1f}' for c in copies)} s; "
              f"1 worker {', '.join(f'{x.seconds:.1f}' for x in ones)} s; "
              f"2 workers {', '.join(f'{x.seconds:.1f}' for x in twos)} s")
    frames = _manifest(ctx.tmp / f"ing2-{n}")["stages"]["ingest"]["counts"]["frames"]
    assert frames == len(files), (frames, len(files))
    same = all(a.read_bytes() == b.read_bytes() for t in ("frames", "trajectories")
               for a, b in zip(sorted((ctx.tmp / f"ing1-{n}" / t).glob("*.parquet")),
                               sorted((ctx.tmp / f"ingf-{n}" / t).glob("*.parquet")), strict=True))
    shutil.rmtree(ctx.tmp / f"ingf-{n}")
    ctx.cache.update(ingest_1w_s=one.seconds, ingest_2w_s=two.seconds, frames=frames, ingest_dir=ctx.tmp / f"ing1-{n}",
                     ingest_rss={n: one.max_rss_mib})
    stored = _size(ctx.tmp / f"ing2-{n}", ("trajectories", "frames"))
    shutil.rmtree(ctx.tmp / f"ing2-{n}")
    mb = nbytes / 1e6
    copy_rate = len(files) / copy_s
    ratio, full_ratio = (frames / two.seconds) / copy_rate, (frames / full.seconds) / copy_rate
    cpu = (f"CPU: copy {copy_cpu:.1f} s ({len(files) / copy_cpu:,.0f} frames per CPU-s), ingest 1 worker "
           f"{one.cpu_s:.1f} s ({frames / one.cpu_s:,.0f} frames per CPU-s), 2 workers {two.cpu_s:.1f} s; "
           f"load average {load:.1f} before the run; {rounds}")
    return [
        Result(f"1. ingest {n} episodes, 2 workers", frames / two.seconds, "frames/s", "copy limit (read + pyarrow)",
               copy_rate, ratio, ">= 0.5x", ratio >= 0.5,
               note=f"{frames} frames, {mb:.0f} MB: ingest {mb / two.seconds:.1f} MB/s ({two.seconds:.1f} s), "
                    f"copy {mb / copy_s:.1f} MB/s ({copy_s:.1f} s); ingest includes process start-up and the "
                    f"JPEG decode check (--verify-images reduced, the default); {cpu}"),
        Result(f"1b. ingest {n} episodes, 2 workers, --verify-images full", frames / full.seconds, "frames/s",
               "copy limit (read + pyarrow)", copy_rate, full_ratio, "", None,
               note=f"{full.seconds:.1f} s, {full.cpu_s:.1f} CPU-s (reduced: {two.cpu_s:.1f} CPU-s); shards identical "
                    f"to the reduced check's: {same}"),
        Result(f"3a. ingest scaling {n} episodes", one.seconds / two.seconds, "x", "1 worker (s)", one.seconds,
               one.seconds / two.seconds, ">= 1.7x", one.seconds / two.seconds >= 1.7,
               note=f"1 worker {one.seconds:.1f} s, 2 workers {two.seconds:.1f} s"),
        Result(f"7. storage {n} episodes", stored / 1e6, "MB", "unique input frame MB", nbytes / 1e6, stored / nbytes,
               "<= 1.05x", stored / nbytes <= 1.05, note="trajectories + frames tables against the input JPEG bytes"),
    ]


# ---- NaVIDA's release loop, re-implemented from its documented behaviour (DESIGN.md, the release's
# prepare_training_data.py): per episode, list and sort the frame files, then merge repeated
# actions with probability 0.7 into at most 3 sub-actions (25 cm / 15 degree units, 3 units at most)
# and emit one VLN sample per chunk with the growing image history and one IDM sample per chunk
# (stop-only chunks dropped), each deep-copied, and all written as JSON lines.

def _unit_text(a: int) -> str:
    return {0: "stop", 1: "forward 25 cm", 2: "turn left 15 degree", 3: "turn right 15 degree"}[a]


def _merge(text: str, a: int) -> str | None:
    head, _, last = text.rpartition(", ")
    m = int(re.search(r"-?\d+", last).group()) if re.search(r"-?\d+", last) else 0  # type: ignore[union-attr]
    add = 25 if a == 1 else 15
    if a == 0 or m + add > 3 * add:
        return None
    unit = "cm" if a == 1 else "degree"
    word = {1: "forward", 2: "turn left", 3: "turn right"}[a]
    if word not in last:
        return None
    return (head + ", " if head else "") + f"{word} {m + add} {unit}"


def release_loop(ann: Path, images: Path, out: Path, seed: int = 0) -> int:
    random.seed(seed)
    samples = []
    records = [json.loads(x) for x in ann.read_text().splitlines()]
    for task in ("vln", "idm"):
        for rec in records:
            actions = rec["actions"]
            d = images / str(rec["video_id"])
            imgs = [str(d / x) for x in sorted(os.listdir(d), key=lambda x: int(x.split("_")[1].split(".")[0]))]
            if len(imgs) != len(actions) + 1:
                imgs.append(imgs[-1])
            cur: dict[str, Any] = {"system": "You are a helpful assistant.", "episode_id": rec["episode_id"],
                                   "task type": task, "action_history": [],
                                   "conversations": [{"from": "user", "value": rec["instruction"],
                                                      "image": [imgs[0]] if task == "vln" else [imgs[0], imgs[1]]},
                                                     {"from": "assistant", "value": _unit_text(actions[0])}]}
            last = actions[0]
            pending: list[str] = []
            for i in range(1, len(actions)):
                conv = cur["conversations"]
                merged = _merge(conv[1]["value"], last) if actions[i] == last else None
                if random.random() <= 0.7 and merged is not None:
                    conv[1]["value"] = merged
                elif conv[1]["value"].count(",") < 2:
                    conv[1]["value"] += ", " + _unit_text(actions[i])
                else:
                    samples.append(copy.deepcopy(cur))
                    cur["action_history"].append(conv[1]["value"])
                    if task == "vln":
                        conv[0]["image"] += pending + [imgs[i]]
                        pending = []
                    else:
                        conv[0]["image"] = [imgs[i], imgs[i + 1]]
                    conv[1]["value"] = _unit_text(actions[i])
                    last = actions[i]
                    continue
                if task == "vln":
                    pending.append(imgs[i])
                else:
                    conv[0]["image"][-1] = imgs[i + 1]
                last = actions[i]
            if task == "vln" or cur["conversations"][1]["value"] != "stop":
                samples.append(copy.deepcopy(cur))
    with open(out, "w") as f:
        for s in samples:
            f.write(json.dumps(s, ensure_ascii=False) + "\n")
    return len(samples)


def _samples(ctx: Context, d: Path, workers: int) -> tuple[float, int, dict[str, float], float]:
    """The three sample commands on dataset ``d``: (wall s, samples, peak RSS per command, CPU s)."""
    rss = {}
    t = cpu = 0.0
    for cmd in (("chunk", d), ("build-ids", d), ("build-vln", d)):
        r = run_cli(*cmd, "--workers", workers)
        t += r.seconds
        cpu += r.cpu_s
        rss[cmd[0]] = r.max_rss_mib
    st = _manifest(d)["stages"]
    return t, st["ids"]["counts"]["samples"] + st["vln"]["counts"]["samples"], rss, cpu


def _pipeline_for(ctx: Context, n: int) -> Path:
    """A pipeline file whose ingest is the one `_ingest` runs (so `build` resumes it) with every sample stage."""
    ann, images = navida_input(ctx, n)
    p = ctx.tmp / f"samples-{n}.toml"
    p.write_text(f'[ingest]\nsource = "navida"\nannotations = "{ann}"\nimages = "{images}"\n'
                 "max_reject_fraction = 1.0\n[chunk]\n[ids]\n[vln]\n")
    return p


def _through_build(ctx: Context, d: Path, n: int, workers: int) -> tuple[float, float, float, int]:
    """`navida-data build` on the ingested dataset ``d`` (its ingest resumed): (wall s and CPU s from the
    ingest's end to the last stage's, the whole process's CPU s, samples)."""
    r = run_cli("build", _pipeline_for(ctx, n), "--out", d, "--workers", workers, stages=True)
    at = {stage: (wall, cpu) for stage, wall, cpu in r.stages}
    st = _manifest(d)["stages"]
    return (at["vln"][0] - at["ingest"][0], at["vln"][1] - at["ingest"][1], r.cpu_s,
            st["ids"]["counts"]["samples"] + st["vln"]["counts"]["samples"])


def _release(ctx: Context, n: int) -> tuple[int, float, float]:
    ann, images = navida_input(ctx, n)
    t, c = time.perf_counter(), time.process_time()
    ref = release_loop(ann, images, ctx.tmp / f"release-{n}.jsonl")
    (ctx.tmp / f"release-{n}.jsonl").unlink()
    return ref, time.perf_counter() - t, time.process_time() - c


def bench_samples(ctx: Context) -> list[Result]:
    """2 (samples vs the release loop, per CPU second, through the three commands and through `build`),
    3b/3c (sample scaling, 2 workers vs 1), 6 (peak RSS vs size).

    Ours is the three commands as a user runs them, each a fresh process (start-up included), or
    `navida-data build` on the ingested dataset (the sample stages in one process); the release loop
    runs in this process. The goal is per CPU second (on a shared machine CPU time is the per-core
    rate; the commands' CPU includes the pool workers they wait for); wall times are in the notes."""
    sizes = (100, 300) if ctx.quick else (300, 500, 1800, 2000)
    compare = (100, 300) if ctx.quick else (300, 1800)  # benchmark 2's sizes; 500 and 2000 are for memory only
    big = compare[-1]  # benchmark 3's size
    memory = (100, 300) if ctx.quick else (500, 2000)  # benchmark 6's sizes
    out: list[Result] = []
    rss: dict[int, dict[str, float]] = {}
    embed_s: dict[int, float] = {}
    release: dict[int, tuple[int, float, float]] = {}
    # start-up: the same three commands on a one-episode dataset (what no shard count can split)
    _ingest(ctx, 1, 1, ctx.tmp / "s-1")
    start_s, _, _, start_cpu = _samples(ctx, ctx.tmp / "s-1", 1)
    shutil.rmtree(ctx.tmp / "s-1")
    one: tuple[float, float] = (0.0, 0.0)
    for n in sizes:
        d = ctx.tmp / f"s1-{n}"
        if n == 2000 and ctx.cache.get("ingest_dir") and Path(ctx.cache["ingest_dir"]).exists():
            shutil.move(ctx.cache["ingest_dir"], d)
            ing_rss = ctx.cache["ingest_rss"][n]
        else:
            ing_rss = _ingest(ctx, n, 1, d).max_rss_mib
        if n == big:
            for name in ("s2", "b1"):
                shutil.copytree(d, ctx.tmp / f"{name}-{n}")
        secs, count, r, cpu = _samples(ctx, d, 1)
        rss[n] = {"ingest": ing_rss, **r}
        if n in memory:  # 6 only: the embedded-image builder reads frames by row group
            r2 = run_cli("build-vln", d, "--embed-images", "--workers", 1)
            rss[n]["build-vln --embed-images"] = r2.max_rss_mib
            embed_s[n] = r2.seconds
        if n in compare:
            release[n] = ref, ref_s, ref_cpu = _release(ctx, n)
            cpu_ratio = (count / cpu) / (ref / ref_cpu)
            out.append(Result(f"2. sample building {n} episodes, 1 worker, three commands", count / cpu,
                              "samples per CPU-s", "release loop (per CPU-s)", ref / ref_cpu, cpu_ratio,
                              ">= 2x per CPU-s", cpu_ratio >= 2,
                              note=f"ours {count} samples in {secs:.2f} s wall / {cpu:.2f} s CPU (chunk + build-ids "
                                   f"+ build-vln, three processes incl. start-up: {start_s:.2f} s wall / "
                                   f"{start_cpu:.2f} s CPU on one episode); release loop {ref} samples in "
                                   f"{ref_s:.2f} s wall / {ref_cpu:.2f} s CPU; by wall time "
                                   f"{(count / secs) / (ref / ref_s):.2f}x"))
        if n == big:
            one = (secs, cpu)
            ctx.cache["samples_1w"] = (count, secs)
        shutil.rmtree(d)
    out += _samples_scaling(ctx, big, one, (start_s, start_cpu), release[big])
    lo, hi = memory
    for stage in ("ingest", "chunk", "build-ids", "build-vln", "build-vln --embed-images"):
        ratio = rss[hi][stage] / rss[lo][stage]
        note = (f"{embed_s[lo]:.1f} s and {embed_s[hi]:.1f} s; frames read by row group, samples written by row group"
                if "embed" in stage else "")
        out.append(Result(f"6. peak RSS {stage} {hi} vs {lo} episodes", rss[hi][stage], "MiB",
                          f"{lo} episodes (MiB)", rss[lo][stage], ratio, "<= 1.25x", ratio <= 1.25, note=note))
    return out


SCALING_ROUNDS = 5
"""How many times benchmark 3c measures `build` on 1 and on 2 workers (interleaved; the least of each counts:
on a shared machine the other tenants' load only ever adds)."""


def _python_work(_: int) -> float:
    """About 0.3 s of the kind of work the sample stages do (lists of dicts and strings); its own wall time."""
    t = time.perf_counter()
    for _ in range(3):
        rows = [{"id": f"ep{i:05d}", "step": i, "subs": [i, i + 1]} for i in range(100_000)]
        del rows
    return time.perf_counter() - t


def machine_scaling(rounds: int = SCALING_ROUNDS) -> tuple[float, float]:
    """What this machine gives two processes at once: (the least time of the same Python work alone, the
    least time of the slower of two copies of it running side by side), over ``rounds`` interleaved rounds.
    On a virtual machine whose two cores share the host with others, two busy processes can each run slower
    than one: the ratio 2 x alone / side by side is the ceiling of any 2-worker speed-up measured with it."""
    alone, both = [], []
    with Pool(2) as pool:
        for _ in range(rounds):
            alone.append(pool.apply(_python_work, (0,)))
            both.append(max(pool.map(_python_work, (0, 1), chunksize=1)))
    return min(alone), min(both)


def shard_episodes(d: Path) -> list[int]:
    """Episodes per ingest shard of dataset ``d`` (its trajectories files' rows, by shard)."""
    per: dict[int, int] = {}
    for f in _manifest(d)["stages"]["ingest"]["files"]["trajectories"]:
        k = int(Path(f["path"]).name.split("-")[1])
        per[k] = per.get(k, 0) + int(f["rows"])
    return [per[k] for k in sorted(per)]


def _samples_scaling(ctx: Context, n: int, one: tuple[float, float], start: tuple[float, float],
                     release: tuple[int, float, float]) -> list[Result]:
    """2 through `build`, and 3b/3c: 2 workers against 1, through the three commands and through `build`."""
    one_s, one_cpu = one
    start_s, start_cpu = start
    ref, ref_s, ref_cpu = release
    secs2, _, _, cpu2 = _samples(ctx, ctx.tmp / f"s2-{n}", 2)
    ctx.cache["samples_2w_s"] = secs2
    per = shard_episodes(ctx.tmp / f"s2-{n}")
    base = ctx.tmp / f"b1-{n}"
    runs: dict[int, list[tuple[float, float, float, int]]] = {1: [], 2: []}
    for _ in range(SCALING_ROUNDS):
        for w in (1, 2):
            d = ctx.tmp / f"b-{n}-{w}"
            shutil.copytree(base, d)
            runs[w].append(_through_build(ctx, d, n, w))
            shutil.rmtree(d)
    for d in ("s2", "b1"):
        shutil.rmtree(ctx.tmp / f"{d}-{n}")
    b1_s, b1_cpu, b1_all, count = min(runs[1])
    b2_s, b2_cpu, _, _ = min(runs[2])
    alone, both = machine_scaling()
    # the start-up does not split over workers: the bound by CPU seconds (wall time on a loaded machine is noise)
    bound = one_cpu / (start_cpu + (one_cpu - start_cpu) / 2) if one_cpu > start_cpu else 1.0
    build_ratio = (count / b1_cpu) / (ref / ref_cpu)
    per_shard = f"{len(per)} shards ({', '.join(map(str, per))} episodes)"
    each = "; ".join(f"{w} worker{'s' if w > 1 else ''} " + ", ".join(f"{r[0]:.2f}" for r in runs[w]) for w in (1, 2))
    return [
        Result(f"2. sample building {n} episodes, 1 worker, navida-data build", count / b1_cpu, "samples per CPU-s",
               "release loop (per CPU-s)", ref / ref_cpu, build_ratio, ">= 2x per CPU-s", build_ratio >= 2,
               note=f"`build` on the ingested dataset: chunk + build-ids + build-vln in one process, {count} samples "
                    f"in {b1_s:.2f} s wall / {b1_cpu:.2f} s CPU from the ingest's end to the last stage's (least of "
                    f"{SCALING_ROUNDS}); the whole process {b1_all:.2f} s CPU (start-up and the resumed ingest's hash "
                    f"check of its shards included: {(count / b1_all) / (ref / ref_cpu):.2f}x); release loop {ref} "
                    f"samples in {ref_s:.2f} s wall / {ref_cpu:.2f} s CPU"),
        Result(f"3b. sample building scaling {n} episodes, three commands", one_s / secs2, "x", "1 worker (s)", one_s,
               one_s / secs2, ">= 1.7x", one_s / secs2 >= 1.7,
               note=f"1 worker {one_s:.2f} s wall / {one_cpu:.2f} s CPU, 2 workers {secs2:.2f} s wall / "
                    f"{cpu2:.2f} s CPU, {per_shard}; start-up (three commands on one episode: {start_s:.2f} s wall "
                    f"/ {start_cpu:.2f} s CPU) does not split, so 2 workers can give at most {bound:.2f}x here"),
        Result(f"3c. sample building scaling {n} episodes, navida-data build", b1_s / b2_s, "x", "1 worker (s)", b1_s,
               b1_s / b2_s, ">= 1.7x", b1_s / b2_s >= 1.7,
               note=f"the sample stages inside `build`, least of {SCALING_ROUNDS} interleaved rounds ({each} s): 1 "
                    f"worker {b1_s:.2f} s wall / {b1_cpu:.2f} s CPU, 2 workers {b2_s:.2f} s wall / {b2_cpu:.2f} s CPU "
                    f"(the CPU is this process's and its finished workers': build keeps its workers until it ends, "
                    f"so theirs is not in the 2-worker figure), {per_shard}: the larger shard bounds 2 workers at "
                    f"{n / max(per):.2f}x; the machine's own ceiling in this run (the same Python work alone "
                    f"{alone:.3f} s, two copies side by side {both:.3f} s, least of {SCALING_ROUNDS}) is "
                    f"{2 * alone / both:.2f}x"),
    ]


_WARM = r"""
import json, os, resource, shutil, sys, time
from pathlib import Path
from navida_data.cli.main import NoPandas
sys.meta_path.insert(0, NoPandas("bench"))  # as the CLI runs its stages
os.environ["NAVIDA_NO_PROGRESS"] = "1"
import navida_data.stages.runner as runner
from navida_data.core.hpac import HPACConfig
from navida_data.engine import LocalEngine
from navida_data.stages.chunk import chunk_spec
from navida_data.stages.ids import IDSConfig, ids_spec
from navida_data.stages.vln import VLNConfig, vln_spec

base, work, rounds = Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3])
chain_of, make_engine, jobs = runner._run_chain, runner.make_engine, []

def timed(job):  # in whichever process runs the job (forked workers see this module's attribute)
    r0, c0 = resource.getrusage(resource.RUSAGE_SELF), time.process_time()
    made, kept = chain_of(job)
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    return made, kept, (time.process_time() - c0, r1.ru_minflt - r0.ru_minflt)

class Counted:
    def __init__(self, engine):
        self.engine = engine
    def map(self, fn, todo):
        for made, kept, bench in self.engine.map(fn, todo):
            jobs.append(bench)
            yield made, kept

runner._run_chain = timed
runner.make_engine = lambda engine: Counted(make_engine(engine))
specs = [chunk_spec(HPACConfig()), ids_spec(IDSConfig(), HPACConfig()), vln_spec(VLNConfig())]
out = {1: [], 2: []}
for r in range(rounds + 1):  # round 0 warms this process's imports and allocator
    for w in (1, 2):
        shutil.rmtree(work, ignore_errors=True)
        shutil.copytree(base, work)
        jobs.clear()
        eng, t = LocalEngine(w), time.perf_counter()
        runner.run_stages(work, specs, eng)
        if r:
            out[w].append((time.perf_counter() - t, sum(c for c, _ in jobs), sum(f for _, f in jobs)))
shutil.rmtree(work, ignore_errors=True)
print(json.dumps(out))
"""
"""3e's probe: the three sample stages in one process whose modules are imported, 1 worker against 2."""


def bench_scaling_warm(ctx: Context) -> list[Result]:
    """3e: the default two equal shards of 1,800 episodes, the three sample stages in ONE process that has
    imported everything (no start-up in the figure), 1 worker against 2; with the jobs' own CPU seconds and
    minor page faults (``ru_minflt``), summed over the jobs (one a shard), to show what a fresh worker process costs
    each job."""
    n = 300 if ctx.quick else 1800
    base = ctx.tmp / f"warm-{n}"
    _ingest(ctx, n, 1, base)
    p = subprocess.run([sys.executable, "-c", _WARM, str(base), str(ctx.tmp / f"warm-{n}-run"), "3"], cwd=ROOT,
                       capture_output=True, text=True, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
    shutil.rmtree(base)
    if p.returncode != 0:
        raise RuntimeError(p.stderr.strip()[-2000:])
    got = {int(k): v for k, v in json.loads(p.stdout.strip().splitlines()[-1]).items()}
    best = {w: min(v) for w, v in got.items()}   # the round with the least wall time
    ratio = best[1][0] / best[2][0]
    return [Result(f"3e. sample building scaling {n} episodes in 2 equal shards, one warm process", ratio, "x",
                   "1 worker (s)", best[1][0], ratio, ">= 1.7x", ratio >= 1.7,
                   note=f"chunk + build-ids + build-vln as `build` runs them (one job per shard through the three "
                        f"stages) in a process that has imported them, least of 3 rounds: "
                        f"1 worker {best[1][0]:.2f} s wall, its 2 jobs {best[1][1]:.2f} CPU s and "
                        f"{best[1][2]:,} minor page faults; 2 workers {best[2][0]:.2f} s wall, the same jobs "
                        f"{best[2][1]:.2f} CPU s and {best[2][2]:,} faults (forked workers fault in each job's "
                        f"working set afresh)")]


def bench_ray(ctx: Context) -> list[Result]:
    """4: the same build (ingest + chunk + build-ids + build-vln) on Ray and on local, 2 CPUs each."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return [Result("4. Ray vs local", None, "", note="skipped: Ray is not installed (pip install "
                                                          "'navida-data[ray]')")]
    n = 300 if ctx.quick else 1000
    ann, images = navida_input(ctx, n)
    p = ctx.tmp / "ray.toml"
    p.write_text(f'[ingest]\nsource = "navida"\nannotations = "{ann}"\nimages = "{images}"\n'
                 f'max_reject_fraction = 1.0\n[ingest.shards]\nmax_episodes = {max(n // 8, 1)}\n'
                 '[chunk]\n[ids]\n[vln]\n')
    local = run_cli("build", p, "--out", ctx.tmp / "b-local", "--engine", "local", "--workers", 2)
    on_ray = run_cli("build", p, "--out", ctx.tmp / "b-ray", "--engine", "ray", "--workers", 2)
    # the way a cluster runs it: `ray start --head` first, the build joins it through RAY_ADDRESS
    ray_bin = Path(sys.executable).with_name("ray")
    port = "6391"
    subprocess.run([str(ray_bin), "start", "--head", "--num-cpus", "2", "--port", port, "--include-dashboard",
                    "false", "--disable-usage-stats"], check=True, capture_output=True)
    try:
        joined = run_cli("build", p, "--out", ctx.tmp / "b-joined", "--engine", "ray", "--workers", 2,
                         env={"RAY_ADDRESS": f"127.0.0.1:{port}"})
    finally:
        subprocess.run([str(ray_bin), "stop", "--force"], capture_output=True)
    same = all((ctx.tmp / "b-local" / f).read_bytes() == (ctx.tmp / d / f).read_bytes()
               for f in ("manifest.json", "rejects.jsonl") for d in ("b-ray", "b-joined"))
    for d in ("b-local", "b-ray", "b-joined"):
        shutil.rmtree(ctx.tmp / d)
    ratio, joined_ratio = local.seconds / on_ray.seconds, local.seconds / joined.seconds
    return [Result(f"4. Ray vs local, build of {n} episodes, 2 CPUs", on_ray.seconds, "s", "local (s)", local.seconds,
                   ratio, "within 15% (>= 0.87x)", ratio >= 1 / 1.15,
                   note=f"Ray time includes starting a local Ray (the build starts it and stops it); manifests "
                        f"identical: {same}"),
            Result(f"4b. Ray (running cluster) vs local, build of {n} episodes, 2 CPUs", joined.seconds, "s",
                   "local (s)", local.seconds, joined_ratio, "within 15% (>= 0.87x)", joined_ratio >= 1 / 1.15,
                   note="a Ray head started beforehand with `ray start --head --num-cpus 2`; the build joins it "
                        "through RAY_ADDRESS, as on a cluster")]


RAY_EPISODES = int(os.environ.get("NAVIDA_BENCH_RAY_EPISODES", "960"))
"""Benchmark 4c's build: the default synthetic pipeline (``pipelines/synthetic.toml``) with this many
episodes (``NAVIDA_BENCH_RAY_EPISODES`` overrides it): long enough that Ray's fixed start-up is a small part
of it (the benchmark reports the share)."""


def _synthetic_pipeline(ctx: Context, episodes: int) -> Path:
    text = (ROOT / "pipelines" / "synthetic.toml").read_text()
    text = re.sub(r"(?m)^episodes = \d+", f"episodes = {episodes}", text)
    p = ctx.tmp / f"synthetic-{episodes}.toml"
    p.write_text(text)
    return p


def bench_ray_long(ctx: Context) -> list[Result]:
    """4c: Ray against local on a build long enough that Ray's fixed start-up (a local Ray started, its
    workers, the first tasks: measured as a one-episode build on Ray less the same on local) is under
    10% of it: the default synthetic pipeline at RAY_EPISODES episodes, 2 CPUs."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return [Result("4c. Ray vs local, long build", None, "", note="skipped: Ray is not installed")]
    episodes = 40 if ctx.quick else RAY_EPISODES
    ann, images = navida_input(ctx, 1)
    tiny = ctx.tmp / "ray-tiny.toml"
    tiny.write_text(f'[ingest]\nsource = "navida"\nannotations = "{ann}"\nimages = "{images}"\n[chunk]\n[ids]\n[vln]\n')
    fixed = [run_cli("build", tiny, "--out", ctx.tmp / f"t-{e}", "--engine", e, "--workers", 2).seconds
             for e in ("local", "ray")]
    startup = fixed[1] - fixed[0]
    p = _synthetic_pipeline(ctx, episodes)
    local = run_cli("build", p, "--out", ctx.tmp / "l-local", "--engine", "local", "--workers", 2)
    on_ray = run_cli("build", p, "--out", ctx.tmp / "l-ray", "--engine", "ray", "--workers", 2)
    same = all((ctx.tmp / "l-local" / f).read_bytes() == (ctx.tmp / "l-ray" / f).read_bytes()
               for f in ("manifest.json", "rejects.jsonl"))
    for d in ("t-local", "t-ray", "l-local", "l-ray"):
        shutil.rmtree(ctx.tmp / d, ignore_errors=True)
    ratio = local.seconds / on_ray.seconds
    share = startup / local.seconds
    return [Result(f"4c. Ray vs local, synthetic build of {episodes} episodes, 2 CPUs", on_ray.seconds, "s",
                   "local (s)", local.seconds, ratio, "within 15% (>= 0.87x)", ratio >= 1 / 1.15,
                   note=f"pipelines/synthetic.toml with episodes = {episodes}; Ray's fixed start-up (a one-episode "
                        f"build on Ray {fixed[1]:.1f} s less on local {fixed[0]:.1f} s) {startup:.1f} s = "
                        f"{100 * share:.0f}% of the local build (goal < 10%: "
                        f"{'yes' if share < 0.1 else 'no'}); Ray time includes starting a local Ray; manifests "
                        f"identical: {same}")]


def _hpac_shard(actions: list[list[int]], episodes: int) -> pa.Table:
    """A trajectories shard of the NaVIDA layout (one instruction per row) in memory."""
    from navida_data.storage.schemas import get_schema

    schema = get_schema("trajectories")
    rows = [{"episode_id": f"ep{i:05d}", "source_episode_ids": [f"ep{i:05d}"],
             "instructions": [{"text": f"walk down the hall and stop at door {i}", "language": "en",
                               "instruction_id": f"ep{i:05d}", "source_episode_id": f"ep{i:05d}",
                               "instruction_index": 0}],
             "actions": actions[i % len(actions)]} for i in range(episodes)]
    cols = ["episode_id", "source_episode_ids", "instructions", "actions"]
    return pa.Table.from_pylist(rows, schema=pa.schema([schema.field(c) for c in cols]))


def bench_hpac(ctx: Context) -> list[Result]:
    """5: atomic actions chunked per second on one core, generator set-up included, the way the
    chunk stage does it: a shard's trajectories table in, its chunks table out (seeds, draws, HPAC
    and the Arrow columns, VLN and IDS), Parquet I/O excluded. Peer: the per-record path the stage
    used before (a numpy PCG64 generator per record, the walk, row dicts, ``to_table``)."""
    from navida_data.core.hpac import HPACConfig
    from navida_data.stages.chunk import chunk_rows, chunk_table
    from navida_data.storage.layout import DEFAULT_SHARD_EPISODES
    from navida_data.storage.schemas import to_table

    shard = _hpac_shard(_gt_actions(), DEFAULT_SHARD_EPISODES)
    repeat = 5 if ctx.quick else 30

    def rate(fn: Any, passes: int) -> float:
        n = 0
        t = time.process_time()
        for seed in range(passes):
            n += fn(HPACConfig(seed=seed))
        return n / (time.process_time() - t)

    def stage(cfg: HPACConfig) -> int:
        return int(chunk_table(shard, cfg)["num_actions"].to_numpy().sum())

    def before(cfg: HPACConfig) -> int:
        rows = [c for r in shard.to_pylist() for c in chunk_rows(r, HPACConfig(seed=cfg.seed, generator="pcg64"))]
        to_table(rows, "chunks")
        return sum(r["num_actions"] for r in rows)

    stage(HPACConfig())  # warm
    fast = rate(stage, repeat)
    old = rate(before, 1 if ctx.quick else 3)
    ctx.cache["hpac_rate"] = fast
    note = (f"a {DEFAULT_SHARD_EPISODES}-episode shard of R2R-CE val_seen gt action sequences ({shard.num_rows} rows, "
            f"one record each, VLN + IDS), chunk_table {repeat} passes with seeds 0..{repeat - 1}; CPU time of "
            "this one process")
    return [Result("5. HPAC, 1 core (chunk stage)", fast, "actions/s", "goal", 5e6, fast / 5e6, ">= 5M/s",
                   fast >= 5e6, note=note),
            Result("5. HPAC vs the per-record path", fast, "actions/s", "per-record PCG64 + walk + dicts", old,
                   fast / old, "", None, note="the peer is the stage's code before: chunk_rows with "
                   "generator=pcg64 per row, then to_table")]


def bench_extrapolation(ctx: Context) -> list[Result]:
    """8: the paper's scale (5.2M samples, about 5M frames) from the rates measured above."""
    c = ctx.cache
    if "ingest_1w_s" not in c or "samples_1w" not in c:
        return [Result("8. extrapolation", None, "", note="skipped: needs benchmarks 1-3 in the same run")]
    frame_rate = c["frames"] / c["ingest_1w_s"]  # per core
    eff = min(1.0, (c["ingest_1w_s"] / c["ingest_2w_s"]) / 2)
    count, s1 = c["samples_1w"]
    sample_rate = count / s1
    s_eff = min(1.0, (s1 / c["samples_2w_s"]) / 2)
    out = []
    for label, cores in (("one 16-core machine", 16), ("four 16-core machines (Ray)", 64)):
        hours = (5e6 / (frame_rate * cores * eff) + 5.2e6 / (sample_rate * cores * s_eff)) / 3600
        out.append(Result(f"8. paper scale on {label}", hours, "hours", "", None, None, "", None,
                          note=f"5M frames at {frame_rate:.0f} frames/s/core x {cores} cores x {eff:.2f} efficiency + "
                               f"5.2M samples at {sample_rate:.0f} samples/s/core x {cores} x {s_eff:.2f}; assumes the "
                               f"2-worker efficiency measured here holds to {cores} cores, storage keeps up "
                               f"(~{5e6 * 6e3 / 1e9:.0f} GB of frames), at least {cores} shards (5M frames / 1,000 "
                               f"episodes per shard gives ~80), and frames as small as here (320x240 JPEG)"))
    return out


BENCHMARKS = [bench_ingest, bench_samples, bench_scaling_warm, bench_ray, bench_ray_long,
              bench_hpac, bench_extrapolation]
