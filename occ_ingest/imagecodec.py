"""Encoded camera images (PNG/JPEG bytes): the one adapter around OpenCV's codecs used for viewing.

Images stay encoded end to end; they are decoded only to learn their size or to re-encode them
as a smaller JPEG.
"""

from __future__ import annotations

import struct

import numpy as np
from numpy.typing import NDArray

from occ_ingest.errors import FormatError

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_SIGNATURE = b"\xff\xd8"


def media_type(data: bytes) -> str:
    """``image/png`` or ``image/jpeg`` from the leading bytes; FormatError otherwise."""
    if data.startswith(PNG_SIGNATURE):
        return "image/png"
    if data.startswith(JPEG_SIGNATURE):
        return "image/jpeg"
    raise FormatError("image bytes are neither PNG nor JPEG")


def decode(data: bytes, *, unchanged: bool = False) -> NDArray[np.generic]:
    """Decode PNG/JPEG bytes: (H, W, 3) uint8 BGR, or the stored array (uint16 depth) if ``unchanged``."""
    import cv2

    flag = cv2.IMREAD_UNCHANGED if unchanged else cv2.IMREAD_COLOR
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), flag)
    if image is None:
        raise FormatError("image bytes could not be decoded (corrupt PNG/JPEG?)")
    return np.asarray(image)


def image_size(data: bytes) -> tuple[int, int]:
    """(width, height) in pixels; read from the PNG header without decoding, else by decoding."""
    if data.startswith(PNG_SIGNATURE) and len(data) >= 24 and data[12:16] == b"IHDR":
        width, height = struct.unpack(">II", data[16:24])
        return int(width), int(height)
    image = decode(data)
    return int(image.shape[1]), int(image.shape[0])


def encode_jpeg(image: NDArray[np.generic], quality: int = 85) -> bytes:
    """JPEG bytes of an (H, W, 3) BGR or (H, W) grey uint8 image."""
    import cv2

    ok, buffer = cv2.imencode(".jpg", np.asarray(image), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise FormatError("JPEG encoding failed")
    return bytes(buffer.tobytes())


def encode_png(image: NDArray[np.generic]) -> bytes:
    """PNG bytes of an image array (uint8 BGR/grey or uint16 grey, e.g. depth in millimetres)."""
    import cv2

    ok, buffer = cv2.imencode(".png", np.asarray(image))
    if not ok:
        raise FormatError("PNG encoding failed")
    return bytes(buffer.tobytes())


def to_jpeg(data: bytes, quality: int = 85) -> tuple[bytes, tuple[int, int]]:
    """Re-encode PNG/JPEG bytes as JPEG; returns the bytes and (width, height)."""
    image = decode(data)
    return encode_jpeg(image, quality), (int(image.shape[1]), int(image.shape[0]))
