"""Parameters from files and the command line: a JSON file checked by a JSON Schema, ``--set k=v``.

Both produce a plain dict of overrides; :meth:`HighlightParams.from_dict` merges and validates it, so
the same names (or thesis symbols) work everywhere.
"""

from __future__ import annotations

import json
import os
from importlib import resources
from pathlib import Path
from typing import Any

from .errors import InputError, ParameterError

SCHEMA_NAME = "kirikomi_params.schema.json"


def params_schema() -> dict:
    return json.loads(resources.files("kirikomi_assets.schemas").joinpath(SCHEMA_NAME).read_text())


def load_params_file(path: str | os.PathLike) -> dict[str, Any]:
    """Read and schema-check a parameter JSON file; returns its dict (thesis aliases kept)."""
    import jsonschema

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such parameter file")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from exc
    validator = jsonschema.Draft202012Validator(params_schema())
    errors = sorted(validator.iter_errors(data), key=lambda e: list(e.absolute_path))
    if errors:
        e = errors[0]
        where = "/".join(str(p) for p in e.absolute_path) or "(top level)"
        raise ParameterError(f"{path}: parameter '{where}': {e.message}")
    data.pop("$schema", None)
    return data


def parse_set(items: list[str] | None) -> dict[str, Any]:
    """``["width=0.2", "color=#ffeecc", "effects=base,highlight"]`` -> dict with typed values."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ParameterError(f"--set expects name=value, got '{item}'")
        value = value.strip()
        if key == "effects":
            out[key] = [v for v in (x.strip() for x in value.split(",")) if v]
        elif key in ("color", "width_mode", "cut_side"):
            out[key] = value
        else:
            try:
                out[key] = float(value)
            except ValueError as exc:
                raise ParameterError(f"--set {key}: '{value}' is not a number") from exc
    return out


def gather_overrides(params_file: str | None, sets: list[str] | None) -> dict[str, Any]:
    """File first, then ``--set`` on top (an alias and its name count as the same parameter)."""
    from .highlight import ALIASES

    merged: dict[str, Any] = {}
    for source in (load_params_file(params_file) if params_file else {}, parse_set(sets)):
        for key, value in source.items():
            merged.pop(key, None)
            merged.pop(ALIASES.get(key, key), None)
            for alias, name in ALIASES.items():
                if name == key:
                    merged.pop(alias, None)
            merged[key] = value
    return merged
