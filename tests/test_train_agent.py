"""The agent loop with the oracle and always-stop policies: what the metric definitions say."""

from __future__ import annotations

import json
import math
import random

import numpy as np
import pytest

from navida_data.core.actions import Action
from navida_data.core.grammar import SubAction
from navida_data.train.agent import (
    OraclePolicy,
    StopPolicy,
    evaluate_nav,
    greedy_subactions,
    nav_prediction_rows,
    run_episode,
    write_jsonl,
)
from navida_data.train.env import NavEnv, iter_episodes

F, L, R, S = (int(a) for a in (Action.FORWARD, Action.TURN_LEFT, Action.TURN_RIGHT, Action.STOP))


def test_greedy_subactions():
    assert greedy_subactions([F, F, F, F, L, R, S]) == [SubAction(F, 3), SubAction(F, 1)]
    assert greedy_subactions([L, S], n=3) == [SubAction(L, 1), SubAction(S, 1)]
    assert greedy_subactions([S]) == [SubAction(S, 1)]


def test_oracle_scores_sr_100_and_ndtw_1(synth_val_dataset, tmp_path):
    summary, runs = evaluate_nav(synth_val_dataset, OraclePolicy())
    assert summary["episodes"] == 2
    assert summary["success"] == 1.0 and summary["oracle_success"] == 1.0
    assert summary["ndtw"] == pytest.approx(1.0, abs=1e-9)
    assert summary["ne"] < 0.5 and summary["spl"] > 0.8 and summary["collisions"] == 0
    for r in runs:
        executed = [a for p in r.predictions for a in p["executed"]]
        ep = next(e for e in iter_episodes(synth_val_dataset, "val_unseen") if e.key == r.metrics.episode_id)
        assert executed == list(ep.gt_actions)            # 2 sub-actions per call reproduce the gt exactly
        assert all(len(p["executed"]) <= 6 for p in r.predictions)
    out = tmp_path / "pred.jsonl"
    write_jsonl(out, nav_prediction_rows(runs))
    rows = [json.loads(x) for x in out.read_text().splitlines()]
    assert rows[0]["step"] == 0 and set(rows[0]) >= {"episode_id", "step", "text", "executed"}
    assert sum(len(r["executed"]) for r in rows) == sum(r.metrics.steps for r in runs)


def test_always_stop_scores_what_the_definitions_say(synth_val_dataset):
    summary, runs = evaluate_nav(synth_val_dataset, StopPolicy())
    for r, ep in zip(runs, iter_episodes(synth_val_dataset, "val_unseen")):
        m = r.metrics
        d0 = NavEnv(ep).distance_to_goal()               # distance to the goal from the start
        start = np.array([ep.start.x, ep.start.y, ep.start.z])
        dtw = np.linalg.norm(ep.gt_locations - start, axis=1).sum()   # one point matched to every gt point
        assert m.steps == 1 and m.stopped and m.path_length == 0.0
        assert m.ne == d0
        assert m.success == m.oracle_success == float(d0 < 3.0)
        assert m.spl == m.success                         # d0 / max(d0, 0) = 1
        assert m.ndtw == pytest.approx(math.exp(-dtw / (len(ep.gt_locations) * 3.0)))
    assert summary["success"] == np.mean([r.metrics.success for r in runs])


def test_malformed_text_is_read_leniently(synth_val_dataset):
    class Babbler(StopPolicy):
        def act(self, step: int) -> str:
            return "turn left, forward 75 cm, stop" if step == 0 else "??"

    ep = next(iter_episodes(synth_val_dataset, "val_unseen"))
    run = run_episode(ep, Babbler(), random.Random(41), max_steps=6)
    first = run.predictions[0]
    assert first["executed"] == [L, F, F, F]             # no number: one unit; only 2 sub-actions run
    assert all(p["random_draws"] == 1 and len(p["executed"]) == 1 for p in run.predictions[1:])
    assert run.metrics.steps == 6 and not run.metrics.stopped


def test_baselines_run_without_rendering(synth_val_dataset, monkeypatch):
    """The baselines never look at the views, so none is rendered; a policy that looks gets them, and the
    metrics are the same either way."""
    from navida_data.train import env as env_mod
    from navida_data.train.agent import BASELINES, evaluate_nav

    rendered = []
    real = env_mod.NavEnv.observe

    def counting(self):
        view = real(self)
        rendered.append(len(view))
        return view
    monkeypatch.setattr(env_mod.NavEnv, "observe", counting)
    for name, make in BASELINES.items():
        rendered.clear()
        blind, _ = evaluate_nav(synth_val_dataset, make(), max_episodes=2, max_steps=30)
        assert rendered and not any(rendered), name
        looking = make()
        looking.sees = True
        seen, _ = evaluate_nav(synth_val_dataset, looking, max_episodes=2, max_steps=30)
        assert all(rendered[-3:]) and seen == blind, name
