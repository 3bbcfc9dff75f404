"""Reading annotation records (JSON, JSON Lines, gzip) with errors that name file, line and episode."""

from __future__ import annotations

import gzip
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from navida_data.actions import VALID_ACTIONS, Action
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
        raise InputError(file, f"unknown action id {a!r} at index {i} (valid: 0 STOP, 1 FORWARD, 2 TURN_LEFT, "
                         f"3 TURN_RIGHT)", episode, line, kind="unknown_action")
    if require_stop:
        if actions[-1] != Action.STOP:
            raise InputError(file, f"actions do not end in STOP (0); last action is {actions[-1]}", episode, line,
                             kind="no_stop")
        early = [i for i, a in enumerate(actions[:-1]) if a == Action.STOP]
        if early:
            raise InputError(file, f"STOP (0) at index {early[0]} before the end", episode, line, kind="no_stop")
    return [int(a) for a in actions]


def check_text(text: Any, file: str, episode: str | None, line: int | None = None, what: str = "instruction") -> str:
    """The text exactly as the source has it (NaVIDA's release puts it into the prompt unchanged:
    every R2R-CE instruction ends in a space); only an empty or whitespace-only text is refused."""
    if not isinstance(text, str) or not text.strip():
        raise InputError(file, f"empty {what}", episode, line, kind="empty_instruction")
    return text
