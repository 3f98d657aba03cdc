"""A batch's settings (one typed object, JSON both ways) and the content keys that make it resumable.

| symbol | what |
|---|---|
| :class:`BatchSettings` | steps and every option of the steps, for all assets of a batch |
| :func:`asset_files` | an asset and the files it references (glTF buffers/images, USD layers and assets) |
| :func:`asset_digest` | content hash of those files, with a stat cache (size, mtime) like git's index |
| :func:`unit_keys` | per asset: the key of each unit, from the inputs that unit's outputs depend on |

Which unit depends on what (so changing one option redoes only what it touches):

| unit | key covers |
|---|---|
| ``prepare`` (fit, masks, layer, geometry, glTF copy) | tool version, asset content, detection, mask options |
| | (and the painted mask's content), band parameters, time |
| ``view`` (one preview) | the prepare key's inputs, render options, EXR, that view's definition |
| ``validate`` | the prepare key's inputs at the rest pose, sweep, size, rules, config |
| ``bake`` | the prepare key's inputs and the bake options |
| ``finish`` (commit into OUT/<name>/) | the keys of the units it commits |

Every band parameter changes the band, so a parameter changes every unit but not the geometry
conversion's content (it is rewritten, identical). The preview size changes only views and finish.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from .. import __version__
from ..bake import BakeOptions, parse_view_set
from ..errors import ParameterError
from ..highlight import HighlightParams
from ..masks import MaskOptions
from ..pipeline import FitOptions, ProcessOptions, ViewSpec
from ..render.camera import THESIS_VIEWS, sweep_angles
from ..render.renderer import RenderOptions
from ..validate import DEFAULT_SWEEP, ValidateOptions

STEPS = ("process", "validate", "bake")
#: bump when the store layout or what a key covers changes, so old stores are not trusted
STORE_VERSION = 1


def _tuples(value):
    """JSON lists back to the tuples the option dataclasses hold (dicts, e.g. a studio config, stay)."""
    if isinstance(value, list):
        return tuple(_tuples(v) for v in value)
    return value


def _object(value, where: str) -> dict:
    if not isinstance(value, dict):
        raise ParameterError(f"{where} must be a JSON object, got {type(value).__name__}")
    return value


def _build(cls, data: dict | None):
    data = data or {}
    names = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: (v if isinstance(v, dict) else _tuples(v)) for k, v in data.items() if k in names})


@dataclass(frozen=True)
class ValidationSettings:
    """The validate step's options (``kirikomi validate``'s): sweep, image size, rules, studio config, strict."""

    sweep: tuple[str, ...] = DEFAULT_SWEEP
    size: int = 192
    rules: tuple[str, ...] = ()
    config: dict | None = None
    strict: bool = False

    def options(self) -> ValidateOptions:
        return ValidateOptions(sweep=self.sweep, rules=self.rules, size=self.size, config=self.config,
                               keep_images=True)


@dataclass(frozen=True)
class BatchSettings:
    """Everything the units of a batch need besides the asset: which steps, and each step's options.

    Attributes:
        steps: a subset of ``process``, ``validate``, ``bake``, run in that order per asset.
        overrides: band parameters for every asset (``--params``/``--set``), over ``process.params`` for source
            assets and over the stored ones for kirikomi layers (as ``load_setup`` takes them); a manifest adds
            per-asset ones on top.
        process: the process step's options, as :func:`~kirikomi_assets.pipeline.process` takes them (detection,
            masks, previews, views, EXR, time, layer name); ``time`` also poses the bake.
        validation: the validate step's options; bake: the bake step's (its ``time`` is ``process.time``).
        chunk: views per render unit (so one character with many views spreads over the workers).
    """

    steps: tuple[str, ...] = ("process",)
    overrides: dict = field(default_factory=dict)
    process: ProcessOptions = field(default_factory=ProcessOptions)
    validation: ValidationSettings = field(default_factory=ValidationSettings)
    bake: BakeOptions = field(default_factory=BakeOptions)
    chunk: int = 5

    def __post_init__(self) -> None:
        if not self.steps or any(s not in STEPS for s in self.steps):
            raise ParameterError(f"batch steps must be a comma list of {', '.join(STEPS)}, got "
                                 f"{','.join(self.steps) or '(none)'}")
        object.__setattr__(self, "steps", tuple(s for s in STEPS if s in self.steps))
        if not isinstance(self.chunk, int) or not 1 <= self.chunk <= 1024:
            raise ParameterError(f"batch option 'chunk' (views per unit) must be an integer in 1..1024, "
                                 f"got {self.chunk!r}")
        self.params()  # a bad --set refuses the batch before it starts
        if "bake" in self.steps:
            parse_view_set(self.bake.views, distance=self.bake.distance, fov_y=self.bake.fov_y,
                           sweep=self.bake.sweep)
        if self.bake.time != self.process.time:
            object.__setattr__(self, "bake", dataclasses.replace(self.bake, time=self.process.time))

    def to_json(self) -> dict:
        return json.loads(json.dumps(dataclasses.asdict(self)))

    @classmethod
    def from_json(cls, data: dict, from_plan: bool = False) -> BatchSettings:
        """The settings a plan (or a batch's workers) hold; what is not of its shape is refused by name. With
        ``from_plan`` (a file on a farm's disk that someone may have edited), a cache folder is refused too:
        only the API that started the batch may choose one."""
        _object(data, "settings")
        values = {k: (v if isinstance(v, dict) else _tuples(v)) for k, v in data.items()
                  if k in ("steps", "overrides", "chunk")}
        if "process" in data:
            process = dict(_object(data["process"], "settings.process"))
            kinds = {"fit": FitOptions, "mask": MaskOptions, "render": RenderOptions, "views": ViewSpec}
            for name, kind in kinds.items():
                if name in process:
                    process[name] = _build(kind, _object(process[name], f"settings.process.{name}"))
            if from_plan and isinstance(process.get("mask"), MaskOptions) and process["mask"].cache_dir is not None:
                raise ParameterError("settings.process.mask.cache_dir: a plan does not choose the unwrap cache "
                                     "folder (it would be written outside OUT); set KIRIKOMI_CACHE on the workers")
            if "params" in process:
                process["params"] = HighlightParams.from_dict(process["params"])
            values["process"] = _build(ProcessOptions, process)
        for name, kind in (("validation", ValidationSettings), ("bake", BakeOptions)):
            if name in data:
                values[name] = _build(kind, _object(data[name], f"settings.{name}"))
        return cls(**values)

    # ------------------------------------------------------------------ per asset
    def params(self) -> HighlightParams:
        """The batch-wide band parameters of a source asset (``process.params`` with ``overrides``); per-asset
        ones go on top."""
        return HighlightParams.from_dict(self.overrides, base=self.process.params)

    def fit_for(self, per_asset: dict) -> FitOptions:
        """``process.fit`` with an asset's detection overrides (a manifest's ``head``, ``hair`` ...)."""
        values = {k: (tuple(v) if isinstance(v, list) else v) for k, v in per_asset.items()}
        return dataclasses.replace(self.process.fit, **values) if values else self.process.fit

    def process_options(self, per_asset_fit: dict, time: float | None) -> ProcessOptions:
        """``process`` with the batch-wide parameters, an asset's detection overrides and ``time``."""
        return dataclasses.replace(self.process, params=self.params(), fit=self.fit_for(per_asset_fit), time=time)


def view_definitions(views: ViewSpec) -> list[list]:
    """The views of ``views`` in render order, each as JSON (what its key covers), without the setup.

    Mirrors :meth:`ViewSpec.resolve`: names, then the sweep (pitch-major), then explicit cameras; none at
    all means the five thesis views. ``prepare`` checks the count against the resolved cameras.
    """
    defs: list[list] = [["name", n] for n in views.names]
    if views.sweep:
        defs += [["orbit", y, p] for y, p in sweep_angles(list(views.sweep))]
    defs += [["camera", k, list(spec)] for k, spec in enumerate(views.cameras)]
    return defs or [["name", n] for n in THESIS_VIEWS]


# ---------------------------------------------------------------------------------------------------
# content hashing
# ---------------------------------------------------------------------------------------------------
def digest(*parts) -> str:
    """A short stable hash of JSON-able parts (sorted keys): 20 hex digits, 80 bits."""
    text = json.dumps(parts, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:20]


def file_digest(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def asset_files(path: str | os.PathLike) -> list[Path]:
    """``path`` and the files reading it reads (:func:`kirikomi_assets.io.input_files`: a glTF's buffers and
    images, a USD stage's layers, references, payloads and the assets they name, such as textures and masks in a
    shared folder beside the asset's), those that exist as regular files. What the loader would refuse (a URI out
    of the asset's folder, a layer that is not a regular file) or cannot find is left to it to report."""
    from ..io import input_files

    path = Path(path)
    found = [path]
    if not path.is_file():
        return found
    try:
        names = input_files(path)
    except Exception:  # noqa: BLE001 -- the loader reports what it refuses, with its message, when the unit runs
        return found
    for name in names:
        try:
            f = Path(name).resolve()
        except OSError:
            continue
        if f.is_file() and f not in found and f != path.resolve():
            found.append(f)
    return found


class DigestCache:
    """Content hashes of files, reused while a file's size and mtime are unchanged (stored as JSON)."""

    def __init__(self, path: Path | None = None):
        self.path = path
        self.entries: dict[str, list] = {}
        if path is not None and path.is_file():
            try:
                self.entries = json.loads(path.read_text())
            except (OSError, ValueError):
                self.entries = {}
        self.changed = False

    def file(self, path: Path) -> str:
        st = path.stat()
        key = str(path.absolute())
        entry = self.entries.get(key)
        if entry and entry[0] == st.st_size and entry[1] == st.st_mtime_ns:
            return entry[2]
        value = file_digest(path)
        self.entries[key] = [st.st_size, st.st_mtime_ns, value]
        self.changed = True
        return value

    def save(self) -> None:
        if self.path is not None and self.changed:
            from ..files import write_text_atomic

            write_text_atomic(self.path, json.dumps(self.entries) + "\n")
            self.changed = False


def asset_digest(path: str | os.PathLike, cache: DigestCache | None = None) -> str:
    """Content hash of an asset and the files it references (names relative to its folder, and bytes).

    Raises:
        OSError: the asset cannot be read (the caller reports it as the loader would).
    """
    cache = cache or DigestCache()
    path = Path(path)
    folder = path.absolute().parent.resolve()
    parts = []
    for f in asset_files(path):
        rel = os.path.relpath(f.resolve(), folder)
        parts.append([rel if f.resolve() != path.resolve() else ".", cache.file(f)])
    return digest("asset", parts)


def unit_keys(settings: BatchSettings, asset: str, per_asset_overrides: dict, per_asset_fit: dict,
              cache: DigestCache | None = None) -> dict:
    """The content keys of one asset's units (see the module table).

    Returns ``{"setup", "rest", "prepare", "views": [...], "validate", "bake", "finish"}`` (absent steps
    absent). Raises :class:`KirikomiError` for per-asset overrides that do not validate and ``OSError``
    for an asset that cannot be read.
    """
    params = HighlightParams.from_dict(per_asset_overrides, base=settings.params()).to_dict()
    process = settings.process
    mask = dataclasses.asdict(process.mask)
    mask.pop("cache_dir", None)
    if process.mask.artist_mask:
        mask["artist_mask_digest"] = file_digest(process.mask.artist_mask) if Path(
            process.mask.artist_mask).is_file() else "missing"
    fit = dataclasses.asdict(settings.fit_for(per_asset_fit))
    content = asset_digest(asset, cache)
    base = [STORE_VERSION, __version__, content, fit, mask, params]
    keys: dict = {"asset": content, "setup": digest("setup", *base, process.time),
                  "rest": digest("setup", *base, None)}
    done = []
    if "process" in settings.steps:
        keys["prepare"] = digest("prepare", keys["setup"], process.layer_name)
        render = dataclasses.asdict(process.render)
        keys["views"] = [digest("view", keys["setup"], render, process.exr, d)
                         for d in view_definitions(process.views)]
        done += [keys["prepare"], *keys["views"]]
    if "validate" in settings.steps:
        v = settings.validation
        keys["validate"] = digest("validate", keys["rest"], list(v.sweep), v.size, list(v.rules), v.config,
                                  process.render.backend)
        done.append(keys["validate"])
    if "bake" in settings.steps:
        keys["bake"] = digest("bake", keys["setup"], dataclasses.asdict(settings.bake))
        done.append(keys["bake"])
    keys["finish"] = digest("finish", list(settings.steps), done)
    return keys
