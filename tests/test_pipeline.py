import pytest

from navida_data.errors import ConfigError
from navida_data.pipeline import load_pipeline
from navida_data.sources.synthetic import SyntheticSource


def test_default_pipeline_loads():
    from pathlib import Path

    pl = load_pipeline(Path(__file__).resolve().parents[1] / "pipelines" / "synthetic.toml")
    assert isinstance(pl.source, SyntheticSource) and pl.source.cfg.episodes >= 200
    assert pl.chunk.p == 0.7 and pl.chunk.n == 3 and pl.vln is not None and pl.vln.history == 8
    assert pl.ingest.max_episodes == 60


def test_unknown_keys_and_sources_are_named(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text('[ingest]\nsource = "synthetic"\nepisodes = 3\n[chunk]\np = 0.7\nq = 1\n')
    with pytest.raises(ConfigError,
                       match=r"p.toml \[chunk\] q: unknown key \(allowed: generator, ids_per, max_units, n, p, seed"):
        load_pipeline(p)
    p.write_text('[ingest]\nsource = "lidar"\n[chunk]\n')
    with pytest.raises(ConfigError, match="unknown source 'lidar'"):
        load_pipeline(p)
    p.write_text("[ingest\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_pipeline(p)
    with pytest.raises(ConfigError, match="no such pipeline"):
        load_pipeline(tmp_path / "missing.toml")


def test_vlnce_pipeline_resolves_paths_relative_to_the_file(tmp_path):
    from pathlib import Path

    from navida_data.sources.vlnce import VLNCESource
    from tests.conftest import R2R_VAL_SEEN

    if not R2R_VAL_SEEN.exists():
        pytest.skip("shared R2R-CE data not present")
    p = tmp_path / "sub" / "p.toml"
    p.parent.mkdir()
    (tmp_path / "data").symlink_to(R2R_VAL_SEEN)
    p.write_text('[ingest]\nsource = "vlnce"\nepisodes = "../data/val_seen.json.gz"\n'
                 'gt = "../data/val_seen_gt.json.gz"\nlanguages = ["en-US"]\n[chunk]\n')
    pl = load_pipeline(p)
    assert isinstance(pl.source, VLNCESource) and pl.source.cfg.languages == ("en-US",)
    assert pl.source.cfg.episodes.resolve() == (R2R_VAL_SEEN / "val_seen.json.gz").resolve()
    assert pl.ids is None and pl.vln is None
    assert Path(__file__).resolve().parents[1].joinpath("pipelines", "r2r_val_seen.toml").exists()


def test_ids_per_is_a_pipeline_key(tmp_path):
    from navida_data.core.hpac import IdsPer

    p = tmp_path / "p.toml"
    p.write_text('[ingest]\nsource = "synthetic"\nepisodes = 3\n[chunk]\nids_per = "trajectory"\n')
    assert load_pipeline(p).chunk.ids_per is IdsPer.trajectory
    p.write_text('[ingest]\nsource = "synthetic"\nepisodes = 3\n[chunk]\n')
    assert load_pipeline(p).chunk.ids_per is IdsPer.record
    p.write_text('[ingest]\nsource = "synthetic"\nepisodes = 3\n[chunk]\nids_per = "scene"\n')
    with pytest.raises(ConfigError, match=r"\[chunk\] ids_per: expected one of 'record' or 'trajectory', got 'scene'"):
        load_pipeline(p)


BASE = '[ingest]\nsource = "synthetic"\nepisodes = 3\n'


@pytest.mark.parametrize(("body", "expected"), [
    (BASE + "[chunk]\n[vnl]\nhistory = 8\n", r"p.toml: unknown section \[vnl\]; allowed sections: \[ingest\]"),
    (BASE + '[chunk]\n[ids]\nembed_images = "no"\n', r"p.toml \[ids\] embed_images: expected true or false, got 'no'"),
    (BASE + '[chunk]\n[engine]\nworkers = "two"\n', r"p.toml \[engine\] workers: expected an integer, got 'two'"),
    (BASE + '[chunk]\n[vln]\nstyle = "fancy"\n', r"p.toml \[vln\] style: expected one of 'navida', 'navila' or "
                                               r"'streamvln', got 'fancy'"),
    (BASE + '[ingest.shards]\nmax_episodes = 0\n[chunk]\n',
     r"\[ingest.shards\] max_episodes: expected an integer >= 1, got 0"),
    (BASE + '[ingest.shards]\nmax_bytes = -1\n[chunk]\n',
     r"\[ingest.shards\] max_bytes: expected an integer >= 1, got -1"),
    (BASE + 'max_reject_fraction = "high"\n[chunk]\n',
     r"\[ingest\] max_reject_fraction: expected a number, got 'high'"),
    (BASE + 'shards = 5\n[chunk]\n', r"\[ingest\] shards: expected a table, got 5"),
    ('[ingest]\nepisodes = 3\n[chunk]\n', r"\[ingest\] source: missing; expected one of 'synthetic', 'navida'"),
    (BASE + '[chunk]\n[vln]\nhistory = 8.5\n', r"\[vln\] history: expected an integer, got 8.5"),
    (BASE + '[chunk]\n[vln]\nhistory = 1\n', r"\[vln\] history: expected an integer >= 2, got 1"),
    (BASE + '[chunk]\np = nan\n', r"\[chunk\] p: expected a finite number, got nan"),
    (BASE + '[chunk]\np = 1.5\n', r"\[chunk\] p: expected a number <= 1.0, got 1.5"),
    (BASE + 'episodes_per_scen = 3\n[chunk]\n', r"\[ingest\] episodes_per_scen: unknown key \(allowed: episodes, "),
    ('[ingest]\nsource = "navida"\nannotations = "a.jsonl"\nimages = "."\n[chunk]\n',
     r"\[ingest\] annotations: no such file 'a.jsonl' \(resolved relative to the pipeline file"),
    ('[ingest]\nsource = "vlnce"\nepisodes = "p.toml"\ngt = "p.toml"\nlanguages = ["en", 3]\n[chunk]\n',
     r"\[ingest\] languages\[1\]: expected a string, got 3"),
    ('[ingest]\nsource = "vlnce"\nepisodes = "p.toml"\ngt = "p.toml"\nturn_deg = 0\n[chunk]\n',
     r"\[ingest\] turn_deg: expected a number > 0.0, got 0"),
])
def test_the_whole_file_is_validated_with_the_key_and_the_expectation_named(tmp_path, body, expected):
    p = tmp_path / "p.toml"
    p.write_text(body)
    with pytest.raises(ConfigError, match=expected) as e:
        load_pipeline(p)
    assert "\n" not in str(e.value) and str(p) in str(e.value) and "--" not in str(e.value)


def test_valid_values_reach_the_configs_and_unset_keys_keep_the_defaults(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text(BASE + 'strict = true\nmax_reject_fraction = 0.5\n[ingest.shards]\nmax_episodes = 2\nmax_bytes = 9\n'
                 '[chunk]\np = 1\n[ids]\nstyle = "navila"\n[vln]\nembed_images = true\n[engine]\nworkers = 2\n')
    pl = load_pipeline(p)
    assert (pl.ingest.strict, pl.ingest.max_reject_fraction, pl.ingest.max_episodes) == (True, 0.5, 2)
    assert pl.ingest.writer.max_bytes == 9 and pl.ingest.writer.max_rows == 1_000_000
    assert pl.chunk.p == 1.0 and pl.chunk.n == 3 and pl.workers == 2 and pl.engine.workers == 2
    assert not hasattr(pl.ingest, "workers")  # where jobs run is the engine's, in one place
    assert pl.ids is not None and pl.ids.style == "navila" and pl.vln is not None and pl.vln.embed_images


def test_every_config_field_has_a_pipeline_key():
    """Adding a field to a stage's config dataclass needs its key in the section's model (pipeline.py);
    a source's model is derived from its config's options (every field one, a group's fields too)."""
    from dataclasses import fields

    from navida_data import pipeline as pl
    from navida_data.sources import registry
    from navida_data.sources.options import specs
    from navida_data.storage.shards import WriterConfig

    pairs = [(pl.HPACConfig, pl.ChunkSection), (pl.IDSConfig, pl.IDSSection), (pl.VLNConfig, pl.VLNSection),
             (WriterConfig, pl.ShardsSection), (pl.EngineConfig, pl.EngineSection)]
    for cls, model in pairs:
        missing = {f.name for f in fields(cls)} - set(model.keys)
        assert not missing, f"{cls.__name__} fields {missing} have no key in pipeline.{model.__name__}"
    for kind in registry.SOURCES:
        cls = registry.config_class(kind)
        keys = {s.key for s in specs(cls)}
        assert {f.name for f in fields(cls)} <= {s.group or s.name for s in specs(cls)}, kind  # every field an option
        assert keys <= set(pl.source_section(kind).keys), kind
    for cls in (pl.IngestConfig, WriterConfig):  # ingest's own options, the shard sizes among them
        assert {f.name for f in fields(cls)} <= {s.group or s.name for s in specs(cls)}, cls
    own = specs(pl.IngestConfig)
    assert {s.key for s in own if not s.opt.table} | {"shards"} == set(pl.INGEST_FIELDS)
    assert {s.key for s in own if s.opt.table == "shards"} == set(pl.ShardsSection.keys)
    for kind in registry.SOURCES:
        assert set(pl.INGEST_FIELDS) <= set(pl.source_section(kind).keys), kind
    assert set(pl.INGEST_FIELDS) == set(pl.MixtureIngest.keys)


def test_build_validates_before_any_work(tmp_path):
    from typer.testing import CliRunner

    from navida_data.cli.main import app

    p = tmp_path / "p.toml"
    p.write_text(BASE + "[chunk]\n[ids]\n[vln]\nhistory = 8.5\n")
    res = CliRunner().invoke(app, ["build", str(p), "--out", str(tmp_path / "out")])
    assert res.exit_code == 1 and "[vln] history: expected an integer" in str(res.exception)
    assert not (tmp_path / "out").exists()


def test_engine_table_chooses_the_engine_of_every_stage(tmp_path):
    from navida_data.errors import ConfigError
    from navida_data.pipeline import load_pipeline

    p = tmp_path / "p.toml"
    p.write_text('[ingest]\nsource = "synthetic"\nepisodes = 2\n[chunk]\n[engine]\nkind = "ray"\nworkers = 3\n'
                 'address = "127.0.0.1:6379"\n')
    pl = load_pipeline(p)
    assert (pl.engine.kind, pl.engine.workers, pl.engine.address) == ("ray", 3, "127.0.0.1:6379")
    p.write_text('[ingest]\nsource = "synthetic"\n[chunk]\n[engine]\nkind = "spark"\n')
    with pytest.raises(ConfigError, match=r"\[engine\] kind: expected one of 'local' or 'ray'|\[engine\] kind"):
        load_pipeline(p)


def test_registry_makes_every_known_source(tmp_path):
    from navida_data.sources import registry

    src = registry.make("synthetic", {"episodes": 2, "seed": 1}, "here")
    assert isinstance(src, SyntheticSource) and src.cfg.episodes == 2
    with pytest.raises(ConfigError, match="here: unknown source 'lidar'"):
        registry.make("lidar", {}, "here")


@pytest.mark.parametrize(("value", "mode"), [('"full"', "full"), ('"none"', "none"), ("true", "reduced"),
                                             ("false", "none"), (None, "reduced")])
def test_verify_images_key_chooses_the_decode(tmp_path, value, mode):
    from tests.fixtures import navida_line, write_navida

    ann, images = write_navida(tmp_path / "in", [navida_line(1, "v1", [1, 0])], {"v1": 2})
    p = tmp_path / "p.toml"
    key = f"verify_images = {value}\n" if value is not None else ""
    p.write_text(f'[ingest]\nsource = "navida"\nannotations = "{ann}"\nimages = "{images}"\n{key}[chunk]\n')
    assert load_pipeline(p).source.cfg.check.verify == mode  # type: ignore[attr-defined]


def test_an_unknown_verify_mode_is_named(tmp_path):
    from tests.fixtures import navida_line, write_navida

    ann, images = write_navida(tmp_path / "in", [navida_line(1, "v1", [1, 0])], {"v1": 2})
    p = tmp_path / "p.toml"
    p.write_text(f'[ingest]\nsource = "navida"\nannotations = "{ann}"\nimages = "{images}"\n'
                 'verify_images = "fast"\n[chunk]\n')
    with pytest.raises(ConfigError, match="verify_images"):
        load_pipeline(p)
