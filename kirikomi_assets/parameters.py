"""The band parameters: one table, and everything derived from it.

:data:`PARAMETERS` is the single definition of every parameter a user sets: its name, thesis symbol,
kind, default, range, help text and how USD stores it. Everything else is derived from it:

* :class:`HighlightParams` validates and normalises its fields through the table;
* the JSON Schema of parameter files (``schemas/kirikomi_params.schema.json``), the ``parameters``
  object of the glTF extension's schema and the band attributes of the USD schema
  (``schemas/schema.usda``) are generated from it by ``python -m kirikomi_assets.schema_tool`` and a
  test compares them with the committed files;
* the CLI's parameter help, ``--set`` typing, the validator's tolerant reading of stored values, the
  USD reader and writer, and the studio page's controls (:func:`table`).

Parameter files: a JSON object checked against the schema; ``--set name=value`` typed by the
parameter's kind. Both give a dict of overrides that :meth:`HighlightParams.from_dict` merges and
validates, so the same names (or thesis symbols) work everywhere.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from .errors import InputError, ParameterError

SCHEMA_NAME = "kirikomi_params.schema.json"
#: ``color=auto``: the band colour is derived from the hair's colour (``band_color.py``) and stored resolved
AUTO = "auto"
#: what an unresolved ``auto`` colour stands for where no hair colour is known (the USD schema's fallback,
#: a setup made without a character): the pale blue that was the fixed default before ``auto``
AUTO_COLOR_FALLBACK = (0.62, 0.74, 1.0)
#: ``color=auto`` from a hair colour in sRGB HSV: ``v' = v + AUTO_LIGHTEN (1 - v)``, ``s' = AUTO_DESATURATE s``
AUTO_LIGHTEN = 0.65
AUTO_DESATURATE = 0.75


@dataclass(frozen=True)
class ParameterSpec:
    """One band parameter.

    Attributes:
        name: the canonical name (files, ``--set``, USD ``kirikomi:<name>``, glTF, the studio).
        symbol: the thesis's symbol, accepted as an alias ("" when the thesis has none).
        kind: ``number``, ``color`` (linear RGB), ``choice`` (one of ``choices``) or ``names`` (a list).
        default: the default value (a tuple for ``color`` and ``names``).
        minimum, maximum: inclusive bounds of a ``number`` (None: unbounded).
        choices: the allowed values of a ``choice``, each with its meaning in ``help``.
        help: one line for ``--help``, the schemas and the studio's tooltip.
        equation: where the thesis uses it ("2.1" ...), or "".
        ui_range, ui_step: slider range and step for the studio (defaults to the bounds).
        usd_type: the ``Sdf.ValueTypeNames`` member the USD layer stores it as.
        uniform: stored as a ``uniform`` attribute (does not vary over time).
    """

    name: str
    symbol: str
    kind: str
    default: Any
    help: str
    minimum: float | None = None
    maximum: float | None = None
    choices: tuple[str, ...] = ()
    equation: str = ""
    ui_range: tuple[float, float] | None = None
    ui_step: float = 0.005
    usd_type: str = "Double"
    uniform: bool = False

    def check(self, value: Any) -> Any:
        """``value`` validated and normalised (floats, tuples), or :class:`ParameterError` naming it."""
        label = f"parameter '{self.name}'" + (f" ({self.symbol})" if self.symbol else "")
        if self.kind == "number":
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
                raise ParameterError(f"{label} must be a finite number, got {value!r}")
            value = float(value)
            if self.minimum is not None and self.maximum is not None and not self.minimum <= value <= self.maximum:
                raise ParameterError(f"{label} must lie in [{self.minimum:g}, {self.maximum:g}], got {value:g}")
            if self.minimum is not None and value < self.minimum:
                raise ParameterError(f"{label} must be >= {self.minimum:g}, got {value:g}")
            if self.maximum is not None and value > self.maximum:
                raise ParameterError(f"{label} must be <= {self.maximum:g}, got {value:g}")
            return value
        if self.kind == "color":
            if value == AUTO:
                return AUTO
            rgb = tuple(value) if isinstance(value, (list, tuple)) else None
            if rgb is None or len(rgb) != 3:
                raise ParameterError(f"{label} must be three numbers (linear RGB) or 'auto', got {value!r}")
            for c in rgb:
                if not isinstance(c, (int, float)) or isinstance(c, bool) or not math.isfinite(c) or not 0 <= c <= 1:
                    raise ParameterError(f"{label} components must lie in [0, 1], got {value!r}")
            return tuple(float(c) for c in rgb)
        if self.kind == "choice":
            if value not in self.choices:
                raise ParameterError(f"{label} must be one of {', '.join(self.choices)}; got {value!r}")
            return value
        # names
        items = (value,) if isinstance(value, str) else tuple(value) if isinstance(value, (list, tuple)) else None
        if items is None or not all(isinstance(v, str) and v for v in items):
            raise ParameterError(f"{label} must list names, got {value!r}")
        twice = sorted({v for v in items if items.count(v) > 1})
        if twice:  # the JSON Schemas say uniqueItems: refused here, before anything is rendered or written
            raise ParameterError(f"{label} lists {', '.join(repr(v) for v in twice)} more than once; name each once")
        return items

    def clamp(self, value: Any) -> Any:
        """The nearest valid value to a stored one, or None when there is none (for tolerant reading)."""
        if self.kind == "number":
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
                return None
            lo = -math.inf if self.minimum is None else self.minimum
            hi = math.inf if self.maximum is None else self.maximum
            return min(max(float(value), lo), hi)
        if self.kind == "color":
            if value == AUTO:
                return AUTO
            try:
                rgb = [float(c) for c in value]
            except (TypeError, ValueError):
                return None
            return tuple(min(max(c, 0.0), 1.0) if math.isfinite(c) else 0.0 for c in rgb) if len(rgb) == 3 else None
        if self.kind == "choice":
            return value if value in self.choices else None
        try:
            return tuple(dict.fromkeys(str(v) for v in value))  # a name stored twice counts once
        except TypeError:
            return None

    def to_json(self) -> dict:
        """The spec as plain JSON (the studio builds its controls from this)."""
        out = {"name": self.name, "symbol": self.symbol, "kind": self.kind, "help": self.help,
               "default": list(self.default) if isinstance(self.default, tuple) else self.default,
               "equation": self.equation}
        if self.kind == "number":
            lo, hi = self.ui_range or (self.minimum, self.maximum)
            out.update(minimum=self.minimum, maximum=self.maximum, ui_range=[lo, hi], ui_step=self.ui_step)
        if self.choices:
            out["choices"] = list(self.choices)
        return out


PARAMETERS: tuple[ParameterSpec, ...] = (
    ParameterSpec("width", "e", "number", 0.30, "maximum vertical width of the band, in units of A.N",
                  minimum=0.0, equation="2.1", ui_range=(0.0, 1.0)),
    ParameterSpec("offset", "h", "number", 0.45, "band position along the head-up axis A, in units of A.N",
                  equation="2.2", ui_range=(-1.0, 1.0)),
    ParameterSpec("upper_limit", "i", "number", 0.60, "highest band position as the camera pitches",
                  minimum=-1.0, maximum=1.0, equation="2.2"),
    ParameterSpec("lower_limit", "j", "number", 0.20, "lowest band position as the camera pitches",
                  minimum=-1.0, maximum=1.0, equation="2.2"),
    ParameterSpec("cut", "n", "number", 0.05, "where the cut-in ends; larger: a shorter band",
                  minimum=-1.0, maximum=2.0, equation="2.5"),
    ParameterSpec("profile_length", "r", "number", 0.5, "how much length the band keeps seen from the side",
                  minimum=0.0, maximum=1.0, equation="2.9"),
    ParameterSpec("color", "", "color", "auto",
                  "band colour: auto (the hair's own colour under its mask, lighter and less saturated: in sRGB "
                  f"HSV, value v + {AUTO_LIGHTEN:g} (1 - v), saturation x {AUTO_DESATURATE:g}; stored resolved), "
                  "linear r,g,b in [0, 1], or #rrggbb (sRGB, converted)", usd_type="Color3d"),
    ParameterSpec("opacity", "", "number", 0.8, "band opacity over the hair colour", minimum=0.0, maximum=1.0),
    ParameterSpec("width_mode", "", "choice", "paper",
                  "paper: eq. 2.9 as printed (the back view as short as the side); mirrored: the back as long "
                  "as the front", choices=("paper", "mirrored"), equation="2.9", usd_type="Token", uniform=True),
    ParameterSpec("cut_side", "", "choice", "right",
                  "right: the band is widest at the screen-right edge of the head (the thesis); left: a mirrored "
                  "design", choices=("right", "left"), equation="2.6", usd_type="Token", uniform=True),
    ParameterSpec("effects", "", "names", ("base", "highlight", "mask"),
                  "render effects the scene calls for, by plugin name (built in: base, highlight, mask, baked)",
                  usd_type="TokenArray", uniform=True),
)

BY_NAME: dict[str, ParameterSpec] = {p.name: p for p in PARAMETERS}
#: thesis symbols accepted as aliases of the parameter names
ALIASES: dict[str, str] = {p.symbol: p.name for p in PARAMETERS if p.symbol}
WIDTH_MODES = BY_NAME["width_mode"].choices
CUT_SIDES = BY_NAME["cut_side"].choices
KNOWN_EFFECTS = BY_NAME["effects"].default


def _default(name: str):
    return field(default=BY_NAME[name].default)


def _check_limits(values: dict) -> None:
    """The one rule across parameters: the band's travel is bounded below by j and above by i."""
    if values["upper_limit"] < values["lower_limit"]:
        raise ParameterError(f"parameter 'upper_limit' (i = {values['upper_limit']}) must be >= "
                             f"'lower_limit' (j = {values['lower_limit']})")


@dataclass(frozen=True)
class HighlightParams:
    """One validated set of band parameters plus the effects a scene calls for (see :data:`PARAMETERS`).

    Numbers are in units of ``A.N`` (the sine of the latitude on the highlight sphere), so they do not
    depend on the character's size. ``color`` is linear RGB in [0, 1]; text colours ``#rrggbb`` are
    read as sRGB and converted; ``"auto"`` (the default) asks for a colour derived from the hair's own
    (:func:`kirikomi_assets.band_color.resolve_band_color`), which every step that builds a setup resolves
    before anything is rendered or stored. The fields are the table's names, in its order (a test keeps them so).
    """

    width: float = _default("width")
    offset: float = _default("offset")
    upper_limit: float = _default("upper_limit")
    lower_limit: float = _default("lower_limit")
    cut: float = _default("cut")
    profile_length: float = _default("profile_length")
    color: tuple[float, float, float] | str = _default("color")  # "auto" until resolved (band_color.py)
    opacity: float = _default("opacity")
    width_mode: str = _default("width_mode")
    cut_side: str = _default("cut_side")
    effects: tuple[str, ...] = _default("effects")

    def __post_init__(self) -> None:
        for spec in PARAMETERS:
            object.__setattr__(self, spec.name, spec.check(getattr(self, spec.name)))
        _check_limits(self.__dict__)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict with the canonical parameter names."""
        return {f.name: list(v) if isinstance(v := getattr(self, f.name), tuple) else v for f in fields(self)}

    @classmethod
    def from_dict(cls, values: dict[str, Any], base: HighlightParams | None = None) -> HighlightParams:
        """Build from a dict of names or thesis symbols, on top of ``base`` (defaults if None)."""
        updates: dict[str, Any] = {}
        for key, value in values.items():
            name = ALIASES.get(key, key)
            if name not in BY_NAME:
                raise ParameterError(f"unknown parameter '{key}'; known: {', '.join(sorted(BY_NAME))} "
                                     f"(aliases {', '.join(f'{k}={v}' for k, v in ALIASES.items())})")
            if name in updates:
                raise ParameterError(f"parameter '{name}' given twice (once as an alias)")
            updates[name] = parse_color(value) if BY_NAME[name].kind == "color" else value
        return replace(base or cls(), **updates)


def tolerant_values(stored: dict[str, Any]) -> dict[str, Any]:
    """Stored parameter values brought into range, so a bad stored value becomes a finding, not a crash.

    Values that cannot be brought into range (a NaN, an unknown token) are left out: the default applies.
    """
    out = {}
    for spec in PARAMETERS:
        if stored.get(spec.name) is not None:
            value = spec.clamp(stored[spec.name])
            if value is not None:
                out[spec.name] = value
    merged = {**{p.name: p.default for p in PARAMETERS}, **out}
    if merged["upper_limit"] < merged["lower_limit"]:
        out["upper_limit"] = merged["lower_limit"]
    return out


def parse_color(value: Any) -> tuple[float, float, float]:
    """Colour from ``[r, g, b]`` (linear), ``"r,g,b"`` (linear) or ``"#rrggbb"`` (sRGB, converted); ``"auto"``
    is passed through (resolved later, against the hair)."""
    if isinstance(value, str):
        text = value.strip()
        if text.lower() == AUTO:
            return AUTO  # type: ignore[return-value]
        if text.startswith("#"):
            if len(text) != 7:
                raise ParameterError(f"parameter 'color': '{value}' is not #rrggbb")
            try:
                srgb = [int(text[k:k + 2], 16) / 255.0 for k in (1, 3, 5)]
            except ValueError as exc:
                raise ParameterError(f"parameter 'color': '{value}' is not #rrggbb") from exc
            from .srgb import srgb_to_linear

            return tuple(float(c) for c in srgb_to_linear(srgb))  # type: ignore[return-value]
        try:
            parts = [float(p) for p in text.split(",")]
        except ValueError as exc:
            raise ParameterError(f"parameter 'color': '{value}' is not r,g,b or #rrggbb") from exc
        value = parts
    try:
        rgb = tuple(float(c) for c in value)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"parameter 'color' must be three numbers, got {value!r}") from exc
    if len(rgb) != 3:
        raise ParameterError(f"parameter 'color' must be three numbers, got {value!r}")
    return rgb  # type: ignore[return-value]


def table() -> list[dict]:
    """Every parameter as plain JSON, in the table's order (for UIs and documentation)."""
    return [p.to_json() for p in PARAMETERS]


# ---------------------------------------------------------------------------------------------------
# What is generated from the table
# ---------------------------------------------------------------------------------------------------
def _doc(spec: ParameterSpec) -> str:
    """One sentence for schema documentation: symbol, help, equation."""
    text = f"{spec.symbol}: {spec.help}" if spec.symbol else spec.help[:1].upper() + spec.help[1:]
    return text + (f" (eq {spec.equation})." if spec.equation else ".")


def _json_property(spec: ParameterSpec, *, for_files: bool) -> dict:
    desc = _doc(spec)
    if spec.kind == "number":
        out = {"description": desc, "type": "number"}
        if spec.minimum is not None:
            out["minimum"] = spec.minimum
        if spec.maximum is not None:
            out["maximum"] = spec.maximum
        return out
    if spec.kind == "color":
        rgb = {"type": "array", "items": {"type": "number", "minimum": 0, "maximum": 1}, "minItems": 3,
               "maxItems": 3}
        if not for_files:  # stored values are resolved: always RGB
            return {"description": desc, **rgb}
        return {"description": desc, "oneOf": [rgb, {"type": "string", "pattern": "^#[0-9a-fA-F]{6}$"},
                                               {"const": AUTO}]}
    if spec.kind == "choice":
        return {"description": desc, "enum": list(spec.choices)}
    return {"description": desc, "type": "array", "items": {"type": "string", "minLength": 1}, "uniqueItems": True}


def params_file_schema() -> dict:
    """The JSON Schema of parameter files (``schemas/kirikomi_params.schema.json``), from the table."""
    props: dict[str, Any] = {"$schema": {"type": "string"}}
    for spec in PARAMETERS:
        props[spec.name] = _json_property(spec, for_files=True)
        if spec.symbol:
            props[spec.symbol] = {"$ref": f"#/properties/{spec.name}"}
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": "https://kirikomi-assets.invalid/schemas/kirikomi_params.schema.json",
        "title": "kirikomi highlight parameters",
        "description": "Band parameters of the kirikomi (cut-in) hair highlight (2013 thesis, eqs 2.1-2.9) and the "
                       "effects a scene calls for. Numbers are in units of A.N on the highlight sphere. Thesis "
                       "symbols (" + ", ".join(ALIASES) + ") are accepted as aliases. Generated from "
                       "kirikomi_assets/parameters.py; the library checks the cross-field rule upper_limit >= "
                       "lower_limit and names the parameter in its message.",
        "type": "object",
        "additionalProperties": False,
        "properties": props,
    }


def extension_parameters_schema() -> dict:
    """The ``parameters`` object of the ``KIRIKOMI_hair_highlight`` glTF extension's schema."""
    band = [p for p in PARAMETERS if p.name != "effects"]  # effects sit beside the parameters
    return {"type": "object", "additionalProperties": False, "required": [p.name for p in band],
            "properties": {p.name: _json_property(p, for_files=False) for p in band}}


def stored_default(spec: ParameterSpec) -> Any:
    """The default as a stored attribute holds it (an ``auto`` colour is stored resolved; its schema fallback
    is :data:`AUTO_COLOR_FALLBACK`)."""
    return AUTO_COLOR_FALLBACK if spec.kind == "color" and spec.default == AUTO else spec.default


def _usd_value(spec: ParameterSpec) -> str:
    d = stored_default(spec)
    if spec.kind == "number":
        return f"{d:g}"
    if spec.kind == "color":
        return "(" + ", ".join(f"{c:g}" for c in d) + ")"
    if spec.kind == "choice":
        return f'"{d}"'
    return "[" + ", ".join(f'"{v}"' for v in d) + "]"


USD_TYPE_NAMES = {"Double": "double", "Color3d": "color3d", "Token": "token", "TokenArray": "token[]"}


def usd_schema_attributes(indent: str = "    ") -> str:
    """The band attributes of ``KirikomiHighlightAPI`` in ``schemas/schema.usda``, as usda text."""
    lines = []
    for spec in PARAMETERS:
        doc = _doc(spec)
        head = f"{indent}{'uniform ' if spec.uniform else ''}{USD_TYPE_NAMES[spec.usd_type]} kirikomi:{spec.name}"
        lines.append(f"{head} = {_usd_value(spec)} (")
        if spec.choices:
            lines.append(f"{indent}    allowedTokens = [" + ", ".join(f'"{c}"' for c in spec.choices) + "]")
        lines.append(f'{indent}    doc = "{doc}"')
        lines.append(f"{indent})")
    return "\n".join(lines)


def cli_help() -> str:
    """The band parameters for the epilog of every command that takes ``--set``/``--params``."""
    lines = ["band parameters (--set NAME=VALUE, or a JSON file with --params; thesis symbols in brackets):"]
    for spec in PARAMETERS:
        label = spec.name + (f" [{spec.symbol}]" if spec.symbol else "")
        if spec.kind == "number":
            d = f"{spec.default:g}"
        elif spec.kind == "color":
            d = spec.default if spec.default == AUTO else ",".join(f"{c:g}" for c in spec.default)
        elif spec.kind == "choice":
            d = spec.default
        else:
            d = ",".join(spec.default)
        extra = ""
        if spec.kind == "number" and (spec.minimum is not None or spec.maximum is not None):
            lo = "" if spec.minimum is None else f"{spec.minimum:g}"
            hi = "" if spec.maximum is None else f"{spec.maximum:g}"
            extra = f" [{lo}..{hi}]"
        lines.append(f"  {label:<20} {spec.help}{extra} (default {d})")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------------
# Parameter files and --set
# ---------------------------------------------------------------------------------------------------
def params_schema() -> dict:
    """The committed JSON Schema of parameter files (equal to :func:`params_file_schema`; a test checks)."""
    from .package_files import read_schema_text

    return json.loads(read_schema_text(SCHEMA_NAME))


#: parameter files are small; anything bigger (or deeper) is not one
MAX_PARAMS_FILE_BYTES = 1 << 20
MAX_JSON_DEPTH = 32


def _depth(value: Any, level: int = 0) -> int:
    if level > MAX_JSON_DEPTH:
        return level
    if isinstance(value, dict):
        return max((_depth(v, level + 1) for v in value.values()), default=level + 1)
    if isinstance(value, list):
        return max((_depth(v, level + 1) for v in value), default=level + 1)
    return level


def check_params_dict(data: Any, where: str) -> dict[str, Any]:
    """Schema-check a parameter object (from a file, a request body ...); returns it without ``$schema``."""
    import jsonschema

    if _depth(data) > MAX_JSON_DEPTH:
        raise ParameterError(f"{where}: nested deeper than {MAX_JSON_DEPTH} levels; not a parameter file")
    validator = jsonschema.Draft202012Validator(params_schema())
    errors = sorted(validator.iter_errors(data), key=lambda e: list(e.absolute_path))
    if errors:
        e = errors[0]
        at = "/".join(str(p) for p in e.absolute_path) or "(top level)"
        raise ParameterError(f"{where}: parameter '{at}': {e.message}")
    data = dict(data)
    data.pop("$schema", None)
    return data


def load_params_file(path: str | os.PathLike) -> dict[str, Any]:
    """Read and schema-check a parameter JSON file; returns its dict (thesis aliases kept)."""
    from .io.resources import read_option_file

    path = Path(path)
    raw = read_option_file(path, "parameter file", limit=MAX_PARAMS_FILE_BYTES)  # a regular file: no FIFO, device

    def refuse_constant(name):
        raise ValueError(f"{name} is not JSON")

    try:
        data = json.loads(raw.decode("utf-8"), parse_constant=refuse_constant)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from exc
    if _depth(data) <= MAX_JSON_DEPTH:
        for key, value in data.items() if isinstance(data, dict) else ():
            values = value if isinstance(value, list) else [value]
            if any(isinstance(v, float) and not math.isfinite(v) for v in values):
                raise InputError(f"{path}: parameter '{key}' holds a number too large for a float")
    return check_params_dict(data, str(path))


def parse_set(items: list[str] | None) -> dict[str, Any]:
    """``["width=0.2", "color=#ffeecc", "effects=base,highlight"]`` -> dict typed by each parameter's kind."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ParameterError(f"--set expects name=value, got '{item}'")
        value = value.strip()
        spec = BY_NAME.get(ALIASES.get(key, key))
        if spec is None:
            raise ParameterError(f"--set: unknown parameter '{key}'; known: {', '.join(BY_NAME)} "
                                 f"(aliases {', '.join(ALIASES)})")
        if spec.kind == "names":
            out[key] = [v for v in (x.strip() for x in value.split(",")) if v]
        elif spec.kind == "number":
            try:
                out[key] = float(value)
            except ValueError as exc:
                raise ParameterError(f"--set {key}: '{value}' is not a number") from exc
        else:
            out[key] = value
    return out


def gather_overrides(params_file: str | None, sets: list[str] | None) -> dict[str, Any]:
    """File first, then ``--set`` on top (an alias and its name count as the same parameter)."""
    merged: dict[str, Any] = {}
    for source in (load_params_file(params_file) if params_file else {}, parse_set(sets)):
        for key, value in source.items():
            name = ALIASES.get(key, key)
            for other in [k for k in merged if ALIASES.get(k, k) == name]:
                del merged[other]
            merged[key] = value
    return merged
