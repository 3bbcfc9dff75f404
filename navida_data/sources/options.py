"""Options, each declared once: a field of a config dataclass made with :func:`option`
(:mod:`navida_data.core.options`: its help, bounds, CLI spelling; choices are a ``StrEnum``): every
source's config, and ingest's own (:class:`~navida_data.stages.ingest.IngestConfig` with the shard
writer's sizes, :class:`~navida_data.storage.shards.WriterConfig`).

From those fields come the pipeline's strict keys of the ``[ingest]`` table (:func:`section_fields`,
used by :mod:`navida_data.pipeline`; an option with a ``table`` is in that sub-table, ``[ingest.shards]``),
the ``ingest`` subcommand's options (:func:`cli_parameters`, used by :mod:`navida_data.cli.ingest`),
and the config itself from either's values, by keyword (:func:`make_config`). A nested config whose
fields are options of the config itself (the image checks, :class:`~navida_data.sources.frames.FrameCheck`;
the shard sizes) is an ``option(group=True)``.
"""

from __future__ import annotations

import inspect
import types
from dataclasses import MISSING, Field, dataclass, fields, replace
from enum import Enum
from pathlib import Path
from typing import Annotated, Any, Union, get_args, get_origin, get_type_hints

from navida_data.core.options import Opt, option
from navida_data.core.tables import Key, Table
from navida_data.errors import ConfigError

__all__ = ["Opt", "Spec", "check_paths", "cli_parameters", "cli_values", "make_config", "option", "section_fields",
           "specs"]


@dataclass(frozen=True)
class Spec:
    """One option of a config: its field, key, resolved type, default (``MISSING``: required), and
    the nested field holding it (``group``), if any."""

    name: str
    key: str
    type: Any
    default: Any
    opt: Opt
    group: str = ""

    @property
    def required(self) -> bool:
        return self.default is MISSING


def _default(f: Field[Any]) -> Any:
    if f.default is not MISSING:
        return f.default
    return f.default_factory() if f.default_factory is not MISSING else MISSING


def specs(cls: type) -> list[Spec]:
    """The options of config dataclass ``cls``, in field order, a group's in its place."""
    hints = get_type_hints(cls)
    out: list[Spec] = []
    for f in fields(cls):
        opt = f.metadata.get("option")
        if opt is None:
            continue
        if opt.group:
            out += [replace(s, group=f.name) for s in specs(hints[f.name])]
        else:
            out.append(Spec(f.name, opt.key or f.name, hints[f.name], _default(f), opt))
    return out


def unwrap(tp: Any) -> tuple[Any, bool]:
    """(the type, whether None is allowed) of ``X | None``."""
    if get_origin(tp) in (Union, types.UnionType) and type(None) in get_args(tp):
        rest = [a for a in get_args(tp) if a is not type(None)]
        return (rest[0] if len(rest) == 1 else Union[tuple(rest)]), True  # noqa: UP007
    return tp, False


def _tuple_item(tp: Any) -> tuple[Any, int | None] | None:
    """(item type, fixed length or None) of a ``tuple[X, ...]`` or ``tuple[X, X, X]``; None otherwise."""
    if get_origin(tp) is not tuple:
        return None
    args = get_args(tp)
    if len(args) == 2 and args[1] is Ellipsis:
        return args[0], None
    return args[0], len(args)


def is_enum(tp: Any) -> bool:
    return isinstance(tp, type) and issubclass(tp, Enum)


# -- the pipeline's keys -------------------------------------------------------------------------

def _key(tp: Any, opt: Opt, required: bool = False) -> Key:
    """The pipeline table's :class:`~navida_data.core.tables.Key` of an option of type ``tp``."""
    item = _tuple_item(tp)
    if item is not None:
        inner = _key(item[0], replace(opt, ge=None, gt=None, le=None, lt=None, negation=""))
        return Key("list", item=inner, min_length=item[1] or opt.min_items, max_length=item[1],
                   or_bool=bool(opt.negation), required=required)
    if tp is Path:
        kw: dict[str, Any] = {"kind": "str", "min_length": 1}
    elif is_enum(tp):
        kw = {"kind": "choice", "enum": tp}    # TOML gives the value, a string
    elif tp is str:
        kw = {"kind": "str", "min_length": opt.min_length or None}
    elif tp in (int, float):
        kw = {"kind": tp.__name__, "ge": opt.ge, "gt": opt.gt, "le": opt.le, "lt": opt.lt}
    elif tp is bool:
        kw = {"kind": "bool"}
    else:
        raise TypeError(f"an option of type {tp!r} has no pipeline key kind")
    return Key(**kw, or_bool=bool(opt.negation), required=required)  # negatable: true, the default; false: off


def section_fields(cls: type) -> dict[str, Key]:
    """The keys of ``cls``'s options in a pipeline section (:class:`~navida_data.core.tables.Key`): required
    options are required, the others may be left out (the config's default). The options of a ``table`` are
    one key of that name, a sub-table of theirs."""
    out: dict[str, Key] = {}
    tables: dict[str, dict[str, Key]] = {}
    for s in specs(cls):
        tp, _ = unwrap(s.type)
        (tables.setdefault(s.opt.table, {}) if s.opt.table else out)[s.key] = _key(tp, s.opt, s.required)
    for name, keys in tables.items():
        out[name] = Key("table", table=Table(f"{cls.__name__}{name.title()}", keys))
    return out


def check_paths(cls: type, values: dict[str, Any], base: Path) -> list[tuple[str, str, Path]]:
    """(key, kind, resolved path) of every given input path that is not a file / directory."""
    out = []
    for s in specs(cls):
        v = values.get(s.key)
        if s.opt.path and v is not None:
            p = base / v
            if not (p.is_file() if s.opt.path == "file" else p.is_dir()):
                out.append((s.key, s.opt.path, p))
    return out


# -- the config from values -----------------------------------------------------------------------

def _convert(tp: Any, v: Any, base: Path | None) -> Any:
    tp, _ = unwrap(tp)
    if v is None:
        return None
    item = _tuple_item(tp)
    if item is not None:
        return tuple(_convert(item[0], x, base) for x in v)
    if tp is Path:
        return Path(v) if base is None else base / Path(v)
    return v


def make_config(cls: type, values: dict[str, Any], base: Path | None = None, where: str = "") -> Any:
    """``cls`` from option values by key (a key left out keeps the default; a group's keys make
    its nested config); paths relative to ``base`` when given. A config's own check that fails is
    a :class:`ConfigError`, prefixed with ``where``."""
    own: dict[str, Any] = {}
    groups: dict[str, dict[str, Any]] = {}
    for s in specs(cls):
        if s.key in values:
            v = _convert(s.type, values[s.key], base)
            (groups.setdefault(s.group, {}) if s.group else own)[s.name] = v
    hints = get_type_hints(cls)
    try:
        for g, kw in groups.items():
            own[g] = hints[g](**kw)
        return cls(**own)
    except (ConfigError, TypeError, ValueError) as e:
        if not where:
            raise
        raise ConfigError(f"{where}: {e}") from None


# -- the CLI --------------------------------------------------------------------------------------

def _cli_type(s: Spec) -> Any:
    tp, optional = unwrap(s.type)
    if s.opt.argument:
        item = _tuple_item(tp)
        return tp if item is None else list.__class_getitem__(item[0])
    if _tuple_item(tp) is not None or is_enum(tp):
        tp = str  # a tuple as one string; a choice checked by the config, which names the choices
    return tp | None if optional or (s.default is None) else tp


def _cli_default(s: Spec) -> Any:
    if s.required:
        return inspect.Parameter.empty
    tp, _ = unwrap(s.type)
    if _tuple_item(tp) is not None and s.default is not None and not s.opt.argument:
        return s.opt.sep.join(map(str, s.default))
    return s.default.value if isinstance(s.default, Enum) else s.default


def cli_parameters(cls: type) -> list[inspect.Parameter]:
    """The ``ingest`` subcommand's parameters for ``cls``'s options (keyword-only, typer-annotated),
    required ones first."""
    import typer

    params = []
    for s in specs(cls):
        tp, _ = unwrap(s.type)
        if s.opt.argument:
            info: Any = typer.Argument(help=s.opt.help, show_default=False)
        else:
            flags = s.opt.flags or ("--" + s.key.replace("_", "-"),)
            meta = "|".join(str(m.value) for m in tp) if is_enum(tp) else None
            info = typer.Option(*flags, help=s.opt.help, metavar=meta)
        params.append(inspect.Parameter(s.key, inspect.Parameter.KEYWORD_ONLY, default=_cli_default(s),
                                        annotation=Annotated[_cli_type(s), info]))
        if s.opt.negation:
            params.append(inspect.Parameter(f"no_{s.key}", inspect.Parameter.KEYWORD_ONLY, default=False,
                                            annotation=Annotated[bool, typer.Option(s.opt.negation,
                                                                                    help=s.opt.negation_help)]))
    return sorted(params, key=lambda p: p.default is not inspect.Parameter.empty)


def cli_values(cls: type, kw: dict[str, Any]) -> dict[str, Any]:
    """Option values by key from the subcommand's parameters (``kw``: popped): a tuple given as one
    string is split at its separator, a negation flag that is set gives ``False``."""
    out: dict[str, Any] = {}
    for s in specs(cls):
        v = kw.pop(s.key)
        tp, _ = unwrap(s.type)
        if _tuple_item(tp) is not None and isinstance(v, str):
            v = tuple(x.strip() for x in v.split(s.opt.sep) if x.strip())
        if s.opt.negation and kw.pop(f"no_{s.key}"):
            v = False
        out[s.key] = v
    return out
