"""A checkpoint's model in the closed loop, and the IDS evaluation."""

from __future__ import annotations

import random

import pytest
import torch

from navida_data.core.actions import Action, Units
from navida_data.core.grammar import SubAction
from navida_data.train.agent import evaluate_nav
from navida_data.train.config import ModelConfig, Objective, TrainConfig
from navida_data.train.evaluate import ModelPolicy, evaluate_ids, score_ids_text
from navida_data.train.trainer import train


@pytest.fixture(scope="module")
def checkpoint(synth_val_dataset, tmp_path_factory):
    cfg = TrainConfig(objective=Objective.vln_ids, steps=4, batch_size=4, model=ModelConfig(dim=32, word_dim=16))
    return train(synth_val_dataset, tmp_path_factory.mktemp("ck") / "ck.pt", cfg)


def test_model_drives_the_agent(synth_val_dataset, checkpoint):
    summary, runs = evaluate_nav(synth_val_dataset, ModelPolicy(checkpoint), max_episodes=1, max_steps=12)
    (run,) = runs
    assert summary["episodes"] == 1 and run.metrics.steps <= 12
    assert sum(len(p["executed"]) for p in run.predictions) == run.metrics.steps
    assert all(len(p["executed"]) <= 6 for p in run.predictions)     # 2 sub-actions of 3 units at most
    again, _ = evaluate_nav(synth_val_dataset, ModelPolicy(checkpoint), max_episodes=1, max_steps=12)
    assert again == summary                                             # deterministic


def test_release_early_stop(synth_val_dataset):
    from navida_data.train.agent import StopPolicy

    class Spinner(StopPolicy):
        def act(self, step: int) -> str:
            return "turn left 45 degree"

    summary, runs = evaluate_nav(synth_val_dataset, Spinner(), max_episodes=1, early_stop=True)
    # the distance to the goal never changes while turning: STOP replaces the 27th action
    assert runs[0].metrics.steps == 27 and runs[0].metrics.stopped
    summary, runs = evaluate_nav(synth_val_dataset, Spinner(), max_episodes=1, max_steps=40)
    assert runs[0].metrics.steps == 40 and not runs[0].metrics.stopped


def test_ids_scoring(synth_val_dataset, checkpoint):
    f, left = int(Action.FORWARD), int(Action.TURN_LEFT)
    rng = random.Random(41)
    assert score_ids_text("forward 75 cm", [SubAction(f, 3)], Units(), rng) == (1.0, True, 0)
    score, ok, draws = score_ids_text("go forward, turn left 30 degree", [SubAction(f, 1), SubAction(left, 2)],
                                      Units(), rng)
    assert (score, ok, draws) == (pytest.approx(1.0), False, 0)        # lenient: no number is one unit
    summary, results = evaluate_ids(synth_val_dataset, checkpoint)
    assert summary["samples"] == len(results) > 0
    assert all(r.sample_id.startswith(("synth-s0-000004", "synth-s0-000005")) for r in results)
    assert 0.0 <= summary["ids_score"] <= 1.0 and 0.0 <= summary["unparseable"] <= 1.0



def test_cached_policy_says_what_the_whole_batch_says(synth_val_dataset, checkpoint):
    """ModelPolicy encodes each view and the instruction once per episode; at every call its text equals
    decoding the call's whole example afresh (generate_texts)."""
    from navida_data.core.history import history_steps
    from navida_data.train.evaluate import generate_texts
    from navida_data.train.model import vln_example

    calls: list[tuple[str, str]] = []

    class Checked(ModelPolicy):
        def act(self, step: int) -> str:
            text = super().act(step)
            t = len(self.views) - 1
            steps = [*history_steps(t), t]
            ex = vln_example([self.views[i] for i in steps[:-1]], self.views[t], self.episode.instruction, None, steps)
            calls.append((text, generate_texts(self.ck, [ex])[0]))
            return text

    evaluate_nav(synth_val_dataset, Checked(checkpoint), max_episodes=2, max_steps=40)
    assert len(calls) >= 4 and all(a == b for a, b in calls)


def test_evaluation_checkpoint_needs_no_optimiser(tmp_path, checkpoint):
    from navida_data.train.trainer import load_checkpoint

    path = tmp_path / "ck.pt"
    checkpoint.save(path)
    ck = load_checkpoint(path, best=True, optimizer=False)
    assert ck.optimizer is None
    full = load_checkpoint(path, best=True)
    assert all(torch.equal(a, b) for a, b in zip(ck.model.state_dict().values(), full.model.state_dict().values()))
    with pytest.raises(ValueError, match="optimiser"):
        ck.save(tmp_path / "again.pt")
