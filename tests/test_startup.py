"""Start-up: the CLI's hot paths, each run in a fresh process, import no heavy module they do not use.

Deterministic (which modules are in ``sys.modules`` at exit), not timed; ``benchmarks/startup.py`` measures
the CPU seconds.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.fixtures import navida_line, write_navida

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("pandas", "matplotlib", "datasets", "huggingface_hub", "torch", "cv2", "pydantic", "rich.progress",
         "ray", "rerun", "scipy", "pyarrow.compute", "numpy.ma")

# the modules each command line may use (it uses them): everything else in HEAVY must stay out
USES = {
    "--help": set(),
    "ingest": {"cv2"},  # the image check decodes each JPEG
    "build": {"cv2"},  # ingest's image check (the pipeline file is checked without pydantic: core.tables)
}

PROBE = (
    "import atexit, json, sys\n"
    "HEAVY = json.loads(sys.argv[1])\n"
    "atexit.register(lambda: print('MODULES=' + json.dumps([m for m in sys.modules if m in HEAVY or "
    "m.startswith('navida_data.')])))\n"
    "sys.argv = ['navida-data', *sys.argv[2:]]\n"
    "from navida_data.cli.main import main\n"
    "main()\n"
)


SOURCES = {"synthetic": "navida_data.sources.synthetic", "navida": "navida_data.sources.navida",
           "streamvln": "navida_data.sources.streamvln", "vlnce": "navida_data.sources.vlnce",
           "mcap": "navida_data.sources.mcap.source"}
STAGES = {"ingest": "navida_data.stages.ingest", "chunk": "navida_data.stages.chunk", "ids": "navida_data.stages.ids",
          "vln": "navida_data.stages.vln", "build": "navida_data.stages.build"}
COMMAND_MODULES = {f"navida_data.cli.{m}" for m in ("stages", "report", "site", "train", "ingest", "export")}


def loaded_all(*args: object) -> set[str]:
    """The modules of HEAVY and of navida_data that ``navida-data ARGS`` had imported when it exited (it must
    succeed)."""
    env = {**os.environ, "NAVIDA_NO_PROGRESS": "1", "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-c", PROBE, json.dumps(HEAVY), *map(str, args)], capture_output=True,
                       text=True, env=env, cwd=ROOT, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    line = next(x for x in p.stdout.splitlines() if x.startswith("MODULES="))
    return set(json.loads(line.removeprefix("MODULES=")))


def loaded(*args: object) -> set[str]:
    """The modules of HEAVY that ``navida-data ARGS`` had imported when it exited."""
    return {m for m in loaded_all(*args) if m in HEAVY}


def _ours(mods: set[str], names: dict[str, str]) -> set[str]:
    """Which of ``names`` (key -> module) are among ``mods``."""
    return {k for k, m in names.items() if m in mods}


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    root = tmp_path_factory.mktemp("startup")
    actions = [1, 1, 2, 1, 3, 1, 0]
    ann, images = write_navida(root, [navida_line("e0", "v0", actions), navida_line("e1", "v1", actions)],
                               {"v0": len(actions) + 1, "v1": len(actions) + 1})
    pipeline = root / "p.toml"
    pipeline.write_text(f'[ingest]\nsource = "navida"\nannotations = "{ann}"\nimages = "{images}"\n'
                        "[chunk]\n[ids]\n[vln]\n")
    return ann, images, pipeline


def test_help_imports_no_heavy_module() -> None:
    assert loaded("--help") <= USES["--help"]


@pytest.mark.parametrize("args", [["--help"], [], ["ingest", "--help"], ["ingest"]], ids=" ".join)
def test_help_imports_neither_numpy_nor_pyarrow_nor_any_command_stage_or_source(args: list[str]) -> None:
    """``--help`` (and a group's help) lists the commands from their declarations without importing them."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    code = PROBE.replace("HEAVY = json.loads(sys.argv[1])", "HEAVY = ['numpy', 'pyarrow', 'pydantic', 'PIL']")
    p = subprocess.run([sys.executable, "-c", code, "[]", *args], capture_output=True, text=True, env=env, cwd=ROOT,
                       timeout=300)
    assert "Commands" in p.stdout, p.stdout + p.stderr
    mods = set(json.loads(next(x for x in p.stdout.splitlines() if x.startswith("MODULES=")).removeprefix("MODULES=")))
    assert not mods & {"numpy", "pyarrow", "PIL"}, mods
    light = {"navida_data.sources.registry", "navida_data.sources.options"}  # names and option declarations
    assert not any(m.startswith(("navida_data.stages", "navida_data.sources.", "navida_data.storage.shards",
                                 "navida_data.engine")) for m in mods - light), mods
    assert not mods & COMMAND_MODULES - {"navida_data.cli.ingest"}, mods
    if args[:1] != ["ingest"]:
        assert "navida_data.cli.ingest" not in mods and "pydantic" not in mods, mods
    else:  # the group's module, for its subcommands' help lines, and the light option machinery only
        assert _ours(mods, SOURCES) == set(), mods


def test_ingest_imports_only_its_own_source(inputs: tuple[Path, Path, Path], tmp_path: Path) -> None:
    """``ingest X`` imports source X's module and no other source's, and no later stage."""
    ann, images, _ = inputs
    mods = loaded_all("ingest", "navida", "--annotations", ann, "--images", images, "--out", tmp_path / "n",
                      "--workers", 1)
    assert _ours(mods, SOURCES) == {"navida"} and _ours(mods, STAGES) == {"ingest"}, mods
    mods = loaded_all("ingest", "synthetic", "--episodes", 1, "--out", tmp_path / "s", "--workers", 1)
    assert _ours(mods, SOURCES) == {"synthetic"} and _ours(mods, STAGES) == {"ingest"}, mods
    assert "PIL" not in mods and not mods & set(HEAVY) - {"cv2"}, mods  # synthetic frames: no image file to check


def test_each_stage_command_imports_only_what_it_uses(inputs: tuple[Path, Path, Path], tmp_path: Path) -> None:
    ann, images, _ = inputs
    d = tmp_path / "d"
    assert loaded("ingest", "navida", "--annotations", ann, "--images", images, "--out", d, "--workers", 1) \
        <= USES["ingest"]
    uses = {"chunk": {"chunk"}, "build-ids": {"ids", "chunk"}, "build-vln": {"vln"}}  # ids reads chunk's rows
    for stage in ("chunk", "build-ids", "build-vln"):
        mods = loaded_all(stage, d, "--workers", 1)
        assert not mods & set(HEAVY), (stage, mods)
        assert _ours(mods, STAGES) == uses[stage] and not _ours(mods, SOURCES), (stage, mods)
        assert not mods & COMMAND_MODULES - {"navida_data.cli.stages"}, (stage, mods)
    assert (d / "vln").is_dir() and (d / "ids").is_dir()


def test_build_imports_only_what_it_uses(inputs: tuple[Path, Path, Path], tmp_path: Path) -> None:
    _, _, pipeline = inputs
    mods = loaded_all("build", pipeline, "--out", tmp_path / "b", "--workers", 1)
    assert {m for m in mods if m in HEAVY} <= USES["build"]
    assert _ours(mods, SOURCES) == {"navida"}, mods  # the pipeline's source only
    assert json.loads((tmp_path / "b" / "manifest.json").read_text())["stages"]["vln"]


def test_a_stage_command_needing_pandas_fails_loudly(inputs: tuple[Path, Path, Path], tmp_path: Path) -> None:
    """pandas is blocked in a stage command's process: code there that imports it fails, naming the command."""
    code = ("import sys\nsys.argv = ['navida-data', 'chunk', sys.argv[1]]\nimport navida_data.cli.main as m\n"
            "import navida_data.stages.chunk as c\n"
            "def run_chunk(*a, **k):\n    import pandas\n"
            "c.run_chunk = run_chunk\nm.main()\n")
    env = {**os.environ, "NAVIDA_DEBUG": "1", "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, env=env,
                       cwd=ROOT, timeout=300)
    assert p.returncode != 0 and "navida-data chunk runs without pandas" in p.stderr
