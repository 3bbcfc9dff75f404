"""Closed-loop navigation: the agent loop of NaVIDA's evaluator over :class:`NavEnv`, and two reference policies.

The policy sees every view (the start view, then one per atomic action); when no action is
pending it is asked for a chunk of text, which is read leniently
(:func:`navida_data.core.grammar.read_model_output`: ``"stop"`` anywhere is STOP, no number is one unit,
unreadable sub-actions become one random move drawn from one generator seeded with the release's 41
per evaluation run) and only the first 2 sub-actions are executed, one atomic action per step.

Reference policies (the baselines of ``eval-nav --baselines``): :class:`OraclePolicy` follows the
ground-truth actions (chunked greedily into sub-actions of at most 3 units, rendered as text and read
back like a model's), :class:`StopPolicy` always says ``stop``, :class:`ConstantPolicy` always says
the same chunk (``forward 75 cm``), :class:`RandomPolicy` says a random chunk of the grammar. A
trained model is :class:`navida_data.train.evaluate.ModelPolicy`.
"""

from __future__ import annotations

import json
import math
import random
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from navida_data.core.actions import Action
from navida_data.core.grammar import (
    MAX_UNITS_PER_SUBACTION,
    RELEASE_EVAL_SEED,
    RELEASE_EXECUTED_SUBACTIONS,
    SubAction,
    read_model_output,
    render,
)
from navida_data.storage.shards import write_bytes_atomic
from navida_data.train.env import MAX_STEPS, NavEnv, NavEpisode, iter_episodes
from navida_data.train.metrics import EpisodeMetrics, summarise


class Policy(Protocol):
    """``sees`` (optional, True if absent): whether the policy looks at the views; the environment renders
    none for one that does not."""

    def reset(self, episode: NavEpisode) -> None: ...
    def observe(self, view: bytes) -> None: ...
    def act(self, step: int) -> str: ...


def greedy_subactions(actions: Sequence[int], n: int = RELEASE_EXECUTED_SUBACTIONS,
                      max_units: int = MAX_UNITS_PER_SUBACTION) -> list[SubAction]:
    """The first ``n`` sub-actions of ``actions``: runs of one action, ``max_units`` long at most."""
    out: list[SubAction] = []
    i = 0
    while i < len(actions) and len(out) < n:
        j = i
        while j < len(actions) and actions[j] == actions[i] and j - i < max_units and actions[i] != 0:
            j += 1
        j = max(j, i + 1)
        out.append(SubAction(int(actions[i]), j - i))
        i = j
    return out


class OraclePolicy:
    """Follows the episode's ground-truth actions from the current step."""

    sees = False

    def reset(self, episode: NavEpisode) -> None:
        self.episode = episode

    def observe(self, view: bytes) -> None:
        pass

    def act(self, step: int) -> str:
        rest = self.episode.gt_actions[step:] or (0,)
        return render(greedy_subactions(rest), self.episode.units)


class StopPolicy:
    """Says ``stop`` at once."""

    sees = False

    def reset(self, episode: NavEpisode) -> None:
        pass

    def observe(self, view: bytes) -> None:
        pass

    def act(self, step: int) -> str:
        return "stop"


class ConstantPolicy:
    """Says the same text at every call (by default the most common first sub-action, a long step)."""

    sees = False

    def __init__(self, text: str = "forward 75 cm") -> None:
        self.text = text

    def reset(self, episode: NavEpisode) -> None:
        pass

    def observe(self, view: bytes) -> None:
        pass

    def act(self, step: int) -> str:
        return self.text


class RandomPolicy:
    """A random chunk at every call: ``RELEASE_EXECUTED_SUBACTIONS`` sub-actions, each uniform over the
    grammar's ten (forward / turn left / turn right x 1-3 units, and stop); seeded per episode."""

    sees = False

    def __init__(self, seed: int = RELEASE_EVAL_SEED) -> None:
        self.seed = seed

    def reset(self, episode: NavEpisode) -> None:
        self.episode = episode
        self.rng = random.Random(f"{self.seed}:{episode.key}")

    def observe(self, view: bytes) -> None:
        pass

    def act(self, step: int) -> str:
        choices = [SubAction(int(a), n) for a in (Action.FORWARD, Action.TURN_LEFT, Action.TURN_RIGHT)
                   for n in range(1, MAX_UNITS_PER_SUBACTION + 1)] + [SubAction(int(Action.STOP), 1)]
        subs = [self.rng.choice(choices) for _ in range(RELEASE_EXECUTED_SUBACTIONS)]
        return render(subs, self.episode.units)


BASELINES: dict[str, Callable[[], Policy]] = {
    "oracle": OraclePolicy, "stop": StopPolicy, "forward": ConstantPolicy, "random": RandomPolicy}
"""The trivial and the perfect policies every model is compared with (``eval-nav --baselines``)."""


@dataclass
class EpisodeRun:
    metrics: EpisodeMetrics
    predictions: list[dict[str, Any]]
    collisions: int


RELEASE_EARLY_STOP_ROTATION = 25
"""NaVIDA's evaluator stops an episode whose distance to the goal has not changed for more than this many steps."""
RELEASE_EARLY_STOP_STEPS = 400
"""... and one that has run more than this many steps."""


def run_episode(episode: NavEpisode, policy: Policy, rng: random.Random, max_steps: int = MAX_STEPS,
                early_stop: bool = False) -> EpisodeRun:
    """Drive one episode to STOP or the step limit; the predictions say what the agent did per model call.

    ``early_stop`` adds the release evaluator's two rules (``EARLY_STOP_ROTATION``, ``EARLY_STOP_STEPS``):
    the agent's action is replaced by STOP once the distance to the goal has stayed the same for more
    than 25 steps (spinning in place, walking into a wall) or after 400 steps."""
    env = NavEnv(episode, max_steps, render=getattr(policy, "sees", True))
    policy.reset(episode)
    policy.observe(env.reset())
    pending: list[int] = []
    preds: list[dict[str, Any]] = []
    last_d, same = math.inf, 0
    while not env.done:
        d = env.distances[-1]
        if d != last_d:
            last_d, same = d, 0
        else:
            same += 1
        if not pending:
            text = policy.act(env.steps)
            reading = read_model_output(text, episode.units, rng)
            pending = list(reading.actions)
            preds.append({"episode_id": episode.episode_id, "instruction_index": episode.instruction_index,
                          "step": env.steps, "text": text, "executed": [], "random_draws": reading.random_draws})
        a = pending.pop(0)
        if early_stop and (same > RELEASE_EARLY_STOP_ROTATION or env.steps > RELEASE_EARLY_STOP_STEPS):
            a = int(Action.STOP)
            preds[-1]["early_stop"] = True
        view = env.step(a)
        preds[-1]["executed"].append(a)
        if view is not None:
            policy.observe(view)
    return EpisodeRun(env.metrics(), preds, env.collisions)


def evaluate_nav(root: Path, policy: Policy, split: str = "val_unseen", max_episodes: int | None = None,
                 max_steps: int = MAX_STEPS, early_stop: bool = False,
                 on_episode: Callable[[EpisodeRun], None] | None = None) -> tuple[dict[str, float], list[EpisodeRun]]:
    """Every episode of ``split`` (the first ``max_episodes``), one run of the lenient reader's generator."""
    rng = random.Random(RELEASE_EVAL_SEED)
    runs: list[EpisodeRun] = []
    for i, ep in enumerate(iter_episodes(root, split)):
        if max_episodes is not None and i >= max_episodes:
            break
        run = run_episode(ep, policy, rng, max_steps, early_stop)
        runs.append(run)
        if on_episode:
            on_episode(run)
    summary = summarise([r.metrics for r in runs])
    summary["collisions"] = float(np.mean([r.collisions for r in runs]))
    return summary, runs


def count_episodes(root: Path, split: str) -> int:
    return sum(1 for _ in iter_episodes(root, split))


def write_jsonl(path: Path, rows: Iterator[dict[str, Any]] | Sequence[dict[str, Any]]) -> None:
    data = "".join(json.dumps(r, ensure_ascii=False) + "\n" for r in rows)
    write_bytes_atomic(path, data.encode())


def nav_prediction_rows(runs: Sequence[EpisodeRun]) -> Iterator[dict[str, Any]]:
    for r in runs:
        yield from r.predictions
