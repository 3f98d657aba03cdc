"""The pipeline steps chained: load -> fit -> masks -> attach (USD layer) -> previews -> summary.

Each step is a function with a typed options object; the CLI only parses options and calls these.
``process`` validates everything that can be refused (parameters, cameras, detection) before it
writes anything, and stages its files so a failed run leaves nothing half-written.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import __version__
from .band_color import auto_band_color
from .character import Character
from .demo import DemoOptions, generate_demo
from .errors import InputError, KirikomiWarning, ParameterError
from .fit import FitResult, detect_and_fit
from .geometry import distinct_indices
from .highlight import HighlightParams
from .masks import MIN_LIT_SHARE, MaskOptions, generated_face_varying_uvs, prepare_hair_targets
from .parameters import AUTO
from .render.camera import THESIS_VIEWS, Camera, named_camera
from .render.images import contact_sheet, write_exr, write_pixels_png, write_png
from .render.renderer import RenderOptions, RenderResult, render_view
from .render.scene import RenderScene, side_by_side
from .setup import HighlightSetup

Progress = Callable[[str, int, int], None]


def _no_progress(_msg: str, _i: int, _n: int) -> None:
    pass


@dataclass(frozen=True)
class FitOptions:
    """Overrides of detection: ``head`` mesh, ``hair`` meshes, meshes to ``exclude``, and the ``sphere``
    itself as (x, y, z, radius) in the asset's world coordinates (the thesis sets it by hand); ``auto_place``
    moves a band that hides from the front onto visible hair."""

    head: str | None = None
    hair: tuple[str, ...] = ()
    exclude: tuple[str, ...] = ()
    sphere: tuple[float, float, float, float] | None = None
    detector: str = "names"
    #: when the band at the given offset hides from the front (under headwear, off the hair), apply the
    #: offset and limits :func:`~kirikomi_assets.placement.band_placement` proposes
    auto_place: bool = False
    #: ``auto``: the format's convention unless the geometry clearly contradicts it (:mod:`.orientation`);
    #: ``convention``: the file's frame, always
    head_frame: str = "auto"

    def __post_init__(self) -> None:
        if self.head_frame not in ("auto", "convention"):
            raise ParameterError(f"head frame must be auto or convention, got {self.head_frame!r}")
        both = [n for n in self.hair if n in self.exclude] + ([self.head] if self.head in self.exclude else [])
        if both:
            raise ParameterError(f"mesh {', '.join(repr(n) for n in dict.fromkeys(both))} is both named (--hair/"
                                 "--head) and excluded (--exclude); give it one role")
        if self.head is not None and self.head in self.hair:
            raise ParameterError(f"mesh '{self.head}' is named both the head (--head) and hair (--hair); give it one "
                                 "role")


def load_character(asset: str | os.PathLike | None, demo: DemoOptions | None = None,
                   time: float | None = None) -> Character:
    """Load ``asset`` (posed at ``time`` seconds when given), or build the demo character when it is None."""
    if asset is None:
        if time is not None:
            raise InputError("the built-in demo character is not animated; --frame/--time need an asset")
        return generate_demo(demo)
    from .io import load

    character = load(asset, time=time)
    for warning in character.warnings:
        _warn(warning)
    return character


def _warn(message: str) -> None:
    import warnings

    warnings.warn(message, KirikomiWarning, stacklevel=3)


def kirikomi_layer_stage(path: str | os.PathLike):
    """The composed stage of ``path`` when it is a kirikomi layer (a USD file whose stage has KirikomiHighlightAPI
    applied), else None; callers read the character and the setup from this one stage."""
    from .io import identify

    if identify(path) != "usd":
        return None
    from .io.usd import open_stage
    from .usd_schema import find_highlight_prim

    stage = open_stage(path)
    return stage if find_highlight_prim(stage) is not None else None


def is_kirikomi_layer(path: str | os.PathLike) -> bool:
    """True when ``path`` is a USD file whose stage has KirikomiHighlightAPI applied."""
    return kirikomi_layer_stage(path) is not None


def _composes_anything(path: str) -> bool:
    """Whether a USD file's own root layer names any sublayer, reference or payload (no stage is composed:
    a file that names nothing cannot be a layer over other files)."""
    from pxr import Sdf, Tf

    try:
        layer = Sdf.Layer.FindOrOpen(path)
    except Tf.ErrorException:
        return False
    return layer is not None and bool(layer.GetCompositionAssetDependencies())


def composed_by_layers(files: list[str]) -> dict[str, str]:
    """Of ``files``, each one that a kirikomi layer among them composes -> that layer (as given in ``files``).

    What a layer composes is every layer its stage uses (sublayers, references and payloads, recursively: the
    converted geometry ``process`` writes beside it, a bake layer's base layer and that one's geometry). Those
    files are parts of the layer's stage, not assets of their own: read alone, bare geometry would be fitted
    afresh, and a VRM's hair known only by its skin weights would not be found. Files are matched by their real
    paths. A file that cannot be read is no layer here; checking it on its own reports why. A kirikomi layer is
    never a mere part: a bake layer's base layer carries its own stored setup, which a gate must check too (the
    bake layer may override it). A file composed by several layers is attributed to one that no other layer
    composes (a bake layer over its base's geometry).
    """
    from .errors import KirikomiError
    from .io import identify

    composers: dict[str, list[str]] = {}  # real path -> the layers among files composing it
    # real path -> whether it is checked on its own: a kirikomi layer, or unreadable (checking it reports why)
    on_its_own: dict[str, bool] = {}

    def is_layer_or_unreadable(f: str):
        """(whether ``f`` is checked on its own, its stage when it is a kirikomi layer)."""
        try:
            stage = kirikomi_layer_stage(f)
        except KirikomiError:
            return True, None
        return stage is not None, stage

    for f in files:
        try:
            # identify first: it refuses a FIFO or a device before USD opens anything
            if identify(f) != "usd" or not _composes_anything(f):
                continue
        except KirikomiError:
            continue
        root = os.path.realpath(f)
        on_its_own[root], stage = is_layer_or_unreadable(f)
        if stage is None:
            continue
        from .io.resources import package_file

        for layer in stage.GetUsedLayers():
            if layer.anonymous or not layer.realPath:
                continue
            real = os.path.realpath(package_file(layer.realPath))  # a .usdz's inner layer: the package
            if real != root and f not in composers.setdefault(real, []):
                composers[real].append(f)
    out = {}
    for f in files:
        real = os.path.realpath(f)
        by = composers.get(real)
        if not by:
            continue
        if real not in on_its_own:  # names no other file (geometry, a flattened layer): not opened above
            on_its_own[real] = is_layer_or_unreadable(f)[0]
        if not on_its_own[real]:
            out[f] = next((c for c in by if os.path.realpath(c) not in composers), by[0])
    return out


def run_inputs(asset: str | os.PathLike | None, mask_options: MaskOptions | None = None,
               extra: tuple[str | os.PathLike | None, ...] = ()) -> list[str]:
    """Every file a run reads: the asset and what it names, a painted mask, option files (``extra``).
    An output must never replace one of them."""
    from .io import input_files

    files = input_files(asset) if asset is not None else []
    if mask_options is not None and mask_options.artist_mask:
        files.append(str(mask_options.artist_mask))
    return files + [str(f) for f in extra if f]


def apply_sphere_override(fit: FitResult, sphere: tuple[float, float, float, float] | None) -> FitResult:
    """Replace the fitted sphere by one set by hand, (x, y, z, radius) in world coordinates."""
    if sphere is not None:
        from .setup import Sphere

        x, y, z, r = sphere
        fit.sphere = Sphere(center=np.array([x, y, z], dtype=np.float64), radius=r)
        fit.method = f"set with --sphere (the fit: {fit.method})"
    return fit


def warn_of_fit(character: Character, fit: FitResult) -> None:
    """Warn of what the fit found that did not stop it (``FitResult.warnings``, a frame taken from the geometry)."""
    for warning in fit.warnings:
        _warn(f"{character.source}: {warning}")
    if fit.frame_note:
        _warn(f"{character.source}: the head frame is taken from the geometry, not the file's convention: "
              f"{fit.frame_note}")


def build_setup(character: Character, params: HighlightParams, fit_options: FitOptions | None = None,
                mask_options: MaskOptions | None = None) -> tuple[FitResult, HighlightSetup]:
    """Fit the sphere, prepare hair UVs and masks: everything a render needs."""
    fit_options = fit_options or FitOptions()
    fit = detect_and_fit(character, head=fit_options.head, hair=list(fit_options.hair) or None,
                         exclude=list(fit_options.exclude), detector=fit_options.detector,
                         head_frame=fit_options.head_frame)
    apply_sphere_override(fit, fit_options.sphere)
    warn_of_fit(character, fit)
    hair = prepare_hair_targets(character, fit.hair_parts, mask_options or MaskOptions())
    for target in {t.mask_file: t for t in hair}.values():  # what validate's setup-sane fails, said here first
        lit = float(np.mean(target.mask > 0))
        if 0 < lit < MIN_LIT_SHARE:
            _warn(f"{character.source}: the hair mask {target.mask_file} lets the band show on {lit:.3%} of its texels "
                  f"(validate asks at least {MIN_LIT_SHARE:.1%}): the hair's UVs use a sliver of the texture; give "
                  "them more of it, or --unwrap always")
    auto_color, note = auto_band_color(character, hair)
    fit.band_color = note if params.color == AUTO else {"auto": False, "color": list(params.color)}
    if params.color == AUTO and note["problem"]:
        _warn(f"{character.source}: {note['problem']}")
    setup = HighlightSetup(sphere=fit.sphere, frame=fit.frame, params=params, world_up=character.world_up,
                           hair=hair, head_parts=fit.head_parts, auto_color=auto_color)
    fit.placement = check_placement(character, setup, fit_options.auto_place)
    return fit, setup


def check_placement(character: Character, setup: HighlightSetup, auto_place: bool) -> dict:
    """:func:`~kirikomi_assets.placement.band_placement` of the setup as rendered (posed at the character's
    time); a hidden band is a warning, or with ``auto_place`` its proposal becomes the setup's parameters."""
    from .placement import band_placement, placed_params
    from .rules import sphere_problems

    # the gate's own checks of the sphere (validate's setup-sane), said here before anything is written
    for message, _, _ in sphere_problems(character, setup):
        _warn(f"the sphere looks wrong: {message}; look at the previews, or name the head and hair (--head, "
              "--hair) or give the sphere (--sphere X,Y,Z,R)")
    placement = band_placement(character, render_setup(character, setup))
    if placement["hidden"]:
        if auto_place and placement["proposal"]:
            setup.params = placed_params(setup.params, placement)
            placement["applied"] = True
            placement["message"] += " (applied: --auto-place)"
        else:
            _warn(placement["message"] + "; --auto-place applies them")
    elif not placement["best_pixels"] and setup.params.width > 0 and setup.params.opacity > 0:
        # nothing to propose (a band asked for, not one set to nothing): the hair hides from the front (under
        # a helmet), or the head frame is wrong
        covering = [h["part"] for h in placement["hidden_by"] if h["kind"] == "occluder" and h["share"] >= 0.5
                    and h["part"] not in setup.head_parts]  # the head itself: a bald crown, not headwear
        _warn(placement["message"] + (
            f": '{covering[0]}' covers the hair where a band goes; if that is the design, no band shows (--set "
            "opacity=0 says so in the setup)"
            if covering else ": the front view shows no hair the band can be on; look at the previews (a wrong "
            "head frame: --head-frame convention)"))
    return placement


def fit_placement(character: Character, fit: FitResult, params: HighlightParams, auto_place: bool = False) -> dict:
    """:func:`check_placement` for a fit alone (``kirikomi fit``): the hair without masks (all allowed)."""
    from .setup import HairTarget

    hair = [HairTarget(part=name, usd_path="", material="", uvs=np.zeros((len(character.part(name).vertices), 2)),
                       uv_source="source", mask=np.ones((1, 1), np.float32)) for name in fit.hair_parts]
    setup = HighlightSetup(sphere=fit.sphere, frame=fit.frame, params=params, world_up=character.world_up,
                           hair=hair, head_parts=fit.head_parts)
    fit.placement = check_placement(character, setup, auto_place)
    if fit.placement["applied"]:
        fit.placement["parameters"] = {k: getattr(setup.params, k) for k in ("offset", "upper_limit", "lower_limit")}
    return fit.placement


def load_setup(asset: str | os.PathLike | None, params: HighlightParams | None,
               overrides: dict | None = None, fit_options: FitOptions | None = None,
               mask_options: MaskOptions | None = None,
               time: float | None = None) -> tuple[Character, HighlightSetup, FitResult | None]:
    """An asset or a written kirikomi layer -> (character, rest-pose setup, fit or None for a layer).

    For a layer, ``overrides`` (a dict from --params/--set) are applied over the stored parameters.
    Render with ``render_setup(character, setup)`` so the sphere follows the head at ``time``.
    """
    stage = kirikomi_layer_stage(asset) if asset is not None else None
    if stage is not None:
        from .io.usd import read_usd
        from .usd_schema import read_setup

        character = read_usd(asset, time=time, stage=stage)
        setup = read_setup(stage, character)
        setup.auto_color = auto_band_color(character, setup.hair)[0]  # for --set color=auto on a layer
        if overrides:
            setup.params = HighlightParams.from_dict(overrides, base=setup.params)
        if "baked" in setup.params.effects:  # a bake layer's view sets, only when the effect reads them
            from .bake import read_bake_view_sets

            read_bake_view_sets(stage, setup)
        if fit_options is not None and fit_options.auto_place:
            check_placement(character, setup, True)
        return character, setup, None
    character = load_character(asset, time=time)
    base = params or HighlightParams()
    if overrides:
        base = HighlightParams.from_dict(overrides, base=base)
    fit, setup = build_setup(character, base, fit_options, mask_options)
    return character, setup, fit


def head_motion(character: Character, setup: HighlightSetup) -> np.ndarray:
    """How the head moved from rest to ``character.time``, 4x4 (column vectors).

    The head joint's own motion where the source has one; otherwise the best rigid motion (with uniform
    scale) of the head meshes' vertices, which covers USD xform and point animation without a rig.
    """
    hint = character.head_hint
    if hint.joint_node >= 0 or not np.allclose(hint.motion, np.eye(4)) or not setup.head_parts:
        return hint.motion
    from .geometry import rigid_motion

    parts = [character.part(p) for p in setup.head_parts]
    rest = np.concatenate([p.rest for p in parts])
    posed = np.concatenate([p.vertices for p in parts])
    return rigid_motion(rest, posed)


def render_setup(character: Character, setup: HighlightSetup) -> HighlightSetup:
    """The setup to render ``character`` with: the rest setup carried by the head's motion at its time."""
    return setup.posed(head_motion(character, setup)) if character.time is not None else setup


def thesis_cameras(setup: HighlightSetup, fov_y: float = 30.0) -> list[Camera]:
    return [named_camera(v, setup.frame, setup.sphere, fov_y) for v in THESIS_VIEWS]


def render_views(character: Character, setup: HighlightSetup, cameras: list[Camera], options: RenderOptions,
                 progress: Progress = _no_progress) -> list[RenderResult]:
    for cam in cameras:
        cam.check_outside(setup.sphere)
    baked_for_camera = None
    if "baked" in setup.params.effects:  # the bake module only where the scene calls for it (~8 ms to import)
        from .bake import baked_for_camera
        for t in setup.hair:
            if t.baked is None and not t.bake_views:
                _warn(f"the 'baked' effect is asked for, but hair prim {t.usd_path or t.part} has no kirikomi:baked "
                      "texture (the one texture it maps) and no baked view set (kirikomi:bake:textures, which "
                      "kirikomi bake authors in OUT/kirikomi_bake.usda): it shows no band there")
    scene = RenderScene(character, setup, backend=options.backend)

    def one(cam: Camera) -> RenderResult:
        result = render_view(scene, baked_for_camera(setup, cam) if baked_for_camera else setup, cam, options)
        result.rgb8  # noqa: B018 - its 8-bit image, which every caller writes, converted on this thread too
        return result

    views = side_by_side(one, cameras)  # two at a time where there is a second core
    results = []
    for k, cam in enumerate(cameras):
        progress(f"rendering view '{cam.name}'", k, len(cameras))
        results.append(next(views))
    progress("rendered", len(cameras), len(cameras))
    return results


def write_view_images(results: list[RenderResult], out_dir: Path, *, exr: bool = False) -> dict:
    """Write one PNG (and EXR) per view under ``out_dir/previews/``; returns the files written."""
    from concurrent.futures import ThreadPoolExecutor

    from .naming import unique_file_stems

    files: dict[str, list[str]] = {"previews": []}
    # view names come from users (--camera name=...): one safe, distinct file name each
    stems = unique_file_stems([r.camera.name for r in results], "view")

    def write(job: tuple[RenderResult, str]) -> tuple[Path, Path | None]:
        r, stem = job
        png = write_pixels_png(out_dir / "previews" / f"{stem}.png", r.rgb8)
        return png, (write_exr(out_dir / "previews" / f"{stem}.exr", r.color, r.highlight) if exr else None)

    # zlib and numpy release the GIL: the encodes run side by side (5 previews: ~1.8x on 2 cores)
    with ThreadPoolExecutor(max_workers=max(1, min(4, os.cpu_count() or 1))) as pool:
        written = list(pool.map(write, zip(results, stems, strict=True)))
    for png, e in written:
        files["previews"].append(str(png.relative_to(out_dir)))
        if e is not None:
            files.setdefault("previews_exr", []).append(str(e.relative_to(out_dir)))
    return files


def write_contact_sheet(views: list[tuple[str, np.ndarray]], out_dir: Path, title: str = "") -> str:
    """Write ``out_dir/contact_sheet.png``: the labelled views, (name, (H, W, 3) uint8 sRGB) pairs, in order
    (tiles of 256 px when the views are larger); returns its path relative to ``out_dir``."""
    sheet = contact_sheet(views, title=title, columns=min(5, len(views)),
                          tile=256 if views[0][1].shape[1] > 256 else None)
    return str(write_pixels_png(out_dir / "contact_sheet.png", sheet).relative_to(out_dir))


def write_previews(results: list[RenderResult], out_dir: Path, *, exr: bool = False, title: str = "") -> dict:
    """Write one PNG (and EXR) per view and a labelled contact sheet; returns the files written."""
    files: dict[str, list[str] | str] = dict(write_view_images(results, out_dir, exr=exr))
    files["contact_sheet"] = write_contact_sheet([(r.camera.name, r.rgb8) for r in results], out_dir, title)
    return files


def write_masks(setup: HighlightSetup, out_dir: Path) -> list[str]:
    """Write each hair mask at its ``mask_file`` under ``out_dir``; a name that is not a plain relative path
    inside it is refused (mask names come from assets and layers)."""
    written = []
    for hair in setup.hair:
        parts = Path(hair.mask_file).parts
        if not parts or Path(hair.mask_file).is_absolute() or ".." in parts or "\\" in hair.mask_file:
            raise InputError(f"mask file name '{hair.mask_file}' of {hair.part} is not a path inside the output")
        if hair.mask_file not in written:
            write_png(out_dir / hair.mask_file, hair.mask)
            written.append(hair.mask_file)
    return written


def attach(character: Character, setup: HighlightSetup, layer_path: Path, home: Path | None = None) -> dict:
    """Write the parameter layer beside its geometry and masks; returns the files written.

    USD sources are referenced where they are; any other source is converted to ``geometry.usdc``
    beside the layer. ``home`` is the folder the layer will be read from when it is written elsewhere
    first (a batch store): the reference to a USD source is made relative to it.
    """
    from .io.usd import assign_usd_paths, write_usd_geometry
    from .usd_schema import write_parameter_layer

    out_dir = layer_path.parent
    files: dict = {}
    new_subsets: dict[str, tuple[str, np.ndarray]] = {}
    if character.format == "usd":
        geometry = Path(character.source)
        geometry_root = character.usd_root
        if not geometry_root:
            raise InputError(f"{character.source}: the stage has no root prim to reference")
        new_subsets = split_hair_subsets(character, setup)
    else:
        assign_usd_paths(character, "/Character")
        for hair in setup.hair:
            hair.usd_path = character.part(hair.part).usd_path
        textures: list[Path] = []
        geometry = write_usd_geometry(character, out_dir / "geometry.usdc", written=textures)
        geometry_root = "/Character"
        files["geometry"] = str(geometry.relative_to(out_dir))
        if textures:
            files["textures"] = [str(t.relative_to(out_dir)) for t in textures]
    files["masks"] = write_masks(setup, out_dir)
    generated = {h.usd_path: (*generated_face_varying_uvs(character, h),
                              character.part(h.part).usd_mesh_path or h.usd_path)
                 for h in setup.hair if h.uv_source == "xatlas"}
    up_axis = "Z" if abs(setup.world_up[2]) > 0.5 else "Y"
    hair_paths = [p for h in setup.hair for p in (h.usd_path, character.part(h.part).usd_mesh_path) if p]
    deinstance = tuple(i for i in character.usd_instances if any(p.startswith(i + "/") for p in hair_paths))
    write_parameter_layer(layer_path, setup, geometry=geometry, geometry_root=geometry_root,
                          layer_root=geometry_root, up_axis=up_axis, meters_per_unit=character.meters_per_unit,
                          generated_uvs=generated, home=home, new_subsets=new_subsets, deinstance=deinstance)
    files["layer"] = str(layer_path.relative_to(out_dir))
    return files


def split_hair_subsets(character: Character, setup: HighlightSetup) -> dict[str, tuple[str, np.ndarray]]:
    """GeomSubsets for hair that detection split out of a shared USD mesh (no prim of its own in the source).

    Each such hair target gets the path ``<mesh>/kirikomi_<name>`` (set on the target and its part, so the
    layer can apply ``KirikomiHairAPI`` there); returns ``{path: (mesh path, polygon indices)}`` for the layer
    to author as ``GeomSubset``s of family ``kirikomi:hair``, which the USD reader reads back as the same part.
    A polygon joins the hair when any of its triangles did (a subset holds whole faces).
    """
    from .io.usd import HAIR_SUBSET_FAMILY  # noqa: F401  (the family the layer writes; named there)
    from .naming import prim_name

    out: dict[str, tuple[str, np.ndarray]] = {}
    for hair in setup.hair:
        part = character.part(hair.part)
        if hair.usd_path or part.usd_path:
            hair.usd_path = hair.usd_path or part.usd_path
            continue
        if not part.usd_mesh_path or part.polygons is None:
            raise InputError(f"{character.source}: hair mesh '{part.name}' was split out of a mesh that cannot "
                             "hold a GeomSubset (no USD mesh or polygons)")
        base = f"{part.usd_mesh_path}/kirikomi_{prim_name(part.name)}"
        path, k = base, 1
        while path in out or any(p.usd_path == path for p in character.parts):
            k += 1
            path = f"{base}_{k}"
        part.usd_path = hair.usd_path = path
        out[path] = (part.usd_mesh_path, distinct_indices(part.polygons))
    return out


GLTF_FORMATS = ("gltf", "vrm0", "vrm1")


def attach_gltf(character: Character, setup: HighlightSetup, out_dir: Path, bake: dict | None = None) -> str:
    """Write ``<source stem>_kirikomi.glb`` (``.vrm`` for VRM) with the glTF extension; masks must exist in
    ``out_dir``. ``bake`` (see :func:`~kirikomi_assets.gltf_ext.write_gltf_with_highlight`) embeds baked views."""
    from .gltf_ext import write_gltf_with_highlight
    from .naming import file_stem

    source = Path(character.source)
    suffix = ".vrm" if character.format.startswith("vrm") or source.suffix.lower() == ".vrm" else ".glb"
    out = out_dir / f"{file_stem(source.stem, 'asset')}_kirikomi{suffix}"
    masks = {h.mask_file: (out_dir / h.mask_file).read_bytes() for h in setup.hair}
    write_gltf_with_highlight(character, setup, out, masks, bake=bake)
    return str(out.relative_to(out_dir))


@dataclass(frozen=True)
class ViewSpec:
    """Which views to render, resolved against the fitted sphere and head frame.

    Attributes:
        names: named views (``front``, ``face_up``, ... see ``render.camera``).
        sweep: ``("yaw=A:B:S", "pitch=A:B:S")`` orbit in the head frame.
        cameras: explicit cameras, each a tuple of ``key=value`` (eye, target, up, fov, name),
            world coordinates of the asset.
    Empty everywhere means the five thesis views.
    """

    names: tuple[str, ...] = ()
    sweep: tuple[str, ...] = ()
    cameras: tuple[tuple[str, ...], ...] = ()

    def __post_init__(self) -> None:
        """Unknown view names and malformed sweeps are refused here, before any asset is read."""
        from .render.camera import parse_sweep, view_angles

        for name in self.names:
            view_angles(name)
        parse_sweep(self.sweep)

    def resolve(self, setup: HighlightSetup, fov_y: float = 30.0) -> list[Camera]:
        from .errors import ParameterError
        from .render.camera import parse_camera, sweep_cameras

        cams = [named_camera(v, setup.frame, setup.sphere, fov_y) for v in self.names]
        if self.sweep:
            cams += sweep_cameras(setup.frame, setup.sphere, list(self.sweep), fov_y)
        for k, spec in enumerate(self.cameras):
            cams.append(parse_camera(list(spec), fov_y, name=f"camera{k + 1}", default_up=setup.world_up))
        if not cams:
            cams = thesis_cameras(setup, fov_y)
        names = [c.name for c in cams]
        if len(set(names)) != len(names):
            raise ParameterError(f"two views share a name ({', '.join(names)}); give cameras name=...")
        for c in cams:
            c.check_outside(setup.sphere)
        return cams


@dataclass(frozen=True)
class ProcessOptions:
    """Options of :func:`process`."""

    params: HighlightParams = field(default_factory=HighlightParams)
    fit: FitOptions = field(default_factory=FitOptions)
    mask: MaskOptions = field(default_factory=MaskOptions)
    render: RenderOptions = field(default_factory=RenderOptions)
    views: ViewSpec = field(default_factory=ViewSpec)
    exr: bool = False
    time: float | None = None
    layer_name: str = "kirikomi.usda"

    def __post_init__(self) -> None:
        # one file name inside OUT (any characters but separators, a leading dot and control characters): a
        # batch plan carries these options and may have been edited
        name = self.layer_name
        if not (isinstance(name, str) and name.strip() == name and not name.startswith(".")
                and not any(c in name for c in "/\\") and not any(ord(c) < 32 for c in name)
                and name.lower().endswith((".usda", ".usdc", ".usd"))):
            raise ParameterError(f"process option 'layer_name' must be one file name ending in .usda, .usdc or "
                                 f".usd (the layer is written inside the output folder), got {name!r}")


def summary_dict(character: Character, fit: FitResult | None, setup: HighlightSetup, files: dict,
                 cameras: list[Camera], timings: dict) -> dict:
    return {
        "kirikomi_assets": __version__,
        "source": character.source,
        "format": character.format,
        "units": {"meters_per_unit": character.meters_per_unit, "world_up": character.world_up.tolist()},
        "head": {"parts": fit.head_parts if fit else [], "method": fit.method if fit else "read from layer"},
        "hair": [{"part": h.part, "usd_path": h.usd_path, "material": h.material, "uv_source": h.uv_source,
                  "uv_reason": h.uv_reason, "mask": h.mask_file,
                  "mask_coverage": float(np.mean(h.mask > 0))} for h in setup.hair],
        "sphere": {"center": setup.sphere.center.tolist(), "radius": setup.sphere.radius},
        "head_frame": {"up": setup.frame.up.tolist(), "forward": setup.frame.forward.tolist(),
                       **({"from_geometry": fit.frame_note} if fit and fit.frame_note else {})},
        "parameters": setup.params.to_dict(),
        "band_color": (fit.band_color if fit else None) or {"auto": False, "color": list(setup.params.color)},
        "placement": fit.placement if fit else {},
        "occluders": fit.occluders if fit else [],
        "views": [c.to_dict() for c in cameras],
        "files": files,
        "candidates": [c.__dict__ for c in fit.candidates] if fit else [],
        "timings_s": {k: round(v, 4) for k, v in timings.items()},
    }


@dataclass
class PreparedAsset:
    """An asset loaded and set up, with its views resolved: everything ``process`` computes before it writes.

    Attributes:
        asset: the source path (None: the built-in demo).
        character: the loaded character, posed at ``options.time`` when one was given.
        fit: the detection and sphere fit.
        setup: the rest-pose setup (what the layer stores); ``posed``: the setup at the character's time.
        cameras: the resolved views, in the order they are rendered and shown.
        timings: seconds of ``load`` and ``fit_and_masks``.
    """

    asset: str | None
    character: Character
    fit: FitResult
    setup: HighlightSetup
    posed: HighlightSetup
    cameras: list[Camera]
    timings: dict[str, float]
    _scene: RenderScene | None = field(default=None, repr=False)
    _scene_backend: str = field(default="", repr=False)

    def scene(self, backend: str = "auto") -> RenderScene:
        """The render scene of the posed setup with visibility ``backend`` (``RenderOptions.backend``), built on
        first use and kept (the BVH is the costly part)."""
        if self._scene is None or self._scene_backend != backend:
            self._scene = RenderScene(self.character, self.posed, backend=backend)
            self._scene_backend = backend
        return self._scene

    @property
    def title(self) -> str:
        """The contact sheet's title, as ``process`` writes it."""
        name = Path(self.character.source).name if self.asset else "demo character"
        return f"kirikomi - {name}"


def prepare_asset(asset: str | os.PathLike | None, options: ProcessOptions | None = None,
                  overrides: dict | None = None, progress: Progress = _no_progress) -> PreparedAsset:
    """Load ``asset`` (the demo when None), fit, build masks and resolve the views; writes nothing.

    Refused parameters, detection and cameras fail here, before any output exists.
    """
    options = options or ProcessOptions()
    timings: dict[str, float] = {}
    t = time.perf_counter()
    progress("loading " + (str(asset) if asset else "the built-in demo character"), 0, 5)
    params = HighlightParams.from_dict(overrides, base=options.params) if overrides else options.params
    character = load_character(asset, time=options.time)
    timings["load"] = time.perf_counter() - t

    t = time.perf_counter()
    progress("finding head and hair, fitting the sphere, building masks", 1, 5)
    fit, setup = build_setup(character, params, options.fit, options.mask)
    timings["fit_and_masks"] = time.perf_counter() - t
    if options.fit.sphere is None:
        _warn_refit_of_a_layer(character, setup)
    posed = render_setup(character, setup)
    cameras = options.views.resolve(posed)
    return PreparedAsset(asset=None if asset is None else str(asset), character=character, fit=fit, setup=setup,
                         posed=posed, cameras=cameras, timings=timings)


def _warn_refit_of_a_layer(character: Character, setup: HighlightSetup) -> None:
    """A kirikomi layer given to ``process`` is fitted anew, like any asset: where the new sphere differs from the
    one it stores (``Character.stored_sphere``, read with its stage), say so and how to keep it (a converted
    geometry has no joints and may fit differently; a studio-tuned sphere would be lost)."""
    if character.stored_sphere is None:
        return
    stored, radius = character.stored_sphere
    moved = float(np.linalg.norm(stored - setup.sphere.center)) / radius
    if moved > 0.05 or abs(setup.sphere.radius / radius - 1.0) > 0.05:
        c = ",".join(f"{v:.6g}" for v in stored)
        _warn(f"{character.source} holds a kirikomi setup whose sphere (centre {np.round(stored, 4).tolist()}, "
              f"radius {radius:.4g}) this fit does not keep: process fits the geometry anew ({moved:.2f} radii "
              f"away); to keep the stored sphere pass --sphere {c},{radius:.6g}, or process the source asset")


def write_setup_files(prepared: PreparedAsset, out_dir: Path, layer_name: str = "kirikomi.usda",
                      home: Path | None = None) -> dict:
    """The layer, masks, converted geometry and (glTF/VRM sources) the glTF copy; returns the files written.
    ``home``: see :func:`attach`."""
    files = attach(prepared.character, prepared.setup, out_dir / layer_name, home=home)
    if prepared.character.format in GLTF_FORMATS:
        files["gltf"] = attach_gltf(prepared.character, prepared.setup, out_dir)
    return files


def process_summary(prepared: PreparedAsset, files: dict, timings: dict) -> dict:
    """``summary.json`` of a processed asset (``files`` relative to its folder, ``timings`` in seconds)."""
    character, posed = prepared.character, prepared.posed
    summary = summary_dict(character, prepared.fit, prepared.setup, files, prepared.cameras, timings)
    if character.time is not None:
        summary["time_s"] = character.time
        summary["sphere_at_time"] = {"center": posed.sphere.center.tolist(), "radius": posed.sphere.radius}
        summary["head_frame_at_time"] = {"up": posed.frame.up.tolist(), "forward": posed.frame.forward.tolist()}
    return summary


def process(asset: str | os.PathLike | None, out_dir: str | os.PathLike, options: ProcessOptions | None = None,
            overrides: dict | None = None, progress: Progress = _no_progress,
            extra_inputs: tuple[str | os.PathLike | None, ...] = ()) -> dict:
    """Run the whole pipeline on ``asset`` (the demo when None) into ``out_dir``; returns the summary.

    ``out_dir`` is committed whole (:func:`~kirikomi_assets.files.staged_directory`); ``extra_inputs`` are
    other files the caller read (a parameter file), which the output must not replace either.
    """
    from .files import OutputLock, check_output_dir

    options = options or ProcessOptions()
    check_output_dir(out_dir, [asset, *extra_inputs] if asset is not None else extra_inputs)  # fail fast
    with OutputLock(out_dir):  # a second writer of this OUT is refused now, not after the long work
        return _process(asset, out_dir, options, overrides, progress, extra_inputs)


def _process(asset, out_dir, options: ProcessOptions, overrides, progress: Progress, extra_inputs) -> dict:
    from .files import staged_directory, write_text_atomic
    from .render.renderer import start_job

    start_job()  # the same bytes on a re-run, also after other assets in this interpreter (renderer.kernels_for)

    prepared = prepare_asset(asset, options, overrides, progress)  # refusals happen before anything is written
    timings = dict(prepared.timings)
    out_dir = Path(out_dir)
    with staged_directory(out_dir, run_inputs(asset, options.mask, extra_inputs)) as stage_dir:
        t = time.perf_counter()
        progress("writing the USD layer and masks", 2, 5)
        files = write_setup_files(prepared, stage_dir, options.layer_name)
        timings["attach"] = time.perf_counter() - t

        t = time.perf_counter()
        results = render_views(prepared.character, prepared.posed, prepared.cameras, options.render,
                               progress=lambda m, i, n: progress(m, 3, 5))
        timings["render"] = time.perf_counter() - t
        t = time.perf_counter()
        progress("writing previews", 4, 5)
        files.update(write_previews(results, stage_dir, exr=options.exr, title=prepared.title))
        timings["write_previews"] = time.perf_counter() - t
        files["summary"] = "summary.json"
        summary = process_summary(prepared, files, timings)
        try:
            text = json.dumps(summary, indent=2, allow_nan=False)
        except ValueError as exc:  # a NaN reached the summary: refuse rather than write invalid JSON
            raise InputError(f"{prepared.character.source}: the summary holds a value that is not a number "
                             f"({exc})") from exc
        write_text_atomic(stage_dir / "summary.json", text + "\n")
    progress("done", 5, 5)
    return summary


def inspect_character(character: Character, detector: str = "names") -> dict:
    """What kirikomi sees in a loaded character, as JSON: units, bounds, head joint, joints and spring groups,
    every mesh with its material, UV state and the role detection gives it (with the reason).

    Detection runs as ``fit``/``process`` run it (it may split hair out of shared meshes, which then appear
    as meshes of their own); when it fails, the names alone are shown and ``problem`` says why.
    """
    from .errors import DetectionError
    from .fit import NameDetector
    from .masks import uv_problem

    lo, hi = character.bounds()
    problem = ""
    try:
        candidate_list = detect_and_fit(character, detector=detector).candidates
    except DetectionError as exc:
        candidate_list = NameDetector().classify(character)
        problem = str(exc)
    candidates = {c.part: c for c in candidate_list}
    hint = character.head_hint
    return {
        "source": character.source, "format": character.format,
        "units": {"meters_per_unit": character.meters_per_unit, "world_up": character.world_up.tolist()},
        "bounds": {"min": lo.tolist(), "max": hi.tolist()},
        "head_joint": {"name": hint.joint_name, "reason": hint.joint_reason,
                       "position": None if hint.joint_position is None else hint.joint_position.tolist(),
                       "forward": hint.forward.tolist()},
        "joints": len(character.joints),
        "spring_groups": sorted({j.spring_group for j in character.joints if j.spring_group}),
        "meshes": [{"name": p.name, **({"gltf_mesh": p.mesh_name} if p.mesh_name else {}), "path": p.path,
                    "triangles": int(len(p.faces)),
                    "material": character.material_name(p), "uvs": uv_problem(p) or "usable",
                    "skinned": p.skin_joints is not None,
                    "role": candidates[p.name].role, "taken": candidates[p.name].taken,
                    "reason": candidates[p.name].reason} for p in character.parts],
        "warnings": character.warnings,
        "problem": problem,
    }


def write_mask_files(character: Character, setup: HighlightSetup, out_dir: Path) -> list[str]:
    """The hair masks, plus each generated UV layout as an image (``masks/<hair>_xatlas_layout.png``) so an
    artist can paint a mask over it; returns the files written, relative to ``out_dir``."""
    from .masks import rasterize_uv_triangles
    from .naming import unique_file_stems

    files = write_masks(setup, out_dir)
    unwrapped = [hair for hair in setup.hair if hair.uv_source == "xatlas"]
    for hair, stem in zip(unwrapped, unique_file_stems([h.part for h in unwrapped], "hair"), strict=True):
        if hair.uv_source == "xatlas":
            size = hair.mask.shape[0]
            layout = rasterize_uv_triangles(hair.uvs, character.part(hair.part).faces, size)
            path = write_png(out_dir / "masks" / f"{stem}_xatlas_layout.png", layout)
            files.append(str(path.relative_to(out_dir)))
    return files
