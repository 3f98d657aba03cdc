"""The one parameter table and everything derived from it: the dataclass, the schemas, the CLI help."""

from __future__ import annotations

import dataclasses
import json

import jsonschema
import pytest

from kirikomi_assets.errors import ParameterError
from kirikomi_assets.parameters import (
    ALIASES,
    PARAMETERS,
    HighlightParams,
    cli_help,
    params_file_schema,
    stored_default,
    table,
    tolerant_values,
)
from kirikomi_assets.schema_tool import SCHEMA_DIR, stale_files


def test_dataclass_fields_are_the_table_in_order_with_its_defaults():
    fields = dataclasses.fields(HighlightParams)
    assert [f.name for f in fields] == [p.name for p in PARAMETERS]
    defaults = HighlightParams()
    for spec in PARAMETERS:
        assert getattr(defaults, spec.name) == spec.default


def test_committed_schema_files_are_generated_from_the_table():
    assert stale_files() == [], "run: python -m kirikomi_assets.schema_tool"


def test_generated_usd_schema_has_every_parameter_with_type_default_and_tokens():
    from pxr import Sdf

    layer = Sdf.Layer.OpenAsAnonymous(str(SCHEMA_DIR / "generatedSchema.usda"))
    prim = layer.GetPrimAtPath("/KirikomiHighlightAPI")
    type_names = {"Double": Sdf.ValueTypeNames.Double, "Color3d": Sdf.ValueTypeNames.Color3d,
                  "Token": Sdf.ValueTypeNames.Token, "TokenArray": Sdf.ValueTypeNames.TokenArray}
    for spec in PARAMETERS:
        attr = prim.attributes["kirikomi:" + spec.name]
        assert attr.typeName == type_names[spec.usd_type], spec.name
        default = attr.default
        if spec.kind in ("color", "names"):
            default = tuple(default)
        stored = stored_default(spec)  # an auto colour is stored resolved: the schema holds its fallback
        assert default == pytest.approx(stored) if spec.kind != "names" else default == stored
        assert (attr.variability == Sdf.VariabilityUniform) == spec.uniform, spec.name
        if spec.choices:
            assert list(attr.allowedTokens) == list(spec.choices)


def test_file_schema_accepts_the_defaults_and_aliases_and_refuses_out_of_range():
    schema = params_file_schema()
    validator = jsonschema.Draft202012Validator(schema)
    assert not list(validator.iter_errors(HighlightParams().to_dict()))
    assert not list(validator.iter_errors({"e": 0.2, "h": 0.1, "color": "#ffeecc"}))
    for spec in PARAMETERS:
        if spec.kind == "number" and spec.maximum is not None:
            assert list(validator.iter_errors({spec.name: spec.maximum + 0.5})), spec.name
            with pytest.raises(ParameterError, match=spec.name):
                HighlightParams.from_dict({spec.name: spec.maximum + 0.5})
        if spec.choices:
            assert list(validator.iter_errors({spec.name: "nonsense"}))
            with pytest.raises(ParameterError, match=spec.name):
                HighlightParams.from_dict({spec.name: "nonsense"})


def test_every_parameter_is_in_the_cli_help_with_its_symbol_and_default():
    lines = cli_help().splitlines()
    for spec in PARAMETERS:
        label = spec.name + (f" [{spec.symbol}]" if spec.symbol else "")
        (line,) = [ln for ln in lines if ln.split()[:1] == [spec.name]]
        assert line.lstrip().startswith(label), line
        default = spec.default if isinstance(spec.default, str) else (
            f"{spec.default:g}" if spec.kind == "number" else ",".join(map(str, spec.default)))
        assert line.endswith(f"(default {default})"), line
    assert set(ALIASES) == {"e", "h", "i", "j", "n", "r"}


def test_table_json_is_what_a_ui_needs():
    rows = json.loads(json.dumps(table()))
    assert [r["name"] for r in rows] == [p.name for p in PARAMETERS]
    width = rows[0]
    assert width["symbol"] == "e" and width["ui_range"] == [0.0, 1.0] and width["default"] == 0.3


def test_tolerant_values_bring_every_stored_value_into_range_or_drop_it():
    got = tolerant_values({"width": -1.0, "cut": 5.0, "profile_length": float("nan"), "color": [2, 0.5, -1],
                           "width_mode": "sideways", "effects": ["base"]})
    assert got["width"] == 0.0 and got["cut"] == 2.0 and "profile_length" not in got
    assert got["color"] == (1.0, 0.5, 0.0) and "width_mode" not in got and got["effects"] == ("base",)
    HighlightParams.from_dict(got)  # always valid


def test_an_effect_named_twice_is_refused_and_a_stored_one_counts_once():
    """The JSON Schemas say uniqueItems: the library refuses what they refuse, before anything is written (a
    glTF export found it only at its end, naming a staging folder)."""
    from kirikomi_assets.parameters import BY_NAME

    with pytest.raises(ParameterError, match="'mask' more than once"):
        HighlightParams(effects=("mask", "highlight", "mask"))
    assert BY_NAME["effects"].clamp(["base", "mask", "mask"]) == ("base", "mask")


@pytest.mark.parametrize("given", [{"hair": ("Hair",), "exclude": ("Hair",)}, {"head": "Head", "exclude": ("Head",)},
                                   {"head": "Head", "hair": ("Head",)}])
def test_a_mesh_given_two_roles_is_refused(given):
    from kirikomi_assets.pipeline import FitOptions

    with pytest.raises(ParameterError, match="one role"):
        FitOptions(**given)
