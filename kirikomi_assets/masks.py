"""Hair texture masks in UV space, and UVs for hair that has none usable.

A mask is the hair's UV layout: white (1) where the band may appear, black (0) where not. It is
rasterised from the hair triangles at a chosen resolution and dilated a few texels so that texture
filtering across UV seams and chart borders never samples black. An artist-painted mask, when given,
is respected: its black texels stay black.

UVs are checked first: missing, collapsed (all on a point or a line) or heavily overlapping UVs are
replaced by an xatlas unwrap, cached on disk by mesh content.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from .character import MeshPart
from .errors import DependencyError, ParameterError
from .geometry import distinct_indices
from .naming import prim_name, unique_file_stems

#: fraction of the hair's UV area that may be covered twice before we unwrap anew
OVERLAP_LIMIT = 0.25


@dataclass(frozen=True)
class MaskOptions:
    """Options of mask generation.

    Attributes:
        size: mask resolution in texels (square).
        dilate: texels to grow the mask by across chart borders.
        artist_mask: path of a painted mask (black = never highlight), or None.
        unwrap: ``auto`` (only when the UVs are unusable), ``always`` or ``never``.
        cache_dir: where xatlas unwraps are cached (None = no cache).
    """

    size: int = 1024
    dilate: int = 4
    artist_mask: str | None = None
    unwrap: str = "auto"
    cache_dir: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.size, int) or not 16 <= self.size <= 16384:
            raise ParameterError(f"mask option 'size' must be an integer in [16, 16384], got {self.size!r}")
        if not isinstance(self.dilate, int) or not 0 <= self.dilate <= 64:
            raise ParameterError(f"mask option 'dilate' must be an integer in [0, 64], got {self.dilate!r}")
        if self.unwrap not in ("auto", "always", "never"):
            raise ParameterError(f"mask option 'unwrap' must be auto, always or never, got {self.unwrap!r}")


def default_cache_dir() -> Path:
    base = os.environ.get("KIRIKOMI_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "kirikomi_assets")
    return Path(base)


def _uv_areas(uvs: np.ndarray, faces: np.ndarray) -> np.ndarray:
    t = uvs[faces]
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    return 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def rasterize_uv_triangles(uvs: np.ndarray, faces: np.ndarray, size: int) -> np.ndarray:
    """Coverage of UV triangles, shape (size, size), float32 in {0, 1}; row 0 = v 0 (image convention).

    Args:
        uvs: shape (V, 2), image-convention UV (wrapped into [0, 1) per triangle).
        faces: shape (F, 3), int.
    """
    img = Image.new("L", (size, size), 0)
    draw = ImageDraw.Draw(img)
    tri = uvs[faces]
    # wrap each triangle as a whole so a tiled UV still lands on its texels
    tri = tri - np.floor(tri.min(axis=1, keepdims=True))
    px = (tri * size - 0.5).reshape(len(tri), 6)
    # Pillow's own fill (what ImageDraw.polygon calls), without its per-call argument handling: 3x faster
    fill, ink = draw.draw.draw_polygon, draw.draw.draw_ink(255)
    for corners in px.tolist():
        fill(corners, ink, 1)
    return np.asarray(img, dtype=np.float32) / 255.0


def _uv_shape_problem(part: MeshPart, uvs: np.ndarray | None) -> str:
    """The checks of :func:`uv_problem` that need no rasterisation."""
    if uvs is None:
        return "the mesh has no UVs"
    used = uvs[distinct_indices(part.faces, len(uvs))] if len(part.faces) else uvs
    if not np.all(np.isfinite(used)):
        return "the UVs contain NaN or infinite values"
    spread = used - used.mean(axis=0)
    sv = np.linalg.svd(spread, compute_uv=False) / max(np.sqrt(len(used)), 1.0) if len(used) > 1 else np.zeros(2)
    if sv[0] < 1e-6:
        return "all UVs sit at one point (collapsed)"
    if sv[1] < 1e-6 * max(sv[0], 1e-12) or sv[1] < 1e-7:
        return "all UVs lie on one line (collapsed)"
    if float(_uv_areas(uvs, part.faces).sum()) < 1e-10:
        return "the UV triangles have no area (collapsed)"
    return ""


def _uv_overlap_problem(part: MeshPart, uvs: np.ndarray, coverage: np.ndarray) -> str:
    total = float(_uv_areas(uvs, part.faces).sum())
    covered = float(coverage.mean())
    if total > 0 and covered < total * (1 - OVERLAP_LIMIT) and total > 2.0 / 256:
        return f"UV triangles overlap: {total:.3f} of UV area covers only {covered:.3f} of the texture"
    return ""


def uv_problem(part: MeshPart, uvs: np.ndarray | None = None, coverage: np.ndarray | None = None) -> str:
    """Why ``part``'s UVs cannot carry a mask, or "" when they can.

    ``coverage`` is the UVs' rasterisation (:func:`rasterize_uv_triangles`, any size) when the caller has it
    (the mask build does: it rasterises once for the check and the mask); otherwise it is made at 256^2.
    """
    uvs = part.uvs if uvs is None else uvs
    problem = _uv_shape_problem(part, uvs)
    if problem:
        return problem
    if coverage is None:
        coverage = rasterize_uv_triangles(uvs, part.faces, 256)
    return _uv_overlap_problem(part, uvs, coverage)


def unwrap_xatlas(part: MeshPart, cache_dir: str | os.PathLike | None = None) -> tuple[np.ndarray, np.ndarray,
                                                                                        np.ndarray]:
    """Unwrap a mesh with xatlas, cached by its content.

    Returns:
        vmapping: shape (V', ), int64, source vertex of each new vertex;
        faces: shape (F, 3), int64, new triangle indices (same order as ``part.faces``);
        uvs: shape (V', 2), float64, in [0, 1], image convention.
    """
    import hashlib

    key = hashlib.sha256(part.rest.astype(np.float64).tobytes() + part.faces.astype(np.int64).tobytes()
                         ).hexdigest()[:32]
    cache = Path(cache_dir) / f"xatlas-{key}.npz" if cache_dir else None
    if cache is not None and cache.is_file():
        try:
            with np.load(cache) as data:
                return data["vmapping"], data["faces"], data["uvs"]
        except (OSError, ValueError, KeyError):
            pass  # a damaged cache entry is recomputed
    import importlib.util

    if importlib.util.find_spec("xatlas") is None:
        raise DependencyError("unwrapping hair UVs needs xatlas: pip install xatlas")
    vmapping, indices, uvs = _xatlas_in_child(part)
    vmapping = vmapping.astype(np.int64)
    faces = indices.astype(np.int64).reshape(-1, 3)
    uvs = uvs.astype(np.float64)
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        tmp = cache.with_suffix(f".{os.getpid()}.tmp.npz")
        np.savez_compressed(tmp, vmapping=vmapping, faces=faces, uvs=uvs)
        os.replace(tmp, cache)
    return vmapping, faces, uvs


#: the least share of a hair mask's texels that let the band show: a mask lit less is a sliver of the texture (or
#: empty); process warns and validate's setup-sane (``min_mask_fraction``) fails it
MIN_LIT_SHARE = 0.001
#: unwraps of more triangles than this are announced (xatlas takes ~1 s per 10k triangles on a closed shell, and
#: minutes on a million); the result is cached, so only the first run of a mesh waits
ANNOUNCE_UNWRAP_FACES = 50_000
#: seconds between the "still unwrapping" notices of an announced unwrap (a 530k-triangle hair took 265 s without
#: a word after its first line)
UNWRAP_HEARTBEAT_S = 30.0
#: the unwrap's child process: ``sys.executable`` with these arguments
XATLAS_CHILD = ("-m", "kirikomi_assets.xatlas_child")


def _xatlas_in_child(part: MeshPart) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``xatlas.parametrize`` of ``part``'s rest-pose mesh, run in a process of its own
    (:mod:`kirikomi_assets.xatlas_child`): a crash of the native code is this mesh's error, not the command's end,
    and Ctrl+C or SIGTERM stop the child at once. Returns xatlas's (vmapping, indices, uvs).

    Where no child can be started the same way (a frozen application, no ``sys.executable``, a child that
    cannot import the package or xatlas), xatlas runs in this process, without the crash guard.
    """
    import io
    import subprocess

    from .notices import notice
    from .xatlas_child import XATLAS_FAILED

    faces = len(part.faces)
    vertices32, faces32 = _xatlas_positions(part.rest), part.faces.astype(np.uint32)
    if faces > ANNOUNCE_UNWRAP_FACES:
        notice(f"unwrapping hair mesh '{part.name}' ({faces:,} triangles) with xatlas: a first unwrap of a mesh this "
               "large may take minutes; the result is cached for the next run")
    if getattr(sys, "frozen", False) or not sys.executable:
        return _xatlas_here(part, vertices32, faces32)
    payload = io.BytesIO()
    np.savez(payload, vertices=vertices32, faces=faces32)
    try:
        child = subprocess.Popen([sys.executable, *_SAFE_PATH, *XATLAS_CHILD], stdin=subprocess.PIPE,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=_child_environment())
    except OSError:  # the interpreter cannot be started again (an embedded one)
        return _xatlas_here(part, vertices32, faces32)
    started = time.perf_counter()
    try:
        # the whole payload first, and stdin closed: the child reads all of it before it writes anything, and a
        # communicate() that timed out would not go on sending its input on a retry (the child would wait for
        # the rest for ever)
        try:
            child.stdin.write(payload.getvalue())
        except BrokenPipeError:  # the child ended early: its exit code and stderr say why, below
            pass
        try:
            child.stdin.close()
        except BrokenPipeError:  # the unwritten rest cannot be flushed to a child that is gone
            pass
        child.stdin = None
        wait = UNWRAP_HEARTBEAT_S if faces > ANNOUNCE_UNWRAP_FACES else None
        while True:  # an announced unwrap says every UNWRAP_HEARTBEAT_S that it is still at it
            try:
                out, err = child.communicate(timeout=wait)
                break
            except subprocess.TimeoutExpired:
                notice(f"still unwrapping hair mesh '{part.name}' with xatlas "
                       f"({time.perf_counter() - started:.0f} s; xatlas reports no progress of its own)")
    except BaseException:  # Ctrl+C, SIGTERM: the unwrap stops with the command
        child.kill()
        child.wait()
        raise
    code = child.returncode
    last = (err.decode(errors="replace").strip().splitlines() or ["no output"])[-1]
    crashed = code < 0 or code >= 0xC0000000  # a signal (POSIX) or an exception code (Windows: 0xC0000005)
    refused = code == 3 and last.startswith(XATLAS_FAILED)
    if (code != 0 and not crashed and not refused) or (code == 0 and not out):
        return _xatlas_here(part, vertices32, faces32)  # the child could not run (its environment), not the mesh
    if code != 0:
        raise _unwrap_failed(part, f"crashed ({f'signal {-code}' if code < 0 else f'exit code {code:#x}'})"
                             if crashed else f"failed ({last[len(XATLAS_FAILED):]})")
    with np.load(io.BytesIO(out)) as data:
        return data["vmapping"], data["indices"], data["uvs"]


#: xatlas loops forever on coordinates of 1e15 and more (a hostile file's, or a far-off scene's): positions
#: farther than this from the mesh's middle, or a mesh smaller than its inverse, are moved and scaled first
XATLAS_SAFE_EXTENT = 1e4


def _xatlas_positions(rest: np.ndarray) -> np.ndarray:
    """(V, 3) float32 positions for xatlas: the mesh as it is where its size is ordinary (results unchanged), else
    centred on its bounds' middle and scaled to a unit size (a parametrisation does not depend on where the mesh
    lies or its scale; float32 keeps its detail then). Non-finite coordinates (vertices no triangle uses) are 0."""
    points = np.asarray(rest, dtype=np.float64)
    finite = np.all(np.isfinite(points), axis=1)
    if not finite.any():
        return np.zeros(points.shape, dtype=np.float32)
    lo, hi = points[finite].min(axis=0), points[finite].max(axis=0)
    size = float(np.max(hi - lo))
    if finite.all() and np.max(np.abs(points)) <= XATLAS_SAFE_EXTENT and size >= 1.0 / XATLAS_SAFE_EXTENT:
        return points.astype(np.float32)
    out = np.zeros(points.shape, dtype=np.float64)
    out[finite] = (points[finite] - 0.5 * (lo + hi)) / (size if size > 0 else 1.0)
    return out.astype(np.float32)


#: the child does not put its working folder first on its path (Python 3.11+): a stray 'xatlas.py' or
#: 'kirikomi_assets/' in the folder a command runs in must not stand in for the installed ones
_SAFE_PATH = ("-P",) if sys.version_info >= (3, 11) else ()


def _child_environment() -> dict:
    """This process's environment, with the folders this process imports kirikomi_assets and xatlas from first on
    the child's PYTHONPATH (an install reachable only through ``sys.path`` works in the child too)."""
    import importlib.util

    here = Path(__file__).resolve().parents[1]
    spec = importlib.util.find_spec("xatlas")
    origin = Path(spec.origin).resolve().parent if spec is not None and spec.origin else None
    folders = [str(here)] + ([str(origin.parent if origin.name == "xatlas" else origin)] if origin else [])
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(folders + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    return env


def _xatlas_here(part: MeshPart, vertices32: np.ndarray, faces32: np.ndarray):
    """xatlas in this process (no crash guard); its Python-level refusals name the mesh."""
    import xatlas

    try:
        return xatlas.parametrize(vertices32, faces32)
    except (RuntimeError, ValueError) as exc:
        raise _unwrap_failed(part, f"failed ({type(exc).__name__}: {exc})") from exc


def _unwrap_failed(part: MeshPart, how: str):
    """The error of an unwrap of ``part`` that xatlas ``how`` ("crashed (signal 11)", "failed (...)")."""
    from .errors import InputError

    return InputError(f"hair mesh '{part.name}': xatlas {how} unwrapping its {len(part.faces):,} triangles, whose "
                      "own UVs are unusable; give the hair UVs that do not overlap (unwrap it in the DCC), or name "
                      "other hair meshes (--hair)")


def dilate(mask: np.ndarray, texels: int) -> np.ndarray:
    """Grow non-zero areas of (H, W) float32 by ``texels``: a 3x3 max filter, repeated (values are 8-bit).

    ``texels`` rounds of the 3x3 square max are one (2 texels + 1)-square max, separable into a row and a
    column pass of running maxima: the same values as Pillow's MaxFilter(3) repeated, at ~1 % of its time.
    """
    if texels <= 0:
        return mask
    img = np.round(np.clip(mask, 0, 1) * 255).astype(np.uint8)
    for axis in (0, 1):
        grown = img.copy()
        n = img.shape[axis]
        for shift in range(1, min(texels, n - 1) + 1):
            lead = [slice(None)] * 2
            lag = [slice(None)] * 2
            lead[axis], lag[axis] = slice(shift, None), slice(None, n - shift)
            np.maximum(grown[tuple(lag)], img[tuple(lead)], out=grown[tuple(lag)])
            np.maximum(grown[tuple(lead)], img[tuple(lag)], out=grown[tuple(lead)])
        img = grown
    return img.astype(np.float32) / 255.0


def load_artist_mask(path: str | os.PathLike, size: int | None = None) -> np.ndarray:
    """A painted mask resized to (size, size) (None: its own height), float32; 0 where black (max channel < 1/255)."""
    from .render.images import read_image

    img = read_image(path, grey=True)
    size = img.shape[0] if size is None else size
    if img.shape[-1] == 4:
        rgb = img[..., :3] * img[..., 3:4]
    else:
        rgb = img[..., :3]
    # the channels' maximum pairwise: numpy's reduction over a 3-long last axis is ~7x slower at 1024^2
    brightest = rgb[..., 0] if rgb.shape[-1] == 1 else np.maximum(np.maximum(rgb[..., 0], rgb[..., 1]), rgb[..., 2])
    allowed = brightest >= 0.5 / 255.0
    if allowed.shape != (size, size):
        resized = Image.fromarray(allowed.astype(np.uint8) * 255, mode="L").resize((size, size),
                                                                                   Image.Resampling.NEAREST)
        allowed = np.asarray(resized) > 127
    return allowed.astype(np.float32)


def hair_mask(uvs: np.ndarray, faces: np.ndarray, options: MaskOptions) -> np.ndarray:
    """The mask of one hair UV layout, shape (size, size), float32 in [0, 1]."""
    mask = dilate(rasterize_uv_triangles(uvs, faces, options.size), options.dilate)
    if options.artist_mask:
        mask = mask * load_artist_mask(options.artist_mask, options.size)
    return mask


def _material_key(name: str) -> str:
    return prim_name(name or "hair")


def _unwrapped(character, part: MeshPart, reason: str, options: MaskOptions):
    """``part`` re-meshed in place by an xatlas unwrap (its seams split vertices; the triangle order is kept, so
    ``corner_index`` still maps to the source's corners), as the hair target of the new layout."""
    from .setup import HairTarget

    cache = options.cache_dir if options.cache_dir is not None else default_cache_dir()
    vmapping, faces, uvs = unwrap_xatlas(part, cache)
    if part.corner_index is None:  # glTF: the corners are the triangles, in order
        part.corner_count = int(part.faces.size)
        part.corner_index = np.arange(part.faces.size).reshape(-1, 3)
    normals = part.vertex_normals()
    part.vertices = part.vertices[vmapping]
    part.normals = normals[vmapping]
    if part.rest_vertices is not None:
        part.rest_vertices = part.rest_vertices[vmapping]
    if part.skin_joints is not None:
        part.skin_joints, part.skin_weights = part.skin_joints[vmapping], part.skin_weights[vmapping]
    part.unwrap_vmapping = vmapping  # the glTF writer re-indexes the source primitive with it
    if part.uvs is not None:
        part.uvs = part.uvs[vmapping]
    part.extra_uvs = {k: v[vmapping] for k, v in part.extra_uvs.items()}
    part.faces = faces
    return HairTarget(part=part.name, usd_path=part.usd_path, material=character.material_name(part), uvs=uvs,
                      uv_source="xatlas", mask=np.zeros((1, 1), np.float32),
                      uv_reason=f"{reason}: unwrapped with xatlas")


def prepare_hair_targets(character, hair_parts: list[str], options: MaskOptions,
                         artist_masks: dict[str, str] | None = None) -> list:
    """UV checks, unwraps where needed, and one mask per hair material (per part when unwrapped).

    Parts whose UVs are unusable are re-meshed in place by the unwrap (xatlas splits vertices on
    seams; triangle order is kept, so ``corner_index`` still maps to the source's corners).

    Args:
        character: the loaded character (modified in place where hair is unwrapped).
        hair_parts: names of the hair meshes.
        options: mask options.
        artist_masks: material name (or "*" for all) -> painted mask file.
    Returns:
        list of :class:`~kirikomi_assets.setup.HairTarget`, ``mask_file`` set to ``masks/<name>.png``.
    """
    from .setup import HairTarget

    artist_masks = dict(artist_masks or {})
    if options.artist_mask:
        artist_masks.setdefault("*", options.artist_mask)
    targets = []
    coverage: dict[str, np.ndarray] = {}  # one rasterisation per part serves the UV check and the mask
    for name in hair_parts:
        part = character.part(name)
        problem = ""
        if options.unwrap == "auto":
            problem = _uv_shape_problem(part, part.uvs)
            if not problem:
                coverage[part.name] = rasterize_uv_triangles(part.uvs, part.faces, options.size)
                problem = _uv_overlap_problem(part, part.uvs, coverage[part.name])
        if options.unwrap == "always" or problem:
            if options.unwrap == "never":
                raise ParameterError(f"hair mesh '{part.name}': {problem}, and --unwrap never forbids fixing it")
            targets.append(_unwrapped(character, part, problem or "unwrap forced (--unwrap always)", options))
        else:
            targets.append(HairTarget(part=part.name, usd_path=part.usd_path, material=character.material_name(part),
                                      uvs=part.uvs, uv_source="source", mask=np.zeros((1, 1), np.float32),
                                      uv_reason="the mesh's own UVs are usable"))
    if options.unwrap == "auto":  # a material's hair on a sliver of its texture: too few texels for any band
        by_material: dict[str, list[int]] = {}
        for k, t in enumerate(targets):
            if t.uv_source == "source" and not (artist_masks.get(t.material) or artist_masks.get("*")):
                by_material.setdefault(t.material, []).append(k)
        for members in by_material.values():
            rasters = [coverage[targets[k].part] for k in members]
            # one part's own share, then the union's, then with the dilation (each only adds texels): the usual
            # hair stops at the first, one mean over its raster
            if any(float(np.mean(r)) >= MIN_LIT_SHARE for r in rasters):
                continue
            union = rasters[0] if len(rasters) == 1 else np.maximum.reduce(rasters)
            if float(np.mean(union)) >= MIN_LIT_SHARE:
                continue
            lit = float(np.mean(dilate(union, options.dilate) > 0))
            if lit < MIN_LIT_SHARE:
                why = (f"the UVs cover {lit:.3%} of the texture's texels with the mask's dilation, a sliver (a mask "
                       f"needs {MIN_LIT_SHARE:.1%})" if lit > 0 else "the UVs cover no texel of the texture")
                for k in members:
                    targets[k] = _unwrapped(character, character.part(targets[k].part), why, options)

    # one mask per material for parts on their own UVs (they share the texture); one per unwrapped part
    groups: dict[tuple[str, str], list] = {}
    for t in targets:
        groups.setdefault((t.material, "") if t.uv_source == "source" else (t.part, "_xatlas"), []).append(t)
    # material and mesh names come from the asset: each group gets its own safe, distinct file name
    stems = unique_file_stems([_material_key(name) + suffix for name, suffix in groups], "hair")
    for (_, members), key in zip(groups.items(), stems, strict=True):
        mask = None
        for t in members:
            raster = coverage.get(t.part) if t.uv_source == "source" else None
            if raster is None:
                raster = rasterize_uv_triangles(t.uvs, character.part(t.part).faces, options.size)
            mask = raster if mask is None else np.maximum(mask, raster)
        mask = dilate(mask, options.dilate)
        painted = artist_masks.get(members[0].material) or artist_masks.get("*")
        if painted:
            mask = mask * load_artist_mask(painted, options.size)
        for t in members:
            t.mask = mask
            t.mask_file = f"masks/{key}_mask.png"
    return targets


def generated_face_varying_uvs(character, target) -> tuple[np.ndarray, int]:
    """The generated UVs of an unwrapped hair part as a face-varying array over the source's corners.

    Returns (values shape (corner_count, 2), image convention; corner_count).
    """
    part = character.part(target.part)
    count = part.corner_count or int(part.corner_index.max()) + 1
    values = np.zeros((count, 2))
    values[part.corner_index.reshape(-1)] = target.uvs[part.faces.reshape(-1)]
    return values, count
