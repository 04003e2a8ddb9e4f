"""Pixels as the stages take them: grey 8- or 16-bit arrays from whatever a source holds.

Every reader goes through these helpers, so a colour image, a Bayer mosaic,
a 16-bit big-endian buffer or a PNG file becomes the same thing whichever
layout it came in, and the problems are named the same way.
"""

from __future__ import annotations

import re
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

import cv2
import numpy as np

__all__ = [
    "BAYER_PATTERNS",
    "IMAGE_SUFFIXES",
    "ImageProblem",
    "SizeCheck",
    "bayer_to_grey",
    "decode_ahead",
    "decode_image_bytes",
    "natural_key",
    "png_significant_bits",
    "raw_to_grey",
    "to_grey",
]

#: Image files a folder or a glob may hold (case-insensitive).
IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".bmp", ".jpg", ".jpeg")
#: Named Bayer patterns (the colours of the top-left 2x2 block, row by row) -> OpenCV's conversion.
#: OpenCV names a pattern by the second row's second and third pixels, hence the shift (as ROS's cv_bridge maps them);
#: tests/pipeline/sources/test_images.py checks the mapping on a mosaic made by hand.
BAYER_PATTERNS = {
    "rggb": cv2.COLOR_BayerBG2GRAY,
    "bggr": cv2.COLOR_BayerRG2GRAY,
    "gbrg": cv2.COLOR_BayerGR2GRAY,
    "grbg": cv2.COLOR_BayerGB2GRAY,
}
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

T = TypeVar("T")
R = TypeVar("R")


class ImageProblem(Exception):
    """An image that cannot be used; the message says why (it becomes a frame's detail)."""


def to_grey(image: np.ndarray, order: str = "bgr") -> np.ndarray:
    """A grey uint8/uint16 image from a grey, colour (``order`` ``"bgr"`` or ``"rgb"``) or colour+alpha array.

    Raises
    ------
    ImageProblem
        For another pixel type or number of channels.
    """
    if image.dtype not in (np.uint8, np.uint16):
        raise ImageProblem(f"pixel type {image.dtype}, expected 8- or 16-bit")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2:
        return image
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise ImageProblem(f"array of shape {image.shape}, expected a grey or colour image")
    codes = {("bgr", 3): cv2.COLOR_BGR2GRAY, ("bgr", 4): cv2.COLOR_BGRA2GRAY, ("rgb", 3): cv2.COLOR_RGB2GRAY, ("rgb", 4): cv2.COLOR_RGBA2GRAY}
    return cv2.cvtColor(np.ascontiguousarray(image), codes[order, image.shape[2]])


def bayer_to_grey(mosaic: np.ndarray, pattern: str) -> np.ndarray:
    """Grey from a raw Bayer mosaic (2-D uint8/uint16) of the named ``pattern`` (``rggb``, ``bggr``, ``gbrg``, ``grbg``).

    Raises
    ------
    ImageProblem
        If the pattern is not one of the four (an unnamed pattern cannot be
        demosaiced: guessing it mixes the colours up).
    """
    code = BAYER_PATTERNS.get(pattern.lower())
    if code is None:
        raise ImageProblem(f"Bayer pattern {pattern!r} not named; expected one of {', '.join(BAYER_PATTERNS)}")
    if mosaic.ndim != 2 or mosaic.dtype not in (np.uint8, np.uint16):
        raise ImageProblem(f"Bayer data of shape {mosaic.shape} and type {mosaic.dtype}, expected a 2-D 8- or 16-bit mosaic")
    return cv2.cvtColor(np.ascontiguousarray(mosaic), code)


#: Raw encodings (ROS ``sensor_msgs/msg/Image``, ``foxglove.RawImage``) -> (channels, bytes per channel, colour order).
_RAW_ENCODINGS = {
    "mono8": (1, 1, None), "8uc1": (1, 1, None), "mono16": (1, 2, None), "16uc1": (1, 2, None),
    "bgr8": (3, 1, "bgr"), "rgb8": (3, 1, "rgb"), "bgra8": (4, 1, "bgr"), "rgba8": (4, 1, "rgb"),
    "8uc3": (3, 1, "bgr"), "8uc4": (4, 1, "bgr"), "bgr16": (3, 2, "bgr"), "rgb16": (3, 2, "rgb"),
    "bgra16": (4, 2, "bgr"), "rgba16": (4, 2, "rgb"), "16uc3": (3, 2, "bgr"), "16uc4": (4, 2, "bgr"),
}
_BAYER_ENCODING = re.compile(r"bayer_(rggb|bggr|gbrg|grbg)(8|16)")


def raw_to_grey(data, encoding: str, width: int, height: int, step: int, big_endian: bool = False) -> tuple[np.ndarray, int]:
    """Grey pixels and their container's bit depth from a raw image buffer (ROS / Foxglove raw image fields).

    Parameters
    ----------
    data : bytes-like
        ``height`` rows of ``step`` bytes each.
    encoding : str
        ``mono8``, ``mono16``, ``bgr8``, ``rgb8``, ``bgra8``, ``rgba8``, their
        16-bit forms, ``8UC1``..., or ``bayer_<pattern><8|16>``.
    width, height, step : int
        Pixels per row, rows, bytes per row.
    big_endian : bool
        Byte order of 16-bit data.

    Raises
    ------
    ImageProblem
        For an unknown encoding, an unnamed Bayer pattern, or a buffer that
        does not hold ``height`` rows of ``width`` pixels.
    """
    enc = encoding.strip().lower()
    bayer = _BAYER_ENCODING.fullmatch(enc)
    if bayer:
        channels, size, order = 1, int(bayer.group(2)) // 8, None
    elif enc.startswith("bayer"):
        raise ImageProblem(f"encoding {encoding!r}: Bayer pattern not named; expected bayer_rggb8, bayer_bggr8, bayer_gbrg8, bayer_grbg8 (or ...16)")
    elif enc in _RAW_ENCODINGS:
        channels, size, order = _RAW_ENCODINGS[enc]
    else:
        known = ", ".join(["mono8", "mono16", "bgr8", "rgb8", "bgra8", "rgba8", "8UC1", "16UC1", "bayer_<rggb|bggr|gbrg|grbg><8|16>"])
        raise ImageProblem(f"unknown image encoding {encoding!r}; expected one of {known}")
    row = width * channels * size
    buf = np.frombuffer(memoryview(data).cast("B"), dtype=np.uint8)
    if width <= 0 or height <= 0 or step < row or buf.size < step * (height - 1) + row:
        raise ImageProblem(f"{buf.size} bytes do not hold {height} rows of {width} {encoding} pixels with a step of {step} bytes")
    if buf.size < step * height:
        buf = np.concatenate([buf, np.zeros(step * height - buf.size, np.uint8)])  # the last row may stop after its pixels
    rows = buf[: step * height].reshape(height, step)[:, :row]
    dtype = np.dtype(np.uint16).newbyteorder(">" if big_endian else "<") if size == 2 else np.dtype(np.uint8)
    pixels = np.ascontiguousarray(rows).view(dtype).reshape(height, width, channels).astype(dtype.newbyteorder("="))
    if bayer:
        return bayer_to_grey(pixels[:, :, 0], bayer.group(1)), 8 * size
    if order is None:
        return pixels[:, :, 0], 8 * size
    return to_grey(pixels, order), 8 * size


def decode_image_bytes(raw: bytes) -> tuple[np.ndarray, bytes | None]:
    """A file's bytes (PNG, TIFF, BMP, JPEG, ...) decoded by OpenCV to grey, and the bytes again when they are a grey PNG.

    Raises
    ------
    ImageProblem
        When OpenCV cannot decode them or the pixels are not 8/16-bit grey or colour.
    """
    image = cv2.imdecode(np.frombuffer(raw, dtype=np.uint8), cv2.IMREAD_UNCHANGED) if raw else None
    if image is None:
        raise ImageProblem("OpenCV cannot decode it")
    grey = to_grey(image, "bgr")
    return grey, (raw if grey is image and raw.startswith(_PNG_SIGNATURE) else None)


def png_significant_bits(raw: bytes) -> int | None:
    """The significant bits a PNG declares in its ``sBIT`` chunk (grey or the largest colour channel), or None."""
    if not raw.startswith(_PNG_SIGNATURE):
        return None
    pos = len(_PNG_SIGNATURE)
    while pos + 8 <= len(raw):
        length = int.from_bytes(raw[pos : pos + 4], "big")
        kind = raw[pos + 4 : pos + 8]
        if kind == b"sBIT":
            return max(raw[pos + 8 : pos + 8 + min(length, 3)] or b"\0") or None
        if kind in (b"IDAT", b"IEND"):
            return None
        pos += 12 + length
    return None


class SizeCheck:
    """Each camera's image size: the calibration's, or else the first good frame's; a frame of another size is refused.

    Parameters
    ----------
    calibration : calibration.Calibration or None
    """

    def __init__(self, calibration=None):
        self._calibrated = calibration is not None
        self.sizes: dict[str, tuple[int, int]] = {} if calibration is None else {cam: calibration.cameras[cam].image_size_px for cam in "ij"}

    def problem(self, cam: str, image: np.ndarray) -> str:
        """"" when the image has camera ``cam``'s size (the first one sets it without a calibration), else why not."""
        h, w = image.shape[:2]
        expected = self.sizes.setdefault(cam, (w, h))
        if expected == (w, h):
            return ""
        whose = "calibration says" if self._calibrated else "the first frame's is"
        return f"{w}x{h} px, {whose} {expected[0]}x{expected[1]} for camera {cam}"


def decode_ahead(items: Iterable[T], decode: Callable[[T], R], workers: int) -> Iterator[R]:
    """``decode(item)`` for every item, in order, computed ahead on ``workers`` threads (OpenCV's decoders release the GIL)."""
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="decode") as pool:
        pending: deque = deque()
        it = iter(items)

        def submit() -> None:
            for item in it:
                pending.append(pool.submit(decode, item))
                return

        for _ in range(2 * workers):
            submit()
        while pending:
            result = pending.popleft().result()
            submit()
            yield result


def natural_key(name: str) -> tuple:
    """Sort key that orders the digits in names by value: ``img_2`` before ``img_10``."""
    return tuple((0, int(part), "") if part.isdigit() else (1, 0, part.lower()) for part in re.split(r"(\d+)", name) if part)
