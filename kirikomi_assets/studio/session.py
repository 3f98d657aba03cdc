"""One studio session: an asset loaded, fitted and masked as ``process`` does, the page's copy of it, and the
steps the page asks for (refit, live checks, save), each through the library functions ``process`` uses.

The page draws the glTF copy that carries the ``KIRIKOMI_hair_highlight`` extension: for glTF/VRM sources
the same copy ``process`` writes (:func:`~kirikomi_assets.pipeline.attach_gltf`), for USD sources and
kirikomi layers a GLB converted from the loaded character (one mesh per part, the hair's mask UVs as
``TEXCOORD_0``). Band parameters and the sphere change live in the page; the page sends them with every
request that needs them (``settings``: ``{"params": {...}, "sphere": {"center": [x, y, z], "radius": r}}``,
world space of the asset), and the session checks them before it uses them.
"""

from __future__ import annotations

import copy
import json
import os
import shutil
import tempfile
import threading
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError, NoHairError, ParameterError
from ..files import check_output_dir, same_file
from ..highlight import HighlightParams
from ..masks import MaskOptions
from ..parameters import AUTO_COLOR_FALLBACK, check_params_dict, table
from ..pipeline import GLTF_FORMATS, FitOptions, attach, attach_gltf, build_setup, load_setup, run_inputs, write_masks
from ..render.camera import EXTRA_VIEWS, THESIS_VIEWS
from ..setup import HighlightSetup, Sphere

#: what the validator's live checks sweep (its default) at a size that answers within seconds
LIVE_CHECK_SIZE = 128
#: what Save writes beside params.json: the source, the sphere and the hair marks, so a studio started later on
#: the same OUT (or on OUT/kirikomi.usda) continues from that save instead of starting over and replacing it
SAVE_RECORD = "studio.json"
SAVE_KIND = "kirikomi studio save"


@dataclass(frozen=True)
class StudioOptions:
    """Options of a studio session.

    Attributes:
        out_dir: where Save writes (``kirikomi.usda``, ``masks/``, ``params.json``, the glTF/VRM copy).
        overrides: band parameters to start from (``--params``/``--set``), names or thesis symbols.
        fit: detection overrides (``--hair``, ``--exclude``, ``--sphere`` ...).
        mask: mask options.
        live_check_size: image size of the live checks' sweep.
        extra_inputs: files read besides the asset (the ``--params`` file): like the asset, OUT must not hold one.
    """

    out_dir: str | os.PathLike = Path("tuned")
    overrides: dict = field(default_factory=dict)
    fit: FitOptions = field(default_factory=FitOptions)
    mask: MaskOptions = field(default_factory=MaskOptions)
    live_check_size: int = LIVE_CHECK_SIZE
    extra_inputs: tuple = ()


def _vector(value: Any, where: str, length: int = 3) -> np.ndarray:
    """A JSON list of ``length`` finite numbers as float64, or :class:`ParameterError` naming ``where``."""
    if not isinstance(value, (list, tuple)) or len(value) != length or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in value):
        raise ParameterError(f"{where} must be {length} finite numbers, got {value!r}")
    return np.asarray(value, dtype=np.float64)


def read_save(out_dir: str | os.PathLike) -> dict | None:
    """The studio save in ``out_dir`` ({"source", "params", "sphere", "hair", "exclude"}), or None when OUT holds
    none (no studio.json, params.json and kirikomi.usda there). A damaged one is refused rather than replaced."""
    out = Path(out_dir)
    record, params_file = out / SAVE_RECORD, out / "params.json"
    if not (record.is_file() and params_file.is_file() and (out / "kirikomi.usda").is_file()):
        return None
    try:
        data = json.loads(record.read_text(encoding="utf-8"))
        params = check_params_dict(json.loads(params_file.read_text(encoding="utf-8")), str(params_file))
        if not isinstance(data, dict) or data.get("kind") != SAVE_KIND:
            return None
        sphere = data["sphere"]
        radius = sphere["radius"]
        if not isinstance(radius, (int, float)) or isinstance(radius, bool) or not radius > 0:
            raise ParameterError(f"sphere radius {radius!r} is not a positive number")
        hair, exclude = data["hair"], data["exclude"]
        if not isinstance(data["source"], str) or not all(isinstance(n, str) for n in [*hair, *exclude]):
            raise ParameterError("source, hair and exclude must be text")
        source = data["source"]
        beside = out / source  # relative to OUT (a save moved or copied with its asset), else as it was
        if not Path(source).is_absolute() and beside.is_file():
            source = os.path.normpath(beside)
        elif isinstance(data.get("source_absolute"), str) and not Path(source).is_file():
            source = data["source_absolute"]
        return {"source": source, "params": params, "hair": list(hair), "exclude": list(exclude),
                "sphere": Sphere(center=_vector(sphere["center"], "sphere.center"), radius=float(radius))}
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError, ParameterError) as exc:
        raise InputError(f"{record}: a studio save that cannot be read ({exc}); move {out} away or give another "
                         f"-o") from exc


#: the masks of the parts standing in for the hair where none is found (see StudioSession._load)
STAND_IN_MASKS = MaskOptions(size=16, dilate=0)


def _relative_to(path: str, folder: str) -> str:
    """``path`` relative to ``folder`` where it can be (not across Windows drives), else as given."""
    try:
        return os.path.relpath(path, folder)
    except ValueError:
        return path


def _save_bytes(out: Path) -> bytes | None:
    try:
        return (out / SAVE_RECORD).read_bytes() + (out / "params.json").read_bytes()
    except OSError:
        return None


def _check_out_dir(out: str | os.PathLike, inputs: list[str]) -> None:
    """check_output_dir, with what to do instead when OUT holds an input (a layer tuned again into its folder).
    ``out`` as given (``-o ''`` is refused by name: a Path of it would be '.')."""
    if not str(out):
        check_output_dir(out, inputs)
    out = Path(out)
    real_out = Path(os.path.realpath(out))
    for source in inputs:
        if Path(os.path.realpath(source)).is_relative_to(real_out):
            raise InputError(f"-o '{out}' holds the input '{source}': Save replaces {out} whole, so it would delete "
                             f"what the studio reads. Give another folder (-o {out}_2); to continue a studio save "
                             f"in {out}, open the asset it was made from with -o {out} (or {out}/kirikomi.usda "
                             f"when {out}/{SAVE_RECORD} is there)")
    check_output_dir(out, inputs)


def _complete_converted_model(path: Path, character, setup: HighlightSetup) -> None:
    """What :func:`~kirikomi_assets.io.gltf.write_glb` leaves out of a GLB converted from USD and the page needs
    to shade as the preview does: the base colour textures (as the loader decoded them, sRGB PNG, nearest
    sampling, repeat wrap) and, where a hair part's mask UVs are not its own UVs, the mask's layout as a new
    ``TEXCOORD_n`` named by the extension."""
    import io

    from PIL import Image

    # the extension writer's own GLB editing helpers (aligned buffer views, accessors)
    from ..gltf_ext import EXTENSION, _add_accessor, append_view, read_container, write_container
    from ..render.images import to_rgb8

    doc, blob = read_container(path)

    sampler = None
    for k, material in enumerate(character.materials):
        if material.texture is None or k >= len(doc.get("materials", [])):
            continue
        if sampler is None:
            doc.setdefault("samplers", []).append({"magFilter": 9728, "minFilter": 9728, "wrapS": 10497,
                                                   "wrapT": 10497})
            sampler = len(doc["samplers"]) - 1
        rgb8 = to_rgb8(np.moveaxis(material.texture, -1, 0))  # back to the file's 8-bit sRGB
        png = io.BytesIO()
        Image.fromarray(rgb8, mode="RGB").save(png, format="PNG")
        doc.setdefault("images", []).append({"bufferView": append_view(doc, blob, png.getvalue()),
                                             "mimeType": "image/png"})
        doc.setdefault("textures", []).append({"source": len(doc["images"]) - 1, "sampler": sampler})
        pbr = doc["materials"][k].setdefault("pbrMetallicRoughness", {})
        pbr["baseColorTexture"] = {"index": len(doc["textures"]) - 1}
    targets = {h.part: h for h in setup.hair}
    for entry in doc["extensions"][EXTENSION]["hair"]:
        part = character.parts[entry["mesh"]]
        target = targets[part.name]
        if part.uvs is not None and part.uvs.shape == target.uvs.shape and np.array_equal(part.uvs, target.uvs):
            continue
        attributes = doc["meshes"][entry["mesh"]]["primitives"][0]["attributes"]
        n = 0
        while f"TEXCOORD_{n}" in attributes:
            n += 1
        attributes[f"TEXCOORD_{n}"] = _add_accessor(doc, blob, target.uvs.astype(np.float32), None, 34962)
        entry["mask"]["texCoord"] = n
    write_container(path, doc, blob)


class StudioSession:
    """The asset, its setup, and the page's copy of it. Thread-safe: the server calls it from its threads."""

    def __init__(self, asset: str | os.PathLike, options: StudioOptions | None = None):
        self.options = options or StudioOptions()
        out = Path(self.options.out_dir)
        self.asset = Path(asset)
        #: what the studio continues from or will replace, said once at start (stderr and the page's status line)
        self.notices: list[str] = []
        saved = read_save(out) if str(self.options.out_dir) else None
        if saved is not None and self.asset.is_file() and same_file(self.asset, out / "kirikomi.usda"):
            # OUT/kirikomi.usda tuned again into OUT: Save replaces OUT whole, layer and geometry included, so
            # the studio opens the source that save was made from and continues with the saved settings
            source = Path(saved["source"])
            if not source.is_file():
                raise InputError(f"{self.asset} is a studio save of {source}, which is no longer there; open the "
                                 f"layer with another -o (kirikomi studio {self.asset} -o {out}_2)")
            self.notices.append(f"{self.asset} is the studio's save of {source}: opening {source}")
            self.asset = source
        if not self.asset.is_file():
            raise InputError(f"{self.asset}: no such file")
        # Save replaces OUT whole: an OUT that holds an input (a layer tuned again into its own folder) is
        # refused now, before any tuning, and again at Save
        self.inputs = run_inputs(self.asset, self.options.mask, self.options.extra_inputs)
        _check_out_dir(self.options.out_dir, self.inputs)
        fit_options, base_params = self.options.fit, None
        if saved is not None:
            if not same_file(saved["source"], self.asset):
                raise InputError(f"-o '{out}' holds a studio save of {saved['source']}, not of {self.asset}: Save "
                                 f"would replace it. To continue that work: kirikomi studio {saved['source']} -o "
                                 f"{out}; else give this one another -o")
            if not fit_options.hair and not fit_options.exclude and (saved["hair"] or saved["exclude"]):
                from ..pipeline import load_character

                known = {p.name for p in load_character(self.asset).parts}
                stale = [n for n in [*saved["hair"], *saved["exclude"]] if n not in known]
                if stale:  # renamed or removed in the asset since the save: said, and left out
                    self.notices.append(f"the save's marks name parts the asset no longer has ({', '.join(stale)}); "
                                        "they are left out")
                fit_options = replace(fit_options, hair=tuple(n for n in saved["hair"] if n in known),
                                      exclude=tuple(n for n in saved["exclude"] if n in known))
            base_params = saved["params"]
            self.notices.append(f"continuing the studio save in {out}/ (parameters, sphere, hair marks from "
                                f"{SAVE_RECORD} and params.json); Save replaces it")
        elif out.is_dir() and any(out.iterdir()):
            self.notices.append(f"{out}/ already holds kirikomi output that is not a studio save; Save replaces it")
        # the save this studio has seen in OUT (at start, then its own): one found there later is another's work
        self._seen_save = _save_bytes(out)
        self._lock = threading.RLock()
        #: True while no part is hair (detection found none and none is marked): the band is off, Save refused
        self.no_hair = False
        self.character, self.setup, self.fit = self._load(fit_options, base_params)
        self.is_layer = self.fit is None
        self.fitted_sphere = self.setup.sphere
        if saved is not None and fit_options.sphere is None:
            self.setup = replace(self.setup, sphere=saved["sphere"])
        self.hair_override: tuple[str, ...] = () if self.no_hair else tuple(fit_options.hair)
        self.exclude_override: tuple[str, ...] = tuple(fit_options.exclude)
        self.version = 0
        self.model_bytes = b""
        self.model_name = ""
        # the caller closes a session it got; one that fails to start removes its work folder itself
        self._work = Path(tempfile.mkdtemp(prefix="kirikomi-studio-"))
        try:
            self._build_model()
            self.usd_animation = self._usd_time_range()
            from ..io.usd import load_usd_writers

            load_usd_writers()  # now, before the server's threads: a first Save beside a live check could hang
        except BaseException:
            self.close()
            raise

    def _load(self, fit_options: FitOptions, base_params: dict | None):
        """load_setup with the saved parameters under the command's own (``--set``/``--params`` win). Where
        detection finds no hair and none is named, the studio still opens (it is where hair is marked): fitted
        with every part standing in for the hair, the band off until parts are marked hair and refitted."""
        overrides = self.options.overrides or None

        def params_of(setup: HighlightSetup) -> HighlightSetup:
            if base_params is None:
                return setup
            params = HighlightParams.from_dict(base_params, base=setup.params)
            return replace(setup, params=HighlightParams.from_dict(overrides or {}, base=params))

        self._fit_options = fit_options
        try:
            character, setup, fit = load_setup(self.asset, None, None if base_params else overrides, fit_options,
                                               self.options.mask)
        except NoHairError:
            if fit_options.hair:
                raise
            import warnings

            from ..masks import uv_problem
            from ..pipeline import load_character

            parts = [p for p in load_character(self.asset).parts if p.name not in fit_options.exclude and len(p.faces)]
            if not parts:
                raise
            # the stand-ins only place the sphere and show the model: the parts whose own UVs take a mask where
            # there are any (unwrapping a whole body took minutes, for a band that is off), token masks, and what
            # their fit warns about (the band's place on a body) is not said
            names = [p.name for p in parts if not uv_problem(p)] or [p.name for p in parts]
            self._fit_options = replace(fit_options, hair=tuple(names))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                character, setup, fit = load_setup(self.asset, None, None if base_params else overrides,
                                                   self._fit_options, STAND_IN_MASKS)
            self.no_hair = True
            self.notices.append(f"{self.asset.name}: no hair found: click the hair parts (mark hair) and Refit; the "
                                f"band is off until then (parts: {', '.join(p.name for p in parts)})")
        return character, params_of(setup), fit

    # ------------------------------------------------------------------------------------------------
    def close(self) -> None:
        shutil.rmtree(self._work, ignore_errors=True)

    @property
    def converted(self) -> bool:
        """True when the page draws a GLB converted from a USD source rather than the source's own copy."""
        return self.character.format not in GLTF_FORMATS

    def _build_model(self) -> None:
        """The GLB (or VRM) the page loads: the source's copy with the extension, or a converted one."""
        out = self._work / f"model{self.version}"
        out.mkdir()
        write_masks(self.setup, out)
        if not self.converted:
            name = attach_gltf(self.character, self.setup, out)
        else:
            from ..io.gltf import write_glb

            character = copy.copy(self.character)
            character.parts = [copy.copy(p) for p in self.character.parts]
            for k, part in enumerate(character.parts):
                part.gltf_primitive = (k, 0)  # write_glb writes one mesh per part, in order
                part.source_faces = None
                part.unwrap_vmapping = None
            glb = write_glb(character, out / "converted.glb")
            character.source = str(glb)
            character.format = "gltf"
            setup = replace(self.setup, hair=[replace(h, uv_source="source") for h in self.setup.hair])
            name = attach_gltf(character, setup, out)
            _complete_converted_model(out / name, character, self.setup)
        self.model_bytes = (out / name).read_bytes()
        self.model_name = "model.vrm" if name.endswith(".vrm") else "model.glb"
        shutil.rmtree(out, ignore_errors=True)

    def _usd_time_range(self) -> dict | None:
        """The USD stage's animated range in seconds ({"start", "end", "fps"}), or None (static, or glTF:
        glTF/VRM clips play in the page itself)."""
        if not self.converted:
            return None
        from pxr import Usd

        stage = Usd.Stage.Open(str(self.asset))
        start, end = stage.GetStartTimeCode(), stage.GetEndTimeCode()
        per_second = stage.GetTimeCodesPerSecond() or 24.0
        if not (stage.HasAuthoredTimeCodeRange() and end > start):
            return None
        return {"start": start / per_second, "end": end / per_second, "fps": stage.GetFramesPerSecond() or 24.0}

    def pose(self, time: Any) -> dict:
        """USD time samples and UsdSkel, sampled on the server: every part's vertices and normals at ``time``
        seconds (world space, float32, base64, in the page model's mesh order) and the head's motion from rest
        (4x4, column-major), computed as ``kirikomi preview --time`` computes them (the asset loaded at that
        time, the same detection, :func:`~kirikomi_assets.pipeline.head_motion`)."""
        import base64

        from ..pipeline import head_motion

        if self.usd_animation is None:
            raise ParameterError(f"{self.asset.name}: has no USD animation to sample")
        if not isinstance(time, (int, float)) or isinstance(time, bool) or not np.isfinite(time):
            raise ParameterError(f"pose: 'time' must be a finite number of seconds, got {time!r}")
        time = min(max(float(time), self.usd_animation["start"]), self.usd_animation["end"])
        with self._lock:
            fit_options = self._fit_options  # what the rest pose was fitted with (a stand-in hair included)
            parts = self.character.parts
        # the asset at that time through the same steps, so parts split or unwrapped at rest are again
        character, setup, _ = load_setup(self.asset, None, None, fit_options, MaskOptions(size=16), time=time)
        if [p.name for p in character.parts] != [p.name for p in parts] or any(
                len(a.vertices) != len(b.vertices) for a, b in zip(character.parts, parts, strict=True)):
            raise InputError(f"{self.asset.name}: the parts at {time:g} s differ from the rest pose's")

        def b64(a: np.ndarray) -> str:
            return base64.b64encode(np.ascontiguousarray(a, dtype=np.float32).tobytes()).decode("ascii")

        motion = head_motion(character, setup)
        return {"time": time, "motion": motion.T.reshape(-1).tolist(),
                "parts": [{"positions": b64(p.vertices), "normals": b64(p.vertex_normals())}
                          for p in character.parts]}

    # ------------------------------------------------------------------------------------------------
    def state(self) -> dict:
        """What the page starts from: the parameter table, the setup, the parts and their roles."""
        with self._lock:
            setup = self.setup
            hair = set() if self.no_hair else {h.part for h in setup.hair}
            parts = []
            for part in self.character.parts:
                role = "hair" if part.name in hair else ("head" if part.name in setup.head_parts else "other")
                parts.append({"name": part.name, "path": part.path, "role": role, "triangles": int(len(part.faces)),
                              "excluded": part.name in self.exclude_override,
                              "gltf": None if self.converted or part.gltf_primitive is None
                              else list(part.gltf_primitive)})
            if self.converted:
                for k, entry in enumerate(parts):
                    entry["gltf"] = [k, 0]
            return {
                "version": self.version,
                "source": self.asset.name,
                "source_path": str(self.asset),  # as given on the command line (the page's command lines)
                "format": self.character.format,
                "is_layer": self.is_layer,
                "out_dir": str(self.options.out_dir),
                "model": f"/asset/{self.model_name}?v={self.version}",
                "parameters": table(),
                "params": setup.params.to_dict(),
                # color=auto resolved against this asset's hair: what the page's colour reset goes back to
                "auto_color": list(setup.auto_color or AUTO_COLOR_FALLBACK),
                "sphere": {"center": setup.sphere.center.tolist(), "radius": setup.sphere.radius},
                "fitted_sphere": {"center": self.fitted_sphere.center.tolist(), "radius": self.fitted_sphere.radius},
                "frame": {"up": setup.frame.up.tolist(), "forward": setup.frame.forward.tolist(),
                          "side": setup.frame.side.tolist()},
                "world_up": setup.world_up.tolist(),
                "parts": parts,
                "hair_override": list(self.hair_override),
                "exclude_override": list(self.exclude_override),
                "no_hair": self.no_hair,
                "notices": list(self.notices),
                "fit_method": self.fit.method if self.fit else "read from the layer",
                "usd_animation": self.usd_animation,
                # the named views as render.camera knows them (name -> [yaw, pitch] degrees in the head frame),
                # so the page's view= and buttons never disagree with --views
                "views": {"thesis": {k: list(v) for k, v in THESIS_VIEWS.items()},
                          "extra": {k: list(v) for k, v in EXTRA_VIEWS.items()}},
            }

    # ------------------------------------------------------------------------------------------------
    def settings_setup(self, settings: Any, where: str = "request") -> HighlightSetup:
        """The session's setup with the page's parameters and sphere: checked against the parameter schema
        and the sphere's rules, or :class:`ParameterError` naming the field (nothing is changed)."""
        if not isinstance(settings, dict):
            raise ParameterError(f"{where}: expected a JSON object with 'params' and 'sphere'")
        unknown = set(settings) - {"params", "sphere"}
        if unknown:
            raise ParameterError(f"{where}: unknown field(s) {', '.join(sorted(unknown))}; expected params, sphere")
        with self._lock:
            setup = self.setup
            params = setup.params
            if "params" in settings:
                values = check_params_dict(settings["params"], f"{where} 'params'")
                params = HighlightParams.from_dict(values, base=params)
            sphere = setup.sphere
            if "sphere" in settings:
                s = settings["sphere"]
                if not isinstance(s, dict) or set(s) != {"center", "radius"}:
                    raise ParameterError(f"{where}: 'sphere' must be {{\"center\": [x, y, z], \"radius\": r}}")
                center = _vector(s["center"], f"{where} 'sphere.center'")
                radius = s["radius"]
                if not isinstance(radius, (int, float)) or isinstance(radius, bool):
                    raise ParameterError(f"{where}: 'sphere.radius' must be a number, got {radius!r}")
                sphere = Sphere(center=center, radius=float(radius))
            return replace(setup, params=params, sphere=sphere)

    def refit(self, hair: list[str], exclude: list[str]) -> dict:
        """Detect and fit again with parts marked hair (``--hair``) or excluded (``--exclude``); the sphere
        goes back to the new fit. Returns the new state (its model has a new version)."""
        known = {p.name for p in self.character.parts}
        for name in [*hair, *exclude]:
            if not isinstance(name, str) or name not in known:
                raise ParameterError(f"refit: unknown part {name!r}; parts: {', '.join(sorted(known))}")
        with self._lock:
            fit_options = replace(self.options.fit, hair=tuple(hair), exclude=tuple(exclude), sphere=None)
            character = self._fresh_character()
            fit, setup = build_setup(character, self.setup.params, fit_options, self.options.mask)
            self.character, self.setup, self.fit, self._fit_options = character, setup, fit, fit_options
            self.no_hair = False
            self.fitted_sphere = setup.sphere
            self.hair_override, self.exclude_override = tuple(hair), tuple(exclude)
            self.version += 1
            self._build_model()
            return self.state()

    def _fresh_character(self):
        """The asset loaded again (detection splits and unwraps parts in place, so a refit starts over)."""
        if self.is_layer:
            from ..io.usd import read_usd

            return read_usd(self.asset)
        from ..pipeline import load_character

        return load_character(self.asset)

    def set_frame(self, up: Any, forward: Any) -> dict:
        """Set the head frame (A, B in world space) by hand, for a rig whose head is tilted away from the
        asset's conventions; the model is rebuilt so the page follows it. Returns the new state."""
        from ..setup import HeadFrame

        frame = HeadFrame(up=_vector(list(up), "head up A"), forward=_vector(list(forward), "head forward B"))
        with self._lock:
            self.setup = replace(self.setup, frame=frame)
            self.version += 1
            self._build_model()
            return self.state()

    def pick(self, mesh: Any, primitive: Any, face: Any) -> str:
        """The part drawn by triangle ``face`` of glTF primitive (``mesh``, ``primitive``) of the page's model."""
        for name, value in (("mesh", mesh), ("primitive", primitive), ("face", face)):
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ParameterError(f"pick: '{name}' must be an integer >= 0, got {value!r}")
        with self._lock:
            if self.converted:
                if mesh >= len(self.character.parts) or primitive != 0:
                    raise ParameterError(f"pick: the model has no primitive ({mesh}, {primitive})")
                return self.character.parts[mesh].name
            candidates = [p for p in self.character.parts if p.gltf_primitive == (mesh, primitive)]
            for part in candidates:
                if face in set(part.triangle_ids().tolist()):
                    return part.name
            if candidates:
                return candidates[0].name
            raise ParameterError(f"pick: no part is drawn by primitive ({mesh}, {primitive})")

    # ------------------------------------------------------------------------------------------------
    def validate(self, settings: Any) -> dict:
        """The validator's rules over its default sweep for these settings (in memory, nothing written)."""
        from ..validate import ValidateOptions, validate_setup

        self._need_hair("checks")
        setup = self.settings_setup(settings)
        with self._lock:
            character = self.character
        result = validate_setup(character, setup, ValidateOptions(size=self.options.live_check_size,
                                                                  keep_images=False),
                                path=self.asset.name, is_layer=self.is_layer)
        failing = sorted({v for f in result["findings"] if f["severity"] in ("error", "warning")
                          for v in f.get("views", [])})
        return {"status": result["status"], "findings": result["findings"], "failing_views": failing,
                "views": [{k: v.get(k) for k in ("name", "yaw", "pitch", "length", "position", "band_pixels")}
                          for v in result["views"]]}

    def save(self, settings: Any) -> dict:
        """Write OUT/kirikomi.usda (+ geometry, masks), OUT/params.json and the glTF/VRM copy, staged and
        renamed into place as ``process`` writes them. Returns the files written, relative to OUT."""
        from ..files import staged_directory, write_text_atomic

        self._need_hair("Save")
        setup = self.settings_setup(settings)
        out = Path(self.options.out_dir)
        with self._lock:
            character = self.character
            with staged_directory(out, self.inputs) as stage:
                # under OUT's lock, which staged_directory holds until it commits: no other studio's save can
                # land between this look and the commit
                found = _save_bytes(out)
                if found is not None and found != self._seen_save:
                    raise InputError(f"{out}/ holds a studio save made since this studio started (another studio "
                                     f"on the same -o?): Save would replace it. Keep yours with Parameters… (Copy "
                                     f"parameters), or start kirikomi studio on {out} again to continue from that "
                                     "save")
                files = attach(character, setup, stage / "kirikomi.usda")
                if not self.converted:
                    files["gltf"] = attach_gltf(character, setup, stage)
                params = setup.params.to_dict()
                check_params_dict(params, "params.json")  # what is written is valid against the schema
                write_text_atomic(stage / "params.json", json.dumps(params, indent=2) + "\n")
                files["params"] = "params.json"
                record = {"kind": SAVE_KIND, "written_by": "kirikomi_assets studio",
                          # beside OUT as the asset lies now (a project moved or copied whole keeps working)
                          "source": _relative_to(os.path.realpath(self.asset), os.path.realpath(out)),
                          "source_absolute": os.path.realpath(self.asset),
                          "sphere": {"center": setup.sphere.center.tolist(), "radius": setup.sphere.radius},
                          "hair": list(self.hair_override), "exclude": list(self.exclude_override)}
                write_text_atomic(stage / SAVE_RECORD, json.dumps(record, indent=2) + "\n")
                files["studio"] = SAVE_RECORD
            self._seen_save = _save_bytes(out)
        return {"out_dir": str(out), "files": files}

    def _need_hair(self, what: str) -> None:
        if self.no_hair:
            raise ParameterError(f"{what}: no hair chosen yet: click the hair parts (mark hair) and Refit")
