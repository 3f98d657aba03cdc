"""Real-character conventions on generated hard variants (fixtures/variants) and on the shared assets."""

from __future__ import annotations

import json

import numpy as np
import pytest

from kirikomi_assets.errors import DetectionError, KirikomiWarning
from kirikomi_assets.fit import detect_and_fit
from kirikomi_assets.io import load
from kirikomi_assets.naming import is_head_joint_name
from kirikomi_assets.pipeline import ProcessOptions, ViewSpec, load_setup, process, render_setup
from kirikomi_assets.render.camera import named_camera
from kirikomi_assets.render.renderer import RenderOptions, render_view
from kirikomi_assets.render.scene import RenderScene

from .conftest import FIXTURES, shared_asset

VARIANTS = FIXTURES / "variants"


@pytest.fixture(scope="module")
def reference():
    return detect_and_fit(load(FIXTURES / "demo_small.glb"))


@pytest.mark.parametrize("name", ["skinned_ignored_transform.glb", "fbx_x100.glb", "zup_subtree.usda",
                                  "eyebrow_and_hat.glb", "vrm1.vrm", "hair_in_face.glb", "animated.glb"])
def test_variants_fit_the_same_sphere_in_world_space(reference, name):
    fit = detect_and_fit(load(VARIANTS / name))
    assert np.allclose(fit.sphere.center, reference.sphere.center, atol=2e-4), fit.method
    assert fit.sphere.radius == pytest.approx(reference.sphere.radius, rel=2e-3)
    assert fit.frame.forward == pytest.approx([0, 0, 1])


def test_vrm0_faces_minus_z_and_its_sphere_turns_with_it(reference):
    c = load(VARIANTS / "vrm0.vrm")
    assert c.format == "vrm0" and c.head_hint.joint_reason.startswith("VRM 0.x humanoid")
    fit = detect_and_fit(c)
    assert fit.frame.forward == pytest.approx([0, 0, -1])
    turned = reference.sphere.center * [-1, 1, -1]
    assert np.allclose(fit.sphere.center, turned, atol=2e-4)


def test_vrm_hair_is_found_by_spring_bones_when_nothing_is_named_hair():
    for name, group in (("vrm0.vrm", "'Hair'"), ("vrm1.vrm", "'HairSpring'")):
        fit = detect_and_fit(load(VARIANTS / name))
        assert fit.hair_parts == ["Mesh_2"]
        reason = next(c.reason for c in fit.candidates if c.part == "Mesh_2")
        assert f"spring-bone group {group}" in reason


def test_centimetre_z_up_stage_reports_the_sphere_in_its_own_units(reference):
    c = load(VARIANTS / "zup_centimetres.usda")
    assert c.meters_per_unit == pytest.approx(0.01) and c.world_up == pytest.approx([0, 0, 1])
    fit = detect_and_fit(c)
    assert fit.frame.up == pytest.approx([0, 0, 1]) and fit.frame.forward == pytest.approx([0, -1, 0])
    x, y, z = reference.sphere.center
    assert np.allclose(fit.sphere.center, [100 * x, -100 * z, 100 * y], atol=0.02)
    assert fit.sphere.radius == pytest.approx(100 * reference.sphere.radius, rel=2e-3)


def test_eyebrows_and_hats_named_like_hair_are_not_hair():
    fit = detect_and_fit(load(VARIANTS / "eyebrow_and_hat.glb"))
    assert fit.hair_parts == ["Hair"]
    reasons = {c.part: c.reason for c in fit.candidates}
    assert "not hair" in reasons["Eyebrow_hair"] and "not hair" in reasons["HairHat"]


def test_hair_inside_the_face_material_is_split_out_by_skin_weights():
    c = load(VARIANTS / "hair_in_face.glb")
    fit = detect_and_fit(c)
    assert fit.hair_parts == ["Face_hair"] and fit.head_parts == ["Face"]
    hair = c.part("Face_hair")
    face = c.part("Face")
    assert len(hair.faces) == 3118 and len(face.faces) == 598  # the demo hair and head meshes, merged
    assert c.materials[hair.material].name == c.materials[face.material].name == "Face"


@pytest.mark.parametrize("name", ["Head", "J_Bip_C_Head", "mixamorig:Head", "head_Armature", "Bip01 Head"])
def test_head_joint_names(name):
    assert is_head_joint_name(name)


@pytest.mark.parametrize("name", ["HeadTop_End", "Head_end", "HairHead", "forehead", "Headphones"])
def test_not_head_joint_names(name):
    assert not is_head_joint_name(name)


def test_animated_character_sphere_and_frame_follow_the_head(tmp_path):
    rest_c, rest_setup, _ = load_setup(VARIANTS / "animated.glb", None)
    c, setup, _ = load_setup(VARIANTS / "animated.glb", None, time=0.5)
    assert np.allclose(setup.sphere.center, rest_setup.sphere.center), "the stored setup is the rest pose"
    posed = render_setup(c, setup)
    nod = np.radians(25)
    assert posed.frame.up == pytest.approx([0, np.cos(nod), np.sin(nod)], abs=1e-6)
    assert not np.allclose(posed.sphere.center, setup.sphere.center)
    # the head joint stays put; the sphere turns about it
    joint = c.head_hint.joint_position
    assert np.linalg.norm(posed.sphere.center - joint) == pytest.approx(np.linalg.norm(setup.sphere.center - joint))
    # the hair moved under the sphere, and the band still lands on hair, from a head-relative view
    hair_rest, hair_posed = rest_c.part("Hair").vertices, c.part("Hair").vertices
    assert np.abs(hair_posed - hair_rest).max() > 0.01
    cam = named_camera("front", posed.frame, posed.sphere)
    r = render_view(RenderScene(c, posed), posed, cam, RenderOptions(width=96, height=96))
    assert (r.highlight > 0.5).sum() > 20
    summary = process(VARIANTS / "animated.glb", tmp_path / "o",
                      ProcessOptions(time=0.5, views=ViewSpec(names=("front",))))
    assert summary["time_s"] == 0.5 and "sphere_at_time" in summary


def test_time_on_a_static_asset_is_refused():
    with pytest.raises(Exception, match="no animations"):
        load(FIXTURES / "demo_small.glb", time=0.5)


# -- shared real assets ----------------------------------------------------------------------------------
def test_godette_hair_found_inside_shared_meshes_and_band_on_hair(tmp_path):
    path = shared_asset("godette_lowpoly.vrm")
    c = load(path)
    assert c.format == "vrm0" and c.head_hint.joint_name == "head_Armature"
    fit = detect_and_fit(c)
    assert set(fit.hair_parts) == {"Face_hair", "Body_0_hair"}
    assert fit.frame.forward == pytest.approx([0, 0, -1])
    # the sphere sits above the head joint (skull base) and inside the hair's bounds
    joint = c.head_hint.joint_position
    assert fit.sphere.center[1] > joint[1]
    hair_pts = np.concatenate([c.part(h).used_vertices for h in fit.hair_parts])
    assert np.all(fit.sphere.center > hair_pts.min(axis=0)) and np.all(fit.sphere.center < hair_pts.max(axis=0))
    summary = process(path, tmp_path / "o", ProcessOptions(render=RenderOptions(width=160, height=160),
                                                           views=ViewSpec(names=("front", "side", "diagonal",
                                                                                 "back"))))
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["format"] == "vrm0"
    assert len(summary["hair"]) == 2


def test_godette_with_one_hair_part_named_or_as_converted_geometry_keeps_the_sphere_on_her_head(tmp_path):
    """A face mesh without the back of the head, whose vertical axis only the chin's underside reaches: naming one
    of her two hair parts (--hair Face_hair), or her converted geometry.usdc (no joints), put the sphere on her
    chest (centre 0.8, below the head joint) when the axis's top was taken for the crown."""
    path = shared_asset("godette_lowpoly.vrm")
    auto = detect_and_fit(load(path))
    c = load(path)
    joint = c.head_hint.joint_position
    one = detect_and_fit(c, hair=["Face_hair"])
    assert one.hair_parts == ["Face_hair"]
    assert one.sphere.center[1] > joint[1] and np.linalg.norm(one.sphere.center - auto.sphere.center) < \
        0.5 * auto.sphere.radius
    process(path, tmp_path / "o", ProcessOptions(render=RenderOptions(width=32, height=32),
                                                 views=ViewSpec(names=("front",))))
    converted = detect_and_fit(load(tmp_path / "o" / "geometry.usdc"))
    assert converted.sphere.center[1] > joint[1]
    assert np.linalg.norm(converted.sphere.center - auto.sphere.center) < 0.5 * auto.sphere.radius


def test_cesium_man_without_hair_exits_2(tmp_path):
    from kirikomi_assets.cli import main

    path = shared_asset("cesiumman.usdz")
    with pytest.raises(DetectionError):
        detect_and_fit(load(path))
    assert main(["process", str(path), "-o", str(tmp_path / "o"), "-q"]) == 2
    assert not (tmp_path / "o").exists()


def test_a_character_23_units_tall_gets_the_same_picture(reference, tmp_path):
    fit = detect_and_fit(load(VARIANTS / "tall_23_units.glb"))
    k = 23.0 / 1.64
    assert np.allclose(fit.sphere.center, k * reference.sphere.center, atol=3e-3)
    assert fit.sphere.radius == pytest.approx(k * reference.sphere.radius, rel=2e-3)
    a = process(FIXTURES / "demo_small.glb", tmp_path / "a", ProcessOptions(
        render=RenderOptions(width=96, height=96), views=ViewSpec(names=("front", "side"))))
    with pytest.warns(KirikomiWarning, match=r"radius of 1\.58 m .* looks 10x too large"):  # a head 3 m across
        b = process(VARIANTS / "tall_23_units.glb", tmp_path / "b", ProcessOptions(
            render=RenderOptions(width=96, height=96), views=ViewSpec(names=("front", "side"))))
    from PIL import Image

    for rel_a, rel_b in zip(a["files"]["previews"], b["files"]["previews"], strict=True):
        ia = np.asarray(Image.open(tmp_path / "a" / rel_a), dtype=np.int16)
        ib = np.asarray(Image.open(tmp_path / "b" / rel_b), dtype=np.int16)
        assert np.mean(np.abs(ia - ib).max(axis=-1) > 8) < 0.01


def test_usd_time_samples_move_the_sphere_with_the_head():
    c, setup, _ = load_setup(VARIANTS / "usd_time_samples.usda", None, time=0.5)  # frame 12 at 24 fps
    posed = render_setup(c, setup)
    angle = np.radians(40)
    rot = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
    expected = rot @ setup.sphere.center + [0.3, 0, 0]
    assert np.allclose(posed.sphere.center, expected, atol=1e-5)
    assert posed.frame.forward == pytest.approx(rot @ setup.frame.forward, abs=1e-6)


def test_glb_and_usda_masks_land_on_the_same_texels(tmp_path):
    """glTF v runs down, USD st v runs up: a painted mask must block the same hair in both."""
    from PIL import Image

    from kirikomi_assets.masks import MaskOptions

    painted = np.full((64, 64, 3), 255, np.uint8)
    painted[:32] = 0  # the top half of the texture (v < 0.5 in image convention) never gets the band
    Image.fromarray(painted).save(tmp_path / "paint.png")
    bands = []
    for name in ("demo_small.glb", "demo_small.usda"):
        c, setup, _ = load_setup(FIXTURES / name, None, {"color": [0, 1, 0], "opacity": 1.0},
                                 mask_options=MaskOptions(size=256, artist_mask=str(tmp_path / "paint.png")))
        cam = named_camera("front", setup.frame, setup.sphere)
        r = render_view(RenderScene(c, setup), setup, cam, RenderOptions(width=96, height=96, band_edge="hard"))
        bands.append(r.highlight > 0.5)
    assert bands[0].sum() > 20
    assert np.mean(bands[0] != bands[1]) < 0.002


def test_a_shared_vertex_buffer_does_not_inflate_the_fit(reference):
    c = load(FIXTURES / "demo_small.glb")
    head = c.part("Head")
    far = np.array([[50.0, 50.0, 50.0], [-50.0, -50.0, 60.0]])
    head.vertices = np.concatenate([head.vertices, far])  # in the buffer, used by no triangle
    fit = detect_and_fit(c)
    assert np.allclose(fit.sphere.center, reference.sphere.center) and fit.dropped_vertices == 0


@pytest.mark.parametrize("name", ["Wolf3D_Hair", "Hair_Mesh", "hair_mat", "HairBack", "Kami_Front"])
def test_avatar_platform_and_exporter_hair_names(name):
    from kirikomi_assets.naming import HAIR_WORDS, name_words

    assert set(name_words(name)) & HAIR_WORDS


def test_usdskel_character_rest_pose_hair_split_and_head_motion(reference):
    c = load(VARIANTS / "usdskel_hair_in_face.usda")
    assert c.head_hint.joint_reason == "UsdSkel joint 'Head'"
    fit = detect_and_fit(c)
    assert fit.hair_parts == ["Face_hair"]
    assert "skinned to hair joints" in next(x.reason for x in fit.candidates if x.part == "Face_hair")
    assert np.allclose(fit.sphere.center, reference.sphere.center, atol=2e-4)
    c, setup, _ = load_setup(VARIANTS / "usdskel_nod.usda", None, time=0.5)  # frame 12: the nod's peak
    posed = render_setup(c, setup)
    nod = np.radians(25)
    assert posed.frame.up == pytest.approx([0, np.cos(nod), np.sin(nod)], abs=1e-5)
    hair_rest, hair_now = c.part("Hair").rest, c.part("Hair").vertices
    assert np.abs(hair_now - hair_rest).max() > 0.01, "skinned by the skeleton at that time"


def test_usdz_textures_and_skeleton_are_read():
    c = load(shared_asset("cesiumman.usdz"))
    tex = c.materials[c.parts[0].material].texture
    assert tex is not None and tex.ndim == 3 and tex.shape[2] == 3 and 0 <= tex.min() and tex.max() <= 1
    assert len(c.joints) == 19 and c.parts[0].skin_joints is not None
    walking = load(shared_asset("cesiumman.usdz"), time=0.5)
    assert np.abs(walking.parts[0].vertices - c.parts[0].vertices).max() > 0.05


def test_usd_material_subsets_become_parts_and_the_layer_targets_the_subset(tmp_path, reference):
    from pxr import Usd

    from kirikomi_assets.usd_schema import HAIR_API, validate_stage

    c = load(VARIANTS / "usd_material_subsets.usda")
    assert {p.name for p in c.parts} == {"Body_Skin", "Body_Eyes", "Body_Hair", "Body_Clothes"}
    fit = detect_and_fit(c, head="Body_Skin")
    assert fit.hair_parts == ["Body_Hair"]
    assert np.allclose(fit.sphere.center, reference.sphere.center, atol=2e-4)
    process(VARIANTS / "usd_material_subsets.usda", tmp_path / "o",
            ProcessOptions(views=ViewSpec(names=("front",)), render=RenderOptions(width=64, height=64)))
    stage = Usd.Stage.Open(str(tmp_path / "o" / "kirikomi.usda"))
    hair = stage.GetDefaultPrim().GetRelationship("kirikomi:hair").GetTargets()
    assert [str(t) for t in hair] == ["/Character/Body/Hair"] and stage.GetPrimAtPath(hair[0]).HasAPI(HAIR_API)
    assert validate_stage(tmp_path / "o" / "kirikomi.usda") == []


def test_split_hair_parts_can_be_named_with_hair_override():
    """inspect shows 'Face_hair'; --hair Face_hair must find it (the split runs first)."""
    fit = detect_and_fit(load(VARIANTS / "hair_in_face.glb"), hair=["Face_hair"])
    assert fit.hair_parts == ["Face_hair"]
