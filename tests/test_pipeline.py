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
    with pytest.raises(ConfigError, match=r"\[chunk\]: unknown keys \['q'\]"):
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
    from navida_data.hpac import IdsPer

    p = tmp_path / "p.toml"
    p.write_text('[ingest]\nsource = "synthetic"\nepisodes = 3\n[chunk]\nids_per = "trajectory"\n')
    assert load_pipeline(p).chunk.ids_per is IdsPer.trajectory
    p.write_text('[ingest]\nsource = "synthetic"\nepisodes = 3\n[chunk]\n')
    assert load_pipeline(p).chunk.ids_per is IdsPer.record
    p.write_text('[ingest]\nsource = "synthetic"\nepisodes = 3\n[chunk]\nids_per = "scene"\n')
    with pytest.raises(ConfigError, match="ids_per must be one of"):
        load_pipeline(p)
