"""Effects: plugins that read buffers and change the frame.

An effect declares ``requires`` (buffer names, see :mod:`.buffers`) and an ``order``; the renderer
runs the enabled ones (``HighlightParams.effects``) in order and computes only the buffers they
declared. New effects register in the ``kirikomi_assets.effects`` entry-point group.

Frame state (``FrameState``): ``color`` shape (3, N) float32 linear RGB over the supersampled image;
``highlight`` shape (N,) float32 band coverage in [0, 1] (None until the highlight effect ran).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import sample_nearest
from ..highlight import band_inside, band_offsets, view_terms_for
from .buffers import FrameBuffers, columns_at, set_columns_at


@dataclass
class FrameState:
    color: np.ndarray
    highlight: np.ndarray | None = None


class Effect:
    """Base class: set ``name``, ``requires``, ``order`` and implement :meth:`apply`.

    ``provides`` names what the effect produces in the frame: ``surface`` (shades ``FrameState.color``;
    without one the renderer fills the flat material colours) or ``highlight`` (sets
    ``FrameState.highlight``, which the renderer composites). ``modifies`` names an output the effect only
    changes; it is skipped when no enabled effect provides that output.
    """

    name = ""
    requires: tuple[str, ...] = ()
    order = 0
    provides: str | None = None
    modifies: str | None = None

    def apply(self, fb: FrameBuffers, state: FrameState) -> None:  # pragma: no cover - interface
        raise NotImplementedError


def sample_hair_textures(fb: FrameBuffers, textures: list, fill: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Look a per-hair-target texture up at every visible hair pixel's mask UV.

    Args:
        textures: one (H, W) image per ``setup.hair`` slot, or None where a slot has none.
        fill: the value where a slot has no texture.
    Returns:
        (hair pixel indices (n,), values (n,) float32); nearest texel, repeat wrap (glTF's default sampler).
        The scene's masks are looked up once per view: the mask effect, the validator's measures and the
        placement's cover all ask for them.
    """
    key = ("hair_textures", fill) if textures is fb.scene.masks else None
    if key in fb._cache:
        return fb._cache[key]
    px = fb.get("pixels")
    uv = fb.get("hair_uvs")
    hair_pixels = px["index"][px["hair"]]
    slots = fb.scene.hair_slot[px["part"][px["hair"]]]
    values = np.full(len(hair_pixels), fill, dtype=np.float32)
    for k, image in enumerate(textures):
        sel = np.flatnonzero(slots == k)
        if len(sel) and image is not None:
            values[sel] = sample_nearest(image, uv[:, sel])
    if key is not None:  # shared by every caller of this view: read-only
        hair_pixels.flags.writeable = values.flags.writeable = False
        fb._cache[key] = (hair_pixels, values)
    return hair_pixels, values


class BaseShading(Effect):
    """Two-tone toon shading of every mesh in its material colour (times its base colour texture),
    key light fixed to the camera."""

    name = "base"
    requires = ("pixels", "normals", "texture_uvs")
    order = 10
    provides = "surface"

    @staticmethod
    def light(camera) -> np.ndarray:
        """The key light, fixed to the camera: shape (3,), float32, unit, world orientation."""
        light = (-0.45 * camera.right + 0.55 * camera.true_up - 0.70 * camera.forward).astype(np.float32)
        return light / np.linalg.norm(light)

    def apply(self, fb: FrameBuffers, state: FrameState) -> None:
        px = fb.get("pixels")
        n = fb.get("normals")
        light = self.light(fb.camera)
        forward = fb.grid.forward
        # elementwise dot products: a matrix-vector product here leaves BLAS threads spinning
        ndl = light[0] * n[0] + light[1] * n[1] + light[2] * n[2]
        tone = np.where(ndl > 0.1, np.float32(1.0), np.float32(0.62))
        # a thin soft rim keeps silhouettes readable against the background
        rim = np.clip(1.0 + (forward[0] * n[0] + forward[1] * n[1] + forward[2] * n[2]), 0, 1) ** 4 * np.float32(0.12)
        base = columns_at(fb.scene.part_color.T, px["part"])
        if fb.scene.textures:
            tex = fb.get("texture_uvs")
            which = fb.scene.part_texture[px["part"][tex["sel"]]]
            for k, image in enumerate(fb.scene.textures):
                sub = np.flatnonzero(which == k)
                base[:, tex["sel"][sub]] *= sample_nearest(image, tex["uv"][:, sub]).T
        set_columns_at(state.color, px["index"], base * tone + rim)


class KirikomiHighlight(Effect):
    """The thesis's band, evaluated on the highlight sphere and shown on visible hair pixels.

    Edges: ``band_edge='analytic'`` box-filters the band over each pixel using the screen-space
    derivative of ``A.N - f`` (like a shader's ``fwidth``): about one pixel of smooth edge at no extra
    rays, see :func:`slab_coverage`; ``'hard'`` is the thesis's inside/outside test.
    """

    name = "highlight"
    requires = ("pixels", "sphere")
    order = 20
    provides = "highlight"

    def apply(self, fb: FrameBuffers, state: FrameState) -> None:
        setup, cam = fb.setup, fb.camera
        params = setup.params
        sphere = fb.get("sphere")
        px = fb.get("pixels")
        terms = view_terms_for(setup, cam)
        hair_pixels = px["index"][px["hair"]]
        coverage = np.zeros(fb.width * fb.height, dtype=np.float32)
        fb.view_terms = terms
        state.highlight = coverage
        if len(hair_pixels) == 0:
            return
        y0, y1, x0, x1 = sphere["rect"]
        if getattr(fb, "band_edge", "analytic") == "analytic":
            x, half_width = band_offsets(sphere["normal"], setup.frame.up, terms, params)  # (h, w) over the rect
            cov = slab_coverage(np.where(sphere["hit"], x, np.float32(np.nan)).astype(np.float32), half_width)
        else:  # the thesis's test, eq. (2.1)
            cov = (band_inside(sphere["normal"], setup.frame.up, terms, params) & sphere["hit"]).astype(np.float32)
        ys, xs = np.divmod(hair_pixels, fb.width)
        coverage[hair_pixels] = cov[ys - y0, xs - x0]


def pixel_fwidth(x, left, right, up, down):
    """|dx/dpixel| + |dy/dpixel| at a pixel from its four neighbours, like a shader's fwidth: the larger
    finite one-sided difference along each axis, 0 where no neighbour is finite (NaN marks no value:
    off the sphere or off the image). The one definition: numpy runs it on images (:func:`fwidth`),
    numba on scalars in the per-pixel kernel. Arguments: arrays of one shape or scalars."""
    # fmax ignores a NaN operand; with 0 it also turns "no finite neighbour" into 0
    gx = np.fmax(np.fmax(np.abs(x - left), np.abs(right - x)), 0.0)
    gy = np.fmax(np.fmax(np.abs(x - up), np.abs(down - x)), 0.0)
    return gx + gy


def fwidth(a: np.ndarray) -> np.ndarray:
    """:func:`pixel_fwidth` over an image a, shape (H, W); NaN marks pixels off the sphere."""
    p = np.pad(a, 1, constant_values=np.nan)
    with np.errstate(invalid="ignore"):
        return pixel_fwidth(a, p[1:-1, :-2], p[1:-1, 2:], p[:-2, 1:-1], p[2:, 1:-1])


def slab_fraction(x, w, half_width):
    """Fraction of a pixel the band ``|x| < half_width`` covers, for x linear across the pixel: the one
    definition, run by numpy on images (:func:`slab_coverage`) and by numba on scalars in the kernel.

    The band is a slab in ``x = A.N - f``; a pixel spans ``x +- w/2`` with ``w = fwidth(x)``, so the box-
    filtered coverage is ``(min(x + w/2, hw) - max(x - w/2, -hw)) / w``, clamped to [0, 1]. Unlike a
    single-edge ramp this stays 0 for a zero-width band, fades a band thinner than a pixel to its true
    fraction, and fades the tapering tip as ``hw -> 0``. Where ``w = 0`` (no finite neighbour) it falls
    back to the hard test. A NaN x (off the sphere) covers nothing.
    """
    hw = np.maximum(half_width, 0.0)
    overlap = np.minimum(x + w * 0.5, hw) - np.maximum(x - w * 0.5, -hw)
    soft = np.minimum(np.maximum(overlap / (w + (w <= 0)), 0.0), 1.0)  # w >= 0; divide by 1 where w = 0
    # selections are products with flags (np.where gives numba 0-d arrays); fmax turns NaN (off the sphere) to 0
    return np.fmax(soft * (w > 0) + (np.abs(x) < hw) * (w <= 0), 0.0)


def slab_coverage(x: np.ndarray, half_width: np.ndarray) -> np.ndarray:
    """:func:`slab_fraction` over an image with ``w = fwidth(x)``.

    Args:
        x, half_width: shape (H, W), float32; x is NaN off the sphere.
    Returns:
        shape (H, W), float32 in [0, 1].
    """
    with np.errstate(invalid="ignore"):
        return slab_fraction(x, fwidth(x), half_width).astype(np.float32)


class HairMask(Effect):
    """Multiplies the band by the hair texture mask sampled at each visible hair point's UV."""

    name = "mask"
    requires = ("pixels", "hair_uvs")
    order = 30
    modifies = "highlight"

    def apply(self, fb: FrameBuffers, state: FrameState) -> None:
        hair_pixels, factor = sample_hair_textures(fb, fb.scene.masks, fill=1.0)
        state.highlight[hair_pixels] *= factor


class BakedBand(Effect):
    """The band by plain texture mapping of a baked texture (``HairTarget.baked``): what an engine without
    the shader shows, and what a texture-painted highlight looks like from other views."""

    name = "baked"
    requires = ("pixels", "hair_uvs")
    order = 20
    provides = "highlight"

    def apply(self, fb: FrameBuffers, state: FrameState) -> None:
        hair_pixels, alpha = sample_hair_textures(
            fb, [t.baked[..., 3] if t.baked is not None else None for t in fb.setup.hair])
        coverage = np.zeros(fb.width * fb.height, dtype=np.float32)
        opacity = fb.setup.params.opacity
        # the texture's alpha already holds the opacity; the composite applies it once more
        coverage[hair_pixels] = np.clip(alpha / opacity, 0, 1) if opacity > 0 else 0.0
        state.highlight = coverage
