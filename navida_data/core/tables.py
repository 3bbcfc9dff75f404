"""Strict checks of TOML tables (the pipeline file's sections): each key's type, bounds and choices.

A :class:`Table` names its keys (:class:`Key`); :meth:`Table.check` returns the keys a document set
(:class:`Given`) or raises :class:`TableErrors` with every problem found, each located by its sub-tables
and key. Types are exact, as TOML gives them: no ``"yes"`` for ``true``, no ``8.5`` (nor ``8.0``) for an
integer, no ``true`` for a number; an integer is a number (``p = 1`` gives ``1.0``); numbers are finite; a
choice of an enum is its value (``"navida"``) and gives the enum member. An unknown key is an error.

Written for the pipeline file, whose check every ``build`` pays before any work: it replaced pydantic
models, whose import and model building cost 0.16 s of CPU, a third of the command's start-up.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

_KINDS = ("int", "float", "bool", "str", "list", "table", "choice")


@dataclass(frozen=True)
class Key:
    """One key of a table. ``kind``: ``int``, ``float``, ``bool``, ``str``, ``list`` (of ``item``), ``table``
    (a sub-table, ``table``) or ``choice`` (one of ``choices``, or of the values of ``enum``); ``ge`` / ``gt`` /
    ``le`` / ``lt``: bounds of a number; ``min_length`` / ``max_length``: of a string or a list;
    ``or_bool``: ``true`` or ``false`` is also allowed (a negatable option); ``required``: the document must
    set it."""

    kind: str
    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    min_length: int | None = None
    max_length: int | None = None
    choices: tuple[Any, ...] = ()
    enum: type[Enum] | None = None
    item: Key | None = None
    table: Table | None = None
    or_bool: bool = False
    required: bool = False

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise ValueError(f"unknown key kind {self.kind!r}")
        if (self.kind == "list") != (self.item is not None) or (self.kind == "table") != (self.table is not None):
            raise ValueError("a list key needs its item, a table key its table (and only they)")


@dataclass(frozen=True)
class Problem:
    """One error: the sub-tables it is in (below the checked table), the key (``languages[1]`` for a list's
    item) and what is wrong (``expected an integer >= 1, got 0``)."""

    tables: tuple[str, ...]
    key: str
    what: str


class TableErrors(ValueError):
    def __init__(self, problems: list[Problem]) -> None:
        super().__init__("; ".join(f"{'.'.join(p.tables)} {p.key}: {p.what}" for p in problems))
        self.problems = problems


@dataclass(frozen=True)
class Table:
    """A table's keys, in order (the order problems are reported in)."""

    name: str
    keys: Mapping[str, Key] = field(default_factory=dict)

    def check(self, doc: Any) -> Given:
        problems: list[Problem] = []
        out = self._check(doc, (), problems)
        if problems:
            raise TableErrors(problems)
        assert out is not None
        return out

    def _check(self, doc: Mapping[str, Any], tables: tuple[str, ...], problems: list[Problem]) -> Given | None:
        values: dict[str, Any] = {}
        n = len(problems)
        for name, key in self.keys.items():
            if name in doc:
                ok, v = _value(key, doc[name], tables, name, problems)
                if ok:
                    values[name] = v
            elif key.required:
                problems.append(Problem(tables, name, "missing; it is required"))
        for name in doc:
            if name not in self.keys:
                problems.append(Problem(tables, str(name), f"unknown key (allowed: {', '.join(sorted(self.keys))}), "
                                                           f"got {doc[name]!r}"))
        return Given(self, values) if len(problems) == n else None


class Given(Mapping[str, Any]):
    """The keys a document set, checked (a sub-table's as a :class:`Given`); an unset key reads as None."""

    def __init__(self, table: Table, values: dict[str, Any]) -> None:
        self.table, self._values = table, values

    def __getitem__(self, key: str) -> Any:
        return self._values[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def __getattr__(self, key: str) -> Any:
        if key.startswith("_") or key not in self.table.keys:
            raise AttributeError(key)
        return self._values.get(key)

    def given(self) -> dict[str, Any]:
        return dict(self._values)

    def __repr__(self) -> str:
        return f"{self.table.name}({self._values!r})"


def _choices(values: tuple[Any, ...]) -> str:
    """``'a' or 'b'``, ``'a', 'b' or 'c'``."""
    text = [repr(v) for v in values]
    return text[0] if len(text) == 1 else f"{', '.join(text[:-1])} or {text[-1]}"


def _value(key: Key, v: Any, tables: tuple[str, ...], name: str, problems: list[Problem]) -> tuple[bool, Any]:
    """(whether ``v`` is valid, its value) for ``key``; a problem appended when it is not."""
    def bad(what: str, at: str = name) -> tuple[bool, Any]:
        problems.append(Problem(tables, at, f"{what}, got {v!r}"))
        return False, None

    if key.or_bool and isinstance(v, bool):
        return True, v
    kind = key.kind
    alt = " (or true / false)" if key.or_bool else ""
    if kind == "bool":
        return (True, v) if isinstance(v, bool) else bad("expected true or false")
    if kind in ("int", "float"):
        if isinstance(v, bool) or not isinstance(v, int if kind == "int" else (int, float)):
            return bad(("expected an integer" if kind == "int" else "expected a number") + alt)
        if kind == "float" and not math.isfinite(v):
            return bad("expected a finite number")
        for bound, op, fails in ((key.ge, ">=", lambda x, b: x < b), (key.gt, ">", lambda x, b: x <= b),
                                 (key.le, "<=", lambda x, b: x > b), (key.lt, "<", lambda x, b: x >= b)):
            if bound is not None and fails(v, bound):
                return bad(f"expected {'an integer' if kind == 'int' else 'a number'} {op} {bound}")
        return True, (float(v) if kind == "float" else v)
    if kind == "str":
        if not isinstance(v, str):
            return bad("expected a string" + alt)
        if key.min_length is not None and len(v) < key.min_length:
            return bad(f"expected a string of at least {key.min_length} character{'s' * (key.min_length > 1)}")
        return True, v
    if kind == "choice":
        if key.enum is not None:
            if isinstance(v, key.enum):
                return True, v
            members = {m.value: m for m in key.enum}
            if isinstance(v, str) and v in members:
                return True, members[v]
            return bad(f"expected one of {_choices(tuple(members))}" + alt)
        if isinstance(v, str | int) and not isinstance(v, bool) and v in key.choices:
            return True, v
        return bad(f"expected one of {_choices(key.choices)}" + alt)
    if kind == "list":
        assert key.item is not None
        if not isinstance(v, list):
            return bad("expected a list" + alt)
        if key.min_length is not None and len(v) < key.min_length:
            return bad(f"expected at least {key.min_length} item{'s' * (key.min_length > 1)}")
        if key.max_length is not None and len(v) > key.max_length:
            return bad(f"expected at most {key.max_length} item{'s' * (key.max_length > 1)}")
        items = [_value(key.item, x, tables, f"{name}[{i}]", problems) for i, x in enumerate(v)]
        return (True, [x for _, x in items]) if all(ok for ok, _ in items) else (False, None)
    assert key.table is not None
    if not isinstance(v, dict):
        return bad("expected a table")
    got = key.table._check(v, (*tables, name), problems)
    return (got is not None), got
