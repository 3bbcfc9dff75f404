"""Engines: where a stage's per-shard jobs run.

An :class:`Engine` has one method, :meth:`Engine.map`: apply a picklable job function to jobs
and yield the results in job order. Two implementations:

- :class:`LocalEngine`: a process pool on this machine with a bounded look-ahead (at most
  ``4 * workers`` jobs in flight, so memory stays bounded however many jobs there are). Its
  workers exit when the main process dies, even by SIGKILL, and an error in a job stops the
  pool cleanly.
- :class:`RayEngine`: one Ray task per job, on a local Ray or a cluster (``RAY_ADDRESS``).
  ``ray`` is imported only here, only when that engine is made (``pip install 'navida-data[ray]'``).

Every stage takes its engine from :func:`make_engine` (``--engine``, ``--workers``, the pipeline's
``[engine]`` table). Jobs write their own shard files (temporary name, then rename) and return small
records, so a job that runs twice (a Ray retry after a node died) is harmless.
"""

from __future__ import annotations

import gc
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Generator, Iterable, Iterator, Sized
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from functools import cache
from typing import TYPE_CHECKING, Any, Protocol, TypeVar

from navida_data.errors import ConfigError, WorkerDied

if TYPE_CHECKING:
    from rich.console import Console
    from rich.progress import Progress

T = TypeVar("T")
R = TypeVar("R")

ENGINES = ("local", "ray")


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


class Engine(Protocol):
    """Runs jobs; ``map(fn, jobs)`` yields ``fn(job)`` for each job, in job order."""

    name: str

    def map(self, fn: Callable[[T], R], jobs: Iterable[T]) -> Iterator[R]: ...


@dataclass(frozen=True)
class EngineConfig:
    """kind: ``local`` (process pool) or ``ray``; workers: parallel jobs (0: one per core here, or
    every CPU of the Ray cluster); address: the Ray cluster to join (default ``RAY_ADDRESS``, else a
    local Ray is started)."""

    kind: str = "local"
    workers: int = 0
    address: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in ENGINES:
            raise ConfigError(f"engine must be one of {', '.join(ENGINES)}, got {self.kind!r}")
        if self.workers < 0:
            raise ConfigError(f"workers must be >= 0, got {self.workers}")


EngineLike = Engine | EngineConfig | int | None
"""An engine, its config, or a number of local workers (0 or None: one per core)."""


def make_engine(cfg: EngineLike = None) -> Engine:
    """The engine for ``cfg``: an :class:`EngineConfig`, an engine (returned as is), or a number
    of local workers (0 or None: one per core)."""
    if cfg is None or isinstance(cfg, int):
        return LocalEngine(cfg or 0)
    if isinstance(cfg, EngineConfig):
        if cfg.kind == "ray":
            return RayEngine(cfg.workers, cfg.address)
        return LocalEngine(cfg.workers)
    return cfg


def _watch_parent(parent: int) -> None:
    while True:
        if os.getppid() != parent:
            os._exit(1)
        time.sleep(0.5)


_slots: Any = None
"""In a pool worker: the pool's shared array of (worker pid, index of the job it runs) pairs, so the
main process can say which job a worker that died was running."""


def _worker_init(parent: int, slots: Any = None) -> None:
    """Make a pool worker die with its parent: PR_SET_PDEATHSIG where Linux has it, and a thread
    that watches the parent pid everywhere (also covers a parent that died before prctl)."""
    global _slots
    _slots = slots
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        pass
    if os.getppid() != parent:
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True, name="navida-parent-watch").start()


def _tracked_call(fn: Callable[[T], R], index: int, job: T) -> R:
    """``fn(job)`` in a pool worker, after noting in the shared slots that this worker runs job ``index``."""
    s = _slots
    if s is not None:
        pid = os.getpid()
        with s.get_lock():
            for i in range(0, len(s), 2):
                if s[i] in (0, pid):
                    s[i], s[i + 1] = pid, index
                    break
    return fn(job)


def describe_job(job: Any) -> str:
    """A job as an error names it: ``shard 3 of stage chunk`` (any job with ``shard``/``stage``)."""
    shard, stage = getattr(job, "shard", None), getattr(job, "stage", None)
    if shard is None:
        return "a job"
    return f"shard {shard}" + (f" of stage {stage}" if stage else "")


def _how(code: int | None) -> str:
    if code is None:
        return "it stopped answering"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}; SIGKILL is often the out-of-memory killer"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def _worker_died(procs: dict[int, Any], slots: Any, jobs: dict[int, Any]) -> WorkerDied:
    """The error that names the job of the worker that died first (the pool then stops the others
    with SIGTERM)."""
    for p in procs.values():
        p.join(5)
    codes = {pid: p.exitcode for pid, p in procs.items()}
    # a worker with a death code first: one still running (no code yet, e.g. slow to stop under load) is only
    # named when no worker has died for certain
    definite = [pid for pid, c in codes.items() if c is not None and c not in (0, -signal.SIGTERM)]
    dead = definite or [pid for pid, c in codes.items() if c is None] or list(codes)
    with slots.get_lock():
        running = {slots[i]: slots[i + 1] for i in range(0, len(slots), 2) if slots[i]}
    named = [(pid, running[pid]) for pid in dead if pid in running and running[pid] in jobs]
    if not named:
        return WorkerDied("one of " + ", ".join(describe_job(j) for j in jobs.values()), "unknown cause")
    pid, index = named[0]
    return WorkerDied(describe_job(jobs[index]), _how(codes[pid]))


def _submit(pool: ProcessPoolExecutor, fn: Callable[..., R], *args: Any) -> Future[R]:
    """``pool.submit``; the first submit forks the pool's workers, with the garbage collector's objects
    frozen for the fork (``gc.freeze``): a worker's collections then skip every object it inherited,
    instead of touching (and so copying) each of their pages; the parent unfreezes its own at once."""
    if getattr(pool, "_executor_manager_thread", True) is not None:  # its workers are forked already
        return pool.submit(fn, *args)
    gc.freeze()
    try:
        return pool.submit(fn, *args)
    finally:
        gc.unfreeze()


class LocalEngine:
    """A process pool on this machine (fork where available); ``workers <= 1`` runs in-process.

    Each :meth:`map` starts its pool and joins it before it returns, unless ``keep``: then a map that ends
    cleanly leaves the pool's workers running for the next map of the same size, until :meth:`close` (a
    build's ingest and its sample stages share warm workers: a fresh worker faults in each job's memory
    afresh, which ``benchmarks/`` 3e counts). Whoever keeps a pool closes it before releasing the dataset's
    lock: the workers inherit its descriptor."""

    name = "local"

    def __init__(self, workers: int = 0, keep: bool = False) -> None:
        self.workers = workers if workers > 0 else default_workers()
        self.keep = keep
        self._pool: tuple[ProcessPoolExecutor, Any, int] | None = None

    def map(self, fn: Callable[[T], R], jobs: Iterable[T]) -> Iterator[R]:
        n = min(self.workers, len(jobs)) if isinstance(jobs, Sized) else self.workers
        if n <= 1:
            return (fn(j) for j in jobs)
        return self._pool_map(fn, jobs, n)

    def close(self) -> None:
        """Join a kept pool's workers (nothing to do otherwise)."""
        if self._pool is not None:
            pool, self._pool = self._pool[0], None
            pool.shutdown(wait=True)

    def _acquire(self, n: int) -> tuple[ProcessPoolExecutor, Any]:
        if self._pool is not None and self._pool[2] == n:
            pool, slots, _ = self._pool
            with slots.get_lock():
                for i in range(len(slots)):
                    slots[i] = 0
            return pool, slots
        self.close()
        ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context("spawn")
        slots = ctx.Array("q", 4 * n)
        pool = ProcessPoolExecutor(n, mp_context=ctx, initializer=_worker_init, initargs=(os.getpid(), slots))
        if self.keep:
            self._pool = (pool, slots, n)
        return pool, slots

    def _pool_map(self, fn: Callable[[T], R], jobs: Iterable[T], n: int) -> Iterator[R]:
        pool, slots = self._acquire(n)
        window: deque[tuple[int, Future[R]]] = deque()
        in_flight: dict[int, T] = {}
        clean = False

        def result() -> R:
            index, fut = window.popleft()
            try:
                r = fut.result()
            except BrokenProcessPool:
                raise _worker_died(dict(getattr(pool, "_processes", None) or {}), slots, in_flight) from None
            del in_flight[index]
            return r

        try:
            for index, job in enumerate(jobs):
                in_flight[index] = job
                window.append((index, _submit(pool, _tracked_call, fn, index, job)))
                if len(window) >= 4 * n:
                    yield result()
            while window:
                yield result()
            clean = True
        finally:
            # on an error or an abandoned iterator: drop queued jobs, let running ones finish, and
            # join the pool here (not from a garbage-collector pass in another thread)
            for _, f in window:
                f.cancel()
            kept = self._pool is not None and self._pool[0] is pool
            if not (clean and kept):  # a kept pool stays up only after a clean map
                if kept:
                    self._pool = None
                pool.shutdown(wait=True, cancel_futures=not clean)


class RayEngine:
    """One Ray task per job, at most ``4 * parallelism`` in flight, results in job order.

    A task that dies with its node is retried by Ray (``max_retries``); a job writes its files
    under temporary names and renames them, so a retry is safe. An exception raised by a job is
    re-raised here as itself (not wrapped in Ray's error), so one-line errors stay one line.
    """

    name = "ray"

    def __init__(self, workers: int = 0, address: str | None = None, max_retries: int = 3) -> None:
        try:
            import ray
        except ImportError:
            raise ConfigError("--engine ray needs Ray: pip install 'navida-data[ray]'") from None
        self._ray = ray
        if not ray.is_initialized():
            address = address or os.environ.get("RAY_ADDRESS")
            kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                  "logging_level": "ERROR"}
            if address:
                ray.init(address=address, **kw)
            else:
                mark = _start_reaper()  # first: a kill during ray.init leaves nothing behind either
                try:
                    ray.init(num_cpus=workers or None, **kw)
                finally:
                    if mark:
                        os.environ.pop(mark, None)  # Ray's processes have it; later children need not
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.workers = min(workers, cpus) if workers > 0 else cpus
        self._call: Any = ray.remote(max_retries=max_retries)(_call)

    def map(self, fn: Callable[[T], R], jobs: Iterable[T]) -> Iterator[R]:
        ray = self._ray
        window: deque[Any] = deque()
        limit = 4 * max(self.workers, 1)
        try:
            for job in jobs:
                window.append(self._call.remote(fn, job))
                if len(window) >= limit:
                    yield self._get(window.popleft())
            while window:
                yield self._get(window.popleft())
        finally:
            # on an error or an abandoned iterator: cancel what is still in flight, then take every
            # result, so no failed task is left for Ray to print as an "Unhandled error" traceback
            for ref in window:
                ray.cancel(ref)
            for ref in window:
                try:
                    ray.get(ref)
                except Exception:  # noqa: BLE001 - a cancelled or failed task: already accounted for
                    pass

    def _get(self, ref: Any) -> Any:
        try:
            return self._ray.get(ref)
        except self._ray.exceptions.RayTaskError as e:
            cause = getattr(e, "cause", None)
            if isinstance(cause, BaseException):
                raise cause from None
            raise


def _call(fn: Callable[[T], R], job: T) -> R:
    return fn(job)


# Waits for the driver to exit (its stdin pipe closes, however the driver died), then SIGKILLs the
# processes of the local Ray that the driver started: those whose environment holds the driver's
# marker (GCS, raylet, workers inherit it, so they are found even when the driver died in the middle
# of ray.init) and every descendant of one. Descendants are tracked by parent pid while the driver
# lives (a scan a second), because Ray's dashboard and runtime-env agents overwrite the memory that
# /proc/PID/environ shows when they set their process title, and are orphaned once the raylet dies.
# A tracked pid is killed only while its start time is the one seen (no pid reuse). The kill goes
# on for at least two seconds and until none has been found for one (15 s at most).
_REAPER = r"""
import os, select, sys, time
mark = b"\0" + ("%s=%s" % (sys.argv[1], sys.argv[2])).encode() + b"\0"
me, known = os.getpid(), {}  # pid -> [start time, parent pid, ours]

def scan():
    live = set()
    for d in os.listdir("/proc"):
        if not d.isdigit() or int(d) == me:
            continue
        pid = int(d)
        try:
            with open("/proc/%d/stat" % pid, "rb") as f:
                rest = f.read().rsplit(b")", 1)[1].split()
            ppid, start = int(rest[1]), rest[19]  # fields 4 and 22 of stat(5)
        except (OSError, IndexError, ValueError):
            continue
        if rest[0] in (b"Z", b"X"):  # dead already: nothing to kill
            known.pop(pid, None)
            continue
        live.add(pid)
        k = known.get(pid)
        if k is None or k[0] != start:
            try:
                with open("/proc/%d/environ" % pid, "rb") as f:
                    ours = mark in b"\0" + f.read()
            except OSError:
                ours = False
            known[pid] = [start, ppid, ours]
    for pid in [p for p in known if p not in live]:
        del known[pid]
    grew = True
    while grew:  # a child of one of ours is ours, whatever the order /proc lists them in
        grew = False
        for k in known.values():
            if not k[2] and k[1] in known and known[k[1]][2]:
                k[2] = grew = True

while not (select.select([0], [], [], 1.0)[0] and not os.read(0, 1)):
    scan()
start = quiet = time.monotonic()
while time.monotonic() - start < 2.0 or (time.monotonic() - quiet < 1.0 and time.monotonic() - start < 15.0):
    scan()
    for pid, k in list(known.items()):
        if k[2]:
            try:
                os.kill(pid, 9)
                quiet = time.monotonic()
            except OSError:
                pass
    time.sleep(0.2)
"""

REAPER_MARK = "NAVIDA_RAY_DRIVER"
"""The environment variable whose value marks the processes of a local Ray this process started."""

_reapers: list[subprocess.Popen[bytes]] = []  # held for the life of the process: the pipe closes at its exit


def _start_reaper() -> str | None:
    """Before a local Ray is started: a small process that stops every process of that Ray when this
    process exits, even by SIGKILL and even during start-up (Ray's own fate sharing stops the raylet
    and the GCS at once, and its workers within about a second, but not its node agents). Sets the
    marker in this process's environment for ``ray.init`` to pass on; returns the variable to
    remove after start-up, or None where there is no ``/proc`` (not Linux)."""
    if not os.path.isdir("/proc/self"):  # pragma: no cover - not Linux
        return None
    value = f"{os.getpid()}-{time.time_ns()}"
    env = {k: v for k, v in os.environ.items() if k != REAPER_MARK}
    _reapers.append(subprocess.Popen([sys.executable, "-c", _REAPER, REAPER_MARK, value], stdin=subprocess.PIPE,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
                                     start_new_session=True))
    os.environ[REAPER_MARK] = value
    return REAPER_MARK


def ordered_map(fn: Callable[[T], R], items: Iterable[T], workers: int = 1) -> Iterator[R]:
    """``map(fn, items)`` on ``workers`` local processes, in order, with bounded look-ahead."""
    return LocalEngine(max(workers, 1)).map(fn, items)


@cache
def stderr_console() -> Console:
    """The console of progress bars (stderr); rich is imported on first use."""
    from rich.console import Console

    return Console(stderr=True)


def __getattr__(name: str) -> Any:
    if name == "console":
        return stderr_console()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def progress_enabled() -> bool:
    return os.environ.get("NAVIDA_NO_PROGRESS") != "1"


def progress(desc: str) -> Progress:
    from rich import progress as rp

    return rp.Progress(rp.TextColumn(f"[bold]{desc}"), rp.BarColumn(), rp.MofNCompleteColumn(), rp.TimeElapsedColumn(),
                       rp.TimeRemainingColumn(), console=stderr_console(), transient=False,
                       disable=not progress_enabled())


def tracked(results: Iterable[R], desc: str, total: int | None) -> Generator[R, None, None]:
    """Yield from ``results`` while a progress bar counts them; closes ``results`` when done or
    abandoned, so a pool behind it is shut down at once and in this thread."""
    try:
        if not progress_enabled():  # no bar: rich is not imported
            yield from results
            return
        with progress(desc) as bar:
            task = bar.add_task(desc, total=total)
            for r in results:
                yield r
                bar.advance(task)
    finally:
        close = getattr(results, "close", None)
        if close is not None:
            close()
