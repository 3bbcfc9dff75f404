import json

import pyarrow.parquet as pq
import pytest

from navida_data.core.hpac import HPACConfig
from navida_data.errors import DatasetError, InputError, TooManyRejects
from navida_data.reports.stats import collect
from navida_data.reports.validate import validate
from navida_data.sources.streamvln import StreamVLNConfig, StreamVLNSource
from navida_data.stages.chunk import run_chunk
from navida_data.stages.ids import IDSConfig, run_build_ids
from navida_data.stages.ingest import IngestConfig, run_ingest
from navida_data.stages.vln import VLNConfig, run_build_vln
from navida_data.storage import layout
from navida_data.storage.shards import shard_files
from tests.fixtures import image, streamvln_entry, write_streamvln

A = [1, 1, 2, 2, 2, 1, 1, 1, 1, 1, 3]  # recorded actions after the placeholder: 11, STOP never recorded
LOOSE = IngestConfig(max_reject_fraction=1.0)


@pytest.mark.parametrize("first", [0, 1])
def test_layout_converts_actions_and_flows_through(tmp_path, first):
    # frame k's action is actions[k + 1]; len(actions) == len(frames) == 12
    entries = [streamvln_entry(0, "images/ep_a", A), streamvln_entry(1, "images/ep_b", A[:4], ["one"])]
    ann, root = write_streamvln(tmp_path / "in", entries, {"images/ep_a": 12, "images/ep_b": 5}, first=first)
    out = tmp_path / "out"
    res = run_ingest(StreamVLNSource(StreamVLNConfig(ann, root)), out, LOOSE, engine=1)
    assert (res.input_episodes, res.ingested, res.rejected) == (2, 2, 0)
    traj = pq.read_table(shard_files(out, "trajectories", 0)[0]).to_pylist()
    assert traj[0]["actions"] == A + [0] and traj[0]["num_frames"] == 13
    assert [i["text"] for i in traj[0]["instructions"]] == ["go to the kitchen", "enter the kitchen"]
    frames = pq.read_table(shard_files(out, "frames", 0)[0]).to_pylist()
    a = [f["image"]["bytes"] for f in frames if f["episode_id"] == traj[0]["episode_id"]]
    assert a[:12] == [image(k) for k in range(12)] and a[12] == a[11]
    run_chunk(out, HPACConfig(), engine=1)
    run_build_ids(out, IDSConfig(), engine=1)
    vln = run_build_vln(out, VLNConfig(), engine=1)
    chunks = pq.read_table(shard_files(out, "chunks", 0)[0]).to_pylist()
    n = [len(c["chunks"]) for c in chunks if c["task"] == "vln"]
    assert len(n) == 3  # records: two instructions of entry 0, one of entry 1
    assert [(c["source_episode_id"], c["instruction_index"]) for c in chunks if c["task"] == "vln"] == [
        ("0", 0), ("0", 1), ("1", 0)]
    assert vln["counts"]["samples"] == sum(n)  # one sample per chunk of each instruction's chunking
    assert validate(out).ok and collect(out)["episodes"] == {"streamvln/train": 2}


BAD = {
    "no placeholder": ({"actions": [1] + A}, "invalid_record", "expected the -1 placeholder"),
    "STOP recorded": ({"actions": [-1] + A[:-1] + [0]}, "unknown_action", "never records STOP"),
    "unknown action": ({"actions": [-1, 1, 5] + A[2:]}, "unknown_action", "unknown action id 5"),
    "count mismatch": ({"actions": [-1] + A + [1]}, "frame_count", "len(actions) == len(frames)"),
    "empty instruction": ({"instructions": ["fine", ""]}, "empty_instruction", "empty instruction 1"),
    "no instructions": ({"instructions": []}, "empty_instruction", "no instructions"),
    "missing rgb": ({"video": "images/nowhere"}, "frames_not_released", "not in this release"),
    "outside root": ({"video": "../../.."}, "unsafe_path", "outside the input root"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_entries(tmp_path, case):
    change, kind, text = BAD[case]
    bad = {**streamvln_entry(7, "images/ep_a", A), **change}
    ann, root = write_streamvln(tmp_path / "in", [streamvln_entry(0, "images/ep_b", A), bad],
                                {"images/ep_a": 12, "images/ep_b": 12})
    res = run_ingest(StreamVLNSource(StreamVLNConfig(ann, root)), tmp_path / "out", LOOSE, engine=1)
    assert (res.input_episodes, res.ingested, res.rejected) == (2, 1, 1)
    r = json.loads((tmp_path / "out" / layout.REJECTS).read_text())
    assert r["kind"] == kind and text in r["reason"] and r["episode_id"] == "7", r


def test_duplicate_ids(tmp_path):
    ann, root = write_streamvln(tmp_path / "in", [streamvln_entry(0, "images/ep_a", A),
                                                  streamvln_entry(0, "images/ep_b", A)],
                                {"images/ep_a": 12, "images/ep_b": 12})
    res = run_ingest(StreamVLNSource(StreamVLNConfig(ann, root)), tmp_path / "out", LOOSE, engine=1)
    assert res.rejected == 1 and res.rejects[0]["kind"] == "duplicate"


@pytest.mark.parametrize("content,reason", [(b'[{"id": 0,', "invalid JSON at line 1"),
                                            (b'["caf\xe9"]', "invalid UTF-8 at byte 5"),
                                            (b'{"id": 0}', "expected a JSON list")])
def test_broken_annotation_file_is_one_clear_error(tmp_path, content, reason):
    ann = tmp_path / "annotations.json"
    ann.write_bytes(content)
    with pytest.raises(InputError, match=reason) as e:
        run_ingest(StreamVLNSource(StreamVLNConfig(ann, tmp_path)), tmp_path / "out", LOOSE, engine=1)
    assert str(ann) in str(e.value)


def test_missing_image_folders_are_counted(tmp_path):
    # like StreamVLN's R2R release: annotations for episodes whose frames were never shipped
    entries = [streamvln_entry(i, f"images/ep_{i}", A) for i in range(5)]
    ann, root = write_streamvln(tmp_path / "in", entries, {"images/ep_0": 12, "images/ep_3": 12})
    res = run_ingest(StreamVLNSource(StreamVLNConfig(ann, root)), tmp_path / "out", LOOSE, engine=1)
    counts = json.loads((tmp_path / "out" / "manifest.json").read_text())["stages"]["ingest"]["counts"]
    assert (counts["input_episodes"], counts["annotated_with_frames"], counts["rejected"]) == (5, 2, 3)
    assert counts["rejects_by_kind"] == {"frames_not_released": 3} and res.ingested == 2


def test_release_quirks_absent_folders_string_instructions_and_min_actions(tmp_path):
    # StreamVLN's R2R release ships frames for about half its annotated entries: an entry whose whole
    # folder is absent is listed in rejects.jsonl but not held against --max-reject-fraction
    entries = [streamvln_entry(0, "images/ep_a", A), streamvln_entry(1, "images/never_shipped", A),
               {**streamvln_entry(2, "images/ep_b", A[:2]), "instructions": "walk to the door"}]
    ann, root = write_streamvln(tmp_path / "in", entries, {"images/ep_a": 12, "images/ep_b": 3})
    res = run_ingest(StreamVLNSource(StreamVLNConfig(ann, root)), tmp_path / "out", IngestConfig(), engine=1)
    assert (res.input_episodes, res.ingested, res.rejected) == (3, 2, 1)
    assert res.reason_counts == {"frames_not_released": 1}
    m = json.loads((tmp_path / "out" / "manifest.json").read_text())["stages"]["ingest"]
    assert m["complete"] and m["counts"]["annotated_with_frames"] == 2
    traj = pq.read_table(shard_files(tmp_path / "out", "trajectories", 0)[0]).to_pylist()
    assert [i["text"] for i in traj[1]["instructions"]] == ["walk to the door"]  # a string, wrapped
    # --min-actions 4 skips entries with fewer actions entries, as StreamVLN's loader; a selection
    res = run_ingest(StreamVLNSource(StreamVLNConfig(ann, root, min_actions=4)), tmp_path / "o2",
                     IngestConfig(), overwrite=True, engine=1)
    assert (res.ingested, res.rejected) == (1, 2)
    assert res.reason_counts == {"filtered_min_actions": 1, "frames_not_released": 1}
    # a partial or broken frame set still counts against the fraction
    (root / "images" / "ep_a" / "rgb" / "005.jpg").unlink()
    with pytest.raises(TooManyRejects):
        run_ingest(StreamVLNSource(StreamVLNConfig(ann, root)), tmp_path / "o3", IngestConfig(), engine=1)
    # and the next stage says the ingest is incomplete, and why
    with pytest.raises(DatasetError, match=r"stage 'ingest' is incomplete \(1 of 3 input episodes were rejected, "
                       r"more than --max-reject-fraction 0.01 allows"):
        run_chunk(tmp_path / "o3", HPACConfig(), engine=1)


def test_annotated_with_frames_counts_kept_episodes_whose_frames_exist(tmp_path):
    """7 entries: one not a JSON object, two under --min-actions (one with a folder), two whose
    folders were never shipped, two kept with frames: 2 of the 4 the filters kept have frames."""
    from navida_data.cli.ingest import frames_line

    entries: list = [streamvln_entry(0, "images/a", A), "garbage", streamvln_entry(2, "images/b", A[:2]),
                     streamvln_entry(3, "images/gone", A[:2]), streamvln_entry(4, "images/c", A),
                     streamvln_entry(5, "images/x", A), streamvln_entry(6, "images/y", A)]
    ann, root = write_streamvln(tmp_path / "in", entries, {"images/a": 12, "images/b": 3, "images/c": 12})
    run_ingest(StreamVLNSource(StreamVLNConfig(ann, root, min_actions=4)), tmp_path / "out", LOOSE, engine=1)
    counts = json.loads((tmp_path / "out" / "manifest.json").read_text())["stages"]["ingest"]["counts"]
    assert counts["rejects_by_kind"] == {"filtered_min_actions": 2, "frames_not_released": 2, "invalid_record": 1}
    assert counts["annotated_with_frames"] == 2 and counts["ingested"] == 2
    assert frames_line(counts) == ("2 of the 5 annotated episodes the filters kept were ingested with frames; "
                                   "2 have no frames in this input")
    rejects = [json.loads(x) for x in (tmp_path / "out" / "rejects.jsonl").read_text().splitlines()]
    assert [r["input_index"] for r in rejects] == [1, 2, 3, 5, 6]  # positions in annotations.json
