"""What benchmarks share: their context, their result rows, and measured subprocess runs."""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("NAVIDA_SHARED", ROOT.parent / "shared"))


@dataclass
class Context:
    tmp: Path
    quick: bool = False
    save: bool = True
    """Whether results are appended to ``benchmarks/results.md``."""
    cache: dict[str, Any] = field(default_factory=dict)
    """Inputs and measurements benchmarks share within one run (e.g. a generated input)."""


@dataclass
class Result:
    """One row: ``value`` (in ``unit``) against ``peer`` (``peer_name``: measured in the same run,
    or a goal), their ``ratio``, the goal and whether it is met."""

    name: str
    value: float | None
    unit: str
    peer_name: str = ""
    peer: float | None = None
    ratio: float | None = None
    goal: str = ""
    met: bool | None = None
    note: str = ""


@dataclass
class Run:
    seconds: float
    max_rss_mib: float
    stdout: str
    cpu_s: float = 0.0
    """User + system CPU seconds of the process and every worker it waited for."""


# the CLI in this process, recording its own peak RSS at exit (with --workers 1 all work is here). VmHWM,
# not getrusage's ru_maxrss: Linux carries ru_maxrss across exec, so a process spawned by a big parent
# (this benchmark, after the release loop held 2,000 episodes' samples) reports the parent's size
_WRAPPER = (
    "import atexit, os, re, resource, sys\n"
    "def _peak():\n"
    "    try:\n"
    "        return int(re.search(r'VmHWM:\\s+(\\d+)', open('/proc/self/status').read()).group(1))\n"
    "    except (OSError, AttributeError):\n"
    "        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
    "atexit.register(lambda: open(os.environ['NAVIDA_BENCH_RSS'], 'w').write(str(_peak())))\n"
    "from navida_data.cli.main import main\n"
    "sys.argv = ['navida-data', *sys.argv[1:]]\n"
    "main()\n"
)


def run_cli(*args: object, env: dict[str, str] | None = None) -> Run:
    """Run ``navida-data ARGS`` in a fresh process; its wall time and peak RSS."""
    rss_file = Path(os.environ.get("TMPDIR", "/tmp")) / f"navida-bench-rss-{os.getpid()}"
    cmd = [sys.executable, "-c", _WRAPPER, *map(str, args)]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT,
                       env={**os.environ, "NAVIDA_NO_PROGRESS": "1", "NAVIDA_BENCH_RSS": str(rss_file), **(env or {})})
    dt = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if p.returncode != 0:
        cmdline = " ".join(map(str, args))
        raise RuntimeError(f"navida-data {cmdline} failed ({p.returncode}): {p.stderr.strip()[-2000:]}")
    rss = int(rss_file.read_text()) / 1024
    rss_file.unlink()
    return Run(dt, rss, p.stdout, cpu)
