"""Resume: a real ``navida-data build`` process SIGKILLed at points spread over every stage (ingest
included), before and after atomic renames, on one and two workers, resumes to the same bytes as an
uninterrupted build; no partial file is ever visible under its final name; no temporary file is left."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from tests.fixtures import navida_line, write_navida

# the CLI's entry point, with shards._commit (every atomic rename goes through it) wrapped so the
# process SIGKILLs its main process (and itself, when it is a pool worker) at the named commit
WRAPPER = r"""
import os, re, signal, sys
import navida_data.storage.shards as shards

MAIN = os.getpid()
pattern, when = os.environ["NAVIDA_TEST_KILL_AT"].split("|")
orig = shards._commit

def kill():
    os.kill(MAIN, signal.SIGKILL)
    os.kill(os.getpid(), signal.SIGKILL)

def commit(tmp, path):
    hit = re.search(pattern, str(path)) is not None
    if hit and when == "before":
        kill()
    orig(tmp, path)
    if hit and when == "after":
        kill()

shards._commit = commit
from navida_data.cli.main import main
sys.argv = ["navida-data", *sys.argv[1:]]
main()
"""

# (file pattern, before/after its rename, workers): >= 2 points in each stage. Each run resumes what
# the runs before it left; a two-worker run (shards in parallel) is followed by a point in a later
# stage, so every point is reached whatever order the workers finished in.
POINTS = [
    (r"/frames/shard-00000-000\.parquet$", "before", 1),
    (r"/_progress/ingest/shard-00001\.json$", "after", 1),
    (r"/trajectories/shard-00002-000\.parquet$", "after", 1),
    (r"/rejects\.jsonl$", "after", 1),
    (r"/chunks/shard-00001-000\.parquet$", "before", 1),
    (r"/_progress/chunk/shard-00002\.json$", "after", 2),
    (r"/ids/shard-00000-000\.parquet$", "after", 1),
    (r"/_progress/ids/shard-00002\.json$", "before", 2),
    (r"/vln/shard-00001-000\.parquet$", "before", 1),
    (r"/vln/shard-00002-000\.parquet$", "after", 2),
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


def _run(pipeline: Path, out: Path, workers: int, kill: str | None) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "NAVIDA_NO_PROGRESS": "1", "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    if kill:
        env["NAVIDA_TEST_KILL_AT"] = kill
    args = ["-c", WRAPPER] if kill else ["-m", "navida_data"]
    return subprocess.run([sys.executable, *args, "build", str(pipeline), "--out", str(out), "--workers",
                           str(workers)], capture_output=True, text=True, timeout=300, env=env)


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


@pytest.mark.timeout(600)
def test_build_killed_at_ten_points_over_every_stage_resumes_to_identical_bytes(tmp_path):
    pipeline = _pipeline(tmp_path)
    ref = tmp_path / "ref"
    r = _run(pipeline, ref, 2, None)
    assert r.returncode == 0, r.stderr
    want = _tree(ref)
    assert {k.split("/")[0] for k in want} >= {"trajectories", "frames", "chunks", "ids", "vln", "rejects.jsonl"}
    out = tmp_path / "out"
    for pattern, when, workers in POINTS:  # each run resumes what the runs before it left
        r = _run(pipeline, out, workers, f"{pattern}|{when}")
        assert r.returncode == -signal.SIGKILL, (pattern, r.returncode, r.stderr)
        _no_partial_file(out)
        if when == "before":
            assert any(".tmp-" in p.name for p in out.rglob("*")), f"no temporary file at {pattern}"
    r = _run(pipeline, out, 1, None)
    assert r.returncode == 0, r.stderr
    assert not [p for p in out.rglob("*") if ".tmp-" in p.name]
    assert _tree(out) == want
