"""Every source option is declared once (sources/options.py) and settable from both the CLI and the
pipeline file, to the same value."""

from enum import Enum
from pathlib import Path

import pytest
from typer.testing import CliRunner

from navida_data.errors import ConfigError
from navida_data.pipeline import load_pipeline
from navida_data.sources import registry
from navida_data.sources.options import Spec, specs, unwrap


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    from tests.mcap_logs import write_log

    d = tmp_path_factory.mktemp("inputs")
    (d / "file.json").write_text("[]\n")
    (d / "dir").mkdir()
    (d / "other").mkdir()
    write_log(d / "a.mcap", "cdr_odom")
    write_log(d / "b.mcap", "cdr_odom")
    return d


def _tuple_len(tp):
    args = getattr(tp, "__args__", ())
    return None if len(args) == 2 and args[1] is Ellipsis else len(args)


def other_value(s: Spec, inputs: Path):
    """A valid value of option ``s`` that is not its default, as (config value, CLI text, TOML value)."""
    tp, _ = unwrap(s.type)
    if s.key == "logs":
        return (inputs / "a.mcap", inputs / "b.mcap"), None, ["a.mcap", "b.mcap"]
    if s.key == "verify_images":
        return "full", "full", "full"
    if tp is Path:
        name = "file.json" if s.opt.path == "file" else "other"
        return inputs / name, str(inputs / name), name
    if isinstance(tp, type) and issubclass(tp, Enum):
        v = next(m for m in tp if m != s.default and m.value != "auto")
        return v, v.value, v.value
    if getattr(tp, "__origin__", None) is tuple:
        vals = tuple(f"v{i}" for i in range(_tuple_len(tp) or 2))
        return vals, ",".join(vals), list(vals)
    if tp is bool:
        return not s.default, None, not s.default
    if tp is int:
        v = (s.default or 0) + 1 if s.opt.le is None or (s.default or 0) + 1 <= s.opt.le else s.default - 1
        return v, str(v), v
    if tp is float:
        v = (s.default or 1.0) + 0.5
        return v, str(v), v
    return f"x-{s.key}", f"x-{s.key}", f"x-{s.key}"


REQUIRED_CLI = {"file": "file.json", "dir": "dir"}


def _toml(v):
    if isinstance(v, str):
        return '"' + v + '"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return repr(v)


def _required(kind, cls, inputs):
    cli, toml = [], {}
    for s in specs(cls):
        if not s.required:
            continue
        if s.opt.argument:
            cli.append(str(inputs / "a.mcap"))
            toml[s.key] = ["a.mcap"]
        else:
            cli += [s.opt.flags[0] if s.opt.flags else "--" + s.key.replace("_", "-"),
                    str(inputs / REQUIRED_CLI[s.opt.path])]
            toml[s.key] = REQUIRED_CLI[s.opt.path]
    return cli, toml


def _value_of(cfg, s):
    return getattr(getattr(cfg, s.group) if s.group else cfg, s.name)


def _cli_config(monkeypatch, tmp_path, kind, args):
    from navida_data.cli import ingest as cli_ingest
    from navida_data.cli.main import app
    from navida_data.sources.mcap.source import McapSource

    got = {}
    monkeypatch.setattr(McapSource, "log_plans", lambda self: [])  # planning is the run's, not the options'
    monkeypatch.setattr(cli_ingest, "run_and_report", lambda src, out, cfg, *a, **k: got.update(src=src, cfg=cfg))
    res = CliRunner().invoke(app, ["ingest", kind, *args, "--out", str(tmp_path / "out")])
    assert res.exit_code == 0, (args, res.output, res.exception)
    return got["src"].cfg, got["cfg"]


@pytest.mark.parametrize("kind", list(registry.SOURCES))
def test_every_source_option_is_settable_from_the_cli_and_the_pipeline(kind, inputs, tmp_path, monkeypatch):
    from dataclasses import fields

    cls = registry.config_class(kind)
    assert {f.name for f in fields(cls)} == {s.group or s.name for s in specs(cls)}, kind  # every field an option
    req_cli, req_toml = _required(kind, cls, inputs)
    p = inputs / f"{kind}.toml"
    for s in specs(cls):
        want, cli_text, toml_value = other_value(s, inputs)
        if s.opt.argument:
            args = [str(inputs / "a.mcap"), str(inputs / "b.mcap")]
            toml = {**req_toml, s.key: toml_value}
            args += req_cli[1:]
        else:
            flag = s.opt.flags[0] if s.opt.flags else "--" + s.key.replace("_", "-")
            args = list(req_cli)
            if s.required:  # replace the required value
                i = args.index(flag)
                args[i + 1] = cli_text
            else:
                args += [flag] if cli_text is None else [flag, cli_text]
            toml = {**req_toml, s.key: toml_value}
        cfg, _ = _cli_config(monkeypatch, tmp_path, kind, args)
        assert _value_of(cfg, s) == want, (kind, s.key, "cli")
        assert _value_of(cfg, s) != s.default, (kind, s.key, "the test value is the default")
        p.write_text("[ingest]\n" + f'source = "{kind}"\n' + "".join(f"{k} = {_toml(v)}\n" for k, v in toml.items())
                     + "[chunk]\n")
        assert _value_of(load_pipeline(p).source.cfg, s) == want, (kind, s.key, "pipeline")


def test_every_ingest_option_is_settable_from_the_cli_and_the_pipeline(inputs, tmp_path, monkeypatch):
    """Ingest's own options (IngestConfig, its WriterConfig shard sizes among them) are declared once
    and settable from every ``ingest`` subcommand and from ``[ingest]`` / ``[ingest.shards]``."""
    from dataclasses import fields

    from navida_data.stages.ingest import IngestConfig
    from navida_data.storage.shards import WriterConfig

    own = specs(IngestConfig)
    assert {f.name for f in fields(IngestConfig)} == {s.group or s.name for s in own}
    assert {f.name for f in fields(WriterConfig)} == {s.name for s in own if s.group == "writer"}
    p = inputs / "ingest.toml"
    for s in own:
        want, cli_text, toml_value = other_value(s, inputs)
        assert want != s.default, s.key
        flag = s.opt.flags[0] if s.opt.flags else "--" + s.key.replace("_", "-")
        _, icfg = _cli_config(monkeypatch, tmp_path, "synthetic", [flag] if cli_text is None else [flag, cli_text])
        assert _value_of(icfg, s) == want, (s.key, "cli")
        table = f"[ingest.{s.opt.table}]\n" if s.opt.table else ""
        p.write_text(f'[ingest]\nsource = "synthetic"\n{table}{s.key} = {_toml(toml_value)}\n[chunk]\n')
        assert _value_of(load_pipeline(p).ingest, s) == want, (s.key, "pipeline")
    flags = {s.opt.flags[0] if s.opt.flags else "--" + s.key.replace("_", "-") for s in own}
    assert {"--shard-episodes", "--shard-rows", "--shard-bytes", "--shard-row-group-bytes", "--strict",
            "--max-reject-fraction"} == flags


def test_a_bad_shard_size_is_one_line_naming_it(inputs, tmp_path, capsys):
    from tests.test_safety import one_line_error, run_cli

    line = one_line_error(*run_cli(capsys, "ingest", "synthetic", "--episodes", 1, "--shard-rows", 0,
                                   "--out", tmp_path / "o"))
    assert "max_rows is 0" in line and not (tmp_path / "o").exists()
    p = inputs / "bad.toml"
    p.write_text('[ingest]\nsource = "synthetic"\n[ingest.shards]\nmax_bytes = -1\n[chunk]\n')
    with pytest.raises(ConfigError, match=r"\[ingest.shards\] max_bytes: expected an integer >= 1, got -1"):
        load_pipeline(p)


def test_negation_flags_and_the_shared_ingest_options(inputs, tmp_path, monkeypatch):
    """``--no-verify-images`` is ``verify_images = false``; ``--strict``, ``--max-reject-fraction``
    and ``--shard-episodes`` are ``strict``, ``max_reject_fraction`` and ``[ingest.shards] max_episodes``."""
    req = ["--annotations", str(inputs / "file.json"), "--images", str(inputs / "dir")]
    cfg, icfg = _cli_config(monkeypatch, tmp_path, "navida", [*req, "--no-verify-images", "--strict",
                                                              "--max-reject-fraction", "0.5", "--shard-episodes", "7"])
    assert cfg.check.verify == "none" and (icfg.strict, icfg.max_reject_fraction, icfg.max_episodes) == (True, 0.5, 7)
    p = inputs / "neg.toml"
    p.write_text('[ingest]\nsource = "navida"\nannotations = "file.json"\nimages = "dir"\nverify_images = false\n'
                 'strict = true\nmax_reject_fraction = 0.5\n[ingest.shards]\nmax_episodes = 7\n[chunk]\n')
    pl = load_pipeline(p)
    assert pl.source.cfg.check.verify == "none"
    assert (pl.ingest.strict, pl.ingest.max_reject_fraction, pl.ingest.max_episodes) == (True, 0.5, 7)


def test_synthetic_val_every_from_the_cli(tmp_path):
    """``ingest synthetic --val-every`` (issue 19): every k-th scene is val_unseen, 0 none."""
    import pyarrow.parquet as pq

    from navida_data.cli.main import app
    from navida_data.stages.ingest import run_ingest

    for k, splits in ((2, {"train", "val_unseen"}), (0, {"train"})):
        out = tmp_path / f"v{k}"
        res = CliRunner().invoke(app, ["ingest", "synthetic", "--episodes", "4", "--episodes-per-scene", "1",
                                       "--val-every", str(k), "--out", str(out), "--workers", "1"])
        assert res.exit_code == 0, res.output
        assert set(pq.read_table(out / "trajectories").column("split").to_pylist()) == splits
    # the command line as a user runs it (read without Typer, cli/fastparse.py) gives the same shards as the
    # pipeline file's val_every, and records it in the ingest's config
    import json
    import os
    import subprocess
    import sys

    env = {**os.environ, "NAVIDA_NO_PROGRESS": "1", "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    done = subprocess.run([sys.executable, "-m", "navida_data", "ingest", "synthetic", "--episodes", "4",
                           "--episodes-per-scene", "1", "--val-every", "2", "--out", str(tmp_path / "main"),
                           "--workers", "1"], capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    pipe = tmp_path / "p.toml"
    pipe.write_text('[ingest]\nsource = "synthetic"\nepisodes = 4\nepisodes_per_scene = 1\nval_every = 2\n[chunk]\n')
    run_ingest(load_pipeline(pipe).source, tmp_path / "pipe", load_pipeline(pipe).ingest, engine=1)
    manifests = [json.loads((tmp_path / d / "manifest.json").read_text())["stages"]["ingest"] for d in ("main", "pipe")]
    assert manifests[0]["source"] == manifests[1]["source"] and manifests[0]["source"]["val_every"] == 2
    for table in ("trajectories", "frames"):
        files = sorted((tmp_path / "main" / table).glob("*.parquet"))
        assert files and all(f.read_bytes() == (tmp_path / "pipe" / table / f.name).read_bytes() for f in files)


def test_choices_are_one_enum_each():
    """A choice option is a StrEnum: the pipeline's model, the CLI's metavar and the config share it."""
    from navida_data.pipeline import source_section
    from navida_data.sources.images import VerifyMode
    from navida_data.sources.mcap.source import Clock

    model = source_section("mcap")
    assert model.keys["clock"].enum is Clock
    assert model.keys["verify_images"].enum is VerifyMode and model.keys["verify_images"].or_bool
