"""Folders of process/bake OUTs: what a kirikomi layer composes is checked as part of it; a bake layer records
the parameters it baked with; the baked effect reads a bake's view set (and warns when there is nothing to read)."""

from __future__ import annotations

import contextlib
import io
import json
import warnings

import jsonschema
import numpy as np
import pytest
from pxr import Usd
from referencing import Registry, Resource

from kirikomi_assets.bake import BakeOptions, bake_asset
from kirikomi_assets.batch.inputs import find_inputs
from kirikomi_assets.cli import main
from kirikomi_assets.masks import MaskOptions
from kirikomi_assets.pipeline import KirikomiWarning, ProcessOptions, ViewSpec, load_setup, process, render_views
from kirikomi_assets.render.camera import orbit_camera
from kirikomi_assets.render.renderer import RenderOptions
from kirikomi_assets.validate import walk_paths

from .conftest import FIXTURES, ROOT, band_pixels

SMALL = ProcessOptions(mask=MaskOptions(size=64), render=RenderOptions(width=32, height=32),
                       views=ViewSpec(names=("front",)))
GREEN = {"color": [0.0, 1.0, 0.0], "opacity": 1.0}


@pytest.fixture(scope="module")
def outs(tmp_path_factory):
    """``root/a/run``: a process OUT of a glTF (layer, geometry.usdc, GLB copy); ``root/b/bake``: a bake of that
    layer with a green band; ``root/c/zup.usda``: a plain USD character no layer composes."""
    root = tmp_path_factory.mktemp("outs")
    process(FIXTURES / "demo_small.glb", root / "a" / "run", SMALL)
    bake_asset(root / "a" / "run" / "kirikomi.usda", root / "b" / "bake", BakeOptions(size=64, views="front,side"),
               overrides=GREEN)
    (root / "c").mkdir()
    (root / "c" / "zup.usda").write_bytes((FIXTURES / "variants" / "zup_centimetres.usda").read_bytes())
    return root


def test_a_folder_walk_skips_what_a_layer_composes_and_says_why(outs):
    run, bake = outs / "a" / "run", outs / "b" / "bake"
    files, skipped = walk_paths([str(outs / "a")])
    assert files == [str(run / "demo_small_kirikomi.glb"), str(run / "kirikomi.usda")]
    assert skipped == [{"path": str(run / "geometry.usdc"), "composed_by": str(run / "kirikomi.usda"),
                        "reason": f"composed by the kirikomi layer {run / 'kirikomi.usda'}, checked as part of its "
                                  "stage"}]
    # a bake layer composes its base layer and that one's geometry: the geometry is attributed to the bake
    # layer, which no layer composes; the base layer has its own stored setup and is checked too; a plain USD
    # character is an asset of its own
    files, skipped = walk_paths([str(outs)])
    assert files == [str(run / "demo_small_kirikomi.glb"), str(run / "kirikomi.usda"),
                     str(bake / "kirikomi_bake.usda"), str(outs / "c" / "zup.usda")]
    assert {s["path"]: s["composed_by"] for s in skipped} == {
        str(run / "geometry.usdc"): str(bake / "kirikomi_bake.usda")}
    # named files are checked as given
    assert walk_paths([str(run / "geometry.usdc"), str(run)]) == (
        [str(run / "geometry.usdc"), str(run / "demo_small_kirikomi.glb"), str(run / "kirikomi.usda")],
        [{"path": str(run / "geometry.usdc"), "composed_by": str(run / "kirikomi.usda"),
          "reason": f"composed by the kirikomi layer {run / 'kirikomi.usda'}, checked as part of its stage"}])


def test_validate_on_an_out_folder_reports_the_skipped_geometry(outs, tmp_path):
    out, err = io.StringIO(), io.StringIO()
    report = tmp_path / "r.json"
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["validate", str(outs / "a"), "-q", "--json", str(report), "--size", "48", "--sweep", "yaw=0",
                     "--sweep", "pitch=0", "--rules", "band-visible-front-back"])
    assert code == 0, out.getvalue()
    lines = out.getvalue().splitlines()
    assert f"skipped   {outs / 'a' / 'run' / 'geometry.usdc'}  (composed by the kirikomi layer " \
           f"{outs / 'a' / 'run' / 'kirikomi.usda'}, checked as part of its stage)" in lines
    assert not any(line.startswith(("passed", "failed", "error")) and "geometry.usdc" in line for line in lines)
    assert lines[-1].endswith("; 1 skipped")
    data = json.loads(report.read_text())
    assert [a["path"] for a in data["assets"]] == [str(outs / "a" / "run" / n)
                                                   for n in ("demo_small_kirikomi.glb", "kirikomi.usda")]
    assert [s["path"] for s in data["skipped"]] == [str(outs / "a" / "run" / "geometry.usdc")]
    assert data["summary"]["skipped"] == 1
    schema = json.loads((ROOT / "schemas" / "kirikomi_validation.schema.json").read_text())
    jsonschema.Draft202012Validator(schema).validate(data)


def test_a_batch_walks_folders_as_validate_does(outs):
    inputs, skipped = find_inputs([str(outs)])
    assert sorted(i.asset for i in inputs) == sorted(walk_paths([str(outs)])[0])
    assert {s["path"] for s in skipped} == {str(outs / "a" / "run" / "geometry.usdc")}
    # a layer named explicitly still makes the folder's copy of its geometry a part of it; the layer itself runs
    inputs, skipped = find_inputs([str(outs / "a" / "run" / "kirikomi.usda"), str(outs / "c")])
    assert [i.asset for i in inputs] == [str(outs / "a" / "run" / "kirikomi.usda"), str(outs / "c" / "zup.usda")]
    assert skipped == []


def test_the_bake_layer_and_index_record_the_parameters_baked_with(outs):
    bake = outs / "b" / "bake"
    base_stage = Usd.Stage.Open(str(outs / "a" / "run" / "kirikomi.usda"))
    bake_stage = Usd.Stage.Open(str(bake / "kirikomi_bake.usda"))
    base, layer = base_stage.GetPrimAtPath("/Character"), bake_stage.GetPrimAtPath("/Character")
    assert tuple(base.GetAttribute("kirikomi:color").Get()) != (0.0, 1.0, 0.0)
    assert tuple(layer.GetAttribute("kirikomi:color").Get()) == (0.0, 1.0, 0.0)
    assert layer.GetAttribute("kirikomi:opacity").Get() == 1.0
    # the parameters compose over the base layer's: a setup read from the bake layer is the one baked
    _, setup, _ = load_setup(bake / "kirikomi_bake.usda", None)
    assert setup.params.color == (0.0, 1.0, 0.0) and setup.params.opacity == 1.0
    index = json.loads((bake / "bake" / "index.json").read_text())
    assert index["parameters"] == setup.params.to_dict()
    schemas = {name: json.loads((ROOT / "schemas" / name).read_text())
               for name in ("kirikomi_bake_index.schema.json", "kirikomi_params.schema.json")}
    registry = Registry().with_resources((s["$id"], Resource.from_contents(s)) for s in schemas.values())
    validator = jsonschema.Draft202012Validator(schemas["kirikomi_bake_index.schema.json"], registry=registry)
    validator.validate(index)
    with pytest.raises(jsonschema.ValidationError):
        validator.validate({**index, "parameters": {**index["parameters"], "width": -1}})


def _render(setup, character, yaw: float):
    camera = orbit_camera(setup.frame, setup.sphere, yaw, 0.0, name=f"yaw{yaw:g}")
    return render_views(character, setup, [camera], RenderOptions(width=96, height=96))[0]


def _band(setup, character, yaw: float) -> np.ndarray:
    """(H, W) bool: pixels showing the pure-green band."""
    return band_pixels(_render(setup, character, yaw).color)


def test_the_baked_effect_blends_the_bake_view_set_for_the_camera(outs):
    live_character, live, _ = load_setup(outs / "b" / "bake" / "kirikomi_bake.usda", None)
    character, baked, _ = load_setup(outs / "b" / "bake" / "kirikomi_bake.usda", None,
                                     {"effects": ["base", "baked"]})
    assert all(len(t.bake_views) == 2 and len(t.bake_textures) == 2 for t in baked.hair)
    with warnings.catch_warnings():
        warnings.simplefilter("error", KirikomiWarning)
        front = _band(baked, character, 0.0)
        between = _render(baked, character, 45.0).highlight  # two views' bands blended: partly covered pixels
    live_front = _band(live, live_character, 0.0)
    assert live_front.sum() > 50
    # from a baked view the texture lookup draws the live band (64-texel textures: edges differ a little)
    assert (front & live_front).sum() / (front | live_front).sum() > 0.6
    assert (between > 0.2).sum() > 20  # between the two baked views: their blend, not nothing


def test_the_baked_effect_without_baked_textures_warns_naming_the_hair(outs):
    character, setup, _ = load_setup(outs / "a" / "run" / "kirikomi.usda", None, {"effects": ["base", "baked"]})
    with pytest.warns(KirikomiWarning, match=r"hair prim /Character/Hair has no kirikomi:baked texture .* no baked "
                                             r"view set \(kirikomi:bake:textures"):
        band = _band(setup, character, 0.0)
    assert band.sum() == 0


def test_a_batch_report_lists_what_its_folder_walk_skipped(outs, tmp_path):
    """batch.json says, as validate's report does, which files of a folder were left to the layer composing them
    (a batch plan carries them to the report unit too)."""
    from kirikomi_assets.batch.runner import build_report

    skipped = [{"path": "/x/geometry.usdc", "composed_by": "/x/kirikomi.usda", "reason": "composed by ..."}]
    from kirikomi_assets.batch.settings import BatchSettings

    report = build_report({"assets": [], "units": []}, {}, BatchSettings(), scheduler="none", seconds=0.0,
                          started="2026-01-01T00:00:00+00:00", submitted=0, skipped=skipped)
    assert report["skipped"] == skipped and report["summary"]["skipped"] == 1
    schema = json.loads((ROOT / "schemas" / "kirikomi_batch.schema.json").read_text())
    jsonschema.Draft202012Validator(schema).validate(report)
    plan = tmp_path / "plan.json"
    assert main(["batch", str(outs / "a"), "-o", str(tmp_path / "farm"), "--steps", "validate", "--plan", str(plan),
                 "-q"]) == 0
    assert [s["path"] for s in json.loads(plan.read_text())["skipped"]] == [str(outs / "a" / "run" / "geometry.usdc")]


def test_a_self_contained_layer_under_a_bake_is_still_checked_on_its_own(outs, tmp_path):
    """A flattened kirikomi layer names no other file; a bake layer over it must not make it a mere part (its own
    stored setup, which the bake overrides, would pass the gate unchecked)."""
    import shutil

    folder = tmp_path / "fl"
    shutil.copytree(outs / "a" / "run" / "masks", folder / "masks")
    shutil.copy(outs / "a" / "run" / "kirikomi.usda", folder / "layer.usda")
    shutil.copy(outs / "a" / "run" / "geometry.usdc", folder / "geometry.usdc")
    Usd.Stage.Open(str(folder / "layer.usda")).Export(str(folder / "flat.usda"))  # flattened: names no file
    (folder / "layer.usda").unlink()
    (folder / "geometry.usdc").unlink()
    bake_asset(folder / "flat.usda", folder / "baked", BakeOptions(size=32, views="front"))
    files, skipped = walk_paths([str(folder)])
    assert str(folder / "flat.usda") in files and str(folder / "baked" / "kirikomi_bake.usda") in files, files
    assert skipped == []


def test_a_folder_walk_leaves_hidden_folders_out(tmp_path):
    """validate of a folder holding a batch's OUT went into its hidden .batch store: 76 'assets', exit 2 (a
    trial's). Hidden files and folders are left out, as batch leaves them; a file named is still checked."""
    import shutil

    from kirikomi_assets.validate import walk_paths

    from .conftest import FIXTURES

    (tmp_path / ".batch" / "hero").mkdir(parents=True)
    shutil.copy(FIXTURES / "demo_small.glb", tmp_path / "hero.glb")
    shutil.copy(FIXTURES / "demo_small.glb", tmp_path / ".batch" / "hero" / "stored.glb")
    shutil.copy(FIXTURES / "demo_small.glb", tmp_path / ".hidden.glb")
    files, skipped = walk_paths([str(tmp_path)])
    assert files == [str(tmp_path / "hero.glb")] and skipped == []
    assert walk_paths([str(tmp_path / ".hidden.glb")])[0] == [str(tmp_path / ".hidden.glb")]
