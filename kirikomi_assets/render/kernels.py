"""Compiled per-pixel kernels (numba): primary rays, and a whole composited view in one pass over the pixels.

The numpy passes of :mod:`.buffers` and :mod:`.effects` make a dozen full-image temporaries per view; these
kernels visit each pixel once and keep everything in registers, which is about 10x faster (DESIGN.md). They
compute nothing of their own: the band (:func:`~kirikomi_assets.highlight.band_offset_and_half_width`), the
sphere (:func:`.buffers.sphere_hit_point`) and the band's anti-aliased edge (:func:`.effects.pixel_fwidth`,
:func:`.effects.slab_fraction`) are the very functions numpy runs, compiled here for scalars.

Importing this module imports numba, which costs a few hundred ms: it is imported only when rendering
pays for it (``renderer.kernels_for``). Kernels are compiled once and cached on disk
(``cache=True``) in ``$KIRIKOMI_CACHE/numba-<hash of the sources>``, so that editing any of the compiled
files invalidates the cache (numba alone only watches this file).

Every kernel releases the GIL (``nogil``): the renderer runs row bands of one view on several threads.
"""

from __future__ import annotations

import hashlib
import os
import threading
from pathlib import Path

_HERE = Path(__file__).resolve().parent
#: the files whose functions are compiled into the kernels (their content keys the on-disk cache)
_SOURCES = (_HERE / "kernels.py", _HERE / "buffers.py", _HERE / "effects.py", _HERE.parent / "highlight.py")


def _cache_dir() -> str | None:
    """Where the compiled kernels are cached, or None where that folder cannot be made (numba then uses its
    own places: beside this file, or the user's cache)."""
    from ..masks import default_cache_dir

    digest = hashlib.sha256(b"".join(p.read_bytes() for p in _SOURCES)).hexdigest()[:16]
    path = default_cache_dir() / f"numba-{digest}"
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    return str(path) if os.access(path, os.W_OK) else None


if "numba" not in __import__("sys").modules and "NUMBA_CACHE_DIR" not in os.environ:
    # read by numba when it is imported; a caller that set it (or imported numba first) keeps its own
    _where = _cache_dir()
    if _where:
        os.environ["NUMBA_CACHE_DIR"] = _where

import numba  # noqa: E402
import numpy as np  # noqa: E402

from ..highlight import band_offset_and_half_width  # noqa: E402
from .buffers import sphere_hit_point  # noqa: E402
from .effects import pixel_fwidth, slab_fraction  # noqa: E402

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")
# the shared scalar functions, compiled into the kernels that call them
_band = numba.njit(error_model="numpy")(band_offset_and_half_width)
_sphere = numba.njit(error_model="numpy")(sphere_hit_point)
_fwidth = numba.njit(error_model="numpy")(pixel_fwidth)
_slab = numba.njit(error_model="numpy")(slab_fraction)

F32 = np.float32


# Helpers take scalars only: an array argument costs an atomic reference count per call, which at a few
# calls per pixel costs more than the pixel's arithmetic.
@numba.njit(error_model="numpy")
def _pixel_direction(row, col, width, height, tan_x, tan_y, f0, f1, f2, r0, r1, r2, u0, u1, u2):
    """The unit ray through a pixel centre, float32, exactly as :func:`.buffers._rays` computes it."""
    y = (F32(1) - (F32(row) + F32(0.5)) / F32(height) * F32(2)) * tan_y
    x = ((F32(col) + F32(0.5)) / F32(width) * F32(2) - F32(1)) * tan_x
    inv = F32(1) / np.sqrt(F32(1) + x * x + y * y)
    return (f0 + x * r0 + y * u0) * inv, (f1 + x * r1 + y * u1) * inv, (f2 + x * r2 + y * u2) * inv


@_jit
def primary_rays(row0, row1, width, height, tan_x, tan_y, fwd, right, up, out):
    """Unit rays through the pixel centres of rows [row0, row1) into ``out`` ((row1-row0)*width, 3) float32."""
    f0, f1, f2, r0, r1, r2, u0, u1, u2 = fwd[0], fwd[1], fwd[2], right[0], right[1], right[2], up[0], up[1], up[2]
    k = 0
    for row in range(row0, row1):
        for col in range(width):
            out[k, 0], out[k, 1], out[k, 2] = _pixel_direction(row, col, width, height, tan_x, tan_y, f0, f1, f2,
                                                               r0, r1, r2, u0, u1, u2)
            k += 1


@_jit
def covered_tiles(vertices, faces, eye, fwd, right, up, tan_x, tan_y, width, height, tile, tiles):
    """Mark the screen tiles that some triangle's projected bounds touch: only their pixels' rays can hit.

    Args:
        vertices: (V, 3) float32, head-relative; faces: (F, 3) int32.
        eye: (3,) float64, head-relative; fwd, right, up: (3,) float32; tan_x, tan_y: the camera (PixelGrid).
        tile: tile size in pixels; tiles: (ceil(height/tile), ceil(width/tile)) bool, all False on entry.
    Returns:
        False when a triangle crosses the eye's plane (its projection is unbounded: trace every ray).
    A triangle wholly in front of the eye projects inside the triangle of its projected corners, so its bounds
    (one pixel wider, for rounding) hold every pixel centre whose ray can hit it.
    """
    count = vertices.shape[0]
    px = np.empty(count)
    py = np.empty(count)
    pz = np.empty(count)
    for i in range(count):
        rx, ry, rz = vertices[i, 0] - eye[0], vertices[i, 1] - eye[1], vertices[i, 2] - eye[2]
        z = rx * fwd[0] + ry * fwd[1] + rz * fwd[2]
        pz[i] = z
        if z > 0:
            px[i] = ((rx * right[0] + ry * right[1] + rz * right[2]) / (z * tan_x) + 1.0) * 0.5 * width - 0.5
            py[i] = (1.0 - (rx * up[0] + ry * up[1] + rz * up[2]) / (z * tan_y)) * 0.5 * height - 0.5
    rows, cols = tiles.shape
    for t in range(faces.shape[0]):
        a, b, c = faces[t, 0], faces[t, 1], faces[t, 2]
        za, zb, zc = pz[a], pz[b], pz[c]
        if za <= 0 and zb <= 0 and zc <= 0:
            continue  # behind the eye: every ray goes forward
        if za <= 0 or zb <= 0 or zc <= 0:
            return False
        x0 = min(px[a], px[b], px[c]) - 1.0
        x1 = max(px[a], px[b], px[c]) + 1.0
        y0 = min(py[a], py[b], py[c]) - 1.0
        y1 = max(py[a], py[b], py[c]) + 1.0
        if x1 < 0 or y1 < 0 or x0 > width - 1 or y0 > height - 1:
            continue
        tx0, tx1 = int(max(x0, 0.0)) // tile, int(min(x1, width - 1.0)) // tile
        ty0, ty1 = int(max(y0, 0.0)) // tile, int(min(y1, height - 1.0)) // tile
        for ty in range(ty0, min(ty1, rows - 1) + 1):
            for tx in range(tx0, min(tx1, cols - 1) + 1):
                tiles[ty, tx] = True
    return True


@_jit
def tile_rays(row0, row1, width, height, tan_x, tan_y, fwd, right, up, tiles, tile, out, local):
    """Rays through the pixel centres of rows [row0, row1) that lie in marked tiles (:func:`covered_tiles`):
    directions into ``out`` (n, 3) float32 and each ray's pixel index within the rows into ``local`` (n,),
    in row-major order. Returns how many."""
    f0, f1, f2, r0, r1, r2, u0, u1, u2 = fwd[0], fwd[1], fwd[2], right[0], right[1], right[2], up[0], up[1], up[2]
    k = 0
    for row in range(row0, row1):
        for col in range(width):
            if tiles[row // tile, col // tile]:
                out[k, 0], out[k, 1], out[k, 2] = _pixel_direction(row, col, width, height, tan_x, tan_y, f0, f1,
                                                                   f2, r0, r1, r2, u0, u1, u2)
                local[k] = (row - row0) * width + col
                k += 1
    return k


@_jit
def raster_rows(vertices, faces, eye, row0, row1, width, height, tan_x, tan_y, fwd, right, up, rays,
                face, bu, bv, bt):
    """First hits of the pixel-centre rays of rows [row0, row1) by rasterising the triangles: each triangle's
    projected bounds are scanned and every pixel in them is tested with the exact ray-triangle intersection
    (Moller-Trumbore in float64, both sides, like embree), keeping the nearest. The fallback where embree
    is not there.

    Args:
        vertices: (V, 3) float32, head-relative; faces: (F, 3) int32; eye: (3,) float64, head-relative.
        rays: ((row1 - row0) * width, 3) float32, filled here (:func:`primary_rays`).
        face, bu, bv, bt: (n,) outputs: face index (-1 = miss), barycentrics of corners 1 and 2, distance.
    """
    primary_rays(row0, row1, width, height, tan_x, tan_y, fwd, right, up, rays)
    for k in range(face.shape[0]):
        face[k] = -1
        bt[k] = np.float32(1e37)
        bu[k] = 0.0
        bv[k] = 0.0
    ex, ey, ez = eye[0], eye[1], eye[2]
    for tri in range(faces.shape[0]):
        a, b, c = faces[tri, 0], faces[tri, 1], faces[tri, 2]
        ax, ay, az = vertices[a, 0] - ex, vertices[a, 1] - ey, vertices[a, 2] - ez
        bx, by, bz = vertices[b, 0] - ex, vertices[b, 1] - ey, vertices[b, 2] - ez
        cx, cy, cz = vertices[c, 0] - ex, vertices[c, 1] - ey, vertices[c, 2] - ez
        za = ax * fwd[0] + ay * fwd[1] + az * fwd[2]
        zb = bx * fwd[0] + by * fwd[1] + bz * fwd[2]
        zc = cx * fwd[0] + cy * fwd[1] + cz * fwd[2]
        if za <= 0 and zb <= 0 and zc <= 0:
            continue
        col0, col1, r0, r1 = 0, width - 1, row0, row1 - 1
        if za > 0 and zb > 0 and zc > 0:  # wholly in front: its projection bounds its pixels (one wider)
            xa = ((ax * right[0] + ay * right[1] + az * right[2]) / (za * tan_x) + 1.0) * 0.5 * width - 0.5
            xb = ((bx * right[0] + by * right[1] + bz * right[2]) / (zb * tan_x) + 1.0) * 0.5 * width - 0.5
            xc = ((cx * right[0] + cy * right[1] + cz * right[2]) / (zc * tan_x) + 1.0) * 0.5 * width - 0.5
            ya = (1.0 - (ax * up[0] + ay * up[1] + az * up[2]) / (za * tan_y)) * 0.5 * height - 0.5
            yb = (1.0 - (bx * up[0] + by * up[1] + bz * up[2]) / (zb * tan_y)) * 0.5 * height - 0.5
            yc = (1.0 - (cx * up[0] + cy * up[1] + cz * up[2]) / (zc * tan_y)) * 0.5 * height - 0.5
            x0, x1 = min(xa, xb, xc) - 1.0, max(xa, xb, xc) + 1.0
            y0, y1 = min(ya, yb, yc) - 1.0, max(ya, yb, yc) + 1.0
            if x1 < 0 or y1 < row0 or x0 > width - 1 or y0 > row1 - 1:
                continue
            col0, col1 = int(max(x0, 0.0)), int(min(x1, width - 1.0))
            r0, r1 = int(max(y0, float(row0))), int(min(y1, row1 - 1.0))
        e1x, e1y, e1z = bx - ax, by - ay, bz - az
        e2x, e2y, e2z = cx - ax, cy - ay, cz - az
        sx, sy, sz = -ax, -ay, -az  # the eye relative to corner 0
        qx, qy, qz = sy * e1z - sz * e1y, sz * e1x - sx * e1z, sx * e1y - sy * e1x  # s x e1
        for row in range(r0, r1 + 1):
            for col in range(col0, col1 + 1):
                k = (row - row0) * width + col
                dx, dy, dz = np.float64(rays[k, 0]), np.float64(rays[k, 1]), np.float64(rays[k, 2])
                px, py, pz = dy * e2z - dz * e2y, dz * e2x - dx * e2z, dx * e2y - dy * e2x  # d x e2
                det = e1x * px + e1y * py + e1z * pz
                if det == 0.0:
                    continue
                inv = 1.0 / det
                u = (sx * px + sy * py + sz * pz) * inv
                if u < 0.0 or u > 1.0:
                    continue
                v = (dx * qx + dy * qy + dz * qz) * inv
                if v < 0.0 or u + v > 1.0:
                    continue
                t = (e2x * qx + e2y * qy + e2z * qz) * inv
                if t > 0.0 and t < bt[k]:
                    face[k], bu[k], bv[k], bt[k] = tri, u, v, t


@numba.njit(error_model="numpy")
def _texel(offset, h, w, channels, u, v):
    """Index of the nearest texel with repeat wrap (as :func:`~kirikomi_assets.geometry.sample_nearest`) in a
    packed image (:func:`pack_images`), channel 0; -1 where the slot has no image (h == 0)."""
    if h == 0:
        return -1
    x = min(max(int(np.floor((u - np.floor(u)) * w)), 0), w - 1)
    y = min(max(int(np.floor((v - np.floor(v)) * h)), 0), h - 1)
    return offset + (y * w + x) * channels


@numba.njit(error_model="numpy")
def _band_x(row, col, width, height, tan_x, tan_y, f0, f1, f2, r0, r1, r2, u0, u1, u2, o0, o1, o2, c,
            a0, a1, a2, c0, c1, c2, centre, m_plus_cut, half_width_max):
    """``(x, half_width)`` of the band at a pixel's sphere point; x is NaN where the ray misses the sphere
    or the pixel is off the image (as the numpy passes mark it)."""
    if row < 0 or row >= height or col < 0 or col >= width:
        return np.nan, 0.0
    dx, dy, dz = _pixel_direction(row, col, width, height, tan_x, tan_y, f0, f1, f2, r0, r1, r2, u0, u1, u2)
    hit, nx, ny, nz = _sphere(o0, o1, o2, c, np.float64(dx), np.float64(dy), np.float64(dz))
    if not hit:
        return np.nan, 0.0
    # the numpy pass keeps sphere normals in float32: so do we, for the same band
    return _band(np.float64(F32(nx)), np.float64(F32(ny)), np.float64(F32(nz)), a0, a1, a2, c0, c1, c2, centre,
                 m_plus_cut, half_width_max)


#: the four neighbours of the anti-aliased edge, and the pixel itself: row and column offsets
_DR = (0, 0, 0, -1, 1)
_DC = (0, -1, 1, 0, 0)


@_jit
def shade_rows(row0, row1, width, height, tan_x, tan_y, fwd, right, up, local, face, bu, bv,
               faces, face_part, part_color, part_is_hair, hair_slot, part_texture,
               normals_t, texture_uvs_t, mask_uvs_t,
               tex_data, tex_offset, tex_h, tex_w,
               mask_data, mask_offset, mask_h, mask_w,
               baked_data, baked_offset, baked_h, baked_w,
               use_base, use_highlight, use_mask, use_baked, hard_edge,
               light, o, c, band, band_color, opacity, background,
               color, highlight, hair):
    """The whole composite of rows [row0, row1) of a view, one pixel at a time.

    Does what the effects ``base``, ``highlight``, ``mask`` and ``baked`` do through the numpy passes,
    for the flags set, and the renderer's composite.

    Args:
        row0, row1, width, height: the rows, and the image size in samples.
        tan_x, tan_y, fwd, right, up: the camera (float32 scalars and (3,) float32 vectors, world orientation).
        local, face, bu, bv: the traced rays' pixels within the rows (ascending) and their first hits, (n,)
            (face -1 = miss; barycentrics of corners 1 and 2); pixels not listed missed.
        faces ... mask_uvs_t: the :class:`~.scene.RenderScene` arrays.
        tex_*, mask_*, baked_*: packed images (:func:`pack_images`): base colour textures (RGB), masks
            per hair slot, baked RGBA per hair slot (alpha used).
        light: (3,) float32 key light; o: (3,) float64 eye in sphere radii, sphere-centre-relative;
            c: ``|o|^2 - 1``; band: (9,) float64 ``A, F, f, m + n, e/2``.
        band_color, background: (3,) float32 linear; opacity: float.
        color (3, N), highlight (N,), hair (N,): float32 outputs, written at the rows' pixels.
    """
    f0, f1, f2, r0, r1, r2, u0, u1, u2 = fwd[0], fwd[1], fwd[2], right[0], right[1], right[2], up[0], up[1], up[2]
    l0, l1, l2 = light[0], light[1], light[2]
    o0, o1, o2 = o[0], o[1], o[2]
    a0, a1, a2, c0, c1, c2, centre, m_plus_cut, half_max = (band[0], band[1], band[2], band[3], band[4], band[5],
                                                           band[6], band[7], band[8])
    opacity32 = F32(opacity)
    # the band at the rows above, at and below the current one, filled as the edge filter asks for it: a ring
    # of three rows (row r in slot r % 3), each value tagged with its row, so nothing is cleared as rows go by
    rows_x = np.empty((3, width))
    rows_hw = np.empty((3, width))
    rows_tag = np.full((3, width), -2, np.int64)
    near = np.empty(5)
    traced = 0
    for row in range(row0, row1):
        for col in range(width):
            k = (row - row0) * width + col
            pixel = row * width + col
            f = -1
            if traced < local.shape[0] and local[traced] == k:
                f = face[traced]
                u, v = bu[traced], bv[traced]
                traced += 1
            if f < 0:
                color[0, pixel], color[1, pixel], color[2, pixel] = background[0], background[1], background[2]
                highlight[pixel] = 0.0
                hair[pixel] = 0.0
                continue
            part = face_part[f]
            w = F32(1) - u - v
            i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
            r, g, b = part_color[part, 0], part_color[part, 1], part_color[part, 2]
            if use_base:
                d0, d1, d2 = _pixel_direction(row, col, width, height, tan_x, tan_y, f0, f1, f2, r0, r1, r2,
                                              u0, u1, u2)
                nx = normals_t[0, i0] * w + normals_t[0, i1] * u + normals_t[0, i2] * v
                ny = normals_t[1, i0] * w + normals_t[1, i1] * u + normals_t[1, i2] * v
                nz = normals_t[2, i0] * w + normals_t[2, i1] * u + normals_t[2, i2] * v
                facing = nx * d0 + ny * d1 + nz * d2
                scale = (F32(-1) if facing > 0 else F32(1)) / max(np.sqrt(nx * nx + ny * ny + nz * nz), F32(1e-20))
                nx, ny, nz = nx * scale, ny * scale, nz * scale
                ndl = l0 * nx + l1 * ny + l2 * nz
                tone = F32(1.0) if ndl > F32(0.1) else F32(0.62)
                rim = min(max(F32(1.0) + (f0 * nx + f1 * ny + f2 * nz), F32(0)), F32(1))
                rim = rim * rim * rim * rim * F32(0.12)
                t = part_texture[part]
                if t >= 0:
                    tu = texture_uvs_t[0, i0] * w + texture_uvs_t[0, i1] * u + texture_uvs_t[0, i2] * v
                    tv = texture_uvs_t[1, i0] * w + texture_uvs_t[1, i1] * u + texture_uvs_t[1, i2] * v
                    at = _texel(tex_offset[t], tex_h[t], tex_w[t], 3, tu, tv)
                    if at >= 0:
                        r, g, b = r * tex_data[at], g * tex_data[at + 1], b * tex_data[at + 2]
                r, g, b = r * tone + rim, g * tone + rim, b * tone + rim
            cover = F32(0)
            if part_is_hair[part]:
                hair[pixel] = 1.0
                slot = hair_slot[part]
                if use_highlight or use_baked:
                    mu = mask_uvs_t[0, i0] * w + mask_uvs_t[0, i1] * u + mask_uvs_t[0, i2] * v
                    mv = mask_uvs_t[1, i0] * w + mask_uvs_t[1, i1] * u + mask_uvs_t[1, i2] * v
                    if use_highlight:
                        if hard_edge:
                            x, hw = _band_x(row, col, width, height, tan_x, tan_y, f0, f1, f2, r0, r1, r2, u0, u1,
                                            u2, o0, o1, o2, c, a0, a1, a2, c0, c1, c2, centre, m_plus_cut, half_max)
                            value = 1.0 if (hw - abs(x)) > 0 else 0.0
                        else:
                            hw = 0.0
                            for q in range(5):
                                rr, cc = row + _DR[q], col + _DC[q]
                                if cc < 0 or cc >= width:
                                    near[q] = np.nan
                                    continue
                                cache = rr % 3
                                if rows_tag[cache, cc] != rr:
                                    xq, hq = _band_x(rr, cc, width, height, tan_x, tan_y, f0, f1, f2, r0, r1, r2,
                                                     u0, u1, u2, o0, o1, o2, c, a0, a1, a2, c0, c1, c2, centre,
                                                     m_plus_cut, half_max)
                                    rows_x[cache, cc], rows_hw[cache, cc], rows_tag[cache, cc] = xq, hq, rr
                                near[q] = rows_x[cache, cc]
                                if q == 0:
                                    hw = rows_hw[cache, cc]
                            x = near[0]
                            value = _slab(x, _fwidth(x, near[1], near[2], near[3], near[4]), hw)
                        cover = F32(value)
                    else:
                        at = _texel(baked_offset[slot], baked_h[slot], baked_w[slot], 4, mu, mv)
                        alpha = baked_data[at + 3] if at >= 0 else F32(0)
                        # the texture's alpha already holds the opacity; the composite applies it once more
                        cover = F32(min(max(alpha / opacity, 0.0), 1.0)) if opacity > 0 else F32(0)
                    if use_mask:
                        at = _texel(mask_offset[slot], mask_h[slot], mask_w[slot], 1, mu, mv)
                        if at >= 0:
                            cover *= mask_data[at]
            else:
                hair[pixel] = 0.0
            a = cover * opacity32
            highlight[pixel] = a
            color[0, pixel] = r + (band_color[0] - r) * a
            color[1, pixel] = g + (band_color[1] - g) * a
            color[2, pixel] = b + (band_color[2] - b) * a


@_jit
def linear_to_rgb8(color, thresholds, start, out):
    """(3, H, W) float32 linear -> ``out`` (H, W, 3) uint8 sRGB through the step tables of
    :func:`.images.rgb8_tables` (the codes the numpy transfer function gives, looked up)."""
    for y in range(color.shape[1]):
        for x in range(color.shape[2]):
            for ch in range(3):
                c = color[ch, y, x]
                if not c > 0:  # also NaN
                    out[y, x, ch] = 0
                elif c >= 1:
                    out[y, x, ch] = 255
                else:
                    level = start[int(c * F32(4096))]
                    while level < 255 and c >= thresholds[level]:
                        level += 1
                    out[y, x, ch] = level


@_jit
def bake_band(points, eye, o, c, band, weights, texels, out):
    """The band seen from ``eye`` through each surface point, the thesis's hard test (2.1), times a weight.

    Args:
        points: (n, 3) float64, world space, the surface under each texel; eye: (3,) float64 world space.
        o: (3,) float64 the eye in sphere radii, sphere-centre-relative; c: ``|o|^2 - 1``; band: (9,) as
            :func:`shade_rows` takes it.
        weights: (n,) float32 (the mask times the opacity); texels: (n,) int64 flat texel indices.
        out: (size * size,) float32, written at ``texels``: weight where the ray's sphere point is in the band.
    """
    a0, a1, a2, c0, c1, c2, centre, m_plus_cut, half_max = (band[0], band[1], band[2], band[3], band[4], band[5],
                                                           band[6], band[7], band[8])
    for k in range(points.shape[0]):
        dx, dy, dz = points[k, 0] - eye[0], points[k, 1] - eye[1], points[k, 2] - eye[2]
        scale = 1.0 / max(np.sqrt(dx * dx + dy * dy + dz * dz), 1e-30)
        hit, nx, ny, nz = _sphere(o[0], o[1], o[2], c, dx * scale, dy * scale, dz * scale)
        inside = False
        if hit:
            x, hw = _band(nx, ny, nz, a0, a1, a2, c0, c1, c2, centre, m_plus_cut, half_max)
            inside = (hw - abs(x)) > 0
        out[texels[k]] = weights[k] if inside else F32(0)


def pack_images(images, channels: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Images of any sizes (each (H, W) or (H, W, C), or None) as one flat float32 array for the kernels.

    Returns (data, offset, height, width): slot k's texel (y, x, ch) is ``data[offset[k] + (y*W + x)*C + ch]``;
    a None slot has height 0 (the kernel uses its fill value).
    """
    count = max(len(images), 1)
    offset = np.zeros(count, np.int64)
    height = np.zeros(count, np.int64)
    width = np.zeros(count, np.int64)
    parts, at = [], 0
    for k, image in enumerate(images):
        if image is None:
            continue
        a = np.ascontiguousarray(image, dtype=np.float32).reshape(image.shape[0], image.shape[1], -1)
        if a.shape[2] != channels:
            raise ValueError(f"image {k} has {a.shape[2]} channels, the kernel reads {channels}")
        offset[k], height[k], width[k] = at, a.shape[0], a.shape[1]
        parts.append(a.reshape(-1))
        at += a.size
    data = np.concatenate(parts) if parts else np.zeros(1, np.float32)
    return data, offset, height, width


_WARM = threading.Event()


def warm_up() -> None:
    """Load every kernel (from the disk cache, or compile it) on tiny inputs, so that the first real view pays
    nothing (benchmarks call it before timing). Later calls return at once."""
    if _WARM.is_set():
        return
    f32 = np.float32
    vec = np.array([0.0, 0.0, 1.0], f32)
    rays = np.zeros((4, 3), f32)
    primary_rays(0, 2, 2, 2, f32(0.5), f32(0.5), vec, np.array([1.0, 0.0, 0.0], f32),
                 np.array([0.0, 1.0, 0.0], f32), rays)
    n = 4
    faces = np.zeros((1, 3), np.int32)
    tiles = np.zeros((1, 1), bool)
    covered_tiles(np.zeros((3, 3), f32), faces, np.zeros(3), vec, vec, vec, f32(0.5), f32(0.5), 2, 2, 8, tiles)
    tile_rays(0, 2, 2, 2, f32(0.5), f32(0.5), vec, vec, vec, tiles, 8, rays, np.zeros(4, np.int64))
    one = np.ones(1, np.float32)
    img = pack_images([None], 1)
    rgb = pack_images([None], 3)
    rgba = pack_images([None], 4)
    shade_rows(0, 2, 2, 2, f32(0.5), f32(0.5), vec, np.array([1.0, 0.0, 0.0], f32), np.array([0.0, 1.0, 0.0], f32),
               np.arange(n), np.array([0, -1, 0, -1], np.int32), np.zeros(n, f32), np.zeros(n, f32),
               faces, np.zeros(1, np.int16), np.ones((1, 3), f32), np.ones(1, bool), np.zeros(1, np.int16),
               np.full(1, -1, np.int16), np.ones((3, 1), f32), np.zeros((2, 1), f32), np.zeros((2, 1), f32),
               *rgb, *img, *rgba, True, True, True, False, False, vec, np.array([0.0, 0.0, -4.0]), 15.0,
               np.zeros(9), one.repeat(3), 0.5, one.repeat(3), np.zeros((3, n), f32), np.zeros(n, f32),
               np.zeros(n, f32))
    raster_rows(np.zeros((3, 3), f32), faces, np.zeros(3), 0, 2, 2, 2, f32(0.5), f32(0.5), vec, vec, vec, rays,
                np.zeros(4, np.int32), np.zeros(4, f32), np.zeros(4, f32), np.zeros(4, f32))
    bake_band(np.zeros((1, 3)), np.zeros(3), np.array([0.0, 0.0, -4.0]), 15.0, np.zeros(9), np.ones(1, f32),
              np.zeros(1, np.int64), np.zeros(1, f32))
    from .images import rgb8_tables

    linear_to_rgb8(np.zeros((3, 1, 1), f32), *rgb8_tables(), np.zeros((1, 1, 3), np.uint8))
    _WARM.set()
