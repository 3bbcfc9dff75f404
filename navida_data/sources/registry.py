"""Sources by name: each name's config dataclass (its options, :mod:`navida_data.sources.options`)
and source class, for the pipeline's ``[ingest] source = "..."`` and the ``ingest`` subcommands.

A source module is imported only when its source is asked for.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import TYPE_CHECKING, Any

from navida_data.errors import ConfigError
from navida_data.sources.options import make_config

if TYPE_CHECKING:
    from navida_data.sources.base import Source

SOURCES: dict[str, tuple[str, str, str]] = {
    "synthetic": ("navida_data.sources.synthetic", "SyntheticConfig", "SyntheticSource"),
    "navida": ("navida_data.sources.navida", "NavidaConfig", "NavidaSource"),
    "streamvln": ("navida_data.sources.streamvln", "StreamVLNConfig", "StreamVLNSource"),
    "vlnce": ("navida_data.sources.vlnce", "VLNCEConfig", "VLNCESource"),
    "mcap": ("navida_data.sources.mcap.source", "McapConfig", "McapSource"),
}
"""Source name -> (module, config class, source class)."""

KNOWN = tuple(SOURCES)


def _classes(kind: str) -> tuple[type, Any]:
    module, config, source = SOURCES[kind]
    mod = importlib.import_module(module)
    return getattr(mod, config), getattr(mod, source)


def config_class(kind: str) -> type:
    """The config dataclass of source ``kind``."""
    return _classes(kind)[0]


def make(kind: str | None, values: dict[str, Any], where: str = "", base: Path | None = None) -> Source:
    """Source ``kind`` from its option values by key (a key left out keeps the default); relative
    paths are relative to ``base`` (the pipeline file's directory) when given; a bad value is a
    :class:`ConfigError` prefixed with ``where``."""
    if kind not in SOURCES:
        raise ConfigError(f"{where + ': ' if where else ''}unknown source {kind!r}; known: {list(KNOWN)}")
    config, source = _classes(kind)
    cfg = make_config(config, values, base, where)
    try:
        return source(cfg)  # type: ignore[no-any-return]
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{where}: {e}" if where else str(e)) from None
