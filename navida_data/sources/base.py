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
import io
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np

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


DEFAULT_MAX_PIXELS = 4096 * 4096


_PIL_FORMATS = {"JPEG": "jpeg", "MPO": "jpeg", "PNG": "png"}


class PixelLimitExceeded(ValueError):
    """The header declares more pixels than Pillow's decompression-bomb limit lets it open."""


def image_header(data: bytes) -> tuple[str, int, int] | None:
    """(format, width, height) of a JPEG or PNG from its header, without decoding; None if unknown.

    Uses Pillow's lazy ``Image.open`` (it reads the header and stops). Raises
    :class:`PixelLimitExceeded` when the header declares so many pixels that Pillow refuses it.
    """
    import warnings

    from PIL import Image, UnidentifiedImageError

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(io.BytesIO(data), formats=("JPEG", "PNG")) as im:
                fmt = _PIL_FORMATS.get(str(im.format))
                return None if fmt is None else (fmt, int(im.width), int(im.height))
    except Image.DecompressionBombError as e:
        raise PixelLimitExceeded(str(e)) from e
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError):
        return None


def jpeg_end(data: bytes) -> int | None:
    """The offset just past a JPEG's end-of-image marker (walking its segments and entropy-coded
    scans, so an EOI inside an embedded thumbnail does not count), or None when it has none: the
    file is truncated. Bytes after the EOI are accepted, as the decoders accept them."""
    i, n = 2, len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker == 0xD9:
            return i + 2
        if marker in (0x01,) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        length = int.from_bytes(data[i + 2:i + 4], "big")
        if length < 2:
            return None
        i += 2 + length
        if marker == 0xDA:  # start of scan: entropy-coded data up to the next marker (not FF00, not RSTn)
            while i + 1 < n:
                if data[i] == 0xFF and data[i + 1] != 0x00 and not 0xD0 <= data[i + 1] <= 0xD7 \
                        and data[i + 1] != 0xFF:
                    break
                i += 1
            else:
                return None
    if i + 2 <= n and data[i] == 0xFF and data[i + 1] == 0xD9:
        return i + 2
    return None


def check_image(data: bytes, file: str, episode: str, max_pixels: int = DEFAULT_MAX_PIXELS,
                decode: bool = True) -> Frame:
    """Validate one encoded image: header, pixel limit (before decoding), then a full decode."""
    if len(data) == 0:
        raise InputError(file, "image file is empty (0 bytes)", episode, kind="bad_image")
    try:
        head = image_header(data)
    except PixelLimitExceeded:
        raise InputError(file, f"image header declares more pixels than Pillow opens, over the limit of "
                         f"{max_pixels} (--max-pixels); refused before decoding", episode, kind="too_large") from None
    if head is None:
        if data[:2] == b"\xff\xd8" or data[:8] == b"\x89PNG\r\n\x1a\n":
            raise InputError(file, "image is truncated or cannot be decoded (its header cannot be read)", episode,
                             kind="bad_image")
        raise InputError(file, "not a JPEG or PNG image (unreadable header)", episode, kind="bad_image")
    fmt, w, h = head
    if w <= 0 or h <= 0:
        raise InputError(file, f"image header declares {w}x{h} pixels", episode, kind="bad_image")
    if w * h > max_pixels:
        raise InputError(file, f"image header declares {w}x{h} = {w * h} pixels, over the limit of "
                         f"{max_pixels} (--max-pixels); refused before decoding", episode, kind="too_large")
    if decode:
        arr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if arr is None or arr.shape[0] != h or arr.shape[1] != w:
            raise InputError(file, "image is truncated or cannot be decoded", episode, kind="bad_image")
        if fmt == "jpeg" and jpeg_end(data) is None:
            raise InputError(file, "JPEG is truncated (no end-of-image marker)", episode, kind="bad_image")
    return Frame(0, data, fmt, w, h)


@dataclass(frozen=True)
class Group:
    """A task: the input episodes that share one trajectory (same frames and actions)."""

    row_id: str
    trajectory: str
    entries: tuple[Any, ...]


@dataclass(frozen=True)
class Reject:
    """A task that is already known to be a rejected input episode (found while planning)."""

    error: InputError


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
    for item in items:
        if isinstance(item, InputError):
            out.append(Reject(item))
            continue
        eid, traj, sig, payload = item
        if eid in seen:
            out.append(Reject(InputError(getattr(payload, "file", ""), f"duplicate episode id {eid!r} (first at "
                                         f"{seen[eid]})", eid, getattr(payload, "line", None), kind="duplicate")))
            continue
        line = getattr(payload, "line", None)
        seen[eid] = f"line {line}" if line is not None else "an earlier record"
        key = (traj, sig)
        if key in where:
            g = out[where[key]]
            assert isinstance(g, Group)
            out[where[key]] = Group(g.row_id, g.trajectory, g.entries + (payload,))
            continue
        k = per_traj.get(traj, 0)
        per_traj[traj] = k + 1
        where[key] = len(out)
        out.append(Group(traj if k == 0 else f"{traj}#{k}", traj, (payload,)))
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


def single_threaded_cv2() -> None:
    """Image work runs one job per core: keep OpenCV from starting its own threads in each."""
    cv2.setNumThreads(1)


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
            self._listed = [[] if isinstance(t, Reject) else [(str(d), list_dir_stats(d)) for d in self.frame_dirs(t)]
                            for t in self.tasks()]
        return self._listed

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
