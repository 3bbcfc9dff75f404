import cv2
import numpy as np
import pytest

from navida_data.errors import InputError
from navida_data.sources.base import check_image, image_header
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
