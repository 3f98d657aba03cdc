"""Baking the view-dependent band into UV-space textures, and looking baked views up at run time.

For a view v and each texel of a hair UV layout: the hair surface point p under the texel (interpolated
from the triangle covering it), the ray from v's eye through p, its first hit on the highlight sphere,
the band value there for view v (the thesis's test through :func:`band_inside`, no second copy of the
formulas), times the mask. Texels whose ray misses the sphere are transparent. The result is dilated
across UV seams like the mask.

Baked textures are RGBA in linear light with **straight** (not premultiplied) alpha: RGB is the band
colour, A is ``opacity * coverage * mask``. An engine composites ``hair * (1 - A) + rgb * A``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ParameterError
from .highlight import band_inside, view_terms_for
from .render.buffers import intersect_sphere
from .render.camera import Camera, orbit_camera
from .setup import HeadFrame, HighlightSetup, Sphere


@dataclass
class TexelSurface:
    """Where each covered texel of a UV layout lies on the mesh.

    Attributes:
        size: texture size (square).
        texels: shape (n,), int64, flat texel index ``row * size + col`` (row 0 = v 0).
        points: shape (n, 3), float64, world space surface point under each texel centre.
    """

    size: int
    texels: np.ndarray
    points: np.ndarray


def texel_surface(vertices: np.ndarray, faces: np.ndarray, uvs: np.ndarray, size: int) -> TexelSurface:
    """Rasterise triangles in UV space at texel centres and interpolate their 3D positions.

    Args:
        vertices: shape (V, 3), world space. faces: shape (F, 3). uvs: shape (V, 2), image convention.
        size: texture resolution. Where triangles overlap in UV, the last one wins.
    """
    tri_uv = uvs[faces] * size - 0.5  # texel centre k sits at uv*size - 0.5 == k
    lo = np.clip(np.floor(tri_uv.min(axis=1)).astype(np.int64), 0, size - 1)
    hi = np.clip(np.ceil(tri_uv.max(axis=1)).astype(np.int64), 0, size - 1)
    w = hi[:, 0] - lo[:, 0] + 1
    h = hi[:, 1] - lo[:, 1] + 1
    count = w * h
    if count.sum() > 60_000_000:
        raise ParameterError(f"bake size {size} makes {count.sum()} texel candidates; use a smaller --size")
    tri = np.repeat(np.arange(len(faces)), count)
    local = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    x = lo[tri, 0] + local % w[tri]
    y = lo[tri, 1] + local // w[tri]
    a, b, c = tri_uv[tri, 0], tri_uv[tri, 1], tri_uv[tri, 2]
    v0, v1 = b - a, c - a
    p = np.stack([x, y], axis=1) - a
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        beta = (p[:, 0] * v1[:, 1] - v1[:, 0] * p[:, 1]) / den
        gamma = (v0[:, 0] * p[:, 1] - p[:, 0] * v0[:, 1]) / den
    eps = 1e-9
    inside = (beta >= -eps) & (gamma >= -eps) & (beta + gamma <= 1 + eps) & (np.abs(den) > 1e-18)
    tri, x, y, beta, gamma = tri[inside], x[inside], y[inside], beta[inside], gamma[inside]
    corners = vertices[faces[tri]]
    points = corners[:, 0] * (1 - beta - gamma)[:, None] + corners[:, 1] * beta[:, None] + corners[:, 2] * gamma[
        :, None]
    texels = y * size + x
    # one point per texel (the last triangle covering it)
    order = np.argsort(texels, kind="stable")
    texels, points = texels[order], points[order]
    last = np.ones(len(texels), dtype=bool)
    last[:-1] = texels[1:] != texels[:-1]
    return TexelSurface(size=size, texels=texels[last], points=points[last])


def band_coverage_at_points(setup: HighlightSetup, camera: Camera, points: np.ndarray) -> np.ndarray:
    """The band seen from ``camera`` through each surface point (the hard test, eq. 2.1), shape (n,).

    Args:
        points: shape (n, 3), world space. Rays go from the camera's eye through each point; where a
            ray misses the sphere the value is 0.
    """
    params = setup.params
    eye = camera.eye - setup.sphere.center
    directions = (points - camera.eye).astype(np.float32)  # float64 only where the eye is far: see intersect
    directions /= np.maximum(np.linalg.norm(directions, axis=1, keepdims=True), np.float32(1e-30))
    hit, normal = intersect_sphere(eye, directions, setup.sphere.radius)
    terms = view_terms_for(setup, camera)
    return (band_inside(normal, setup.frame.up, terms, params) & hit).astype(np.float32)


def band_alpha_at_points(setup: HighlightSetup, camera: Camera, points: np.ndarray, weights: np.ndarray,
                         texels: np.ndarray, out: np.ndarray) -> None:
    """``out[texels] = weights * band_coverage_at_points(...)``, by the compiled kernel (the same band and sphere
    functions, per texel, in float64) once it pays (``render.renderer.kernels_for``), else with numpy.

    Args:
        points: shape (n, 3), float64, world space; weights: shape (n,), float32 (mask x opacity);
        texels: shape (n,), int64, flat texel indices; out: shape (size * size,), float32.
    """
    from .render.renderer import kernels_for, spent_in_numpy

    kernels = kernels_for(None)
    if kernels is None:
        out[texels] = band_coverage_at_points(setup, camera, points) * weights
        spent_in_numpy(len(texels))
        return
    terms = view_terms_for(setup, camera)
    band = np.array([*setup.frame.up, *terms.cut_direction, terms.f, terms.m + setup.params.cut,
                     setup.params.width * 0.5])
    o = (camera.eye - setup.sphere.center) / setup.sphere.radius
    points = np.ascontiguousarray(points, dtype=np.float64)
    weights = np.ascontiguousarray(weights, dtype=np.float32)
    texels = np.ascontiguousarray(texels, dtype=np.int64)
    eye = camera.eye.astype(np.float64)

    def run(span):
        a, b = span
        kernels.bake_band(points[a:b], eye, o, float(o @ o - 1.0), band, weights[a:b], texels[a:b], out)

    from .render.scene import _WORKERS, _pool

    edges = np.linspace(0, len(points), (_WORKERS if len(points) > 65536 else 1) + 1).astype(int)
    spans = list(zip(edges[:-1], edges[1:], strict=True))
    # the kernel releases the GIL: the texels are shared out over the cores
    list(_pool().map(run, spans)) if len(spans) > 1 else run(spans[0])


def dilation_map(covered: np.ndarray, texels: int) -> tuple[np.ndarray, np.ndarray]:
    """Which covered texel each empty texel within ``texels`` rings copies (seams stay filled).

    Coverage does not depend on the view, so this is computed once per layout and applied to every
    view's bake as a gather. Returns flat (destination, source) indices.
    """
    h, w = covered.shape
    source = np.where(covered.reshape(-1), np.arange(h * w), -1).reshape(h, w)
    for _ in range(texels):
        grown = source.copy()
        for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            shifted = np.roll(np.roll(source, dy, axis=0), dx, axis=1)
            take = (grown < 0) & (shifted >= 0)
            grown[take] = shifted[take]
        source = grown
    flat = source.reshape(-1)
    dst = np.flatnonzero((flat >= 0) & ~covered.reshape(-1))
    return dst, flat[dst]


def dilate_into_empty(rgba: np.ndarray, covered: np.ndarray, texels: int, mapping=None) -> np.ndarray:
    """Copy covered texels into empty neighbours up to ``texels`` rings. rgba (H, W, C); covered (H, W) bool."""
    dst, src = mapping if mapping is not None else dilation_map(covered, texels)
    out = rgba.reshape(-1, rgba.shape[-1]).copy()
    out[dst] = out[src]
    return out.reshape(rgba.shape)


def bake_view(character, setup: HighlightSetup, camera: Camera, size: int,
              surfaces: dict[str, TexelSurface] | None = None, dilate: int = 4,
              front_facing_only: bool = False) -> dict[str, np.ndarray]:
    """Per-view bake: mask file -> RGBA (size, size, 4) float32 linear, straight alpha.

    Hair targets sharing a mask file share one texture. ``surfaces`` caches :func:`texel_surface` per
    hair part (it does not depend on the view). ``front_facing_only`` keeps only texels whose surface
    faces the camera, as an artist painting from that view would (used to make texture-painted bands).
    """
    surfaces = surfaces if surfaces is not None else {}
    color = np.asarray(setup.params.color, dtype=np.float32)
    alphas: dict[str, np.ndarray] = {}
    covered: dict[str, np.ndarray] = {}
    for target in setup.hair:
        part = character.part(target.part)
        key = f"{target.part}@{size}"
        if key not in surfaces:
            surfaces[key] = texel_surface(part.vertices, part.faces, target.uvs, size)
        surf = surfaces[key]
        if target.mask_file not in alphas:
            alphas[target.mask_file] = np.zeros(size * size, dtype=np.float32)
            covered[target.mask_file] = np.zeros(size * size, dtype=bool)
        mkey = f"mask:{target.mask_file}@{size}"
        if mkey not in surfaces:
            surfaces[mkey] = _resize_nearest(target.mask, size).reshape(-1)[surf.texels]
        weight = surfaces[mkey] * np.float32(setup.params.opacity)
        if front_facing_only:
            nkey = f"normals:{key}"
            if nkey not in surfaces:
                surfaces[nkey] = _texel_normals(part, target, surf)
            weight = weight * (np.einsum("ij,ij->i", surfaces[nkey], camera.eye - surf.points) > 0)
        band_alpha_at_points(setup, camera, surf.points, weight.astype(np.float32), surf.texels,
                             alphas[target.mask_file])
        covered[target.mask_file][surf.texels] = True
    result = {}
    for k, alpha in alphas.items():
        dkey = f"dilate:{k}@{size}:{dilate}"
        if dkey not in surfaces:
            surfaces[dkey] = dilation_map(covered[k].reshape(size, size), dilate)
        dst, src = surfaces[dkey]
        # RGB is the band colour on every texel, whatever the view: only alpha varies, so an engine's bilinear
        # or mip filtering of straight alpha never mixes in a black texel beside the band (darker band edges)
        tkey = f"rgb:{size}:{color.tobytes().hex()}"
        if tkey not in surfaces:
            template = np.empty((size * size, 4), dtype=np.float32)
            template[:, :3] = color
            surfaces[tkey] = template
        rgba = surfaces[tkey].copy()
        alpha[dst] = alpha[src]
        rgba[:, 3] = alpha
        result[k] = rgba.reshape(size, size, 4)
    return result


def _texel_normals(part, target, surf: TexelSurface) -> np.ndarray:
    """Interpolated vertex normals under each covered texel of ``surf``, shape (n, 3)."""
    normals = texel_surface(part.vertex_normals(), part.faces, target.uvs, surf.size)
    n = np.zeros((surf.size * surf.size, 3))
    n[normals.texels] = normals.points
    return n[surf.texels]


def _resize_nearest(image: np.ndarray, size: int) -> np.ndarray:
    h, w = image.shape
    if h == size and w == size:
        return image
    ys = np.minimum((np.arange(size) + 0.5) * h / size, h - 1).astype(np.int64)
    xs = np.minimum((np.arange(size) + 0.5) * w / size, w - 1).astype(np.int64)
    return image[ys][:, xs]


# ---------------------------------------------------------------------------------------------------
# view sets in the head frame, and the run-time look-up
# ---------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BakedView:
    """One baked view: yaw and pitch in degrees in the head frame; distance in sphere radii; fov."""

    name: str
    yaw: float
    pitch: float
    distance: float
    fov_y: float

    def direction(self) -> np.ndarray:
        """Unit direction from the head to the eye in head coordinates (G, A, B), shape (3,)."""
        y, p = math.radians(self.yaw), math.radians(self.pitch)
        return np.array([math.cos(p) * math.sin(y), math.sin(p), math.cos(p) * math.cos(y)])

    def camera(self, frame: HeadFrame, sphere: Sphere) -> Camera:
        return orbit_camera(frame, sphere, self.yaw, self.pitch, fov_y=self.fov_y,
                            distance=self.distance * sphere.radius, name=self.name)


def fibonacci_views(n: int, distance: float, fov_y: float) -> list[BakedView]:
    """``n`` near-uniform directions on the sphere of views (golden-angle spiral)."""
    out = []
    golden = math.pi * (3 - math.sqrt(5))
    for k in range(n):
        y = 1 - 2 * (k + 0.5) / n  # sin(pitch)
        pitch = math.degrees(math.asin(y))
        yaw = math.degrees((k * golden) % (2 * math.pi))
        yaw = yaw - 360 if yaw > 180 else yaw
        out.append(BakedView(f"fib{k:03d}", yaw, pitch, distance, fov_y))
    return out


def lookup_weights(views: list[BakedView], direction: np.ndarray, k: int = 3) -> list[tuple[int, float]]:
    """Which baked views to blend for a camera, and with what weights.

    Args:
        views: the baked view set.
        direction: unit vector from the head to the camera in head coordinates (G, A, B).
        k: how many nearest views to blend (1 = nearest only).
    Returns:
        ``[(view index, weight), ...]``, weights summing to 1: inverse angular distance
        ``w_i = 1 / (angle_i + 1e-6)`` over the ``k`` nearest by angle on the view sphere, so an exact
        match takes (almost) all the weight.
    """
    dirs = np.stack([v.direction() for v in views])
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    angles = np.arccos(np.clip(dirs @ d, -1, 1))
    nearest = np.argsort(angles)[: max(1, k)]
    w = 1.0 / (angles[nearest] + 1e-6)
    w /= w.sum()
    return [(int(i), float(wi)) for i, wi in zip(nearest, w, strict=True)]


def head_direction(frame: HeadFrame, sphere: Sphere, eye: np.ndarray) -> np.ndarray:
    """Unit direction from the sphere centre to ``eye`` in head coordinates (G, A, B)."""
    d = np.asarray(eye, dtype=np.float64) - sphere.center
    d /= np.linalg.norm(d)
    return np.array([d @ frame.side, d @ frame.up, d @ frame.forward])


# ---------------------------------------------------------------------------------------------------
# the bake step: view sets, caching, files, references from USD and glTF
# ---------------------------------------------------------------------------------------------------
DEFAULT_DISTANCE = 1.75 / math.sin(math.radians(15.0))  # the previews' framing, in sphere radii


#: the most views one bake takes: a texture (and a file) per view per hair mask
MAX_BAKE_VIEWS = 1024


def parse_view_set(spec: str, distance: float = DEFAULT_DISTANCE, fov_y: float = 30.0,
                   sweep: tuple[str, ...] = ()) -> list[BakedView]:
    """``thesis`` | ``fibonacci:N`` | ``grid`` (with ``sweep`` yaw=/pitch= ranges) | comma list of view names."""
    from .render.camera import EXTRA_VIEWS, THESIS_VIEWS, sweep_angles

    if not (math.isfinite(distance) and distance > 1.0):
        raise ParameterError(f"bake distance must be > 1 sphere radius, got {distance}")
    spec = spec.strip()
    if spec == "thesis":
        return [BakedView(n, y, p, distance, fov_y) for n, (y, p) in THESIS_VIEWS.items()]
    if spec.startswith("fibonacci:"):
        try:
            n = int(spec.split(":", 1)[1])
        except ValueError as exc:
            raise ParameterError(f"--views {spec}: fibonacci:N needs a whole number") from exc
        if not 1 <= n <= MAX_BAKE_VIEWS:
            raise ParameterError(f"--views {spec}: N must be in 1..{MAX_BAKE_VIEWS}")
        return fibonacci_views(n, distance, fov_y)
    if spec == "grid":  # each distinct view once, as the validator's sweep
        angles = sweep_angles(sweep)
        if len(angles) > MAX_BAKE_VIEWS:
            raise ParameterError(f"--views grid: the --sweep ranges make {len(angles):,} views, over the "
                                 f"{MAX_BAKE_VIEWS} a bake takes (one texture each); use larger steps")
        return [BakedView(f"yaw{y:+.0f}_pitch{p:+.0f}", y, p, distance, fov_y) for y, p in angles]
    table = {**THESIS_VIEWS, **EXTRA_VIEWS}
    out = []
    for name in (n.strip() for n in spec.split(",") if n.strip()):
        if name not in table:
            raise ParameterError(f"--views: unknown view '{name}'; use thesis, fibonacci:N, grid or names from "
                                 f"{', '.join(table)}")
        out.append(BakedView(name, *table[name], distance, fov_y))
    return out


def _setup_key(character, setup: HighlightSetup, target, size: int) -> str:
    """Content hash of everything a hair target's bake depends on, except the view."""
    import hashlib
    import json

    part = character.part(target.part)
    h = hashlib.sha256()
    h.update(json.dumps({"v": 1, "params": setup.params.to_dict(), "sphere": [*setup.sphere.center.tolist(),
                         setup.sphere.radius], "frame": [*setup.frame.up.tolist(), *setup.frame.forward.tolist()],
                         "world_up": setup.world_up.tolist(), "size": size}, sort_keys=True).encode())
    for a in (part.vertices, part.faces, target.uvs, target.mask):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:24]


def bake_to_dir(character, setup: HighlightSetup, views: list[BakedView], size: int, out_dir,
                exr: bool = False, dilate: int = 4, progress=lambda m, i, n: None, existing=None) -> dict:
    """Bake every hair texture for every view into ``out_dir/bake/`` and write ``bake/index.json``.

    Work is skipped where ``index.json`` already holds a texture with the same content key (same
    geometry, UVs, mask, setup, size and view): an unchanged input and setup re-bakes nothing.
    ``existing`` is where earlier results live when ``out_dir`` is a staging folder (default: out_dir).
    Returns the index (also written).
    """
    import json
    from pathlib import Path

    from .files import link_or_copy, write_text_atomic
    from .naming import unique_file_stems

    out_dir = Path(out_dir)
    existing = Path(existing) if existing is not None else out_dir
    index_path = existing / "bake" / "index.json"
    old = {}
    if index_path.is_file():
        try:
            old = {t["file"]: t["key"] for t in json.loads(index_path.read_text()).get("textures", [])}
        except (ValueError, KeyError, TypeError):
            old = {}
    surfaces: dict[str, TexelSurface] = {}
    textures, baked_count = [], 0
    groups: dict[str, list] = {}
    for target in setup.hair:
        groups.setdefault(target.mask_file, []).append(target)
    # the inputs' hash does not depend on the view: once per texture, not once per view
    group_keys = {m: "-".join(_setup_key(character, setup, t, size) for t in group) for m, group in groups.items()}
    # one folder per texture, named after its hair prim; hair prims sharing one mask (one material, one UV
    # layout) share its textures, in a folder named after the mask (a layer may name any mask file)
    folder_names = [((group[0].usd_path.rsplit("/", 1)[-1] or group[0].part) if len(group) == 1 else "")
                    or Path(mask_file).stem.removesuffix("_mask") for mask_file, group in groups.items()]
    folders = dict(zip(groups, unique_file_stems(folder_names, "hair"), strict=True))
    # one file per view, also where two view names give one file name (a fine grid's yaw+0 for 0 and 0.5)
    view_files = unique_file_stems([v.name for v in views], "view")
    jobs = [(mask_file, v, f) for mask_file in groups for v, f in zip(views, view_files, strict=True)]
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    # leaving the block waits for the writes in flight, also when a view fails: none of them may land in the
    # staging folder after it is removed
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="kirikomi-bake-write") as writer:
        pending: deque = deque()
        for k, (mask_file, view, view_file) in enumerate(jobs):
            group = groups[mask_file]
            name = folders[mask_file]
            rel = f"bake/{name}/{view_file}.png"
            key = group_keys[mask_file] + f"-{view.yaw:.6f}-{view.pitch:.6f}-{view.distance:.6f}-{view.fov_y:.6f}"
            entry = {"file": rel, "key": key, "mask": mask_file, "view": view.name,
                     "hair": [t.usd_path or t.part for t in group]}
            if exr:
                entry["exr"] = rel[:-4] + ".exr"
            textures.append(entry)
            if old.get(rel) == key and (existing / rel).is_file() and (not exr or (existing / entry["exr"]).is_file()):
                if existing != out_dir:  # the stage replaces OUT whole: carry the unchanged texture over
                    for file in (rel, entry.get("exr")):
                        if file:
                            link_or_copy(existing / file, out_dir / file)
                continue
            progress(f"baking {name} from view '{view.name}'", k, len(jobs))
            sub = HighlightSetup(sphere=setup.sphere, frame=setup.frame, params=setup.params, world_up=setup.world_up,
                                 hair=group, head_parts=setup.head_parts)
            rgba = bake_view(character, sub, view.camera(setup.frame, setup.sphere), size, surfaces, dilate)[mask_file]
            # the files are encoded on a writer thread while the next view bakes (zlib releases the GIL); a few
            # textures in flight at most, so a long view set does not pile up in memory
            while len(pending) >= 4:
                pending.popleft().result()
            pending.append(writer.submit(_write_baked_files, out_dir, rel, entry.get("exr"), rgba))
            baked_count += 1
        for job in pending:
            job.result()  # a failed write raises here, before the index claims the texture
    index = {"version": 1, "alpha": "straight", "png_color": "sRGB 8-bit, alpha linear",
             "exr_color": "linear half float", "size": size,
             "views": [{"name": v.name, "yaw": v.yaw, "pitch": v.pitch, "distance": v.distance, "fov_y": v.fov_y}
                       for v in views],
             "lookup": "blend the k nearest views on the view sphere with weights 1/(angle + 1e-6), normalised",
             "parameters": setup.params.to_dict(), "textures": textures, "baked_now": baked_count}
    write_text_atomic(out_dir / "bake" / "index.json", json.dumps(index, indent=2) + "\n")
    progress(f"baked {baked_count} textures ({len(textures) - baked_count} unchanged)", len(jobs), len(jobs))
    return index


def _write_baked_files(out_dir, rel: str, exr_rel: str | None, rgba: np.ndarray) -> None:
    """One baked texture's files: the PNG (sRGB 8-bit, linear alpha) and, when asked, the linear EXR."""
    from .render.images import write_exr

    write_rgba_png(out_dir / rel, rgba)
    if exr_rel:
        write_exr(out_dir / exr_rel, np.moveaxis(rgba[..., :3], -1, 0), rgba[..., 3])


def write_rgba_png(path, rgba: np.ndarray):
    """(H, W, 4) linear RGB + straight alpha -> 8-bit PNG with sRGB RGB and linear alpha."""
    from .render.images import to_rgb8, write_pixels_png

    data = np.empty(rgba.shape[:2] + (4,), dtype=np.uint8)
    data[..., :3] = to_rgb8(np.moveaxis(rgba[..., :3], -1, 0).astype(np.float32))
    data[..., 3] = np.round(np.clip(rgba[..., 3], 0, 1) * 255)
    # zlib level 1: a bake is mostly flat colour and empty texels, within a few % of level 6's size
    write_pixels_png(path, data, marked=False)
    return path


def read_rgba_png(path) -> np.ndarray:
    from .render.images import read_image, srgb_to_linear

    img = read_image(path)
    out = img.copy()
    out[..., :3] = srgb_to_linear(img[..., :3])
    return out


def blend_baked(textures: list[np.ndarray], weights: list[tuple[int, float]]) -> np.ndarray:
    """The run-time look-up's texture: the weighted mix of baked RGBA textures (straight alpha).

    RGB is mixed weighted by alpha (so transparent texels do not darken the band colour), alpha linearly.
    """
    alpha = sum(w * textures[i][..., 3] for i, w in weights)
    rgb = sum(w * textures[i][..., :3] * textures[i][..., 3:] for i, w in weights)
    rgb = np.where(alpha[..., None] > 0, rgb / np.maximum(alpha[..., None], 1e-12), textures[weights[0][0]][..., :3])
    return np.concatenate([rgb, alpha[..., None]], axis=-1).astype(np.float32)


def read_bake_view_sets(stage, setup: HighlightSetup) -> None:
    """Give each hair target of ``setup`` the view set a bake layer on ``stage`` authors on its prim
    (``kirikomi:bake:textures``, ``:views``, ``:distance``, ``:fov``), as ``HairTarget.bake_views`` and
    ``bake_textures`` (RGBA (H, W, 4) float32, linear, straight alpha); targets without one are left alone.

    Raises:
        InputError: a texture is missing or outside the stage's folders, or the views do not match the textures.
    """
    import dataclasses

    from .errors import InputError
    from .io.usd import checked_asset_file
    from .usd_schema import NS

    source = stage.GetRootLayer().identifier
    for k, target in enumerate(setup.hair):
        prim = stage.GetPrimAtPath(target.usd_path) if target.usd_path else None
        if not prim:
            continue

        def stored(name: str, prim=prim):
            """``kirikomi:bake:<name>`` of the hair prim, or None where it is not authored."""
            return prim.GetAttribute(NS + "bake:" + name).Get() if prim.HasAttribute(NS + "bake:" + name) else None

        files = stored("textures")
        if not files:
            continue
        where = f"{source}: prim {target.usd_path}"
        views, distance, fov = stored("views"), stored("distance"), stored("fov")
        if views is None or len(views) != len(files) or distance is None or fov is None:
            raise InputError(f"{where}: {NS}bake:textures lists {len(files)} textures, but {NS}bake:views "
                             f"{'is missing' if views is None else f'lists {len(views)} views'} (or "
                             f"{NS}bake:distance/fov are missing); bake it again")
        textures = []
        for asset in files:
            if not asset.resolvedPath:
                raise InputError(f"{where}: baked texture '{asset.path}' cannot be found")
            textures.append(read_rgba_png(checked_asset_file(asset, prim.GetAttribute(NS + "bake:textures"),
                                                             f"{where}: baked texture")))
        baked_views = tuple(BakedView(f"view{j}", float(v[0]), float(v[1]), float(distance), float(fov))
                            for j, v in enumerate(views))
        setup.hair[k] = dataclasses.replace(target, bake_views=baked_views, bake_textures=tuple(textures))


def baked_for_camera(setup: HighlightSetup, camera: Camera, k: int = 3) -> HighlightSetup:
    """The setup to render ``camera`` with when the ``baked`` effect is on: each hair target without its own
    ``baked`` texture but with a bake view set takes, as ``baked``, the blend of its ``k`` nearest baked views
    (:func:`lookup_weights`, :func:`blend_baked`) for the camera's direction in the head frame. Otherwise
    ``setup`` itself."""
    import dataclasses

    if "baked" not in setup.params.effects or not any(t.bake_views and t.baked is None for t in setup.hair):
        return setup
    direction = head_direction(setup.frame, setup.sphere, camera.eye)
    hair = [dataclasses.replace(t, baked=blend_baked(list(t.bake_textures), lookup_weights(list(t.bake_views),
                                                                                            direction, k)))
            if t.bake_views and t.baked is None else t for t in setup.hair]
    return HighlightSetup(sphere=setup.sphere, frame=setup.frame, params=setup.params, world_up=setup.world_up,
                          hair=hair, head_parts=setup.head_parts, auto_color=setup.auto_color)


def write_bake_layer(path, base_layer, index: dict, setup: HighlightSetup):
    """A small USD layer that sublayers ``base_layer``, authors the band parameters the textures were baked with
    on an ``over`` of its highlight prim (they compose over the base layer's: a bake with ``--set color=...``
    previews as baked) and adds the bake attributes to each hair prim."""
    import os
    from pathlib import Path

    from pxr import Gf, Sdf, Vt

    from .files import atomic_path
    from .io.usd import sdf_attribute
    from .usd_schema import NS, author_parameters, highlight_prim_path, register_schema

    register_schema()
    path = Path(path)
    layer = Sdf.Layer.CreateAnonymous(".usda")
    rel_base = os.path.relpath(Path(base_layer).resolve(), path.parent.resolve()).replace(os.sep, "/")
    layer.subLayerPaths.append(rel_base if rel_base.startswith("..") else "./" + rel_base)
    base = Sdf.Layer.FindOrOpen(str(base_layer))
    layer.defaultPrim = base.defaultPrim
    # a sublayer's stage metadata is not composed into a stage opened on this layer: author it here too,
    # or tools read a Z-up centimetre character as Y-up metres
    for key, fallback in (("upAxis", "Z" if abs(setup.world_up[2]) > 0.5 else "Y"), ("metersPerUnit", 1.0)):
        layer.pseudoRoot.SetInfo(key, base.pseudoRoot.GetInfo(key) if base.pseudoRoot.HasInfo(key) else fallback)
    highlight = Sdf.CreatePrimInLayer(layer, highlight_prim_path(base_layer))
    highlight.specifier = Sdf.SpecifierOver
    author_parameters(highlight, setup.params)
    views = index["views"]
    for target in setup.hair:
        prim_path = target.usd_path
        files = [t["file"] for t in index["textures"] if (target.usd_path or target.part) in t["hair"]]
        spec = Sdf.CreatePrimInLayer(layer, prim_path)
        spec.specifier = Sdf.SpecifierOver

        def attr(name, type_name, value, uniform=False, spec=spec):
            sdf_attribute(spec, NS + name, type_name, value, uniform=uniform)

        attr("bake:textures", "AssetArray", Sdf.AssetPathArray([Sdf.AssetPath("./" + f) for f in files]))
        attr("bake:views", "Float2Array", Vt.Vec2fArray([Gf.Vec2f(v["yaw"], v["pitch"]) for v in views]))
        attr("bake:distance", "Double", float(views[0]["distance"]), uniform=True)
        attr("bake:fov", "Double", float(views[0]["fov_y"]), uniform=True)
        attr("bake:index", "Asset", Sdf.AssetPath("./bake/index.json"))
    from .io.usd import export_layer

    with atomic_path(path) as tmp:
        export_layer(layer, tmp, path)
    return path


@dataclass(frozen=True)
class BakeOptions:
    """Options of :func:`bake_asset`.

    Attributes:
        views: the view set (:func:`parse_view_set`: ``thesis``, ``fibonacci:N``, ``grid``, names).
        sweep: yaw=/pitch= ranges for ``views='grid'``.
        size: texture size in texels (square).
        distance: camera distance in sphere radii; fov_y: vertical field of view, degrees.
        exr: also write linear half-float EXRs.
        time: seconds into the asset's animation (the band is baked as the head sits then).
    """

    views: str = "thesis"
    sweep: tuple[str, ...] = ()
    size: int = 1024
    distance: float = DEFAULT_DISTANCE
    fov_y: float = 30.0
    exr: bool = False
    time: float | None = None

    def __post_init__(self) -> None:
        from .limits import BAKE_BYTES_PER_TEXEL, check_memory

        if not isinstance(self.size, int) or not 16 <= self.size <= 8192:
            raise ParameterError(f"bake option 'size' must be an integer in 16..8192, got {self.size!r}")
        if not (math.isfinite(self.fov_y) and 1.0 <= self.fov_y <= 170.0):
            raise ParameterError(f"bake option 'fov' must lie in [1, 170] degrees, got {self.fov_y}")
        check_memory(self.size**2 * BAKE_BYTES_PER_TEXEL, f"baking {self.size} x {self.size} textures",
                     "lower --size")


def bake_asset(asset, out_dir, options: BakeOptions | None = None, overrides: dict | None = None,
               fit_options=None, mask_options=None, progress=lambda m, i, n: None, extra_inputs=()) -> dict:
    """``kirikomi bake``: an asset or a kirikomi layer -> ``out_dir`` with ``bake/`` (textures and
    ``index.json``), ``kirikomi_bake.usda`` (sublayering the setup layer, which is written too for a raw
    asset) and, for glTF sources, the GLB copy listing the textures. Returns the bake index.

    Textures whose inputs did not change since the last bake into ``out_dir`` are not baked again.
    """
    from .files import OutputLock, check_output_dir

    options = options or BakeOptions()
    check_output_dir(out_dir, [asset, *extra_inputs])  # fail fast, before the setup is built
    with OutputLock(out_dir):  # a second writer of this OUT is refused now, not after the long work
        return _bake_asset(asset, out_dir, options, overrides, fit_options, mask_options, progress, extra_inputs)


def _bake_asset(asset, out_dir, options: BakeOptions, overrides, fit_options, mask_options, progress,
                extra_inputs) -> dict:
    from pathlib import Path

    from .pipeline import is_kirikomi_layer, load_setup, run_inputs
    from .render.renderer import start_job

    start_job()  # which texels take the compiled path depends on this bake alone (renderer.kernels_for)
    parse_view_set(options.views, distance=options.distance, fov_y=options.fov_y, sweep=options.sweep)
    progress("loading and preparing the setup", 0, 1)
    character, setup, _ = load_setup(asset, None, overrides, fit_options, mask_options, time=options.time)
    base_layer = Path(asset) if is_kirikomi_layer(asset) else None
    return bake_setup(character, setup, out_dir, options, base_layer=base_layer, progress=progress,
                      inputs=run_inputs(asset, mask_options, tuple(extra_inputs)))


def bake_setup(character, setup: HighlightSetup, out_dir, options: BakeOptions | None = None, *,
               base_layer=None, home=None, progress=lambda m, i, n: None, inputs=()) -> dict:
    """Bake a setup already in memory (rest pose; posed here at the character's time) into ``out_dir``,
    with the outputs of :func:`bake_asset`; returns the bake index.

    ``base_layer``: an existing kirikomi layer to sublayer (a layer input); None writes
    ``out_dir/kirikomi.usda`` and, for glTF sources, the GLB copy. ``home``: the folder ``out_dir``'s
    files will be read from when ``out_dir`` is a batch store (see :func:`pipeline.attach`). ``inputs``: the
    files the run read, which the committed ``out_dir`` must not hold (see :func:`files.staged_directory`).
    """
    from pathlib import Path

    from .files import staged_directory
    from .pipeline import GLTF_FORMATS, attach, attach_gltf, render_setup

    views = parse_view_set(options.views, distance=options.distance, fov_y=options.fov_y, sweep=options.sweep)
    posed = render_setup(character, setup)
    out = Path(out_dir)
    with staged_directory(out, inputs) as stage:
        layer = Path(base_layer) if base_layer is not None else stage / "kirikomi.usda"
        if base_layer is None:
            attach(character, setup, layer, home=home)
        index = bake_to_dir(character, posed, views, options.size, stage, exr=options.exr, progress=progress,
                            existing=out)
        write_bake_layer(stage / "kirikomi_bake.usda", layer, index, setup)
        if base_layer is None and character.format in GLTF_FORMATS:
            by_mask: dict[str, list[bytes]] = {}
            for t in index["textures"]:  # every texture is in the stage (unchanged ones linked from OUT)
                by_mask.setdefault(t["mask"], []).append((stage / t["file"]).read_bytes())
            index["gltf"] = attach_gltf(character, setup, stage, bake={"views": index["views"], "png": by_mask})
    return index
