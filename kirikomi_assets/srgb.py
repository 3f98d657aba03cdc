"""The sRGB transfer functions (IEC 61966-2-1), the one definition every module uses (a leaf: numpy only).

Colours are composited in linear RGB and stored or shown as sRGB: 8-bit images, ``#rrggbb`` parameters, the
HSV step of ``color=auto``.
"""

from __future__ import annotations

import numpy as np


def linear_to_srgb(linear: np.ndarray) -> np.ndarray:
    """Linear RGB -> sRGB, element-wise: any shape, float, values clipped to [0, 1] first."""
    c = np.clip(linear, 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * np.power(c, 1 / 2.4) - 0.055)


def srgb_to_linear(srgb: np.ndarray) -> np.ndarray:
    """sRGB -> linear RGB, element-wise: any shape, float, values clipped to [0, 1] first."""
    c = np.clip(srgb, 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, np.power((c + 0.055) / 1.055, 2.4))
