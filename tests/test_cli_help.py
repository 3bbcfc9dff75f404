"""The command line as people expect it: flags shown as flags, values by what they take, completion."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from navida_data.cli.main import COMMANDS, GROUPS, app

runner = CliRunner()
SUBCOMMANDS = {"ingest": ["synthetic", "navida", "streamvln", "vlnce", "mcap"],
               "export": ["navida-jsonl", "messages", "rerun"]}
EVERY = [[], *([n] for n, _, _ in COMMANDS), *([g, s] for g, _ in GROUPS for s in SUBCOMMANDS[g])]


@pytest.mark.parametrize("command", EVERY, ids=lambda c: " ".join(c) or "navida-data")
def test_help_shows_flags_as_flags_and_values_by_what_they_take(command):
    res = runner.invoke(app, [*command, "--help"], terminal_width=200)
    assert res.exit_code == 0, res.output
    assert not re.search(r"<(bool|str|int|float|path|list\[[^>]*\])>", res.output), res.output
    for line in res.output.splitlines():  # a flag's row: the flag, then straight its help
        if re.search(r"│\s+--(help|overwrite|strict|embed-images|json)\b", line):
            assert not re.search(r"--[\w-]+\s+(-\w\s+)?[A-Z]{3,}", line), line


def test_value_options_say_what_they_take():
    out = runner.invoke(app, ["build", "--help"], terminal_width=200).output
    assert re.search(r"--out\s+-o\s+PATH", out) and re.search(r"--workers\s+-j\s+INTEGER", out)
    out = runner.invoke(app, ["ingest", "mcap", "--help"], terminal_width=200).output
    assert re.search(r"logs\.\.\.\s+PATH\.\.\.", out)


def test_shell_completion_installs_and_completes(tmp_path):
    res = runner.invoke(app, ["--help"], terminal_width=200)
    assert "--install-completion" in res.output and "--show-completion" in res.output
    env = {**os.environ, "_NAVIDA_DATA_COMPLETE": "complete_bash", "COMP_WORDS": "navida-data build-",
           "COMP_CWORD": "1"}
    done = subprocess.run([sys.executable, "-c", "import sys; sys.argv[0] = 'navida-data'; "
                           "from navida_data.cli.main import main; main()"], env=env, capture_output=True, text=True,
                          timeout=60)
    assert set(done.stdout.split()) == {"build-ids", "build-vln"}, done.stdout + done.stderr


def _one_json(args):
    res = CliRunner().invoke(app, [str(a) for a in args], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)  # the whole of stdout is one JSON object: the tables went to stderr


def test_every_stage_command_prints_its_summary_as_one_json_object(tmp_path):
    d = tmp_path / "d"
    ing = _one_json(["ingest", "synthetic", "--episodes", 2, "--seed", 1, "--out", d, "--workers", 1, "--json"])
    assert ing["stage"] == "ingest" and ing["counts"]["ingested"] == 2 and ing["seconds"] >= 0
    assert ing["outputs"]["rejects"] == [str(d / "rejects.jsonl")] and Path(ing["outputs"]["frames"][0]).exists()
    ch = _one_json(["chunk", d, "--workers", 1, "--json"])
    assert ch["stage"] == "chunk" and ch["complete"] and ch["counts"] and ch["shards_written"] == 1
    for cmd, table in (("build-ids", "ids"), ("build-vln", "vln")):
        s = _one_json([cmd, d, "--workers", 1, "--json"])
        assert s["stage"] == table and all(Path(p).exists() for p in s["outputs"][table])
    again = _one_json(["chunk", d, "--workers", 1, "--json"])
    assert (again["shards_written"], again["shards_resumed"]) == (0, 1)
    pipe = tmp_path / "p.toml"
    pipe.write_text('[ingest]\nsource = "synthetic"\nepisodes = 2\n[chunk]\n[ids]\n[vln]\n[engine]\nworkers = 1\n')
    b = _one_json(["build", pipe, "--out", tmp_path / "b", "--json"])
    assert list(b["stages"]) == ["ingest", "chunk", "ids", "vln"] and b["complete"] and b["seconds"] >= 0


@pytest.mark.parametrize("command", [[], ["ingest"], ["export"]], ids=lambda c: " ".join(c) or "navida-data")
def test_the_lazy_app_lists_what_the_whole_app_lists(command):
    """``main`` runs the lazy app (commands listed from their source, built when they run): its help is the
    whole app's, byte for byte, and a mistyped command gets the same suggestion."""
    from navida_data.cli.main import lazy_app

    lazy = runner.invoke(lazy_app(), [*command, "--help"], terminal_width=200)
    assert lazy.exit_code == 0 and lazy.output == runner.invoke(app, [*command, "--help"], terminal_width=200).output
    typo = runner.invoke(lazy_app(), [*command, "bulid-vln" if not command else "x"], terminal_width=200)
    assert typo.exit_code == 2 and typo.output == runner.invoke(app, [*command, "bulid-vln" if not command else "x"],
                                                                terminal_width=200).output
    if not command:
        assert "Did you mean 'build-vln'" in typo.output


def _ingest_args(kind: str, tmp: Path) -> list:
    """``ingest KIND`` arguments for a small input of each source kind."""
    from tests import fixtures
    from tests.conftest import R2R_VAL_SEEN
    from tests.mcap_logs import write_log

    if kind == "navida":
        ann, images = fixtures.write_navida(tmp / "in", [fixtures.navida_line(1, "v1", [1, 1, 2, 1, 0])], {"v1": 5})
        return ["--annotations", ann, "--images", images]
    if kind == "streamvln":
        ann, root = fixtures.write_streamvln(tmp / "in", [fixtures.streamvln_entry(1, "v1", [1, 1, 2, 1])], {"v1": 5})
        return ["--annotations", ann, "--root", root]
    if kind == "vlnce":
        if not R2R_VAL_SEEN.exists():
            pytest.skip("shared R2R-CE data not present")
        ep, gt = fixtures.write_vlnce_subset(R2R_VAL_SEEN, tmp / "in", 2)
        return ["--episodes", ep, "--gt", gt]
    write_log(tmp / "robot.mcap", "cdr_odom")
    return [tmp / "robot.mcap"]


@pytest.mark.parametrize("kind", [k for k in SUBCOMMANDS["ingest"] if k != "synthetic"])
def test_every_ingest_command_prints_its_summary_as_one_json_object(kind, tmp_path):
    """``--json`` on each ``ingest`` subcommand (synthetic is above): one JSON object on stdout."""
    d = tmp_path / "d"
    ing = _one_json(["ingest", kind, *_ingest_args(kind, tmp_path), "--out", d, "--workers", 1, "--json",
                     "--max-reject-fraction", 1])
    assert ing["stage"] == "ingest" and ing["complete"] and ing["seconds"] >= 0
    assert ing["counts"]["ingested"] >= 1 and Path(ing["outputs"]["trajectories"][0]).exists()
