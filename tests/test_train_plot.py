"""An evaluated episode drawn over its floor plan."""

from __future__ import annotations

from navida_data.train.agent import OraclePolicy, evaluate_nav
from navida_data.train.env import iter_episodes
from navida_data.train.plot import draw_episode, replay


def test_draw_an_evaluated_episode(synth_val_dataset, tmp_path):
    _, runs = evaluate_nav(synth_val_dataset, OraclePolicy(), max_episodes=1)
    ep = next(iter_episodes(synth_val_dataset, "val_unseen"))
    executed = [a for p in runs[0].predictions for a in p["executed"]]
    env = replay(ep, executed)                       # the predictions alone give the path back
    assert env.metrics() == runs[0].metrics
    out = draw_episode(ep, executed, tmp_path / "ep.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
