"""The local engine: an ordered, bounded parallel map with a rich progress bar.

Results come back in input order whatever the number of workers, and at most ``4 * workers``
items are in flight, so memory stays bounded however long the input is.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from typing import TypeVar

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

T = TypeVar("T")
R = TypeVar("R")

console = Console(stderr=True)


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


def _init_worker() -> None:
    try:
        import cv2

        cv2.setNumThreads(1)
    except ImportError:  # pragma: no cover
        pass


def progress(desc: str) -> Progress:
    return Progress(TextColumn(f"[bold]{desc}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    TimeRemainingColumn(), console=console, transient=False,
                    disable=os.environ.get("NAVIDA_NO_PROGRESS") == "1")


def ordered_map(fn: Callable[[T], R], items: Iterable[T], workers: int = 1) -> Iterator[R]:
    """``map(fn, items)`` on ``workers`` processes, in order, with bounded look-ahead."""
    if workers <= 1:
        _init_worker()
        for x in items:
            yield fn(x)
        return
    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context("spawn")
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker) as pool:
        window: deque[Future[R]] = deque()
        it = iter(items)
        try:
            for item in it:
                window.append(pool.submit(fn, item))
                if len(window) >= 4 * workers:
                    yield window.popleft().result()
            while window:
                yield window.popleft().result()
        finally:
            for f in window:
                f.cancel()


def tracked(results: Iterable[R], desc: str, total: int | None) -> Iterator[R]:
    """Yield from ``results`` while a progress bar counts them."""
    with progress(desc) as bar:
        task = bar.add_task(desc, total=total)
        for r in results:
            yield r
            bar.advance(task)
