"""How options look in ``--help``: flags as flags, values by what they take.

Typer labels every option with its Python type (``--overwrite <bool>``, ``--out <path>``,
``LOGS <list[Path]>``). The command and group classes here (passed as Typer's ``cls``) label them
as command-line tools do instead: a flag (``--overwrite``, ``--help``) shows no value, and a value
shows what it takes (``TEXT``, ``INTEGER``, ``NUMBER``, ``PATH``; ``PATH...`` where it repeats;
choices as ``a|b``). An option that declares its own ``metavar`` keeps it.
"""

from __future__ import annotations

import re
from collections.abc import Callable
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


Loader = Callable[[], Any]
"""Builds a click command (``Command``/``Group`` as Typer makes them) when it is called."""


class LazyGroup(Group):
    """A command group whose commands are listed by name and help without importing their modules:
    a command's module is imported, and the command built, only when the command runs (``--help``,
    completion and a mistyped name need no command module).

    A subclass gives :meth:`lazy_commands`: name -> (its help, or a function giving it; a :data:`Loader`),
    in help order. Commands Typer registered on the group itself stay as they are."""

    def lazy_commands(self) -> dict[str, tuple[str | Callable[[], str], Loader]]:
        return {}

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._lazy = {name: v for name, v in self.lazy_commands().items() if name not in self.commands}
        for name in self._lazy:  # listed in place; replaced by the real command when it runs
            self.commands[name] = Command(name=name)

    def _describe(self) -> None:
        """Give every listed, not yet built command its help (read only for help and completion)."""
        for name, (doc, _) in self._lazy.items():
            if self.commands[name].help is None:
                self.commands[name].help = doc if isinstance(doc, str) else doc()

    def resolve_command(self, ctx: Any, args: list[str]) -> Any:
        if args and args[0] in self._lazy:
            name = args[0]
            cmd = self._lazy.pop(name)[1]()
            cmd.name = name
            self.commands[name] = cmd
        return super().resolve_command(ctx, args)

    def format_help(self, ctx: Any, formatter: Any) -> None:
        self._describe()
        super().format_help(ctx, formatter)

    def shell_complete(self, ctx: Any, incomplete: str) -> list[Any]:
        self._describe()
        return super().shell_complete(ctx, incomplete)


def typer_command(register: Callable[[Any], None]) -> Any:
    """The click command that ``register(app)`` registers on an empty Typer app, as Typer builds it
    (a :data:`Loader` for :class:`LazyGroup`)."""
    import typer

    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    register(app)
    return typer.main.get_command(app)
