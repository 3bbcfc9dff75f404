"""``train``, ``eval-nav`` and ``eval-ids`` from the command line, and a real kill in the middle of training."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch
from typer.testing import CliRunner

from navida_data.cli.main import app
from navida_data.train.config import Objective, TrainConfig
from navida_data.train.trainer import load_checkpoint, train

runner = CliRunner()


def test_train_then_evaluate(synth_val_dataset, tmp_path):
    ck = tmp_path / "ck.pt"
    r = runner.invoke(app, ["train", str(synth_val_dataset), "--objective", "vln+ids", "--steps", "3",
                            "--batch-size", "2", "--out", str(ck)])
    assert r.exit_code == 0, r.output
    assert "loss (last 10 steps)" in r.output and ck.exists()
    assert (tmp_path / "ck.pt.curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"   # learning curves beside it
    summary = json.loads((tmp_path / "ck.pt.train.json").read_text())                 # and a summary for scripts
    assert summary["steps"] == 3 and summary["objective"] == "vln+ids" and summary["steps_per_s"] > 0
    assert set(summary["share"]) == {"data", "step", "val"} and summary["curve"].endswith("ck.pt.curve.png")
    r = runner.invoke(app, ["eval-nav", str(ck), str(synth_val_dataset), "--split", "val_unseen",
                            "--max-episodes", "1", "--max-steps", "10", "--plots", str(tmp_path / "plots"),
                            "--baselines"])
    assert r.exit_code == 0, r.output
    assert "nDTW" in r.output and "SPL" in r.output and "fewer than 100 episodes" in " ".join(r.output.split())
    table = [line.split("│")[1].strip() for line in r.output.splitlines() if line.count("│") > 5]
    assert table == ["model", "oracle", "stop", "forward", "random"]
    rows = [json.loads(x) for x in (tmp_path / "ck.pt.val_unseen.nav.jsonl").read_text().splitlines()]
    assert rows and {"episode_id", "step", "text", "executed"} <= set(rows[0])
    metrics = json.loads((tmp_path / "ck.pt.val_unseen.nav.json").read_text())
    assert metrics["episodes"] == 1 and len(metrics["per_episode"]) == 1
    assert set(metrics["baselines"]) == {"oracle", "stop", "forward", "random"}
    assert metrics["baselines"]["stop"]["success"] == 0.0 and metrics["baselines"]["stop"]["steps"] == 1
    assert [p.name for p in (tmp_path / "plots").iterdir()] == ["synth-s0-000004-00.png"]
    r = runner.invoke(app, ["eval-ids", str(ck), str(synth_val_dataset), "--max-samples", "5"])
    assert r.exit_code == 0, r.output
    assert "IDS score" in r.output and "unparseable" in r.output
    assert len((tmp_path / "ck.pt.val_unseen.ids.jsonl").read_text().splitlines()) == 5


def test_model_options_of_train_are_kept_in_the_checkpoint(synth_val_dataset, tmp_path):
    for flag, want in (("--ids-pair", True), ("--no-ids-pair", False)):
        ck = tmp_path / f"{want}.pt"
        r = runner.invoke(app, ["train", str(synth_val_dataset), "--steps", "1", "--batch-size", "2", "--out", str(ck),
                                flag])
        assert r.exit_code == 0, r.output
        got = load_checkpoint(ck)
        assert got.config.model.ids_pair is want and (got.model.pair is not None) is want
    r = runner.invoke(app, ["train", str(synth_val_dataset), "--steps", "1", "--batch-size", "2", "--out",
                            str(tmp_path / "d32.pt"), "--dim", "32"])
    assert r.exit_code == 0, r.output
    got = load_checkpoint(tmp_path / "d32.pt")
    assert got.config.model.dim == 32 and got.model.out.in_features == 32
    assert got.config.schedule == "plateau" and got.config.targets == "release"      # the defaults
    r = runner.invoke(app, ["train", str(synth_val_dataset), "--steps", "2", "--batch-size", "2", "--out",
                            str(tmp_path / "cos.pt"), "--schedule", "cosine", "--targets", "canonical",
                            "--lr-patience", "3", "--history-grad", "--ids-corr", "--corr-dx", "10",
                            "--corr-raw", "--threads", "2", "--val-ids"])
    assert r.exit_code == 0, r.output
    got = load_checkpoint(tmp_path / "cos.pt")
    assert (got.config.schedule, got.config.targets, got.config.lr_patience) == ("cosine", "canonical", 3)
    assert got.config.model.history_grad and not load_checkpoint(tmp_path / "d32.pt").config.model.history_grad
    assert got.config.model.ids_corr and got.model.corr is not None
    m = got.config.model
    assert (m.corr_dx, m.corr_raw) == (10, True) and got.model.corr.conv[0].in_channels == 5 * 21 + 2 * 32 + 6
    assert load_checkpoint(tmp_path / "d32.pt").config.model.corr_raw is False
    assert got.config.threads == 2 and load_checkpoint(tmp_path / "d32.pt").config.threads == 1
    assert got.config.val_ids and not load_checkpoint(tmp_path / "d32.pt").config.val_ids
    assert load_checkpoint(tmp_path / "d32.pt").model.corr is None
    r = runner.invoke(app, ["train", str(synth_val_dataset), "--steps", "1", "--out", str(tmp_path / "x.pt"),
                            "--schedule", "linear"])
    assert r.exit_code != 0 and not (tmp_path / "x.pt").exists()
    r = runner.invoke(app, ["train", str(synth_val_dataset), "--steps", "1", "--out", str(tmp_path / "odd.pt"),
                            "--dim", "33"])
    assert r.exit_code != 0 and "--dim must be even" in str(r.exception) and not (tmp_path / "odd.pt").exists()


def test_cli_errors_are_one_line(synth_val_dataset, tmp_path):
    bad = tmp_path / "x.pt"
    bad.write_text("not a checkpoint")
    env = {**os.environ, "NAVIDA_NO_PROGRESS": "1"}
    p = subprocess.run([sys.executable, "-m", "navida_data", "eval-nav", str(bad), str(synth_val_dataset)],
                       capture_output=True, text=True, env=env, timeout=120)
    assert p.returncode == 1 and p.stderr.count("\n") == 1 and "not a navida-data checkpoint" in p.stderr


@pytest.mark.slow
def test_a_killed_run_resumes_to_the_same_weights(synth_val_dataset, tmp_path):
    ck = tmp_path / "ck.pt"
    args = [sys.executable, "-m", "navida_data", "train", str(synth_val_dataset), "--objective", "vln+ids",
            "--steps", "40", "--batch-size", "2", "--checkpoint-every", "1", "--out", str(ck)]
    env = {**os.environ, "NAVIDA_NO_PROGRESS": "1"}
    proc = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not ck.exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed_at = load_checkpoint(ck).step
    p = subprocess.run(args, env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert killed_at < 40 and f"resuming {ck} at step {killed_at}" in " ".join(p.stdout.split())
    cfg = TrainConfig(objective=Objective.vln_ids, steps=40, batch_size=2, checkpoint_every=40)
    full = train(synth_val_dataset, tmp_path / "full.pt", cfg).model.state_dict()
    resumed = load_checkpoint(ck)
    assert resumed.step == 40
    assert all(torch.equal(full[k], v) for k, v in resumed.model.state_dict().items())
