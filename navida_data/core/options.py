"""Declaring a config field as an option, once: :func:`option` on a field of a config dataclass
records how it is set (its help, bounds, CLI spelling, pipeline key and table).

The declaration only; what is derived from it (the pipeline's strict models, the CLI's options,
the config from either's values) is :mod:`navida_data.sources.options`. It lives here, at the bottom
of the import graph, so that configs of every layer declare their options the same way: the
sources', ingest's (:class:`~navida_data.stages.ingest.IngestConfig`) and the shard writer's
(:class:`~navida_data.storage.shards.WriterConfig`, in ``storage/``, which imports nothing above ``core/``).
"""

from __future__ import annotations

from dataclasses import MISSING, dataclass, field
from typing import Any


@dataclass(frozen=True)
class Opt:
    """How one config field is set. ``key``: the pipeline key and CLI name when not the field's
    name; ``flags``: the CLI spellings (default ``--key-with-dashes``); ``argument``: a CLI argument
    rather than an option; ``path``: ``file`` or ``dir`` for an input path that the pipeline checks
    (every ``Path`` is relative to the pipeline file); ``ge`` .. ``lt``: numeric bounds;
    ``min_length``: of a string, or of each string of a list; ``min_items``: of a list; ``sep``: the
    CLI gives a tuple as one string split at it; ``negation``: a CLI flag that sets the option to
    ``False`` (the pipeline then takes true or false too); ``group``: a nested config; ``table``:
    the pipeline sub-table holding the key (``shards``: ``[ingest.shards]``), none: the section itself."""

    help: str = ""
    key: str = ""
    flags: tuple[str, ...] = ()
    argument: bool = False
    path: str = ""
    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    min_length: int | None = None
    min_items: int | None = None
    sep: str = ","
    negation: str = ""
    negation_help: str = ""
    group: bool = False
    table: str = ""


def option(default: Any = MISSING, *, default_factory: Any = MISSING, **opt: Any) -> Any:
    """A dataclass field that is an option (see :class:`Opt` for ``opt``)."""
    return field(default=default, default_factory=default_factory, metadata={"option": Opt(**opt)})
