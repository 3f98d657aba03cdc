"""kirikomi's checks as pxr.UsdValidation validators, and every layer the tool writes passing every validator."""

from __future__ import annotations

import shutil

import pytest
from pxr import Sdf, Usd, UsdGeom, UsdValidation

import kirikomi_assets  # noqa: F401  (registers the schema and the validators)
from kirikomi_assets.bake import BakeOptions, bake_asset
from kirikomi_assets.masks import MaskOptions
from kirikomi_assets.pipeline import ProcessOptions, ViewSpec, process
from kirikomi_assets.render.renderer import RenderOptions
from kirikomi_assets.usd_validators import VALIDATORS

from .conftest import FIXTURES

SMALL = ProcessOptions(mask=MaskOptions(size=64), render=RenderOptions(width=32, height=32),
                       views=ViewSpec(names=("front",)))


def errors_of(path, keyword_only=False):
    registry = UsdValidation.ValidationRegistry()
    validators = (registry.GetOrLoadValidatorsByName([m.name for m in registry.GetValidatorMetadataForKeyword(
        "kirikomi")]) if keyword_only else registry.GetOrLoadAllValidators())
    stage = Usd.Stage.Open(str(path))
    return [(e.GetName(), e.GetMessage()) for e in UsdValidation.ValidationContext(validators).Validate(stage)
            if e.GetType() == UsdValidation.ValidationErrorType.Error]


def test_the_kirikomi_validators_are_registered_by_name_and_keyword():
    names = {m.name for m in UsdValidation.ValidationRegistry().GetValidatorMetadataForKeyword("kirikomi")}
    assert names == {f"kirikomi:{name}" for name, *_ in VALIDATORS}


@pytest.fixture(scope="module")
def written_layers(tmp_path_factory):
    """Every kind of USD layer the tool writes, from a glTF source and from a Z-up centimetre USD source."""
    tmp = tmp_path_factory.mktemp("layers")
    process(FIXTURES / "demo_small.glb", tmp / "gltf", SMALL)
    process(FIXTURES / "variants" / "zup_centimetres.usda", tmp / "usd", SMALL)
    bake = BakeOptions(size=64, views="front,side")
    bake_asset(FIXTURES / "variants" / "zup_centimetres.usda", tmp / "bake", bake, mask_options=MaskOptions(size=64))
    bake_asset(tmp / "gltf" / "kirikomi.usda", tmp / "bake_layer", bake)
    return tmp


@pytest.mark.parametrize("rel", ["gltf/kirikomi.usda", "gltf/geometry.usdc", "usd/kirikomi.usda",
                                 "bake/kirikomi.usda", "bake/kirikomi_bake.usda", "bake_layer/kirikomi_bake.usda"])
def test_every_layer_the_tool_writes_passes_every_registered_validator(written_layers, rel):
    assert errors_of(written_layers / rel) == []


def test_the_bake_layer_carries_the_source_units_and_up_axis(written_layers):
    stage = Usd.Stage.Open(str(written_layers / "bake" / "kirikomi_bake.usda"))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(0.01)


@pytest.mark.parametrize("name", sorted(p.name for p in (FIXTURES / "validation" / "clean").glob("*.usda")))
def test_clean_fixtures_pass_the_kirikomi_validators(name):
    assert errors_of(FIXTURES / "validation" / "clean" / name, keyword_only=True) == []


def _edited_layer(tmp_path, edit):
    """A copy of a clean layer (beside its shared geometry) with one edit applied to its root prim spec."""
    work = tmp_path / "validation"
    shutil.copytree(FIXTURES / "validation", work)
    path = work / "clean" / "demo.usda"
    layer = Sdf.Layer.FindOrOpen(str(path))
    edit(layer, layer.GetPrimAtPath("/Character"))
    layer.Save()
    return path


@pytest.mark.parametrize("edit, needle", [
    (lambda layer, root: setattr(root.attributes["kirikomi:opacity"], "default", 1.5),
     "kirikomi:opacity: parameter 'opacity' must lie in [0, 1]"),
    (lambda layer, root: setattr(root.attributes["kirikomi:width_mode"], "default", "sideways"),
     "kirikomi:width_mode"),
    (lambda layer, root: root.RemoveProperty(root.attributes["kirikomi:cut"]), "kirikomi:cut is not authored"),
    (lambda layer, root: setattr(root.attributes["kirikomi:sphere:radius"], "default", 5.0), "horizontal half-size"),
    (lambda layer, root: root.relationships["kirikomi:hair"].targetPathList.Append("/Character/NoSuchHair"),
     "/Character/NoSuchHair does not exist"),
    (lambda layer, root: setattr(layer.GetAttributeAtPath("/Character/Hair.kirikomi:mask"), "default",
                                 Sdf.AssetPath("./missing_mask.png")), "does not resolve"),
    (lambda layer, root: setattr(layer.GetAttributeAtPath("/Character/Hair.kirikomi:uv_primvar"), "default",
                                 "kirikomi:st"), "UV primvar 'kirikomi:st'"),
])
def test_a_broken_setup_gets_a_kirikomi_error_from_a_plain_validation_run(tmp_path, edit, needle):
    path = _edited_layer(tmp_path, edit)
    found = errors_of(path)
    assert any(needle in message for _, message in found), found



@pytest.mark.parametrize("first, then", [("kirikomi_assets", "pxr.UsdValidation"),
                                         ("pxr.UsdValidation", "kirikomi_assets")])
def test_validators_are_registered_whichever_is_imported_first(first, then):
    import subprocess
    import sys

    code = (f"import sys, importlib; importlib.import_module('{first}');"
            "print('pxr.UsdValidation' in sys.modules);"
            f"importlib.import_module('{then}'); from pxr import UsdValidation;"
            "print(sorted(m.name for m in UsdValidation.ValidationRegistry().GetValidatorMetadataForKeyword("
            "'kirikomi')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split("\n")
    # importing the package alone does not pay for pxr.UsdValidation (~0.12 s)
    assert out[0] == ("False" if first == "kirikomi_assets" else "True")
    assert out[1] == str(sorted(f"kirikomi:{name}" for name, *_ in VALIDATORS))


@pytest.mark.parametrize("first", ["kirikomi_assets", "pxr.Usd"])
def test_the_schema_is_known_to_stages_whichever_is_imported_first(first, tmp_path):
    """Importing the package imports no pxr module (a glTF's validate never needs one); the schema plugin is
    registered just before pxr.Usd first runs, or at once when it ran already: a stage knows the API either way."""
    import subprocess
    import sys

    from kirikomi_assets.cli import main

    assert main(["process", "-q", "-o", str(tmp_path / "out"), "--size", "16", "--views", "front",
                 "--mask-size", "32"]) == 0
    then = "pxr.Usd" if first == "kirikomi_assets" else "kirikomi_assets"
    code = (f"import sys, importlib; importlib.import_module('{first}');"
            "print(any(m.startswith('pxr') for m in sys.modules));"
            f"importlib.import_module('{then}'); from pxr import Usd;"
            f"stage = Usd.Stage.Open({str(tmp_path / 'out' / 'kirikomi.usda')!r});"
            "print(any(p.HasAPI('KirikomiHighlightAPI') for p in stage.Traverse()))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split("\n")
    assert out[0] == ("False" if first == "kirikomi_assets" else "True")
    assert out[1] == "True"
