"""Render-ready geometry and exact primary visibility.

A :class:`RenderScene` is built once per character and setup: all meshes concatenated, in
**head-relative coordinates** (world minus the sphere centre) so that a head 1e6 units from the origin
renders like one at the origin, in float32 for the ray tracer. Visibility backends are chosen at run
time (``backend``): embree (through embreex) where it is installed, else a compiled rasteriser giving the
same hits (ARM, or chosen with ``--backend raster``).
"""

from __future__ import annotations

import math
import os
import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from ..character import Character
from ..errors import DependencyError, InputError, ParameterError
from ..setup import HighlightSetup


@dataclass
class Hits:
    """First hits of a bundle of rays.

    Attributes:
        face: shape (N,), int32, index into the scene's faces, -1 where the ray missed.
        u, v: shape (N,), float32, barycentric weights of corners 1 and 2 (corner 0 has 1 - u - v).
        t: shape (N,), float32, ray distance in head-relative units (directions are unit).
    """

    face: np.ndarray
    u: np.ndarray
    v: np.ndarray
    t: np.ndarray


@dataclass(frozen=True)
class PixelGrid:
    """The primary rays of a view: one pinhole eye and the pixel centres of a width x height image.

    Attributes:
        eye: shape (3,), float64, head-relative world coordinates.
        forward, right, up: shape (3,), float32, unit, world orientation (the camera's H, right and C).
        tan_x, tan_y: float32, half the field of view's tangent across and up the image.
        width, height: image size in samples.
    Pixel (row, col)'s ray is ``normalize(forward + x right + y up)`` with ``x = ((col + 0.5)/width*2 - 1) tan_x``
    and ``y = (1 - (row + 0.5)/height*2) tan_y``, in float32 (:func:`.buffers._rays`).
    """

    eye: np.ndarray
    forward: np.ndarray
    right: np.ndarray
    up: np.ndarray
    tan_x: np.float32
    tan_y: np.float32
    width: int
    height: int

    @classmethod
    def of(cls, camera, offset: np.ndarray, width: int, height: int) -> PixelGrid:
        """The grid of ``camera`` (world space) seen from head-relative coordinates (world minus ``offset``)."""
        tan = math.tan(math.radians(camera.fov_y) / 2)
        return cls(eye=np.asarray(camera.eye - offset, dtype=np.float64), forward=camera.forward.astype(np.float32),
                   right=camera.right.astype(np.float32), up=camera.true_up.astype(np.float32),
                   tan_x=np.float32(tan * (width / height)), tan_y=np.float32(tan), width=width, height=height)

    def covered_rectangle(self, vertices: np.ndarray, faces: np.ndarray) -> tuple[int, int, int, int] | None:
        """The pixel rectangle outside which no ray of this grid can hit the triangles, as (row0, row1, col0,
        col1) (half-open; empty when nothing is in view), or None when some triangle crosses the eye's plane
        (its projection is unbounded: every ray must be traced).

        Args:
            vertices: shape (V, 3), float32, head-relative; faces: shape (F, 3), int.
        A triangle wholly in front of the eye projects inside the triangle of its projected corners, so the
        projected corners' bounds, one pixel wider for rounding, hold every pixel centre whose ray can hit it
        (the rule of ``kernels.covered_tiles``, for one rectangle instead of tiles, in numpy).
        """
        axes = np.stack([self.forward, self.right, self.up]).astype(np.float64)
        rel = (vertices - self.eye) @ axes.T  # (V, 3): depth along forward, then across and up
        depth = rel[:, 0]
        if depth.min() <= 0:  # some corner at or behind the eye: keep only triangles wholly in front
            behind = depth[faces] <= 0
            if np.any(behind.any(axis=1) & ~behind.all(axis=1)):
                return None
            used = faces[~behind.any(axis=1)].ravel()
            if len(used) == 0:
                return 0, 0, 0, 0
            rel, depth = rel[used], depth[used]
        cols = ((rel[:, 1] / (depth * float(self.tan_x)) + 1.0) * 0.5 * self.width - 0.5)
        rows = ((1.0 - rel[:, 2] / (depth * float(self.tan_y))) * 0.5 * self.height - 0.5)
        col0 = min(max(math.floor(cols.min() - 1.0), 0), self.width)
        col1 = min(max(math.ceil(cols.max() + 1.0) + 1, 0), self.width)
        row0 = min(max(math.floor(rows.min() - 1.0), 0), self.height)
        row1 = min(max(math.ceil(rows.max() + 1.0) + 1, 0), self.height)
        if col0 >= col1 or row0 >= row1:
            return 0, 0, 0, 0
        return row0, row1, col0, col1


_WORKERS = max(1, min(4, os.cpu_count() or 1))
#: the fewest rays worth a thread of their own: a validator's 192^2 view (37k rays) stays on one (splitting it
#: measured no faster in the sweep on 2 cores), a 512^2 preview is split
RAYS_PER_THREAD = 32768
_POOL: ThreadPoolExecutor | None = None
_POOL_LOCK = threading.Lock()


#: the most meshes a render scene holds (its per-face part index is int16); characters have a few dozen
MAX_PARTS = 32767
#: the visibility structures of the last scenes built, oldest first (see :func:`visibility_for`)
_VISIBILITY: list = []
#: how many are kept: one, the character being worked on (a long-lived worker holds no more than its last BVH)
_VISIBILITY_KEPT = 1
_VISIBILITY_LOCK = threading.Lock()


def _forget_pool() -> None:
    """In a forked child: the parent's pool object came along without its threads; the child makes its own.
    The kept BVH is dropped too, so that a child's scenes are all its own (none shared with the parent's)."""
    global _POOL, _POOL_LOCK, _VISIBILITY_LOCK
    _POOL, _POOL_LOCK = None, threading.Lock()  # a lock another thread held at the fork would never open
    _VISIBILITY.clear()
    _VISIBILITY_LOCK = threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool)


def _pool() -> ThreadPoolExecutor:
    """The process's ray and row-band threads, made on first use (views rendered side by side share it)."""
    global _POOL
    with _POOL_LOCK:
        if _POOL is None:
            _POOL = ThreadPoolExecutor(max_workers=_WORKERS, thread_name_prefix="kirikomi-embree")
        return _POOL


def side_by_side(work, items: list) -> Iterator:
    """``work(item)`` for each of ``items``, two at a time where the machine has a second core, the results in the
    items' order (a generator: each is yielded as soon as it and those before it are done; leaving early cancels
    the rest). Views are independent and numpy and embree release the GIL for much of one, so two views side by
    side take 15-20 % less wall time on 2 cores (the previews, the validator's sweep), with the same results."""
    if len(items) < 2 or _WORKERS < 2:
        yield from map(work, items)
        return
    with ThreadPoolExecutor(max_workers=2, thread_name_prefix="kirikomi-view") as pool:
        futures = [pool.submit(work, item) for item in items]
        try:
            for future in futures:
                yield future.result()
        finally:
            for future in futures:
                future.cancel()


class EmbreeVisibility:
    """Exact ray-triangle first hits with Intel Embree (embreex, called directly)."""

    name = "embree"

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        try:
            from embreex import mesh_construction, rtcore_scene
        except ImportError as exc:
            raise DependencyError("the reference renderer needs embreex for ray casting: pip install embreex "
                                  "(x86_64 wheels on PyPI)") from exc
        self._scene = rtcore_scene.EmbreeScene()
        # copies of its own, kept: embree reads the arrays in place, and scenes of equal triangles share this
        self._vertices = np.array(vertices, dtype=np.float32, order="C")
        self._faces = np.array(faces, dtype=np.int32, order="C")
        self._mesh = mesh_construction.TriangleMesh(self._scene, self._vertices, self._faces)
        # embreex commits the scene (builds the BVH) on its first query; embree forbids a commit from two user
        # threads at once, or beside a query, which is what the first bundle split over the pool would do:
        # one ray on this thread commits it before any thread can trace
        one = np.zeros((1, 3), dtype=np.float32)
        one[0, 2] = 1.0
        self._scene.run(np.zeros((1, 3), dtype=np.float32), one, output=1)

    def first_hits(self, origins: np.ndarray, directions: np.ndarray, threads: int | None = None) -> Hits:
        """Args: origins, directions: shape (N, 3), float32, head-relative; directions unit.

        Bundles of more than :data:`RAYS_PER_THREAD` rays are split over ``threads`` (default: the machine's
        cores, at most 4): embreex releases the GIL while embree traces, so threads run in parallel (2 cores:
        1.3-1.9x on 512^2, by how independent the machine's two cores are).
        """
        origins = np.asarray(origins, dtype=np.float32)
        if origins.ndim == 2 and origins.strides[0] == 0:  # one eye for every ray: a stride-0 view, no copy
            eye = np.ascontiguousarray(origins[:1])
            origins = np.lib.stride_tricks.as_strided(eye, shape=origins.shape, strides=(0, 4), writeable=True)
        else:
            origins = np.ascontiguousarray(origins)
        directions = np.ascontiguousarray(directions, dtype=np.float32)
        n = len(directions)
        workers = min(threads or _WORKERS, _WORKERS, max(1, n // RAYS_PER_THREAD))
        if workers == 1:
            out = self._scene.run(origins, directions, output=1)
            return Hits(face=out["primID"], u=out["u"], v=out["v"], t=out["tfar"])
        bounds = np.linspace(0, n, workers + 1).astype(int)
        chunks = list(_pool().map(lambda ab: self._scene.run(origins[ab[0]:ab[1]], directions[ab[0]:ab[1]],
                                                             output=1), zip(bounds[:-1], bounds[1:], strict=True)))
        return Hits(**{k: np.concatenate([c[key] for c in chunks])
                       for k, key in (("face", "primID"), ("u", "u"), ("v", "v"), ("t", "tfar"))})

    def view_hits(self, grid: PixelGrid, row0: int, row1: int, tiles: np.ndarray | None = None,
                  tile: int = 8) -> tuple[np.ndarray, Hits]:
        """First hits of the rays through the pixel centres of rows [row0, row1) of ``grid``, on this thread.

        Only rays in ``tiles`` (see ``kernels.covered_tiles``; None = all) are traced: the others cannot hit.
        The rays are made by a compiled kernel straight into embree's input; every ray shares one origin (a
        stride-0 view, no copy). Returns (pixel index within the rows of each traced ray, ascending; hits).
        """
        from . import kernels

        n = (row1 - row0) * grid.width
        directions = np.empty((n, 3), dtype=np.float32)
        if tiles is None:
            kernels.primary_rays(row0, row1, grid.width, grid.height, grid.tan_x, grid.tan_y, grid.forward,
                                 grid.right, grid.up, directions)
            local = np.arange(n)
        else:
            local = np.empty(n, dtype=np.int64)
            n = kernels.tile_rays(row0, row1, grid.width, grid.height, grid.tan_x, grid.tan_y, grid.forward,
                                  grid.right, grid.up, tiles, tile, directions, local)
            directions, local = directions[:n], local[:n]
        eye = grid.eye.astype(np.float32).reshape(1, 3)
        origins = np.lib.stride_tricks.as_strided(eye, shape=directions.shape, strides=(0, 4), writeable=True)
        out = self._scene.run(origins, directions, output=1)
        return local, Hits(face=out["primID"], u=out["u"], v=out["v"], t=out["tfar"])


class RasterVisibility:
    """Exact first hits without embree: a compiled rasteriser (``kernels.raster_rows``) tests every pixel in
    each triangle's projected bounds with the exact ray-triangle intersection. The same hits as embree up to
    rounding at shared edges; its cost grows with triangles and their screen area (see ``bench render``)."""

    name = "raster"

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        from .renderer import compiled_kernels

        if compiled_kernels() is None:
            raise DependencyError("the rasteriser visibility backend needs numba: pip install numba")
        self._vertices = np.array(vertices, dtype=np.float32, order="C")  # its own: scenes may share it
        self._faces = np.array(faces, dtype=np.int32, order="C")

    def view_hits(self, grid: PixelGrid, row0: int, row1: int, tiles: np.ndarray | None = None,
                  tile: int = 8) -> tuple[np.ndarray, Hits]:
        """First hits of the pixel-centre rays of rows [row0, row1) (every pixel; ``tiles`` is not needed)."""
        from . import kernels

        n = (row1 - row0) * grid.width
        hits = Hits(face=np.empty(n, np.int32), u=np.empty(n, np.float32), v=np.empty(n, np.float32),
                    t=np.empty(n, np.float32))
        kernels.raster_rows(self._vertices, self._faces, grid.eye, row0, row1, grid.width, grid.height, grid.tan_x,
                            grid.tan_y, grid.forward, grid.right, grid.up, np.empty((n, 3), np.float32), hits.face,
                            hits.u, hits.v, hits.t)
        return np.arange(n), hits


#: visibility backends by name; ``auto`` is embree where it can be imported, else the rasteriser
BACKENDS = ("auto", "embree", "raster")


def visibility_for(backend: str, vertices: np.ndarray, faces: np.ndarray):
    """The visibility structure of ``backend`` ("embree" or "raster") for this geometry, shared with the last
    scene built when its triangles are the same: ``process`` renders the placement check and then the previews of
    one character, whose BVH was built twice (~15 ms each at 20k triangles).

    The kept structure holds copies of its arrays, so equal geometry is found by comparing with them (a memory
    compare, faster than hashing the bytes, and exact); changed geometry (another pose, another character)
    builds anew and replaces it (:data:`_VISIBILITY_KEPT`). A build runs outside the lock (two threads' builds
    of different characters do not wait for each other).

    Args:
        vertices: shape (V, 3), float32, head-relative; faces: shape (F, 3), int32, C-contiguous (the structure
            keeps copies of its own: a scene that shares it cannot change its triangles under another).
    """
    def same(kept) -> bool:
        return (kept.name == backend and np.array_equal(kept._vertices, vertices)
                and np.array_equal(kept._faces, faces))

    with _VISIBILITY_LOCK:
        found = next((kept for kept in _VISIBILITY if same(kept)), None)
    if found is None:
        built = (EmbreeVisibility if backend == "embree" else RasterVisibility)(vertices, faces)
        with _VISIBILITY_LOCK:
            found = next((kept for kept in _VISIBILITY if same(kept)), None)  # another thread's build wins
            if found is None:
                found = built
                _VISIBILITY.append(built)
                del _VISIBILITY[:-_VISIBILITY_KEPT]  # oldest first
    return found


def embree_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("embreex") is not None


class RenderScene:
    """Concatenated geometry of a character, ready for visibility and shading.

    Attributes:
        offset: shape (3,), float64, world position of the head-relative origin (the sphere centre).
        vertices: shape (V, 3), float32, head-relative.
        faces: shape (F, 3), int32, into ``vertices``; corners: the same transposed, shape (3, F), intp.
        face_part: shape (F,), int16, part index of each face.
        normals_t: shape (3, V), float32, unit vertex normals (transposed for fast gathers).
        part_color: shape (P, 3), float32, linear base colour per part.
        part_is_hair: shape (P,), bool.
        hair_slot: shape (P,), int16, index into ``setup.hair`` or -1.
        mask_uvs_t: shape (2, V), float32, mask UVs (image convention) on hair vertices, 0 elsewhere.
        textures: base colour textures, each (H, W, 3) float32 linear; part_texture: shape (P,), int16,
            index into ``textures`` or -1; texture_uvs_t: shape (2, V), float32, the source UVs.
    """

    def __init__(self, character: Character, setup: HighlightSetup, backend: str = "auto"):
        self.offset = setup.sphere.center.copy()
        hair_slots = {h.part: k for k, h in enumerate(setup.hair)}
        verts, faces, face_part, normals, uvs, tex_uvs = [], [], [], [], [], []
        colors, is_hair, slot, tex_index = [], [], [], []
        textures: list[np.ndarray] = []
        texture_of_material: dict[int, int] = {}  # id of a decoded texture -> its slot
        base = 0
        drawn = sum(1 for part in character.parts if len(part.faces))
        if drawn > MAX_PARTS:  # per-face part indices are int16 (the kernels' cached signatures)
            raise InputError(f"{character.source}: {drawn} meshes with triangles; the renderer draws at most "
                             f"{MAX_PARTS} (merge meshes that share a material)")
        for part in character.parts:
            if len(part.faces) == 0:
                continue
            if not np.all(np.isfinite(part.vertices)):
                raise InputError(f"{character.source}: mesh '{part.path}' has NaN or infinite vertex positions")
            verts.append((part.vertices - self.offset).astype(np.float32))
            faces.append((part.faces + base).astype(np.int32))
            face_part.append(np.full(len(part.faces), len(colors), dtype=np.int16))
            normals.append(part.vertex_normals().astype(np.float32))
            k = hair_slots.get(part.name, -1)
            uv = setup.hair[k].uvs if k >= 0 else None
            uvs.append(uv.astype(np.float32) if uv is not None else np.zeros((len(part.vertices), 2), np.float32))
            material = character.materials[part.material] if 0 <= part.material < len(character.materials) else None
            colors.append(material.base_color if material else (0.8, 0.8, 0.8))
            t = -1
            if material is not None and material.texture is not None and part.uvs is not None:
                # by the image itself: materials sharing one decoded texture share its slot (and its packing)
                t = texture_of_material.setdefault(id(material.texture), len(textures))
                if t == len(textures):
                    textures.append(material.texture)
            tex_index.append(t)
            tex_uvs.append(part.uvs.astype(np.float32) if t >= 0 else np.zeros((len(part.vertices), 2), np.float32))
            is_hair.append(k >= 0)
            slot.append(k)
            base += len(part.vertices)
        if not verts:
            raise InputError(f"{character.source}: nothing to render (no triangles)")
        self.vertices = np.concatenate(verts)
        self.faces = np.concatenate(faces)
        # each face's three vertex indices as contiguous rows of platform ints, for the buffers' gathers
        self.corners = np.ascontiguousarray(self.faces.T, dtype=np.intp)
        self.face_part = np.concatenate(face_part)
        self.normals_t = np.ascontiguousarray(np.concatenate(normals).T)
        self.mask_uvs_t = np.ascontiguousarray(np.concatenate(uvs).T)
        self.texture_uvs_t = np.ascontiguousarray(np.concatenate(tex_uvs).T)
        self.textures = textures
        self.part_texture = np.asarray(tex_index, dtype=np.int16)
        self.part_color = np.asarray(colors, dtype=np.float32)
        self.part_is_hair = np.asarray(is_hair, dtype=bool)
        self.hair_slot = np.asarray(slot, dtype=np.int16)
        self.face_is_hair = self.part_is_hair[self.face_part]
        self.masks = [h.mask for h in setup.hair]
        if backend not in BACKENDS:
            raise ParameterError(f"unknown visibility backend '{backend}'; choose one of {', '.join(BACKENDS)}")
        if backend == "auto":
            backend = "embree" if embree_available() else "raster"
        self.visibility = visibility_for(backend, self.vertices, self.faces)

    def packed_textures(self):
        """The base colour textures packed for the compiled kernel (see ``kernels.pack_images``), once."""
        if getattr(self, "_packed_textures", None) is None:
            from .kernels import pack_images

            self._packed_textures = pack_images(self.textures, 3)
        return self._packed_textures

    def packed_masks(self):
        """The hair masks (one per ``setup.hair`` slot) packed for the compiled kernel, once."""
        if getattr(self, "_packed_masks", None) is None:
            from .kernels import pack_images

            self._packed_masks = pack_images(self.masks, 1)
        return self._packed_masks

    def covered_tiles(self, grid: PixelGrid, tile: int = 8) -> np.ndarray | None:
        """The screen tiles of ``grid`` whose rays may hit the scene ((rows, cols) bool), or None when every
        ray must be traced (a triangle crosses the eye's plane). Costs one pass over the vertices and faces."""
        from .kernels import covered_tiles

        tiles = np.zeros((-(-grid.height // tile), -(-grid.width // tile)), dtype=bool)
        ok = covered_tiles(self.vertices, self.faces, grid.eye, grid.forward, grid.right, grid.up, float(grid.tan_x),
                           float(grid.tan_y), grid.width, grid.height, tile, tiles)
        return tiles if ok else None

    @property
    def face_count(self) -> int:
        return len(self.faces)
