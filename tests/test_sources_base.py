"""The file-based sources' shared planning (sources/base.py)."""


def test_frame_dirs_listed_on_several_workers_give_the_same_plan(tmp_path, monkeypatch):
    from navida_data.engine import LocalEngine
    from navida_data.sources import base
    from navida_data.sources.navida import NavidaConfig, NavidaSource
    from tests.fixtures import navida_line, write_navida

    lines = [navida_line(i, f"v{i}", [1, 0]) for i in range(9)]
    ann, images = write_navida(tmp_path / "in", lines, {f"v{i}": 2 + i % 2 for i in range(8)})  # v8: no frames
    monkeypatch.setattr(base, "LISTING_CHUNK", 2)
    here, pooled = NavidaSource(NavidaConfig(ann, images)), NavidaSource(NavidaConfig(ann, images))
    pooled.list_frame_dirs(LocalEngine(2))
    assert pooled._listings() == here._listings() and len(here._listings()) == 9
    assert pooled.task_sizes() == here.task_sizes() and pooled.frame_fingerprints() == here.frame_fingerprints()
    assert here.task_sizes()[8].frames == 0 and here.task_sizes()[1].frames == 3
