"""Owning a dataset directory: recognise it, lock it, overwrite only what it owns.

Rules (the README's "Safety" section states them for users):

* A dataset directory is recognised by its ``manifest.json`` (written by navida-data, with its
  ``format_version``). A writing command claims a new or empty directory by writing an empty
  manifest before anything else, so even an ingest interrupted before its first shard leaves a
  directory that is recognisably a dataset.
* A non-empty directory that is not a dataset is refused, with or without ``--overwrite``: the
  files in it are the user's.
* ``--overwrite`` removes only what a dataset owns (:data:`navida_data.storage.layout.OWNED`: its tables,
  manifest, card, rejects, progress records and their temporary files; never the lock), and refuses,
  naming the directory and the entries, when the directory holds anything else. This module checks
  and locks; the removal is ingest's, by the stage runner's one clearing rule
  (:func:`navida_data.stages.runner.clear_stale` with the ingest replaced: every stage, whether the
  manifest records it or only its files are on disk, and the card and rejects).
* Every command that writes holds one exclusive ``fcntl.flock`` lock on ``DIR/.navida-data.lock``
  for its whole run. The kernel releases it when the process exits, however it exits (a SIGKILL
  leaves no stale lock). A second writer fails at once, naming the holder's pid and command.
  Readers (``stats``, ``validate``, ``inspect``, ``load_dataset``) take no lock.
* Taking the lock removes the temporary files (``*.tmp-<pid>``) that an interrupted writer can
  leave anywhere in the dataset: nobody else can be writing them.

The lock is re-entrant within one process (``build`` holds it around all its stages, and each
stage takes it again), and forked workers close their inherited copy, so only the process that
took the lock holds it.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from navida_data.errors import DatasetError
from navida_data.storage import layout, safefs

_held: dict[str, tuple[int, int]] = {}
"""Locks this process holds: resolved directory -> (file descriptor, depth)."""


def _close_inherited() -> None:  # pragma: no cover - runs in forked children
    for fd, _ in _held.values():
        try:
            os.close(fd)
        except OSError:
            pass
    _held.clear()


os.register_at_fork(after_in_child=_close_inherited)


def is_dataset(root: Path) -> bool:
    """Whether ``root`` holds a navida-data manifest (of any format version)."""
    p = root / layout.MANIFEST
    try:
        doc = json.loads(p.read_bytes())
    except (OSError, ValueError, RecursionError):
        return False
    return isinstance(doc, dict) and "format_version" in doc and doc.get("package", "navida-data") == "navida-data"


def is_damaged_dataset(root: Path) -> bool:
    """Whether ``root`` is a dataset whose manifest is not readable as one: its ``manifest.json``
    is there but broken, and the writer lock (which every writer leaves) is a file beside it, and
    nothing else in the directory is foreign. ``--overwrite`` may then rebuild it."""
    lock = root / layout.LOCK
    return ((root / layout.MANIFEST).is_file() and lock.is_file() and not lock.is_symlink()
            and not is_dataset(root) and not foreign_entries(root))


def foreign_entries(root: Path) -> list[str]:
    """Names in ``root`` that a dataset does not own (sorted)."""
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if not layout.is_owned(p.name))


def _listing(names: list[str], limit: int = 5) -> str:
    shown = ", ".join(names[:limit])
    return shown + (f" and {len(names) - limit} more" if len(names) > limit else "")


def check_out_dir(root: Path, overwrite: bool = False) -> None:
    """Refuse ``root`` as a dataset to write unless it is new, empty, or a dataset (see module doc)."""
    if root.exists() and not root.is_dir():
        raise DatasetError(f"{root} is not a directory; choose another --out")
    if is_damaged_dataset(root) and not overwrite:
        from navida_data.storage.manifest import load_manifest

        load_manifest(root)  # says what is wrong with it and how to recover
    if not root.exists() or is_dataset(root) or is_damaged_dataset(root):
        if overwrite and root.exists():
            foreign = foreign_entries(root)
            if foreign:
                raise DatasetError(f"{root}: --overwrite refused: the directory holds files that are not part of "
                                   f"the dataset ({_listing(foreign)}); move them away or choose another --out")
        return
    entries = sorted(p.name for p in root.iterdir() if p.name != layout.LOCK)
    if entries:
        raise DatasetError(f"{root} is not empty and is not a navida-data dataset (no {layout.MANIFEST}; it holds "
                           f"{_listing(entries)}); refusing to write into it"
                           f"{', also with --overwrite' if overwrite else ''}: choose a new or empty directory")


def remove_stale_tmp_all(root: Path) -> int:
    """Delete every temporary file a navida-data writer can leave in ``root``; returns how many."""
    n = 0
    dirs = [root, *(root / t for t in layout.TABLES)]
    progress = root / layout.PROGRESS_DIR
    if progress.is_dir():
        dirs += [d for d in progress.iterdir() if d.is_dir() and not d.is_symlink()]
    for d in dirs:
        if not d.is_dir():
            continue
        for p in d.glob("*.tmp-*"):
            if layout.TMP_RE.search(p.name) and (d != root or layout.is_owned(p.name)) and not p.is_dir():
                safefs.unlink(p)  # a link under a temporary name: the link itself
                n += 1
    return n


def _holder(fd: int) -> str:
    try:
        raw = os.pread(fd, 4096, 0)
        info = json.loads(raw.decode())
        return f"pid {info['pid']} ({info['command']})"
    except (OSError, ValueError, KeyError, TypeError):
        return "another process"


def _command() -> str:
    argv = list(sys.argv) or ["python"]
    argv[0] = os.path.basename(argv[0])
    return " ".join(argv)


@contextmanager
def dataset_lock(root: Path) -> Iterator[None]:
    """Hold the exclusive writer lock of the dataset directory ``root`` (created if missing)."""
    safefs.make_root(root)
    key = str(root.resolve())
    if key in _held:
        fd, depth = _held[key]
        _held[key] = (fd, depth + 1)
        try:
            yield
        finally:
            fd, depth = _held[key]
            _held[key] = (fd, depth - 1)
        return
    fd = safefs.open_lock(root / layout.LOCK)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as e:
        holder = _holder(fd)
        os.close(fd)
        if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            raise DatasetError(f"{root} is locked by {holder}, which is writing this dataset; wait for it to "
                               f"finish or choose another directory") from None
        raise
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps({"pid": os.getpid(), "command": _command()}) + "\n").encode(), 0)
        _held[key] = (fd, 1)
        safefs.check_owned_entries(root)  # before anything is deleted or written: no link is followed
        remove_stale_tmp_all(root)
        yield
    finally:
        _held.pop(key, None)
        try:
            os.ftruncate(fd, 0)  # a finished dataset's lock file is empty: the directory stays deterministic
        finally:
            os.close(fd)  # releases the flock


@contextmanager
def writing(root: Path, overwrite: bool = False) -> Iterator[None]:
    """Check, lock and claim ``root`` for a command that writes it; ``overwrite`` accepts a dataset
    of another input or a damaged manifest (whose stages the ingest then clears, see the module
    doc). Everything the command writes happens inside this context."""
    from navida_data.storage.manifest import new_manifest
    from navida_data.storage.shards import write_json_atomic

    check_out_dir(root, overwrite)
    with dataset_lock(root):
        check_out_dir(root, overwrite)  # again under the lock: another writer may have just claimed it
        if not is_dataset(root):
            write_json_atomic(root / layout.MANIFEST, new_manifest())
        yield
