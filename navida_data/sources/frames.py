"""Reading frame directories of the released layouts, safely and with clear errors.

Frame files are listed by a name pattern and sorted by their number; numbers must be
consecutive (0- or 1-based). Paths must resolve inside the input root (a ``..`` or a symlink
that leaves it is refused). Every image is checked: header, pixel limit before decoding, then a
full decode. The layouts' frame-count rule is N or N + 1 frames for N actions, the last frame
duplicated when there are N.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from navida_data.errors import InputError
from navida_data.sources.base import DEFAULT_MAX_PIXELS, Frame, check_image


@dataclass(frozen=True)
class FrameCheck:
    """max_pixels: refuse images whose header declares more pixels; decode: fully decode each image."""

    max_pixels: int = DEFAULT_MAX_PIXELS
    decode: bool = True


def safe_dir(root: Path, rel: str, file: str, episode: str) -> Path:
    """``root / rel`` if it stays inside ``root`` (after resolving links), else an InputError."""
    base = root.resolve()
    p = (root / rel).resolve()
    if p != base and base not in p.parents:
        raise InputError(file, f"frame path {rel!r} resolves to {p}, outside the input root {base}; refused",
                         episode, kind="unsafe_path")
    return p


def list_numbered(d: Path, pattern: re.Pattern[str], file: str, episode: str) -> list[tuple[int, Path, re.Match[str]]]:
    """Files of ``d`` whose names match ``pattern`` (group 1: the number), sorted numerically."""
    if not d.is_dir():
        raise InputError(file, f"frame directory {d} does not exist", episode, kind="missing_frames")
    found = []
    for p in d.iterdir():
        m = pattern.fullmatch(p.name)
        if m:
            found.append((int(m.group(1)), p, m))
    if not found:
        raise InputError(file, f"no frame files matching {pattern.pattern!r} in {d}", episode, kind="missing_frames")
    found.sort(key=lambda t: t[0])
    first = found[0][0]
    if first not in (0, 1):
        raise InputError(file, f"frame numbering in {d} starts at {first}, expected 0 or 1", episode,
                         kind="missing_frames")
    for k, (n, p, _) in enumerate(found):
        if n != first + k:
            raise InputError(file, f"missing frame file number {first + k} in {d} (next is {p.name})", episode,
                             kind="missing_frames")
    return found


def read_frames(paths: list[Path], root: Path, file: str, episode: str, check: FrameCheck) -> list[Frame]:
    """Read and check the images at ``paths`` as frames 0..len-1."""
    base = root.resolve()
    out = []
    for k, p in enumerate(paths):
        rp = p.resolve()
        if base not in rp.parents:
            raise InputError(file, f"frame {p} resolves to {rp}, outside the input root {base}; refused", episode,
                             kind="unsafe_path")
        try:
            data = rp.read_bytes()
        except OSError as e:
            raise InputError(file, f"cannot read frame {p}: {e.strerror}", episode, kind="missing_frames") from e
        try:
            f = check_image(data, str(p), episode, check.max_pixels, check.decode)
        except InputError as e:
            raise InputError(file, f"frame {p.name}: {e.reason}", episode, kind=e.kind) from e
        out.append(Frame(k, data, f.format, f.width, f.height))
    return out


def fit_frames(frames: list[Frame], n_actions: int, file: str, episode: str, where: str) -> list[Frame]:
    """Apply the N or N + 1 rule: duplicate the last frame when there are exactly N."""
    if len(frames) == n_actions + 1:
        return frames
    if len(frames) == n_actions:
        last = frames[-1]
        return frames + [Frame(n_actions, last.image, last.format, last.width, last.height)]
    raise InputError(file, f"{len(frames)} frames in {where} for {n_actions} actions; the layout needs "
                     f"{n_actions} or {n_actions + 1}", episode, kind="frame_count")
