"""The history frames of a VLN sample, as NaVIDA's release picks them.

History of a chunk starting at step t: frames 0..t-1 subsampled to ``history`` keeping both
ends (index ``round(i * (L - 1) / (history - 1))``, Python's round), all of them when
L <= history; at t = 0 the current frame is the single history image.
"""

from __future__ import annotations

from functools import lru_cache


def history_steps(t: int, history: int = 8) -> list[int]:
    """History frame indices for a chunk starting at step ``t``."""
    return list(history_tuple(t, history))


@lru_cache(maxsize=65536)
def history_tuple(t: int, history: int) -> tuple[int, ...]:
    """:func:`history_steps` as a tuple, cached (one per (t, history) seen)."""
    if t == 0:
        return (0,)
    if t <= history:
        return tuple(range(t))
    return tuple(round(i * (t - 1) / (history - 1)) for i in range(history))
