"""Arrow tables from Python columns, built from buffers.

The sample stages gather each shard's output as columns (a list per column) and turn them into one
table here. Building from buffers (numpy for numbers, one ``bytes`` join for strings, offsets for
lists) is faster than converting a dict per row, and it keeps ``pyarrow.array`` out of a stage
process: ``pa.array`` asks pandas whether its input is a pandas object, which imports pandas
(about 0.2 s of CPU per command).

A column is a list of values as ``to_pylist`` gives them (ints, floats, strings, bytes, lists, dicts
for structs), a :class:`Flat` list column, a ``dict`` of field columns for a struct column, or an
Arrow array. No value may be None: :func:`table` returns None for input it does not handle, and the
caller falls back to pyarrow's own conversion.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from itertools import chain
from typing import Any, NamedTuple

import numpy as np
import pyarrow as pa

_INTS = {pa.int8(): np.int8, pa.int16(): np.int16, pa.int32(): np.int32, pa.int64(): np.int64}
_FLOATS = {pa.float64(): np.float64, pa.float32(): np.float32}


class Flat(NamedTuple):
    """A list column given flat: ``lengths[i]`` items in row i, and ``items``: the column of all
    rows' items in order (itself any column form)."""

    lengths: Sequence[int]
    items: Any


class Unsupported(Exception):
    """The column holds something :func:`table` does not build (a None, a wrong type)."""


def _offsets(lengths: Sequence[int]) -> pa.Buffer:
    off = np.zeros(len(lengths) + 1, np.int64)
    if len(lengths):
        np.cumsum(np.asarray(lengths, np.int64), out=off[1:])
    if off[-1] > np.iinfo(np.int32).max:
        raise Unsupported("more than 2**31 items")
    return pa.py_buffer(off.astype(np.int32))


def _only(values: Sequence[Any], *types: type) -> bool:
    return set(map(type, values)) <= set(types)


def _numbers(values: Sequence[Any], dtype: Any) -> pa.Buffer:
    try:
        if np.issubdtype(dtype, np.integer):
            if not _only(values, int):  # bool, float, None, numpy: pyarrow's rules
                raise Unsupported("not an int")
            wide = np.array(values, np.int64)
            info = np.iinfo(dtype)
            if len(wide) and (wide.min() < info.min or wide.max() > info.max):
                raise Unsupported("out of range")
            return pa.py_buffer(wide.astype(dtype))
        if not _only(values, int, float):
            raise Unsupported("not a number")
        return pa.py_buffer(np.array(values, dtype))
    except (OverflowError, TypeError, ValueError) as e:
        raise Unsupported(str(e)) from e


def _strings(t: pa.DataType, col: Sequence[Any]) -> pa.Array:
    if pa.types.is_string(t):
        if not _only(col, str):
            raise Unsupported("not a str")
        lengths = list(map(len, col))
        data = "".join(col).encode()
        if len(data) != sum(lengths):  # not all ASCII: one length per encoded string
            encoded = [v.encode() for v in col]
            lengths, data = list(map(len, encoded)), b"".join(encoded)
    else:
        if not _only(col, bytes):
            raise Unsupported("not bytes")
        lengths, data = list(map(len, col)), b"".join(col)
    return pa.Array.from_buffers(t, len(col), [None, _offsets(lengths), pa.py_buffer(data)])


def array(t: pa.DataType, col: Any) -> pa.Array:
    """The Arrow array of type ``t`` for column ``col`` (see the module doc)."""
    if isinstance(col, pa.Array):
        if not col.type.equals(t):
            raise Unsupported(f"array of {col.type}, expected {t}")
        return col
    if pa.types.is_list(t):
        if isinstance(col, Flat):
            lengths, items = col.lengths, col.items
        else:
            if not _only(col, list):
                raise Unsupported("not a list")
            lengths, items = list(map(len, col)), list(chain.from_iterable(col))
        child = array(t.value_type, items)
        if len(child) != sum(lengths):
            raise Unsupported("item count differs from the lengths")
        return pa.Array.from_buffers(t, len(lengths), [None, _offsets(lengths)], children=[child])
    if pa.types.is_struct(t):
        names = [t.field(i).name for i in range(t.num_fields)]
        if isinstance(col, Mapping):
            parts = [col[n] for n in names]
        else:
            if not _only(col, dict):
                raise Unsupported("not a dict")
            try:
                parts = [[v[n] for v in col] for n in names]
            except KeyError as e:
                raise Unsupported(f"missing field {e}") from e
        children = [array(t.field(i).type, p) for i, p in enumerate(parts)]
        n = len(children[0]) if children else len(col)
        if any(len(c) != n for c in children):
            raise Unsupported("struct fields of different lengths")
        return pa.StructArray.from_arrays(children, fields=[t.field(i) for i in range(t.num_fields)])
    if t in _INTS or t in _FLOATS:
        return pa.Array.from_buffers(t, len(col), [None, _numbers(col, _INTS.get(t) or _FLOATS[t])])
    if pa.types.is_string(t) or pa.types.is_binary(t):
        return _strings(t, col)
    raise Unsupported(f"type {t}")


def table(columns: Mapping[str, Any], schema: pa.Schema) -> pa.Table | None:
    """The table of ``schema`` from ``columns`` (one per field), or None when a column holds
    something this module does not build (then convert with pyarrow)."""
    try:
        arrays = [array(f.type, columns[f.name]) for f in schema]
    except (Unsupported, KeyError):
        return None
    if len({len(a) for a in arrays}) > 1:
        return None
    return pa.Table.from_arrays(arrays, schema=schema)


def pylist(col: Any) -> list[Any]:
    """A column of any form as a list of Python values (what ``to_pylist`` of its array gives)."""
    if isinstance(col, Flat):
        items, out, k = pylist(col.items), [], 0
        for n in col.lengths:
            out.append(items[k:k + n])
            k += n
        return out
    if isinstance(col, Mapping):
        names = list(col)
        return [dict(zip(names, vals)) for vals in zip(*(pylist(col[n]) for n in names))]
    if isinstance(col, pa.Array):
        return col.to_pylist()
    return list(col)


def rows(columns: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Columns as row dicts."""
    names = list(columns)
    return [dict(zip(names, vals)) for vals in zip(*(pylist(columns[n]) for n in names))]


def slice_nbytes(table: pa.Table, counts: Sequence[int]) -> list[int] | None:
    """``table.slice(...).nbytes`` of consecutive slices of ``counts`` rows each, computed from the
    buffers at once (``nbytes`` of a slice walks every buffer of every column, and a shard writer asks
    it for every episode). A slice's nbytes is the sum of its rows' bytes: fixed-width values, 4 bytes
    of offset per string or list row plus what its data or items hold. None when the table is not one
    that :func:`table` builds (a validity buffer, an offset, an empty slice): ask the slices."""
    if any(n <= 0 for n in counts) or sum(counts) != table.num_rows:
        return None
    per_row = np.zeros(table.num_rows, np.int64)
    for col in table.columns:
        rows = _row_nbytes(col.chunk(0)) if col.num_chunks == 1 else None
        if rows is None:
            return None
        per_row += rows
    cum = np.concatenate(([0], np.cumsum(per_row)))
    ends = np.cumsum(np.asarray(counts, np.int64))
    return [int(v) for v in cum[ends] - cum[ends - np.asarray(counts, np.int64)]]


def _row_nbytes(arr: pa.Array) -> np.ndarray | None:
    """The bytes of each row of ``arr`` that a slice's nbytes counts."""
    t = arr.type
    bufs = arr.buffers()
    if arr.offset or arr.null_count or bufs[0] is not None:
        return None
    n = len(arr)
    if t in _INTS or t in _FLOATS:
        return np.full(n, t.bit_width // 8, np.int64)
    if pa.types.is_string(t) or pa.types.is_binary(t):
        return 4 + np.diff(np.frombuffer(bufs[1], np.int32, n + 1)).astype(np.int64)
    if pa.types.is_list(t):
        off = np.frombuffer(bufs[1], np.int32, n + 1).astype(np.int64)
        if n and off[0] != 0:
            return None
        child = _row_nbytes(arr.values)
        if child is None:
            return None
        cum = np.concatenate(([0], np.cumsum(child)))
        return 4 + cum[off[1:]] - cum[off[:-1]]
    if pa.types.is_struct(t):
        total = np.zeros(n, np.int64)
        for i in range(t.num_fields):
            got = _row_nbytes(arr.field(i))
            if got is None:
                return None
            total += got
        return total
    return None
