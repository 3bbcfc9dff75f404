"""How options look in ``--help``: flags as flags, values by what they take.

Typer labels every option with its Python type (``--overwrite <bool>``, ``--out <path>``,
``LOGS <list[Path]>``). The command and group classes here (passed as Typer's ``cls``) label them
as command-line tools do instead: a flag (``--overwrite``, ``--help``) shows no value, and a value
shows what it takes (``TEXT``, ``INTEGER``, ``NUMBER``, ``PATH``; ``PATH...`` where it repeats;
choices as ``a|b``). An option that declares its own ``metavar`` keeps it.
"""

from __future__ import annotations

import re
from typing import Any

from typer.core import TyperArgument, TyperCommand, TyperGroup, TyperOption

NAMES = {"str": "TEXT", "int": "INTEGER", "float": "NUMBER", "path": "PATH", "Path": "PATH", "bool": "BOOL"}
"""Typer's type names -> the label shown."""


def value_label(shown: str) -> str:
    """The label of a value of Typer's type display ``shown`` (``<str>``, ``<list[Path]>``, ``<a|b>``)."""
    m = re.fullmatch(r"<(list\[)?(.*?)\]?>", shown)
    if m is None:
        return shown
    inner, many = m.group(2), bool(m.group(1))
    return NAMES.get(inner, inner if "|" in inner else inner.upper()) + ("..." if many else "")


def label(param: Any, ctx: Any) -> None:
    """Give ``param`` its help label (once; an explicit ``metavar`` wins)."""
    if getattr(param, "_navida_label", False):
        return
    param._navida_label = True
    if isinstance(param, TyperOption):
        if param.metavar is None:
            param.metavar = "" if (param.is_flag or param.count) else value_label(param.display_type(ctx))
    elif isinstance(param, TyperArgument):  # the name stays the argument's; only its type column changes
        shown = value_label(param.display_type(ctx))
        param.display_type_rich = lambda ctx: shown  # type: ignore[method-assign]


class Command(TyperCommand):
    """A command whose options are labelled by :func:`label`."""

    def get_params(self, ctx: Any) -> list[Any]:
        params = super().get_params(ctx)
        for p in params:
            label(p, ctx)
        return params


class Group(TyperGroup):
    """A command group whose own options (``--install-completion``, ``--help``) are labelled likewise."""

    def get_params(self, ctx: Any) -> list[Any]:
        params = super().get_params(ctx)
        for p in params:
            label(p, ctx)
        return params
