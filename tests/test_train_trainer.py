"""Training: the loss falls, a killed run resumes to the same weights, checkpoints are guarded."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch

from navida_data.core.grammar import canonical, parse, render
from navida_data.errors import ConfigError, DatasetError
from navida_data.train.config import ModelConfig, Objective, Schedule, Targets, TrainConfig
from navida_data.train.data import TrainingData, model_decode, target_of
from navida_data.train.trainer import _after_validation, learning_rate, load_checkpoint, train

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


def test_threads_give_their_own_deterministic_run(synth_val_dataset, tmp_path):
    """--threads N: two runs with N threads are equal bit for bit; N is part of the run (a resume with another
    number is refused, as the weights depend on it)."""
    try:
        a = train(synth_val_dataset, tmp_path / "a.pt", _cfg(steps=3, threads=2))
        assert torch.get_num_threads() == 2
        b = train(synth_val_dataset, tmp_path / "b.pt", _cfg(steps=3, threads=2))
        assert a.losses == b.losses and load_checkpoint(tmp_path / "a.pt").config.threads == 2
        sa, sb = a.model.state_dict(), b.model.state_dict()
        assert all(torch.equal(sa[k], sb[k]) for k in sa)
        with pytest.raises(ConfigError, match="another config"):
            train(synth_val_dataset, tmp_path / "a.pt", _cfg(steps=4, threads=1))
    finally:
        torch.set_num_threads(1)
    with pytest.raises(ConfigError, match="--threads must be >= 1"):
        TrainConfig(threads=0)


def test_val_ids_counts_the_held_out_ids_triplets_in_the_validation_loss(synth_dataset, tmp_path):
    """--val-ids: the validation loss is the mean token loss of the held-out episodes' VLN samples and IDS
    triplets (so the best weights answer to both objectives); off, VLN samples alone."""
    from navida_data.train.trainer import _Validation

    cfg = _cfg(steps=2, holdout=1, eval_every=1, val_ids=True)
    ck = train(synth_dataset, tmp_path / "v.pt", cfg)
    decode = model_decode(cfg.model, cfg.interpolation)
    both = TrainingData(synth_dataset, cfg.tasks, decode, holdout=1, holdout_only=True, targets=cfg.targets)
    vln = TrainingData(synth_dataset, ("vln",), decode, holdout=1, holdout_only=True, targets=cfg.targets)
    assert both.items["ids"] and both.items["vln"] == vln.items["vln"]
    with_ids, alone = _Validation(both, ck), _Validation(vln, ck)
    assert len(with_ids.batches) > len(alone.batches)
    assert [v for _, v in ck.val_losses][-1] == pytest.approx(with_ids.loss(ck.model))
    assert with_ids.loss(ck.model) != pytest.approx(alone.loss(ck.model))
    assert load_checkpoint(tmp_path / "v.pt").config.val_ids
    with pytest.raises(ConfigError, match="another config"):
        train(synth_dataset, tmp_path / "v.pt", _cfg(steps=3, holdout=1, eval_every=1))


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


def test_the_cosine_schedule_warms_up_then_decays_to_zero_at_steps():
    cfg = TrainConfig(steps=1100, warmup_steps=100, lr=1e-3, schedule=Schedule.cosine)
    assert learning_rate(cfg, 0, 0) == pytest.approx(1e-5)
    assert learning_rate(cfg, 99, 0) == pytest.approx(1e-3)
    assert learning_rate(cfg, 600, 0) == pytest.approx(5e-4)
    assert learning_rate(cfg, 1100, 0) == pytest.approx(0.0, abs=1e-12)
    assert learning_rate(cfg, 600, 3) == learning_rate(cfg, 600, 0)     # plateau halvings do not apply
    lrs = [learning_rate(cfg, s, 0) for s in range(99, 1101)]
    assert all(a >= b for a, b in zip(lrs, lrs[1:]))
    plateau = TrainConfig(steps=1100, warmup_steps=100, lr=1e-3)
    assert learning_rate(plateau, 600, 2) == pytest.approx(2.5e-4)


def test_cosine_never_halves_on_a_plateau_and_canonical_targets_are_learnt(synth_val_dataset, tmp_path):
    stalls = [1.0, 1.1, 1.2, 1.3]
    for schedule, halvings in ((Schedule.plateau, 3), (Schedule.cosine, 0)):
        ck = SimpleNamespace(config=TrainConfig(schedule=schedule, lr_patience=1, patience=0), val_losses=[],
                             best=None, best_step=0, bad_evals=0, decays=0, stopped_early=False, step=0,
                             model=torch.nn.Linear(1, 1))
        for v in stalls:
            _after_validation(ck, v)
        assert ck.decays == halvings and ck.bad_evals == 3
    train(synth_val_dataset, tmp_path / "c.pt", _cfg(steps=4, schedule=Schedule.cosine, targets=Targets.canonical))
    again = load_checkpoint(tmp_path / "c.pt")
    assert again.config.schedule == Schedule.cosine and again.config.targets == Targets.canonical
    # the decoder's vocabulary holds the canonical texts' amounts; the data's release texts are unchanged
    data = TrainingData(synth_val_dataset, ("vln", "ids"), model_decode(SMALL), "train", targets="canonical")
    release = TrainingData(synth_val_dataset, ("vln", "ids"), model_decode(SMALL), "train")
    pairs = [(a.target_text, b.target_text) for t in data.items for a, b in zip(data.items[t], release.items[t])]
    assert all(a == render(canonical(parse(b))) for a, b in pairs)
    assert any(a != b for a, b in pairs)
    # a checkpoint written before the options reads as the release's behaviour
    old = {k: v for k, v in TrainConfig().to_dict().items() if k not in ("schedule", "targets")}
    assert TrainConfig.from_dict(old) == TrainConfig()


def test_target_of_keeps_what_is_not_action_grammar():
    assert target_of("forward 25 cm, forward 50 cm", "canonical") == "forward 75 cm"
    assert target_of("forward 25 cm, forward 50 cm") == "forward 25 cm, forward 50 cm"
    assert target_of("B", "canonical") == "B"                       # an MCQ answer
    with pytest.raises(ValueError, match="'shortest' is not a valid Targets"):
        target_of("stop", "shortest")
