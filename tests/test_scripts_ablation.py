"""scripts/ablation.py: the paired bootstrap, the conclusive rule, and the doc written from metrics files."""

from __future__ import annotations

import importlib.util
import json
import shutil
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _module():
    spec = importlib.util.spec_from_file_location("ablation_script", ROOT / "scripts" / "ablation.py")
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


ab = _module()


def test_sh_returns_the_commands_cpu_seconds(tmp_path):
    spin = "import time\nt = time.process_time()\nwhile time.process_time() - t < 0.3: pass"
    cpu = ab.sh([sys.executable, "-c", spin], tmp_path / "log")
    assert 0.25 < cpu < 5
    with pytest.raises(RuntimeError, match="exit 3"):
        ab.sh([sys.executable, "-c", "raise SystemExit(3)"], tmp_path / "log")


def test_bootstrap_interval():
    rng = np.random.default_rng(1)
    m, lo, hi = ab.bootstrap_mean(np.full((5, 40), 0.25), rng, 2000)
    assert m == lo == hi == pytest.approx(0.25)                  # no spread: a point
    x = rng.normal(0.1, 1.0, 400)
    m, lo, hi = ab.bootstrap_mean(x, rng, 4000)                  # one row: the ordinary bootstrap of the mean
    assert m == pytest.approx(x.mean())
    assert (hi - lo) / 2 == pytest.approx(1.96 * x.std() / 20, rel=0.15)
    assert lo < m < hi
    # the seeds resampled too: a seed effect widens the interval beyond the episodes' alone
    seeds = rng.normal(0, 0.5, (5, 1)) + rng.normal(0, 0.1, (5, 200))
    _, lo2, hi2 = ab.bootstrap_mean(seeds, rng, 2000)
    assert hi2 - lo2 > 4 * (2 * 1.96 * 0.1 / np.sqrt(1000))


def test_conclusive_rule():
    assert ab.conclusive(0.01, 0.2).startswith("yes: excludes 0 (vln+ids better)")
    assert ab.conclusive(-0.2, -0.001).startswith("yes: excludes 0 (vln better)")
    assert ab.conclusive(-0.04, 0.049).startswith("yes: narrower")
    assert ab.conclusive(-0.06, 0.05) == "no"
    assert ab.conclusive(-0.05, 0.05) == "no"                    # exactly +-5: not narrower


def _write_run(out: Path, r, sr: list[float], ids: list[float]) -> None:
    eps = [{"episode_id": f"ep{i:03d}", "success": s, "spl": 0.9 * s, "ndtw": 0.4 + 0.3 * s, "ne": 6 - 4 * s}
           for i, s in enumerate(sr)]
    eps = eps[::-1] if r.seed % 2 else eps                        # order must not matter: paired by id
    summary = {k: float(np.mean([e[k] for e in eps])) for k in ("success", "spl", "ndtw", "ne")}
    (out / f"{r.name}.nav.json").write_text(json.dumps({**summary, "episodes": len(eps), "per_episode": eps}))
    rows = [{"sample_id": f"t{i}", "score": v} for i, v in enumerate(ids)]
    (out / f"{r.name}.ids.jsonl").write_text("".join(json.dumps(x) + "\n" for x in rows[::-1]))
    (out / f"{r.name}.ids.json").write_text(json.dumps({"ids_score": float(np.mean(ids)), "samples": len(ids)}))
    (out / f"{r.name}.time.json").write_text(json.dumps({"train": 100.0, "eval_nav": 50.0, "eval_ids": 10.0,
                                                        "load": 1.0, "cpu": {"train": 60.0, "eval_nav": 30.0,
                                                                             "eval_ids": 6.0}}))


@pytest.fixture
def setting(tmp_path):
    ds = tmp_path / "nav-shards"
    ds.mkdir()
    (ds / "manifest.json").write_text(json.dumps({"stages": {"ingest": {"counts": {"ingested": 1200}}}}))
    out = tmp_path / "abl"
    out.mkdir()
    a = ab.parse(["--dataset", str(ds), "--out", str(out), "--doc", str(tmp_path / "ablation.md"), "--seeds", "5",
                  "--variant-seeds", "5", "--scarce-seeds", "5", "--steps", "300", "--eval-every", "50",
                  "--eval-episodes", "100"])
    todo = ab.runs(a.seeds, a.scarce, a.variant_seeds, a.scarce_seeds)
    rng = np.random.default_rng(0)
    for r in todo:
        n = 40
        if r.arm == "vln":                                      # SR 25%
            sr = (rng.random(n) < 0.25).astype(float)
        elif r.episodes is None:                                # all data: vln+ids the same as vln, exactly
            sr = None
        else:                                                   # scarce: vln+ids succeeds on many more
            sr = (rng.random(n) < 0.75).astype(float)
        if sr is None:
            continue
        _write_run(out, r, list(sr), list(rng.random(30) * (0.5 if r.arm != "vln" else 0.2)))
    for s in range(a.seeds):                                    # the all-data vln+ids: copies of vln's metrics
        src, dst = ab.Run(None, "vln", s), ab.Run(None, "vln+ids", s)
        for ext in ("nav.json", "ids.json", "ids.jsonl", "time.json"):
            (out / f"{dst.name}.{ext}").write_text((out / f"{src.name}.{ext}").read_text())
    ab.add_invocation(out, 3600.0, len(todo))
    ab.add_invocation(out, 600.0, 3, start="later")
    ab.add_invocation(out, 1800.0, len(todo), start="later")           # the same invocation, updated
    return a, todo


def _diff_row(text: str, size: str, arm: str) -> str:
    return next(line for line in text.splitlines() if line.startswith(f"| {size} | {arm} | 5 | ")
                and "[" in line)


def test_doc_from_metrics(setting):
    a, todo = setting
    text = ab.write_doc(a, todo, commit="abc1234")
    assert a.doc.read_text() == text
    manifest = __import__("hashlib").sha256((a.dataset / "manifest.json").read_bytes()).hexdigest()[:16]
    assert "commit abc1234" in text and f"manifest hash `{manifest}`" in text and "1,200 episodes" in text
    assert "5,400 s (90.0 min) in 2 invocation(s)" in text                      # wall summed over invocations
    assert "a run took 160-160 s wall" in text and "2,880 s for the 30 runs" in text
    assert "the 30 runs take about 24 min" in text
    assert "Equal optimiser steps: every run takes 300" in text and "Equal VLN" in text
    assert "300 x 16 = 4800 VLN samples" in text
    assert "Partial" not in text
    scarce = _diff_row(text, "100", "vln+ids")
    assert "yes: excludes 0 (vln+ids better)" in scarce
    # the SR difference is the mean over seeds and episodes of the paired differences
    def sr(arm: str, s: int) -> float:
        rows = json.loads((a.out / f"{ab.Run(100, arm, s).name}.nav.json").read_text())["per_episode"]
        return float(np.mean([e["success"] for e in rows]))
    exp = np.mean([sr("vln+ids", s) - sr("vln", s) for s in range(5)])
    assert scarce.split(" | ")[3].startswith(f"{100 * exp:+.1f} [")
    same = _diff_row(text, "all", "vln+ids")                                   # identical metrics: 0, a point
    assert "+0.0 [+0.0, +0.0]" in same and "+0.000 [+0.000, +0.000]" in same
    assert "yes: narrower than ±5 points" in same
    assert ("- the first 100 training episodes, 5 seeds: SR of `vln+ids` minus `vln` " in text
            and "points: IDS triplets make the agent better (the interval excludes 0)." in text)
    assert ("- all training episodes, 5 seeds: SR of `vln+ids` minus `vln` +0.0 [+0.0, +0.0] points: no difference"
            in text)
    for arm in ("vln+ids_noised", "vln+ids_mcq"):                               # the variants at the scarce size
        assert _diff_row(text, "100", arm)
        assert not any(line.startswith(f"| all | {arm} |") for line in text.splitlines())


def _write_reference(out: Path, success: float, train_s: float) -> None:
    def nav(sr: float) -> dict[str, float]:
        return {"success": sr, "oracle_success": sr + 0.1, "spl": 0.9 * sr, "ndtw": 0.5 + sr / 2, "ne": 6 - 4 * sr,
                "steps": 40.0, "collisions": 1.0, "episodes": 120.0}
    (out / "reference.nav.json").write_text(json.dumps({**nav(success), "baselines": {
        "oracle": nav(1.0), "stop": nav(0.0), "forward": nav(0.04), "random": nav(0.03)}, "per_episode": []}))
    (out / "reference.ids.json").write_text(json.dumps({"ids_score": 0.2, "samples": 917}))
    (out / "reference.pt.train.json").write_text(json.dumps({
        "steps": 4200, "best_step": 3900, "best_val_loss": 0.36, "stopped_early": True, "lr_halvings": 3,
        "train_seconds": train_s - 30, "training_episodes": 1060, "steps_per_s": 4.9, "samples_per_s": 157.0,
        "share": {"data": 0.02, "step": 0.95, "val": 0.03}, "curve": str(out / "reference.pt.curve.png")}))
    (out / "reference.time.json").write_text(json.dumps({"train": train_s, "eval_nav": 300.0, "eval_ids": 12.0,
                                                          "load": 2.0, "cpu": {"train": train_s - 60}}))


def test_doc_states_the_reference_model_against_the_goals(setting):
    a, todo = setting
    text = ab.write_doc(a, todo, commit="abc1234")
    assert "## The reference model against the goals" in text and "Not measured yet" in text
    assert a.reference_dataset == ab.ROOT / "nav-xxl-shards"             # its own, larger build by default
    assert ab.parse(["--quick", "--out", str(a.out)]).reference_dataset == a.out / "quick-shards"
    big = a.out.parent / "nav-large-shards"
    big.mkdir()
    (big / "manifest.json").write_text(json.dumps({"stages": {"ingest": {"counts": {"ingested": 4000}}}}))
    a.reference_dataset = big
    _write_reference(a.out, 0.45, 20 * 60)
    text = ab.write_doc(a, todo, commit="abc1234")
    assert "Not measured yet" not in text and "it took\n4200 steps (stopped early)" in text
    assert "Learning curves: `OUT/reference.pt.curve.png`" in text                   # not this machine's path
    digest = __import__("hashlib").sha256((big / "manifest.json").read_bytes()).hexdigest()[:16]
    assert f"of `nav-large-shards` (manifest hash `{digest}`; 4,000 episodes ingested)" in text
    rows = {line.split(" | ")[0]: line for line in text.splitlines() if line.startswith("| ")}
    assert rows["| model (vln+ids)"].startswith("| model (vln+ids) | 45.0 | 55.0 |")
    assert {"| oracle", "| stop", "| forward", "| random"} <= set(rows)
    assert rows["| SR >= 40"].endswith("| 45.0 (120 episodes) | yes |")
    assert rows["| nDTW >= 60"].endswith("| 72.5 (120 episodes) | yes |")
    assert rows["| IDS score >= 0.5"].endswith("| 0.200 (917 triplets) | NO |")
    assert rows["| training <= 30 min on this machine"].endswith("| yes |")
    assert "the 30 runs take about 24 min" in text                      # the reference is not one of the 30 runs
    _write_reference(a.out, 0.30, 31 * 60)
    text = ab.write_doc(a, todo, commit="abc1234")
    assert "| 30.0 (120 episodes) | NO |" in text and "| 31.0 min (the whole `train` command) | NO |" in text


def test_doc_names_the_commit_the_runs_ran(setting):
    a, todo = setting
    t = json.loads((a.out / "timing.json").read_text())
    assert all(i["commit"] for i in t["invocations"])                          # recorded by each invocation
    for i, c in zip(t["invocations"], ("2222222", "1111111")):
        i["commit"] = c
    (a.out / "timing.json").write_text(json.dumps(t))
    assert "commit 2222222 and 1111111," in ab.write_doc(a, todo)           # in the order they ran


def test_doc_of_an_unfinished_ablation_says_partial(setting):
    a, todo = setting
    missing = ab.Run(100, "vln+ids_mcq", 4)
    for p in a.out.glob(f"{missing.name}.*"):
        p.unlink()
    text = ab.write_doc(a, todo, commit="abc1234")
    assert "**Partial:** 29 of 30 runs have finished" in text and missing.name in text
    assert "| 100 | vln+ids_mcq | 4 |" in text                                # 4 seeds listed, not 5


def test_quick_pipeline_is_the_nav_pipeline_made_tiny(tmp_path):
    got = tomllib.loads(ab.quick_pipeline(ROOT / "pipelines" / "nav.toml", tmp_path / "q.toml").read_text())
    want = tomllib.loads((ROOT / "pipelines" / "nav.toml").read_text())
    assert got["ingest"]["episodes"] == 24 and got["ingest"]["shards"]["max_episodes"] == 4
    for k in ("chunk", "ids", "vln", "engine"):
        assert got[k] == want[k]
    a = ab.parse(["--quick", "--out", str(tmp_path)])
    assert (a.seeds, a.dataset, a.doc) == (2, tmp_path / "quick-shards", tmp_path / "ablation.md")
    assert len(ab.runs(a.seeds, a.scarce, a.variant_seeds)) == 12


def test_the_full_ablation_runs_16_and_12_seeds_of_the_main_comparison_and_5_of_each_variant(tmp_path):
    a = ab.parse(["--out", str(tmp_path)])
    todo = ab.runs(a.seeds, a.scarce, a.variant_seeds, a.scarce_seeds)
    assert (a.scarce_seeds, a.seeds, a.variant_seeds, a.eval_episodes) == (16, 12, 5, 120)
    count = {(arm, size): sum(r.arm == arm and r.episodes == size for r in todo) for arm in ab.ARMS
             for size in (100, None)}
    assert count == {("vln", 100): 16, ("vln+ids", 100): 16, ("vln", None): 12, ("vln+ids", None): 12,
                     ("vln+ids_noised", 100): 5, ("vln+ids_mcq", 100): 5, ("vln+ids_noised", None): 0,
                     ("vln+ids_mcq", None): 0}
    assert todo[:2] == [ab.Run(100, "vln", 0), ab.Run(100, "vln+ids", 0)]     # the main comparison first


def test_runs_and_the_reference_call_train_eval_nav_and_eval_ids(tmp_path, monkeypatch):
    calls: list[list[str]] = []

    def fake_sh(args, log):
        calls.append([str(x) for x in args])
        return 1.5
    monkeypatch.setattr(ab, "sh", fake_sh)
    monkeypatch.setattr(ab, "REFERENCE_ARGS", ("--targets", "canonical"))
    a = ab.parse(["--dataset", str(tmp_path / "small"), "--reference-dataset", str(tmp_path / "big"),
                  "--out", str(tmp_path)])
    line = ab.do_run(ab.Run(100, "vln+ids", 3), a)
    assert "FAILED" not in line and line.endswith("4 CPU s")
    train, nav, ids = (c[3:] for c in calls)
    name = ab.Run(100, "vln+ids", 3).name
    assert train[:4] == ["train", str(tmp_path / "small"), "--out", str(tmp_path / f"{name}.pt")]
    assert "--train-episodes" in train and train[train.index("--seed") + 1] == "3"
    assert nav[0] == "eval-nav" and "--baselines" not in nav and nav[nav.index("--max-episodes") + 1] == "120"
    assert ids[0] == "eval-ids" and ids[2] == str(tmp_path / "small")
    t = json.loads((tmp_path / f"{name}.time.json").read_text())
    assert t["cpu"] == {"train": 1.5, "eval_nav": 1.5, "eval_ids": 1.5}
    calls.clear()
    assert ab.do_reference(a).startswith("reference: ")
    train, nav, ids = (c[3:] for c in calls)
    assert train[1] == str(tmp_path / "big") and train[-2:] == ["--targets", "canonical"]
    assert "--steps" in train and train[train.index("--steps") + 1] == "8200"
    assert "--baselines" in nav and nav[nav.index("--max-episodes") + 1] == "800" and nav[2] == str(tmp_path / "big")
    assert ids[2] == str(tmp_path / "big")
    for ext in ("nav.json", "ids.json", "pt.train.json"):
        (tmp_path / f"reference.{ext}").write_text("{}")
    assert ab.do_reference(a) == "reference: done before"


def test_the_reference_trains_alone_before_the_runs(tmp_path, monkeypatch):
    events: list[str] = []
    monkeypatch.setattr(ab, "setup", lambda a: None)
    monkeypatch.setattr(ab, "write_doc", lambda a, todo: "")
    monkeypatch.setattr(ab, "do_reference", lambda a: events.append("reference") or "reference: 1 s")
    monkeypatch.setattr(ab, "do_run", lambda r, a: events.append(r.name) or f"{r.name}: 1 s")
    ab.main(["--out", str(tmp_path), "--dataset", str(tmp_path / "d"), "--seeds", "1", "--scarce-seeds", "1",
             "--variant-seeds", "1"])
    assert events[0] == "reference" and events.count("reference") == 1 and len(events) == 7
    events.clear()
    ab.main(["--out", str(tmp_path), "--dataset", str(tmp_path / "d"), "--seeds", "1", "--scarce-seeds", "1",
             "--variant-seeds", "1", "--reference-steps", "0"])
    assert "reference" not in events and len(events) == 6


def test_the_reference_is_the_documented_run():
    args = list(ab.REFERENCE_ARGS)
    opt = {k: args[i + 1] for i, k in enumerate(args) if k.startswith("--") and i + 1 < len(args)
           and not args[i + 1].startswith("--")}
    assert opt == {"--targets": "canonical", "--schedule": "cosine", "--patience": "0", "--ids-ratio": "0.667",
                   "--batch-size": "48",
                   "--holdout": "100", "--eval-every": "250", "--threads": "2"}
    assert {"--ids-pair", "--ids-corr", "--val-ids"} <= set(args)
    a = ab.parse([])
    assert (a.reference_steps, a.reference_episodes) == (8200, 800)
    assert ab._per_step(ab.REFERENCE_ARGS) == "16 VLN samples + 32 IDS triplets"
    assert ab._per_step(()) == "16 VLN samples + 16 IDS triplets"
    assert a.reference_pipeline == ab.ROOT / "pipelines" / "nav-xxl.toml"


def test_setup_builds_what_is_missing_and_nothing_else(tmp_path, monkeypatch):
    calls: list[list[str]] = []

    def fake_sh(args, log):
        args = [str(x) for x in args]
        calls.append(args[3:])
        if args[3] == "build":                      # a build writes its manifest, without the variants
            out = Path(args[args.index("--out") + 1])
            out.mkdir(parents=True, exist_ok=True)
            (out / "manifest.json").write_text(json.dumps({"stages": {"ingest": {}, "ids": {}, "vln": {}}}))
        return 0.0
    monkeypatch.setattr(ab, "sh", fake_sh)
    a = ab.parse(["--dataset", str(tmp_path / "nav"), "--reference-dataset", str(tmp_path / "big"),
                  "--out", str(tmp_path)])
    ab.setup(a)
    assert [c[:2] for c in calls] == [["build", str(ab.ROOT / "pipelines" / "nav.toml")],
                                      ["build", str(ab.ROOT / "pipelines" / "nav-xxl.toml")],
                                      ["build-ids", str(tmp_path / "nav")], ["build-ids", str(tmp_path / "nav")]]
    calls.clear()
    (tmp_path / "nav" / "manifest.json").write_text(json.dumps({"stages": {"ids_noised": {}, "ids_mcq": {}}}))
    ab.setup(a)
    assert calls == []                              # everything there: nothing is built again
    shutil.rmtree(tmp_path / "big")
    ab.setup(ab.parse(["--dataset", str(tmp_path / "nav"), "--reference-dataset", str(tmp_path / "big"),
                       "--out", str(tmp_path), "--reference-steps", "0"]))
    assert calls == []                              # no reference run: its dataset is not built
