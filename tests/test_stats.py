from collections import Counter

import pyarrow.parquet as pq

from navida_data.reports.stats import collect, merge, plot, shard_stats, summarise
from navida_data.storage.manifest import load_manifest
from navida_data.storage.shards import shard_files


def _shard(root, k):
    traj = pq.read_table(shard_files(root, "trajectories", k)[0],
                         columns=["source", "split", "actions", "num_frames"]).to_pylist()
    chunks = pq.read_table(shard_files(root, "chunks", k)[0]).to_pylist()
    return traj, chunks


def test_merge_of_shards_equals_stats_of_the_whole(synth_dataset):
    (t0, c0), (t1, c1) = _shard(synth_dataset, 0), _shard(synth_dataset, 1)
    m = load_manifest(synth_dataset)
    assert summarise(merge(shard_stats(t0, c0), shard_stats(t1, c1)), m) == summarise(shard_stats(t0 + t1, c0 + c1), m)


def test_collect_counts(synth_dataset):
    s = collect(synth_dataset)
    m = load_manifest(synth_dataset)
    assert sum(s["episodes"].values()) == 6 and sum(s["input_episodes"].values()) == 6
    # the IDS figures say what they count: stop-only chunks are left out, and how many
    assert "stop-only chunks are left out" in s["ids"]["counted"]
    assert s["ids"]["stop_only_chunks_left_out"] == m["stages"]["ids"]["counts"]["dropped_stop_chunks"] > 0
    assert s["ids"]["chunks"] + s["ids"]["stop_only_chunks_left_out"] == m["stages"]["chunk"]["counts"]["ids_chunks"]
    assert s["ids"]["chunks"] == m["stages"]["ids"]["counts"]["samples"]
    assert s["vln"]["chunks"] == m["stages"]["chunk"]["counts"]["vln_chunks"]
    assert sum(s["ids"]["progress_bins"]["count"]) == s["ids"]["chunks"]
    assert sum(s["action_mix"].values()) == sum(sum(1 for _ in r["actions"])
                                                for k in (0, 1) for r in _shard(synth_dataset, k)[0])
    assert 0 <= s["ids"]["fraction_3_to_5"] <= 1


def test_progress_bins_place_chunks_by_their_middle():
    traj = [{"source": "s", "split": "train", "actions": [1] * 10, "num_frames": 11}]
    chunks = [{"episode_id": "e", "task": "vln", "num_actions": 10, "chunks": [
        {"start_step": 0, "num_atomic": 2, "sub_actions": [{"action": 1, "count": 2}]},
        {"start_step": 2, "num_atomic": 8,
         "sub_actions": [{"action": 1, "count": 3}] * 2 + [{"action": 1, "count": 2}]}]}]
    s = shard_stats(traj, chunks)
    assert s["progress"]["vln"][0][1] == 1 and s["progress"]["vln"][0][6] == 1
    assert s["atomic"]["vln"] == Counter({2: 1, 8: 1})


def test_plot_writes_png(synth_dataset, tmp_path):
    out = tmp_path / "s.png"
    plot(collect(synth_dataset), out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000


def test_sub_actions_chart_has_integer_ticks(synth_dataset):
    import matplotlib.pyplot as plt

    from navida_data.reports.stats import figure

    fig = figure(collect(synth_dataset))
    try:
        sub = next(a for a in fig.axes if a.get_title() == "Sub-actions per chunk")
        xt, yt = sub.get_xticks(), sub.get_yticks()
        assert len(xt) and all(float(t).is_integer() for t in xt) and all(float(t).is_integer() for t in yt)
        assert set(int(t) for t in xt) <= {1, 2, 3}
    finally:
        plt.close(fig)
