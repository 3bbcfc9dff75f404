import json
import struct
import zlib

import pyarrow.parquet as pq
import pytest

from navida_data.core.hpac import HPACConfig
from navida_data.errors import InputError, TooManyRejects
from navida_data.reports.stats import collect
from navida_data.reports.validate import validate
from navida_data.sources.frames import FrameCheck
from navida_data.sources.navida import NavidaConfig, NavidaSource
from navida_data.stages.chunk import run_chunk
from navida_data.stages.ids import IDSConfig, run_build_ids
from navida_data.stages.ingest import IngestConfig, run_ingest
from navida_data.stages.vln import VLNConfig, run_build_vln
from navida_data.storage import layout
from navida_data.storage.shards import shard_files
from tests.fixtures import image, navida_line, write_navida

A = [1, 1, 1, 2, 2, 1, 1, 1, 1, 3, 1, 0]  # 12 actions
LOOSE = IngestConfig(max_reject_fraction=1.0)


def ingest(tmp_path, lines, frames, cfg=LOOSE, check=FrameCheck(), **kw):
    ann, images = write_navida(tmp_path / "in", lines, frames, **kw)
    out = tmp_path / "out"
    res = run_ingest(NavidaSource(NavidaConfig(ann, images, "r2r", check)), out, cfg)
    rejects = [json.loads(x) for x in (out / layout.REJECTS).read_text().splitlines()]
    assert res.input_episodes == res.ingested + res.rejected == len(lines)
    return res, out, rejects


def test_release_layout_flows_through_every_stage(tmp_path):
    lines = [navida_line(1, "v1", A, "go left"), navida_line(2, "v2", A[:5] + [0]),
             navida_line(3, "v1", A, "turn left and walk")]
    # v1 has N + 1 frames, v2 has N (the last is duplicated); more than 10 frames checks numeric order
    res, out, rejects = ingest(tmp_path, lines, {"v1": len(A) + 1, "v2": 6})
    assert (res.ingested, res.rejected, res.frames) == (3, 0, 13 + 7) and rejects == []
    traj = pq.read_table(shard_files(out, "trajectories", 0)[0]).to_pylist()
    assert [t["episode_id"] for t in traj] == ["v1", "v2"]
    assert [i["text"] for i in traj[0]["instructions"]] == ["go left", "turn left and walk"]
    assert traj[0]["source_episode_ids"] == ["1", "3"] and traj[0]["source"] == "navida/r2r"
    frames = pq.read_table(shard_files(out, "frames", 0)[0]).to_pylist()
    v1 = [f for f in frames if f["episode_id"] == "v1"]
    assert [f["image"]["bytes"] for f in v1] == [image(k) for k in range(13)]  # bytes passed through, numeric order
    v2 = [f for f in frames if f["episode_id"] == "v2"]
    assert len(v2) == 7 and v2[6]["image"] == v2[5]["image"]
    run_chunk(out, HPACConfig(), engine=1)
    ids = run_build_ids(out, IDSConfig(), engine=1)
    vln = run_build_vln(out, VLNConfig(), engine=1)
    chunks = pq.read_table(shard_files(out, "chunks", 0)[0]).to_pylist()
    n_vln = {c["episode_id"]: len(c["chunks"]) for c in chunks if c["task"] == "vln"}
    # one VLN sample per chunk and instruction; IDS once per trajectory
    assert vln["counts"]["samples"] == 2 * n_vln["v1"] + n_vln["v2"]
    assert ids["counts"]["trajectories"] == 2
    assert validate(out).ok
    assert sum(collect(out)["episodes"].values()) == 2


def _truncated():
    return image(0)[:200]


def _png_claiming(w, h):
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    idat = b"IDAT" + zlib.compress(b"\x00" * 32)  # a legal start of the pixel data, far too short
    return (b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + chunk + struct.pack(">I", zlib.crc32(chunk))
            + struct.pack(">I", len(idat) - 4) + idat + struct.pack(">I", zlib.crc32(idat)))


def _broken_huffman():
    d = bytearray(image(0))
    i = d.find(b"\xff\xc4")  # the Huffman table: garbage it and nothing decodes
    d[i + 5:i + 40] = b"\xff" * 35
    return bytes(d)


def _replace_frame(data):
    def go(images):
        (images / "v1" / "frame_3.jpg").write_bytes(data)
    return go


CASES = {
    "truncated image": (_replace_frame(_truncated()), "bad_image", "truncated"),
    "zero-byte image": (_replace_frame(b""), "bad_image", "empty (0 bytes)"),
    "undecodable image": (_replace_frame(_broken_huffman()), "bad_image", "cannot be decoded"),
    "not an image": (_replace_frame(b"hello world, not a jpeg"), "bad_image", "not a JPEG or PNG"),
    "huge header": (_replace_frame(_png_claiming(200_000, 100_000)), "too_large", "refused before decoding"),
    "missing frame file": (lambda images: (images / "v1" / "frame_4.jpg").unlink(), "missing_frames",
                           "missing frame file number 4"),
    "missing folder": (lambda images: [p.unlink() for p in (images / "v1").iterdir()] and (images / "v1").rmdir(),
                       "missing_frames", "does not exist"),
    "too many frames": (lambda images: (images / "v1" / "frame_13.jpg").write_bytes(image(13)), "frame_count",
                        "14 frames"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_frames_reject_the_episode_with_its_reason(tmp_path, case):
    mutate, kind, text = CASES[case]
    ann, images = write_navida(tmp_path / "in", [navida_line(1, "v1", A), navida_line(2, "v2", A)],
                               {"v1": 13, "v2": 13})
    mutate(images)
    out = tmp_path / "out"
    res = run_ingest(NavidaSource(NavidaConfig(ann, images)), out, LOOSE, engine=1)
    assert (res.input_episodes, res.ingested, res.rejected) == (2, 1, 1)
    r = json.loads((out / layout.REJECTS).read_text())
    assert r["kind"] == kind and text in r["reason"], r
    assert r["episode_id"] == "1" and r["line"] == 1 and r["file"] == str(ann)


LINE_CASES = {
    "unknown action id": (navida_line(9, "v1", [1, 7, 0]), "unknown_action", "unknown action id 7 at index 1"),
    "no STOP": (navida_line(9, "v1", [1, 1, 2]), "no_stop", "do not end in STOP"),
    "early STOP": (navida_line(9, "v1", [1, 0, 1, 0]), "no_stop", "STOP (0) at index 1"),
    "empty instruction": (navida_line(9, "v2", A, "   "), "empty_instruction", "empty instruction"),
    "invalid JSON": ('{"episode_id": 9, "video_id": ', "invalid_json", "invalid JSON"),
    "missing field": ('{"episode_id": 9, "video_id": "v1"}', "invalid_record", "missing field(s)"),
    "duplicate id": (navida_line(1, "v2", A), "duplicate", "duplicate episode id '1' (first at line 1)"),
    "path outside root": (navida_line(9, "../../etc", A), "unsafe_path", "outside the input root"),
}


@pytest.mark.parametrize("case", sorted(LINE_CASES))
def test_bad_lines_are_rejected_by_line_and_episode(tmp_path, case):
    bad, kind, text = LINE_CASES[case]
    res, out, rejects = ingest(tmp_path, [navida_line(1, "v1", A), bad], {"v1": 13, "v2": 13})
    assert res.rejected == 1 and res.ingested == 1
    r = rejects[0]
    assert r["kind"] == kind and text in r["reason"], r
    assert r["line"] == 2


def test_invalid_utf8_line(tmp_path):
    ann, images = write_navida(tmp_path / "in", [navida_line(1, "v1", A)], {"v1": 13})
    with open(ann, "ab") as f:
        f.write(b'{"episode_id": 2, "video_id": "v1", "instruction": "caf\xe9", "actions": [0]}\n')
    res = run_ingest(NavidaSource(NavidaConfig(ann, images)), tmp_path / "out", LOOSE, engine=1)
    assert res.rejects[0]["kind"] == "invalid_utf8" and res.rejects[0]["line"] == 2


def test_symlink_leaving_the_root_is_refused(tmp_path):
    outside = tmp_path / "secret"
    outside.mkdir()
    for k in range(13):
        (outside / f"frame_{k}.jpg").write_bytes(image(k))
    ann, images = write_navida(tmp_path / "in", [navida_line(1, "v1", A)], {})
    (images / "v1").symlink_to(outside)
    res = run_ingest(NavidaSource(NavidaConfig(ann, images)), tmp_path / "out", LOOSE, engine=1)
    assert res.rejected == 1 and res.rejects[0]["kind"] == "unsafe_path"


def test_pixel_limit_is_configurable(tmp_path):
    res, _, rejects = ingest(tmp_path, [navida_line(1, "v1", A)], {"v1": 13}, check=FrameCheck(max_pixels=1000))
    assert rejects[0]["kind"] == "too_large" and "64x48 = 3072 pixels" in rejects[0]["reason"]


def test_policy_fraction_and_strict(tmp_path):
    lines = [navida_line(i, f"v{i}", A) for i in range(4)]
    ann, images = write_navida(tmp_path / "in", lines, {"v0": 13, "v1": 13, "v3": 13})  # v2 has no frames
    src = NavidaSource(NavidaConfig(ann, images))
    with pytest.raises(TooManyRejects, match="1 of 4 input episodes rejected"):
        run_ingest(src, tmp_path / "a", IngestConfig(), engine=1)
    with pytest.raises(InputError, match=r"annotations.jsonl:3 \(episode 2\): frame directory .* does not exist"):
        run_ingest(src, tmp_path / "b", IngestConfig(strict=True), engine=1)
    res = run_ingest(src, tmp_path / "c", IngestConfig(max_reject_fraction=0.3), engine=2)
    assert (res.ingested, res.rejected) == (3, 1)
    counts = json.loads((tmp_path / "c" / "manifest.json").read_text())["stages"]["ingest"]["counts"]
    assert counts["annotated_with_frames"] == 3 and counts["input_episodes"] == 4


def test_input_index_is_the_episodes_position_in_its_file(tmp_path):
    """Records 0-3 share one trajectory (one task), so the task of record k > 3 is k - 3: rejects name
    the record's own 0-based position in annotations.jsonl, beside its 1-based line."""
    lines: list = [navida_line(i, "v0", A, text=f"go {i}") for i in range(4)]
    lines += [navida_line(4, "v4", A), "not json", navida_line(6, "v6", A), navida_line(7, "v7", A, text="")]
    _, _, rejects = ingest(tmp_path, lines, {"v0": 13, "v4": 13, "v6": 13, "v7": 13})
    by_kind = {r["kind"]: r for r in rejects}
    assert (by_kind["invalid_json"]["input_index"], by_kind["invalid_json"]["line"]) == (5, 6)
    assert (by_kind["empty_instruction"]["input_index"], by_kind["empty_instruction"]["episode_id"]) == (7, "7")
    assert by_kind["empty_instruction"]["line"] == 8
