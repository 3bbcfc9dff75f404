"""File operations in a dataset directory that never follow a symbolic link.

The rule (the README's "Safety" section states it for users): navida-data never follows a link
when it deletes, truncates or renames. Every entry a dataset owns (its tables, ``_progress`` and
its stage folders, the manifest, card, rejects, lock, shard files and temporary files) is checked
with ``lstat`` before a writer touches the dataset, and one that is a link is refused with a
one-line error naming it: a ``chunks`` folder linked to a user's folder would otherwise have its
files deleted and shards written into it. The lock is opened with ``O_NOFOLLOW``, and temporary
files are created with ``O_CREAT | O_EXCL | O_NOFOLLOW``, so a link planted under either name is
never opened for writing. The dataset directory itself may be a link (``--out`` on another disk);
a dangling one is refused, naming where it points.
"""

from __future__ import annotations

import errno
import os
import shutil
import stat
from pathlib import Path

from navida_data.errors import DatasetError
from navida_data.storage import layout


def _link_error(path: Path) -> DatasetError:
    try:
        target = f" (to {os.readlink(path)})"
    except OSError:
        target = ""
    return DatasetError(f"{path} is a symbolic link{target}; navida-data never follows a link inside a dataset "
                        f"it writes (it would delete or overwrite files elsewhere): replace the link with a real "
                        f"{'folder' if path.suffix == '' else 'file'} or remove it, then rerun")


def is_link(path: Path) -> bool:
    try:
        return stat.S_ISLNK(os.lstat(path).st_mode)
    except OSError:
        return False


def refuse_link(path: Path) -> None:
    """Raise a :class:`DatasetError` naming ``path`` when it is a symbolic link."""
    if is_link(path):
        raise _link_error(path)


def check_owned_entries(root: Path) -> None:
    """Refuse any entry the dataset at ``root`` owns that is a link: top-level owned names, the
    entries of its tables and of ``_progress`` and its stage folders (one ``lstat`` each)."""
    try:
        top = list(os.scandir(root))
    except OSError:
        return
    dirs: list[Path] = []
    for e in top:
        if not layout.is_owned(e.name):
            continue
        if e.is_symlink():
            raise _link_error(root / e.name)
        if e.is_dir(follow_symlinks=False):
            dirs.append(root / e.name)
    while dirs:
        d = dirs.pop()
        try:
            entries = list(os.scandir(d))
        except OSError:
            continue
        for e in entries:
            if e.is_symlink():
                raise _link_error(d / e.name)
            if d.name == layout.PROGRESS_DIR and d.parent == root and e.is_dir(follow_symlinks=False):
                dirs.append(d / e.name)


def make_root(root: Path) -> None:
    """Create the dataset directory ``root`` (and its parents); a dangling link is named."""
    if is_link(root) and not root.exists():
        raise DatasetError(f"{root} is a symbolic link to {os.readlink(root)}, which does not exist: create "
                           f"that directory or choose another --out")
    try:
        root.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise DatasetError(f"{root} is not a directory; choose another --out") from None


def ensure_dir(path: Path) -> None:
    """Create the owned folder ``path`` (a table or progress folder); refuse it when it is a link."""
    refuse_link(path)
    path.mkdir(parents=True, exist_ok=True)
    refuse_link(path)


def open_lock(path: Path) -> int:
    """Open (creating) the lock file without following a link; a link is refused, naming it."""
    try:
        return os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW, 0o644)
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise _link_error(path) from None
        raise


def create_new(path: Path) -> int:
    """A new file ``path`` open for writing: an entry already there under the name (a link, or a
    temporary file a killed writer left) is removed first, never opened."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC
    try:
        return os.open(path, flags, 0o644)
    except FileExistsError:
        unlink(path)
        return os.open(path, flags, 0o644)


def unlink(path: Path, missing_ok: bool = True) -> None:
    """Remove the file (or link itself) at ``path``; never a directory, never what a link points to."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        if missing_ok:
            return
        raise
    if stat.S_ISDIR(st.st_mode):
        raise IsADirectoryError(errno.EISDIR, "is a directory", str(path))
    os.unlink(path)


def remove_tree(path: Path) -> None:
    """Remove the owned folder ``path`` and everything in it; a link is refused, naming it (the
    walk itself never follows a link below it: ``shutil.rmtree`` works on descriptors)."""
    refuse_link(path)
    if not path.exists():
        return
    if not path.is_dir():
        unlink(path)
        return
    shutil.rmtree(path)
