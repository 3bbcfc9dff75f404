"""The engine seam: order, bounded look-ahead, clean shutdown on errors, workers dying with their
parent (issue 6 items 11 and 12), and the choice of engine from one place."""

import multiprocessing as mp
import os
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from navida_data.engine import EngineConfig, LocalEngine, make_engine
from navida_data.errors import ConfigError, InputError
from navida_data.sources.navida import NavidaConfig, NavidaSource
from navida_data.stages.ingest import IngestConfig, run_ingest
from tests.fixtures import navida_line, write_navida


def square(x: int) -> int:
    time.sleep(0.01 * (x % 3))  # finish out of order
    return x * x


def fail_at_3(x: int) -> int:
    if x == 3:
        raise InputError("f.jsonl", "bad on purpose", f"e{x}", kind="test")
    time.sleep(0.05)
    return x


def test_local_engine_keeps_job_order():
    assert list(LocalEngine(2).map(square, range(20))) == [x * x for x in range(20)]
    assert list(LocalEngine(1).map(square, range(5))) == [x * x for x in range(5)]


def test_local_engine_look_ahead_is_bounded():
    taken = []

    def jobs():
        for i in range(100):
            taken.append(i)
            yield i

    it = LocalEngine(2).map(square, jobs())
    assert next(it) == 0
    assert len(taken) <= 4 * 2 + 1
    it.close()


def test_a_failing_job_stops_the_pool_before_the_error_reaches_the_caller():
    with pytest.raises(InputError, match="bad on purpose"):
        for _ in LocalEngine(2).map(fail_at_3, range(40)):
            pass
    assert mp.active_children() == []


def pid_of(_: int) -> int:
    time.sleep(0.02)
    return os.getpid()


def test_a_kept_pool_serves_the_next_map_until_closed_and_an_error_drops_it():
    eng = LocalEngine(2, keep=True)
    first = set(eng.map(pid_of, range(6)))
    assert len(first) == 2 and os.getpid() not in first
    assert {p.pid for p in mp.active_children()} >= first            # still running between maps
    assert set(eng.map(pid_of, range(6))) == first                    # the same warm workers
    with pytest.raises(InputError, match="bad on purpose"):
        list(eng.map(fail_at_3, range(40)))
    assert mp.active_children() == []                                  # an error joins the kept pool too
    again = set(eng.map(pid_of, range(6)))
    assert again.isdisjoint(first)
    eng.close()
    assert mp.active_children() == []
    plain = LocalEngine(2)                                             # the default: joined after each map
    list(plain.map(pid_of, range(4)))
    assert mp.active_children() == []


def freeze_count(_: int) -> int:
    import gc

    time.sleep(0.02)
    return gc.get_freeze_count()


@pytest.mark.skipif("fork" not in mp.get_all_start_methods(), reason="workers are forked only where fork exists")
def test_pool_workers_are_forked_with_the_parents_objects_frozen_and_the_parent_is_unfrozen():
    import gc

    ballast = [[i] for i in range(10_000)]  # objects the garbage collector tracks, alive at the fork
    assert gc.get_freeze_count() == 0
    counts = list(LocalEngine(2).map(freeze_count, range(4)))
    assert min(counts) >= len(ballast)     # a worker's collections skip what it inherited
    assert gc.get_freeze_count() == 0      # the parent's objects are collectable again
    del ballast


def navida_input(root: Path, n: int = 12, bad: int = 5) -> NavidaSource:
    """A NaVIDA-layout input of ``n`` small episodes; episode ``bad`` has too few frames."""
    lines = [navida_line(f"e{i}", f"v{i}", [1, 2, 1, 0]) for i in range(n)]
    ann, images = write_navida(root, lines, {f"v{i}": 4 if i != bad else 1 for i in range(n)})
    return NavidaSource(NavidaConfig(ann, images))


def test_strict_ingest_on_two_workers_leaves_no_pool_behind(tmp_path):
    """issue 6 item 11: the pool is joined here, at once, not by a later garbage-collector pass
    (which, from the pool's own thread, printed 'cannot join current thread')."""
    with pytest.raises(InputError, match="episode e5"):
        run_ingest(navida_input(tmp_path / "in"), tmp_path / "d", IngestConfig(strict=True, max_episodes=2), engine=2)
    assert mp.active_children() == []


def test_strict_cli_on_two_workers_prints_one_line(tmp_path):
    src = navida_input(tmp_path / "in")
    r = subprocess.run([sys.executable, "-m", "navida_data", "ingest", "navida", "--annotations",
                        str(src.cfg.annotations), "--images", str(src.cfg.images), "--out", str(tmp_path / "out"),
                        "--strict", "--workers", "2", "--shard-episodes", "2"],
                       capture_output=True, text=True, timeout=120,
                       env={**os.environ, "NAVIDA_NO_PROGRESS": "1"})
    assert r.returncode == 1
    assert "Traceback" not in r.stderr and "RuntimeError" not in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    assert lines == [x for x in lines if x.startswith("navida-data:")]
    assert "episode e5" in r.stderr


def _children(pid: int) -> list[int]:
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                fields = (p / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(p.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc (Linux)")
def test_pool_workers_exit_when_the_main_process_is_killed(tmp_path):
    """issue 6 item 12: SIGKILL the main process while two workers are busy; they must go too."""
    script = textwrap.dedent("""
        import sys, time
        from navida_data.engine import ordered_map

        def slow(x):
            time.sleep(60)
            return x

        print("ready", flush=True)
        for _ in ordered_map(slow, range(8), 2):
            pass
    """)
    p = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, cwd=tmp_path,
                         env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    try:
        assert p.stdout is not None and p.stdout.readline().strip() == "ready"
        deadline = time.monotonic() + 30
        kids: list[int] = []
        while time.monotonic() < deadline and len(kids) < 2:
            time.sleep(0.2)
            kids = _children(p.pid)
        assert len(kids) >= 2, "the pool did not start"
        time.sleep(0.5)
        os.kill(p.pid, signal.SIGKILL)
        p.wait(10)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and any(_alive(k) for k in kids):
            time.sleep(0.2)
        left = [k for k in kids if _alive(k)]
        for k in left:
            os.kill(k, signal.SIGKILL)
        assert left == [], f"workers {left} outlived their parent"
    finally:
        if p.poll() is None:
            p.kill()


def test_engine_config_is_checked_and_chosen_in_one_place():
    assert isinstance(make_engine(None), LocalEngine)
    assert make_engine(3).workers == 3
    assert make_engine(EngineConfig("local", 2)).workers == 2
    with pytest.raises(ConfigError, match="engine must be one of local, ray"):
        EngineConfig("spark")
    with pytest.raises(ConfigError, match="workers must be >= 0"):
        EngineConfig("local", -1)


def test_ray_engine_without_ray_says_how_to_install(monkeypatch):
    import builtins

    real = builtins.__import__

    def no_ray(name, *a, **k):
        if name == "ray":
            raise ImportError("no ray")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(ConfigError, match=r"pip install 'navida-data\[ray\]'"):
        make_engine(EngineConfig("ray"))


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.relative_to(root).parts[0] != "_progress"}


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'navida-data[ray]')")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.mark.slow
@pytest.mark.ray
def test_ray_engine_gives_the_same_bytes_as_one_and_two_local_workers(tmp_path, local_ray):
    """Determinism: shards, rejects.jsonl, manifest and card identical on 1 and 2 local workers and Ray,
    every stage with and without embedded images."""
    from navida_data.core.hpac import HPACConfig
    from navida_data.stages.chunk import run_chunk
    from navida_data.stages.ids import IDSConfig, run_build_ids
    from navida_data.stages.vln import VLNConfig, run_build_vln

    src = navida_input(tmp_path / "in", n=7, bad=2)
    trees = []
    for name, cfg in (("one", EngineConfig("local", 1)), ("two", EngineConfig("local", 2)),
                      ("ray", EngineConfig("ray", 2))):
        eng, d = make_engine(cfg), tmp_path / name
        run_ingest(src, d, IngestConfig(max_episodes=2, max_reject_fraction=0.5), engine=eng)
        run_chunk(d, HPACConfig(seed=3), eng)
        run_build_ids(d, IDSConfig(embed_images=True), eng)
        run_build_vln(d, VLNConfig(), eng)
        trees.append(_tree(d))
    assert trees[0].keys() == trees[1].keys() == trees[2].keys()
    assert "frames/shard-00003-000.parquet" in trees[0] and trees[0]["rejects.jsonl"].count(b"\n") == 1
    assert trees[0] == trees[1] == trees[2]


@pytest.mark.slow
@pytest.mark.ray
def test_ray_engine_keeps_order_and_reraises_job_errors_as_themselves(local_ray):
    eng = make_engine(EngineConfig("ray", 2))
    assert list(eng.map(square, range(12))) == [x * x for x in range(12)]
    with pytest.raises(InputError, match="bad on purpose") as e:
        list(eng.map(fail_at_3, range(6)))
    assert type(e.value) is InputError
    assert str(e.value).count("\n") == 0


class _Proc:
    def __init__(self, exitcode: int | None) -> None:
        self.exitcode = exitcode

    def join(self, timeout: float | None = None) -> None:
        pass


def test_a_dead_worker_is_named_before_one_that_is_still_running():
    from navida_data.engine import _worker_died

    @dataclass
    class Job:
        shard: int
        stage: str = "chunk"

    slots = mp.Array("q", 4)
    slots[0], slots[1], slots[2], slots[3] = 101, 0, 102, 1          # pid 101 runs job 0, pid 102 job 1
    jobs = {0: Job(0), 1: Job(1)}
    for procs in ({101: _Proc(None), 102: _Proc(-signal.SIGKILL)}, {102: _Proc(-signal.SIGKILL), 101: _Proc(None)}):
        err = str(_worker_died(procs, slots, jobs))                   # the still-running one first or last
        assert "shard 1 of stage chunk" in err and "SIGKILL" in err
    err = str(_worker_died({101: _Proc(None), 102: _Proc(0)}, slots, jobs))
    assert "shard 0" in err and "stopped answering" in err            # no certain death: the silent one

