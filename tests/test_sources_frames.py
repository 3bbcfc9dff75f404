"""Frame directories and files that would crash or hang an ingest become rejects naming the field:
NUL bytes and over-long names in video ids, symlink loops, FIFOs, JPEG bytes after the end marker."""

from __future__ import annotations

import json
import os

import pytest

from navida_data.sources.images import check_image, jpeg_end
from navida_data.sources.navida import NavidaConfig, NavidaSource
from navida_data.sources.streamvln import StreamVLNConfig, StreamVLNSource
from navida_data.stages.ingest import IngestConfig, run_ingest
from navida_data.storage import layout
from navida_data.storage.shards import shard_files
from tests.fixtures import image, navida_line, streamvln_entry, write_navida, write_streamvln

LOOSE = IngestConfig(max_reject_fraction=1.0)
A = [1, 1, 2, 0]


def _ingest_navida(tmp_path, bad, frames=None, mutate=None):
    ann, images = write_navida(tmp_path / "in", [navida_line(1, "v1", A), bad], frames or {"v1": 4, "v2": 4})
    if mutate is not None:
        mutate(images)
    res = run_ingest(NavidaSource(NavidaConfig(ann, images)), tmp_path / "out", LOOSE, engine=1)
    assert (res.input_episodes, res.ingested, res.rejected) == (2, 1, 1)
    r = json.loads((tmp_path / "out" / layout.REJECTS).read_text())
    assert r["file"] == str(ann) and r["line"] == 2
    return r


@pytest.mark.parametrize(("bad", "kind", "text"), [
    (navida_line(2, "v2", [1, [2], 0]), "unknown_action", "unknown action id [2] at index 1 of actions"),
    (navida_line(2, "v2\x00x", A), "unsafe_path", "video_id 'v2\\x00x' contains a NUL byte"),
    (navida_line(2, "v" * 300, A), "unsafe_path", "video_id 'vvvv"),
    (navida_line([2], "v2", A), "invalid_record", "episode_id must be a string or an integer, got a list"),
    (navida_line(2, {"v": 2}, A), "invalid_record", "video_id must be a string or an integer, got an object"),
    (navida_line(2, "v2", A, {"text": "go"}), "invalid_record", "instruction must be a string, got an object"),
    (navida_line(2, "v2", A, "go \ud800 on"), "invalid_record", "instruction is not valid Unicode"),
    (navida_line(2, "nowhere", A), "missing_frames", "(from video_id 'nowhere') does not exist"),
])
def test_malformed_navida_fields_are_rejects(tmp_path, bad, kind, text):
    r = _ingest_navida(tmp_path, bad)
    assert r["kind"] == kind and text in r["reason"], r
    if "v" * 300 in json.dumps(bad):
        assert "file name too long" in r["reason"] and len(r["reason"]) < 300


def test_a_symlink_loop_in_a_frame_directory_is_a_reject(tmp_path):
    def loop(images):
        (images / "v2" / "frame_2.jpg").unlink()
        os.symlink("frame_2.jpg", images / "v2" / "frame_2.jpg")  # points at itself
    r = _ingest_navida(tmp_path, navida_line(2, "v2", A), mutate=loop)
    assert r["kind"] == "missing_frames" and "frame_2.jpg" in r["reason"] and "symbolic links" in r["reason"], r


def test_a_symlinked_directory_loop_is_a_reject(tmp_path):
    def loop(images):
        os.symlink("loop_b", images / "loop_a")
        os.symlink("loop_a", images / "loop_b")
    r = _ingest_navida(tmp_path, navida_line(2, "loop_a", A), mutate=loop)
    assert r["kind"] in ("unsafe_path", "missing_frames") and "video_id 'loop_a'" in r["reason"], r


@pytest.mark.timeout(60)
def test_a_fifo_named_like_a_frame_is_refused_not_opened(tmp_path):
    def fifo(images):
        (images / "v2" / "frame_1.jpg").unlink()
        os.mkfifo(images / "v2" / "frame_1.jpg")
    r = _ingest_navida(tmp_path, navida_line(2, "v2", A), mutate=fifo)
    assert r["kind"] == "bad_image" and "frame_1.jpg is not a regular file (a FIFO)" in r["reason"], r


def test_malformed_streamvln_fields_are_rejects(tmp_path):
    entries = [streamvln_entry(0, "a", [1, 2]), {**streamvln_entry(1, "b", [1, 2]), "actions": [-1, 1, [2]]},
               {**streamvln_entry(2, "b", [1, 2]), "video": "b\x00"}, "not an object",
               {**streamvln_entry(4, "b", [1, 2]), "instructions": ["fine", 7]}]
    ann, root = write_streamvln(tmp_path / "in", entries, {"a": 3, "b": 3})
    res = run_ingest(StreamVLNSource(StreamVLNConfig(ann, root)), tmp_path / "out", LOOSE, engine=1)
    assert (res.input_episodes, res.ingested, res.rejected) == (5, 1, 4)
    got = {r["episode_id"]: r["reason"] for r in res.rejects}
    assert "unknown action id [2] at index 1 of actions" in got["1"]
    assert "video 'b\\x00' contains a NUL byte" in got["2"]
    assert "entry 3 is not a JSON object" in got["#3"]
    assert "instruction 1 must be a string, got an integer" in got["4"]


def _jpeg_with_trailer() -> bytes:
    return image(1) + b"\x00\x00 some bytes a camera appended after the end marker"


def test_jpeg_end_marker_is_found_by_walking_the_segments():
    data = image(1)
    assert jpeg_end(data) == len(data)
    assert jpeg_end(_jpeg_with_trailer()) == len(data)
    assert jpeg_end(data[:-2]) is None and jpeg_end(data[: len(data) // 2]) is None


def test_jpeg_with_bytes_after_its_end_marker_is_accepted_as_stored(tmp_path):
    """The decoders accept such files; so does ingest, and the bytes are stored unchanged."""
    data = _jpeg_with_trailer()
    assert check_image(data, "f.jpg", "e").format == "jpeg"
    ann, images = write_navida(tmp_path / "in", [navida_line(1, "v1", A)], {"v1": 4})
    (images / "v1" / "frame_2.jpg").write_bytes(data)
    res = run_ingest(NavidaSource(NavidaConfig(ann, images)), tmp_path / "out", LOOSE, engine=1)
    assert (res.ingested, res.rejected) == (1, 0)
    import pyarrow.parquet as pq

    frames = pq.read_table(shard_files(tmp_path / "out", "frames", 0)[0]).to_pylist()
    assert frames[2]["image"] == {"bytes": data, "path": None}


def test_frame_files_that_are_symlinks_are_read_inside_the_root_and_refused_outside(tmp_path):
    """Plain frame files are opened without following links; a linked one is resolved first."""
    outside = tmp_path / "elsewhere.jpg"
    outside.write_bytes(image(9))

    def links(images):
        (images / "v1" / "frame_1.jpg").unlink()
        os.symlink("frame_0.jpg", images / "v1" / "frame_1.jpg")  # inside the root: read
        (images / "v2" / "frame_2.jpg").unlink()
        os.symlink(outside, images / "v2" / "frame_2.jpg")  # outside: refused
    r = _ingest_navida(tmp_path, navida_line(2, "v2", A), mutate=links)
    assert r["kind"] == "unsafe_path" and "outside the input root" in r["reason"], r
    import pyarrow.parquet as pq

    frames = pq.read_table(shard_files(tmp_path / "out", "frames", 0)[0]).to_pylist()
    assert frames[1]["image"]["bytes"] == frames[0]["image"]["bytes"] == image(0)


@pytest.mark.parametrize("verify", ["reduced", "full", "none"])
def test_every_verify_mode_gives_the_same_shards_for_good_frames(tmp_path, verify):
    from navida_data.sources.frames import FrameCheck

    ann, images = write_navida(tmp_path / "in", [navida_line(1, "v1", A)], {"v1": 4})
    out = tmp_path / verify
    run_ingest(NavidaSource(NavidaConfig(ann, images, "r2r", FrameCheck(verify=verify))), out, LOOSE)
    assert json.loads((out / "manifest.json").read_text())["stages"]["ingest"]["source"]["verify_images"] == verify
    if verify != "reduced":
        ref = tmp_path / "reduced"
        run_ingest(NavidaSource(NavidaConfig(ann, images)), ref, LOOSE)
        assert shard_files(out, "frames", 0)[0].read_bytes() == shard_files(ref, "frames", 0)[0].read_bytes()
