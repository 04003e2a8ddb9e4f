"""TIFF files through tifffile: one image per page, with the times and bit depth the file's tags carry.

Which tags give frame times (the first found wins):

==============================================  ====================================  ==========
tag                                             gives                                 used
==============================================  ====================================  ==========
MicroManager per-page ``ElapsedTime-ms``        each frame's time (the camera's)      yes
OME-XML ``Plane DeltaT`` (+ ``DeltaTUnit``)     each plane's time                      yes
OME-XML ``Pixels TimeIncrement``                a fixed interval                       yes
ImageJ ``finterval``                            a fixed interval (s)                   yes
baseline ``DateTime`` (tag 306)                 whole seconds                          no: a frame interval is ms
==============================================  ====================================  ==========

``DateTime`` is left out on purpose: at whole-second resolution every frame
of a 50 Hz stack has one of a few times, which would order nothing.  The bit
depth is OME ``SignificantBits`` or MicroManager ``BitDepth`` where present
(a 12-bit camera in 16-bit pages), else ``BitsPerSample``.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np

from microservo.errors import SourceError
from microservo.recording_format import MAX_T_NS
from pipeline.sources._images import ImageProblem, bayer_to_grey, to_grey

__all__ = ["TiffPages", "TIFF_SUFFIXES"]

TIFF_SUFFIXES = (".tif", ".tiff")
_MICROMANAGER = 51123  # the MicroManagerMetadata tag: JSON per page
_CFA_PHOTOMETRIC = 32803
_CFA_PATTERN, _CFA_PATTERN_EXIF = 33422, 41730
_TIME_UNITS_NS = {"s": 1e9, "ms": 1e6, "µs": 1e3, "us": 1e3, "ns": 1.0, "min": 60e9, "h": 3600e9}


class TiffPages:
    """A TIFF file's full-resolution pages, one image each.

    Parameters
    ----------
    path : Path
    label : str
        How errors name the file.

    Attributes
    ----------
    count : int
    times_ns : list of int or None
        Each page's time from the tags (see the module docstring), or None.
    time_base : str
        Which tag gave the times ("" without).
    time_problem : str
        Why a time tag the file holds gave no times (a value that is no
        finite time from 0 to 2^63 - 1 ns: NaN, inf, text, a negative or huge
        number), "" otherwise.
    bit_depth : int

    Raises
    ------
    SourceError
        If tifffile cannot open it, it holds no image, or it is a hyperstack
        of several channels or focal planes (not one image per frame).
    """

    def __init__(self, path, label: str):
        import tifffile

        self.label = label
        try:
            self._tif = tifffile.TiffFile(path)
            self._pages: list = [p for p in self._tif.pages if not getattr(p, "is_reduced", False)]
        except (tifffile.TiffFileError, OSError, ValueError, IndexError) as exc:
            raise SourceError(f"{label}: not a readable TIFF file: {exc}") from None
        if not self._pages:
            self._tif.close()
            raise SourceError(f"{label}: a TIFF file without an image")
        ome = _ome_pixels(self._tif)
        ij = self._tif.imagej_metadata or {}
        if ome is not None:
            layers = int(ome.get("SizeC", 1)) * int(ome.get("SizeZ", 1))
        else:
            # a stack of one dimension is one image per page, whatever it is called (tifffile names a plain 3-D
            # stack's pages `channels`, ImageJ `slices`); channels and focal planes are layers beside `frames`
            c, z, t = (int(ij.get(key, 1)) for key in ("channels", "slices", "frames"))
            layers = c * z if t > 1 or (c > 1 and z > 1) else 1
        if layers > 1:
            self._tif.close()
            raise SourceError(f"{label}: a hyperstack with {layers} channels x focal planes per time point; expected one image per frame")
        if isinstance(ij.get("images"), int) and ij["images"] > len(self._pages):  # ImageJ's files over 4 GB: one page, then raw data
            self._tif.close()
            raise SourceError(f"{label}: an ImageJ stack of {ij['images']} images in {len(self._pages)} page(s): cut short, or written "
                              "without a page per image as ImageJ does above 4 GB; not read (save it as an image sequence or an OME-TIFF)")
        self.count = len(self._pages)
        self.time_problem = ""
        self.times_ns, self.time_base = self._times(ome, ij)
        mm = self._page_metadata(0) or {}
        bits = _bits((ome or {}).get("SignificantBits")) or _bits(mm.get("BitDepth"))
        self.bit_depth = bits or int(self._pages[0].bitspersample)

    def _page_metadata(self, k: int) -> dict | None:
        tag = self._pages[k].tags.get(_MICROMANAGER)
        return tag.value if tag is not None and isinstance(tag.value, dict) else None

    def _times(self, ome: dict | None, ij: dict) -> tuple[list[int] | None, str]:
        elapsed = [(self._page_metadata(k) or {}).get("ElapsedTime-ms") for k in range(self.count)]
        if any(ms is not None for ms in elapsed):
            times = self._tag_times([(ms, 1e6) for ms in elapsed], "MicroManager ElapsedTime-ms")
            if times is not None:
                return times, "MicroManager ElapsedTime-ms"
        if ome is not None:
            planes = ome["planes"]
            if len(planes) == self.count and all("DeltaT" in p for p in planes):
                times = self._tag_times([(p["DeltaT"], _unit(p.get("DeltaTUnit", "s"), self.label)) for p in planes], "OME Plane DeltaT")
                if times is not None:
                    return times, "OME Plane DeltaT"
            if "TimeIncrement" in ome:
                step = (ome["TimeIncrement"], _unit(ome.get("TimeIncrementUnit", "s"), self.label))
                times = self._tag_times([(step[0], k * step[1]) for k in range(self.count)], "OME TimeIncrement")
                if times is not None:
                    return times, "OME TimeIncrement"
        if "finterval" in ij:
            times = self._tag_times([(ij["finterval"], k * 1e9) for k in range(self.count)], "ImageJ finterval")
            if times is not None and (self.count == 1 or times[1] > 0):
                return times, "ImageJ finterval"
        return None, ""

    def _tag_times(self, values: list[tuple], tag: str) -> list[int] | None:
        """Each page's ``value * scale`` as integer ns, or None (the reason kept in :attr:`time_problem`) when one is no time."""
        times = []
        for k, (value, scale) in enumerate(values):
            ns = _ns(value, scale)
            if ns is None:
                self.time_problem = self.time_problem or f"{self.label}: page {k}'s {tag} {value!r} is no time (expected a finite number >= 0)"
                return None
            times.append(ns)
        return times

    def image(self, k: int) -> np.ndarray:
        """Page ``k`` as a grey image.

        Raises
        ------
        ImageProblem
            If the page does not decode (e.g. damaged data) or holds no grey/colour/Bayer image.
        """
        page = self._pages[k]
        try:
            data = page.asarray()
        except Exception as exc:  # noqa: BLE001  (tifffile raises what its codecs raise: damaged data must not end the stack)
            raise ImageProblem(f"page {k}: tifffile cannot decode it: {exc}") from None
        axes = getattr(page, "axes", "YX")
        if axes.startswith("S") and data.ndim == 3:
            data = np.moveaxis(data, 0, -1)
        photometric = int(page.photometric)
        if photometric == _CFA_PHOTOMETRIC:
            return bayer_to_grey(data, _cfa_pattern(page))
        if photometric == 0:  # MINISWHITE: 0 is white
            data = np.iinfo(data.dtype).max - data if data.dtype.kind == "u" else data
        if photometric == 3:
            raise ImageProblem(f"page {k}: a palette image; expected grey, colour or a Bayer mosaic")
        return to_grey(data, "rgb")

    def close(self) -> None:
        self._tif.close()


def _ns(value, scale: float) -> int | None:
    """``value * scale`` rounded to integer ns when ``value`` is a number (or its text) and that is a time from 0 to 2^63 - 1 ns."""
    if isinstance(value, bool):
        return None
    try:
        ns = float(value) * scale
    except (TypeError, ValueError):
        return None
    return int(round(ns)) if math.isfinite(ns) and 0 <= ns <= MAX_T_NS else None


def _bits(value) -> int | None:
    """A bit-depth tag's value as a count of bits (1 to 16, as text or a number), or None for anything else."""
    if isinstance(value, bool):
        return None
    try:
        bits = int(value)
    except (TypeError, ValueError):
        return None
    return bits if 1 <= bits <= 16 else None


def _unit(unit: str, label: str) -> float:
    if unit not in _TIME_UNITS_NS:
        raise SourceError(f"{label}: OME time unit {unit!r}; expected one of {', '.join(_TIME_UNITS_NS)}")
    return _TIME_UNITS_NS[unit]


def _ome_pixels(tif) -> dict | None:
    """The first OME image's Pixels attributes and its planes' attributes (``planes``), or None."""
    if not tif.is_ome or not tif.ome_metadata:
        return None
    try:
        root = ET.fromstring(tif.ome_metadata)
    except ET.ParseError:
        return None
    pixels = next((el for el in root.iter() if el.tag.endswith("}Pixels") or el.tag == "Pixels"), None)
    if pixels is None:
        return None
    planes = [dict(el.attrib) for el in pixels if el.tag.endswith("}Plane") or el.tag == "Plane"]
    return {**pixels.attrib, "planes": planes}


def _cfa_pattern(page) -> str:
    """The Bayer pattern a CFA page's tags name (``rggb``, ...)."""
    for code in (_CFA_PATTERN, _CFA_PATTERN_EXIF):
        tag = page.tags.get(code)
        if tag is not None:
            values = bytes(tag.value) if not isinstance(tag.value, bytes) else tag.value
            values = values[-4:] if len(values) > 4 else values
            colours = "".join("rgb"[v] if v < 3 else "?" for v in values)
            if len(colours) == 4 and "?" not in colours:
                return colours
    raise ImageProblem("a Bayer (CFA) page whose pattern is not named (no CFAPattern tag)")
