"""Reading annotation records (JSON, JSON Lines, gzip) with errors that name file, line and episode."""

from __future__ import annotations

import gzip
import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from navida_data.core.actions import VALID_ACTIONS, Action
from navida_data.errors import InputError


def load_json(path: Path) -> Any:
    """A whole JSON document (``.gz`` transparently). A broken file is fatal: it has no episodes to reject."""
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise InputError(str(path), f"cannot read: {e.strerror}", kind="unreadable") from e
    if path.suffix == ".gz":
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError) as e:
            raise InputError(str(path), f"not a valid gzip file: {e}", kind="invalid_json") from e
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise InputError(str(path), f"invalid UTF-8 at byte {e.start}", kind="invalid_utf8") from e
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(str(path), f"invalid JSON at line {e.lineno} column {e.colno}: {e.msg}",
                         kind="invalid_json") from e
    except ValueError as e:  # e.g. an integer over Python's digit limit
        raise InputError(str(path), f"invalid JSON: {e}", kind="invalid_json") from e


def iter_jsonl(path: Path) -> Iterator[tuple[int, dict[str, Any] | InputError]]:
    """(line number, record or the error of that line) for each non-blank line of a JSON Lines file."""
    try:
        f = open(path, "rb")
    except OSError as e:
        raise InputError(str(path), f"cannot read: {e.strerror}", kind="unreadable") from e
    with f:
        for no, raw in enumerate(f, start=1):
            if not raw.strip():
                continue
            try:
                text = raw.decode("utf-8")
            except UnicodeDecodeError as e:
                yield no, InputError(str(path), f"invalid UTF-8 at byte {e.start} of the line", line=no,
                                     kind="invalid_utf8")
                continue
            try:
                rec = json.loads(text)
            except json.JSONDecodeError as e:
                yield no, InputError(str(path), f"invalid JSON: {e.msg} (column {e.colno})", line=no,
                                     kind="invalid_json")
                continue
            except ValueError as e:  # e.g. an integer over Python's digit limit
                yield no, InputError(str(path), f"invalid JSON: {e}", line=no, kind="invalid_json")
                continue
            if not isinstance(rec, dict):
                yield no, InputError(str(path), f"expected a JSON object, got {type(rec).__name__}", line=no,
                                     kind="invalid_json")
                continue
            yield no, rec


def require(rec: dict[str, Any], keys: tuple[str, ...], file: str, episode: str | None, line: int | None) -> None:
    missing = [k for k in keys if k not in rec]
    if missing:
        raise InputError(file, f"missing field(s) {missing}", episode, line, kind="invalid_record")


def check_actions(actions: Any, file: str, episode: str | None, line: int | None = None,
                  require_stop: bool = True) -> list[int]:
    """Validate an action list: integers in 0..3, non-empty, STOP exactly at the end when required."""
    if not isinstance(actions, list) or not actions:
        raise InputError(file, "actions must be a non-empty list", episode, line, kind="invalid_record")
    bad = [(i, a) for i, a in enumerate(actions) if not isinstance(a, int) or isinstance(a, bool)
           or a not in VALID_ACTIONS]
    if bad:
        i, a = bad[0]
        raise InputError(file, f"unknown action id {shorten(a)} at index {i} of actions (valid: 0 STOP, 1 FORWARD, "
                         f"2 TURN_LEFT, 3 TURN_RIGHT)", episode, line, kind="unknown_action")
    if require_stop:
        if actions[-1] != Action.STOP:
            raise InputError(file, f"actions do not end in STOP (0); last action is {actions[-1]}", episode, line,
                             kind="no_stop")
        early = [i for i, a in enumerate(actions[:-1]) if a == Action.STOP]
        if early:
            raise InputError(file, f"STOP (0) at index {early[0]} of actions before the end", episode, line,
                             kind="no_stop")
    return [int(a) for a in actions]


def check_text(text: Any, file: str, episode: str | None, line: int | None = None, what: str = "instruction") -> str:
    """The text exactly as the source has it (NaVIDA's release puts it into the prompt unchanged:
    every R2R-CE instruction ends in a space); only an empty or whitespace-only text is refused."""
    if not isinstance(text, str):
        raise InputError(file, f"{what} must be a string, got {_kind(text)}", episode, line, kind="invalid_record")
    _check_unicode(text, what, file, episode, line)
    if not text.strip():
        raise InputError(file, f"empty {what}", episode, line, kind="empty_instruction")
    return text


def _kind(value: Any) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean", int: "an integer",
            float: "a number", type(None): "null"}.get(type(value), type(value).__name__)


def shorten(value: Any, limit: int = 60) -> str:
    r = repr(value)
    return r if len(r) <= limit else r[:limit] + "..."


def _check_unicode(text: str, what: str, file: str, episode: str | None, line: int | None) -> None:
    try:
        text.encode("utf-8")
    except UnicodeEncodeError as e:
        raise InputError(file, f"{what} is not valid Unicode (lone surrogate at character {e.start})", episode, line,
                         kind="invalid_record") from None


def check_id(value: Any, what: str, file: str, episode: str | None = None, line: int | None = None) -> str:
    """An id field (episode, video, trajectory): a string or an integer, as a string."""
    if isinstance(value, bool) or not isinstance(value, str | int):
        raise InputError(file, f"{what} must be a string or an integer, got {_kind(value)} {shorten(value)}", episode,
                         line, kind="invalid_record")
    if isinstance(value, int):
        return str(value)
    _check_unicode(value, what, file, episode, line)
    return value


def check_vector(value: Any, n: int, what: str, file: str, episode: str | None = None,
                 line: int | None = None) -> list[float]:
    """A list of ``n`` finite numbers (a position, a quaternion); NaN and inf are refused."""
    if (not isinstance(value, list) or len(value) != n
            or any(isinstance(v, bool) or not isinstance(v, int | float) for v in value)):
        raise InputError(file, f"{what} must be a list of {n} numbers, got {shorten(value)}", episode, line,
                         kind="invalid_record")
    out = [float(v) for v in value]
    if not all(math.isfinite(v) for v in out):
        raise InputError(file, f"{what} is not finite: {shorten(value)}", episode, line, kind="non_finite")
    return out


def freeze(value: Any) -> Any:
    """A hashable stand-in of a JSON value (to group records by it, whatever it holds)."""
    if isinstance(value, list):
        return ("list", *(freeze(v) for v in value))
    if isinstance(value, dict):
        return ("dict", *sorted((str(k), freeze(v)) for k, v in value.items()))
    if isinstance(value, float) and value != value:
        return ("nan",)
    return (type(value).__name__, value)
