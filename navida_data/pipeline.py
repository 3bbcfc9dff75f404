"""``build PIPELINE.toml``: every stage from one declarative config, validated whole before any work.

Sections: ``[ingest]`` (``source`` plus the source's options, ``strict``,
``max_reject_fraction``, and the ``[ingest.shards]`` sizes), ``[chunk]`` (HPAC), ``[ids]`` and
``[vln]`` (samples; leave a section out to skip that stage) and ``[engine]`` (``kind`` = ``local``
or ``ray``, ``workers``, ``address`` of a Ray cluster: every stage runs on it).
Relative input paths are relative to the pipeline file.

The file is checked with pydantic models in strict mode before anything runs: an unknown section
or key, a value of the wrong type (``embed_images = "no"``, ``workers = "two"``), out of range
(``max_episodes = 0``, ``max_bytes = -1``), not finite, a missing required key or an input path
that does not exist is a one-line :class:`ConfigError` naming the file, the section and key and
what was expected, e.g. ``p.toml [ingest.shards] max_bytes: expected an integer >= 1, got -1``.

Adding a key:

* to a stage: add the field to its config dataclass (``HPACConfig``, ``IDSConfig``, ``VLNConfig``)
  AND to the section's model below, with its type and constraints (``PosInt``,
  ``Field(ge=..., le=...)``). Keys map by name; a key left out of the file keeps the dataclass
  default (models carry no defaults of their own: ``None`` means unset). ``tests/test_pipeline.py``
  fails when a dataclass field has no key.
* to ingest or the shard sizes: add the field to ``IngestConfig`` or ``WriterConfig`` with
  :func:`~navida_data.core.options.option` (``table="shards"`` for ``[ingest.shards]``, ``flags``
  for its ``ingest`` option): ``[ingest]``'s keys here (:data:`INGEST_FIELDS`) and every ``ingest``
  subcommand's option come from it.
* to ``[engine]``: add it to :class:`EngineSection` and read it in :func:`load_pipeline`.
* to a source: add the field to its config dataclass with :func:`~navida_data.sources.options.option`
  (help, bounds, ``path="file"`` / ``"dir"`` for an input path checked to exist): the source's
  model here (:func:`source_section`) and its ``ingest`` subcommand's option come from it.
* a new source: its config dataclass and source class in :data:`navida_data.sources.registry.SOURCES`.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model

from navida_data.core.grammar import Style
from navida_data.core.hpac import HPACConfig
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


PosInt = Annotated[int, Field(ge=1)]
NonNegInt = Annotated[int, Field(ge=0)]
Fraction = Annotated[float, Field(ge=0.0, le=1.0)]
StyleKey = Annotated[Style, Field(strict=False)]  # TOML gives a string; strict mode would want the enum


class Section(BaseModel):
    """A pipeline table: unknown keys are errors, types are exact (no "yes" for true, no 8.5 for 8)."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)

    def given(self) -> dict[str, Any]:
        """The keys the file set (the others keep the config dataclass's default)."""
        return {k: getattr(self, k) for k in self.model_fields_set}


INGEST_FIELDS = section_fields(IngestConfig, Section)
"""The keys of ``[ingest]`` that are ingest's, not the source's (``strict``, ``max_reject_fraction``
and the ``[ingest.shards]`` table): derived from :class:`IngestConfig`'s options, the shard writer's
sizes (:class:`WriterConfig`) among them."""

ShardsSection: type[Section] = INGEST_FIELDS["shards"][0].__args__[0]
"""``[ingest.shards]``: ``max_episodes`` (IngestConfig) and the WriterConfig sizes."""


class IngestSection(Section):
    """Keys every ``[ingest]`` has, whatever the source: ``source`` and ingest's own
    (:data:`INGEST_FIELDS`, added by :func:`source_section`)."""

    source: str


@cache
def source_section(kind: str) -> type[IngestSection]:
    """The model of ``[ingest]`` for source ``kind``: the keys every ``[ingest]`` has, and the
    source's options, derived from its config dataclass (:mod:`navida_data.sources.options`)."""
    cls = registry.config_class(kind)
    model = create_model(f"{cls.__name__}Section", __base__=IngestSection, source=(Literal[kind], ...),
                         **INGEST_FIELDS, **section_fields(cls))  # type: ignore[call-overload]
    return model  # type: ignore[no-any-return]


class ChunkSection(Section):
    p: Fraction | None = None
    n: PosInt | None = None
    max_units: Annotated[int, Field(ge=1, le=3)] | None = None
    seed: int | None = None
    shared_chunking: bool | None = None
    ids_per: Literal["record", "trajectory"] | None = None
    generator: Literal["splitmix64", "pcg64"] | None = None


class IDSSection(Section):
    embed_images: bool | None = None
    style: StyleKey | None = None
    chunking: str | None = None
    variant: Literal["plain", "mcq", "noised"] | None = None
    sources: list[str] | None = None
    seed: int | None = None


class VLNSection(Section):
    embed_images: bool | None = None
    style: StyleKey | None = None
    history: Annotated[int, Field(ge=2)] | None = None
    chunking: str | None = None


class EngineSection(Section):
    kind: Literal["local", "ray"] | None = None
    workers: NonNegInt | None = None
    address: Annotated[str, Field(min_length=1)] | None = None


MixtureIngest: type[Section] = create_model("MixtureIngest", __base__=Section, **INGEST_FIELDS)  # type: ignore[call-overload]
"""``[ingest]`` of a pipeline with ``[[inputs]]``: the keys every input shares (no source)."""


SECTIONS: dict[str, type[Section] | None] = {
    "ingest": None, "inputs": None, "chunk": ChunkSection, "ids": IDSSection, "vln": VLNSection,
    "engine": EngineSection}
"""The pipeline's sections (``ingest``'s model depends on its source)."""

_EXPECTED = {
    "bool_type": "expected true or false", "int_type": "expected an integer", "float_type": "expected a number",
    "string_type": "expected a string", "list_type": "expected a list", "finite_number": "expected a finite number",
    "int_from_float": "expected an integer", "missing": "missing; it is required",
}


_BOUNDS = {"greater_than_equal": ">=", "greater_than": ">", "less_than_equal": "<=", "less_than": "<"}


def _describe(err: dict[str, Any], key: str, owner: type[BaseModel]) -> str:
    """One pydantic error about ``key`` of ``owner`` as ``key: what was expected, got VALUE``."""
    typ, ctx = err["type"], err.get("ctx") or {}
    if typ == "extra_forbidden":
        what = f"unknown key (allowed: {', '.join(sorted(owner.model_fields))})"
    elif typ == "model_type":
        what = "expected a table"
    elif typ in _BOUNDS:
        bound = next(iter(ctx.values()), "?")
        what = f"expected {'an integer' if isinstance(bound, int) else 'a number'} {_BOUNDS[typ]} {bound}"
    elif typ in ("enum", "literal_error"):
        what = f"expected one of {ctx.get('expected', '?')}"
    elif typ in _EXPECTED:
        what = _EXPECTED[typ]
    else:
        what = str(err["msg"]).replace("Input should be", "expected")
    if typ != "missing":
        what += f", got {err['input']!r}"
    return f"{key}: {what}"


def _split_loc(model: type[BaseModel], loc: tuple[Any, ...]) -> tuple[list[str], str, type[BaseModel]]:
    """(sub-tables, key, the model holding the key) of an error location: a key of a sub-table is
    named with its table (``[ingest.shards] max_bytes``), a list item by index (``languages[1]``)."""
    tables: list[str] = []
    i = 0
    while i < len(loc) - 1:
        ann = model.model_fields[str(loc[i])].annotation if str(loc[i]) in model.model_fields else None
        sub = [c for c in (ann, *getattr(ann, "__args__", ())) if isinstance(c, type) and issubclass(c, BaseModel)]
        if not sub:
            break
        tables.append(str(loc[i]))
        model = sub[0]
        i += 1
    key = str(loc[i]) + "".join(f"[{x}]" if isinstance(x, int) else f".{x}" for x in loc[i + 1:])
    return tables, key, model


def _validate(model: type[Section], doc: Any, path: Path, section: str) -> Section:
    if not isinstance(doc, dict):
        raise ConfigError(f"{path} [{section}]: expected a table, got {doc!r}")
    try:
        return model.model_validate(doc)
    except ValidationError as e:
        parts = []
        for err in e.errors():
            tables, key, owner = _split_loc(model, tuple(err["loc"]))
            parts.append(f"[{'.'.join([section, *tables])}] {_describe(dict(err), key, owner)}")
        raise ConfigError(f"{path} " + "; ".join(parts)) from None


def _check_paths(sec: IngestSection, path: Path, section: str) -> None:
    kind = str(sec.source)
    for key, what, p in check_paths(registry.config_class(kind), sec.given(), path.parent):
        raise ConfigError(f"{path} [{section}] {key}: no such {'file' if what == 'file' else 'directory'} "
                          f"{getattr(sec, key)!r} (resolved relative to the pipeline file: {p})")


def _build(cls: type, sec: Section | None, path: Path, section: str, **extra: Any) -> Any:
    """The config dataclass of a validated section (its own checks, if any fail, named likewise)."""
    try:
        return cls(**(sec.given() if sec is not None else {}), **extra)
    except (ConfigError, ValueError, TypeError) as e:
        raise ConfigError(f"{path} [{section}]: {e}") from None


def _ingest(doc: Any, path: Path, section: str = "ingest") -> IngestSection:
    if not isinstance(doc, dict):
        raise ConfigError(f"{path} [{section}]: expected a table, got {doc!r}")
    kind = doc.get("source")
    if kind is None:
        raise ConfigError(f"{path} [{section}] source: missing; expected one of "
                          f"{', '.join(map(repr, registry.KNOWN))}")
    if kind not in registry.SOURCES:
        raise ConfigError(f"{path} [{section}] source: unknown source {kind!r}; known: {list(registry.KNOWN)}")
    sec = _validate(source_section(kind), doc, path, section)
    assert isinstance(sec, IngestSection)
    _check_paths(sec, path, section)
    return sec


SHARED_INGEST_KEYS = frozenset(INGEST_FIELDS)
"""Keys of ``[ingest]`` that are not the source's: with ``[[inputs]]`` they stay in ``[ingest]``."""


def _source_spec(sec: IngestSection) -> dict[str, Any]:
    """The source's options of a validated ``[ingest]`` (or ``[[inputs]]``) table: all but the
    shared keys and ``source``."""
    return {k: v for k, v in sec.given().items() if k not in SHARED_INGEST_KEYS and k != "source"}


def _ingest_values(sec: Section) -> dict[str, Any]:
    """Ingest's option values by key from a validated ``[ingest]``: its own keys and its tables' keys."""
    out: dict[str, Any] = {}
    for k, v in sec.given().items():
        if k in SHARED_INGEST_KEYS:
            out.update(v.given() if isinstance(v, Section) else {k: v})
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
    ing: IngestSection | Section = (_validate(MixtureIngest, doc.get("ingest", {}), path, "ingest") if mixture
                                    else _ingest(doc["ingest"], path))
    secs: dict[str, Section | None] = {}
    for name, model in SECTIONS.items():
        if model is not None and name in doc:
            secs[name] = _validate(model, doc[name], path, name)
    engine = _build(EngineConfig, secs.get("engine"), path, "engine")
    ingest = make_config(IngestConfig, _ingest_values(ing), where=f"{path} [ingest]")
    if mixture:
        source = _inputs(doc["inputs"], path)
    else:
        assert isinstance(ing, IngestSection)
        source = registry.make(ing.source, _source_spec(ing), f"{path} [ingest]", path.parent)
    chunk = _build(HPACConfig, secs.get("chunk"), path, "chunk")
    ids = _build(IDSConfig, secs["ids"], path, "ids") if "ids" in secs else None
    vln = _build(VLNConfig, secs["vln"], path, "vln") if "vln" in secs else None
    return Pipeline(source, ingest, chunk, ids, vln, engine)
