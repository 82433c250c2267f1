"""Mipmaps of sRGB textures computed on the CPU, the same bits on every CPU.

MuJoCo uploads a texture's full-size image and has the GL driver make its mipmaps (`glGenerateMipmap`).
For a texture in the sRGB colour space, llvmpipe decodes to linear, filters, and encodes back to sRGB with
an approximation built on RSQRTPS, an instruction whose low bits differ between Intel and AMD CPUs: the same
texture gets other mipmaps on another CPU vendor, and every image that shows it minified (a floor seen at
a slant, a small object) differs by a level here and there (docs/reproducibility.md). The render profiles
from version 3 replace those levels with the ones computed here.

Each level is made from the one above, as `glGenerateMipmap` makes it: half the size (rounded down, at
least 1), each texel the bilinear sample of the level above at the texel's centre, in linear light for the
colour channels. Decoding and encoding follow the sRGB transfer function of EXT_texture_sRGB exactly:
decoding through a table of the 256 codes' linear values, encoding by the code whose interval holds the
value, the intervals' bounds computed once in decimal arithmetic (libmpdec's integer maths: no CPU's
floating point unit is involved). Between them there are only IEEE multiplies and adds, element by element,
which give the same bits on every CPU numpy runs on.
"""

from __future__ import annotations

import functools
from decimal import Decimal, localcontext

import numpy as np


def _srgb_to_linear(code: Decimal) -> Decimal:
    """The sRGB transfer function's inverse at `code` in [0, 1] (EXT_texture_sRGB)."""
    if code <= Decimal("0.04045"):
        return code / Decimal("12.92")
    return ((code + Decimal("0.055")) / Decimal("1.055")) ** Decimal("2.4")


@functools.cache
def _tables() -> tuple[np.ndarray, np.ndarray]:
    """The linear value of each 8-bit code, and the 255 linear values where rounding moves to the next code."""
    with localcontext() as ctx:
        ctx.prec = 40
        decode = np.array([float(_srgb_to_linear(Decimal(k) / 255)) for k in range(256)])
        bounds = np.array([float(_srgb_to_linear((Decimal(k) + Decimal("0.5")) / 255)) for k in range(255)])
    return decode, bounds


def decode(codes: np.ndarray) -> np.ndarray:
    """8-bit sRGB codes to linear light in [0, 1] (float64)."""
    return _tables()[0][codes]


def encode(linear: np.ndarray) -> np.ndarray:
    """Linear light in [0, 1] to the nearest 8-bit sRGB code (halves up)."""
    return np.searchsorted(_tables()[1], linear, side="right").astype(np.uint8)


def _resample(values: np.ndarray, axis: int, size: int) -> np.ndarray:
    """`values` resized to `size` along `axis` by sampling linearly at each new texel's centre."""
    old = values.shape[axis]
    x = (np.arange(size, dtype=np.float64) + 0.5) * (old / size) - 0.5
    low = np.floor(x)
    frac = x - low
    first = np.clip(low.astype(np.intp), 0, old - 1)
    second = np.clip(low.astype(np.intp) + 1, 0, old - 1)
    shape = [1] * values.ndim
    shape[axis] = size
    frac = frac.reshape(shape)
    return np.take(values, first, axis=axis) * (1.0 - frac) + np.take(values, second, axis=axis) * frac


def levels(image: np.ndarray) -> list[np.ndarray]:
    """Mip levels 1, 2, ... of an sRGB (H, W, 3 or 4) uint8 image down to 1x1; alpha is filtered as it is."""
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] not in (3, 4):
        raise ValueError(f"an sRGB texture is (H, W, 3 or 4) uint8, not {image.shape} {image.dtype}")
    out: list[np.ndarray] = []
    current = image
    height, width = image.shape[:2]
    while height > 1 or width > 1:
        height, width = max(height // 2, 1), max(width // 2, 1)
        colour = decode(current[..., :3])
        colour = _resample(_resample(colour, 0, height), 1, width)
        level = encode(colour)
        if current.shape[2] == 4:
            alpha = current[..., 3:].astype(np.float64) / 255.0
            alpha = _resample(_resample(alpha, 0, height), 1, width)
            level = np.concatenate([level, np.floor(alpha * 255.0 + 0.5).astype(np.uint8)], axis=2)
        out.append(np.ascontiguousarray(level))
        current = level
    return out
