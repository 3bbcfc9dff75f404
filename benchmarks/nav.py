"""Closed-loop evaluation speed (issue 16): the reference model driving the agent in the synthetic world,
episodes/s and steps/s, against the environment alone (the same episodes replayed by the oracle: rendering,
encoding and the distance field, no model), measured in the same run."""

from __future__ import annotations

import random
import time

from benchmarks.common import Context, Result
from navida_data.core.grammar import RELEASE_EVAL_SEED
from navida_data.train.agent import OraclePolicy, run_episode
from navida_data.train.config import ModelConfig, Objective, TrainConfig
from navida_data.train.env import iter_episodes
from navida_data.train.evaluate import ModelPolicy
from navida_data.train.trainer import train


def _dataset(ctx: Context):
    from tests.conftest import build_synthetic
    return build_synthetic(ctx.tmp / "nav-bench", episodes=8 if ctx.quick else 20, episodes_per_scene=4, val_every=2)


def _speed(episodes, policy, max_steps: int) -> tuple[float, float]:
    rng = random.Random(RELEASE_EVAL_SEED)
    t = time.perf_counter()
    steps = sum(run_episode(ep, policy, rng, max_steps).metrics.steps for ep in episodes)
    dt = time.perf_counter() - t
    return len(episodes) / dt, steps / dt


def bench_closed_loop(ctx: Context) -> list[Result]:
    root = _dataset(ctx)
    cfg = TrainConfig(objective=Objective.vln_ids, steps=1, batch_size=4, model=ModelConfig())
    ck = train(root, ctx.tmp / "nav-bench.pt", cfg, cache_dir=ctx.tmp / "cache")
    episodes = list(iter_episodes(root, "val_unseen"))
    _speed(episodes[:1], OraclePolicy(), 60)          # warm: scenes, distance fields
    o_eps, o_steps = _speed(episodes, OraclePolicy(), 500)
    m_eps, m_steps = _speed(episodes, ModelPolicy(ck), 60)
    return [
        Result("closed loop: model steps/s", m_steps, "steps/s", "env alone (oracle replay)", o_steps,
               m_steps / o_steps, note=f"{len(episodes)} val_unseen episodes, model capped at 60 steps"),
        Result("closed loop: model episodes/s (60 steps)", m_eps, "episodes/s", "oracle episodes/s", o_eps,
               m_eps / o_eps),
    ]


BENCHMARKS = [bench_closed_loop]
