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
from ..highlight import view_terms_for
from ..setup import HighlightSetup
from .buffers import FrameBuffers, closure, columns_at, set_columns_at
from .camera import Camera
from .effects import BakedBand, BaseShading, FrameState, HairMask, KirikomiHighlight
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
        fused: render the built-in effects with the compiled per-pixel kernel (the same picture as the
            numpy passes, within rounding): True always, False never (the generic numpy passes), None when
            it pays (:func:`kernels_for`: once the numpy passes have shaded, in this job, about what loading
            numba costs; a short command never loads it).
        backend: primary visibility for scenes built from these options (``pipeline.render_views``):
            ``auto`` (embree where installed, else the rasteriser), ``embree`` or ``raster``.
        near_sphere: trace only the rays that pass within two pixels of the highlight sphere: all that the
            band and its place on the sphere need (what a validator measures, :mod:`..validate`); the rest of
            the view shows the background. Off for pictures. The compiled kernel traces every ray anyway.
    """

    width: int = 512
    height: int = 512
    samples: int = 1
    band_edge: str = "analytic"
    background: tuple[float, float, float] = BACKGROUND
    fused: bool | None = None
    backend: str = "auto"
    near_sphere: bool = False

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            if not isinstance(v, int) or not 8 <= v <= 8192:
                raise ParameterError(f"render option '{name}' must be an integer in [8, 8192], got {v!r}")
        if not isinstance(self.samples, int) or not 1 <= self.samples <= 16:
            raise ParameterError(f"render option 'samples' must be an integer in [1, 16], got {self.samples!r}")
        from ..limits import RENDER_BYTES_PER_RAY, check_memory
        from .scene import BACKENDS

        rays = self.width * self.height * self.samples**2
        check_memory(rays * RENDER_BYTES_PER_RAY, f"a {self.width} x {self.height} render at {self.samples} x "
                     f"{self.samples} rays per pixel ({rays:,} rays)", "lower the size or the samples")
        if self.backend not in BACKENDS:
            raise ParameterError(f"render option 'backend' must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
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

    @property
    def rgb8(self) -> np.ndarray:
        """``color`` as 8-bit sRGB, shape (H, W, 3), uint8 (:func:`.images.to_rgb8`), converted once: the
        preview PNG and the contact sheet tile share it (the transfer function costs ~10 ms at 512^2).
        Kept in the instance without a lock (``functools.cached_property`` of Python 3.11 holds one lock for
        every instance, which would make the preview writer's threads take turns)."""
        cached = self.__dict__.get("_rgb8")
        if cached is None or cached[0] is not self.color:
            from .images import to_rgb8

            cached = (self.color, to_rgb8(self.color))
            self.__dict__["_rgb8"] = cached
        return cached[1]


def enabled_effects(names) -> list:
    """The effect plugins for ``names`` in their run order."""
    effects = [plugins.load("effects", n)() for n in names]
    return sorted(effects, key=lambda e: e.order)


#: The built-in effects the compiled kernel does itself (exact types: a subclass may change ``apply``).
FUSED_EFFECTS = {BaseShading: "base", KirikomiHighlight: "highlight", HairMask: "mask", BakedBand: "baked"}
_KERNELS: list = []
#: screen tile size (pixels) of the ray culling: tiles no triangle's projected bounds touch are not traced
TILE = 8
#: the culling runs only for scenes with fewer triangles than this times the pixels (see render_view)
CULL_FACES_PER_PIXEL = 1.0


def fusable(effects) -> bool:
    """Whether the compiled kernel can render this effect set: built-in effects only, one highlight provider."""
    names = [FUSED_EFFECTS.get(type(e)) for e in effects]
    return None not in names and not ("highlight" in names and "baked" in names)


#: pixels (or texels) the numpy passes shade, in one job, after which loading the compiled kernels pays for
#: itself: about what importing numba and loading the cached kernels costs (0.4-0.7 s on the 2-core machine),
#: at the passes' ~55 ns a pixel (a 512^2 view's effects and composite: ~14 ms)
KERNEL_BREAK_EVEN_PIXELS = 8_000_000
_NUMPY_PIXELS = [0]


def kernels_for(fused: bool | None):
    """The kernels module when the compiled path should run, else None (see ``RenderOptions.fused``).

    A rule of ski rental: until the numpy passes have shaded :data:`KERNEL_BREAK_EVEN_PIXELS` in this job,
    numba's import is not worth it; after that the kernels are loaded, so a long run pays at most about twice
    the best choice, and a short command (a preview, a validation sweep of small images) never imports numba.
    The count is of work, not of seconds, and starts again with each job (:func:`start_job`): which views take
    which path (their pictures agree within 1/255, not bit for bit) depends only on the job, not on the
    machine's speed or on what a long-lived worker did before, so a re-run writes the same bytes.
    """
    if fused is False:
        return None
    if fused is True or _NUMPY_PIXELS[0] >= KERNEL_BREAK_EVEN_PIXELS:
        return compiled_kernels()
    return None


def spent_in_numpy(pixels: int) -> None:
    """Count pixels (or texels) the numpy passes shaded where the kernels would have run (:func:`kernels_for`)."""
    _NUMPY_PIXELS[0] += int(pixels)


def start_job() -> None:
    """Begin counting anew (:func:`kernels_for`): at the start of each asset a command or a batch unit works on."""
    _NUMPY_PIXELS[0] = 0


def compiled_kernels():
    """The kernels module (imports numba on first use), or None where numba cannot be imported."""
    if not _KERNELS:
        try:
            from . import kernels
        except ImportError:  # no numba on this platform: the numpy passes draw the same picture
            kernels = None
        _KERNELS.append(kernels)
    return _KERNELS[0]


def _row_bands(height: int, width: int) -> list[tuple[int, int]]:
    """Row bands of a view for the worker threads: a few per core so an empty band (background) does not
    leave a core idle; one band for small views, where a thread costs more than it saves."""
    from .scene import _WORKERS

    count = 1 if height * width < 65536 else min(height, 4 * _WORKERS)
    edges = np.linspace(0, height, count + 1).astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]


def _render_fused(fb: FrameBuffers, effects, options: RenderOptions, keep_buffers: bool) -> RenderResult:
    """One view through the compiled kernel: per row band (on the worker threads), primary visibility and
    then the whole composite of those rows. The buffers the effects declared are computed inside the kernel,
    per pixel; ``passes_run`` lists them as the numpy passes would have."""
    from .scene import Hits, _pool

    kernels = compiled_kernels()
    scene, setup, camera, grid = fb.scene, fb.setup, fb.camera, fb.grid
    params = setup.params
    names = {FUSED_EFFECTS[type(e)] for e in effects}
    w, h, s = fb.width, fb.height, options.samples
    n = w * h
    terms = None
    band = np.zeros(9)
    if "highlight" in names:
        terms = view_terms_for(setup, camera)
        band[0:3], band[3:6] = setup.frame.up, terms.cut_direction
        band[6:9] = terms.f, terms.m + params.cut, params.width * 0.5
    o = fb.eye / setup.sphere.radius
    textures = scene.packed_textures()
    masks = scene.packed_masks()
    baked = kernels.pack_images([t.baked if t.baked is not None else None for t in setup.hair] if "baked" in names
                                else [], 4)
    light = BaseShading.light(camera)
    color = np.empty((3, n), np.float32)
    highlight = np.empty(n, np.float32)
    hair = np.empty(n, np.float32)
    band_color = np.asarray(params.color, dtype=np.float32)
    background = np.asarray(options.background, dtype=np.float32)

    def rows(band_rows):
        r0, r1 = band_rows
        t0 = time.perf_counter()
        local, hits = scene.visibility.view_hits(grid, r0, r1, tiles, TILE)
        t1 = time.perf_counter()
        kernels.shade_rows(r0, r1, w, h, grid.tan_x, grid.tan_y, grid.forward, grid.right, grid.up,
                           local, hits.face, hits.u, hits.v,
                           scene.faces, scene.face_part, scene.part_color, scene.part_is_hair, scene.hair_slot,
                           scene.part_texture, scene.normals_t, scene.texture_uvs_t, scene.mask_uvs_t,
                           *textures, *masks, *baked, "base" in names, "highlight" in names,
                           "mask" in names, "baked" in names, options.band_edge == "hard",
                           light, o, float(o @ o - 1.0), band, band_color, float(params.opacity), background,
                           color, highlight, hair)
        return t1 - t0, time.perf_counter() - t1, (r0, local, hits)

    t0 = time.perf_counter()
    # the culling pass visits every triangle on one thread before the traced bands start: it pays while the
    # triangles are fewer than the pixels (80k at 512^2: even; 80k at 1024^2: -17 %), not beyond (320k at 512^2:
    # +17 %), where embree's own BVH skips the empty tiles' rays nearly as fast
    tiles = scene.covered_tiles(grid, TILE) if scene.face_count < CULL_FACES_PER_PIXEL * w * h else None
    cull = time.perf_counter() - t0
    bands = _row_bands(h, w)
    spent = [rows(b) for b in bands] if len(bands) == 1 else list(_pool().map(rows, bands))
    wall = time.perf_counter() - t0
    trace, shade = sum(a for a, _, _ in spent), sum(b for _, b, _ in spent)
    # the bands overlap on the threads: split the wall time in proportion to the time each stage took
    timings = {"visibility": cull + (wall - cull) * trace / max(trace + shade, 1e-12),
               "effects": (wall - cull) * shade / max(trace + shade, 1e-12)}
    t0 = time.perf_counter()
    color_out = _downsample(color.reshape(3, h, w), s)
    alpha = _downsample(highlight.reshape(h, w), s)
    hair_out = _downsample(hair.reshape(h, w), s)
    timings["composite"] = time.perf_counter() - t0

    if keep_buffers:  # later passes (a validator's measures) start from the hits
        full = Hits(face=np.full(n, -1, np.int32), u=np.zeros(n, np.float32), v=np.zeros(n, np.float32),
                    t=np.full(n, np.float32(1e37)))
        for r0, local, hits in (c[2] for c in spent):
            at = r0 * w + local
            full.face[at], full.u[at], full.v[at], full.t[at] = hits.face, hits.u, hits.v, hits.t
        fb._cache["hits"] = full
    ran = ["rays", "hits", "pixels"]
    for e in effects:
        ran += [r for r in e.requires if r not in ran]
    if "texture_uvs" in ran and not scene.textures:
        ran.remove("texture_uvs")
    fb.passes_run = ran
    fb.view_terms = terms
    result = RenderResult(camera=camera, color=np.ascontiguousarray(color_out), highlight=alpha, hair=hair_out,
                          passes_run=list(ran), effects_run=[e.name for e in effects], timings=timings,
                          view_terms=terms)
    if keep_buffers:
        fb.allowed = None
        result.buffers = fb
    return result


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
    if options.near_sphere:  # two output pixels: a band pixel's neighbours, which its edge measures read
        fb.sphere_margin = 2.0 * s
    effects = enabled_effects(setup.params.effects)
    provided = {e.provides for e in effects}
    effects = [e for e in effects if e.modifies is None or e.modifies in provided]
    fb.allowed = closure({"pixels"} | {r for e in effects for r in e.requires})
    fused = fusable(effects)
    if fused and kernels_for(options.fused) is not None:
        return _render_fused(fb, effects, options, keep_buffers)

    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    px = fb.get("pixels")
    timings["visibility"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    state = FrameState(color=np.empty((3, w * h), dtype=np.float32))
    state.color[:] = np.asarray(options.background, dtype=np.float32)[:, None]
    if "surface" not in provided:
        set_columns_at(state.color, px["index"], columns_at(scene.part_color.T, px["part"]))  # flat material colours
    for effect in effects:
        effect.apply(fb, state)
    timings["effects"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    alpha = np.zeros(w * h, dtype=np.float32)
    if state.highlight is not None:
        alpha = state.highlight * np.float32(setup.params.opacity)
        band = np.asarray(setup.params.color, dtype=np.float32)[:, None]
        # only the band's pixels change (elsewhere the lerp adds exactly 0): a few per cent of the frame
        on = np.flatnonzero(alpha)
        under = columns_at(state.color, on)
        set_columns_at(state.color, on, under + (band - under) * alpha[on][None, :])
    hair = np.zeros(w * h, dtype=np.float32)
    hair[px["index"][px["hair"]]] = 1.0
    color = _downsample(state.color.reshape(3, h, w), s)
    alpha = _downsample(alpha.reshape(h, w), s)
    hair = _downsample(hair.reshape(h, w), s)
    timings["composite"] = time.perf_counter() - t0
    if fused:
        spent_in_numpy(w * h)
    result = RenderResult(camera=camera, color=np.ascontiguousarray(color), highlight=alpha, hair=hair,
                          passes_run=list(fb.passes_run), effects_run=[e.name for e in effects], timings=timings,
                          view_terms=getattr(fb, "view_terms", None))
    if keep_buffers:
        fb.allowed = None
        result.buffers = fb
    return result
