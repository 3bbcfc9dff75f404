"""The reference model learns: a few steps on a tiny build lower the held-out validation loss, and the
trained policy beats the constant-forward policy in closed loop on a fixed small split."""

from __future__ import annotations

import random

from navida_data.core.grammar import RELEASE_EVAL_SEED
from navida_data.train.agent import ConstantPolicy, run_episode
from navida_data.train.config import ModelConfig, Objective, TrainConfig
from navida_data.train.env import iter_episodes
from navida_data.train.evaluate import ModelPolicy
from navida_data.train.trainer import load_checkpoint, train


def test_validation_loss_falls_and_it_beats_constant_forward(synth_dataset, tmp_path):
    cfg = TrainConfig(objective=Objective.vln, steps=120, batch_size=8, lr=3e-3, warmup_steps=10, eval_every=20,
                      holdout=1, patience=0, checkpoint_every=1000, model=ModelConfig(dim=48, word_dim=24))
    ck = train(synth_dataset, tmp_path / "ck.pt", cfg)
    losses = [v for _, v in ck.val_losses]
    assert len(losses) == 6 and min(losses[1:]) < 0.7 * losses[0]     # held-out episode: loss falls
    model = ModelPolicy(load_checkpoint(tmp_path / "ck.pt", best=True))
    episodes = [ep for ep in iter_episodes(synth_dataset, "train") if ep.episode_id in ck.episodes]
    assert len(episodes) == 5
    scores = {}
    for name, policy in (("model", model), ("forward", ConstantPolicy())):
        rng = random.Random(RELEASE_EVAL_SEED)
        runs = [run_episode(ep, policy, rng, max_steps=80) for ep in episodes]
        scores[name] = sum(r.metrics.ndtw for r in runs) / len(runs)
    assert scores["model"] > scores["forward"], scores
