import json
import subprocess
import sys

import datasets
from PIL import Image
from typer.testing import CliRunner

from navida_data.cli.main import app
from tests.test_ingest import tree

runner = CliRunner()


def ok(*args):
    res = runner.invoke(app, [str(a) for a in args], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    return res.output


def test_end_to_end_and_load_with_datasets(tmp_path):
    d = tmp_path / "d"
    ok("ingest", "synthetic", "--episodes", 4, "--seed", 3, "--out", d, "--workers", 1)
    ok("chunk", d, "--p", 0.7, "--n", 3, "--seed", 3, "--workers", 1)
    ok("build-ids", d, "--embed-images", "--workers", 1)
    ok("build-vln", d, "--history", 8, "--workers", 1)
    assert "ok" in ok("validate", d)
    s = json.loads(ok("stats", d, "--json", "--plot", tmp_path / "s.png"))
    assert sum(s["episodes"].values()) == 4 and (tmp_path / "s.png").exists()
    assert "atomic actions per chunk" in ok("stats", d)
    ok("inspect", d, "--sample", "synth-s3-000001:ids:00:000", "--out", tmp_path / "i.png")
    ids = datasets.load_dataset(str(d), "ids", split="train")
    vln = datasets.load_dataset(str(d), "vln", split="train")
    assert len(ids) == s["samples"]["ids"] and len(vln) == s["samples"]["vln"]
    assert isinstance(ids[0]["images"][0], Image.Image) and ids[0]["images"][0].size == (320, 240)
    assert vln[0]["frames"][-1]["step"] == vln[0]["start_step"]
    assert ids[0]["target_text"].split(", ")[0].split()[0] in ("forward", "turn", "stop")


def _build(tmp_path, name, seed, workers=2):
    p = tmp_path / f"{name}.toml"
    p.write_text(f'[ingest]\nsource = "synthetic"\nepisodes = 5\nseed = {seed}\nepisodes_per_scene = 5\n'
                 f'[ingest.shards]\nmax_episodes = 2\n[chunk]\nseed = {seed}\n[ids]\n[vln]\nhistory = 8\n'
                 f'[engine]\nworkers = {workers}\n')
    out = tmp_path / name
    ok("build", p, "--out", out)
    return out


def test_builds_are_byte_identical_and_seeds_matter(tmp_path):
    a, b = _build(tmp_path, "a", 1, workers=1), _build(tmp_path, "b", 1, workers=2)
    ta = tree(a)
    assert ta == tree(b)
    assert sum(k.startswith("ids/") for k in ta) == 3
    c = _build(tmp_path, "c", 2)
    chunks = {k: v for k, v in tree(c).items() if k.startswith("chunks/")}
    assert chunks != {k: v for k, v in ta.items() if k.startswith("chunks/")}


def test_errors_are_one_line_and_exit_1(tmp_path):
    res = subprocess.run([sys.executable, "-m", "navida_data", "chunk", str(tmp_path / "nothing")],
                         capture_output=True, text=True)
    assert res.returncode == 1
    assert res.stderr.strip().count("\n") == 0 and "Traceback" not in res.stderr
    assert "no manifest.json" in res.stderr and str(tmp_path / "nothing") in res.stderr
    res = subprocess.run([sys.executable, "-m", "navida_data", "chunk", str(tmp_path / "nothing")],
                         capture_output=True, text=True, env={**__import__("os").environ, "NAVIDA_DEBUG": "1"})
    assert res.returncode == 1 and "Traceback" in res.stderr


def test_usage_and_os_errors_are_one_line(tmp_path):
    res = subprocess.run([sys.executable, "-m", "navida_data", "chunk"], capture_output=True, text=True)
    assert res.returncode == 2 and "Missing argument" in res.stderr and "Traceback" not in res.stderr
    blocker = tmp_path / "file"
    blocker.write_text("")
    res = subprocess.run([sys.executable, "-m", "navida_data", "ingest", "synthetic", "--episodes", "1",
                          "--out", str(blocker / "d")], capture_output=True, text=True)
    assert res.returncode == 1 and res.stderr.startswith("navida-data: error:") and "Traceback" not in res.stderr


def test_version():
    assert "navida-data" in ok("--version")


def test_rebuilt_directory_does_not_load_a_stale_cache(tmp_path):
    d = tmp_path / "d"
    lens = []
    for seed in (1, 2):
        ok("ingest", "synthetic", "--episodes", 3, "--seed", seed, "--out", d, "--workers", 1, "--overwrite")
        ok("chunk", d, "--seed", seed, "--workers", 1)
        out = ok("build-ids", d, "--workers", 1)
        n = int(next(line for line in out.splitlines() if "samples" in line).split("│")[2].strip().replace(",", ""))
        ids = datasets.load_dataset(str(d), "ids", split="train")
        assert len(ids) == n
        lens.append(ids[0]["episode_id"])
    assert lens == ["synth-s1-000000", "synth-s2-000000"]


def test_ingest_commands_for_each_layout(tmp_path):
    from tests.conftest import R2R_VAL_SEEN
    from tests.fixtures import navida_line, streamvln_entry, write_navida, write_streamvln, write_vlnce_subset

    ann, images = write_navida(tmp_path / "n", [navida_line(1, "v", [1, 1, 0]), navida_line(2, "w", [1, 1, 0])],
                               {"v": 3})
    res = runner.invoke(app, ["ingest", "navida", "--annotations", str(ann), "--images", str(images),
                              "--out", str(tmp_path / "dn"), "--workers", "1"])
    assert res.exit_code == 1  # 1 of 2 rejected > 1%: the summary is still printed
    assert "missing_frames" in res.output and "input_episodes" in res.output
    out = ok("ingest", "navida", "--annotations", ann, "--images", images, "--out", tmp_path / "dn",
             "--max-reject-fraction", 0.5, "--workers", 1)
    assert "missing_frames" in out and "ingested" in out
    ann, root = write_streamvln(tmp_path / "s", [streamvln_entry(0, "v", [1, 2])], {"v": 3})
    out = ok("ingest", "streamvln", "--annotations", ann, "--root", root, "--out", tmp_path / "ds", "--workers", 1)
    assert "ingested" in out
    if R2R_VAL_SEEN.exists():
        ep, gt = write_vlnce_subset(R2R_VAL_SEEN, tmp_path / "v", 3)
        ok("ingest", "vlnce", "--episodes", ep, "--gt", gt, "--out", tmp_path / "dv", "--workers", 1)
        ok("chunk", tmp_path / "dv", "--workers", 1)
        rep = json.loads(ok("validate", tmp_path / "dv", "--json"))
        assert rep["ok"] and len(rep["replay"]) == 1 and rep["replay"][0]["max_m"] < 0.5
        res = subprocess.run([sys.executable, "-m", "navida_data", "build-ids", str(tmp_path / "dv")],
                             capture_output=True, text=True)
        assert res.returncode == 1 and "has no frames" in res.stderr and "Traceback" not in res.stderr


def test_broken_annotation_file_is_one_line(tmp_path):
    ann = tmp_path / "annotations.json"
    ann.write_text("[{")
    res = subprocess.run([sys.executable, "-m", "navida_data", "ingest", "streamvln", "--annotations", str(ann),
                          "--root", str(tmp_path), "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert res.returncode == 1 and "Traceback" not in res.stderr
    assert f"{ann}: invalid JSON at line 1" in res.stderr


def test_ingest_subcommands_share_the_common_options():
    import typer

    from navida_data.cli import ingest

    group = typer.main.get_command(ingest.app)
    commands = group.commands  # type: ignore[attr-defined]
    assert set(commands) >= {"synthetic", "navida", "streamvln", "vlnce"}
    for name, cmd in commands.items():
        opts = {o for p in cmd.params for o in p.opts}
        assert {"--out", "--workers", "--shard-episodes", "--strict", "--max-reject-fraction",
                "--overwrite"} <= opts, name
        assert ("--max-pixels" in opts) == (name != "synthetic"), name


def test_verify_images_takes_a_mode(tmp_path):
    from tests.fixtures import navida_line, write_navida

    ann, images = write_navida(tmp_path / "n", [navida_line(1, "v", [1, 1, 0])], {"v": 3})
    common = ["ingest", "navida", "--annotations", ann, "--images", images, "--workers", 1]
    for args, mode in ((["--verify-images", "full"], "full"), (["--no-verify-images"], "none"), ([], "reduced")):
        ok(*common, "--out", tmp_path / mode, *args)
        assert json.loads((tmp_path / mode / "manifest.json").read_text())["stages"]["ingest"]["source"][
            "verify_images"] == mode
    res = runner.invoke(app, [str(a) for a in (*common, "--out", tmp_path / "x", "--verify-images", "fast")])
    assert res.exit_code != 0  # a ConfigError: the CLI's main prints it as one line
    assert "--verify-images (verify_images) must be one of reduced, full, none, got 'fast'" in str(res.exception)


HEAVY = ("datasets", "huggingface_hub", "cv2", "torch", "PIL", "matplotlib", "pyarrow.dataset", "ray", "yaml")
_WATCH = ("import atexit, sys\n"
          "atexit.register(lambda: print('loaded:', ','.join(m for m in {heavy!r} if m in sys.modules)))\n"
          "from navida_data.cli.main import main\n"
          "sys.argv = ['navida-data', *sys.argv[1:]]\n"
          "main()\n")


def test_sample_stage_commands_import_nothing_heavy(synth_dataset, tmp_path):
    """chunk, build-ids and build-vln (card included) start without datasets, huggingface_hub,
    OpenCV, torch, PIL, matplotlib, pyarrow.dataset, Ray or PyYAML (the card: storage.card.block_yaml): start-up
    is most of a small build."""
    import shutil

    d = tmp_path / "d"
    shutil.copytree(synth_dataset, d)
    for args in (["chunk", d, "--seed", 7], ["build-ids", d], ["build-vln", d]):
        # nor pandas in the sample builders (pyarrow's pa.array imports it: they build from buffers)
        code = _WATCH.format(heavy=HEAVY + (("pandas",) if args[0] != "chunk" else ()))
        res = subprocess.run([sys.executable, "-c", code, *map(str, args), "--workers", "1"], capture_output=True,
                             text=True, env={**__import__("os").environ, "NAVIDA_NO_PROGRESS": "1"})
        assert res.returncode == 0, res.stderr
        assert res.stdout.strip().splitlines()[-1] == "loaded:", (args, res.stdout)
    assert "seed" in (d / "manifest.json").read_text() and (d / "README.md").read_text().startswith("---\nlanguage:")


def test_a_resumed_stage_says_it_wrote_no_shard(tmp_path):
    import re

    d = tmp_path / "d"
    ok("ingest", "synthetic", "--episodes", 4, "--seed", 3, "--out", d, "--workers", 1, "--shard-episodes", 2)
    first = ok("chunk", d, "--workers", 1)
    again = ok("chunk", d, "--workers", 1)
    row = r"shards written\s*\S\s*{}\b"
    assert re.search(row.format(2), first) and "shards resumed" not in first
    assert re.search(row.format(0), again) and re.search(r"shards resumed\s*\S\s*2\b", again)
