import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navida_data.errors import InputError
from navida_data.sources.images import PixelLimitExceeded, _jpeg_walk, _pillow_header, check_image, image_header
from tests.fixtures import image


def _jpeg_with_fill_bytes(data: bytes) -> bytes:
    """A legal JPEG whose first marker after SOI is preceded by 0xFF fill bytes (ITU T.81 B.1.1.2)."""
    assert data[:2] == b"\xff\xd8"
    return data[:2] + b"\xff\xff\xff" + data[2:]


def test_headers_come_from_pillow_without_decoding():
    assert image_header(image(0, "jpg", 64, 48)) == ("jpeg", 64, 48)
    assert image_header(image(0, "png", 20, 10)) == ("png", 20, 10)
    assert image_header(b"GIF89a....") is None and image_header(b"") is None
    # only the header is read: a JPEG cut after its frame header still gives its size
    assert image_header(image(1, "jpg", 64, 48)[:700]) == ("jpeg", 64, 48)


def test_a_jpeg_with_fill_bytes_before_a_marker_is_legal():
    data = _jpeg_with_fill_bytes(image(3, "jpg", 32, 24))
    arr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert arr is not None and arr.shape[:2] == (24, 32)  # OpenCV reads it
    assert image_header(data) == ("jpeg", 32, 24)
    assert check_image(data, "f.jpg", "e").width == 32


def test_the_pixel_limit_is_checked_before_any_decode():
    data = image(0, "jpg", 64, 48)
    with pytest.raises(InputError, match="64x48 = 3072 pixels, over the limit of 1000"):
        check_image(data, "f.jpg", "e", max_pixels=1000)
    # a header claiming more pixels than Pillow will open: still a clear too_large reject
    from tests.test_sources_navida import _png_claiming

    png = _png_claiming(200_000, 200_000)
    with pytest.raises(InputError, match="refused before decoding") as e:
        check_image(png, "f.png", "e")
    assert e.value.kind == "too_large"


# ---- verification modes: the reduced decode rejects what the full decode rejects --------------------------

def _scan_start(data: bytes) -> int:
    sos = data.find(b"\xff\xda")
    return sos + 2 + int.from_bytes(data[sos + 2:sos + 4], "big")


def _verdict(data: bytes, verify: str) -> tuple[str, ...]:
    try:
        f = check_image(data, "f.jpg", "e", verify=verify)
    except InputError as e:
        return (e.kind, e.reason)
    return ("ok", f.format, str(f.width), str(f.height))


def test_a_truncated_jpeg_is_rejected_by_the_reduced_decode():
    data = image(2, "jpg", 64, 48)
    cut = data[:(_scan_start(data) + len(data)) // 2]  # half-way through the entropy-coded data
    for verify in ("reduced", "full"):
        with pytest.raises(InputError, match="truncated") as e:
            check_image(cut, "f.jpg", "e", verify=verify)
        assert e.value.kind == "bad_image"
    assert check_image(cut, "f.jpg", "e", verify="none").width == 64  # the header alone is whole


def test_a_corrupted_entropy_segment_is_rejected_by_the_reduced_decode():
    data = image(2, "jpg", 64, 48)
    mid = (_scan_start(data) + len(data)) // 2
    # a stray marker inside the scan: the segments after it no longer parse
    stray = data[:mid] + b"\xff\xc8\x12\x34" + data[mid:]
    for verify in ("reduced", "full"):
        assert _verdict(stray, verify) == ("bad_image", "JPEG is truncated (no end-of-image marker)")
    # a damaged Huffman table: the entropy-coded data cannot be decoded
    d = bytearray(data)
    i = d.find(b"\xff\xc4")
    d[i + 5:i + 40] = b"\xff" * 35
    for verify in ("reduced", "full"):
        assert _verdict(bytes(d), verify)[0] == "bad_image"


def test_the_reduced_decode_fully_decodes_pngs_and_odd_sizes():
    for fmt, w, h in (("png", 1, 1), ("png", 63, 47), ("jpg", 1, 1), ("jpg", 63, 47), ("jpg", 9, 17)):
        assert check_image(image(1, fmt, w, h), "f", "e", verify="reduced").width == w
    png = image(1, "png", 64, 48)
    assert _verdict(png[:len(png) // 2], "reduced")[0] == "bad_image"


def test_verify_modes_are_checked():
    with pytest.raises(ValueError, match="verify must be one of"):
        check_image(image(0), "f", "e", verify="fast")


CORRUPTIONS = st.tuples(st.sampled_from(["flip", "insert", "cut", "header", "garbage"]), st.integers(0, 2**31),
                        st.integers(0, 255), st.integers(1, 24))


@settings(max_examples=300, deadline=None)
@given(CORRUPTIONS, st.integers(0, 5))
def test_the_reduced_decode_gives_the_full_decodes_verdict(corruption, step):
    """Whatever is done to a JPEG, the reduced decode accepts it exactly when the full decode does,
    with the same reason; and the walked header is the one Pillow reads."""
    kind, where, byte, n = corruption
    d = bytearray(image(step, "jpg", 48 + 8 * step, 40))
    start = _scan_start(bytes(d))
    if kind == "flip":
        i = start + where % (len(d) - start)
        d[i] ^= 1 << (byte % 8)
    elif kind == "insert":
        i = start + where % (len(d) - start)
        d[i:i] = bytes([0xFF, byte])
    elif kind == "cut":
        d = d[:2 + where % (len(d) - 2)]
    elif kind == "header":
        d[2 + where % (start - 2)] = byte
    else:
        i = start + where % (len(d) - start)
        d[i:i + n] = bytes((byte * (k + 7)) % 256 for k in range(n))
    data = bytes(d)
    assert _verdict(data, "reduced") == _verdict(data, "full")
    try:
        pillow = _pillow_header(data)
    except PixelLimitExceeded:
        pillow = None
        with pytest.raises(PixelLimitExceeded):
            image_header(data)
    else:
        assert image_header(data) == pillow


def test_the_walked_header_defers_unusual_jpegs_to_pillow():
    data = image(3, "jpg", 32, 24)
    assert _jpeg_walk(data)[0] == [(32, 24, 3)]
    assert _jpeg_walk(_jpeg_with_fill_bytes(data))[0] == []  # fill bytes: Pillow reads it
    i = data.find(b"\xff\xc0")
    twelve_bit = data[:i + 4] + b"\x0c" + data[i + 5:]
    assert _jpeg_walk(twelve_bit)[0] == [] and image_header(twelve_bit) == _pillow_header(twelve_bit)


def _pillow_or_limit(data):
    try:
        return _pillow_header(data)
    except PixelLimitExceeded:
        return "limit"


def _probe_or_limit(data):
    try:
        return image_header(data)
    except PixelLimitExceeded:
        return "limit"


_POOL = [image(4, "jpg", 64, 48), image(5, "jpg", 64, 48), image(6, "jpg", 32, 24), image(7, "png", 20, 10)]
_POOL += [x[:len(x) // 2] for x in _POOL[:3]]  # truncated: same header bytes, no end
_POOL += [_jpeg_with_fill_bytes(_POOL[0])]  # shares nothing byte for byte after SOI


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(0, len(_POOL) - 1), min_size=1, max_size=12))
def test_the_header_is_pillows_whatever_the_call_order(order):
    """The probe keeps no state between calls: in any order, frames of one camera (same header
    bytes), truncated ones, another size, a PNG, give Pillow's header and the same end as alone."""
    from navida_data.sources.images import probe

    alone = [(probe(x).end if x[:3] == b"\xff\xd8\xff" else None) for x in _POOL]
    for i in order:
        data = _POOL[i]
        assert _probe_or_limit(data) == _pillow_or_limit(data)
        if data[:3] == b"\xff\xd8\xff":
            assert probe(data).end == alone[i]


def test_pixel_limit_is_a_navida_error():
    from navida_data.errors import NavidaError

    assert issubclass(PixelLimitExceeded, NavidaError) and not issubclass(PixelLimitExceeded, ValueError)
