"""Per-view buffers (a lazy G-buffer): each buffer is a pass computed on first request.

Effects declare the buffers they need; the renderer asks for exactly those, so a scene that does not
call for an effect never pays for its buffers. ``FrameBuffers.passes_run`` lists the passes that ran,
in order, which the tests count.

Pixel arrays are flattened row-major over the (supersampled) image, ``N = height * width``; vector
buffers put the component axis first, shape (3, N), which is about 2x faster in numpy than (N, 3).
Spatial quantities are in head-relative world coordinates (world minus the sphere centre).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..setup import HighlightSetup
from .camera import Camera
from .scene import Hits, PixelGrid, RenderScene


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
        self.grid = PixelGrid.of(camera, scene.offset, width, height)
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


def columns_at(a: np.ndarray, index: np.ndarray) -> np.ndarray:
    """``a[:, index]`` of a (C, N) array, gathered row by row (numpy's 2-D fancy index is ~4x slower).

    Args:
        a: shape (C, N), any dtype (rows may be strided views: ``part_color.T``); index: shape (n,), int.
    Returns:
        shape (C, n), ``a``'s dtype, a new array.
    """
    index = index.astype(np.intp, copy=False)
    out = np.empty((a.shape[0], len(index)), dtype=a.dtype)
    for row, o in zip(a, out, strict=True):
        np.take(row, index, out=o)
    return out


def set_columns_at(a: np.ndarray, index: np.ndarray, values: np.ndarray) -> None:
    """``a[:, index] = values`` for a (C, N) array, row by row (~4x faster than numpy's 2-D fancy index);
    ``values`` shape (C, n) or (C, 1)."""
    for row, value in zip(a, np.broadcast_to(values, (a.shape[0], len(index))), strict=True):
        row[index] = value


def _rays(fb: FrameBuffers) -> np.ndarray:
    """Unit ray directions, shape (N, 3), float32, world orientation (pixel centres, row 0 at the top);
    the same float32 arithmetic as the kernels' rays (see :class:`.scene.PixelGrid`)."""
    grid = fb.grid
    xs = ((np.arange(fb.width, dtype=np.float32) + 0.5) / fb.width * 2 - 1) * grid.tan_x
    ys = (1 - (np.arange(fb.height, dtype=np.float32) + 0.5) / fb.height * 2) * grid.tan_y
    # forward, right and up are orthonormal, so |f + x r + y u| = sqrt(1 + x^2 + y^2)
    inv = 1.0 / np.sqrt(1.0 + xs[None, :] ** 2 + ys[:, None] ** 2)
    d = np.empty((fb.height, fb.width, 3), dtype=np.float32)
    for k, (f, r, u) in enumerate(zip(grid.forward, grid.right, grid.up, strict=True)):
        d[..., k] = (f + xs[None, :] * r + ys[:, None] * u) * inv
    return d.reshape(-1, 3)


def sphere_cone(fb: FrameBuffers, margin: float) -> np.ndarray:
    """The pixels whose rays pass within ``margin`` pixels (at the image centre, where pixels subtend the widest
    angle) of the highlight sphere's silhouette or inside it: shape (N,), bool. Every ray that meets the sphere
    is among them."""
    rel = fb.camera.eye - fb.setup.sphere.center
    distance = float(np.linalg.norm(rel))
    grid = fb.grid
    pixel = 2.0 * max(float(grid.tan_x) / fb.width, float(grid.tan_y) / fb.height)  # radians, at the centre
    half_angle = np.arcsin(min(1.0, fb.setup.sphere.radius / distance)) + margin * pixel
    if half_angle >= np.pi:
        return np.ones(fb.width * fb.height, dtype=bool)
    return fb.get("rays") @ (-rel / distance).astype(np.float32) >= np.float32(np.cos(half_angle))


def _hits(fb: FrameBuffers):
    """First hits of every pixel's ray; only the rays in the scene's projected rectangle are traced (the
    others cannot hit: a miss costs embree a third of a hit, and the character fills about half of a view's
    rectangle), and with ``fb.sphere_margin`` (pixels) only those near the sphere (:func:`sphere_cone`). The
    rest get embree's miss values (face -1, u = v = 0, t = 1e37)."""
    d = fb.get("rays")
    scene = fb.scene
    if not hasattr(scene.visibility, "first_hits"):  # a backend that makes its own pixel rays (a rasteriser)
        return scene.visibility.view_hits(fb.grid, 0, fb.height)[1]
    rectangle = fb.grid.covered_rectangle(scene.vertices, scene.faces)
    eye = fb.eye.astype(np.float32)
    margin = getattr(fb, "sphere_margin", None)
    if margin is None and (rectangle is None or rectangle == (0, fb.height, 0, fb.width)):
        return scene.visibility.first_hits(np.broadcast_to(eye, d.shape), d)
    n = fb.width * fb.height
    hits = Hits(face=np.full(n, -1, np.int32), u=np.zeros(n, np.float32), v=np.zeros(n, np.float32),
                t=np.full(n, np.float32(1e37)))
    r0, r1, c0, c1 = rectangle if rectangle is not None else (0, fb.height, 0, fb.width)
    if r0 >= r1:
        return hits
    if margin is None:
        inside = np.ascontiguousarray(d.reshape(fb.height, fb.width, 3)[r0:r1, c0:c1].reshape(-1, 3))
        traced = scene.visibility.first_hits(np.broadcast_to(eye, inside.shape), inside)
        for name in ("face", "u", "v", "t"):
            getattr(hits, name).reshape(fb.height, fb.width)[r0:r1, c0:c1] = \
                getattr(traced, name).reshape(r1 - r0, c1 - c0)
        return hits
    near = sphere_cone(fb, margin).reshape(fb.height, fb.width)
    near[:r0], near[r1:], near[:, :c0], near[:, c1:] = False, False, False, False
    at = np.flatnonzero(near)
    traced = scene.visibility.first_hits(np.broadcast_to(eye, (len(at), 3)), d[at])
    for name in ("face", "u", "v", "t"):
        getattr(hits, name)[at] = getattr(traced, name)
    return hits


def _pixels(fb: FrameBuffers) -> dict[str, np.ndarray]:
    """Which pixels show what: ``index`` (hit pixel indices), ``part`` and ``hair`` per hit pixel."""
    hits = fb.get("hits")
    index = np.flatnonzero(hits.face >= 0)
    faces = hits.face[index]
    part = fb.scene.face_part[faces]
    hair = fb.scene.part_is_hair[part]
    return {"index": index, "face": faces, "part": part, "hair": hair}


def _interpolate(fb: FrameBuffers, attribute_t: np.ndarray, faces: np.ndarray, pixel_index: np.ndarray):
    """Barycentric interpolation at hit pixels.

    Args:
        attribute_t: per-vertex attribute transposed, shape (C, V), float32 (component rows are
            gathered one at a time: about 2x faster than gathering (n, 3, C) blocks).
        faces: shape (n,), the face hit at each pixel; pixel_index: shape (n,), the pixels.
    Returns:
        shape (C, n), float32: ``w a0 + u a1 + v a2`` in that order of float32 operations.
    """
    hits = fb.get("hits")
    u = hits.u[pixel_index]
    v = hits.v[pixel_index]
    w = 1 - u - v
    # the corners as three contiguous platform-int index arrays, made once for every component: gathers with
    # int32 or strided (n, 3) columns as indices convert them on each use (this pass was ~40 % faster so)
    at = faces.astype(np.intp, copy=False)
    corners = [np.take(column, at) for column in fb.scene.corners]
    out = np.empty((attribute_t.shape[0], len(faces)), dtype=np.float32)
    term = np.empty(len(faces), dtype=np.float32)
    for k, row in enumerate(attribute_t):
        o = out[k]
        np.multiply(np.take(row, corners[0]), w, out=o)
        np.multiply(np.take(row, corners[1]), u, out=term)
        o += term
        np.multiply(np.take(row, corners[2]), v, out=term)
        o += term
    return out


def _normals(fb: FrameBuffers) -> np.ndarray:
    """Shading normals at hit pixels, shape (3, n_hit), float32, unit, facing the camera."""
    px = fb.get("pixels")
    n = _interpolate(fb, fb.scene.normals_t, px["face"], px["index"])
    d = fb.get("rays")
    idx = px["index"]
    facing = n[0] * d[idx, 0] + n[1] * d[idx, 1] + n[2] * d[idx, 2]
    scale = np.where(facing > 0, np.float32(-1), np.float32(1)) / np.maximum(
        np.sqrt(n[0] ** 2 + n[1] ** 2 + n[2] ** 2), np.float32(1e-20))
    n *= scale
    return n


def _hair_uvs(fb: FrameBuffers) -> np.ndarray:
    """Mask UVs at visible hair pixels, shape (2, n_hair), float32, image convention."""
    px = fb.get("pixels")
    sel = px["hair"]
    return _interpolate(fb, fb.scene.mask_uvs_t, px["face"][sel], px["index"][sel])


def sphere_hit_point(ox, oy, oz, c, dx, dy, dz):
    """First hit of a ray on the unit sphere at the origin: the one definition of the stable intersection.

    The stable form of Haines et al. (Ray Tracing Gems, 2019, ch. 7): the discriminant from the squared
    distance of the centre to the ray line, and the near root as ``c / q``, so grazing rays and distant
    cameras keep their precision. Arithmetic and numpy ufuncs only, so numpy runs it on arrays and numba
    compiles it for scalars inside the per-pixel kernels.

    Args:
        ox, oy, oz: the eye in units of the radius, sphere-centre-relative (outside the sphere), scalars.
        c: ``|o|^2 - 1``, a scalar of the same dtype.
        dx, dy, dz: unit ray direction components, world orientation: arrays of one shape or scalars.
    Returns:
        ``(hit, px, py, pz)``: whether the ray hits, and the hit point, which is the unit outward normal
        (0 where the ray misses).
    """
    b = -(dx * ox + dy * oy + dz * oz)
    qx, qy, qz = ox + b * dx, oy + b * dy, oz + b * dz  # closest point of the ray's line to the centre
    disc = 1.0 - (qx * qx + qy * qy + qz * qz)
    hit = (disc >= 0) & (b > 0)
    q = b + np.sqrt(np.maximum(disc, 0.0))  # >= b > 0 on a hit
    # selections are products with the hit flag (np.where gives numba 0-d arrays, not scalars)
    t = c / np.maximum(q, 1e-30) * hit
    # o + t d lies on the unit sphere to rounding: it is the unit normal already
    return hit, (ox + t * dx) * hit, (oy + t * dy) * hit, (oz + t * dz) * hit


def intersect_sphere(eye: np.ndarray, directions: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """First hits of rays from one eye on a sphere centred at the origin (:func:`sphere_hit_point`).

    Math runs in units of the radius.

    Args:
        eye: shape (3,), float64, sphere-centre-relative world coordinates (outside the sphere).
        directions: shape (N, 3), float32 or float64, unit.
        radius: sphere radius, world units.
    Returns:
        hit: shape (N,), bool; normal: shape (3, N), float32, unit outward normal (0 where missed).
    """
    o = np.asarray(eye, dtype=np.float64) / radius
    # float32 keeps ~1e-6 of the unit discriminant while the eye is within 64 radii; farther, float64
    dtype = np.float32 if float(np.abs(o).max()) < 64 else np.float64
    d = np.asarray(directions, dtype=dtype)
    c = dtype(o @ o - 1.0)
    o = [dtype(v) for v in o]
    hit, px, py, pz = sphere_hit_point(*o, c, d[:, 0], d[:, 1], d[:, 2])
    normal = np.empty((3, len(d)), dtype=np.float32)
    normal[0], normal[1], normal[2] = px, py, pz
    return hit, normal


def _texture_uvs(fb: FrameBuffers) -> dict[str, np.ndarray]:
    """Source UVs at hit pixels of textured parts: ``sel`` (indices into the hit pixels), ``uv`` (2, n)."""
    px = fb.get("pixels")
    sel = np.flatnonzero(fb.scene.part_texture[px["part"]] >= 0)
    uv = _interpolate(fb, fb.scene.texture_uvs_t, px["face"][sel], px["index"][sel]) if len(sel) else np.zeros(
        (2, 0), np.float32)
    return {"sel": sel, "uv": uv}


def _sphere(fb: FrameBuffers) -> dict[str, object]:
    """The highlight sphere seen through the pixels of the visible hair's bounding rectangle.

    Only that rectangle (plus one pixel, for screen-space derivatives) can show the band, so the
    rest of the frame costs nothing. Returns ``rect`` (y0, y1, x0, x1), ``hit`` (h, w) bool and
    ``normal`` (3, h, w) float32 over the rectangle.
    """
    px = fb.get("pixels")
    hair = px["index"][px["hair"]]
    if len(hair) == 0:
        return {"rect": (0, 0, 0, 0), "hit": np.zeros((0, 0), bool), "normal": np.zeros((3, 0, 0), np.float32)}
    ys, xs = np.divmod(hair, fb.width)
    y0, y1 = max(int(ys.min()) - 1, 0), min(int(ys.max()) + 2, fb.height)
    x0, x1 = max(int(xs.min()) - 1, 0), min(int(xs.max()) + 2, fb.width)
    d = fb.get("rays").reshape(fb.height, fb.width, 3)[y0:y1, x0:x1].reshape(-1, 3)
    hit, normal = intersect_sphere(fb.eye, d, fb.setup.sphere.radius)
    h, w = y1 - y0, x1 - x0
    return {"rect": (y0, y1, x0, x1), "hit": hit.reshape(h, w), "normal": normal.reshape(3, h, w)}


PASSES: dict[str, Callable[[FrameBuffers], object]] = {
    "rays": _rays,
    "hits": _hits,
    "pixels": _pixels,
    "normals": _normals,
    "hair_uvs": _hair_uvs,
    "texture_uvs": _texture_uvs,
    "sphere": _sphere,
}

#: Buffers each buffer needs first (so the renderer can list what an effect set will compute).
DEPENDS = {
    "rays": (),
    "hits": ("rays",),
    "pixels": ("hits",),
    "normals": ("pixels", "rays"),
    "hair_uvs": ("pixels",),
    "texture_uvs": ("pixels",),
    "sphere": ("rays", "pixels"),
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
