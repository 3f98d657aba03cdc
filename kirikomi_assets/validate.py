"""``kirikomi validate``: render a sweep of views, measure the band on the pixels, apply rules.

A check's job is to say what is wrong with an asset, never to raise for it: rules return
:class:`Finding` objects (rule, severity, views, prim/node, measured value, threshold, message). An
asset that cannot be checked at all (unreadable, no hair, missing dependency) is reported with
``status = "error"`` and its reason, which is different from "the asset is wrong".

Measurements (:class:`ViewMeasure`) come from each rendered view's band image (the band opacity the
renderer composited) and its G-buffer, in pixels:

* ``length``: columns the band covers, over the sphere's projected diameter;
* ``position``: mean A.N of the sphere points behind the band's pixels (where the band sits on the head);
* ``curvature``: quadratic coefficient of the band's centre line, rows down, in projected radii
  (> 0: a cap, the middle higher; < 0: a cup);
* ``roughness``: RMS distance in pixels of the band's top and bottom edges from their own 7-pixel
  moving average (a drawn curve is ~0.3 px; a saw-toothed edge several px);
* ``off_hair`` / ``on_black``: band pixels on surfaces that are not hair by their geometry, or on texels
  the mask paints black. "Not hair by geometry" does not ask the names (a band on eyebrows whose material
  is ``Hair_02`` is off the hair): pieces of the setup's hair that are small, below the scalp and on the face
  (:func:`~kirikomi_assets.fit.facial_pieces`, on the setup's own sphere), and every non-hair surface;
* ``band_place_pixels`` / ``covered_by``: pixels of the band's place on the sphere (eq. 2.1 without the hair)
  and, where it does not show on visible hair, what covers it (an occluding part nearer than the sphere's
  surface, a surface on or behind it where the band lies off the hair, or hair with a black mask texel; the
  largest four), so a missing band is reported with what hides it; ``covered_share``: all of it together.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .errors import KirikomiError
from .geometry import distinct_indices
from .highlight import band_inside
from .validation_api import SEVERITIES, Finding, SweepContext, ViewMeasure

DEFAULT_SWEEP = ("yaw=-180:180:45", "pitch=-30:30:30")
#: views every rule set can rely on (yaw, pitch)
REQUIRED_VIEWS = {"front": (0.0, 0.0), "back": (180.0, 0.0), "side": (90.0, 0.0), "face_up": (0.0, -30.0),
                  "face_down": (0.0, 30.0)}


# ---------------------------------------------------------------------------------------------------
# measuring
# ---------------------------------------------------------------------------------------------------
def _moving_average(a: np.ndarray, k: int = 7) -> np.ndarray:
    pad = k // 2
    padded = np.pad(a, pad, mode="edge")
    return np.convolve(padded, np.ones(k) / k, mode="valid")


def _edge_roughness(band: np.ndarray, hair: np.ndarray | None = None) -> float | None:
    """RMS of top/bottom edge rows from their moving average over contiguous column runs, pixels.

    Args:
        band: shape (H, W), bool: the band's pixels.
        hair: shape (H, W), float in [0, 1]: the hair's coverage (``RenderResult.hair``), or None.
    Runs are separated where the hair has gaps (the face showing between bangs): a gap is not roughness,
    but each run's edge must be a smooth curve. With ``hair``, an edge is the band's own only where hair goes
    on beyond it; where the band stops at the hair's silhouette (a low-poly hairline, the fringe's tips) the
    edge is the hair's outline, which the band cannot smooth, and those columns of that edge are left out.
    Bands under 100 pixels are too thin to judge.
    """
    cols = np.flatnonzero(band.any(axis=0))
    if len(cols) < 12 or band.sum() < 100:
        return None
    residuals = []
    height = band.shape[0]
    rows = np.arange(height)[:, None]
    runs = np.split(cols, np.flatnonzero(np.diff(cols) > 1) + 1)
    for run in runs:
        if len(run) < 9:
            continue
        run = run[2:-2]  # the tapered tips are where the band ends, not its edge
        sub = band[:, run]
        top = np.where(sub, rows, height).min(axis=0)
        bottom = np.where(sub, rows, -1).max(axis=0)
        for edge, beyond in ((top, top - 1), (bottom, bottom + 1)):
            if hair is None:
                pieces = [edge]
            else:  # the columns where hair lies just beyond this edge, in runs of their own
                inside = (beyond >= 0) & (beyond < height)
                inside[inside] = hair[beyond[inside], run[inside]] > 0.5
                keep = np.flatnonzero(inside)
                pieces = [edge[k] for k in np.split(keep, np.flatnonzero(np.diff(keep) > 1) + 1) if len(k) >= 9]
            for piece in pieces:
                piece = piece.astype(float)
                residuals.append(piece - _moving_average(piece))
    if not residuals:
        return None
    r = np.concatenate(residuals)
    return float(np.sqrt(np.mean(r**2)))


def measure_view(result, setup, not_hair_faces: np.ndarray, name: str, yaw: float, pitch: float,
                 part_names: list[str] | None = None) -> ViewMeasure:
    """Measure the band in one rendered view (``result`` rendered with ``keep_buffers=True``).

    Args:
        not_hair_faces: shape (F_scene,), bool, per face of the render scene: not hair by its geometry
            (:func:`not_hair_faces`); a band pixel there counts as off the hair.
        part_names: names of the scene's parts in order, for naming what covers the band's place.
    """
    from .placement import cover_of, pixel_cover
    from .render.buffers import intersect_sphere

    opacity = max(setup.params.opacity, 1e-6)
    band = result.highlight > 0.5 * opacity
    h, w = band.shape
    fb = result.buffers
    count = int(band.sum())
    cam = result.camera
    # projected sphere: radius in pixels from the angular radius
    dist = float(np.linalg.norm(cam.eye - setup.sphere.center))
    ang = np.arcsin(min(1.0, setup.sphere.radius / dist))
    radius_px = np.tan(ang) / np.tan(np.radians(cam.fov_y) / 2) * (h / 2)
    cols = np.flatnonzero(band.any(axis=0))
    length = float(len(cols) / (2 * radius_px)) if count else 0.0
    position = curvature = None
    if count:
        # which sphere points the band's pixels show (pixel centres, not supersamples)
        from .render.buffers import PASSES

        # one ray per pixel: the render's own rays are the pixel centres' (no second pass)
        sphere = fb._cache.get("sphere") if fb.width == w else None
        by, bx = np.nonzero(band)
        y0, y1, x0, x1 = sphere["rect"] if sphere is not None else (0, 0, 0, 0)
        if sphere is not None and by.min() >= y0 and by.max() < y1 and bx.min() >= x0 and bx.max() < x1:
            # the highlight pass met the sphere at these very pixels (the band lies on visible hair, inside that
            # pass's rectangle), from the same eye along the same rays: its hits are the ones to measure
            hit, normal = sphere["hit"][by - y0, bx - x0], sphere["normal"][:, by - y0, bx - x0]
        else:  # the render's rays where it has one per pixel, else the pixel centres' of a grid of the image's size
            rays = fb.get("rays") if fb.width == w else PASSES["rays"](type(fb)(fb.scene, setup, cam, w, h))
            hit, normal = intersect_sphere(cam.eye - setup.sphere.center, rays.reshape(h, w, 3)[band],
                                           setup.sphere.radius)
        if hit.any():
            position = float((setup.frame.up @ normal[:, hit]).mean())
        if len(cols) >= 8:
            # each column's mean band row, all columns at once (sums of whole rows: the same floats)
            sub = band[:, cols]
            centre_rows = (np.arange(h)[:, None] * sub).sum(axis=0) / sub.sum(axis=0)
            x = (cols - w / 2) / radius_px
            y = (centre_rows - h / 2) / radius_px
            curvature = float(np.polyfit(x, y, 2)[0])
    # band pixels on surfaces that are not hair by their geometry, and on black mask texels (pixel-centre buffers)
    off_hair = on_black = 0
    off_parts: list[str] = []
    s = fb.width // w
    names = part_names or [f"part{k}" for k in range(len(fb.scene.part_color))]
    if count and s >= 1:
        px = fb.get("pixels")
        idx = px["index"]
        ys, xs = np.divmod(idx, fb.width)
        sample_band = band[ys // s, xs // s]
        off = sample_band & (not_hair_faces[px["face"]] | ~px["hair"])
        off_hair = len(distinct_indices((ys // s * w + xs // s)[off], h * w))
        off_parts = sorted({names[k] for k in np.flatnonzero(np.bincount(px["part"][off], minlength=len(names)))})
        from .render.effects import sample_hair_textures

        hair_idx, mask_value = sample_hair_textures(fb, fb.scene.masks, fill=1.0)
        hy, hx = np.divmod(hair_idx, fb.width)
        black = mask_value <= 0
        on_black = len(distinct_indices((hy // s * w + hx // s)[black & band[hy // s, hx // s]], h * w))
    # the band's place on the sphere, hair or not, and what covers it where it does not show
    cover = pixel_cover(fb, setup, names)
    place = band_inside(cover["normal"], setup.frame.up, cover["terms"], setup.params) & cover["hit"]
    cover_all = cover_of(cover, place)
    covered_by, covered_share = cover_all[:4], min(1.0, round(sum(c["share"] for c in cover_all), 4))
    return ViewMeasure(name=name, yaw=yaw, pitch=pitch, band_pixels=count, length=length, position=position,
                       curvature=curvature, roughness=_edge_roughness(band, result.hair), off_hair=off_hair,
                       on_black=on_black,
                       columns=int(len(cols)), band_place_pixels=int(place.sum()) // max(s * s, 1),
                       covered_by=covered_by, covered_share=covered_share, off_hair_parts=off_parts)


@dataclass(frozen=True)
class ValidateOptions:
    """Options of :func:`validate_asset`."""

    sweep: tuple[str, ...] = DEFAULT_SWEEP
    rules: tuple[str, ...] = ()  # empty: all registered
    size: int = 192
    overrides: dict | None = None
    config: dict | None = None
    keep_images: bool = True
    backend: str = "auto"  # primary visibility: auto, embree or raster (render.scene.BACKENDS)

    def __post_init__(self) -> None:
        from .errors import ParameterError

        if not isinstance(self.size, int) or not 16 <= self.size <= 4096:
            raise ParameterError(f"validate option 'size' must be a whole number of pixels in [16, 4096], "
                                 f"got {self.size!r}")


def _json_constant(name: str):
    raise ValueError(f"{name} is not JSON")


def load_config(path: str | os.PathLike) -> dict:
    """Read and check a studio config file (``--config``): a regular JSON file of the shape :func:`check_config`
    describes."""
    from .errors import InputError
    from .io.resources import read_option_file

    raw = read_option_file(path, "validate config")
    try:
        config = json.loads(raw.decode("utf-8"), parse_constant=_json_constant)
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: a config must be UTF-8 JSON ({exc.reason})") from exc
    except RecursionError as exc:
        raise InputError(f"{path}: the config is nested too deeply to read") from exc
    except ValueError as exc:
        raise InputError(f"{path}: not a readable JSON config ({exc})") from exc
    check_config(config, str(path))
    return config


#: the keys of a validate config (:func:`check_config`)
CONFIG_KEYS = ("rules", "sweep")


def check_config(config, where: str = "config") -> None:
    """Refuse a config that is not ``{"rules": {ID: {"severity": S, "thresholds": {NAME: number}}},
    "sweep": ["yaw=A:B:S", ...]}`` (every part optional), naming the part that is wrong."""
    import math

    from . import plugins
    from .errors import ParameterError

    def fail(part: str, problem: str) -> ParameterError:
        return ParameterError(f"{where}: {part} {problem}")

    if not isinstance(config, dict):
        raise fail("the config", f"must be a JSON object, got {type(config).__name__}")
    # a misspelt key would be ignored, and the gate would run without the settings it names ("$schema" and
    # "_comment"-style keys are the usual notes)
    for key in config:
        if key not in CONFIG_KEYS and not str(key).startswith(("$", "_")):
            raise fail(f"'{key}'", f"is not a config key; keys: {', '.join(CONFIG_KEYS)} (notes: '_' or '$' first)")
    rules = config.get("rules", {})
    if not isinstance(rules, dict):
        raise fail("'rules'", "must be an object of rule id -> settings")
    known = plugins.names("rules")
    for rule_id, entry in rules.items():
        if rule_id not in known:
            raise fail(f"rules.{rule_id}", f"is not a rule; rules: {', '.join(known)}")
        if not isinstance(entry, dict):
            raise fail(f"rules.{rule_id}", "must be an object with 'severity' and/or 'thresholds'")
        for key in entry:
            if key not in ("severity", "thresholds") and not str(key).startswith(("$", "_")):
                raise fail(f"rules.{rule_id}.{key}", "is not a rule setting; settings: severity, thresholds")
        if "severity" in entry and entry["severity"] not in SEVERITIES:
            raise fail(f"rules.{rule_id}.severity", f"must be one of {', '.join(SEVERITIES)}")
        thresholds = entry.get("thresholds", {})
        if not isinstance(thresholds, dict):
            raise fail(f"rules.{rule_id}.thresholds", "must be an object of name -> number")
        for name, value in thresholds.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise fail(f"rules.{rule_id}.thresholds.{name}", f"must be a finite number, got {value!r}")
    if "sweep" in config:
        sweep = config["sweep"]
        if not isinstance(sweep, list) or not sweep or not all(isinstance(v, str) for v in sweep):
            raise fail("'sweep'", 'must be a non-empty list of ranges such as ["yaw=-180:180:45", "pitch=-30:30:30"]')


def _sweep_views(setup, sweep: tuple[str, ...]) -> list[tuple[str, float, float]]:
    from .render.camera import parse_sweep

    yaws, pitches = parse_sweep(sweep)
    views = {}
    for name, (y, p) in REQUIRED_VIEWS.items():
        views[(y, p)] = name
    for p in pitches:
        for y in yaws:
            y = ((y + 180) % 360) - 180 if abs(y) > 180 else y
            key = (180.0 if y == -180.0 else y, p)
            views.setdefault(key, f"yaw{key[0]:+.0f}_pitch{p:+.0f}")
    return sorted(((n, y, p) for (y, p), n in views.items()), key=lambda v: (v[2], v[1]))


def _raw_attributes(stage) -> dict:
    """The stored ``kirikomi:`` attributes of the highlight prim of ``stage`` as they are (no clamping)."""
    from .usd_schema import NS, find_highlight_prim

    prim = find_highlight_prim(stage)
    out = {}
    for attr in prim.GetAttributes():
        if attr.GetName().startswith(NS):
            v = attr.Get()
            out[attr.GetName()[len(NS):]] = list(v) if hasattr(v, "__len__") and not isinstance(v, str) else v
    out["_prim"] = str(prim.GetPath())
    return out


def prepare(path: str, options: ValidateOptions):
    """Load an asset or layer and its setup; for a layer, out-of-range stored values are clamped."""
    from .pipeline import kirikomi_layer_stage, load_setup

    raw: dict = {}
    stage = kirikomi_layer_stage(path)  # opened once: the character, the setup and the raw values read it
    is_layer = stage is not None
    if is_layer:
        raw = _raw_attributes(stage)
        from .io.usd import read_usd
        from .parameters import tolerant_values
        from .usd_schema import read_setup

        character = read_usd(path, stage=stage)
        setup = read_setup(stage, character, values=tolerant_values(raw))
        if options.overrides:
            from .band_color import auto_band_color
            from .highlight import HighlightParams

            setup.auto_color = auto_band_color(character, setup.hair)[0]  # for color=auto among the overrides
            setup.params = HighlightParams.from_dict(options.overrides, base=setup.params)
    else:
        character, setup, _ = load_setup(path, None, options.overrides)
    return character, setup, raw, is_layer


def not_hair_faces(character, setup) -> tuple[np.ndarray, dict[str, str]]:
    """Per face of the render scene (parts with triangles, in order), whether it is not hair by its geometry:
    every non-hair part, and the pieces of the setup's hair parts that :func:`~kirikomi_assets.fit.facial_pieces`
    calls eyebrows or lashes, or :func:`~kirikomi_assets.fit.headwear_pieces` a hat or a halo, on the setup's
    own sphere. Names are not asked. Returns ((F_scene,) bool; hair part -> why, for the parts with such
    pieces)."""
    from .fit import facial_pieces, headwear_pieces

    hair = {h.part for h in setup.hair}
    parts = [p for p in character.parts if len(p.faces)]
    hair_parts, pieces = [p for p in parts if p.name in hair], {}
    facial = facial_pieces(hair_parts, setup.sphere, setup.frame, pieces)
    for name, (drop, why) in headwear_pieces(hair_parts, setup.sphere, setup.frame, pieces).items():
        if name in facial:
            drop, why = drop | facial[name][0], f"{facial[name][1]}; {why}"
        facial[name] = (drop, why)
    out = []
    for part in parts:
        if part.name not in hair:
            out.append(np.ones(len(part.faces), dtype=bool))
        else:
            out.append(facial[part.name][0] if part.name in facial else np.zeros(len(part.faces), dtype=bool))
    return (np.concatenate(out) if out else np.zeros(0, dtype=bool)), {k: v[1] for k, v in facial.items()}


class ShadedViews(Mapping):
    """The sweep's shaded views by name, (3, H, W) float32 linear RGB, each rendered on first look.

    The measures need the band and the visibility buffers, not the surface shading (a fifth of a sweep view's
    time): the sweep renders without it, and a rule (or report) that looks at a picture gets that view rendered
    whole then, with every effect of the setup, as the eager sweep would have drawn it. A read-only Mapping, not
    a dict (``dict(images)`` makes one, rendering every view); membership and ``len`` render nothing.
    """

    def __init__(self, scene, setup, cameras: dict, options):
        self._scene, self._setup, self._cameras, self._options = scene, setup, cameras, options
        self._done: dict[str, np.ndarray] = {}

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self._done:
            from .render.renderer import render_view

            self._done[name] = render_view(self._scene, self._setup, self._cameras[name], self._options).color
        return self._done[name]

    def __contains__(self, name: object) -> bool:  # without rendering (Mapping's would look the view up)
        return name in self._cameras

    def __iter__(self):
        return iter(self._cameras)

    def __len__(self) -> int:
        return len(self._cameras)


def _built_in_effects(setup) -> list | None:
    """The setup's enabled effects when every one is built in (kirikomi knows what each reads and draws), else
    None (a third-party effect may read the shaded colours, or draw anywhere)."""
    from .render.renderer import FUSED_EFFECTS, enabled_effects

    effects = enabled_effects(setup.params.effects)
    return effects if all(type(e) in FUSED_EFFECTS for e in effects) else None


def _band_on_the_sphere_only(setup) -> bool:
    """Whether every effect is a built-in one and the band is the sphere's own (not a baked texture's)."""
    effects = _built_in_effects(setup)
    return effects is not None and "baked" not in {e.name for e in effects}


def _without_surface(setup):
    """``setup`` rendering only what the measures read: its effects without the built-in surface shading, when
    every effect is a built-in one (none of which reads the shaded colours); else ``setup`` itself (a third-party
    effect may read them: the band it draws then depends on the shading)."""
    from .render.effects import BaseShading

    effects = _built_in_effects(setup)
    if effects is None or not any(type(e) is BaseShading for e in effects):
        return setup
    names = tuple(e.name for e in effects if type(e) is not BaseShading)
    return dataclasses.replace(setup, params=dataclasses.replace(setup.params, effects=names))


def measure_sweep(character, setup, views, size: int, not_hair: np.ndarray | None = None, backend: str = "auto",
                  shaded: bool = True):
    """Render and measure every view; ``not_hair`` per scene face (default: :func:`not_hair_faces`).

    Returns (measures, images by view name): with ``shaded`` the images are rendered with the measures, else
    the sweep leaves the surface shading out and ``images`` renders a view when it is looked at
    (:class:`ShadedViews`); the measures are the same either way.
    """
    from .render.camera import orbit_camera
    from .render.renderer import RenderOptions, render_view
    from .render.scene import RenderScene, side_by_side

    scene = RenderScene(character, setup, backend=backend)
    names = [p.name for p in character.parts if len(p.faces)]
    if not_hair is None:
        not_hair = not_hair_faces(character, setup)[0]
    options = RenderOptions(width=size, height=size)
    cameras = {name: orbit_camera(setup.frame, setup.sphere, yaw, pitch, name=name) for name, yaw, pitch in views}
    measured = setup if shaded else _without_surface(setup)
    # the measures read the band and its place on the sphere (and a pixel around them): without pictures to keep,
    # and with only built-in effects drawing the band where the sphere is (a baked band is mapped by its texture
    # onto hair the sphere may not cover), the sweep traces only the rays near the sphere (fewer hit pixels)
    measuring = dataclasses.replace(options, near_sphere=not shaded and _band_on_the_sphere_only(setup))

    def one(view: tuple[str, float, float]):
        name, yaw, pitch = view
        result = render_view(scene, measured, cameras[name], measuring, keep_buffers=True)
        return measure_view(result, measured, not_hair, name, yaw, pitch, names), result.color

    done = list(side_by_side(one, views))  # two at a time where there is a second core, in order
    measures = [m for m, _ in done]
    if not shaded:
        return measures, ShadedViews(scene, setup, cameras, options)
    images = {v[0]: color for v, (_, color) in zip(views, done, strict=True)}
    return measures, images


def validate_setup(character, setup, options: ValidateOptions | None = None, *, path: str = "",
                   raw_attributes: dict | None = None, is_layer: bool = False) -> dict:
    """Validate a setup already in memory (the studio's live checks, the batch runner); returns the same
    JSON-able result as :func:`validate_asset`. Raises :class:`KirikomiError` when it cannot be checked."""
    from . import plugins
    from .validation_api import rule_settings

    options = options or ValidateOptions()
    raw = raw_attributes or {}
    views = _sweep_views(setup, options.sweep)
    not_hair, why = not_hair_faces(character, setup)
    measures, images = measure_sweep(character, setup, views, options.size, not_hair, options.backend,
                                     shaded=options.keep_images)
    context = SweepContext(path=path, character=character, setup=setup,
                           detected_hair=[h.part for h in setup.hair], views=measures, images=images,
                           raw_attributes=raw, is_layer=is_layer, not_hair=why,
                           view_size=(options.size, options.size))
    rule_ids = list(options.rules) or plugins.names("rules")
    findings: list[Finding] = []
    for rule_id in rule_ids:
        rule = plugins.load("rules", rule_id)()
        severity, thresholds = rule_settings(rule, options.config)
        for f in rule.check(context, thresholds):
            f.severity = f.severity or severity
            if f.severity != "info":
                f.severity = severity if f.severity == "default" else f.severity
            findings.append(f)
    worst = max((SEVERITIES.index(f.severity) for f in findings), default=-1)
    result: dict = {"path": path, "status": "failed" if worst == 2 else ("warnings" if worst == 1 else "passed"),
                    "findings": [asdict(f) for f in findings], "views": [asdict(v) for v in measures], "error": "",
                    "sphere": {"center": setup.sphere.center.tolist(), "radius": setup.sphere.radius},
                    "parameters": setup.params.to_dict()}
    if options.keep_images:
        result["_images"] = images
    return result


def validate_asset(path: str | os.PathLike, options: ValidateOptions | None = None) -> dict:
    """Validate one asset or layer; returns a JSON-able result (never raises for a bad asset)."""
    import warnings

    from .render.renderer import start_job

    options = options or ValidateOptions()
    path = str(path)
    start_job()  # which views take the compiled path depends on this asset alone (a --jobs worker did others)
    # what loading and fitting warn about goes into the report too, and names the asset: in a folder's run
    # "the band at offset 0.45 shows on only 19 % ..." said nothing of which file it was
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            character, setup, raw, is_layer = prepare(path, options)
            result = validate_setup(character, setup, options, path=path, raw_attributes=raw, is_layer=is_layer)
        except KirikomiError as exc:  # with its advice (name the hair with --hair ...): the CLI says where it goes
            result = _error_result(path, exc.with_advice())
        except Exception as exc:  # noqa: BLE001 - a bug or a library failure is this asset's error, not the run's end
            result = _error_result(path, f"could not be checked: {type(exc).__name__}: {exc}")
    said = {}
    for w in caught:
        text = str(w.message)
        said.setdefault(text if text.startswith(path) else f"{path}: {text}", w.category)
    result["warnings"] = list(said)
    for text, category in said.items():
        warnings.warn(text, category if issubclass(category, Warning) else UserWarning, stacklevel=2)
    return result


def _error_result(path: str, message: str) -> dict:
    return {"path": path, "status": "error", "findings": [], "views": [], "error": message}


def walk_paths(paths: list[str]) -> tuple[list[str], list[dict]]:
    """PATHs -> (the files to check, the files found in folders and not checked on their own).

    Files named are checked as given. Folders are expanded recursively to every file a registered loader reads,
    sorted, but for hidden files and folders (a name starting with '.': a batch's store, .git) and the files a
    kirikomi layer among the PATHs composes
    (:func:`~kirikomi_assets.pipeline.composed_by_layers`: the layer's converted geometry; a kirikomi layer,
    such as a bake layer's base, is always checked on its own):
    those are checked as parts of that layer's stage. Each skipped file is ``{"path", "composed_by", "reason"}``.
    """
    from .io import asset_suffixes

    found: list[tuple[str, bool]] = []  # (file, found in a folder)
    for p in paths:
        path = Path(p)
        if path.is_dir():
            suffixes = asset_suffixes()  # every loader's, third-party ones too: only a folder needs them
            # everything named like an asset that is not a folder: a FIFO or a dangling link gets its own error;
            # hidden files and folders are not (a batch's .batch store and staging folders, .git), as batch does
            found += sorted((str(f), True) for f in path.rglob("*") if f.suffix.lower() in suffixes and not f.is_dir()
                            and not any(part.startswith(".") for part in f.relative_to(path).parts))
        else:
            found.append((str(path), False))
    composed: dict[str, str] = {}
    if any(walked for _, walked in found):
        from .pipeline import composed_by_layers

        composed = composed_by_layers([f for f, _ in found])
    files, skipped = [], []
    for f, walked in found:
        if walked and f in composed:
            skipped.append({"path": f, "composed_by": composed[f],
                            "reason": f"composed by the kirikomi layer {composed[f]}, checked as part of its stage"})
        else:
            files.append(f)
    return files, skipped


def expand_paths(paths: list[str]) -> list[str]:
    """The files :func:`walk_paths` checks: files as given, folders expanded (without the files their kirikomi
    layers compose)."""
    return walk_paths(paths)[0]


def _worker(args):
    """One asset in a worker process: its result, and the warnings it raised for the parent to show as its own
    (a spawned worker would print them in Python's format, with a source line)."""
    import warnings

    from .notices import listening

    path, options = args
    notices: list[str] = []  # the library's progress notices (a long unwrap), shown by the parent
    with listening(notices.append), warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = validate_asset(path, options)
    return result, [(str(w.message), w.category if issubclass(w.category, Warning) else UserWarning)
                    for w in caught], notices


def check_options(options: ValidateOptions) -> None:
    """Refuse a bad rule selection or studio config before any asset is read (a usage error, not a finding)."""
    from . import plugins
    from .limits import RENDER_BYTES_PER_RAY, SWEEP_BYTES_PER_PIXEL, check_memory
    from .validation_api import rule_settings

    if options.config is not None:
        check_config(options.config)
    for rule_id in list(options.rules) or plugins.names("rules"):
        rule_settings(plugins.load("rules", rule_id)(), options.config)
    views = len(_sweep_views(None, options.sweep))
    pixels = options.size**2
    check_memory(views * pixels * SWEEP_BYTES_PER_PIXEL + pixels * RENDER_BYTES_PER_RAY,
                 f"a sweep of {views} views at {options.size} x {options.size}", "sweep fewer views or lower --size")


def validate_paths(paths: list[str], options: ValidateOptions, jobs: int = 1, progress=None) -> list[dict]:
    """Validate many assets, spread over ``jobs`` processes; results in input order.

    Every asset gets its own result: one that cannot be read, or whose worker process dies, is reported with
    ``status = "error"`` and the others are still checked.
    """
    from .errors import ParameterError

    if not isinstance(jobs, int) or not 1 <= jobs <= 256:
        raise ParameterError(f"--jobs must be a whole number in [1, 256], got {jobs!r}")
    check_options(options)
    files = expand_paths(paths)
    results: dict[str, dict] = {}
    if jobs <= 1 or len(files) <= 1:
        for k, f in enumerate(files):
            results[f] = validate_asset(f, options)
            if progress:
                progress(f"validated {f}: {results[f]['status']}", k + 1, len(files))
    else:
        import multiprocessing
        import pickle
        import warnings
        from concurrent.futures import ProcessPoolExecutor, as_completed  # 10 ms: only where a pool runs

        from . import plugins
        from .notices import notice

        # spawned, not forked: a fork copies this process's thread pools (embree's) without their threads, and
        # a copied lock another thread held at the fork never opens. The plugins registered in this process go
        # with each worker (a script calling this with jobs > 1 needs the usual `if __name__ == "__main__":`)
        extra = plugins.registered()
        try:
            pickle.dumps(extra)
        except Exception as exc:  # noqa: BLE001 - any pickling failure means the same thing here
            raise ParameterError(f"--jobs {jobs} checks assets in new processes, and a plugin registered in this "
                                 f"one cannot be sent to them ({exc}); register it through an entry point, or "
                                 f"use one job") from exc
        pool = ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=plugins.install, initargs=(extra,))
        try:
            futures = {pool.submit(_worker, (f, options)): f for f in files}
            for k, fut in enumerate(as_completed(futures)):
                f = futures[fut]
                raised, notices = [], []
                try:
                    results[f], raised, notices = fut.result()
                except Exception as exc:  # noqa: BLE001 - the worker died (killed, out of memory, a crash)
                    results[f] = _error_result(f, f"could not be checked: its worker process failed ({exc!r})")
                for said in notices:  # as they are in one process (they come once the asset is done)
                    notice(f"{f}: {said}")
                for message, category in raised:  # outside the try: '-W error' must not look like a dead worker
                    warnings.warn(message, category, stacklevel=2)
                if progress:
                    progress(f"validated {f}: {results[f]['status']}", k + 1, len(files))
        except BaseException:  # Ctrl+C, SIGTERM, an error: stop now, not after every queued file
            workers = list((getattr(pool, "_processes", None) or {}).values())  # shutdown forgets them
            pool.shutdown(wait=False, cancel_futures=True)
            for worker in workers:
                worker.terminate()
            raise
        pool.shutdown()
    return [results[f] for f in files]


def exit_code(results: list[dict], strict: bool) -> int:
    """0 no errors (no warnings with strict), 1 findings, 2 something could not be checked."""
    if any(r["status"] == "error" for r in results):
        return 2
    worst = max((SEVERITIES.index(f["severity"]) for r in results for f in r["findings"]), default=-1)
    if worst == 2 or (strict and worst == 1):
        return 1
    return 0


def report_json(results: list[dict], skipped: list[dict] | None = None, strict: bool | None = False,
                problem: str = "") -> dict:
    """The JSON report (``schemas/kirikomi_validation.schema.json``); ``skipped``: the files a folder held that
    were not checked on their own (:func:`walk_paths`). It says which gate ran (``strict``) and the exit code
    the command gives (``exit_code``; 2 with ``problem`` when nothing could be checked), so a CI script that
    reads only the report decides as the command does; ``strict=None`` leaves both out (a batch's per-asset
    report, cached whichever gate later reads it)."""
    from . import __version__

    assets = [{k: v for k, v in r.items() if not k.startswith("_")} for r in results]
    counts = {s: sum(1 for r in results for f in r["findings"] if f["severity"] == s) for s in SEVERITIES}
    gate = {} if strict is None else {"strict": bool(strict), "exit_code": 2 if problem or not results
                                      else exit_code(results, strict)}
    return {"version": 1, "tool": f"kirikomi_assets {__version__}", **gate,
            **({"problem": problem} if problem else {}), "assets": assets, "skipped": list(skipped or []),
            "summary": {"assets": len(results), "passed": sum(r["status"] == "passed" for r in results),
                        "warnings": sum(r["status"] == "warnings" for r in results),
                        "failed": sum(r["status"] == "failed" for r in results),
                        "errors": sum(r["status"] == "error" for r in results), "skipped": len(skipped or []),
                        "findings": counts}}


def write_json_report(path: str, report: dict) -> None:
    """Write a :func:`report_json` report (the same one the HTML report and the exit code come from)."""
    from .files import write_text_atomic

    write_text_atomic(path, json.dumps(report, indent=2) + "\n")
