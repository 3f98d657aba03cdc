"""Per-view buffers (a lazy G-buffer): each buffer is a pass computed on first request.

Effects declare the buffers they need; the renderer asks for exactly those, so a scene that does not
call for an effect never pays for its buffers. ``FrameBuffers.passes_run`` lists the passes that ran,
in order, which the tests count.

Pixel arrays are flattened row-major over the (supersampled) image, ``N = height * width``; vector
buffers put the component axis first, shape (3, N), which is about 2x faster in numpy than (N, 3).
Spatial quantities are in head-relative world coordinates (world minus the sphere centre).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ..setup import HighlightSetup
from .camera import Camera
from .scene import RenderScene


class FrameBuffers:
    """The buffers of one view.

    Args:
        scene: the render scene (head-relative geometry).
        setup: the highlight setup (sphere, frame, params).
        camera: the view's camera, world space.
        width, height: image size in samples (already multiplied by the supersampling factor).
    """

    def __init__(self, scene: RenderScene, setup: HighlightSetup, camera: Camera, width: int, height: int):
        self.scene = scene
        self.setup = setup
        self.camera = camera
        self.width = width
        self.height = height
        self.eye = camera.eye - scene.offset  # head-relative, float64
        self.passes_run: list[str] = []
        self.allowed: set[str] | None = None
        self._cache: dict[str, object] = {}

    def get(self, name: str):
        if name in self._cache:
            return self._cache[name]
        if self.allowed is not None and name not in self.allowed:
            raise RuntimeError(f"buffer '{name}' was not declared by any enabled effect")
        compute = PASSES[name]
        value = compute(self)
        self._cache[name] = value
        self.passes_run.append(name)
        return value


def _rays(fb: FrameBuffers) -> np.ndarray:
    """Unit ray directions, shape (N, 3), float32, world orientation."""
    cam = fb.camera
    tan = math.tan(math.radians(cam.fov_y) / 2)
    aspect = fb.width / fb.height
    xs = ((np.arange(fb.width, dtype=np.float32) + 0.5) / fb.width * 2 - 1) * (tan * aspect)
    ys = (1 - (np.arange(fb.height, dtype=np.float32) + 0.5) / fb.height * 2) * tan
    f, r, u = (cam.forward.astype(np.float32), cam.right.astype(np.float32), cam.true_up.astype(np.float32))
    d = (f[None, None, :] + xs[None, :, None] * r[None, None, :] + ys[:, None, None] * u[None, None, :])
    d = d.reshape(-1, 3)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d


def _hits(fb: FrameBuffers):
    d = fb.get("rays")
    origins = np.broadcast_to(fb.eye.astype(np.float32), d.shape)
    return fb.scene.visibility.first_hits(origins, d)


def _pixels(fb: FrameBuffers) -> dict[str, np.ndarray]:
    """Which pixels show what: ``index`` (hit pixel indices), ``part`` and ``hair`` per hit pixel."""
    hits = fb.get("hits")
    index = np.flatnonzero(hits.face >= 0)
    faces = hits.face[index]
    part = fb.scene.face_part[faces]
    hair = fb.scene.part_is_hair[part]
    return {"index": index, "face": faces, "part": part, "hair": hair}


def _interpolate(fb: FrameBuffers, attribute: np.ndarray, faces: np.ndarray, pixel_index: np.ndarray):
    """Barycentric interpolation of a per-vertex attribute (V, C) at hit pixels -> (C, n)."""
    hits = fb.get("hits")
    u = hits.u[pixel_index]
    v = hits.v[pixel_index]
    tri = fb.scene.faces[faces]
    a0, a1, a2 = attribute[tri[:, 0]], attribute[tri[:, 1]], attribute[tri[:, 2]]
    return (a0 * (1 - u - v)[:, None] + a1 * u[:, None] + a2 * v[:, None]).T


def _normals(fb: FrameBuffers) -> np.ndarray:
    """Shading normals at hit pixels, shape (3, n_hit), float32, unit, facing the camera."""
    px = fb.get("pixels")
    n = _interpolate(fb, fb.scene.normals, px["face"], px["index"])
    d = fb.get("rays")[px["index"]].T
    flip = np.einsum("ij,ij->j", n, d) > 0
    n[:, flip] *= -1
    n /= np.maximum(np.linalg.norm(n, axis=0, keepdims=True), 1e-20)
    return n


def _hair_uvs(fb: FrameBuffers) -> np.ndarray:
    """Mask UVs at visible hair pixels, shape (2, n_hair), float32, image convention."""
    px = fb.get("pixels")
    sel = px["hair"]
    return _interpolate(fb, fb.scene.mask_uvs, px["face"][sel], px["index"][sel])


def _sphere(fb: FrameBuffers) -> dict[str, np.ndarray]:
    """First hit of every ray on the highlight sphere.

    Uses the stable form of Haines et al. (Ray Tracing Gems, 2019, ch. 7): the discriminant from the
    squared distance of the centre to the ray line, and the near root as c/q, so grazing rays and
    distant cameras keep their precision. Returns ``hit`` (N,) bool and ``normal`` (3, N) float32
    (unit, zero where missed).
    """
    d = fb.get("rays")
    radius = fb.setup.sphere.radius
    # head-relative: the sphere centre is the origin; scale by the radius so the math is unitless
    o = fb.eye / radius
    b = -(d.astype(np.float64) @ o)  # (N,)
    perp = o[None, :] + b[:, None] * d  # closest point of the ray line to the centre
    disc = 1.0 - np.einsum("ij,ij->i", perp, perp)
    hit = (disc >= 0) & (b > 0)
    c = float(o @ o) - 1.0
    q = b + np.sqrt(np.maximum(disc, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(hit, c / q, 0.0)
    p = o[None, :] + t[:, None] * d
    normal = np.where(hit[:, None], p, 0.0).T.astype(np.float32)
    normal /= np.maximum(np.linalg.norm(normal, axis=0, keepdims=True), 1e-30)
    return {"hit": hit, "normal": normal}


PASSES: dict[str, Callable[[FrameBuffers], object]] = {
    "rays": _rays,
    "hits": _hits,
    "pixels": _pixels,
    "normals": _normals,
    "hair_uvs": _hair_uvs,
    "sphere": _sphere,
}

#: Buffers each buffer needs first (so the renderer can list what an effect set will compute).
DEPENDS = {
    "rays": (),
    "hits": ("rays",),
    "pixels": ("hits",),
    "normals": ("pixels", "rays"),
    "hair_uvs": ("pixels",),
    "sphere": ("rays",),
}


def closure(names) -> set[str]:
    """The buffers ``names`` need, including their dependencies."""
    out: set[str] = set()
    stack = list(names)
    while stack:
        n = stack.pop()
        if n not in out:
            out.add(n)
            stack.extend(DEPENDS[n])
    return out
