"""``build PIPELINE.toml``: every stage from one declarative config, validated whole before any work.

Sections: ``[ingest]`` (``source`` plus the source's options, ``strict``,
``max_reject_fraction``, and the ``[ingest.shards]`` sizes), ``[chunk]`` (HPAC), ``[ids]`` and
``[vln]`` (samples; leave a section out to skip that stage) and ``[engine]`` (``kind`` = ``local``
or ``ray``, ``workers``, ``address`` of a Ray cluster: every stage runs on it).
Relative input paths are relative to the pipeline file.

The file is checked whole, strictly (:mod:`navida_data.core.tables`), before anything runs: an unknown section
or key, a value of the wrong type (``embed_images = "no"``, ``workers = "two"``), out of range
(``max_episodes = 0``, ``max_bytes = -1``), not finite, a missing required key or an input path
that does not exist is a one-line :class:`ConfigError` naming the file, the section and key and
what was expected, e.g. ``p.toml [ingest.shards] max_bytes: expected an integer >= 1, got -1``.

Adding a key:

* to a stage: add the field to its config dataclass (``HPACConfig``, ``IDSConfig``, ``VLNConfig``)
  AND to the section's :class:`~navida_data.core.tables.Table` below, with its kind and constraints
  (``POS_INT``, ``Key("int", ge=..., le=...)``). Keys map by name; a key left out of the file keeps the
  dataclass default (tables carry no defaults of their own). ``tests/test_pipeline.py``
  fails when a dataclass field has no key.
* to ingest or the shard sizes: add the field to ``IngestConfig`` or ``WriterConfig`` with
  :func:`~navida_data.core.options.option` (``table="shards"`` for ``[ingest.shards]``, ``flags``
  for its ``ingest`` option): ``[ingest]``'s keys here (:data:`INGEST_FIELDS`) and every ``ingest``
  subcommand's option come from it.
* to ``[engine]``: add it to :data:`EngineSection` and read it in :func:`load_pipeline`.
* to a source: add the field to its config dataclass with :func:`~navida_data.sources.options.option`
  (help, bounds, ``path="file"`` / ``"dir"`` for an input path checked to exist): the source's
  keys here (:func:`source_section`) and its ``ingest`` subcommand's option come from it.
* a new source: its config dataclass and source class in :data:`navida_data.sources.registry.SOURCES`.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

from navida_data.core.grammar import Style
from navida_data.core.hpac import HPACConfig
from navida_data.core.tables import Given, Key, Table, TableErrors
from navida_data.engine import EngineConfig
from navida_data.errors import ConfigError
from navida_data.sources import registry
from navida_data.sources.base import Source
from navida_data.sources.options import check_paths, make_config, section_fields
from navida_data.stages.ids import IDSConfig
from navida_data.stages.ingest import IngestConfig
from navida_data.stages.vln import VLNConfig


@dataclass(frozen=True)
class Pipeline:
    source: Source
    ingest: IngestConfig
    chunk: HPACConfig
    ids: IDSConfig | None
    vln: VLNConfig | None
    engine: EngineConfig = EngineConfig()

    @property
    def workers(self) -> int:
        return self.engine.workers


POS_INT = Key("int", ge=1)
FRACTION = Key("float", ge=0.0, le=1.0)
STYLE = Key("choice", enum=Style)  # TOML gives the value, a string

INGEST_FIELDS = section_fields(IngestConfig)
"""The keys of ``[ingest]`` that are ingest's, not the source's (``strict``, ``max_reject_fraction``
and the ``[ingest.shards]`` table): derived from :class:`IngestConfig`'s options, the shard writer's
sizes (:class:`WriterConfig`) among them."""

ShardsSection: Table = INGEST_FIELDS["shards"].table  # type: ignore[assignment]
"""``[ingest.shards]``: ``max_episodes`` (IngestConfig) and the WriterConfig sizes."""


@cache
def source_section(kind: str) -> Table:
    """The keys of ``[ingest]`` for source ``kind``: ``source``, ingest's own (:data:`INGEST_FIELDS`) and the
    source's options, derived from its config dataclass (:mod:`navida_data.sources.options`)."""
    cls = registry.config_class(kind)
    return Table(f"{cls.__name__}Section", {"source": Key("choice", choices=(kind,), required=True), **INGEST_FIELDS,
                                             **section_fields(cls)})


ChunkSection = Table("ChunkSection", {
    "p": FRACTION, "n": POS_INT, "max_units": Key("int", ge=1, le=3), "seed": Key("int"),
    "shared_chunking": Key("bool"), "ids_per": Key("choice", choices=("record", "trajectory")),
    "generator": Key("choice", choices=("splitmix64", "pcg64"))})

IDSSection = Table("IDSSection", {
    "embed_images": Key("bool"), "style": STYLE, "chunking": Key("str"),
    "variant": Key("choice", choices=("plain", "mcq", "noised")), "sources": Key("list", item=Key("str")),
    "seed": Key("int")})

VLNSection = Table("VLNSection", {
    "embed_images": Key("bool"), "style": STYLE, "history": Key("int", ge=2), "chunking": Key("str")})

EngineSection = Table("EngineSection", {
    "kind": Key("choice", choices=("local", "ray")), "workers": Key("int", ge=0),
    "address": Key("str", min_length=1)})

MixtureIngest = Table("MixtureIngest", INGEST_FIELDS)
"""``[ingest]`` of a pipeline with ``[[inputs]]``: the keys every input shares (no source)."""


SECTIONS: dict[str, Table | None] = {
    "ingest": None, "inputs": None, "chunk": ChunkSection, "ids": IDSSection, "vln": VLNSection,
    "engine": EngineSection}
"""The pipeline's sections (``ingest``'s keys depend on its source)."""


def _validate(model: Table, doc: Any, path: Path, section: str) -> Given:
    if not isinstance(doc, dict):
        raise ConfigError(f"{path} [{section}]: expected a table, got {doc!r}")
    try:
        return model.check(doc)
    except TableErrors as e:
        parts = [f"[{'.'.join([section, *p.tables])}] {p.key}: {p.what}" for p in e.problems]
        raise ConfigError(f"{path} " + "; ".join(parts)) from None


def _check_paths(sec: Given, path: Path, section: str) -> None:
    kind = str(sec.source)
    for key, what, p in check_paths(registry.config_class(kind), sec.given(), path.parent):
        raise ConfigError(f"{path} [{section}] {key}: no such {'file' if what == 'file' else 'directory'} "
                          f"{sec[key]!r} (resolved relative to the pipeline file: {p})")


def _build(cls: type, sec: Given | None, path: Path, section: str, **extra: Any) -> Any:
    """The config dataclass of a validated section (its own checks, if any fail, named likewise)."""
    try:
        return cls(**(sec.given() if sec is not None else {}), **extra)
    except (ConfigError, ValueError, TypeError) as e:
        raise ConfigError(f"{path} [{section}]: {e}") from None


def _ingest(doc: Any, path: Path, section: str = "ingest") -> Given:
    if not isinstance(doc, dict):
        raise ConfigError(f"{path} [{section}]: expected a table, got {doc!r}")
    kind = doc.get("source")
    if kind is None:
        raise ConfigError(f"{path} [{section}] source: missing; expected one of "
                          f"{', '.join(map(repr, registry.KNOWN))}")
    if kind not in registry.SOURCES:
        raise ConfigError(f"{path} [{section}] source: unknown source {kind!r}; known: {list(registry.KNOWN)}")
    sec = _validate(source_section(kind), doc, path, section)
    _check_paths(sec, path, section)
    return sec


SHARED_INGEST_KEYS = frozenset(INGEST_FIELDS)
"""Keys of ``[ingest]`` that are not the source's: with ``[[inputs]]`` they stay in ``[ingest]``."""


def _source_spec(sec: Given) -> dict[str, Any]:
    """The source's options of a validated ``[ingest]`` (or ``[[inputs]]``) table: all but the
    shared keys and ``source``."""
    return {k: v for k, v in sec.given().items() if k not in SHARED_INGEST_KEYS and k != "source"}


def _ingest_values(sec: Given) -> dict[str, Any]:
    """Ingest's option values by key from a validated ``[ingest]``: its own keys and its tables' keys."""
    out: dict[str, Any] = {}
    for k, v in sec.given().items():
        if k in SHARED_INGEST_KEYS:
            out.update(v.given() if isinstance(v, Given) else {k: v})
    return out


def _inputs(docs: Any, path: Path) -> Source:
    """The mixture of a pipeline's ``[[inputs]]``: each a source table plus ``name`` and ``split``."""
    from navida_data.sources.mixture import Input, MixtureSource

    if not isinstance(docs, list) or not docs or not all(isinstance(d, dict) for d in docs):
        raise ConfigError(f"{path} [[inputs]]: expected one or more tables ([[inputs]] name = ..., source = ...)")
    out = []
    for k, doc in enumerate(docs):
        doc = dict(doc)
        name, split = doc.pop("name", None), doc.pop("split", None)
        where = f"inputs.{k}" if not isinstance(name, str) else f"inputs.{k} ({name})"
        if not isinstance(name, str) or not name:
            raise ConfigError(f"{path} [{where}] name: missing; every input needs a name (r2r, rxr, robot-lab...)")
        if split is not None and not isinstance(split, str):
            raise ConfigError(f"{path} [{where}] split: expected a string, got {split!r}")
        shared = sorted(SHARED_INGEST_KEYS & set(doc))
        if shared:
            raise ConfigError(f"{path} [{where}] {', '.join(shared)}: set in [ingest], which every input shares")
        sec = _ingest(doc, path, where)
        source = registry.make(sec.source, _source_spec(sec), f"{path} [{where}]", path.parent)
        try:
            out.append(Input(name, split, source))
        except ConfigError as e:
            raise ConfigError(f"{path} [{where}]: {e}") from None
    try:
        return MixtureSource(tuple(out))
    except ConfigError as e:
        raise ConfigError(f"{path} [[inputs]]: {e}") from None


def load_pipeline(path: Path) -> Pipeline:
    """Read and validate the whole pipeline file; nothing runs before it is known to be valid."""
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such pipeline file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: cannot read the pipeline file: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: invalid TOML: {e}") from e
    unknown = [k for k in doc if k not in SECTIONS]
    if unknown:
        raise ConfigError(f"{path}: unknown section {', '.join(f'[{k}]' for k in unknown)}; allowed sections: "
                          f"{', '.join(f'[{k}]' for k in SECTIONS)}")
    if "chunk" not in doc or ("ingest" not in doc and "inputs" not in doc):
        need = "chunk" if "chunk" not in doc else "ingest"
        raise ConfigError(f"{path}: a pipeline needs [ingest] (or [[inputs]]) and [chunk] sections; [{need}] is "
                          "missing")
    mixture = "inputs" in doc
    if mixture and isinstance(doc.get("ingest"), dict) and "source" in doc["ingest"]:
        raise ConfigError(f"{path} [ingest] source: a pipeline with [[inputs]] names each input's source there")
    ing = (_validate(MixtureIngest, doc.get("ingest", {}), path, "ingest") if mixture
           else _ingest(doc["ingest"], path))
    secs: dict[str, Given] = {}
    for name, model in SECTIONS.items():
        if model is not None and name in doc:
            secs[name] = _validate(model, doc[name], path, name)
    engine = _build(EngineConfig, secs.get("engine"), path, "engine")
    ingest = make_config(IngestConfig, _ingest_values(ing), where=f"{path} [ingest]")
    if mixture:
        source = _inputs(doc["inputs"], path)
    else:
        source = registry.make(ing.source, _source_spec(ing), f"{path} [ingest]", path.parent)
    chunk = _build(HPACConfig, secs.get("chunk"), path, "chunk")
    ids = _build(IDSConfig, secs["ids"], path, "ids") if "ids" in secs else None
    vln = _build(VLNConfig, secs["vln"], path, "vln") if "vln" in secs else None
    return Pipeline(source, ingest, chunk, ids, vln, engine)
