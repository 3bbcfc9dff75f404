"""``make bench``: every registered benchmark, a table on screen, a dated table appended to
``benchmarks/results.md``.

Not part of the test suite; the numbers depend on the machine. Run from the project root. Set
``NAVIDA_SHARED`` when ``../shared`` is elsewhere. ``--quick`` runs smaller inputs; ``--only NAME``
runs the benchmarks whose name starts with NAME.

A benchmark is a function ``(ctx: Context) -> list[Result]``; each result states its figure, the
peer or limit measured in the same run (or the goal), and their ratio. To add benchmarks, write a
module in ``benchmarks/`` with a ``BENCHMARKS`` list of such functions and add one line to
:data:`MODULES`.
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib
import os
import platform
import shutil
import sys
import tempfile
from pathlib import Path

from rich.console import Console
from rich.table import Table

# `python benchmarks/run.py` puts this folder first on sys.path, where benchmarks/mcap.py would shadow the
# mcap package that navida-data imports: the repository root takes its place
_here = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _here]
sys.path.insert(0, str(_here.parent))
os.environ.setdefault("NAVIDA_NO_PROGRESS", "1")

from benchmarks.common import Context, Result  # noqa: E402

MODULES = [
    "benchmarks.scale",  # issue 8: ingest, sample building, scaling, Ray, HPAC, memory, storage, extrapolation
    "benchmarks.loader",  # issue 12: the torch loader against the NaVIDA layout and the decode limit
    "benchmarks.mcap",  # issue 9: mcap ingest against the mcap reader; discretisation accuracy
    "benchmarks.nav",  # issue 16: closed-loop evaluation speed against the environment alone
    "benchmarks.render",  # issue 19: the renderer per frame against the renderer before it
    "benchmarks.startup",  # issue 19: CPU seconds of --help and of each stage command on one episode
]

RESULTS_MD = Path(__file__).resolve().parent / "results.md"


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = ""
    try:
        kb = int(next(x for x in Path("/proc/meminfo").read_text().splitlines() if x.startswith("MemTotal")).split()[1])
        mem = f", {kb / 2**20:.0f} GiB RAM"
    except (OSError, StopIteration):
        pass
    n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    load = f", load average {os.getloadavg()[0]:.1f}" if hasattr(os, "getloadavg") else ""
    return f"{n} cores ({cpu}){mem}, Python {platform.python_version()}{load}"


def cache_bytecode(root: Path) -> str:
    """Compile the package's modules into their ``__pycache__``, as installing it (or its first import) leaves
    them, and say so for the results' header. Python reads cached bytecode even under
    ``PYTHONDONTWRITEBYTECODE=1``, but does not write it: a shell with that set (this development machine's
    is) would otherwise make every command of every start-up figure compile the package's modules again,
    about 50 ms of CPU per process that no user's install pays."""
    import compileall

    ok = compileall.compile_dir(str(root / "navida_data"), quiet=1)
    env = " (PYTHONDONTWRITEBYTECODE is set here)" if os.environ.get("PYTHONDONTWRITEBYTECODE") else ""
    return f"the package's bytecode cached{env}" if ok else "the package's bytecode NOT cached (compileall failed)"


def fmt(x: float | None) -> str:
    if x is None:
        return "-"
    return f"{x:,.3g}" if abs(x) < 1000 else f"{x:,.0f}"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="smaller inputs (a smoke run)")
    ap.add_argument("--only", default="", help="run only benchmarks whose name starts with this")
    ap.add_argument("--no-save", action="store_true", help="do not append to benchmarks/results.md")
    ap.add_argument("--no-bytecode", action="store_true", help="do not cache the package's bytecode first (start-up "
                    "then includes compiling its modules wherever PYTHONDONTWRITEBYTECODE is set)")
    args = ap.parse_args()
    bytecode = "the package's bytecode not cached first (--no-bytecode)" if args.no_bytecode else \
        cache_bytecode(_here.parent)
    tmp = Path(tempfile.mkdtemp(prefix="navida-bench-"))
    ctx = Context(tmp=tmp, quick=args.quick, save=not args.no_save)
    results: list[Result] = []
    console = Console()
    try:
        for mod in MODULES:
            try:
                fns = importlib.import_module(mod).BENCHMARKS
            except Exception as e:  # noqa: BLE001 - one module's failure must not lose the others' table
                results.append(Result(f"{mod}: not run", None, "", note=f"import failed: {type(e).__name__}: {e}"))
                continue
            for fn in fns:
                if args.only and not fn.__name__.removeprefix("bench_").startswith(args.only):
                    continue
                console.print(f"[bold]running {fn.__name__}[/bold]")
                try:
                    results.extend(fn(ctx))
                except Exception as e:  # noqa: BLE001 - reported in the table, the run goes on
                    results.append(Result(f"{fn.__name__}: failed", None, "", note=f"{type(e).__name__}: {e}"))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    header = ["benchmark", "figure", "unit", "peer / limit", "peer", "ratio", "goal", "met"]
    t = Table(title=f"navida-data benchmarks: {machine()}; {bytecode}", title_justify="left")
    for h in header:
        t.add_column(h)
    rows = [[r.name, fmt(r.value), r.unit, r.peer_name, fmt(r.peer), fmt(r.ratio), r.goal,
             "-" if r.met is None else ("yes" if r.met else "NO")] for r in results]
    for row in rows:
        t.add_row(*row)
    console.print(t)
    for r in results:
        if r.note:
            console.print(f"- {r.name}: {r.note}")
    if not args.no_save:
        lines = [f"\n## {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC{' (--quick)' if args.quick else ''}",
                 "", f"Machine: {machine()}; {bytecode}", "", "| " + " | ".join(header) + " |",
                 "|" + "---|" * len(header), *("| " + " | ".join(row) + " |" for row in rows), ""]
        lines[0] = lines[0].replace("## ", "## make bench: ")
        lines += [f"- {r.name}: {r.note}" for r in results if r.note]
        with open(RESULTS_MD, "a") as f:
            if not RESULTS_MD.exists() or RESULTS_MD.stat().st_size == 0:
                f.write("# Benchmark results (`make bench` appends one table per run)\n")
            f.write("\n".join(lines) + "\n")
        console.print(f"appended to {RESULTS_MD}")


if __name__ == "__main__":
    main()
