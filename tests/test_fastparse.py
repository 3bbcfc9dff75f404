"""cli/fastparse.py: a command line it reads gets exactly the values Typer gives; any other is Typer's."""

from __future__ import annotations

import importlib
import inspect
import sys
from enum import Enum
from pathlib import Path
from typing import Annotated, Any

import pytest
import typer
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from navida_data.cli import fastparse, main

SAFE = st.text("abcxyz019_./,", min_size=1, max_size=8).filter(lambda s: not s.startswith("-"))


def direct_commands() -> dict[str, Any]:
    """The function of every command :data:`main.DIRECT` runs, by its command line prefix."""
    out = {}
    for name in main.DIRECT:
        if name in dict(main.GROUPS):
            group = importlib.import_module(dict(main.GROUPS)[name]).app
            out.update({f"{name} {c.name}": c.callback for c in group.registered_commands})
        else:
            module, fn = dict((n, t) for n, t, _ in main.COMMANDS)[name].split(":")
            out[name] = getattr(importlib.import_module(f"navida_data.cli.{module}"), fn)
    return out


COMMANDS = direct_commands()


def typer_kwargs(fn: Any, argv: list[str]) -> dict[str, Any] | None:
    """The keyword arguments Typer calls ``fn`` with for ``argv``, or None when it refuses the line."""
    got: dict[str, Any] = {}

    def record(**kw: Any) -> None:
        got.update(kw)

    record.__signature__ = inspect.signature(fn, eval_str=True)  # type: ignore[attr-defined]
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    app.command()(record)
    r = CliRunner().invoke(app, argv)
    return dict(got) if r.exit_code == 0 and not r.exception else None


def value_text(draw: Any, tp: Any) -> str:
    if tp is int:
        return str(draw(st.integers(-3, 10_000)))
    if tp is float:
        return repr(draw(st.floats(0, 1000, allow_nan=False) | st.sampled_from([0.0, 0.7, 1e-5, 15.0])))
    if isinstance(tp, type) and issubclass(tp, Enum):
        return str(draw(st.sampled_from([m.value for m in tp])))
    return str(draw(SAFE))


@st.composite
def command_line(draw: Any, fn: Any) -> list[str]:
    """A valid command line for ``fn``: every required parameter, some optional ones, in any order, with
    ``--name value`` or ``--name=value``."""
    params = [fastparse._Param(p) for p in inspect.signature(fn, eval_str=True).parameters.values()]
    options: list[list[str]] = []
    positionals: list[str] = []
    for p in params:
        required = p.default is inspect.Parameter.empty
        if p.positional:
            n = draw(st.integers(1, 3)) if p.is_list else 1
            positionals += [value_text(draw, p.type) for _ in range(n)]
            continue
        if not required and not draw(st.booleans()):
            continue
        if p.flags:
            options.append([draw(st.sampled_from(sorted(p.flags)))])
        else:
            opt = draw(st.sampled_from(p.names))
            text = value_text(draw, p.type)
            options.append([f"{opt}={text}"] if opt.startswith("--") and draw(st.booleans()) else [opt, text])
    options = draw(st.permutations(options))
    cut = draw(st.integers(0, len(options)))
    return [x for o in options[:cut] for x in o] + positionals + [x for o in options[cut:] for x in o]


@pytest.mark.parametrize("name", sorted(COMMANDS))
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_a_valid_command_line_is_read_here_with_typers_values(name: str, data: Any) -> None:
    fn = COMMANDS[name]
    argv = data.draw(command_line(fn))
    fast = fastparse.parse(fn, argv)
    assert fast is not None, argv
    assert fast == typer_kwargs(fn, argv), argv


@st.composite
def any_line(draw: Any, fn: Any) -> list[str]:
    """Token soup from the command's own option names, values that Typer may read differently, and junk."""
    params = [fastparse._Param(p) for p in inspect.signature(fn, eval_str=True).parameters.values()]
    names = [n for p in params for n in [*p.names, *p.flags]]
    token = st.sampled_from(names) | st.sampled_from(["1", "-1", "1.5", "+2", "1_0", " 3", "0x1", "", "-", "--",
                                                       "--help", "--nope", "-j2", "nan", "x", "ids", "a,b"]) | SAFE
    return draw(st.lists(token, max_size=8))


@pytest.mark.parametrize("name", sorted(COMMANDS))
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_any_command_line_read_here_is_read_the_same_by_typer(name: str, data: Any) -> None:
    fn = COMMANDS[name]
    argv = data.draw(any_line(fn))
    fast = fastparse.parse(fn, argv)
    if fast is not None:
        assert fast == typer_kwargs(fn, argv), argv


def test_lines_typer_must_read_are_left_to_it() -> None:
    chunk = COMMANDS["chunk"]
    for argv in (["d", "--help"], ["d", "--seed", "1.5"], ["d", "--seed", "1_000"], ["d", "-j2"], ["d", "--nope"],
                 ["d", "--seed", "1", "--seed", "2"], [], ["d", "e"], ["d", "--seed"], ["d", "--ids-per", "RECORD"]):
        assert fastparse.parse(chunk, argv) is None, argv
    assert fastparse.parse(chunk, ["d", "--seed", "-1"]) is not None


def test_declarations_with_checks_are_left_to_typer() -> None:
    def ranged(n: Annotated[int, typer.Option(min=0)] = 1) -> None: ...
    def exists(p: Annotated[Path, typer.Argument(exists=True)]) -> None: ...
    def called(x: Annotated[str, typer.Option(callback=lambda v: v)] = "") -> None: ...
    def env(x: Annotated[str, typer.Option(envvar="X")] = "") -> None: ...

    for fn, argv in ((ranged, ["--n", "2"]), (exists, ["p"]), (called, ["--x", "a"]), (env, [])):
        assert fastparse.parse(fn, argv) is None


def test_main_calls_a_work_command_without_typer_and_leaves_help_to_it(monkeypatch: pytest.MonkeyPatch,
                                                                       tmp_path: Path) -> None:
    seen: list[Any] = []
    monkeypatch.setattr(main, "lazy_app", lambda: lambda: seen.append(("typer", sys.argv[1])))
    import navida_data.stages.chunk as chunk_stage

    monkeypatch.setattr(chunk_stage, "run_chunk", lambda *a, **k: seen.append(("run", a[0])) or {"counts": {}})
    monkeypatch.setattr(sys, "meta_path", list(sys.meta_path))
    monkeypatch.setattr(sys, "argv", ["navida-data", "chunk", str(tmp_path), "--workers", "1"])
    main.main()
    assert seen == [("run", tmp_path)]
    monkeypatch.setattr(sys, "argv", ["navida-data", "chunk", str(tmp_path), "--help"])
    main.main()
    assert seen[-1] == ("typer", "chunk")
