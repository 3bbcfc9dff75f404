"""What every source yields: episodes with their trajectory row and encoded frames.

A source is a small picklable object. ``iter_tasks`` lists cheap work descriptors in input
order (one per trajectory); ``load`` turns one into a :class:`Loaded` (on a worker process): the
trajectory's :class:`Episode` and the input episodes it rejected, each an
:class:`~navida_data.errors.InputError` naming the file, the line or episode, and what is wrong.
A source may also return a bare :class:`Episode` or raise an ``InputError`` for one input
episode. An *input episode* is one annotation record of the source (a JSONL line, a StreamVLN
entry, a VLN-CE episode); records that share a trajectory become one row with several
instructions, so frames are stored once; chunks and samples are still made per record (see
:mod:`navida_data.stages.chunk`).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterator
from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from navida_data.errors import InputError
from navida_data.storage.model import TrajectoryRow


@dataclass(frozen=True)
class Frame:
    step: int
    image: bytes
    format: str
    width: int
    height: int


@dataclass
class Episode:
    """One trajectory row (schema ``trajectories``) and its frames in step order."""

    row: TrajectoryRow
    frames: list[Frame] = field(default_factory=list)
    origin: str = ""
    """The input file the episode came from (named in errors)."""

    @property
    def episode_id(self) -> str:
        return str(self.row["episode_id"])


@dataclass
class Loaded:
    """What one task gave: the trajectory row (or None), the input episodes it rejected, and how
    many input episodes the task covered (accepted + rejected)."""

    episode: Episode | None
    rejects: list[InputError]
    entries: int


class Source(Protocol):
    name: str

    def config(self) -> dict[str, Any]: ...

    def fingerprints(self) -> dict[str, str]: ...

    def iter_tasks(self) -> Iterator[Any]: ...

    def count(self) -> int | None: ...

    def load(self, task: Any) -> Episode | Loaded: ...


def fingerprint_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return "sha256:" + h.hexdigest()


@dataclass(frozen=True)
class Group:
    """A task: the input episodes that share one trajectory (same frames and actions).
    ``positions``: (entry id, 0-based position of the entry among the episodes of its input file)."""

    row_id: str
    trajectory: str
    entries: tuple[Any, ...]
    positions: tuple[tuple[str, int], ...] = ()


@dataclass(frozen=True)
class Reject:
    """A task that is already known to be a rejected input episode (found while planning), at
    ``position`` (0-based) among the episodes of its input file."""

    error: InputError
    position: int | None = None


def input_position(task: Any, error: InputError, fallback: int) -> int:
    """The ``input_index`` of ``error``'s rejects.jsonl record: the 0-based position of its episode
    among the episodes (records) of its input file, as planned; ``fallback`` (the task's position in
    the source's order) for a source that plans no file positions (the synthetic world, robot logs)."""
    task = getattr(task, "inner", task)  # a mixture's task: its input's own
    if isinstance(task, Reject) and task.position is not None:
        return task.position
    if isinstance(task, Group):
        return dict(task.positions).get(str(error.episode), fallback)
    return fallback


def group_tasks(items: Iterator[tuple[str, str, Any, Any] | InputError]) -> list[Group | Reject]:
    """Plan tasks from (entry id, trajectory, signature, payload) items in input order.

    Entries with the same trajectory and signature (e.g. the same actions) form one group, placed
    where its first entry was; a repeated entry id becomes a :class:`Reject`. A trajectory with
    several signatures gets row ids ``t``, ``t#1``, ``t#2``...
    """
    out: list[Group | Reject] = []
    where: dict[tuple[str, Any], int] = {}
    per_traj: dict[str, int] = {}
    seen: dict[str, Any] = {}
    for pos, item in enumerate(items):  # one item per input episode, in file order
        if isinstance(item, InputError):
            out.append(Reject(item, pos))
            continue
        eid, traj, sig, payload = item
        if eid in seen:
            out.append(Reject(InputError(getattr(payload, "file", ""), f"duplicate episode id {eid!r} (first at "
                                         f"{seen[eid]})", eid, getattr(payload, "line", None), kind="duplicate"), pos))
            continue
        line = getattr(payload, "line", None)
        seen[eid] = f"line {line}" if line is not None else "an earlier record"
        key = (traj, sig)
        if key in where:
            g = out[where[key]]
            assert isinstance(g, Group)
            out[where[key]] = Group(g.row_id, g.trajectory, g.entries + (payload,), g.positions + ((eid, pos),))
            continue
        k = per_traj.get(traj, 0)
        per_traj[traj] = k + 1
        where[key] = len(out)
        out.append(Group(traj if k == 0 else f"{traj}#{k}", traj, (payload,), ((eid, pos),)))
    return out


@dataclass(frozen=True)
class TaskSize:
    """What planning knows of a task before loading it: input episodes it may keep (0 for a reject
    known at planning), its frame files and their bytes on disk (None: not known), and its split
    (None: the source's one split)."""

    episodes: int = 1
    frames: int | None = None
    bytes: int | None = None
    split: str | None = None


def list_dir_stats(d: Path) -> list[tuple[str, int, int]]:
    """(name, size, mtime_ns) of the entries of ``d``, sorted by name; nothing is opened, links are
    not followed (size -1 for what is not a regular file). Empty if ``d`` cannot be listed."""
    out = []
    try:
        with os.scandir(d) as it:
            for e in it:
                try:
                    st = e.stat(follow_symlinks=False)
                    size = st.st_size if e.is_file(follow_symlinks=False) else -1
                    out.append((e.name, size, st.st_mtime_ns))
                except OSError:
                    out.append((e.name, -1, 0))
    except (OSError, ValueError):
        return []
    out.sort()
    return out


LISTING_CHUNK = 64
"""Frame directories per listing job at least (see :meth:`PlannedSource.list_frame_dirs`)."""


def _list_dirs(dirs: tuple[str, ...]) -> list[list[tuple[str, int, int]]]:
    return [list_dir_stats(Path(d)) for d in dirs]


class PlannedSource:
    """Base of the file-based sources: a planning pass over the annotations (in the main process)
    groups input episodes into tasks; ``load_group`` (on a worker) reads one group's frames.

    Subclasses set ``name`` and implement ``_plan``, ``load_group``, ``config`` and
    ``fingerprints``. The plan is not pickled with the source, so each task sent to a worker
    stays small.
    """

    name = "planned"

    def __init__(self) -> None:
        self._tasks: list[Group | Reject] | None = None

    def _plan(self) -> Iterator[tuple[str, str, Any, Any] | InputError]:
        raise NotImplementedError

    def load_group(self, task: Group) -> Loaded:
        raise NotImplementedError

    def tasks(self) -> list[Group | Reject]:
        if self._tasks is None:
            self._tasks = group_tasks(self._plan())
        return self._tasks

    def count(self) -> int:
        return len(self.tasks())

    def iter_tasks(self) -> Iterator[Group | Reject]:
        return iter(self.tasks())

    def load(self, task: Group | Reject) -> Loaded:
        if isinstance(task, Reject):
            return Loaded(None, [task.error], 1)
        return self.load_group(task)

    def frame_dirs(self, task: Group) -> list[Path]:
        """The directories a task's frames may be read from (none for a source without frames)."""
        return []

    def _listings(self) -> list[list[tuple[str, list[tuple[str, int, int]]]]]:
        """Per task, each frame directory and its listing; made once (in the planning process)."""
        if getattr(self, "_listed", None) is None:
            self.list_frame_dirs()
        return self._listed

    def list_frame_dirs(self, engine: Any = None) -> None:
        """Make the listings of every task's frame directories now (once), as jobs on ``engine``
        when it has several workers: the directories in input order, cut into contiguous chunks.
        Listing is one ``lstat`` per frame file, most of the planning pass on large inputs; the
        listings are the same whoever makes them."""
        if getattr(self, "_listed", None) is not None:
            return
        dirs = [[] if isinstance(t, Reject) else [str(d) for d in self.frame_dirs(t)] for t in self.tasks()]
        flat = [d for ds in dirs for d in ds]
        workers = int(getattr(engine, "workers", 1)) if engine is not None else 1
        if workers <= 1 or len(flat) < LISTING_CHUNK * 2:
            listed = [list_dir_stats(Path(d)) for d in flat]
        else:
            size = max(LISTING_CHUNK, -(-len(flat) // (4 * workers)))
            chunks = [tuple(flat[i:i + size]) for i in range(0, len(flat), size)]
            with closing(engine.map(_list_dirs, chunks)) as parts:
                listed = [x for part in parts for x in part]
        it = iter(listed)
        self._listed = [[(d, next(it)) for d in ds] for ds in dirs]

    def task_sizes(self) -> list[TaskSize]:
        """Per task, in task order: episodes, and frame files and bytes from the frame directories'
        listings (no file is read)."""
        out = []
        for t, listing in zip(self.tasks(), self._listings()):
            if isinstance(t, Reject):
                out.append(TaskSize(0, 0, 0))
                continue
            files = [f for f in next((fs for _, fs in listing if fs), []) if f[1] >= 0]
            out.append(TaskSize(1, len(files), sum(f[1] for f in files)))
        return out

    def frame_fingerprints(self) -> dict[str, str]:
        """A fingerprint of every frame directory the tasks read: file names, sizes and mtimes (not
        contents), so frames that changed on disk are noticed without reading them."""
        h = hashlib.sha256()
        dirs = 0
        for listing in self._listings():
            for d, files in listing:
                dirs += 1
                h.update(f"{d}\0{files!r}\n".encode())
        return {"frames": f"dirs:{dirs}:sha256:{h.hexdigest()}"} if dirs else {}

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_tasks"] = None
        state["_listed"] = None
        return state
