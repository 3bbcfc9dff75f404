"""navida-data's command line: wiring of the commands, and the one-line error policy.

A command's module is imported only when that command runs (``navida-data chunk`` imports neither
the ingest sources with OpenCV nor the trainer's torch, and ``--help`` imports no command module at all):
:func:`main` runs :func:`lazy_app`, which lists every command by name and help (read from the command
modules' source, not imported) and builds only the command named on the command line; ``app`` (for
tests) is the whole app, every command built, from :func:`build_app`.

The work commands (:data:`DIRECT`) are called straight from the command line when
:func:`navida_data.cli.fastparse.parse` reads it (Typer's parse imports pydantic and builds a validator
per option), and their processes never import pandas: pyarrow imports it on its first array only to
ask whether the input is a pandas object (about 0.3 s of CPU, the largest part of a stage's start-up).
"""


from __future__ import annotations

import ast
import importlib
import os
import sys
from collections.abc import Callable
from functools import cache, partial
from pathlib import Path
from typing import Any

import typer

from navida_data import __version__
from navida_data.cli.help import Command, Group, LazyGroup, Loader, typer_command

GROUPS: tuple[tuple[str, str], ...] = (("ingest", "navida_data.cli.ingest"), ("export", "navida_data.cli.export"))
"""Sub-command groups: (name, module with an ``app``)."""

COMMANDS: tuple[tuple[str, str, str], ...] = (
    ("chunk", "stages:chunk", "Example: navida-data chunk data/synth --p 0.7 --n 3 --seed 0"),
    ("build-ids", "stages:build_ids", "Example: navida-data build-ids data/synth --embed-images"),
    ("build-vln", "stages:build_vln", "Example: navida-data build-vln data/synth --history 8"),
    ("build", "stages:build", "Example: navida-data build pipelines/synthetic.toml --out shards"),
    ("stats", "report:stats", "Example: navida-data stats shards --plot stats.png"),
    ("validate", "report:validate", "Example: navida-data validate shards"),
    ("inspect", "report:inspect", "Example: navida-data inspect shards --sample synth-s0-000000:ids:00:000 "
     "--out sample.png"),
    ("report", "site:report", "Example: navida-data report shards --out report"),
    ("schemas", "report:schemas", "Example: navida-data schemas --out schemas"),
    ("train", "train:train", "Example: navida-data train shards --objective vln+ids --steps 200 --out runs/ck.pt"),
    ("eval-nav", "train:eval_nav", "Example: navida-data eval-nav runs/ck.pt shards --split val_unseen"),
    ("eval-ids", "train:eval_ids", "Example: navida-data eval-ids runs/ck.pt shards --split val_unseen"),
)
"""Top-level commands: (name, ``module:function`` in ``navida_data.cli``, epilog), in help order."""

NAMES = {name for name, _ in GROUPS} | {name for name, _, _ in COMMANDS}

DIRECT = ("ingest", "chunk", "build-ids", "build-vln", "build")
"""Commands run without Typer's parse when :mod:`~navida_data.cli.fastparse` reads their command line, in
processes where pandas cannot be imported (nothing they run uses it)."""

SINGLE_THREADED_BLAS = ("chunk", "build-ids", "build-vln")
"""Commands that use no linear algebra: OpenBLAS need not start a thread per core when numpy is
imported (about 55 ms of CPU per process, most of a small stage's start-up)."""


def _version(value: bool) -> None:
    if value:
        typer.echo(f"navida-data {__version__}")
        raise typer.Exit()


def _root(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="Print the version and exit.")) -> None:
    """Build NaVIDA's HPAC-chunked IDS and VLN training data."""


def build_app(only: str | None = None, cls: type[Group] = Group) -> typer.Typer:
    """The command-line app: every command, or only the command ``only`` (the others' modules are
    not imported)."""
    app = typer.Typer(name="navida-data", help="Build NaVIDA's HPAC-chunked IDS and VLN training data.",
                      no_args_is_help=True, pretty_exceptions_enable=False, cls=cls)
    app.callback()(_root)
    for name, target, epilog in COMMANDS:
        if only in (None, name):
            _register(app, name, target, epilog)
    for name, module in GROUPS:
        if only in (None, name):
            app.add_typer(importlib.import_module(module).app, name=name)
    return app


def _register(app: typer.Typer, name: str, target: str, epilog: str) -> None:
    module, fn = target.split(":")
    app.command(name, epilog=epilog, cls=Command)(getattr(importlib.import_module(f"navida_data.cli.{module}"), fn))


@cache
def _source_tree(module: str) -> ast.Module | None:
    """The parsed source of ``navida_data.cli.MODULE`` (None where the package ships no source)."""
    try:
        return ast.parse((Path(__file__).parent / f"{module}.py").read_text(encoding="utf-8"))
    except (OSError, SyntaxError, ValueError):
        return None


def command_help(target: str) -> str:
    """The help of command ``module:function`` as Typer shows it (its docstring), read from the module's
    source without importing it."""
    module, fn = target.split(":")
    tree = _source_tree(module)
    for node in tree.body if tree is not None else ():
        if isinstance(node, ast.FunctionDef) and node.name == fn:
            return ast.get_docstring(node) or ""
    return getattr(importlib.import_module(f"navida_data.cli.{module}"), fn).__doc__ or ""  # no source: import


def group_help(module: str) -> str:
    """The help of command group ``module`` (its ``typer.Typer(help=...)``), read likewise."""
    tree = _source_tree(module.rpartition(".")[2])
    for node in ast.walk(tree) if tree is not None else ():
        if isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) == "Typer":
            for kw in node.keywords:
                if kw.arg == "help":
                    return str(ast.literal_eval(kw.value))
    return str(importlib.import_module(module).app.info.help or "")


def _group_loader(module: str) -> Loader:
    def load() -> Any:
        mod = importlib.import_module(module)
        return typer.main.get_group(getattr(mod, "lazy_app", lambda: mod.app)())
    return load


class Root(LazyGroup):
    """The top-level group as :func:`main` runs it: every command listed (:data:`COMMANDS`, then
    :data:`GROUPS`, as :func:`build_app` orders them), a command's module imported when it runs."""

    def lazy_commands(self) -> dict[str, tuple[str | Callable[[], str], Loader]]:
        out: dict[str, tuple[str | Callable[[], str], Loader]] = {}
        for name, target, epilog in COMMANDS:
            register = partial(_register, name=name, target=target, epilog=epilog)
            out[name] = (partial(command_help, target), partial(typer_command, register))
        for name, module in GROUPS:
            out[name] = (partial(group_help, module), _group_loader(module))
        return out


def lazy_app() -> typer.Typer:
    """The app :func:`main` runs: the same commands, help and order as :func:`build_app`'s, none built
    until it runs."""
    return build_app("", cls=Root)


def command_of(argv: list[str]) -> str | None:
    """The command an argument list runs (its first argument when that names a command), else None."""
    return argv[0] if argv and argv[0] in NAMES else None


class NoPandas:
    """An import finder under which ``import pandas`` fails (naming the command): pyarrow then takes pandas
    as not installed, and code that did need it fails loudly instead of paying for it unseen."""

    def __init__(self, command: str) -> None:
        self.command = command

    def find_spec(self, name: str, path: Any = None, target: Any = None) -> None:
        if name.partition(".")[0] == "pandas":
            raise ModuleNotFoundError(f"navida-data {self.command} runs without pandas", name=name)


def direct_call(argv: list[str]) -> tuple[Callable[..., Any], dict[str, Any]] | None:
    """(the command's function, its keyword arguments) for a :data:`DIRECT` command line that
    :mod:`~navida_data.cli.fastparse` reads; None where Typer parses it."""
    if not argv or argv[0] not in DIRECT:
        return None
    from navida_data.cli.fastparse import parse

    target = dict((name, t) for name, t, _ in COMMANDS).get(argv[0])
    if target is not None:
        module, name = target.split(":")
        fn, rest = getattr(importlib.import_module(f"navida_data.cli.{module}"), name), argv[1:]
    else:  # ``ingest KIND``: only that source's function is built
        from navida_data.cli.ingest import SUBCOMMANDS, function

        if len(argv) < 2 or argv[1] not in SUBCOMMANDS:
            return None
        fn, rest = function(argv[1]), argv[2:]
    kwargs = parse(fn, rest)
    return None if kwargs is None else (fn, kwargs)


def __getattr__(name: str) -> Any:
    if name == "app":  # the whole app, for typer's test runner and ``python -m``
        return build_app()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def main() -> None:
    """Entry point: a NavidaError (or an OS error such as a full disk) is one line on stderr and
    exit 1; usage errors are Typer's. ``NAVIDA_DEBUG=1`` shows the traceback."""
    from navida_data.errors import NavidaError

    command = command_of(sys.argv[1:])
    if command in SINGLE_THREADED_BLAS:  # before numpy is imported; a user's own setting wins
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
            os.environ.setdefault(var, "1")
    if command in DIRECT and "pandas" not in sys.modules:  # pyarrow's probe finds no pandas
        sys.meta_path.insert(0, NoPandas(command))
    try:
        call = direct_call(sys.argv[1:])
        if call is None:
            lazy_app()()
        else:
            call[0](**call[1])
    except (NavidaError, OSError) as e:
        if os.environ.get("NAVIDA_DEBUG"):
            raise
        print(f"navida-data: error: {e}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:
        print("navida-data: interrupted; run the same command again to resume", file=sys.stderr)
        sys.exit(130)
