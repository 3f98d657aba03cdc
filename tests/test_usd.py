"""The USD layer: schema applied, values read back, references not copies, UsdValidation clean."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from pxr import Usd

from kirikomi_assets.highlight import HighlightParams
from kirikomi_assets.pipeline import ProcessOptions, ViewSpec, load_setup, process
from kirikomi_assets.usd_schema import HAIR_API, HIGHLIGHT_API, validate_stage

from .conftest import FIXTURES


@pytest.fixture(scope="module")
def processed(tmp_path_factory):
    out = tmp_path_factory.mktemp("proc") / "out"
    params = HighlightParams(width=0.21, offset=0.33, color=(0.5, 0.6, 0.7), width_mode="mirrored",
                             cut_side="left", effects=("base", "highlight"))
    summary = process(FIXTURES / "demo_small.glb", out,
                      ProcessOptions(params=params, views=ViewSpec(names=("front",))))
    return out, summary, params


def test_layer_has_the_api_schemas_and_values_read_back_equal(processed):
    out, summary, params = processed
    stage = Usd.Stage.Open(str(out / "kirikomi.usda"))
    root = stage.GetDefaultPrim()
    assert root.HasAPI(HIGHLIGHT_API)
    assert root.GetAttribute("kirikomi:width").Get() == pytest.approx(0.21)
    assert root.GetAttribute("kirikomi:width_mode").Get() == "mirrored"
    assert list(root.GetAttribute("kirikomi:effects").Get()) == ["base", "highlight"]
    hair = root.GetRelationship("kirikomi:hair").GetTargets()
    assert [str(p) for p in hair] == ["/Character/Hair"]
    assert stage.GetPrimAtPath(hair[0]).HasAPI(HAIR_API)
    center = np.array(root.GetAttribute("kirikomi:sphere:center").Get())
    assert center == pytest.approx(summary["sphere"]["center"], abs=1e-12)

    from kirikomi_assets.io.usd import read_usd
    from kirikomi_assets.usd_schema import read_setup

    setup = read_setup(stage, read_usd(out / "kirikomi.usda"))
    assert setup.params == params
    assert setup.sphere.radius == pytest.approx(summary["sphere"]["radius"], rel=1e-12)


def test_layer_references_the_geometry_instead_of_copying_it(processed):
    out, _, _ = processed
    text = (out / "kirikomi.usda").read_text()
    assert "@./geometry.usdc@</Character>" in text
    assert "points" not in text and "faceVertexIndices" not in text
    assert (out / "kirikomi.usda").stat().st_size < 20000


def test_layer_passes_usd_validation(processed):
    out, _, _ = processed
    assert validate_stage(out / "kirikomi.usda") == []
    assert validate_stage(out / "geometry.usdc") == []


def test_plain_usd_without_our_package_still_reads_the_attributes(processed):
    out, _, _ = processed
    code = ("from pxr import Usd; s = Usd.Stage.Open(r'%s'); p = s.GetDefaultPrim(); "
            "print(p.GetAttribute('kirikomi:width').Get(), p.GetAttribute('kirikomi:sphere:radius').Get() > 0)"
            % (out / "kirikomi.usda"))
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.split() == ["0.21", "True"]


def test_summary_reports_sphere_in_source_coordinates(processed):
    out, summary, _ = processed
    data = json.loads((out / "summary.json").read_text())
    assert data["sphere"] == summary["sphere"]
    assert data["head"]["parts"] == ["Head"] and [h["part"] for h in data["hair"]] == ["Hair"]
    # the demo head is centred at y 1.52 m, radius ~0.1 m, and wears a hair cap ~1.1x that
    assert data["sphere"]["center"][1] == pytest.approx(1.52, abs=0.03)
    assert 0.1 <= data["sphere"]["radius"] <= 0.125


def test_a_usd_source_is_referenced_where_it_is(tmp_path):
    out = tmp_path / "o"
    process(FIXTURES / "demo_small.usda", out, ProcessOptions(views=ViewSpec(names=("front",))))
    text = (out / "kirikomi.usda").read_text()
    assert "demo_small.usda@</Character>" in text
    assert not (out / "geometry.usdc").exists()
    assert validate_stage(out / "kirikomi.usda") == []


def test_generated_uvs_are_written_as_a_face_varying_primvar(tmp_path):
    out = tmp_path / "o"
    summary = process(FIXTURES / "demo_collapsed_uv.glb", out, ProcessOptions(views=ViewSpec(names=("front",))))
    assert summary["hair"][0]["uv_source"] == "xatlas"
    stage = Usd.Stage.Open(str(out / "kirikomi.usda"))
    hair = stage.GetPrimAtPath("/Character/Hair")
    assert hair.GetAttribute("kirikomi:uv_primvar").Get() == "kirikomi:st"
    from pxr import UsdGeom

    pv = UsdGeom.PrimvarsAPI(hair).GetPrimvar("kirikomi:st")
    assert pv.GetInterpolation() == "faceVarying"
    assert len(pv.Get()) == len(UsdGeom.Mesh(hair).GetFaceVertexIndicesAttr().Get())
    # reading the layer back gives the same masks and UVs, and renders
    character, setup, fit = load_setup(out / "kirikomi.usda", None)
    assert fit is None and setup.hair[0].uv_source == "xatlas"
    assert validate_stage(out / "kirikomi.usda") == []


def test_hair_split_out_of_a_shared_usd_mesh_is_a_geomsubset_the_layer_reads_back(tmp_path):
    """UsdSkel hair inside the face mesh, found by skin weights: the layer authors it as a face GeomSubset of family
    kirikomi:hair under the mesh (it has no prim of its own), keeps the SkelRoot a SkelRoot, and reading the layer
    back gives the same hair triangles, so the layer's preview is the asset's."""
    from pxr import UsdGeom

    from kirikomi_assets.masks import MaskOptions
    from kirikomi_assets.render.renderer import RenderOptions

    source = FIXTURES / "variants" / "usdskel_hair_in_face.usda"
    options = ProcessOptions(mask=MaskOptions(size=128), render=RenderOptions(width=96, height=96),
                             views=ViewSpec(names=("front", "face_down")))
    process(source, tmp_path / "out", options)
    layer = tmp_path / "out" / "kirikomi.usda"
    stage = Usd.Stage.Open(str(layer))
    root = stage.GetDefaultPrim()
    assert root.GetTypeName() == "SkelRoot"
    (target,) = root.GetRelationship("kirikomi:hair").GetTargets()
    subset = UsdGeom.Subset(stage.GetPrimAtPath(target))
    assert subset and subset.GetFamilyNameAttr().Get() == "kirikomi:hair" and subset.GetPrim().HasAPI(HAIR_API)
    assert validate_stage(layer) == []

    asset_character, asset_setup, _ = load_setup(source, None)
    layer_character, layer_setup, _ = load_setup(layer, None)
    a = asset_character.part(asset_setup.hair[0].part)
    b = layer_character.part(layer_setup.hair[0].part)
    assert len(a.faces) == len(b.faces) > 0
    assert np.allclose(np.sort(a.rest[a.faces].reshape(-1, 9), axis=0), np.sort(b.rest[b.faces].reshape(-1, 9),
                                                                                 axis=0))
    preview = tmp_path / "p"
    from kirikomi_assets.cli import main

    assert main(["preview", str(layer), "-o", str(preview), "--size", "96", "--views", "front,face_down", "-q"]) == 0
    from PIL import Image

    for view in ("front", "face_down"):
        x = np.asarray(Image.open(tmp_path / "out" / "previews" / f"{view}.png"), dtype=float)
        y = np.asarray(Image.open(preview / "previews" / f"{view}.png"), dtype=float)
        assert np.abs(x - y).mean() < 1.0, view


def test_a_layer_is_opened_once_to_load_its_setup(processed, monkeypatch):
    """load_setup reads the character and the stored setup from the one stage it checked is a layer."""
    import kirikomi_assets.io.usd as usd_io

    out, _, params = processed
    opened = []
    real = usd_io.open_stage
    monkeypatch.setattr(usd_io, "open_stage", lambda *a, **k: opened.append(a[0]) or real(*a, **k))
    character, setup, fit = load_setup(out / "kirikomi.usda", None)
    assert fit is None and setup.params.width == pytest.approx(params.width)
    assert len(opened) == 1, opened


def test_a_layer_packaged_as_usdz_reads_its_masks_from_the_package(processed, tmp_path):
    """UsdUtils packages the layer, its geometry and masks into one .usdz (as a pipeline hands it on); the masks
    are then package entries, which kirikomi reads through USD's resolver, not as files."""
    from pxr import Sdf, UsdUtils

    out, _, _ = processed
    package = tmp_path / "kirikomi.usdz"
    assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(out / "kirikomi.usda")), str(package))
    character, setup, _ = load_setup(package, None)
    _, unpacked, _ = load_setup(out / "kirikomi.usda", None)
    assert [h.part for h in setup.hair] == [h.part for h in unpacked.hair]
    for packed, loose in zip(setup.hair, unpacked.hair, strict=True):
        assert np.array_equal(packed.mask, loose.mask)
    from kirikomi_assets.cli import main

    assert main(["validate", "-q", str(package)]) == 0


QUAD_USDA = """#usda 1.0
(
    upAxis = "Y"
)
def Xform "Root" (
)
{
    matrix4d xformOp:transform = ( (0, 0, -2, 0), (0, 2, 0, 0), (2, 0, 0, 0), (1, 2, 3, 1) )
    uniform token[] xformOpOrder = ["xformOp:transform"]
    def Mesh "Quad"
    {
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = [0, 1, 2, 3]
        point3f[] points = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)]
        %s
    }
}
"""


@pytest.mark.parametrize("authored, expected", [
    # vertex normals, tilted as an artist edits them for toon shading; the xform turns local +x into world -z
    ('normal3f[] normals = [(1, 0, 0), (1, 0, 0), (0, 0, 1), (0, 0, 1)] (interpolation = "vertex")',
     {(0.0, 0.0): (0, 0, -1), (1.0, 1.0): (1, 0, 0)}),
    # primvars:normals wins over normals; face-varying, so the mesh is unwelded per corner
    ('normal3f[] normals = [(0, 0, 1), (0, 0, 1), (0, 0, 1), (0, 0, 1)] (interpolation = "vertex")\n'
     '        normal3f[] primvars:normals = [(0, 1, 0), (0, 1, 0), (1, 0, 0), (1, 0, 0)] '
     '(interpolation = "faceVarying")',
     {(0.0, 0.0): (0, 1, 0), (1.0, 1.0): (0, 0, -1)}),
])
def test_authored_normals_are_read_and_placed_as_the_points(tmp_path, authored, expected):
    """A USD mesh's own normals shade it (computed ones shaded Godette's layer differently from her VRM)."""
    from kirikomi_assets.io.usd import read_usd

    path = tmp_path / "quad.usda"
    path.write_text(QUAD_USDA % authored)
    (part,) = read_usd(path).parts
    normals = part.vertex_normals()
    local = (part.vertices - [1, 2, 3]) @ np.linalg.inv(np.array([[0, 0, -2], [0, 2, 0], [2, 0, 0]], float))
    for (x, y), n in expected.items():
        at = np.flatnonzero(np.all(np.abs(local[:, :2] - [x, y]) < 1e-9, axis=1))
        assert len(at) and np.allclose(normals[at], n, atol=1e-9), (x, y, normals[at])


def test_a_layer_shades_as_its_glTF_source(tmp_path):
    """The geometry a layer carries keeps the source's normals: a preview of the layer equals one of the VRM."""
    from kirikomi_assets.pipeline import render_views
    from kirikomi_assets.render.renderer import RenderOptions

    from .conftest import shared_asset

    vrm = shared_asset("godette_lowpoly.vrm")
    options = ProcessOptions(render=RenderOptions(width=96, height=96), views=ViewSpec(names=("front",)))
    process(vrm, tmp_path / "out", options)
    pictures = []
    for asset in (vrm, tmp_path / "out" / "kirikomi.usda"):
        character, setup, _ = load_setup(asset, HighlightParams())
        (result,) = render_views(character, setup, options.views.resolve(setup), options.render)
        pictures.append(result.color)
    assert np.abs(pictures[0] - pictures[1]).max() < 1 / 255


@pytest.mark.parametrize("interpolation", ["constant", "uniform", "vertex", "faceVarying", "gradient"])
def test_display_color_of_a_mesh_without_a_material_is_its_colour(tmp_path, interpolation):
    """USD meshes without a material (quick DCC and procedural exports) show primvars:displayColor; kirikomi read
    them as light grey, so dark red hair got a near-white band that hardly showed. The displayColor's mean over
    the surface is the mesh's colour now; one that varies is said (a gradient previews flat). A mesh with a
    material keeps the material's colour."""
    import warnings

    from pxr import Gf, Sdf, UsdGeom, UsdShade

    from kirikomi_assets.band_color import hair_color

    path = tmp_path / "coloured.usda"
    Usd.Stage.Open(str(FIXTURES / "demo_small.usda")).Export(str(path))
    stage = Usd.Stage.Open(str(path))
    red = np.array([0.6, 0.05, 0.05])
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh) or prim.GetName() not in ("Hair", "Head"):
            continue
        if prim.GetName() == "Hair":
            UsdShade.MaterialBindingAPI(prim).UnbindAllBindings()
        mesh = UsdGeom.Mesh(prim)
        kind = "vertex" if interpolation == "gradient" else interpolation
        count = {"constant": 1, "vertex": len(mesh.GetPointsAttr().Get()),
                 "uniform": len(mesh.GetFaceVertexCountsAttr().Get()),
                 "faceVarying": len(mesh.GetFaceVertexIndicesAttr().Get())}[kind]
        values = np.tile(red, (count, 1))
        if interpolation == "gradient":
            values[::2] *= 0.5
        primvar = UsdGeom.PrimvarsAPI(prim).CreatePrimvar("displayColor", Sdf.ValueTypeNames.Color3fArray, kind)
        primvar.Set([Gf.Vec3f(*map(float, v)) for v in values])
    stage.Save()
    with warnings.catch_warnings(record=True):
        character, setup, _ = load_setup(path, None)
    hair, head = character.part("Hair"), character.part("Head")
    seen = np.asarray(character.materials[hair.material].base_color)
    if interpolation == "gradient":
        assert np.all((seen > 0.5 * red - 1e-6) & (seen < red)), seen
    else:
        assert np.allclose(seen, red, atol=1e-6), seen
    assert character.material_name(hair) == "displayColor"
    assert np.allclose(hair_color(character, setup.hair)[0], seen, atol=1e-3)
    assert character.material_name(head) != "displayColor", "a bound material wins over displayColor"
    if interpolation == "constant":  # faces of the hair that a material subset does not bind show it too
        hair_prim = stage.GetPrimAtPath("/Character/Hair")
        UsdShade.MaterialBindingAPI.Apply(hair_prim)
        tips = UsdGeom.Subset.CreateGeomSubset(UsdGeom.Imageable(hair_prim), "Tips", UsdGeom.Tokens.face,
                                               list(range(10)), UsdShade.Tokens.materialBind)
        material = UsdShade.Material.Define(stage, "/Character/Materials/TipsMat")
        UsdShade.MaterialBindingAPI.Apply(tips.GetPrim()).Bind(material)
        stage.Save()
        with warnings.catch_warnings(record=True):
            character = load_setup(path, None)[0]
        rest = next(p for p in character.parts if p.name == "Hair")
        assert np.allclose(character.materials[rest.material].base_color, red, atol=1e-6)
    said = [w for w in character.warnings if "displayColor" in w]
    if interpolation == "gradient":
        assert len(said) == 1 and "1 mesh without a material shows a primvars:displayColor that varies" in said[0] \
            and "/Character/Hair sRGB " in said[0], said
    else:
        assert said == [], said


def test_a_layer_usd_cannot_write_is_one_oserror_naming_the_output(tmp_path):
    """A full disk made USD raise its whole C++ diagnostic dump, and a batch unit's message ran to thousands of
    characters (a farm trial's). A failed write is an OSError naming the output with USD's first message."""
    from pxr import Sdf

    from kirikomi_assets.io.usd import export_layer

    (tmp_path / "a_file").write_text("")
    with pytest.raises(OSError) as caught:
        export_layer(Sdf.Layer.CreateAnonymous(".usdc"), tmp_path / "a_file" / "x.usdc", tmp_path / "geometry.usdc")
    assert caught.value.filename == str(tmp_path / "geometry.usdc")
    assert caught.value.strerror.startswith("USD could not write it (Could not create directory")
    assert "Error in" not in caught.value.strerror and len(caught.value.strerror) < 500


MISSING_REFERENCE_USDA = '''#usda 1.0
(
    defaultPrim = "Character"
)
def Xform "Character" (
    prepend references = @./missing_hair.usda@
)
{
}
'''

UNAPPLIED_BINDING_USDA = '''#usda 1.0
def Xform "Character"
{
    def Mesh "Hair"
    {
        int[] faceVertexCounts = [3]
        int[] faceVertexIndices = [0, 1, 2]
        point3f[] points = [(0, 0, 0), (1, 0, 0), (0, 1, 0)]
        rel material:binding = </Nowhere>
    }
}
'''


def test_usd_s_own_warnings_are_kirikomi_s_not_raw_lines_on_stderr(tmp_path, capfd):
    """USD printed its warnings in its C++ format on stderr ('Warning: in _ReportErrors at line 3326 of stage.cpp
    -- ...'), beside kirikomi's error saying the same thing, or with no file named. They are an error naming the
    file (a reference that cannot be found) or one warning naming it (a binding without its applied API)."""
    from pxr import Tf

    from kirikomi_assets.errors import InputError, KirikomiWarning
    from kirikomi_assets.io.usd import read_usd

    if not hasattr(Tf, "DiagnosticTrap"):
        pytest.skip("this usd-core has no Tf.DiagnosticTrap: USD prints its warnings itself")
    missing = tmp_path / "missing_ref.usda"
    missing.write_text(MISSING_REFERENCE_USDA)
    with pytest.raises(InputError, match=r"missing_ref\.usda: the stage does not compose: Could not open asset "):
        read_usd(missing)
    bound = tmp_path / "bound.usda"
    bound.write_text(UNAPPLIED_BINDING_USDA)
    character = read_usd(bound)
    assert any(w.startswith(f"{bound}: USD says: Found material bindings on prim at path (/Character/Hair) but "
                            "MaterialBindingAPI is not applied") for w in character.warnings), character.warnings
    assert "Warning: in" not in capfd.readouterr().err
    from kirikomi_assets.pipeline import load_character

    with pytest.warns(KirikomiWarning, match="USD says: Found material bindings"):
        load_character(bound)
