"""Sources by name, for pipeline configs."""

from __future__ import annotations

from typing import Any

from navida_data.errors import ConfigError
from navida_data.sources.base import Source

KNOWN = ("synthetic",)


def make(kind: str | None, spec: dict[str, Any], where: str) -> Source:
    raise ConfigError(f"{where}: unknown source {kind!r}; known: {list(KNOWN)}")
