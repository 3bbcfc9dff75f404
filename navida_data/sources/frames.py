"""Reading frame directories of the released layouts, safely and with clear errors.

Frame files are listed by a name pattern and sorted by their number; numbers must be
consecutive (0- or 1-based). Paths must resolve inside the input root (a ``..`` or a symlink
that leaves it is refused). Every image is checked: header, pixel limit before decoding, then a
decode (``--verify-images``: reduced by default, see :class:`~navida_data.sources.images.VerifyMode`).
The layouts' frame-count rule is N or N + 1 frames for N actions, the last frame duplicated when
there are N.
"""

from __future__ import annotations

import os
import re
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from navida_data.errors import ConfigError, InputError
from navida_data.sources.base import Frame
from navida_data.sources.images import DEFAULT_MAX_PIXELS, DEFAULT_VERIFY, VerifyMode, check_image
from navida_data.sources.options import option


@dataclass(frozen=True)
class FrameCheck:
    """max_pixels: refuse images whose header declares more pixels; verify: how each image is
    decoded to verify it (:class:`~navida_data.sources.images.VerifyMode`: ``reduced``, ``full`` or
    ``none``; ``True`` / ``False`` mean the default mode / ``none``)."""

    max_pixels: int = option(DEFAULT_MAX_PIXELS, help="Refuse images whose header declares more pixels.", ge=1)
    verify: VerifyMode = option(DEFAULT_VERIFY, key="verify_images", negation="--no-verify-images",
                                negation_help="The same as --verify-images none.",
                                help="How every image is decoded to catch truncated or corrupt files: reduced (a "
                                     "JPEG at 1/8 scale in grayscale: every entropy-coded segment is still read), "
                                     "full (a full decode) or none (header and pixel limit only).")

    def __post_init__(self) -> None:
        verify: Any = self.verify
        if isinstance(verify, bool):
            verify = DEFAULT_VERIFY if verify else VerifyMode.none
        try:
            object.__setattr__(self, "verify", VerifyMode(verify))
        except ValueError:
            raise ConfigError(f"--verify-images (verify_images) must be one of {', '.join(VerifyMode)}, "
                              f"got {verify!r}") from None

    @property
    def decode(self) -> bool:
        """Whether images are decoded at all."""
        return self.verify != "none"

    def config(self) -> dict[str, object]:
        """The keys a source records for its image checks."""
        return {"max_pixels": self.max_pixels, "verify_images": self.verify}


NAME_MAX = 255
"""Bytes in one file name (Linux): a longer path component is refused before touching the disk."""


def _path_problem(rel: str) -> str | None:
    if "\x00" in rel:
        return "contains a NUL byte"
    try:
        parts = [os.fsencode(c) for c in rel.split("/")]
    except UnicodeError:
        return "is not valid Unicode"
    if any(len(c) > NAME_MAX for c in parts):
        return f"has a path component over {NAME_MAX} bytes (file name too long)"
    return None


def safe_dir(root: Path, rel: str, file: str, episode: str, field: str = "frame path") -> Path:
    """``root / rel`` if it stays inside ``root`` (after resolving links), else an InputError naming
    ``field`` (the annotation field ``rel`` came from). Never raises anything but InputError."""
    problem = _path_problem(rel)
    if problem is not None:
        raise InputError(file, f"{field} {_short(rel)} {problem}; refused", episode, kind="unsafe_path")
    try:
        base = root.resolve()
        p = (root / rel).resolve()
    except (OSError, RuntimeError, ValueError) as e:  # RuntimeError: a symlink loop (Python < 3.13)
        raise InputError(file, f"{field} {_short(rel)} cannot be resolved: {_reason(e)}", episode,
                         kind="unsafe_path") from None
    if p != base and base not in p.parents:
        raise InputError(file, f"{field} {_short(rel)} resolves to {p}, outside the input root {base}; refused",
                         episode, kind="unsafe_path")
    return p


def _short(value: str, limit: int = 80) -> str:
    r = repr(value)
    return r if len(r) <= limit else r[:limit] + "..."


def _reason(e: BaseException) -> str:
    return e.strerror if isinstance(e, OSError) and e.strerror else str(e)


def list_numbered(d: Path, pattern: re.Pattern[str], file: str, episode: str,
                  named: str = "") -> list[tuple[int, Path, re.Match[str]]]:
    """Files of ``d`` whose names match ``pattern`` (group 1: the number), sorted numerically.
    ``named`` says where ``d`` came from in the errors (e.g. ``video_id 'v1'``)."""
    label = f" (from {named})" if named else ""
    try:
        if not d.is_dir():
            raise InputError(file, f"frame directory {d}{label} does not exist", episode, kind="missing_frames")
        names = sorted(os.listdir(d))
    except OSError as e:
        raise InputError(file, f"cannot list frame directory {d}{label}: {_reason(e)}", episode,
                         kind="missing_frames") from None
    found = []
    for name in names:
        m = pattern.fullmatch(name)
        if m:
            found.append((int(m.group(1)), d / name, m))
    if not found:
        raise InputError(file, f"no frame files matching {pattern.pattern!r} in {d}{label}", episode,
                         kind="missing_frames")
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


def read_regular(p: Path, root: Path, file: str, episode: str) -> bytes:
    """The bytes of frame file ``p``: it must resolve inside ``root`` and be a regular file (a FIFO,
    a device or a directory under a frame's name is refused, never opened for a blocking read)."""
    base = root.resolve()
    try:
        rp = Path(os.path.realpath(p, strict=True))
    except (OSError, ValueError) as e:
        raise InputError(file, f"cannot read frame {p}: {_reason(e)}", episode, kind="missing_frames") from None
    if base not in rp.parents:
        raise InputError(file, f"frame {p} resolves to {rp}, outside the input root {base}; refused", episode,
                         kind="unsafe_path")
    try:
        fd = os.open(rp, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as e:
        raise InputError(file, f"cannot read frame {p}: {_reason(e)}", episode, kind="missing_frames") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise InputError(file, f"frame {p} is not a regular file ({_file_type(st.st_mode)}); refused", episode,
                             kind="bad_image")
        with os.fdopen(fd, "rb", closefd=False) as f:
            return f.read()
    except OSError as e:
        raise InputError(file, f"cannot read frame {p}: {_reason(e)}", episode, kind="missing_frames") from None
    finally:
        os.close(fd)


def _file_type(mode: int) -> str:
    for test, name in ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_FAST_OPEN = os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | _NOFOLLOW


def _read_plain(path: str) -> bytes | None:
    """The bytes of ``path`` when it is a regular file and not a symbolic link, else None (then
    :func:`read_regular` reads it, or says what is wrong). ``path``'s directory is already resolved."""
    if not _NOFOLLOW:  # pragma: no cover - no O_NOFOLLOW (not Linux)
        return None
    try:
        fd = os.open(path, _FAST_OPEN)
    except (OSError, ValueError):
        return None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            return None
        size = st.st_size
        data = os.read(fd, size + 1)  # a regular file: a shorter read is its end
        if len(data) <= size:
            return data
        parts = [data]  # it grew since fstat: read on to its end
        while chunk := os.read(fd, 1 << 20):
            parts.append(chunk)
        return b"".join(parts)
    except OSError:
        return None
    finally:
        os.close(fd)


def read_frames(paths: list[Path], root: Path, file: str, episode: str, check: FrameCheck) -> list[Frame]:
    """Read and check the images at ``paths`` as frames 0..len-1.

    Each directory is resolved once: a frame file in a directory inside ``root`` that is itself a
    regular file (no symbolic link) is opened with ``O_NOFOLLOW``; anything else goes through
    :func:`read_regular`, which resolves it and gives the error."""
    base = os.path.realpath(root)
    inside = base.rstrip(os.sep) + os.sep
    dirs: dict[str, str | None] = {}
    verified: dict[bytes, tuple[int, int]] = {}  # the episode's camera header, decoded once (check_image)
    out = []
    for k, p in enumerate(paths):
        parent, name = os.path.split(os.fspath(p))
        if parent not in dirs:
            try:
                real = os.path.realpath(parent, strict=True)
            except (OSError, ValueError):
                real = None
            dirs[parent] = real if real is not None and (real == base or real.startswith(inside)) else None
        real_dir = dirs[parent]
        data = _read_plain(os.path.join(real_dir, name)) if real_dir is not None and name not in ("", ".", "..") \
            else None
        if data is None:
            data = read_regular(p, root, file, episode)
        try:  # the error names the annotation file and the frame (check_image's own file name is not used)
            f = check_image(data, "", episode, check.max_pixels, check.verify, verified)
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
