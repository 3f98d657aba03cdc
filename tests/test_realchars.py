"""Issue 10: the failure classes real characters show, each reproduced by a generated fixture in
``fixtures/variants/`` and measured on the geometry or on the pixels with the default pipeline."""

from __future__ import annotations

import copy
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kirikomi_assets.fit import detect_and_fit
from kirikomi_assets.highlight import HighlightParams
from kirikomi_assets.io import load
from kirikomi_assets.masks import MaskOptions
from kirikomi_assets.pipeline import FitOptions, build_setup
from kirikomi_assets.render.camera import named_camera
from kirikomi_assets.render.renderer import RenderOptions, render_view
from kirikomi_assets.render.scene import RenderScene

from .conftest import FIXTURES, shared_asset

VARIANTS = FIXTURES / "variants"
SMALL_MASKS = MaskOptions(size=128)


@pytest.fixture(scope="module")
def reference():
    return detect_and_fit(load(FIXTURES / "demo_small.glb"))


def lateral_ratio(character, fit) -> float:
    """Sphere radius over the half-width (along G) of the hair within one radius of the centre's height."""
    hair = np.concatenate([character.part(h).used_vertices for h in fit.hair_parts])
    s = fit.sphere
    near = hair[np.abs((hair - s.center) @ fit.frame.up) <= s.radius]
    return s.radius / (0.5 * np.ptp(near @ fit.frame.side))


def render(character, setup, view, size=128, keep=True):
    setup = copy.copy(setup)
    cam = named_camera(view, setup.frame, setup.sphere)
    return render_view(RenderScene(character, setup), setup, cam, RenderOptions(width=size, height=size),
                       keep_buffers=keep)


def band_parts(character, result) -> dict[str, int]:
    """Band pixels (more than a tenth of the opacity) per visible part."""
    px = result.buffers.get("pixels")
    band = result.highlight.reshape(-1) > 0.1 * 0.8
    names = [p.name for p in character.parts if len(p.faces)]
    on = px["part"][band[px["index"]]]
    return {names[k]: int((on == k).sum()) for k in np.unique(on)}


# -- class 1: headwear inside the head -------------------------------------------------------------------
@pytest.mark.parametrize("name, hat", [("hat_parts_named_head.glb", {"Head_Crown", "HeadBrim", "Head_Band"}),
                                       ("hat_material_subsets.usda", {"Head_HatFelt", "Head_HatRibbon"})])
def test_a_hat_inside_the_head_is_left_out_of_the_fit_and_reported(reference, name, hat):
    c = load(VARIANTS / name)
    fit = detect_and_fit(c)
    assert set(fit.head_parts) & hat == set() and len(fit.head_parts) == 1
    assert {o["part"] for o in fit.occluders} == hat
    roles = {x.part: (x.role, x.taken) for x in fit.candidates}
    assert all(roles[h] == ("headwear", False) for h in hat)
    # the sphere is the hatless demo's and in proportion with the hair (the hat made it 1.66x the hair)
    assert np.allclose(fit.sphere.center, reference.sphere.center, atol=1e-3)
    assert fit.sphere.radius == pytest.approx(reference.sphere.radius, rel=0.01)
    assert 0.85 < lateral_ratio(c, fit) < 1.2


def test_the_hat_check_needs_the_hat_to_lie_over_the_hair(reference):
    """The demo's own head, face and body are never headwear: nothing is left out."""
    fit = detect_and_fit(load(FIXTURES / "demo_small.glb"))
    assert fit.occluders == [] and fit.head_parts == ["Head"]


# -- class 2: eyebrows called hair ------------------------------------------------------------------------
def test_eyebrows_and_lashes_in_hair_materials_are_not_hair_by_their_geometry():
    c = load(VARIANTS / "eyebrows_named_hair.glb")
    fit = detect_and_fit(c)
    assert fit.hair_parts == ["Hair"]
    why = {x.part: x for x in fit.candidates}
    for brow in ("Object_7", "Object_8"):  # material Hair_02: the name says hair
        assert not why[brow].taken and "eyebrows or lashes" in why[brow].reason
    # the lashes merged into the hair mesh are split off and listed with their reason
    assert "Hair_not_hair" in why and "split off" in why["Hair_not_hair"].reason
    assert len(c.part("Hair_not_hair").faces) == 2 * 72  # two lashes
    assert "without 144 triangles" in why["Hair"].reason


def test_eyebrows_get_no_band_in_face_down_views_and_would_with_names_alone():
    c = load(VARIANTS / "eyebrows_named_hair.glb")
    _, setup = build_setup(c, HighlightParams(), mask_options=SMALL_MASKS)
    on = band_parts(c, render(c, setup, "face_down"))
    assert on.get("Hair", 0) > 100
    assert on.get("Object_7", 0) == on.get("Object_8", 0) == on.get("Hair_not_hair", 0) == 0
    # the measurement can fail: the same file with the names' choice puts the band on the brows
    c2 = load(VARIANTS / "eyebrows_named_hair.glb")
    _, named = build_setup(c2, HighlightParams(), FitOptions(hair=("Hair", "Object_7", "Object_8")), SMALL_MASKS)
    on = band_parts(c2, render(c2, named, "face_down"))
    assert on.get("Object_7", 0) + on.get("Object_8", 0) > 5


# -- class 3: a forelock inside the face mesh, in another colour --------------------------------------------
FACE_TRIANGLES, HAIR_TRIANGLES, FORELOCK_TRIANGLES = 598, 3118, 280


def test_a_forelock_inside_the_face_mesh_joins_the_hair():
    c = load(VARIANTS / "forelock_in_face.glb")
    fit = detect_and_fit(c)
    assert fit.hair_parts == ["Face_hair"] and fit.head_parts == ["Face"]
    hair = c.part("Face_hair")
    ids = set(hair.triangle_ids().tolist())
    forelock = set(range(FACE_TRIANGLES + HAIR_TRIANGLES, FACE_TRIANGLES + HAIR_TRIANGLES + FORELOCK_TRIANGLES))
    assert forelock <= ids and not ids & set(range(FACE_TRIANGLES)), "the strand joins, the skin stays out"
    assert len(hair.faces) == HAIR_TRIANGLES + FORELOCK_TRIANGLES
    assert "grow from the scalp" in next(x.reason for x in fit.candidates if x.part == "Face_hair")


def test_the_forelock_carries_the_band_from_the_front():
    c = load(VARIANTS / "forelock_in_face.glb")
    _, setup = build_setup(c, HighlightParams(), mask_options=SMALL_MASKS)
    r = render(c, setup, "front", size=160)
    px = r.buffers.get("pixels")
    band = r.highlight.reshape(-1)[px["index"]] > 0.08
    names = [p.name for p in c.parts if len(p.faces)]
    k = names.index("Face_hair")
    local = px["face"] - np.flatnonzero(r.buffers.scene.face_part == k)[0]
    on_hair = (px["part"] == k) & band
    source = c.part("Face_hair").triangle_ids()[local[on_hair]]
    assert (source >= FACE_TRIANGLES + HAIR_TRIANGLES).sum() > 10, "band pixels on the forelock"


def test_godette_white_forelock_joins_the_hair():
    c = load(shared_asset("godette_lowpoly.vrm"))
    fit = detect_and_fit(c)
    assert set(fit.hair_parts) == {"Face_hair", "Body_0_hair"}
    reason = next(x.reason for x in fit.candidates if x.part == "Body_0_hair")
    assert "plus 10 triangles of 1 strand of mesh 'Body_0'" in reason
    assert fit.occluders == []


# -- class 5: the band hidden under headwear ----------------------------------------------------------------
@pytest.mark.parametrize("name, occluder", [("cap_over_hair.glb", "Cap"), ("hat_parts_named_head.glb", "Head_Band")])
def test_a_hidden_band_is_reported_and_auto_place_puts_it_on_visible_hair(name, occluder):
    c = load(VARIANTS / name)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit, setup = build_setup(c, HighlightParams(), mask_options=SMALL_MASKS)
    placement = fit.placement
    assert placement["hidden"] and not placement["applied"] and placement["shown_pixels"] == 0
    assert placement["hidden_by"][0]["part"] == occluder and placement["hidden_by"][0]["kind"] == "occluder"
    assert any("--auto-place" in str(w.message) and occluder in str(w.message) for w in caught)
    front = render(c, setup, "front")
    assert int((front.highlight > 0.4).sum()) == 0
    c2 = load(VARIANTS / name)
    fit2, placed = build_setup(c2, HighlightParams(), FitOptions(auto_place=True), SMALL_MASKS)
    p = fit2.placement["proposal"]
    assert fit2.placement["applied"]
    assert (placed.params.offset, placed.params.upper_limit, placed.params.lower_limit) == (
        p["offset"], p["upper_limit"], p["lower_limit"])
    on = band_parts(c2, render(c2, placed, "front"))
    assert on.get("Hair", 0) > 60 and sum(v for k, v in on.items() if k != "Hair") == 0


def test_a_band_off_the_hair_is_named_so_and_moved_onto_it():
    """Short hair that leaves the crown bare: the band's place at the default offset is the skin, not an
    occluder; the proposal moves it down onto the hair."""
    from kirikomi_assets.demo import DemoOptions, generate_demo

    c = generate_demo(DemoOptions(seed=1, faces=4000))
    hair = c.part("Hair")
    hair.faces = hair.faces[(hair.vertices[hair.faces][:, :, 1] < 1.555).all(axis=1)]  # no hair above 1.555 m
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit, _ = build_setup(c, HighlightParams(), mask_options=SMALL_MASKS)
    placement = fit.placement
    assert placement["hidden"] and placement["hidden_by"][0] == {"part": "Head", "kind": "off the hair",
                                                                  "share": placement["hidden_by"][0]["share"]}
    assert placement["proposal"]["offset"] < HighlightParams().offset
    assert placement["proposal"]["shown_pixels"] >= 0.9 * placement["best_pixels"]


def test_a_front_view_that_shows_no_hair_is_warned_about():
    """No offset puts the band on visible hair from the front (a shield over the whole head, or a head frame
    turned so that the front view sees the body): band_placement said so in summary.json only, and the run
    went on silently with a band no front view shows."""
    from kirikomi_assets.character import MeshPart
    from kirikomi_assets.demo import DemoOptions, generate_demo

    c = generate_demo(DemoOptions(faces=4000))
    lo, hi = c.part("Hair").used_vertices.min(axis=0), c.part("Hair").used_vertices.max(axis=0)
    x0, y0, x1, y1, z = lo[0] - 0.05, lo[1] - 0.05, hi[0] + 0.05, hi[1] + 0.05, hi[2] + 0.05
    shield = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]])
    c.parts.append(MeshPart("Shield", "/Shield", shield, np.array([[0, 1, 2], [0, 2, 3]]), material=0))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit, _ = build_setup(c, HighlightParams(), mask_options=SMALL_MASKS)
    assert fit.placement["best_pixels"] == 0 and not fit.placement["hidden"]
    assert any("'Shield' covers the hair where a band goes; if that is the design, no band shows"
               in str(w.message) for w in caught), [str(w.message) for w in caught]


def test_no_band_is_proposed_below_the_heads_equator():
    """A helmet over the upper head leaves only locks hanging by the chin: the proposal put the band there
    (offset -0.65, a trial's), which no artist would call a kirikomi. Offsets below the sphere's equator
    (A.N < 0) are not tried: nothing is proposed, and the warning names what covers the band's place."""
    from kirikomi_assets.character import MeshPart
    from kirikomi_assets.demo import DemoOptions, generate_demo

    c = generate_demo(DemoOptions(faces=4000))
    plain, _ = build_setup(generate_demo(DemoOptions(faces=4000)), HighlightParams(), mask_options=SMALL_MASKS)
    lo, hi = c.part("Hair").used_vertices.min(axis=0), c.part("Hair").used_vertices.max(axis=0)
    centre = plain.sphere.center
    x0, x1, y0, y1, z = lo[0] - 0.05, hi[0] + 0.05, centre[1] - 0.02, hi[1] + 0.05, hi[2] + 0.05
    visor = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]])
    c.parts.append(MeshPart("Visor", "/Visor", visor, np.array([[0, 1, 2], [0, 2, 3]]), material=0))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit, _ = build_setup(c, HighlightParams(), mask_options=SMALL_MASKS)
    placement = fit.placement
    assert placement["proposal"] is None and placement["best_pixels"] == 0, placement
    assert placement["message"].startswith("no offset on the upper half of the head shows the band"), placement
    assert "'Visor' (occluder" in placement["message"]
    assert any("'Visor' covers the hair where a band goes" in str(w.message) for w in caught)
    # an offset set by hand below the equator, on the hanging locks, is the artist's: it shows, and is kept
    fit, _ = build_setup(c, HighlightParams(offset=-0.575, lower_limit=-0.9, upper_limit=-0.3),
                         mask_options=SMALL_MASKS)
    assert fit.placement["shown_pixels"] > 0 and not fit.placement["hidden"], fit.placement
    assert fit.placement["message"].startswith("the band shows on visible hair"), fit.placement["message"]


def test_a_visible_band_is_left_where_it_is():
    c = load(FIXTURES / "demo_small.glb")
    fit, setup = build_setup(c, HighlightParams(), FitOptions(auto_place=True), SMALL_MASKS)
    assert not fit.placement["hidden"] and not fit.placement["applied"]
    assert fit.placement["visible_fraction"] > 0.9 and setup.params.offset == HighlightParams().offset


# -- class 6: the USD geometry of a glTF source carries its textures ---------------------------------------
def _previews_differ(a_dir, b_dir, views):
    from PIL import Image

    out = []
    for v in views:
        a = np.asarray(Image.open(a_dir / "previews" / f"{v}.png"), dtype=np.int16)
        b = np.asarray(Image.open(b_dir / "previews" / f"{v}.png"), dtype=np.int16)
        out.append((float(np.abs(a - b).mean()), float((np.abs(a - b).max(axis=-1) > 8).mean())))
    return out


def test_usd_geometry_of_a_gltf_source_is_textured_and_previews_like_the_asset(tmp_path):
    from pxr import Sdf, Usd, UsdShade

    from kirikomi_assets.pipeline import ProcessOptions, ViewSpec, load_setup, process, render_views
    from kirikomi_assets.usd_schema import validate_stage

    views = ("front", "side", "back")
    options = ProcessOptions(views=ViewSpec(names=views), render=RenderOptions(width=96, height=96),
                             mask=SMALL_MASKS)
    summary = process(VARIANTS / "textured_hair.glb", tmp_path / "o", options)
    assert summary["files"]["textures"] == ["textures/Hair.png"]
    stage = Usd.Stage.Open(str(tmp_path / "o" / "geometry.usdc"))
    surface = UsdShade.Shader(stage.GetPrimAtPath("/Character/Materials/Hair/PreviewSurface"))
    (source,) = surface.GetInput("diffuseColor").GetConnectedSources()[0]
    texture = UsdShade.Shader(source.source.GetPrim())
    assert texture.GetIdAttr().Get() == "UsdUVTexture"
    assert texture.GetInput("file").Get().resolvedPath.endswith("textures/Hair.png")
    (reader,) = texture.GetInput("st").GetConnectedSources()[0]
    reader = UsdShade.Shader(reader.source.GetPrim())
    assert reader.GetIdAttr().Get() == "UsdPrimvarReader_float2"
    (varname,) = reader.GetInput("varname").GetConnectedSources()[0]
    assert varname.source.GetInput("frame:stPrimvarName").Get() == "st"
    assert stage.GetPrimAtPath("/Character/Hair").GetAttribute("primvars:st").GetTypeName() == \
        Sdf.ValueTypeNames.TexCoord2fArray
    assert validate_stage(tmp_path / "o" / "kirikomi.usda") == []
    # the layer previews like the asset (the untextured layer did not: 26-47/255 mean difference)
    c, setup, _ = load_setup(tmp_path / "o" / "kirikomi.usda", None)
    results = render_views(c, setup, [named_camera(v, setup.frame, setup.sphere) for v in views],
                           RenderOptions(width=96, height=96))
    from kirikomi_assets.pipeline import write_previews

    write_previews(results, tmp_path / "layer")
    for mean, off in _previews_differ(tmp_path / "o", tmp_path / "layer", views):
        assert mean < 1.0 and off < 0.01, (mean, off)


def test_godette_layer_previews_like_the_asset(tmp_path):
    from kirikomi_assets.pipeline import ProcessOptions, ViewSpec, load_setup, process, render_views, write_previews

    views = ("front", "back")
    process(shared_asset("godette_lowpoly.vrm"), tmp_path / "o",
            ProcessOptions(views=ViewSpec(names=views), render=RenderOptions(width=96, height=96), mask=SMALL_MASKS))
    c, setup, _ = load_setup(tmp_path / "o" / "kirikomi.usda", None)
    write_previews(render_views(c, setup, [named_camera(v, setup.frame, setup.sphere) for v in views],
                                RenderOptions(width=96, height=96)), tmp_path / "layer")
    for mean, off in _previews_differ(tmp_path / "o", tmp_path / "layer", views):
        assert mean < 4.0 and off < 0.15, (mean, off)


# -- the CLI: exit codes, the warning, --auto-place stored as ordinary parameters -----------------------------
def test_cli_fit_and_process_report_a_hidden_band_and_auto_place_stores_the_proposal(tmp_path, capsys):
    import json

    from pxr import Usd

    from kirikomi_assets.cli import main

    cap = str(VARIANTS / "cap_over_hair.glb")
    assert main(["fit", cap, "--json"]) == 0
    placement = json.loads(capsys.readouterr().out)["placement"]
    assert placement["hidden"] and not placement["applied"] and placement["hidden_by"][0]["part"] == "Cap"
    assert main(["fit", cap]) == 0
    out = capsys.readouterr().out
    assert "over the hair: Cap" in out and "band:   the band at offset 0.45" in out
    args = ["process", cap, "--views", "front", "--size", "64", "--mask-size", "128", "-q"]
    assert main([*args, "-o", str(tmp_path / "plain")]) == 0
    assert "--auto-place applies them" in capsys.readouterr().err
    assert main([*args, "-o", str(tmp_path / "placed"), "--auto-place"]) == 0
    summary = json.loads((tmp_path / "placed" / "summary.json").read_text())
    proposal = summary["placement"]["proposal"]
    assert summary["placement"]["applied"] and summary["parameters"]["offset"] == proposal["offset"]
    stage = Usd.Stage.Open(str(tmp_path / "placed" / "kirikomi.usda"))
    prim = stage.GetDefaultPrim()
    for name in ("offset", "upper_limit", "lower_limit"):
        assert prim.GetAttribute(f"kirikomi:{name}").Get() == pytest.approx(proposal[name])
    assert summary["occluders"][0]["part"] == "Cap"
    # bad input still exits 2 with --auto-place, and writes nothing
    assert main(["process", str(FIXTURES / "bad" / "not_a_model.glb"), "-o", str(tmp_path / "bad"),
                 "--auto-place", "-q"]) == 2
    assert not (tmp_path / "bad").exists()


# -- invariants -------------------------------------------------------------------------------------------
@settings(max_examples=20, deadline=None, derandomize=True)
@given(pieces=st.lists(st.integers(1, 12), min_size=1, max_size=6), seed=st.integers(0, 2**16))
def test_face_components_finds_each_disjoint_piece_whatever_the_order(pieces, seed):
    from kirikomi_assets.fit import face_components

    rng = np.random.default_rng(seed)
    faces, truth, base = [], [], 0
    for k, n in enumerate(pieces):  # a strip of n triangles sharing edges, vertices base..base+n+1
        strip = np.stack([np.arange(n), np.arange(n) + 1, np.arange(n) + 2], axis=1) + base
        faces.append(strip)
        truth += [k] * n
        base += n + 2
    faces, truth = np.concatenate(faces), np.array(truth)
    order = rng.permutation(len(faces))
    relabel = rng.permutation(base)  # vertex numbering says nothing
    labels = face_components(relabel[faces[order]], base)
    assert labels.max() + 1 == len(pieces)
    for k in range(len(pieces)):
        assert len(np.unique(labels[truth[order] == k])) == 1


@settings(max_examples=3, deadline=None, derandomize=True)
@given(angles=st.lists(st.floats(-3.1, 3.1), min_size=3, max_size=3), scale=st.floats(0.01, 100.0),
       shift=st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3))
def test_geometric_checks_move_with_the_character(angles, scale, shift):
    """Headwear and eyebrows are found the same way however the character is placed, turned and sized."""
    a, b, g = angles
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    rz = np.array([[np.cos(g), -np.sin(g), 0], [np.sin(g), np.cos(g), 0], [0, 0, 1]])
    m = rz @ ry @ rx
    for name in ("hat_parts_named_head.glb", "eyebrows_named_hair.glb"):
        ref_c = load(VARIANTS / name)
        ref = detect_and_fit(ref_c)
        c = load(VARIANTS / name)
        for part in c.parts:
            part.vertices = scale * part.vertices @ m.T + shift
            part.normals = None
        hint = c.head_hint
        hint.up, hint.forward = m @ hint.up, m @ hint.forward
        if hint.joint_position is not None:
            hint.joint_position = scale * m @ hint.joint_position + shift
        c.world_up = m @ c.world_up
        fit = detect_and_fit(c)
        assert fit.hair_parts == ref.hair_parts and fit.head_parts == ref.head_parts
        assert [o["part"] for o in fit.occluders] == [o["part"] for o in ref.occluders]
        assert np.allclose(fit.sphere.center, scale * m @ ref.sphere.center + shift, atol=1e-6 * scale + 1e-6)
        assert fit.sphere.radius == pytest.approx(scale * ref.sphere.radius, rel=1e-6)


# -- glTF out: the split and moved triangles are written back validly -----------------------------------------
from .test_gltf import gltf_validator  # noqa: E402,F401  (the Khronos validator fixture)


@pytest.mark.parametrize("name", ["eyebrows_named_hair.glb", "forelock_in_face.glb", "textured_hair.glb",
                                  "hat_parts_named_head.glb"])
def test_gltf_outputs_of_the_real_character_cases_pass_the_khronos_validator(tmp_path, gltf_validator, name):  # noqa: F811
    from kirikomi_assets.pipeline import ProcessOptions, ViewSpec, process

    summary = process(VARIANTS / name, tmp_path / "o", ProcessOptions(
        render=RenderOptions(width=48, height=48), views=ViewSpec(names=("front",)), mask=SMALL_MASKS,
        fit=FitOptions(auto_place=True)))
    before, after = gltf_validator(VARIANTS / name, tmp_path / "o" / summary["files"]["gltf"])
    assert after["errors"] == 0, after["error_messages"]
    assert set(after["warning_codes"]) <= set(before["warning_codes"])


@pytest.mark.parametrize("name", ["eyebrows_named_hair.glb", "forelock_in_face.glb", "hat_parts_named_head.glb"])
def test_the_fit_explains_itself_once_after_refitting(name):
    """Where geometry changes the hair and the sphere is grown again, ``how`` says it once, brackets matched
    (it said "grown to head + scalp hair (115 hair vertices; grown to head + scalp hair (126 ...")."""
    fit = detect_and_fit(load(VARIANTS / name))
    assert fit.method.count("grown to head + scalp hair") <= 1, fit.method
    assert fit.method.count("(") == fit.method.count(")"), fit.method


def test_godette_fit_explains_itself_once():
    fit = detect_and_fit(load(shared_asset("godette_lowpoly.vrm")))
    assert fit.method.count("grown to head + scalp hair") == 1, fit.method
    assert fit.method.count("(") == fit.method.count(")"), fit.method
