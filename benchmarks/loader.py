"""The registry entry of the reader's loader benchmark (``benchmarks/bench_loader.py``); it also
appends its own table to ``benchmarks/results.md``."""

from __future__ import annotations

from benchmarks.bench_loader import append_results, bench_loader
from benchmarks.common import Context, Result


def bench_loader_samples(ctx: Context) -> list[Result]:
    res = bench_loader(ctx.tmp)
    if ctx.save:
        append_results(res)
    return [
        Result("loader VLN samples/s, 1 thread", res["loader_samples_per_s"], "samples/s", "NaVIDA layout loader",
               res["navida_samples_per_s"], res["loader_vs_navida"]),
        Result("loader VLN vs decode+resize limit", res["loader_samples_per_s"], "samples/s",
               "decode+resize each distinct frame once", res["limit_resized_samples_per_s"],
               res["loader_vs_decode_resize_limit"], ">= 0.8", res["loader_vs_decode_resize_limit"] >= 0.8),
        Result("loader VLN+IDS mix vs decode+resize limit", res["mix_samples_per_s"], "samples/s",
               "decode+resize each distinct frame once", res["mix_limit_resized_samples_per_s"],
               res["mix_vs_decode_resize_limit"], ">= 0.8", res["mix_vs_decode_resize_limit"] >= 0.8),
        Result("loader VLN+IDS mix, shuffle buffer 1,024, vs the same limit", res["mix_shuffled_samples_per_s"],
               "samples/s", "decode+resize each distinct frame once", res["mix_limit_resized_samples_per_s"],
               res["mix_shuffled_vs_decode_resize_limit"]),
    ]


BENCHMARKS = [bench_loader_samples]
