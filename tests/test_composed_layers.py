"""Folders of process/bake OUTs: what a kirikomi layer composes is checked as part of it."""

from __future__ import annotations

import contextlib
import io
import json

import jsonschema
import pytest

from kirikomi_assets.bake import BakeOptions, bake_asset
from kirikomi_assets.batch.inputs import find_inputs
from kirikomi_assets.cli import main
from kirikomi_assets.masks import MaskOptions
from kirikomi_assets.pipeline import ProcessOptions, ViewSpec, process
from kirikomi_assets.render.renderer import RenderOptions
from kirikomi_assets.validate import walk_paths

from .conftest import FIXTURES, ROOT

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
    # a bake layer composes its base layer and that one's geometry: both are attributed to the bake layer,
    # which no layer composes; a plain USD character is an asset of its own
    files, skipped = walk_paths([str(outs)])
    assert files == [str(run / "demo_small_kirikomi.glb"), str(bake / "kirikomi_bake.usda"),
                     str(outs / "c" / "zup.usda")]
    assert {s["path"]: s["composed_by"] for s in skipped} == {
        str(run / "geometry.usdc"): str(bake / "kirikomi_bake.usda"),
        str(run / "kirikomi.usda"): str(bake / "kirikomi_bake.usda")}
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
    assert {s["path"] for s in skipped} == {str(outs / "a" / "run" / n) for n in ("geometry.usdc", "kirikomi.usda")}
    # a layer named explicitly still makes the folder's copy of its geometry a part of it; the layer itself runs
    inputs, skipped = find_inputs([str(outs / "a" / "run" / "kirikomi.usda"), str(outs / "c")])
    assert [i.asset for i in inputs] == [str(outs / "a" / "run" / "kirikomi.usda"), str(outs / "c" / "zup.usda")]
    assert skipped == []
