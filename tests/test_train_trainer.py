"""Training: the loss falls, a killed run resumes to the same weights, checkpoints are guarded."""

from __future__ import annotations

import pytest
import torch

from navida_data.errors import ConfigError, DatasetError
from navida_data.train.config import ModelConfig, Objective, TrainConfig
from navida_data.train.trainer import load_checkpoint, train

SMALL = ModelConfig(dim=32, word_dim=16)


def _cfg(**kw) -> TrainConfig:
    base = {"objective": Objective.vln_ids, "steps": 6, "batch_size": 4, "checkpoint_every": 2, "lr": 3e-3,
            "warmup_steps": 2, "model": SMALL}
    return TrainConfig(**{**base, **kw})



def test_a_few_steps_and_the_loss_falls(synth_val_dataset, tmp_path):
    ck = train(synth_val_dataset, tmp_path / "ck.pt", _cfg(steps=30, batch_size=8))
    assert ck.step == 30 and len(ck.losses) == 30
    assert sum(ck.losses[-5:]) / 5 < 0.75 * sum(ck.losses[:5]) / 5
    # trained on the train split only: the val_unseen scene's episodes are never seen
    assert ck.episodes == ("synth-s0-000000", "synth-s0-000001", "synth-s0-000002", "synth-s0-000003")
    again = load_checkpoint(tmp_path / "ck.pt")
    assert again.step == 30 and again.words.tokens == ck.words.tokens and again.config == ck.config


def test_resume_after_a_kill_gives_the_same_weights(synth_val_dataset, tmp_path):
    cfg = _cfg()
    full = train(synth_val_dataset, tmp_path / "full.pt", cfg)

    class Killed(Exception):
        pass

    def kill_at_5(step: int, loss: float) -> None:
        if step == 5:
            raise Killed
    with pytest.raises(Killed):
        train(synth_val_dataset, tmp_path / "cut.pt", cfg, on_step=kill_at_5)
    assert load_checkpoint(tmp_path / "cut.pt").step == 4          # the last checkpoint survives
    starts: list[int] = []
    resumed = train(synth_val_dataset, tmp_path / "cut.pt", cfg, on_start=starts.append)
    assert starts == [4] and resumed.step == 6
    assert resumed.losses == full.losses
    a, b = full.model.state_dict(), load_checkpoint(tmp_path / "cut.pt").model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_vln_only_and_train_episodes(synth_val_dataset, tmp_path):
    ck = train(synth_val_dataset, tmp_path / "v.pt", _cfg(objective=Objective.vln, steps=2, train_episodes=2))
    assert ck.episodes == ("synth-s0-000000", "synth-s0-000001")
    assert TrainConfig(objective=Objective.vln_ids, batch_size=16, ids_ratio=0.25).counts() == {"vln": 12, "ids": 4}
    with pytest.raises(DatasetError, match="5 training episodes asked for"):
        train(synth_val_dataset, tmp_path / "x.pt", _cfg(train_episodes=5))


def test_a_larger_steps_continues_the_run(synth_val_dataset, tmp_path):
    """--steps 6 after a finished 4-step run goes on from step 4, to the weights of a 6-step run."""
    out = tmp_path / "ck.pt"
    train(synth_val_dataset, out, _cfg(steps=4))
    starts: list[int] = []
    logs: list[str] = []
    cont = train(synth_val_dataset, out, _cfg(steps=6), on_start=starts.append, log=logs.append)
    assert starts == [4] and cont.step == 6 and cont.config.steps == 6
    assert any("continuing to 6 steps" in m for m in logs)
    full = train(synth_val_dataset, tmp_path / "full.pt", _cfg(steps=6))
    assert cont.losses == full.losses
    a, b = full.model.state_dict(), load_checkpoint(out).model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    # what the run is may not change: the model, the data, the objective
    for changed in ({"model": ModelConfig(dim=16, word_dim=16)}, {"train_episodes": 3}, {"lr": 1e-2},
                    {"objective": Objective.vln}):
        with pytest.raises(ConfigError, match="another config"):
            train(synth_val_dataset, out, _cfg(steps=8, **changed))


def test_checkpoints_are_guarded(synth_val_dataset, tmp_path):
    out = tmp_path / "ck.pt"
    train(synth_val_dataset, out, _cfg(steps=2))
    with pytest.raises(ConfigError, match="another config"):
        train(synth_val_dataset, out, _cfg(steps=2, seed=1))
    done = train(synth_val_dataset, out, _cfg(steps=2))          # already trained: nothing to do
    assert done.step == 2
    foreign = tmp_path / "notes.txt"
    foreign.write_text("mine")
    with pytest.raises(DatasetError, match="not a navida-data checkpoint"):
        train(synth_val_dataset, foreign, _cfg(steps=2))
    assert foreign.read_text() == "mine"
    with pytest.raises(ConfigError):
        TrainConfig(ids_ratio=1.0)
