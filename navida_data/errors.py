"""One error hierarchy. Every error builds its own message from structured fields.

The CLI turns any :class:`NavidaError` into one line on stderr and exit code 1; set
``NAVIDA_DEBUG=1`` to see the traceback.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from navida_data.words import plural

if TYPE_CHECKING:
    from navida_data.storage.model import RejectRecord


class NavidaError(Exception):
    """Base class of every error navida-data raises on purpose."""


class ConfigError(NavidaError):
    """A configuration value is out of range or inconsistent."""


class GrammarError(NavidaError):
    """Text that the action grammar cannot read."""

    def __init__(self, text: str, reason: str) -> None:
        self.text = text
        self.reason = reason
        super().__init__(f"cannot parse action text {text!r}: {reason}")

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (type(self), (self.text, self.reason))


class SchemaError(NavidaError):
    """A table does not match its versioned schema."""

    def __init__(self, where: str, reason: str) -> None:
        self.where = where
        self.reason = reason
        super().__init__(f"{where}: {reason}")

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (type(self), (self.where, self.reason))


class DatasetError(NavidaError):
    """A dataset directory is missing a stage, a file, or is inconsistent."""


class InputError(NavidaError):
    """One input episode (or file) cannot be read. Carries where and what."""

    def __init__(self, file: str, reason: str, episode: str | None = None, line: int | None = None,
                 kind: str = "invalid") -> None:
        self.file = str(file)
        self.reason = reason
        self.episode = episode
        self.line = line
        self.kind = kind
        where = self.file
        if line is not None:
            where += f":{line}"
        if episode is not None:
            where += f" (episode {episode})"
        super().__init__(f"{where}: {reason}")

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (type(self), (self.file, self.reason, self.episode, self.line, self.kind))

    def to_record(self, input_index: int) -> RejectRecord:
        """The rejects.jsonl record of this error, for the input episode at ``input_index``."""
        return {"input_index": input_index, "episode_id": self.episode, "file": self.file, "line": self.line,
                "kind": self.kind, "reason": self.reason}


class TooManyRejects(NavidaError):
    """More episodes were rejected than the configured fraction allows."""

    def __init__(self, rejected: int, total: int, limit: float, report: str) -> None:
        self.rejected, self.total, self.limit, self.report = rejected, total, limit, report
        frac = rejected / total if total else 1.0
        super().__init__(
            f"{rejected:,} of {plural(total, 'input episode')} rejected ({frac:.1%} > --max-reject-fraction "
            f"{limit:g}); reasons in {report}")

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (type(self), (self.rejected, self.total, self.limit, self.report))


class WorkerDied(NavidaError):
    """A worker process died (a signal, the out-of-memory killer) while it ran a job."""

    def __init__(self, what: str, how: str) -> None:
        self.what, self.how = what, how
        super().__init__(f"a worker process died ({how}) while running {what}; nothing of that job was kept: "
                         f"rerun the same command to resume from the shards already done")

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (type(self), (self.what, self.how))
