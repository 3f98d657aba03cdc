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

from ..highlight import band_signed_distance, view_terms
from .buffers import FrameBuffers


@dataclass
class FrameState:
    color: np.ndarray
    highlight: np.ndarray | None = None


class Effect:
    """Base class: set ``name``, ``requires``, ``order`` and implement :meth:`apply`."""

    name = ""
    requires: tuple[str, ...] = ()
    order = 0
    #: an effect that only modifies another's output is skipped when that output is absent
    modifies: str | None = None

    def apply(self, fb: FrameBuffers, state: FrameState) -> None:  # pragma: no cover - interface
        raise NotImplementedError


class BaseShading(Effect):
    """Two-tone toon shading of every mesh in its material colour, key light fixed to the camera."""

    name = "base"
    requires = ("pixels", "normals")
    order = 10

    def apply(self, fb: FrameBuffers, state: FrameState) -> None:
        px = fb.get("pixels")
        n = fb.get("normals")
        cam = fb.camera
        light = (-0.45 * cam.right + 0.55 * cam.true_up - 0.70 * cam.forward).astype(np.float32)
        light /= np.linalg.norm(light)
        ndl = light @ n
        tone = np.where(ndl > 0.1, np.float32(1.0), np.float32(0.62))
        # a thin soft rim keeps silhouettes readable against the background
        rim = np.clip(1.0 + (cam.forward.astype(np.float32) @ n) * 1.0, 0, 1) ** 4 * np.float32(0.12)
        base = fb.scene.part_color[px["part"]].T
        state.color[:, px["index"]] = base * tone + rim


class KirikomiHighlight(Effect):
    """The thesis's band, evaluated on the highlight sphere and shown on visible hair pixels.

    Edges: ``band_edge='analytic'`` turns the signed distance into coverage with its screen-space
    derivative (like a shader's ``fwidth``): about one pixel of smooth edge at no extra rays;
    ``'hard'`` is the thesis's inside/outside test.
    """

    name = "highlight"
    requires = ("pixels", "sphere")
    order = 20

    def apply(self, fb: FrameBuffers, state: FrameState) -> None:
        setup, cam = fb.setup, fb.camera
        params = setup.params
        sphere = fb.get("sphere")
        px = fb.get("pixels")
        terms = view_terms(params, setup.frame.up, setup.frame.forward, setup.world_up, cam.eye,
                           setup.sphere.center, cam.true_up, cam.forward)
        hair_pixels = px["index"][px["hair"]]
        coverage = np.zeros(fb.width * fb.height, dtype=np.float32)
        fb.view_terms = terms
        state.highlight = coverage
        if len(hair_pixels) == 0:
            return
        y0, y1, x0, x1 = sphere["rect"]
        s = band_signed_distance(sphere["normal"], setup.frame.up, terms, params)  # (h, w) over the rectangle
        s = np.where(sphere["hit"], s, np.float32(np.nan)).astype(np.float32)
        cov = _analytic_coverage(s) if getattr(fb, "band_edge", "analytic") == "analytic" else (s > 0)
        ys, xs = np.divmod(hair_pixels, fb.width)
        coverage[hair_pixels] = cov[ys - y0, xs - x0]


def _analytic_coverage(s: np.ndarray) -> np.ndarray:
    """Coverage from a signed distance image (H, W) float32, NaN off the sphere.

    ``coverage = clamp(0.5 + s / fwidth(s))`` where ``fwidth = |ds/dx| + |ds/dy|`` from the larger
    finite one-sided difference; where no neighbour is on the sphere the test is hard.
    """
    with np.errstate(invalid="ignore"):
        dx = np.abs(np.diff(s, axis=1))
        dy = np.abs(np.diff(s, axis=0))
        gx = np.fmax(np.pad(dx, ((0, 0), (1, 0)), constant_values=np.nan),
                     np.pad(dx, ((0, 0), (0, 1)), constant_values=np.nan))
        gy = np.fmax(np.pad(dy, ((1, 0), (0, 0)), constant_values=np.nan),
                     np.pad(dy, ((0, 1), (0, 0)), constant_values=np.nan))
        width = np.nan_to_num(gx, nan=0.0) + np.nan_to_num(gy, nan=0.0)
        soft = np.clip(0.5 + s / np.where(width > 0, width, 1.0), 0.0, 1.0)
        cov = np.where(width > 0, soft, (s > 0).astype(np.float32))
    return np.nan_to_num(cov, nan=0.0).astype(np.float32)


class HairMask(Effect):
    """Multiplies the band by the hair texture mask sampled at each visible hair point's UV."""

    name = "mask"
    requires = ("pixels", "hair_uvs")
    order = 30
    modifies = "highlight"

    def apply(self, fb: FrameBuffers, state: FrameState) -> None:
        px = fb.get("pixels")
        uv = fb.get("hair_uvs")
        hair_pixels = px["index"][px["hair"]]
        slots = fb.scene.hair_slot[px["part"][px["hair"]]]
        factor = np.ones(len(hair_pixels), dtype=np.float32)
        for k, mask in enumerate(fb.scene.masks):
            sel = np.flatnonzero(slots == k)
            if len(sel) == 0:
                continue
            h, w = mask.shape
            # nearest texel, repeat wrap (glTF's default sampler)
            x = np.floor(np.mod(uv[0, sel], 1.0) * w).astype(np.int64).clip(0, w - 1)
            y = np.floor(np.mod(uv[1, sel], 1.0) * h).astype(np.int64).clip(0, h - 1)
            factor[sel] = mask[y, x]
        state.highlight[hair_pixels] *= factor
