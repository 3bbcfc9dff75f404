"""Hierarchical probabilistic action chunking (HPAC, Algorithm 1 of the paper, as released).

Walk the atomic actions from index 1 with one uniform draw per action. An action joins the
current sub-action when it equals the previous action, the draw is <= ``p``, it is not STOP and
the sub-action holds fewer than ``max_units`` units; otherwise it opens a new sub-action while
the chunk holds fewer than ``n`` sub-actions, else the chunk closes and the action starts the
next one. Each (seed, task, record) has its own generator from a stable hash, so chunks never
depend on processing order, worker count or the input file's name. A record is one instruction of
one input episode (the release's JSONL line), keyed by its input episode id and instruction index.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from navida_data.core.actions import Action
from navida_data.core.grammar import SubAction
from navida_data.errors import ConfigError

TASKS = ("vln", "ids")


class IdsPer(StrEnum):
    """What IDS triplets are made per: each record (the release) or each trajectory (de-duplicated)."""

    record = "record"
    trajectory = "trajectory"


@dataclass(frozen=True)
class HPACConfig:
    """HPAC parameters.

    p: probability that a repeated action merges into the current sub-action.
    n: maximum sub-actions per chunk.
    max_units: maximum atomic actions per sub-action (NaVIDA's evaluator caps at 3).
    seed: base seed of the per-episode generators.
    shared_chunking: VLN and IDS use the same chunks (drawn once, under task ``vln``).
    ids_per: ``record`` (the release: every record is chunked and makes its own IDS triplets) or
      ``trajectory`` (IDS chunks drawn once per trajectory, for its first record: one set of
      triplets however many instructions share the path). VLN chunks are always per record.
    """

    p: float = 0.7
    n: int = 3
    max_units: int = 3
    seed: int = 0
    shared_chunking: bool = False
    ids_per: IdsPer = IdsPer.record

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "ids_per", IdsPer(self.ids_per))
        except ValueError:
            raise ConfigError(f"ids_per must be one of {[v.value for v in IdsPer]}, got {self.ids_per!r}") from None
        if not 0.0 <= self.p <= 1.0:
            raise ConfigError(f"HPAC p must be in [0, 1], got {self.p}")
        if self.n < 1:
            raise ConfigError(f"HPAC n must be >= 1, got {self.n}")
        if not 1 <= self.max_units <= 3:
            raise ConfigError(f"HPAC max_units must be in 1..3 (the grammar's limit), got {self.max_units}")


@dataclass(frozen=True)
class Chunk:
    """One HPAC chunk: sub-actions starting at atomic step ``start_step``."""

    start_step: int
    sub_actions: tuple[SubAction, ...]

    @property
    def num_atomic(self) -> int:
        return sum(s.count for s in self.sub_actions)


def stable_seed(seed: int, task: str, key: str) -> int:
    """A 64-bit seed from (seed, task, key) that does not depend on Python's ``hash``."""
    h = hashlib.blake2b(f"{seed}\x1f{task}\x1f{key}".encode(), digest_size=8)
    return int.from_bytes(h.digest(), "little")


def record_key(source_episode_id: str, instruction_index: int) -> str:
    """The generator key of a record: its input episode id and instruction index, nothing else."""
    return f"{source_episode_id}\x1f{int(instruction_index)}"


def episode_rng(seed: int, task: str, key: str) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(stable_seed(seed, task, key)))


def hpac(actions: Sequence[int], draws: Sequence[float] | np.ndarray, p: float = 0.7, n: int = 3,
         max_units: int = 3) -> list[Chunk]:
    """Chunk ``actions`` with the uniform ``draws`` (one per action from index 1)."""
    if len(actions) == 0:
        return []
    if len(draws) < len(actions) - 1:
        raise ValueError(f"need {len(actions) - 1} draws, got {len(draws)}")
    chunks: list[Chunk] = []
    start = 0
    subs: list[list[int]] = [[int(actions[0]), 1]]
    for i in range(1, len(actions)):
        a = int(actions[i])
        cur = subs[-1]
        if (a == actions[i - 1] and p > 0 and draws[i - 1] <= p and a != Action.STOP
                and cur[1] < max_units):
            cur[1] += 1
        elif len(subs) < n:
            subs.append([a, 1])
        else:
            chunk = Chunk(start, tuple(SubAction(x, c) for x, c in subs))
            chunks.append(chunk)
            start += chunk.num_atomic
            subs = [[a, 1]]
    chunks.append(Chunk(start, tuple(SubAction(x, c) for x, c in subs)))
    return chunks


def record_draws(n_actions: int, key: str, task: str, cfg: HPACConfig) -> np.ndarray:
    """The uniform draws HPAC uses for ``task`` on the record ``key`` (see :func:`record_key`)."""
    if task not in TASKS:
        raise ConfigError(f"unknown task {task!r}; expected one of {TASKS}")
    return episode_rng(cfg.seed, "vln" if cfg.shared_chunking else task, key).random(max(n_actions - 1, 0))


def chunk_episode(actions: Sequence[int], key: str, task: str, cfg: HPACConfig) -> list[Chunk]:
    """HPAC chunks of one record's actions for ``task`` with the record's own stable generator."""
    draws = record_draws(len(actions), key, task, cfg)
    return hpac(actions, draws, cfg.p, cfg.n, cfg.max_units)
