"""Owning a dataset directory: overwrite rules, refusing foreign directories, the writer lock,
re-ingest leaving downstream stages alone, sha256 on resume and temporary-file cleanup."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from navida_data.cli.main import app
from navida_data.errors import DatasetError
from navida_data.sources.synthetic import SyntheticConfig, SyntheticSource
from navida_data.stages.ingest import IngestConfig, run_ingest
from navida_data.storage import layout
from navida_data.storage.dataset_dir import dataset_lock, is_dataset
from navida_data.storage.manifest import load_manifest
from tests.conftest import build_synthetic

runner = CliRunner()
CLI = [sys.executable, "-m", "navida_data"]
ENV = {**os.environ, "NAVIDA_NO_PROGRESS": "1", "COLUMNS": "200"}


def cli(*args: object) -> tuple[int, str]:
    res = runner.invoke(app, [str(a) for a in args])
    msg = res.output + (f"{type(res.exception).__name__}: {res.exception}" if res.exception else "")
    return res.exit_code, msg


def all_files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def ingest(root: Path, seed: int = 0, episodes: int = 3, **kw: object) -> object:
    return run_ingest(SyntheticSource(SyntheticConfig(episodes=episodes, seed=seed, episodes_per_scene=3)), root,
                      IngestConfig(max_episodes=kw.pop("max_episodes", 2)), **kw, engine=1)  # type: ignore[arg-type]


# --- item 1: --overwrite removes only what a dataset owns -----------------------------------------

def test_overwrite_refuses_a_directory_with_user_files(tmp_path):
    u = tmp_path / "u"
    u.mkdir()
    (u / "thesis.tex").write_text("x")
    code, out = cli("ingest", "synthetic", "--episodes", 1, "--out", u, "--overwrite", "--workers", 1)
    assert code == 1 and "not a navida-data dataset" in out and str(u) in out and "thesis.tex" in out
    assert (u / "thesis.tex").read_text() == "x" and sorted(os.listdir(u)) == ["thesis.tex"]


def test_build_overwrite_never_deletes_the_pipeline_file(tmp_path):
    d = tmp_path / "d"
    ingest(d, episodes=1)
    p = d / "p.toml"
    p.write_text('[ingest]\nsource = "synthetic"\nepisodes = 1\n[chunk]\n')
    code, out = cli("build", p, "--out", d, "--overwrite", "--workers", 1)
    assert code == 1 and "--overwrite refused" in out and "p.toml" in out and str(d) in out
    assert p.exists() and load_manifest(d)["stages"]["ingest"]["complete"]


def test_overwrite_replaces_only_owned_entries(tmp_path):
    d = tmp_path / "d"
    build_synthetic(d, episodes=2, shard_episodes=1)
    ingest(d, seed=5, episodes=1, overwrite=True)
    m = load_manifest(d)
    assert set(m["stages"]) == {"ingest"} and m["stages"]["ingest"]["source"]["seed"] == 5
    assert not (d / "chunks").exists() and not (d / "ids").exists()
    assert sorted(os.listdir(d)) == sorted([layout.LOCK, layout.MANIFEST, layout.CARD, layout.REJECTS,
                                            layout.PROGRESS_DIR, "trajectories", "frames"])


# --- item 2: a non-empty directory that is not a dataset is refused ----------------------------------

def test_non_empty_non_dataset_out_is_refused(tmp_path):
    u = tmp_path / "u"
    u.mkdir()
    (u / "README.md").write_text("my readme")
    (u / "rejects.jsonl").write_text("mine\n")
    with pytest.raises(DatasetError, match=r"is not empty and is not a navida-data dataset.*README.md"):
        ingest(u)
    assert (u / "README.md").read_text() == "my readme" and (u / "rejects.jsonl").read_text() == "mine\n"
    assert sorted(os.listdir(u)) == ["README.md", "rejects.jsonl"]  # not even a lock file was left


def test_new_and_empty_directories_are_claimed_as_datasets(tmp_path):
    e = tmp_path / "empty"
    e.mkdir()
    ingest(e, episodes=1)
    assert is_dataset(e)
    assert not is_dataset(tmp_path)


# --- item 3: one writer at a time, with real processes -------------------------------------------------

def _wait_for_lock_holder(d: Path, pid: int, proc: subprocess.Popen[str], timeout: float = 60.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        try:
            if json.loads((d / layout.LOCK).read_text() or "{}").get("pid") == pid:
                return
        except (OSError, ValueError):
            pass
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError("the first writer never took the lock")


@pytest.mark.timeout(120)
def test_a_second_writer_fails_at_once_naming_the_holder(tmp_path):
    d = tmp_path / "d"
    a = subprocess.Popen([*CLI, "ingest", "synthetic", "--episodes", "40", "--seed", "0", "--out", str(d),
                          "--workers", "1"], env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for_lock_holder(d, a.pid, a)
        t0 = time.monotonic()
        b = subprocess.run([*CLI, "ingest", "synthetic", "--episodes", "40", "--seed", "1", "--out", str(d),
                            "--workers", "1"], env=ENV, capture_output=True, text=True, timeout=60)
        assert b.returncode == 1, b.stderr
        assert f"locked by pid {a.pid}" in b.stderr and "ingest synthetic --episodes 40 --seed 0" in b.stderr
        assert "Traceback" not in b.stderr and time.monotonic() - t0 < 30
        c = subprocess.run([*CLI, "chunk", str(d), "--workers", "1"], env=ENV, capture_output=True, text=True,
                           timeout=60)
        assert c.returncode == 1 and f"locked by pid {a.pid}" in c.stderr
        assert a.poll() is None  # the holder was not disturbed
        # readers take no lock
        assert json.loads((d / layout.MANIFEST).read_text())["package"] == "navida-data"
    finally:
        a.send_signal(signal.SIGKILL)
        a.wait()
    # the kernel released the killed holder's lock: no stale lock, the next writer goes ahead
    with dataset_lock(d):
        pass
    assert not list(d.rglob("*.tmp-*"))  # and taking it cleaned what the killed writer left


def test_lock_blocks_other_processes_but_not_readers(tmp_path, synth_dataset):
    d = tmp_path / "d"
    shutil.copytree(synth_dataset, d)
    with dataset_lock(d):
        with dataset_lock(d):  # re-entrant in one process (build holds it around its stages)
            pass
        w = subprocess.run([*CLI, "build-ids", str(d), "--workers", "1"], env=ENV, capture_output=True,
                           text=True, timeout=60)
        assert w.returncode == 1 and f"locked by pid {os.getpid()}" in w.stderr, w.stderr
        r = subprocess.run([*CLI, "validate", str(d)], env=ENV, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stdout + r.stderr
    assert (d / layout.LOCK).read_bytes() == b""  # released, and the finished lock file is empty


# --- item 4: re-ingest leaves downstream stages alone --------------------------------------------------

def test_reingest_with_the_same_key_touches_nothing_downstream(tmp_path):
    d = build_synthetic(tmp_path / "d", episodes=2, shard_episodes=1)
    before = all_files(d)
    res = run_ingest(SyntheticSource(SyntheticConfig(episodes=2, seed=0, episodes_per_scene=3)), d,
                     IngestConfig(max_episodes=1), engine=1)
    assert res.resumed_shards == 2
    assert all_files(d) == before
    assert set(load_manifest(d)["stages"]) == {"ingest", "chunk", "ids", "vln"}


def test_reingest_with_another_key_names_the_change_and_the_stages(tmp_path):
    d = build_synthetic(tmp_path / "d", episodes=2, shard_episodes=1)
    before = all_files(d)
    with pytest.raises(DatasetError, match=r"source\.seed 0 -> 1.*removes its stages ingest, chunk, ids, vln.*"
                                           r"--overwrite"):
        run_ingest(SyntheticSource(SyntheticConfig(episodes=2, seed=1, episodes_per_scene=3)), d,
                   IngestConfig(max_episodes=1), engine=1)
    assert all_files(d) == before


# --- item 5: resume checks the sha256 of every shard it keeps ------------------------------------------

def _flip_byte(p: Path) -> None:
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0xFF
    p.write_bytes(bytes(data))


def test_resume_rebuilds_a_same_size_corrupted_shard(tmp_path):
    ref = build_synthetic(tmp_path / "ref", episodes=2, shard_episodes=1)
    d = tmp_path / "d"
    shutil.copytree(ref, d)
    _flip_byte(d / "frames" / "shard-00001-000.parquet")
    _flip_byte(d / "chunks" / "shard-00000-000.parquet")
    res = run_ingest(SyntheticSource(SyntheticConfig(episodes=2, seed=0, episodes_per_scene=3)), d,
                     IngestConfig(max_episodes=1), engine=1)
    assert res.resumed_shards == 1  # shard 1 was rebuilt, not trusted
    from navida_data.core.hpac import HPACConfig
    from navida_data.stages.chunk import run_chunk

    assert run_chunk(d, HPACConfig(seed=0), 1)["resumed_shards"] == 1
    assert all_files(d) == all_files(ref)


# --- item 13: every temporary file the project can leave is removed -------------------------------------

def test_resume_removes_every_temporary_file(tmp_path):
    d = tmp_path / "d"
    ingest(d)
    tmps = [d / "manifest.json.tmp-123", d / "rejects.jsonl.tmp-4", d / "README.md.tmp-5",
            d / layout.PROGRESS_DIR / "ingest" / "shard-00000.json.tmp-6",
            d / "frames" / "shard-00000-000.parquet.tmp-7"]
    for p in tmps:
        p.write_bytes(b"partial")
    mine = d / "notes.tmp-1"
    mine.write_text("the user's")
    ingest(d)
    assert [p for p in tmps if p.exists()] == []
    assert mine.read_text() == "the user's"
