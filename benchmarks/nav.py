"""Closed-loop evaluation speed (issue 16): the reference model in the agent loop of the synthetic world,
episodes/s and steps/s, against the environment alone (the same episodes replayed by the oracle: rendering,
encoding and the distance field, no model), measured in the same run.

The model is asked at every call the oracle is asked (it decodes each view and writes a chunk), but the
oracle's chunk is executed: the two runs take exactly the same steps, so the ratio is the model's cost in
the loop at real episode lengths (an untrained model would stop at once and time nothing).

Also the policy as it was before 2026-12-18 (:class:`WholePolicy`: every call encodes all its views and the
instruction afresh) against :class:`ModelPolicy` (each view and the instruction encoded once per episode),
on the same path: the speed-up of that change."""

from __future__ import annotations

import random
import time

from benchmarks.common import Context, Result
from navida_data.core.grammar import RELEASE_EVAL_SEED
from navida_data.core.history import history_steps
from navida_data.train.agent import OraclePolicy, run_episode
from navida_data.train.config import ModelConfig, Objective, TrainConfig
from navida_data.train.env import iter_episodes
from navida_data.train.evaluate import ModelPolicy, generate_texts
from navida_data.train.model import vln_example
from navida_data.train.trainer import train


def _dataset(ctx: Context):
    from tests.conftest import build_synthetic
    return build_synthetic(ctx.tmp / "nav-bench", episodes=8 if ctx.quick else 20, episodes_per_scene=4, val_every=2)


class ShadowPolicy:
    """Runs ``model`` on every view and at every call (its cost), executes ``follow``'s chunk (its path)."""

    def __init__(self, model, follow) -> None:
        self.model, self.follow = model, follow

    def reset(self, episode) -> None:
        self.model.reset(episode)
        self.follow.reset(episode)

    def observe(self, view: bytes) -> None:
        self.model.observe(view)
        self.follow.observe(view)

    def act(self, step: int) -> str:
        self.model.act(step)
        return self.follow.act(step)


class WholePolicy(ModelPolicy):
    """The model policy before 2026-12-18: each call decodes its whole example (all its views, the instruction)."""

    def act(self, step: int) -> str:
        t = len(self.views) - 1
        steps = [*history_steps(t), t]
        ex = vln_example([self.views[i] for i in steps[:-1]], self.views[t], self.episode.instruction, None, steps)
        return generate_texts(self.ck, [ex])[0]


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
    m_eps, m_steps = _speed(episodes, ShadowPolicy(ModelPolicy(ck), OraclePolicy()), 500)
    w_eps, w_steps = _speed(episodes, ShadowPolicy(WholePolicy(ck), OraclePolicy()), 500)
    steps = o_steps / o_eps
    return [
        Result("closed loop: model episodes/s, each view encoded once", m_eps, "episodes/s",
               "every call encodes all its views (before)", w_eps, m_eps / w_eps,
               note=f"the same {len(episodes)} episodes and path; {w_steps:.0f} steps/s before"),
        Result("closed loop: model steps/s", m_steps, "steps/s", "env alone (oracle replay)", o_steps,
               m_steps / o_steps, note=f"{len(episodes)} val_unseen episodes, {steps:.0f} steps each on average; "
               "the model asked at every call of the oracle's path, one thread"),
        Result("closed loop: model episodes/s", m_eps, "episodes/s", "env alone episodes/s", o_eps, m_eps / o_eps),
    ]


BENCHMARKS = [bench_closed_loop]
