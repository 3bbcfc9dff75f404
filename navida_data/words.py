"""Counts in messages, in English: ``1 episode``, ``2 episodes``."""

from __future__ import annotations


def plural(n: int, word: str, many: str | None = None) -> str:
    """``n`` and ``word``, plural unless ``n`` is 1 (``many``: an irregular plural, e.g. ``entries``)."""
    return f"{n:,} {word if n == 1 else many or word + 's'}"
