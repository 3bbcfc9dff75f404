"""Image probing: what an encoded frame is (format and size, from its header, before any decode)
and whether it decodes, as ``--max-pixels`` and ``--verify-images`` say.

An ordinary JPEG's marker segments are walked (:func:`_jpeg_walk`); anything else is read by
Pillow's lazy ``Image.open``. :func:`check_image` is what every file-based source calls on a frame.
"""

from __future__ import annotations

import io
import re
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from navida_data.errors import InputError, NavidaError
from navida_data.lazy import lazy
from navida_data.sources.base import Frame

Image = lazy("PIL.Image")  # Pillow on the first image check: a source that checks none (synthetic) never loads it

DEFAULT_MAX_PIXELS = 4096 * 4096


_PIL_FORMATS = {"JPEG": "jpeg", "MPO": "jpeg", "PNG": "png"}


class PixelLimitExceeded(NavidaError):
    """The header declares more pixels than Pillow's decompression-bomb limit lets it open."""


@dataclass(frozen=True)
class Probe:
    """What an encoded image's header says, read without decoding: ``head`` (format, width,
    height; None when it is not a JPEG or PNG that can be read) and, for a JPEG, ``end``: the
    offset just past its end-of-image marker (None: it has none, it is truncated)."""

    head: tuple[str, int, int] | None
    end: int | None = None


def probe(data: bytes) -> Probe:
    """The one image probe: an ordinary JPEG (one frame header before its first scan, 1, 3 or 4
    components) is read by walking its marker segments once (:func:`_jpeg_walk`, which also finds
    its end); anything else, PNG included, by Pillow's lazy ``Image.open`` (it reads the header and
    stops), so unusual files get Pillow's verdict. No state is kept between calls. Raises
    :class:`PixelLimitExceeded` when the header declares so many pixels that Pillow refuses it.
    """
    end: int | None = None
    head: tuple[str, int, int] | None = None
    if data[:3] == b"\xff\xd8\xff":
        sofs, end = _jpeg_walk(data)
        head = _ordinary_jpeg(sofs)
    if head is None:
        head = _pillow_header(data)  # Pillow's JPEG reader, too, opens only what starts FF D8 FF
    return Probe(head, end)


def image_header(data: bytes) -> tuple[str, int, int] | None:
    """(format, width, height) of a JPEG or PNG from its header, without decoding; None if unknown
    (:func:`probe`)."""
    return probe(data).head


def _pillow_header(data: bytes) -> tuple[str, int, int] | None:
    import warnings

    from PIL import Image, UnidentifiedImageError

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(io.BytesIO(data), formats=("JPEG", "PNG")) as im:
                fmt = _PIL_FORMATS.get(str(im.format))
                return None if fmt is None else (fmt, int(im.width), int(im.height))
    except Image.DecompressionBombError as e:
        raise PixelLimitExceeded(str(e)) from e
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError):
        return None


_SOF_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
"""Start-of-frame markers (baseline, extended, progressive, lossless; Huffman or arithmetic)."""
_PLAIN_MARKERS = frozenset({0xC4, 0xCC, 0xDC, 0xDD, 0xDF, 0xFE})
"""Segments before the first scan whose contents Pillow's header reader skips (DHT, DAC, DNL, DRI,
EXP, COM); with the APPn, DQT and SOFn segments checked below, the markers of an ordinary JPEG."""


def _ordinary_jpeg(sofs: list[tuple[int, int, int]]) -> tuple[str, int, int] | None:
    """("jpeg", w, h) from the frame headers :func:`_jpeg_walk` found, when there is exactly one
    with a size, checked against Pillow's decompression-bomb limit as ``Image.open`` checks it;
    else None (the file is left to Pillow)."""
    if len(sofs) != 1:
        return None
    w, h, _ = sofs[0]
    if w <= 0 or h <= 0:
        return None
    limit = Image.MAX_IMAGE_PIXELS
    if limit is not None and w * h > 2 * limit:
        raise PixelLimitExceeded(f"Image size ({w * h} pixels) exceeds limit of {2 * limit} pixels, "
                                 "could be decompression bomb DOS attack.")
    return "jpeg", w, h


def _jpeg_walk(data: bytes) -> tuple[list[tuple[int, int, int]], int | None]:
    """Walk a JPEG's marker segments and entropy-coded scans once: its frame headers (width,
    height, components), and the offset just past the end-of-image marker (None when it has none:
    the file is truncated). Entropy-coded data is searched for its next marker with ``bytes.find``
    (a byte-stuffed ``FF00``, a restart marker or a fill byte is not one).

    The frame headers are given only for an ordinary JPEG, one that Pillow's header reader reads
    the same way: a whole scan header reached through segments it parses as this walk does (no
    junk or fill bytes, no marker it does not skip by length, quantization tables, JFIF, Adobe and
    ICC segments it can read, no Photoshop or multi-picture segment), every frame header 8-bit with
    1, 3 or 4 components. Otherwise the list is empty and the caller asks Pillow."""
    sofs, ordinary, end = _walk(data)
    return (sofs if ordinary else []), end


def _app_ok(marker: int, seg: bytes) -> bool:
    if marker == 0xE0 and seg.startswith(b"JFIF"):
        return len(seg) >= 7
    if marker == 0xEE and seg.startswith(b"Adobe"):
        return len(seg) >= 7
    if marker == 0xE2:
        return not seg.startswith(b"MPF\0") and (not seg.startswith(b"ICC_PROFILE\0") or len(seg) >= 14)
    return not (marker == 0xED and seg.startswith(b"Photoshop 3.0\x00"))


def _dqt_ok(seg: bytes) -> bool:
    k = 0
    while k < len(seg):
        k += 1 + (64 if seg[k] < 16 else 128)
        if k > len(seg):
            return False
    return True


_NEXT_MARKER = re.compile(rb"\xff[^\x00\xd0-\xd7\xff]")
"""The end of entropy-coded data: a marker, not a stuffed ``FF00``, a restart marker or a fill byte."""


def _walk(data: bytes) -> tuple[list[tuple[int, int, int]], bool, int | None]:
    n = len(data)
    sofs: list[tuple[int, int, int]] = []
    ordinary, header_ok, i = False, True, 2
    # ordinary: a whole scan header was reached with every segment before it ordinary
    # header_ok: before the first scan, and every segment so far ordinary
    while i + 4 <= n:
        if data[i] != 0xFF:
            return sofs, ordinary, None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            header_ok = False
            i += 1
            continue
        if marker == 0xD9:
            return sofs, ordinary, i + 2
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:
            header_ok = False
            i += 2
            continue
        length = (data[i + 2] << 8) | data[i + 3]
        if length < 2:
            return sofs, ordinary, None
        if header_ok and marker != 0xDA:
            seg = data[i + 4:i + 2 + length]
            if len(seg) != length - 2:
                header_ok = False
            elif marker in _SOF_MARKERS:
                if length < 8 or seg[0] != 8 or seg[5] not in (1, 3, 4):
                    header_ok = False
                else:
                    sofs.append(((seg[3] << 8) | seg[4], (seg[1] << 8) | seg[2], seg[5]))
            elif not (marker in _PLAIN_MARKERS or (0xE0 <= marker <= 0xEF and _app_ok(marker, seg))
                      or (marker == 0xDB and _dqt_ok(seg))):
                header_ok = False
        i += 2 + length
        if marker == 0xDA:  # start of scan: entropy-coded data up to the next marker (not FF00, not RSTn)
            ordinary = header_ok and i <= n  # a whole scan header, as Pillow reads it
            header_ok = False
            m = _NEXT_MARKER.search(data, i)
            if m is None:
                return sofs, ordinary, None
            i = m.start()
    if i + 2 <= n and data[i] == 0xFF and data[i + 1] == 0xD9:
        return sofs, ordinary, i + 2
    return sofs, ordinary, None


def jpeg_end(data: bytes) -> int | None:
    """The offset just past a JPEG's end-of-image marker (walking its segments and entropy-coded
    scans, so an EOI inside an embedded thumbnail does not count), or None when it has none: the
    file is truncated. Bytes after the EOI are accepted, as the decoders accept them."""
    return _jpeg_walk(data)[1]


class VerifyMode(StrEnum):
    """How ``check_image`` verifies the pixel data after the header checks (``--verify-images``):

    - ``reduced`` (the default): a JPEG is decoded at 1/8 scale in grayscale (OpenCV's
      ``IMREAD_REDUCED_GRAYSCALE_8``). libjpeg still parses every marker and Huffman-decodes every
      coefficient of every block of every component (it must, to find the next block), and skips only
      the inverse DCT of the AC coefficients, the chroma upsampling and the colour conversion, which
      cannot fail on any input; so it rejects what the full decode rejects at about a quarter of its
      cost. A PNG is fully decoded (zlib has no cheaper way through).
    - ``full``: every image fully decoded to BGR, as releases before this option did.
    - ``none``: header and pixel-limit checks only.

    In the first two modes a JPEG must also have its end-of-image marker (:func:`jpeg_end`).

    ``reduced`` decodes a JPEG only when its header is new (see :func:`scan_header`): a frame that starts
    with the header of a frame already decoded (``verified``, e.g. the frames of one episode) and whose
    entropy-coded data runs straight to its end-of-image marker is accepted on that structure alone.
    libjpeg parses the same header bytes into the same state, and in the data after it no byte sequence
    but a marker stops the decode (a bad Huffman code, a wrong restart number or missing data is a
    warning, not an error); the fuzz test checks that the verdicts agree."""

    reduced = "reduced"
    full = "full"
    none = "none"


DEFAULT_VERIFY = VerifyMode.reduced


def scan_header(data: bytes) -> int | None:
    """The offset just past the first scan header (SOS) of a JPEG whose segments up to it are all
    length-prefixed (no fill byte, no restart marker), else None."""
    i, n = 2, len(data)
    while i + 4 <= n and data[i] == 0xFF:
        marker = data[i + 1]
        if marker == 0xFF or marker == 0x01 or 0xD0 <= marker <= 0xD9:
            return None
        i += 2 + ((data[i + 2] << 8) | data[i + 3])
        if marker == 0xDA:
            return i if i <= n else None
    return None


def _known(data: bytes, verified: dict[bytes, tuple[int, int]]) -> Frame | None:
    """The frame of a JPEG that starts with a verified header and whose entropy-coded data holds no
    marker (but stuffed bytes, restart markers and fill bytes) up to an end-of-image marker: what
    :func:`check_image` would give it (the same header, so the same size and limits), without the walk
    and the decode."""
    for head, (w, h) in verified.items():
        if data.startswith(head):
            m = _NEXT_MARKER.search(data, len(head))
            return Frame(0, data, "jpeg", w, h) if m is not None and data[m.start() + 1] == 0xD9 else None
    return None


def _decodes(data: bytes, fmt: str, w: int, h: int, verify: str) -> bool:
    import cv2  # here: a process that checks no image (e.g. `--help`) need not load OpenCV

    if fmt == "jpeg" and verify == "reduced":
        flag, shape = cv2.IMREAD_REDUCED_GRAYSCALE_8, ((h + 7) // 8, (w + 7) // 8)
    else:
        flag, shape = cv2.IMREAD_COLOR, (h, w)
    try:
        arr = cv2.imdecode(np.frombuffer(data, np.uint8), flag)
    except cv2.error:
        return False
    return arr is not None and arr.shape[:2] == shape


def check_image(data: bytes, file: str, episode: str, max_pixels: int = DEFAULT_MAX_PIXELS,
                verify: str = DEFAULT_VERIFY, verified: dict[bytes, tuple[int, int]] | None = None) -> Frame:
    """Validate one encoded image: header, pixel limit (before decoding), then a decode as
    ``verify`` says (:class:`VerifyMode`). ``verified``: the JPEG headers (:func:`scan_header`) the
    reduced decode accepted, with their sizes, shared by frames of one camera; a decode adds to it."""
    if verify not in tuple(VerifyMode):
        raise ValueError(f"verify must be one of {[m.value for m in VerifyMode]}, got {verify!r}")
    if verified and verify == "reduced" and (known := _known(data, verified)) is not None:
        return known
    if len(data) == 0:
        raise InputError(file, "image file is empty (0 bytes)", episode, kind="bad_image")
    try:
        found = probe(data)
    except PixelLimitExceeded:
        raise InputError(file, f"image header declares more pixels than Pillow opens, over the limit of "
                         f"{max_pixels} (--max-pixels); refused before decoding", episode, kind="too_large") from None
    head, end = found.head, found.end
    if head is None:
        if data[:2] == b"\xff\xd8" or data[:8] == b"\x89PNG\r\n\x1a\n":
            raise InputError(file, "image is truncated or cannot be decoded (its header cannot be read)", episode,
                             kind="bad_image")
        raise InputError(file, "not a JPEG or PNG image (unreadable header)", episode, kind="bad_image")
    fmt, w, h = head
    if w <= 0 or h <= 0:
        raise InputError(file, f"image header declares {w}x{h} pixels", episode, kind="bad_image")
    if w * h > max_pixels:
        raise InputError(file, f"image header declares {w}x{h} = {w * h} pixels, over the limit of "
                         f"{max_pixels} (--max-pixels); refused before decoding", episode, kind="too_large")
    if verify != "none":
        if not _decodes(data, fmt, w, h, verify):
            raise InputError(file, "image is truncated or cannot be decoded", episode, kind="bad_image")
        if verified is not None and verify == "reduced" and fmt == "jpeg" and len(verified) < 16:
            scan = scan_header(data)
            if scan is not None:
                verified[data[:scan]] = (w, h)
        if fmt == "jpeg" and end is None:
            raise InputError(file, "JPEG is truncated (no end-of-image marker)", episode, kind="bad_image")
    return Frame(0, data, fmt, w, h)


def single_threaded_cv2() -> None:
    """Image work runs one job per core: keep OpenCV from starting its own threads in each."""
    import cv2

    cv2.setNumThreads(1)
