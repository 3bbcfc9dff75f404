import pyarrow.parquet as pq
import pytest

from navida_data.core.history import history_steps
from navida_data.core.prompts import IDS_PROMPT, SYSTEM_PROMPT
from navida_data.errors import ConfigError, DatasetError
from navida_data.sources.base import Episode, Source
from navida_data.stages.ids import IDSConfig, ids_samples, run_build_ids
from navida_data.stages.ingest import IngestConfig, run_ingest
from navida_data.stages.vln import VLNConfig, vln_samples
from navida_data.storage.shards import shard_files

ROW = {"episode_id": "e", "source": "t", "split": "train", "forward_m": 0.25, "turn_deg": 15.0,
       "instructions": [{"text": "go to the red cabinet", "language": "en", "instruction_id": "0"},
                        {"text": "walk ahead", "language": "en", "instruction_id": "1"}]}
_CHUNKS = [{"start_step": 0, "num_atomic": 5, "sub_actions": [{"action": 1, "count": 3}, {"action": 2, "count": 2}]},
          {"start_step": 5, "num_atomic": 1, "sub_actions": [{"action": 0, "count": 1}]}]
_OTHER = [{"start_step": 0, "num_atomic": 2, "sub_actions": [{"action": 1, "count": 2}]},
          {"start_step": 2, "num_atomic": 4, "sub_actions": [{"action": 1, "count": 1}, {"action": 2, "count": 2},
                                                             {"action": 0, "count": 1}]}]


def crow(chunks, k=0):
    """A chunks-table row of record (e, k)."""
    return {"episode_id": "e", "task": "x", "source_episode_id": "e", "instruction_index": k, "num_actions": 6,
            "chunks": chunks}


CHUNKS = [crow(_CHUNKS)]


def test_history_sampling_keeps_both_ends_with_pythons_round():
    assert history_steps(0) == [0]
    assert history_steps(1) == [0]
    assert history_steps(8) == list(range(8))
    assert history_steps(9) == [0, 1, 2, 3, 5, 6, 7, 8]  # round(i * 8 / 7): 4.571 -> 5, 3.43 -> 3
    assert history_steps(30) == [round(i * 29 / 7) for i in range(8)]
    assert history_steps(12) == [0, 2, 3, 5, 6, 8, 9, 11]
    assert history_steps(16, 4) == [0, 5, 10, 15]
    with pytest.raises(ConfigError):
        VLNConfig(history=1)


def test_ids_triplets_drop_only_stop_chunks():
    s = ids_samples(ROW, CHUNKS, IDSConfig())
    assert len(s) == 1
    assert s[0]["target_text"] == "forward 75 cm, turn left 30 degree"
    assert s[0]["target"] == [{"action": 1, "count": 3}, {"action": 2, "count": 2}]
    assert (s[0]["start_step"], s[0]["goal_step"]) == (0, 5)
    assert s[0]["frames"] == [{"episode_id": "e", "step": 0}, {"episode_id": "e", "step": 5}]
    assert s[0]["prompt"] == IDS_PROMPT and s[0]["system_prompt"] == SYSTEM_PROMPT
    # a chunk that ends in stop but is not only stop stays
    ending = [{"start_step": 0, "num_atomic": 2, "sub_actions": [{"action": 1, "count": 1}, {"action": 0, "count": 1}]}]
    assert ids_samples(ROW, [crow(ending)], IDSConfig())[0]["target_text"] == "forward 25 cm, stop"


def test_ids_triplets_per_record_name_their_record():
    s = ids_samples(ROW, [crow(_CHUNKS, 0), crow(_OTHER, 1)], IDSConfig())
    assert [x["sample_id"] for x in s] == ["e:ids:00:000", "e:ids:01:000", "e:ids:01:001"]
    assert [(x["source_episode_id"], x["instruction_index"]) for x in s] == [("e", 0), ("e", 1), ("e", 1)]
    assert [x["target_text"] for x in s] == ["forward 75 cm, turn left 30 degree", "forward 50 cm",
                                             "forward 25 cm, turn left 30 degree, stop"]


def test_vln_one_sample_per_chunk_of_each_instructions_own_chunking():
    s = vln_samples(ROW, [crow(_CHUNKS, 0), crow(_OTHER, 1)], VLNConfig())
    assert len(s) == 4
    assert s[0]["prompt"].startswith("Imagine you are a robot") and "'go to the red cabinet'" in s[0]["prompt"]
    assert s[1]["target_text"] == "stop" and s[1]["history_steps"] == [0, 1, 2, 3, 4]
    assert [f["step"] for f in s[1]["frames"]] == [0, 1, 2, 3, 4, 5]
    assert s[0]["history_steps"] == [0] and [f["step"] for f in s[0]["frames"]] == [0, 0]
    assert [x["target_text"] for x in s[2:]] == ["forward 50 cm", "forward 25 cm, turn left 30 degree, stop"]
    assert "'walk ahead'" in s[2]["prompt"] and s[3]["history_steps"] == [0, 1]
    assert [(x["sample_id"], x["instruction_index"]) for x in s] == [
        ("e:vln:00:000", 0), ("e:vln:00:001", 0), ("e:vln:01:000", 1), ("e:vln:01:001", 1)]
    with pytest.raises(DatasetError, match="no vln chunks for record e/1"):
        vln_samples(ROW, [crow(_CHUNKS, 0)], VLNConfig())


def test_instruction_text_goes_into_the_prompt_verbatim():
    row = {**ROW, "instructions": [{"text": "  Walk past the desk. ", "language": "en", "instruction_id": "0"}]}
    s = vln_samples(row, [crow(_CHUNKS)], VLNConfig())
    assert s[0]["instruction"] == "  Walk past the desk. "
    assert "task is: '  Walk past the desk. '. Analyze" in s[0]["prompt"]


def test_samples_match_chunks_in_built_dataset(synth_dataset):
    ids = pq.read_table(shard_files(synth_dataset, "ids", 0)[0]).to_pylist()
    chunks = {(r["episode_id"], r["task"], r["source_episode_id"], r["instruction_index"]): r["chunks"]
              for r in pq.read_table(shard_files(synth_dataset, "chunks", 0)[0]).to_pylist()}
    for s in ids:
        c = chunks[(s["episode_id"], "ids", s["source_episode_id"], s["instruction_index"])][s["chunk_index"]]
        assert s["target"] == c["sub_actions"] and s["goal_step"] == c["start_step"] + c["num_atomic"]


class _NoFrames:
    name = "noframes"

    def config(self):
        return {"source": self.name}

    def fingerprints(self):
        return {}

    def count(self):
        return 2

    def iter_tasks(self):
        return iter(range(2))

    def load(self, i):
        return Episode({**ROW, "episode_id": f"e{i}", "scene_id": "s", "trajectory_id": None,
                        "source_episode_ids": [f"e{i}"], "actions": [1, 1, 0],
                        "poses": None, "timestamps_ns": None, "num_frames": 0, "info": None})


def test_build_ids_without_frames_says_so(tmp_path):
    from navida_data.core.hpac import HPACConfig
    from navida_data.stages.chunk import run_chunk

    src: Source = _NoFrames()
    run_ingest(src, tmp_path / "d", IngestConfig(), engine=1)
    run_chunk(tmp_path / "d", HPACConfig(), engine=1)
    with pytest.raises(DatasetError, match="has no frames, and ids samples need images"):
        run_build_ids(tmp_path / "d", IDSConfig(), engine=1)


def test_runs_of_a_task_in_the_chunks_rows():
    from navida_data.stages.samples import _runs

    assert _runs(["vln", "ids", "ids", "vln", "vln", "ids"], "ids") == [(1, 3), (5, 6)]
    assert _runs(["vln", "ids", "ids", "vln", "vln", "ids"], "vln") == [(0, 1), (3, 5)]
    assert _runs([], "vln") == [] and _runs(["ids"], "vln") == []


def test_chunk_rows_from_the_buffers_equal_the_rows_as_pylist(synth_dataset):
    """samples.chunk_rows (the shard's chunk rows read from the column buffers) gives each task row as
    to_pylist does, its chunks' sub-actions as (action, count) pairs; a sliced table too."""
    from navida_data.stages.samples import chunk_rows, chunk_subs
    from navida_data.storage.shards import read_shard

    table = read_shard(synth_dataset, "chunks", 0)
    for t in (table, table.slice(1, table.num_rows - 2)):
        for task in ("vln", "ids"):
            want = [r for r in t.to_pylist() if r["task"] == task]
            got = chunk_rows(t, task)
            assert want and len(got) == len(want)
            for g, w in zip(got, want):
                assert {k: v for k, v in g.items() if k != "chunks"} == {k: v for k, v in w.items() if k != "chunks"}
                assert [(c["start_step"], c["num_atomic"], chunk_subs(c)) for c in g["chunks"]] == [
                    (c["start_step"], c["num_atomic"], tuple((s["action"], s["count"]) for s in c["sub_actions"]))
                    for c in w["chunks"]]
    assert chunk_rows(table, "nothing") == []
