"""Reading annotation records (JSON, JSON Lines, gzip) with errors that name file, line and episode."""

from __future__ import annotations

import gzip
import json
import math
import os
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from navida_data.core.actions import VALID_ACTIONS, Action
from navida_data.errors import ConfigError, InputError

DEFAULT_MAX_JSON_BYTES = 2**30
"""The largest JSON document (decompressed) or JSON Lines line read by default: 1 GiB. A gzip bomb
is refused at this size instead of filling memory; ``NAVIDA_MAX_JSON_BYTES`` raises (or lowers) it."""
MAX_JSON_DEPTH = 100
"""The deepest nesting of lists and objects accepted in an input record (the layouts need about 5):
deeper input is refused before anything recurses over it."""
_READ_BLOCK = 1 << 20


def max_json_bytes() -> int:
    """The cap on one JSON document or line: ``NAVIDA_MAX_JSON_BYTES``, else :data:`DEFAULT_MAX_JSON_BYTES`."""
    raw = os.environ.get("NAVIDA_MAX_JSON_BYTES")
    if raw is None:
        return DEFAULT_MAX_JSON_BYTES
    try:
        value = int(raw)
    except ValueError:
        value = 0
    if value < 1:
        raise ConfigError(f"NAVIDA_MAX_JSON_BYTES={raw!r}: expected a positive number of bytes")
    return value


def _too_large(file: str, cap: int, what: str, line: int | None = None) -> InputError:
    return InputError(file, f"{what} is more than {cap} bytes, the input size cap; raise it with "
                      f"NAVIDA_MAX_JSON_BYTES=<bytes> if the input is genuine", line=line, kind="too_large")


def _read_capped(path: Path, cap: int) -> bytes:
    """The bytes of ``path`` (decompressed when ``.gz``), refused beyond ``cap`` without reading further."""
    gz = path.suffix == ".gz"
    try:
        f = gzip.open(path, "rb") if gz else open(path, "rb")
    except OSError as e:
        raise InputError(str(path), f"cannot read: {e.strerror}", kind="unreadable") from e
    buf = bytearray()
    try:
        with f:
            while len(buf) <= cap:
                block = f.read(min(_READ_BLOCK, cap + 1 - len(buf)))
                if not block:
                    break
                buf += block
    except (OSError, EOFError, zlib.error) as e:
        if not gz or (isinstance(e, OSError) and e.strerror):
            raise InputError(str(path), f"cannot read: {getattr(e, 'strerror', None) or e}", kind="unreadable") from e
        raise InputError(str(path), f"not a valid gzip file: {e}", kind="invalid_json") from e
    if len(buf) > cap:
        raise _too_large(str(path), cap, "the decompressed document" if gz else "the document")
    return bytes(buf)


def json_depth(value: Any) -> int:
    """The nesting depth of lists and objects in ``value`` (a scalar is 0), without recursion."""
    deepest = 0
    stack = [(value, 1)] if isinstance(value, list | dict) else []
    while stack:
        x, d = stack.pop()
        deepest = max(deepest, d)
        for v in x.values() if isinstance(x, dict) else x:
            if isinstance(v, list | dict):
                stack.append((v, d + 1))
    return deepest


def _too_deep(file: str, line: int | None = None) -> InputError:
    return InputError(file, f"JSON nested more than {MAX_JSON_DEPTH} levels deep", line=line, kind="invalid_json")


def loads_checked(text: str | bytes, file: str, line: int | None = None) -> Any:
    """``json.loads`` of one document or line, refused (an :class:`InputError`) when it is invalid
    or nested deeper than :data:`MAX_JSON_DEPTH`."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        where = f"at line {e.lineno} column {e.colno}" if line is None else f"(column {e.colno})"
        msg = f"invalid JSON {where}: {e.msg}" if line is None else f"invalid JSON: {e.msg} {where}"
        raise InputError(file, msg, line=line, kind="invalid_json") from None
    except RecursionError:
        raise _too_deep(file, line) from None
    except ValueError as e:  # e.g. an integer over Python's digit limit
        raise InputError(file, f"invalid JSON: {e}", line=line, kind="invalid_json") from None
    if json_depth(doc) > MAX_JSON_DEPTH:
        raise _too_deep(file, line)
    return doc


def load_json(path: Path) -> Any:
    """A whole JSON document (``.gz`` transparently), at most :func:`max_json_bytes` decompressed.
    A broken file is fatal: it has no episodes to reject."""
    raw = _read_capped(path, max_json_bytes())
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise InputError(str(path), f"invalid UTF-8 at byte {e.start}", kind="invalid_utf8") from e
    del raw
    return loads_checked(text, str(path))


def _lines(f: Any, cap: int) -> Iterator[tuple[int, bytes | None]]:
    """(line number, the line or None when it is longer than ``cap``) of a binary file; a line over
    the cap is skipped in blocks, never held whole."""
    no = 0
    while True:
        raw = f.readline(cap + 1)
        if not raw:
            return
        no += 1
        if len(raw) > cap and not raw.endswith(b"\n"):
            while raw and not raw.endswith(b"\n"):
                raw = f.readline(_READ_BLOCK)
            yield no, None
            continue
        yield no, raw


def iter_jsonl(path: Path) -> Iterator[tuple[int, dict[str, Any] | InputError]]:
    """(line number, record or the error of that line) for each non-blank line of a JSON Lines
    file; a line is at most :func:`max_json_bytes` long."""
    cap = max_json_bytes()
    try:
        f = open(path, "rb")
    except OSError as e:
        raise InputError(str(path), f"cannot read: {e.strerror}", kind="unreadable") from e
    with f:
        for no, raw in _lines(f, cap):
            if raw is None:
                yield no, _too_large(str(path), cap, "the line", line=no)
                continue
            if not raw.strip():
                continue
            try:
                text = raw.decode("utf-8")
            except UnicodeDecodeError as e:
                yield no, InputError(str(path), f"invalid UTF-8 at byte {e.start} of the line", line=no,
                                     kind="invalid_utf8")
                continue
            try:
                rec = loads_checked(text, str(path), no)
            except InputError as e:
                yield no, e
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
