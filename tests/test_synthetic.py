import json
import math

import pytest

from navida_data.core.actions import Action, Pose, Units, rollout
from navida_data.errors import ConfigError
from navida_data.sources.synthetic import SyntheticConfig, SyntheticSource


@pytest.fixture(scope="module")
def episodes():
    src = SyntheticSource(SyntheticConfig(episodes=6, seed=4, episodes_per_scene=3))
    return [src.load(i) for i in range(6)]


def test_episodes_follow_vlnce_kinematics(episodes):
    for ep in episodes:
        r = ep.row
        acts = r["actions"]
        assert acts[-1] == Action.STOP and Action.STOP not in acts[:-1]
        assert r["num_frames"] == len(acts) + 1 == len(ep.frames) == len(r["poses"])
        p0 = r["poses"][0]
        replay = rollout(Pose(p0["x"], p0["y"], p0["z"], p0["yaw"]), acts, Units(0.25, 15))
        for got, want in zip(r["poses"], replay):
            assert got["x"] == pytest.approx(want.x) and got["z"] == pytest.approx(want.z)
            assert math.cos(got["yaw"] - want.yaw) == pytest.approx(1.0)
        # the agent stops at the goal
        goal = json.loads(r["info"])["goal"]
        assert math.hypot(r["poses"][-1]["x"] - goal[0], r["poses"][-1]["z"] - goal[2]) < 0.25
        assert [f.step for f in ep.frames] == list(range(len(ep.frames)))


def test_instructions_name_the_path(episodes):
    texts = [ep.row["instructions"][0]["text"] for ep in episodes]
    assert all(t.endswith(".") and len(t.split()) >= 5 for t in texts)
    assert any(w in t for t in texts for w in ("left", "right", "around"))
    assert any("the " in t and ("room" in t or "hallway" in t) for t in texts)


def test_deterministic_per_seed():
    a = SyntheticSource(SyntheticConfig(episodes=2, seed=9)).load(1)
    b = SyntheticSource(SyntheticConfig(episodes=2, seed=9)).load(1)
    c = SyntheticSource(SyntheticConfig(episodes=2, seed=10)).load(1)
    assert a.row == b.row and [f.image for f in a.frames] == [f.image for f in b.frames]
    assert a.row["actions"] != c.row["actions"] or a.frames[0].image != c.frames[0].image


def test_config_validation():
    with pytest.raises(ConfigError):
        SyntheticConfig(episodes=0)


def test_frames_of_another_renderer_are_refused_not_mixed(tmp_path, monkeypatch):
    """The renderer's version is part of the ingest identity: a dataset of older frames is refused with
    a message (ingest and closed-loop evaluation alike), and rebuilt whole with --overwrite."""
    from navida_data.errors import DatasetError
    from navida_data.stages.ingest import IngestConfig, run_ingest
    from navida_data.storage.manifest import load_manifest
    from navida_data.train.env import iter_episodes
    from navida_data.world import render
    from navida_data.world.scene import check_render_version

    def ingest(**kw):
        return run_ingest(SyntheticSource(SyntheticConfig(episodes=1, val_every=0)), tmp_path / "d",
                          IngestConfig(max_episodes=1), engine=1, **kw)

    now = render.RENDER_VERSION
    monkeypatch.setattr(render, "RENDER_VERSION", now - 1)
    ingest()
    monkeypatch.setattr(render, "RENDER_VERSION", now)
    with pytest.raises(DatasetError, match=f"render_version {now - 1} -> {now}"):
        ingest()
    with pytest.raises(DatasetError, match=f"renderer version {now - 1}, this navida-data renders version {now}"):
        next(iter_episodes(tmp_path / "d", "train"))
    ingest(overwrite=True)
    assert load_manifest(tmp_path / "d")["stages"]["ingest"]["source"]["render_version"] == now
    assert next(iter_episodes(tmp_path / "d", "train")).episode_id == "synth-s0-000000"
    # a dataset from before the version was recorded is version 1
    with pytest.raises(DatasetError, match="renderer version 1"):
        check_render_version({"source": "synthetic", "seed": 0}, "old")
    check_render_version({"source": "navida"}, "real data")  # other sources render nothing
