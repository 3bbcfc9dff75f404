"""The reduced image check decodes a JPEG only when its header is new: frames of a camera whose header was
decoded once are accepted on their entropy-coded segment's structure, with the decode's verdict."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navida_data.errors import InputError
from navida_data.sources import images
from navida_data.sources.frames import FrameCheck, read_frames
from navida_data.sources.images import check_image, scan_header
from tests.fixtures import image

KINDS = ["flip", "insert", "cut", "header", "garbage", "multi", "cut_eoi", "restart", "zeros"]
CORRUPTIONS = st.tuples(st.sampled_from(KINDS), st.integers(0, 2**31), st.integers(0, 255), st.integers(1, 24))


def corrupt(data: bytes, corruption: tuple[str, int, int, int]) -> bytes:
    kind, where, byte, n = corruption
    d = bytearray(data)
    start = scan_header(data)
    assert start is not None
    i = start + where % (len(d) - start)
    if kind == "flip":
        d[i] ^= 1 << (byte % 8)
    elif kind == "insert":
        d[i:i] = bytes([0xFF, byte])
    elif kind == "cut":
        d = d[:2 + where % (len(d) - 2)]
    elif kind == "header":
        d[2 + where % (start - 2)] = byte
    elif kind == "garbage":
        d[i:i + n] = bytes((byte * (k + 7)) % 256 for k in range(n))
    elif kind == "multi":
        for k in range(n):
            d[start + (where * (k + 1) + byte * k) % (len(d) - start)] = (byte + 31 * k) % 256
    elif kind == "cut_eoi":
        d = d[:i] + b"\xff\xd9"
    elif kind == "restart":
        d[i:i] = bytes([0xFF, 0xD0 + byte % 8])
    else:
        d[i:i + 20 * n] = bytes(20 * n)
    return bytes(d)


def verdict(data: bytes, verify: str, verified: dict[bytes, tuple[int, int]] | None = None) -> tuple[object, ...]:
    try:
        f = check_image(data, "f.jpg", "e", verify=verify, verified=verified)
    except InputError as e:
        return (e.kind, e.reason)
    return ("ok", f.format, f.width, f.height)


@settings(max_examples=1500, deadline=None)
@given(CORRUPTIONS, st.integers(0, 5))
def test_a_frame_with_a_known_header_gets_the_decodes_verdict(corruption: tuple[str, int, int, int],
                                                              step: int) -> None:
    """Whatever is done to a frame of a camera whose header was decoded before, the check by structure
    gives the verdict (and reason) of the reduced and of the full decode."""
    clean = image(step, "jpg", 48 + 8 * step, 40)
    verified: dict[bytes, tuple[int, int]] = {}
    check_image(image(step + 1, "jpg", 48 + 8 * step, 40), "f.jpg", "e", verified=verified)  # the camera
    assert verified == {clean[:scan_header(clean)]: (48 + 8 * step, 40)}
    data = corrupt(clean, corruption)
    assert verdict(data, "reduced", dict(verified)) == verdict(data, "reduced") == verdict(data, "full")


def test_only_a_new_header_is_decoded(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[int] = []
    real = images._decodes
    monkeypatch.setattr(images, "_decodes", lambda *a: calls.append(1) or real(*a))
    verified: dict[bytes, tuple[int, int]] = {}
    for k in range(10):
        check_image(image(k, "jpg", 64, 48), "f.jpg", "e", verified=verified)
    assert len(calls) == 1 and len(verified) == 1
    check_image(image(0, "jpg", 72, 48), "f.jpg", "e", verified=verified)  # another size: another header
    assert len(calls) == 2 and len(verified) == 2
    for k in range(3):  # without the set, or in the full mode, every frame is decoded
        check_image(image(k, "jpg", 64, 48), "f.jpg", "e")
        check_image(image(k, "jpg", 64, 48), "f.jpg", "e", verify="full", verified=verified)
    assert len(calls) == 8


def test_a_known_header_with_a_marker_in_its_scan_is_decoded(monkeypatch: pytest.MonkeyPatch) -> None:
    data = image(1, "jpg", 64, 48)
    verified = {data[:scan_header(data)]: (64, 48)}
    calls: list[int] = []
    real = images._decodes
    monkeypatch.setattr(images, "_decodes", lambda *a: calls.append(1) or real(*a))
    mid = (scan_header(data) + len(data)) // 2  # type: ignore[operator]
    assert verdict(data[:mid] + b"\xff\xd8" + data[mid:], "reduced", verified)[0] == "bad_image"
    assert calls == [1]


def test_read_frames_decodes_an_episodes_camera_once(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    calls: list[int] = []
    real = images._decodes
    monkeypatch.setattr(images, "_decodes", lambda *a: calls.append(1) or real(*a))
    paths = []
    for k in range(12):
        (tmp_path / f"frame_{k}.jpg").write_bytes(image(k, "jpg", 64, 48))
        paths.append(tmp_path / f"frame_{k}.jpg")
    frames = read_frames(paths, tmp_path, "ann.jsonl", "e", FrameCheck())
    assert [f.width for f in frames] == [64] * 12 and len(calls) == 1
    cut = image(5, "jpg", 64, 48)
    (tmp_path / "frame_5.jpg").write_bytes(cut[:len(cut) - 40])
    with pytest.raises(InputError, match="frame frame_5.jpg: .*truncated"):
        read_frames(paths, tmp_path, "ann.jsonl", "e", FrameCheck())
