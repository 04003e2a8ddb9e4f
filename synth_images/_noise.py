"""The renderer's caches: noise fields and vignetting profiles.

These and the shapes the renderer replays (``_render._layers``)
are its only state.  Each is a pure function of its key, built on first
use and kept for the life of the process (:func:`functools.lru_cache`), so
:func:`synth_images.render_pair` stays a pure function of ``(scene, rng)``
(which shapes are replayed changes its speed, never its images).

Noise field (key: image size and camera)
    A field of ``(H + 256) x (W + 256)`` standard normal samples, stored as
    int8 in units of 1/32 (so clipped at +-3.97 sigma; the quantisation adds
    a variance of 8e-5 sigma^2).  Each frame reads its noise from it with a
    fresh draw of the frame's generator: row ``v`` of the image reads row
    ``src_rows[v]`` of the field, where ``src_rows`` is the start of a random
    permutation of the field's rows (no two rows of one frame share a field
    row), starting at a random column offset in ``[0, 256]``, left-to-right
    or reversed at random.  Within a frame the samples are therefore distinct
    samples of one white Gaussian field: independent, as sensor noise is.
    Across frames a pixel sees a different sample unless both frames drew
    the same field row, offset and direction for its row, which has
    probability ``1 / ((H + 256) * 257 * 2)`` (about 1e-6 at 2048 rows); the
    expected number of pixels in a frame that repeat the previous frame's
    noise value is thus about ``W * H * 1e-6`` (5 of 5 million), against no
    correlation otherwise.

Vignetting profiles (key: image size and vignetting)
    ``V(u, v) = V_u(u) V_v(v)`` with ``V_u(u) = exp(-(u - u_c)^2 / (2 s^2))``,
    the separable Gaussian fall-off whose value at the corners is the
    requested ``vignetting``.
"""

from __future__ import annotations

import functools
import math

import numpy as np

__all__ = ["NOISE_MARGIN", "NOISE_SCALE", "noise_field", "vignetting_profiles", "draw_noise_offsets"]

#: Extra rows and columns of the noise field.
NOISE_MARGIN = 256
#: Value of one int8 step of the noise field, in standard deviations.
NOISE_SCALE = 1.0 / 32.0


@functools.lru_cache(maxsize=8)
def noise_field(width: int, height: int, camera: str) -> np.ndarray:
    """The int8 noise field of one camera, shape ``(height + 256, width + 256)``."""
    seed = [width, height, {"i": 1, "j": 2}[camera]]
    z = np.random.default_rng(seed).standard_normal((height + NOISE_MARGIN, width + NOISE_MARGIN), dtype=np.float32)
    z = np.rint(z / NOISE_SCALE)
    np.clip(z, -127, 127, out=z)
    field = z.astype(np.int8)
    field.flags.writeable = False
    return field


def draw_noise_offsets(rng: np.random.Generator, height: int):
    """Per-row field rows, column offsets and directions for one frame of ``height`` rows."""
    src_rows = rng.permutation(height + NOISE_MARGIN)[:height]
    col_offs = rng.integers(0, NOISE_MARGIN + 1, height)
    flips = rng.integers(0, 2, height).astype(np.bool_)
    return src_rows, col_offs, flips


@functools.lru_cache(maxsize=8)
def vignetting_profiles(width: int, height: int, vignetting: float) -> tuple[np.ndarray, np.ndarray]:
    """``(V_u, V_v)``, float32 arrays of length width and height."""
    u = np.arange(width) - (width - 1) / 2
    v = np.arange(height) - (height - 1) / 2
    if vignetting >= 1.0:
        vu, vv = np.ones(width), np.ones(height)
    else:
        corner2 = ((width - 1) / 2) ** 2 + ((height - 1) / 2) ** 2
        inv2s2 = -math.log(vignetting) / corner2
        vu, vv = np.exp(-inv2s2 * u * u), np.exp(-inv2s2 * v * v)
    vu, vv = vu.astype(np.float32), vv.astype(np.float32)
    vu.flags.writeable = False
    vv.flags.writeable = False
    return vu, vv
