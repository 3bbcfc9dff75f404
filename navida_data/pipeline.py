"""``build PIPELINE.toml``: every stage from one declarative config.

Sections: ``[ingest]`` (``source`` plus the source's options, ``[ingest.shards]`` sizes,
``max_reject_fraction``, ``strict``), ``[chunk]`` (HPAC), ``[ids]`` and ``[vln]`` (samples;
leave a section out to skip that stage) and ``[engine]`` (``kind`` = ``local`` or ``ray``,
``workers``, ``address`` of a Ray cluster; every stage runs on it). Relative input paths are
relative to the pipeline file.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from navida_data.engine import EngineConfig
from navida_data.errors import ConfigError
from navida_data.grammar import Style
from navida_data.hpac import HPACConfig
from navida_data.ingest import IngestConfig
from navida_data.samples.ids import IDSConfig
from navida_data.samples.vln import VLNConfig
from navida_data.shards import WriterConfig
from navida_data.sources.base import Source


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


def _take(cls: type, section: dict[str, Any], where: str) -> Any:
    names = {f.name for f in fields(cls)}
    unknown = set(section) - names
    if unknown:
        raise ConfigError(f"{where}: unknown keys {sorted(unknown)}; allowed: {sorted(names)}")
    try:
        return cls(**section)
    except TypeError as e:
        raise ConfigError(f"{where}: {e}") from e


def make_source(spec: dict[str, Any], where: str, base: Path = Path(".")) -> Source:
    spec = dict(spec)
    kind = spec.pop("source", None)
    if kind == "synthetic":
        from navida_data.sources.synthetic import SyntheticConfig, SyntheticSource

        return SyntheticSource(_take(SyntheticConfig, spec, where))
    from navida_data.sources import registry

    return registry.make(kind, spec, where, base)


def load_pipeline(path: Path) -> Pipeline:
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such pipeline file") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: invalid TOML: {e}") from e
    if "ingest" not in doc or "chunk" not in doc:
        raise ConfigError(f"{path}: a pipeline needs [ingest] and [chunk] sections")
    ing = dict(doc["ingest"])
    shards = ing.pop("shards", {})
    icfg: dict[str, Any] = {k: ing.pop(k) for k in ("strict", "max_reject_fraction") if k in ing}
    max_episodes = shards.pop("max_episodes", None)
    writer = _take(WriterConfig, shards, f"{path} [ingest.shards]")
    engine = _take(EngineConfig, doc.get("engine", {}), f"{path} [engine]")
    ingest = IngestConfig(workers=engine.workers, writer=writer, **icfg,
                          **({"max_episodes": max_episodes} if max_episodes else {}))
    source = make_source(ing, f"{path} [ingest]", path.parent)
    chunk = _take(HPACConfig, doc["chunk"], f"{path} [chunk]")

    def samples(name: str, cls: type) -> Any:
        if name not in doc:
            return None
        sec = dict(doc[name])
        if "style" in sec:
            sec["style"] = Style(sec["style"])
        return _take(cls, sec, f"{path} [{name}]")

    return Pipeline(source, ingest, chunk, samples("ids", IDSConfig), samples("vln", VLNConfig), engine)
