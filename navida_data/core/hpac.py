"""Hierarchical probabilistic action chunking (HPAC, Algorithm 1 of the paper, as released).

Walk the atomic actions from index 1 with one uniform draw per action. An action joins the
current sub-action when it equals the previous action, the draw is <= ``p``, it is not STOP and
the sub-action holds fewer than ``max_units`` units; otherwise it opens a new sub-action while
the chunk holds fewer than ``n`` sub-actions, else the chunk closes and the action starts the
next one. A record is one instruction of one input episode (the release's JSONL line), keyed by
its input episode id and instruction index (:func:`record_key`).

Draws. Each (seed, task, record key) has its own generator, so chunks never depend on processing
order, worker count, the shard a record lands in or the input file's name. Its 64-bit seed is
``s = stable_seed(seed, task, key)``: the 8-byte BLAKE2b digest (``digest_size=8``), read
little-endian, of ``f"{seed}\x1f{task}\x1f{key}"`` in UTF-8, with ``task = "vln"`` for both
tasks under ``shared_chunking``. With ``generator = "splitmix64"`` (the default) the draw of
action ``i`` (i >= 1) is output ``i - 1`` of SplitMix64 seeded with ``s``::

    z = (s + i * 0x9E3779B97F4A7C15) mod 2**64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) mod 2**64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) mod 2**64
    z = z ^ (z >> 31)
    u = (z >> 11) * 2**-53                      # uniform in [0, 1)

A draw is a pure function of (s, i), so a whole shard's draws are one vectorised numpy
expression (:func:`batch_draws`) and a record drawn alone gets the same values as within any
batch. ``generator = "pcg64"`` is the earlier definition (before this was the default): numpy's
``Generator(PCG64(s)).random(len(actions) - 1)``, one numpy generator per record (much slower to
set up); datasets chunked before the ``generator`` field existed were chunked with it. The
generator is part of the chunk stage's config, so a resume with another generator rebuilds the
stage instead of mixing shards drawn both ways.

:func:`hpac` is the plain walk over one record (Chunk objects); :func:`hpac_batch` computes the
same chunks for many records at once as columns (what the chunk stage writes): a sub-action
starts where an action is not a merge candidate or where its run of candidates reaches a
multiple of ``max_units``, and every ``n`` sub-actions of a record make a chunk.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np

from navida_data.core.actions import Action
from navida_data.core.grammar import SubAction
from navida_data.errors import ConfigError

TASKS = ("vln", "ids")
GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)


class Generator(StrEnum):
    """How a record's uniform draws are made from its stable seed (see the module docstring)."""

    splitmix64 = "splitmix64"
    pcg64 = "pcg64"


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
    seed: base seed of the per-record generators.
    shared_chunking: VLN and IDS use the same chunks (drawn once, under task ``vln``).
    ids_per: ``record`` (the release: every record is chunked and makes its own IDS triplets) or
      ``trajectory`` (IDS chunks drawn once per trajectory, for its first record: one set of
      triplets however many instructions share the path). VLN chunks are always per record.
    generator: how draws are made from a record's seed: ``splitmix64`` (default, counter-based,
      vectorised per shard) or ``pcg64`` (numpy's PCG64 per record, the earlier definition).
    """

    p: float = 0.7
    n: int = 3
    max_units: int = 3
    seed: int = 0
    shared_chunking: bool = False
    ids_per: IdsPer = IdsPer.record
    generator: Generator = Generator.splitmix64

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "ids_per", IdsPer(self.ids_per))
        except ValueError:
            raise ConfigError(f"ids_per must be one of {[v.value for v in IdsPer]}, got {self.ids_per!r}") from None
        try:
            object.__setattr__(self, "generator", Generator(self.generator))
        except ValueError:
            raise ConfigError(f"generator must be one of {[v.value for v in Generator]}, "
                              f"got {self.generator!r}") from None
        if not 0.0 <= self.p <= 1.0:
            raise ConfigError(f"HPAC p must be in [0, 1], got {self.p}")
        if self.n < 1:
            raise ConfigError(f"HPAC n must be >= 1, got {self.n}")
        if not 1 <= self.max_units <= 3:
            raise ConfigError(f"HPAC max_units must be in 1..3 (the grammar's limit), got {self.max_units}")


    @classmethod
    def from_stage_config(cls, config: dict[str, Any]) -> HPACConfig:
        """The config a chunk stage recorded in a manifest; one recorded before the ``generator``
        field existed was drawn with ``pcg64``."""
        return cls(**{"generator": Generator.pcg64, **config})

    def draw_task(self, task: str) -> str:
        """The task name that keys ``task``'s generators (``vln`` for both under shared chunking)."""
        if task not in TASKS:
            raise ConfigError(f"unknown task {task!r}; expected one of {TASKS}")
        return "vln" if self.shared_chunking else task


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


def record_seeds(keys: Iterable[str], task: str, cfg: HPACConfig) -> np.ndarray:
    """The stable seeds (uint64) of the records ``keys`` for ``task`` (:func:`stable_seed`, batched)."""
    prefix = f"{cfg.seed}\x1f{cfg.draw_task(task)}\x1f"
    return stable_seeds([f"{prefix}{k}".encode() for k in keys])


def stable_seeds(messages: Iterable[bytes]) -> np.ndarray:
    """:func:`stable_seed` of already-joined ``f"{seed}\\x1f{task}\\x1f{key}"`` messages (UTF-8), as uint64."""
    blake = hashlib.blake2b
    digest = b"".join([blake(m, digest_size=8).digest() for m in messages])
    return np.frombuffer(digest, dtype="<u8").astype(np.uint64)


def splitmix64_uniforms(seeds: np.ndarray, counters: np.ndarray) -> np.ndarray:
    """Uniforms in [0, 1): SplitMix64 output ``counters - 1`` of each seed (element-wise)."""
    with np.errstate(over="ignore"):
        z = counters.astype(np.uint64)
        z *= GOLDEN
        z += seeds
        z ^= z >> np.uint64(30)
        z *= _MIX1
        z ^= z >> np.uint64(27)
        z *= _MIX2
        z ^= z >> np.uint64(31)
    z >>= np.uint64(11)
    return z.astype(np.float64) * 2.0**-53


def batch_draws(seeds: np.ndarray, offsets: np.ndarray, generator: Generator = Generator.splitmix64) -> np.ndarray:
    """The draws of many records at once, aligned with their concatenated actions: record ``r``
    has actions ``offsets[r]:offsets[r + 1]`` and seed ``seeds[r]``; element ``offsets[r] + i`` is
    the draw of its action ``i`` (the value at ``i = 0`` is not used by HPAC)."""
    offsets = np.asarray(offsets, dtype=np.int64)
    lengths = np.diff(offsets)
    total = int(offsets[-1]) if len(offsets) else 0
    if Generator(generator) == Generator.pcg64:
        out = np.zeros(total, dtype=np.float64)
        for r in range(len(lengths)):
            if lengths[r] > 1:
                out[offsets[r] + 1:offsets[r + 1]] = np.random.Generator(np.random.PCG64(int(seeds[r]))).random(
                    int(lengths[r]) - 1)
        return out
    pos = np.arange(total, dtype=np.int64) - np.repeat(offsets[:-1], lengths)
    return splitmix64_uniforms(np.repeat(np.asarray(seeds, dtype=np.uint64), lengths), pos)


def record_draws(n_actions: int, key: str, task: str, cfg: HPACConfig) -> np.ndarray:
    """The uniform draws HPAC uses for ``task`` on the record ``key`` (see :func:`record_key`):
    one per action from index 1."""
    s = stable_seed(cfg.seed, cfg.draw_task(task), key)
    k = max(n_actions - 1, 0)
    if cfg.generator == Generator.pcg64:
        return np.random.Generator(np.random.PCG64(s)).random(k)
    return splitmix64_uniforms(np.full(k, s, dtype=np.uint64), np.arange(1, k + 1, dtype=np.int64))


def chunk_episode(actions: Sequence[int], key: str, task: str, cfg: HPACConfig) -> list[Chunk]:
    """HPAC chunks of one record's actions for ``task`` with the record's own stable generator."""
    draws = record_draws(len(actions), key, task, cfg)
    return hpac(actions, draws.tolist(), cfg.p, cfg.n, cfg.max_units)


@dataclass(frozen=True)
class ChunkColumns:
    """HPAC chunks of many records as columns (Arrow list offsets, int32):

    record ``r`` has chunks ``chunk_offsets[r]:chunk_offsets[r + 1]``; chunk ``c`` starts at atomic
    step ``start_step[c]`` of its record, covers ``num_atomic[c]`` actions and has sub-actions
    ``sub_offsets[c]:sub_offsets[c + 1]`` of ``sub_action`` / ``sub_count`` (int8)."""

    chunk_offsets: np.ndarray
    start_step: np.ndarray
    num_atomic: np.ndarray
    sub_offsets: np.ndarray
    sub_action: np.ndarray
    sub_count: np.ndarray

    def record(self, r: int) -> list[Chunk]:
        """Record ``r``'s chunks as :class:`Chunk` objects (what :func:`hpac` returns)."""
        out = []
        for c in range(self.chunk_offsets[r], self.chunk_offsets[r + 1]):
            lo, hi = self.sub_offsets[c], self.sub_offsets[c + 1]
            out.append(Chunk(int(self.start_step[c]), tuple(
                SubAction(int(a), int(k)) for a, k in zip(self.sub_action[lo:hi], self.sub_count[lo:hi], strict=True))))
        return out


def hpac_batch(actions: np.ndarray, offsets: np.ndarray, draws: np.ndarray, p: float = 0.7, n: int = 3,
               max_units: int = 3) -> ChunkColumns:
    """:func:`hpac` over many records at once: record ``r`` is ``actions[offsets[r]:offsets[r + 1]]``
    and ``draws`` is aligned with ``actions`` as :func:`batch_draws` makes it."""
    a = np.asarray(actions, dtype=np.int16)
    offsets = np.asarray(offsets, dtype=np.int64)
    total = len(a)
    if len(draws) != total or (len(offsets) and offsets[-1] != total):
        raise ValueError(f"{total} actions, {len(draws)} draws and offsets ending at {offsets[-1:]} disagree")
    lengths = np.diff(offsets)
    cand = np.zeros(total, dtype=bool)
    if total > 1 and p > 0:
        np.equal(a[1:], a[:-1], out=cand[1:])
        cand &= draws <= p
        cand &= a != Action.STOP
        cand[offsets[:-1][lengths > 0]] = False  # a record's first action starts it
    if max_units == 1:  # every action is a sub-action of its own
        start = np.ones(total, dtype=bool)
    else:  # k = position in the run of candidates; every max_units-th opens a new sub-action
        idx = np.arange(total, dtype=np.int64)
        last = np.where(cand, 0, idx)
        np.maximum.accumulate(last, out=last)
        start = (idx - last) % max_units == 0
    sub_pos = np.flatnonzero(start)
    n_sub = len(sub_pos)
    sub_count = np.diff(sub_pos, append=total)
    sub_first = np.searchsorted(sub_pos, offsets)  # subs before each record
    subs_per = np.diff(sub_first)
    j = np.arange(n_sub, dtype=np.int64) - np.repeat(sub_first[:-1], subs_per)
    chunk_sub = np.flatnonzero(j % n == 0)
    chunk_pos = sub_pos[chunk_sub]
    chunks_per = (subs_per + (n - 1)) // n
    return ChunkColumns(
        chunk_offsets=np.concatenate(([0], np.cumsum(chunks_per))).astype(np.int32),
        start_step=(chunk_pos - np.repeat(offsets[:-1], chunks_per)).astype(np.int32),
        num_atomic=np.diff(chunk_pos, append=total).astype(np.int32),
        sub_offsets=np.append(chunk_sub, n_sub).astype(np.int32),
        sub_action=a[sub_pos].astype(np.int8),
        sub_count=sub_count.astype(np.int8))
