"""The registry entries of the mcap helper's benchmarks (``benchmarks/bench_mcap.py``)."""

from __future__ import annotations

from benchmarks.bench_mcap import bench_accuracy, bench_mcap
from benchmarks.common import Context, Result


def bench_mcap_ingest(ctx: Context) -> list[Result]:
    r = bench_mcap(ctx.tmp, 20 if ctx.quick else 200)
    return [Result("mcap ingest vs the mcap reader", r["ingest_mb_per_s"], "MB/s", "mcap reader (MB/s)",
                   r["reader_mb_per_s"], r["ingest_vs_reader"],
                   note=f"{r['log_mb']:.0f} MB log, {r['ingest_frames']} frames; against the decoding reader "
                        f"{r['ingest_vs_decoding_reader']:.2f}x")]


def bench_mcap_accuracy(ctx: Context) -> list[Result]:
    r = bench_accuracy(50 if ctx.quick else 200)
    return [Result(f"mcap recovered actions, {k.removesuffix('_actions_matched')}", v, "fraction matched")
            for k, v in r.items() if k.endswith("_actions_matched")]


BENCHMARKS = [bench_mcap_ingest, bench_mcap_accuracy]
