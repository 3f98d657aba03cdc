"""The reference renderer: one view = buffers the enabled effects ask for -> effects -> composite.

Composite (thesis §2.1): where hair is the visible surface, the mask is not black and the sphere
covers the pixel, the band colour is laid over the base colour with ``opacity * coverage``.
Supersampling renders ``samples x samples`` rays per pixel and box-filters in linear light.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .. import plugins
from ..errors import ParameterError
from ..setup import HighlightSetup
from .buffers import FrameBuffers, closure
from .camera import Camera
from .effects import FrameState
from .scene import RenderScene

BACKGROUND = (0.78, 0.80, 0.84)
BAND_EDGES = ("analytic", "hard")


@dataclass(frozen=True)
class RenderOptions:
    """Options of :func:`render_view`.

    Attributes:
        width, height: output size in pixels.
        samples: rays per pixel along each axis (1 = one ray per pixel; 3 = 9 rays).
        band_edge: ``analytic`` (smooth edge from the screen-space derivative) or ``hard``.
        background: linear RGB.
    """

    width: int = 512
    height: int = 512
    samples: int = 1
    band_edge: str = "analytic"
    background: tuple[float, float, float] = BACKGROUND

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            if not isinstance(v, int) or not 8 <= v <= 8192:
                raise ParameterError(f"render option '{name}' must be an integer in [8, 8192], got {v!r}")
        if not isinstance(self.samples, int) or not 1 <= self.samples <= 16:
            raise ParameterError(f"render option 'samples' must be an integer in [1, 16], got {self.samples!r}")
        from ..limits import RENDER_BYTES_PER_RAY, check_memory

        rays = self.width * self.height * self.samples**2
        check_memory(rays * RENDER_BYTES_PER_RAY, f"a {self.width} x {self.height} render at {self.samples} x "
                     f"{self.samples} rays per pixel ({rays:,} rays)", "lower the size or the samples")
        if self.band_edge not in BAND_EDGES:
            raise ParameterError(f"render option 'band_edge' must be one of {', '.join(BAND_EDGES)}, "
                                 f"got {self.band_edge!r}")


@dataclass
class RenderResult:
    """One rendered view.

    Attributes:
        camera: the camera.
        color: shape (3, H, W), float32, linear RGB.
        highlight: shape (H, W), float32, band opacity actually composited (0 where none).
        hair: shape (H, W), float32, fraction of samples where hair is the visible surface.
        passes_run: buffer passes computed, in order.
        effects_run: effects applied, in order.
        timings: seconds per stage (``visibility``, ``effects``, ``composite``).
        view_terms: the band's per-view constants (None when the highlight did not run).
    """

    camera: Camera
    color: np.ndarray
    highlight: np.ndarray
    hair: np.ndarray
    passes_run: list[str]
    effects_run: list[str]
    timings: dict[str, float] = field(default_factory=dict)
    view_terms: object = None
    buffers: object = None


def enabled_effects(names) -> list:
    """The effect plugins for ``names`` in their run order."""
    effects = [plugins.load("effects", n)() for n in names]
    return sorted(effects, key=lambda e: e.order)


def _downsample(a: np.ndarray, s: int) -> np.ndarray:
    """Box filter over s x s blocks of the last two axes."""
    if s == 1:
        return a
    *lead, h, w = a.shape
    return a.reshape(*lead, h // s, s, w // s, s).mean(axis=(-3, -1))


def render_view(scene: RenderScene, setup: HighlightSetup, camera: Camera,
                options: RenderOptions | None = None, keep_buffers: bool = False) -> RenderResult:
    """Render one view of the character with the highlight setup.

    ``keep_buffers`` returns the view's :class:`FrameBuffers` in ``RenderResult.buffers`` for measurement
    (any further buffer can then be computed from it).
    """
    options = options or RenderOptions()
    camera.check_outside(setup.sphere)
    s = options.samples
    w, h = options.width * s, options.height * s
    fb = FrameBuffers(scene, setup, camera, w, h)
    fb.band_edge = options.band_edge
    effects = enabled_effects(setup.params.effects)
    provided = {e.provides for e in effects}
    effects = [e for e in effects if e.modifies is None or e.modifies in provided]
    fb.allowed = closure({"pixels"} | {r for e in effects for r in e.requires})

    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    px = fb.get("pixels")
    timings["visibility"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    state = FrameState(color=np.empty((3, w * h), dtype=np.float32))
    state.color[:] = np.asarray(options.background, dtype=np.float32)[:, None]
    if "surface" not in provided:
        state.color[:, px["index"]] = scene.part_color[px["part"]].T  # flat material colours
    for effect in effects:
        effect.apply(fb, state)
    timings["effects"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    alpha = np.zeros(w * h, dtype=np.float32)
    if state.highlight is not None:
        alpha = state.highlight * np.float32(setup.params.opacity)
        band = np.asarray(setup.params.color, dtype=np.float32)[:, None]
        state.color += (band - state.color) * alpha[None, :]
    hair = np.zeros(w * h, dtype=np.float32)
    hair[px["index"][px["hair"]]] = 1.0
    color = _downsample(state.color.reshape(3, h, w), s)
    alpha = _downsample(alpha.reshape(h, w), s)
    hair = _downsample(hair.reshape(h, w), s)
    timings["composite"] = time.perf_counter() - t0
    result = RenderResult(camera=camera, color=np.ascontiguousarray(color), highlight=alpha, hair=hair,
                          passes_run=list(fb.passes_run), effects_run=[e.name for e in effects], timings=timings,
                          view_terms=getattr(fb, "view_terms", None))
    if keep_buffers:
        fb.allowed = None
        result.buffers = fb
    return result
