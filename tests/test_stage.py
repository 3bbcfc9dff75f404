"""Resume: a real ``navida-data build`` process SIGKILLed at points spread over every stage (ingest
included), before and after atomic renames, in the main process and in workers, on the local
engine (1 and 2 workers) and on Ray, resumes to the same bytes as an uninterrupted build; no
partial file is ever visible under its final name; no temporary file is left; no process of a
killed run outlives it.

Kill points are injected by ``tests/kill_hook/sitecustomize.py`` into every process of the run
(main, pool workers, Ray workers). A point is "the K-th commit of a file matching PATTERN in this
run", counted over all processes; commits racing after it are killed too, so a run records at most
K matching commits, whatever order its workers run in, and every later point still has commits left
to reach (each pattern's K is below the 4 shards, and a build takes each shard through chunk, ids and
vln in one job, so a kill in one stage leaves the later stages of the other shards undone). The test
asserts that each point fired.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from navida_data.storage import shards
from tests.fixtures import navida_line, write_navida

REPO = Path(__file__).resolve().parents[1]
HOOK = Path(__file__).resolve().parent / "kill_hook"

# (file pattern, K, when, workers): the K-th commit of a matching file in the run is the kill point;
# "before"/"after" its rename kill the main process and the committing process, "main" (Ray) kills only
# the main process after the rename. >= 2 points in each stage, 4 of them in worker processes. A build
# takes each shard through chunk, ids and vln in one job, so every point of the sample stages is in a job.
POINTS = [
    (r"/frames/", 1, "before", 1),
    (r"/_progress/ingest/", 2, "after", 2),
    (r"/trajectories/", 1, "after", 1),
    (r"/rejects\.jsonl$", 1, "after", 1),
    (r"/manifest\.json$", 1, "after", 1),  # the ingest's: killed between ingest and the sample stages
    (r"/chunks/", 2, "before", 2),
    (r"/_progress/chunk/", 2, "after", 1),  # killed between two stages of one shard's job
    (r"/ids/", 1, "after", 2),
    (r"/_progress/ids/", 2, "before", 1),
    (r"/vln/", 1, "before", 1),
    (r"/_progress/vln/", 1, "after", 2),
]
RAY_POINTS = [
    (r"/rejects\.jsonl$", 1, "before", 2),  # the driver, once every ingest task is done
    (r"/chunks/", 2, "before", 2),  # a Ray worker (a task racing it is killed at its commit)
    (r"/_progress/ids/", 1, "main", 2),  # a worker kills only the driver; Ray must stop the rest
    (r"/vln/", 2, "after", 2),
]


def _pipeline(tmp: Path) -> Path:
    lines = [navida_line(f"e{i}", f"v{i}", [1, 2, 1, 3, 0], f"walk to room {i}") for i in range(6)]
    lines.append(navida_line("bad", "missing", [1, 0]))
    write_navida(tmp / "in", lines, {f"v{i}": 5 for i in range(6)})
    p = tmp / "in" / "p.toml"
    p.write_text('[ingest]\nsource = "navida"\nannotations = "annotations.jsonl"\nimages = "images"\n'
                 'max_reject_fraction = 0.5\n[ingest.shards]\nmax_episodes = 2\n'
                 '[chunk]\nseed = 5\n[ids]\nembed_images = true\n[vln]\nhistory = 4\n')
    return p


def _run_processes(main: int) -> list[str]:
    """Live processes started by the run whose main process is ``main`` (they inherit its marker)."""
    mark = f"NAVIDA_TEST_KILL_MAIN={main}\0".encode()
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                env = Path(f"/proc/{d}/environ").read_bytes()
                cmd = Path(f"/proc/{d}/cmdline").read_bytes()
            except OSError:
                continue
            if mark in env:
                out.append(d + " " + cmd.replace(b"\0", b" ").decode(errors="replace").strip())
    return out


def _run(tmp: Path, pipeline: Path, out: Path, workers: int, point: tuple[str, int, str, int] | None = None,
         engine: str = "local") -> tuple[int, str, list[str]]:
    """One build (killed at ``point``): its exit status, output, and the kill log."""
    kills = tmp / f"kill-{time.monotonic_ns()}"
    kills.mkdir()
    env = {**os.environ, "NAVIDA_NO_PROGRESS": "1", "PYTHONPATH": os.pathsep.join([str(HOOK), str(REPO)])}
    env.pop("NAVIDA_TEST_KILL_MAIN", None)
    if point:
        pattern, k, when, _ = point
        env["NAVIDA_TEST_KILL"] = f"{shards.__name__}|{pattern}|{k}|{when}|{kills}"
    log = kills / "output"
    with open(log, "w") as f:
        p = subprocess.Popen([sys.executable, "-m", "navida_data", "build", str(pipeline), "--out", str(out),
                              "--workers", str(workers), "--engine", engine],
                             stdout=f, stderr=subprocess.STDOUT, env=env, cwd=tmp)
        try:
            rc = p.wait(timeout=300)
        except subprocess.TimeoutExpired:
            p.kill()
            raise
    # nothing of a killed run may go on writing: pool workers die with the main process, Ray stops the
    # driver's workers, raylet and GCS (fate sharing); give them a few seconds
    deadline = time.monotonic() + 20
    while (left := _run_processes(p.pid)) and time.monotonic() < deadline:
        time.sleep(0.2)
    for line in left:
        os.kill(int(line.split()[0]), signal.SIGKILL)
    assert not left, f"processes outlived the killed build: {left}"
    claims = (kills / "log").read_text().splitlines() if (kills / "log").exists() else []
    return rc, log.read_text(), claims


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.relative_to(root).parts[0] != "_progress" and p.name != ".navida-data.lock"}


def _no_partial_file(root: Path) -> None:
    """Every file under a final name is whole: Parquet footers read, JSON parses."""
    for p in root.rglob("*"):
        if not p.is_file() or ".tmp-" in p.name:
            continue
        if p.suffix == ".parquet":
            pq.read_metadata(p)
        elif p.suffix == ".json":
            json.loads(p.read_text())
        elif p.suffix == ".jsonl":
            for line in p.read_text().splitlines():
                json.loads(line)


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, bytes]]:
    """The pipeline and its uninterrupted build on the local engine (every engine gives the same bytes)."""
    tmp = tmp_path_factory.mktemp("resume")
    pipeline = _pipeline(tmp)
    rc, output, _ = _run(tmp, pipeline, tmp / "ref", 2)
    assert rc == 0, output
    want = _tree(tmp / "ref")
    assert {k.split("/")[0] for k in want} >= {"trajectories", "frames", "chunks", "ids", "vln", "rejects.jsonl"}
    return pipeline, want


def _kill_and_resume(tmp: Path, reference: tuple[Path, dict[str, bytes]], points: list[tuple[str, int, str, int]],
                     engine: str) -> None:
    pipeline, want = reference
    out = tmp / "out"
    for point in points:  # each run resumes what the runs before it left
        rc, output, claims = _run(tmp, pipeline, out, point[3], point, engine)
        assert rc == -signal.SIGKILL, (point, rc, claims, output[-3000:])
        assert any(c.startswith("kill ") for c in claims), (point, claims)
        _no_partial_file(out)
        if point[2] == "before":
            assert any(".tmp-" in p.name for p in out.rglob("*")), f"no temporary file at {point}"
    rc, output, _ = _run(tmp, pipeline, out, 2, None, engine)
    assert rc == 0, output
    assert not [p for p in out.rglob("*") if ".tmp-" in p.name]
    assert _tree(out) == want


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_build_killed_at_eleven_points_over_every_stage_resumes_to_identical_bytes(tmp_path, reference):
    _kill_and_resume(tmp_path, reference, POINTS, "local")


@pytest.mark.slow
@pytest.mark.ray
@pytest.mark.timeout(600)
def test_ray_build_killed_in_driver_and_workers_resumes_to_identical_bytes(tmp_path, reference):
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'navida-data[ray]')")
    _kill_and_resume(tmp_path, reference, RAY_POINTS, "ray")
