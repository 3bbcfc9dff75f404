"""Issue 19's start-up benchmark: the import CPU seconds of ``navida-data --help`` and of each stage command
against the goal of 0.5 s, beside the floor of what a stage needs (the interpreter importing numpy and
pyarrow.parquet) and the CPU of the whole command on a one-episode dataset.

A command's import CPU: the command runs once (one episode) and lists the modules it had imported when it
exited; then fresh processes import exactly those, in the same order and environment (the BLAS thread
settings the CLI makes), and nothing else; the figure is the least of ``ROUNDS`` of them (the user + system
CPU of the whole process: interpreter start-up and imports). The whole command's CPU is the least of
``ROUNDS`` fresh runs, each on a fresh copy of the dataset (a shared machine slows single runs, not all of
them); the note also gives ``python -X importtime``'s sum over the top-level imports (wall-clock ms).
"""

from __future__ import annotations

import json
import re
import resource
import shutil
import subprocess
import sys
from pathlib import Path

from benchmarks.common import _WRAPPER, ROOT, Context, Result, run_cli
from benchmarks.scale import navida_input

ROUNDS = 3
GOAL_S = 0.5

_LIST = (
    "import atexit, json, os, sys\n"
    "def _dump():\n"
    "    with open(os.environ['NAVIDA_BENCH_MODULES'], 'w') as f:\n"
    "        json.dump({'modules': list(sys.modules), 'env': {k: os.environ[k] for k in "
    "('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS') if k in os.environ}}, f)\n"
    "atexit.register(_dump)\n"
)
"""Prefix of the CLI wrapper: at exit, the modules the command imported (in import order) and its BLAS settings."""

REPLAY = (
    "import importlib, json, resource, sys\n"
    "names = json.load(open(sys.argv[1]))['modules']\n"
    "failed = 0\n"
    "for n in names:\n"
    "    if n not in sys.modules and not n.startswith(('__main__', '__mp_main__')):\n"
    "        try:\n"
    "            importlib.import_module(n)\n"
    "        except Exception:\n"
    "            failed += 1\n"
    "r = resource.getrusage(resource.RUSAGE_SELF)\n"
    "print(json.dumps({'cpu': r.ru_utime + r.ru_stime, 'failed': failed, 'modules': len(names)}))\n"
)
"""Import exactly the listed modules in order; print the process's CPU seconds."""


def _cpu(cmd: list[str], env: dict[str, str] | None = None) -> float:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True, env=env)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def import_ms(args: list[str], env: dict[str, str]) -> float:
    """The command's import time by ``-X importtime`` (ms): the sum of the top-level imports' cumulative
    times (the process's own work is not in it)."""
    p = subprocess.run([sys.executable, "-X", "importtime", "-c", _WRAPPER.replace(
        "atexit.register(lambda: open(os.environ['NAVIDA_BENCH_RSS'], 'w').write(str(_peak())))\n", ""), *args],
        cwd=ROOT, capture_output=True, text=True, env=env)
    top = re.findall(r"^import time:\s+\d+ \|\s+(\d+) \| (\S+)$", p.stderr, re.M)
    return sum(int(us) for us, _ in top) / 1000


def import_cpu(args: list[str], env: dict[str, str], listing: Path) -> tuple[float, int, int]:
    """(least CPU s of ``ROUNDS`` fresh processes importing what ``navida-data ARGS`` imported, modules listed,
    modules that failed to import on their own)."""
    subprocess.run([sys.executable, "-c", _LIST + _WRAPPER, *args], cwd=ROOT, check=True, capture_output=True,
                   env={**env, "NAVIDA_BENCH_MODULES": str(listing)})
    blas = json.loads(listing.read_text())["env"]
    best, n, failed = float("inf"), 0, 0
    for _ in range(ROUNDS):
        p = subprocess.run([sys.executable, "-c", REPLAY, str(listing)], cwd=ROOT, check=True, capture_output=True,
                           text=True, env={**env, **blas})
        got = json.loads(p.stdout.strip().splitlines()[-1])
        best, n, failed = min(best, got["cpu"]), got["modules"], got["failed"]
    return best, n, failed


def bench_startup(ctx: Context) -> list[Result]:
    import os

    env = {**os.environ, "NAVIDA_NO_PROGRESS": "1"}
    ann, images = navida_input(ctx, 1)
    base = ctx.tmp / "startup-1"
    run_cli("ingest", "navida", "--annotations", ann, "--images", images, "--out", base, "--workers", 1)
    pipeline = ctx.tmp / "startup.toml"
    pipeline.write_text(f'[ingest]\nsource = "navida"\nannotations = "{ann}"\nimages = "{images}"\n[chunk]\n[ids]\n'
                        "[vln]\n")
    ingested = ctx.tmp / "startup-ingested"
    shutil.copytree(base, ingested)
    run_cli("chunk", ingested, "--workers", 1)
    floor = min(_cpu([sys.executable, "-c", "import numpy, pyarrow.parquet"], env) for _ in range(ROUNDS))
    commands: dict[str, tuple[list[str], Path | None]] = {
        "--help": (["--help"], None),
        "ingest navida": (["ingest", "navida", "--annotations", str(ann), "--images", str(images), "--out", "{new}",
                           "--workers", "1"], None),
        "ingest synthetic": (["ingest", "synthetic", "--episodes", "1", "--out", "{new}", "--workers", "1"], None),
        "chunk": (["chunk", "{copy}", "--workers", "1"], base),
        "build-ids": (["build-ids", "{copy}", "--workers", "1"], ingested),
        "build-vln": (["build-vln", "{copy}", "--workers", "1"], ingested),
        "build": (["build", str(pipeline), "--out", "{new}", "--workers", "1"], None),
    }
    out = []
    for name, (args, source) in commands.items():
        best = float("inf")
        for i in range(ROUNDS):
            d = ctx.tmp / f"startup-run-{i}"
            shutil.rmtree(d, ignore_errors=True)
            if source is not None:
                shutil.copytree(source, d)
            argv = [a.replace("{copy}", str(d)).replace("{new}", str(d)) for a in args]
            best = min(best, _cpu([sys.executable, "-c", _WRAPPER, *argv],
                                  {**env, "NAVIDA_BENCH_RSS": str(ctx.tmp / "rss")}))
            shutil.rmtree(d, ignore_errors=True)
        d = ctx.tmp / "startup-run-x"
        for what in ("importtime", "modules"):
            shutil.rmtree(d, ignore_errors=True)
            if source is not None:
                shutil.copytree(source, d)
            argv = [a.replace("{copy}", str(d)).replace("{new}", str(d)) for a in args]
            if what == "importtime":
                ms = import_ms(argv, env)
            else:
                imp, n, failed = import_cpu(argv, {**env, "NAVIDA_BENCH_RSS": str(ctx.tmp / "rss")},
                                            ctx.tmp / "startup-modules.json")
        shutil.rmtree(d, ignore_errors=True)
        out.append(Result(f"9. start-up: navida-data {name}: import CPU", imp, "CPU s",
                          "numpy + pyarrow.parquet import (CPU s)", floor, imp / GOAL_S, "<= 0.5 s", imp <= GOAL_S,
                          note=f"least of {ROUNDS} fresh processes importing the {n} modules the command imported "
                               f"({failed} not importable alone); the whole command on one episode {best:.2f} CPU s "
                               f"(least of {ROUNDS}); -X importtime top-level sum {ms:.0f} ms wall; ratio is against "
                               "the 0.5 s goal"))
    return out


BENCHMARKS = [bench_startup]
