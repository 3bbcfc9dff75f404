"""An evaluated episode drawn over its floor plan, and a run's learning curves."""

from __future__ import annotations

from navida_data.train.agent import OraclePolicy, evaluate_nav
from navida_data.train.env import iter_episodes
from navida_data.train.plot import draw_episode, draw_learning_curve, moving_average, replay


def test_draw_an_evaluated_episode(synth_val_dataset, tmp_path):
    _, runs = evaluate_nav(synth_val_dataset, OraclePolicy(), max_episodes=1)
    ep = next(iter_episodes(synth_val_dataset, "val_unseen"))
    executed = [a for p in runs[0].predictions for a in p["executed"]]
    env = replay(ep, executed)                       # the predictions alone give the path back
    assert env.metrics() == runs[0].metrics
    out = draw_episode(ep, executed, tmp_path / "ep.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_moving_average():
    assert moving_average([1.0, 3.0, 5.0, 7.0], 2).tolist() == [1.0, 2.0, 4.0, 6.0]
    assert moving_average([2.0, 4.0], 10).tolist() == [2.0, 3.0]
    assert moving_average([], 3).tolist() == []


def test_learning_curve_is_a_png(tmp_path):
    from PIL import Image

    losses = [3.0 / (1 + 0.05 * i) for i in range(200)]
    val = [(50, 0.9), (100, 0.7), (150, 0.65), (200, 0.66)]
    out = draw_learning_curve(losses, val, tmp_path / "run.pt.curve.png", best_step=150)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with Image.open(out) as im:
        im.verify()
    with Image.open(out) as im:
        w, h = im.size
        px = im.convert("L")
        assert w > 300 and h > 200 and px.getextrema()[0] < 100      # drawn, not blank
    assert not list(tmp_path.glob("*.tmp*"))
    # no validation losses (no held-out episodes): the training curve alone
    assert draw_learning_curve(losses, [], tmp_path / "b.png").read_bytes()[:4] == b"\x89PNG"
