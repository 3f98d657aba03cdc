"""Generators of the small test fixtures committed in ``fixtures/``.

Run ``python -m kirikomi_assets.fixtures fixtures`` to regenerate them; the output is deterministic,
and a test checks that the committed files match what this module writes.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from .demo import DemoOptions, generate_demo
from .files import write_bytes_atomic, write_text_atomic
from .io.gltf import write_glb
from .io.usd import write_usd_geometry

SMALL = DemoOptions(seed=1, faces=4000)


def collapsed_uv_character():
    """The small demo whose hair UVs all sit at one point (flat-colour exports do this)."""
    character = generate_demo(SMALL)
    hair = character.part("Hair")
    hair.uvs = np.full_like(hair.uvs, 0.5)
    return character


def write_fixtures(out: str | Path) -> list[Path]:
    out = Path(out)
    written = [write_glb(generate_demo(SMALL), out / "demo_small.glb"),
               write_usd_geometry(generate_demo(SMALL), out / "demo_small.usda"),
               write_glb(collapsed_uv_character(), out / "demo_collapsed_uv.glb")]
    written.append(write_text_atomic(out / "bad" / "not_a_model.glb", "this is a text file renamed to .glb\n"))
    good = (out / "demo_small.glb").read_bytes()
    written.append(write_bytes_atomic(out / "bad" / "truncated.glb", good[:200]))
    written.append(write_text_atomic(out / "params" / "good.json", json.dumps(
        {"width": 0.25, "h": 0.4, "color": "#cfe0ff", "opacity": 0.9, "width_mode": "mirrored"}, indent=2) + "\n"))
    written.append(write_text_atomic(out / "params" / "bad_width.json", json.dumps({"width": -0.1}) + "\n"))
    written.append(write_text_atomic(out / "params" / "bad_limits.json",
                                     json.dumps({"upper_limit": 0.1, "lower_limit": 0.5}) + "\n"))
    return written


# ---------------------------------------------------------------------------------------------------
# hard variants of the small demo (issue: real characters)
# ---------------------------------------------------------------------------------------------------
def _translation(x, y, z) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


def _rotation_x(degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    m = np.eye(4)
    m[1:3, 1:3] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    return m


def _rotation_y(degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    m = np.eye(4)
    m[0, 0], m[0, 2], m[2, 0], m[2, 2] = np.cos(a), np.sin(a), -np.sin(a), np.cos(a)
    return m


def skinned_demo(hair_name: str = "Hair", merge_hair_into_face: bool = False, facing_minus_z: bool = False,
                 hair_joints: tuple[str, str] = ("HairFront", "HairBack")):
    """The small demo with a skeleton: Hips > Neck > Head (at the skull base) > HairFront, HairBack.

    Hair vertices follow the hair joints (front or back by position), the head and face follow Head, the
    body follows Hips. ``merge_hair_into_face`` puts head and hair in one mesh ``Face`` with one
    material ``Face`` (known only by skin weights); ``facing_minus_z`` turns everything 180 degrees
    about +Y (VRM 0.x faces -Z).
    """
    from .character import Joint, MeshPart
    from .demo import HEAD_CENTER

    c = generate_demo(SMALL)
    head_joint = HEAD_CENTER + np.array([0.0, -0.09, -0.01])
    spec = [("Hips", -1, (0.0, 1.0, 0.0)), ("Neck", 0, (0.0, 1.36, -0.01)), ("Head", 1, tuple(head_joint)),
            (hair_joints[0], 2, tuple(HEAD_CENTER + [0, 0.05, 0.06])),
            (hair_joints[1], 2, tuple(HEAD_CENTER + [0, 0.0, -0.08]))]
    c.joints = [Joint(name=n, parent=p, rest=_translation(*pos), posed=_translation(*pos)) for n, p, pos in spec]
    for part in c.parts:
        n = len(part.vertices)
        if part.name == "Hair":
            joint = np.where(part.vertices[:, 2] > 0.02, 3, 4)
        elif part.name in ("Head", "Face"):
            joint = np.full(n, 2)
        else:
            joint = np.where(part.vertices[:, 1] > 1.34, 1, 0)
        part.skin_joints = np.stack([joint, np.zeros(n, np.int64)], axis=1)
        part.skin_weights = np.stack([np.ones(n), np.zeros(n)], axis=1)
    hair = c.part("Hair")
    hair.name = hair_name
    if hair_name != "Hair":  # nothing in the names says hair: only the rig can
        c.materials[hair.material].name = "Material_2"
    if merge_hair_into_face:
        head = c.part("Head")
        offset = len(head.vertices)
        merged = MeshPart(
            name="Face", path="/Character/Face", material=0,
            vertices=np.concatenate([head.vertices, hair.vertices]),
            faces=np.concatenate([head.faces, hair.faces + offset]),
            uvs=np.concatenate([np.zeros((offset, 2)), hair.uvs]),
            skin_joints=np.concatenate([head.skin_joints, hair.skin_joints]),
            skin_weights=np.concatenate([head.skin_weights, hair.skin_weights]))
        c.part("Face").name = "Eyes"
        c.parts = [merged] + [p for p in c.parts if p.name not in ("Head", hair_name)]
        c.materials[0].name = "Face"
    if facing_minus_z:
        turn = _rotation_y(180.0)
        for part in c.parts:
            part.vertices = part.vertices @ turn[:3, :3].T
        for j in c.joints:
            j.rest = turn @ j.rest
            j.posed = j.rest.copy()
    return c


def _y_up_stage(frames: int | None = None):
    """An in-memory Y-up stage in metres; with ``frames``, time codes 0..frames at 24 per second."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    if frames is not None:
        stage.SetStartTimeCode(0)
        stage.SetEndTimeCode(frames)
        stage.SetTimeCodesPerSecond(24)
    return stage


def write_variants(out: str | Path) -> list[Path]:
    """The hard variants as files, each breaking one assumption a naive loader would make."""
    from .io.usd import write_usd_geometry

    out = Path(out)
    written = []
    # a skinned mesh whose node transform glTF says to ignore
    written.append(write_glb(skinned_demo(), out / "skinned_ignored_transform.glb",
                             mesh_node_matrix=_translation(5.0, 0.0, 0.0) @ np.diag([3.0, 3.0, 3.0, 1.0])))
    # an FBX2glTF-style hierarchy: geometry in a Z-up frame at 1/100 scale under a x100, -90 deg X root
    written.append(write_glb(generate_demo(SMALL), out / "fbx_x100.glb",
                             root_matrix=_rotation_x(-90.0) @ np.diag([100.0, 100.0, 100.0, 1.0])))
    # hair inside the face material, known only by skin weights to hair joints
    written.append(write_glb(skinned_demo(merge_hair_into_face=True), out / "hair_in_face.glb"))
    # an eyebrow whose material is named like hair, and a hat
    c = generate_demo(SMALL)
    from .character import Material, MeshPart
    from .demo import HEAD_CENTER

    hair = c.part("Hair")
    c.materials += [Material("Hair_Brows", (0.1, 0.1, 0.2)), Material("HatFelt", (0.8, 0.7, 0.2))]
    brow = MeshPart("Eyebrow_hair", "/Character/Eyebrow_hair", hair.vertices * 0.98 + HEAD_CENTER * 0.02,
                    hair.faces[:40], material=len(c.materials) - 2)
    hat = MeshPart("HairHat", "/Character/HairHat", hair.vertices * 1.02 - HEAD_CENTER * 0.02 + [0, 0.01, 0],
                   hair.faces[:400], material=len(c.materials) - 1)
    c.parts += [brow, hat]
    written.append(write_glb(c, out / "eyebrow_and_hat.glb"))
    # VRM 0.x (faces -Z, humanoid bone list, spring-bone group named Hair) with an unhelpfully named hair mesh
    vrm0 = skinned_demo(hair_name="Mesh_2", facing_minus_z=True, hair_joints=("J_Sec_Front", "J_Sec_Back"))
    written.append(write_glb(vrm0, out / "vrm0.vrm", extensions={"VRM": {
        "specVersion": "0.0",
        "humanoid": {"humanBones": [{"bone": "hips", "node": "joint:Hips"}, {"bone": "neck", "node": "joint:Neck"},
                                    {"bone": "head", "node": "joint:Head"}]},
        "secondaryAnimation": {"boneGroups": [{"comment": "Hair", "bones": ["joint:J_Sec_Front",
                                                                             "joint:J_Sec_Back"]}]},
    }}))
    # VRM 1.0 (faces +Z, humanBones.head.node, VRMC_springBone)
    vrm1 = skinned_demo(hair_name="Mesh_2", hair_joints=("J_Sec_Front", "J_Sec_Back"))
    written.append(write_glb(vrm1, out / "vrm1.vrm", extensions={
        "VRMC_vrm": {"specVersion": "1.0",
                     "meta": {"name": "kirikomi fixture", "licenseUrl": "", "authors": ["kirikomi"]},
                     "humanoid": {"humanBones": {"hips": {"node": "joint:Hips"}, "neck": {"node": "joint:Neck"},
                                                 "head": {"node": "joint:Head"}}}},
        "VRMC_springBone": {"specVersion": "1.0", "springs": [
            {"name": "HairSpring", "joints": [{"node": "joint:J_Sec_Front"}, {"node": "joint:J_Sec_Back"}]}]},
    }))
    # an animated character: the head nods, the hair sways (quaternions x, y, z, w)
    times = np.linspace(0.0, 1.0, 5)
    nod = [[np.sin(a / 2), 0.0, 0.0, np.cos(a / 2)] for a in np.radians([0, 15, 25, 15, 0])]
    sway = [[0.0, 0.0, np.sin(a / 2), np.cos(a / 2)] for a in np.radians([0, 20, -20, 10, 0])]
    written.append(write_glb(skinned_demo(), out / "animated.glb",
                             animation={"times": times, "rotations": {"Head": nod, "HairBack": sway}}))
    # USD: a Z-up subtree under a Y-up stage, and a Z-up stage in centimetres
    written.append(_write_usd_zup_subtree(out / "zup_subtree.usda"))
    cm = generate_demo(SMALL)
    to_zup = _rotation_x(90.0)
    for part in cm.parts:
        part.vertices = 100.0 * part.vertices @ to_zup[:3, :3].T
    cm.world_up = np.array([0.0, 0.0, 1.0])
    cm.meters_per_unit = 0.01
    written.append(write_usd_geometry(cm, out / "zup_centimetres.usda"))
    # a stylized character 23 units tall (nothing may assume metres)
    tall = generate_demo(SMALL)
    for part in tall.parts:
        part.vertices = part.vertices * (23.0 / 1.64)
    written.append(write_glb(tall, out / "tall_23_units.glb"))
    written.append(_write_usd_animated(out / "usd_time_samples.usda"))
    written.append(_write_usd_skinned(out / "usdskel_nod.usda"))
    written.append(_write_usd_skinned(out / "usdskel_hair_in_face.usda", merge_hair_into_face=True))
    written.append(_write_usd_material_subsets(out / "usd_material_subsets.usda"))
    return written


def _write_usd_animated(path: Path) -> Path:
    """The demo under an Xform whose translate and rotateY have time samples (frames 0..24, 24 fps)."""
    from pxr import Sdf, Usd, UsdGeom

    from .files import atomic_path
    from .io.usd import write_usd_geometry

    tmp_geo = path.with_suffix(".geo.tmp.usda")
    write_usd_geometry(generate_demo(SMALL), tmp_geo)
    try:
        with atomic_path(path) as tmp:
            stage = _y_up_stage(frames=24)
            src = Usd.Stage.Open(str(tmp_geo))
            Sdf.CopySpec(src.GetRootLayer(), "/Character", stage.GetRootLayer(), "/Character")
            root = UsdGeom.Xformable(stage.GetPrimAtPath("/Character"))
            stage.SetDefaultPrim(root.GetPrim())
            move, turn = root.AddTranslateOp(), root.AddRotateYOp()
            for frame, x, angle in ((0, 0.0, 0.0), (12, 0.3, 40.0), (24, 0.0, 0.0)):
                move.Set((x, 0.0, 0.0), frame)
                turn.Set(angle, frame)
            stage.GetRootLayer().Export(str(tmp))
    finally:
        tmp_geo.unlink(missing_ok=True)
    return path


def _write_usd_zup_subtree(path: Path) -> Path:
    """A Y-up stage whose character sits in an Xform rotated -90 deg about X with Z-up points."""
    from pxr import Usd, UsdGeom

    from .files import atomic_path
    from .io.usd import write_usd_geometry

    c = generate_demo(SMALL)
    inner = _rotation_x(90.0)  # world (Y-up) -> authored Z-up coordinates
    for part in c.parts:
        part.vertices = part.vertices @ inner[:3, :3].T
    tmp_geo = path.with_suffix(".geo.tmp.usda")
    write_usd_geometry(c, tmp_geo)
    try:
        with atomic_path(path) as tmp:
            stage = _y_up_stage()
            root = UsdGeom.Xform.Define(stage, "/World")
            stage.SetDefaultPrim(root.GetPrim())
            sub = UsdGeom.Xform.Define(stage, "/World/ZupRoot")
            sub.AddRotateXOp().Set(-90.0)
            src = Usd.Stage.Open(str(tmp_geo))
            from pxr import Sdf

            Sdf.CopySpec(src.GetRootLayer(), "/Character", stage.GetRootLayer(), "/World/ZupRoot/Character")
            # material bindings inside the copied subtree point at the old root: re-target them
            for prim in stage.Traverse():
                rel = prim.GetRelationship("material:binding")
                if rel:
                    rel.SetTargets([Sdf.Path(str(t).replace("/Character", "/World/ZupRoot/Character", 1))
                                    for t in rel.GetTargets()])
            stage.GetRootLayer().Export(str(tmp))
    finally:
        tmp_geo.unlink(missing_ok=True)
    return path


def _write_usd_skinned(path: Path, merge_hair_into_face: bool = False) -> Path:
    """The skinned demo as UsdSkel: a SkelRoot, a Skeleton (Hips > Neck > Head > HairFront, HairBack), a
    SkelAnimation nodding the head (time codes 0..24 at 24 fps), meshes bound with joint indices/weights."""
    from pxr import Gf, Sdf, UsdGeom, UsdShade, UsdSkel, Vt

    from .files import atomic_path
    from .naming import prim_name

    c = skinned_demo(merge_hair_into_face=merge_hair_into_face)
    paths, by_index = [], {}
    for k, j in enumerate(c.joints):
        by_index[k] = j.name if j.parent < 0 else f"{by_index[j.parent]}/{j.name}"
        paths.append(by_index[k])
    with atomic_path(path) as tmp:
        stage = _y_up_stage(frames=24)
        root = UsdSkel.Root.Define(stage, "/Character")
        stage.SetDefaultPrim(root.GetPrim())
        skel = UsdSkel.Skeleton.Define(stage, "/Character/Skel")
        skel.CreateJointsAttr(Vt.TokenArray(paths))
        world = [Gf.Matrix4d(*j.rest.T.reshape(-1).tolist()) for j in c.joints]  # row-vector USD matrices
        skel.CreateBindTransformsAttr(Vt.Matrix4dArray(world))
        local = []
        for j in c.joints:
            parent = c.joints[j.parent].rest if j.parent >= 0 else np.eye(4)
            local.append(Gf.Matrix4d(*(np.linalg.inv(parent) @ j.rest).T.reshape(-1).tolist()))
        skel.CreateRestTransformsAttr(Vt.Matrix4dArray(local))
        anim = UsdSkel.Animation.Define(stage, "/Character/Skel/Nod")
        head = paths[2]
        anim.CreateJointsAttr(Vt.TokenArray([head]))
        head_local = np.linalg.inv(c.joints[1].rest) @ c.joints[2].rest
        anim.CreateTranslationsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(*head_local[:3, 3].tolist())]))
        anim.CreateScalesAttr().Set(Vt.Vec3hArray([Gf.Vec3h(1, 1, 1)]))
        rot = anim.CreateRotationsAttr()
        for frame, degrees in ((0, 0.0), (12, 25.0), (24, 0.0)):
            a = np.radians(degrees) / 2
            rot.Set(Vt.QuatfArray([Gf.Quatf(float(np.cos(a)), Gf.Vec3f(float(np.sin(a)), 0, 0))]), frame)
        UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
        for mat in c.materials:
            m = UsdShade.Material.Define(stage, f"/Character/Materials/{prim_name(mat.name)}")
            sh = UsdShade.Shader.Define(stage, m.GetPath().AppendChild("PreviewSurface"))
            sh.CreateIdAttr("UsdPreviewSurface")
            sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*mat.base_color))
            m.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
        for part in c.parts:
            mesh = UsdGeom.Mesh.Define(stage, f"/Character/{prim_name(part.name)}")
            mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(part.vertices.astype(np.float32)))
            mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(part.faces), 3, np.int32)))
            mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(part.faces.reshape(-1).astype(np.int32)))
            mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
            if part.uvs is not None:
                st = np.stack([part.uvs[:, 0], 1 - part.uvs[:, 1]], axis=1).astype(np.float32)
                UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                        UsdGeom.Tokens.vertex).Set(Vt.Vec2fArray.FromNumpy(st))
            binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
            binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
            k = part.skin_joints.shape[1]
            binding.CreateJointIndicesPrimvar(False, k).Set(Vt.IntArray.FromNumpy(
                part.skin_joints.reshape(-1).astype(np.int32)))
            binding.CreateJointWeightsPrimvar(False, k).Set(Vt.FloatArray.FromNumpy(
                part.skin_weights.reshape(-1).astype(np.float32)))
            binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1))
            material = UsdShade.Material(stage.GetPrimAtPath(
                f"/Character/Materials/{prim_name(c.materials[part.material].name)}"))
            UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
        stage.GetRootLayer().Export(str(tmp))
    return path


def _write_usd_material_subsets(path: Path) -> Path:
    """The demo as one USD mesh whose materials are bound per GeomSubset (how DCCs export a multi-material
    mesh): hair is known only by its subset and material."""
    from pxr import Gf, Sdf, UsdGeom, UsdShade, Vt

    from .files import atomic_path
    from .naming import prim_name

    c = generate_demo(SMALL)
    verts, faces, uvs, face_material, offset = [], [], [], [], 0
    for part in c.parts:
        verts.append(part.vertices)
        faces.append(part.faces + offset)
        uvs.append(part.uvs if part.uvs is not None else np.zeros((len(part.vertices), 2)))
        face_material.append(np.full(len(part.faces), part.material))
        offset += len(part.vertices)
    verts, faces, uvs, face_material = map(np.concatenate, (verts, faces, uvs, face_material))
    with atomic_path(path) as tmp:
        stage = _y_up_stage()
        root = UsdGeom.Xform.Define(stage, "/Character")
        stage.SetDefaultPrim(root.GetPrim())
        mesh = UsdGeom.Mesh.Define(stage, "/Character/Body")
        mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(verts.astype(np.float32)))
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, np.int32)))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.reshape(-1).astype(np.int32)))
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        st = np.stack([uvs[:, 0], 1 - uvs[:, 1]], axis=1).astype(np.float32)
        UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                UsdGeom.Tokens.vertex).Set(Vt.Vec2fArray.FromNumpy(st))
        binding = UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim())
        for k, mat in enumerate(c.materials):
            m = UsdShade.Material.Define(stage, f"/Character/Materials/{prim_name(mat.name)}")
            sh = UsdShade.Shader.Define(stage, m.GetPath().AppendChild("PreviewSurface"))
            sh.CreateIdAttr("UsdPreviewSurface")
            sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*mat.base_color))
            m.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
            subset = binding.CreateMaterialBindSubset(prim_name(mat.name),
                                                      Vt.IntArray.FromNumpy(np.flatnonzero(face_material == k)
                                                                            .astype(np.int32)))
            UsdShade.MaterialBindingAPI.Apply(subset.GetPrim()).Bind(m)
        binding.SetMaterialBindSubsetsFamilyType(UsdGeom.Tokens.partition)
        stage.GetRootLayer().Export(str(tmp))
    return path


# ---------------------------------------------------------------------------------------------------
# validation sets: clean/ passes every rule, each file in bad/ breaks exactly one
# ---------------------------------------------------------------------------------------------------
def write_validation_fixtures(out: str | Path) -> list[Path]:
    """Kirikomi layers over one shared geometry: ``clean/`` and ``bad/`` (see tests/validation_baseline.json)."""
    import dataclasses

    from .bake import bake_view
    from .highlight import HighlightParams
    from .io.usd import assign_usd_paths, write_usd_geometry
    from .masks import MaskOptions
    from .pipeline import build_setup
    from .render.camera import named_camera
    from .render.images import linear_to_srgb, write_png
    from .usd_schema import write_parameter_layer

    out = Path(out)
    shared = out / "shared"
    character = generate_demo(SMALL)
    _, setup = build_setup(character, HighlightParams(), mask_options=MaskOptions(size=512))
    assign_usd_paths(character, "/Character")
    for h in setup.hair:
        h.usd_path = character.part(h.part).usd_path
    written = [write_usd_geometry(character, shared / "geometry.usdc")]
    hair = setup.hair[0]
    written.append(write_png(shared / "masks" / "Hair_mask.png", hair.mask))
    cap_black = hair.mask.copy()
    cap_black[:, : cap_black.shape[1] // 2] = 0  # the cap's charts (u < 0.5) may never carry the band
    written.append(write_png(shared / "masks" / "Hair_mask_cap_black.png", cap_black))
    painted = bake_view(character, setup, named_camera("front", setup.frame, setup.sphere), 512,
                        front_facing_only=True)[hair.mask_file]
    rgba8 = np.concatenate([linear_to_srgb(painted[..., :3]), painted[..., 3:]], axis=-1)
    from PIL import Image

    from .files import atomic_path

    with atomic_path(shared / "painted_front.png") as tmp:
        Image.fromarray(np.round(rgba8 * 255).astype(np.uint8), mode="RGBA").save(tmp, format="PNG")
    written.append(shared / "painted_front.png")

    def layer(name: str, mask: str = "Hair_mask.png", baked: str = "", **params) -> Path:
        s = dataclasses.replace(setup, params=dataclasses.replace(setup.params, **params),
                                hair=[dataclasses.replace(hair, mask_file=f"../shared/masks/{mask}",
                                                          baked_file=baked)])
        return write_parameter_layer(out / name, s, geometry=shared / "geometry.usdc", geometry_root="/Character",
                                     layer_root="/Character", up_axis="Y", meters_per_unit=1.0)

    written += [layer("clean/demo.usda"), layer("clean/demo_mirrored.usda", width_mode="mirrored"),
                layer("clean/demo_cut_left.usda", cut_side="left")]
    written += [
        layer("bad/width_zero.usda", width=0.0),  # band-visible-front-back
        layer("bad/side_as_long.usda", width_mode="mirrored", profile_length=1.0),  # side-shorter-than-front
        layer("bad/popping.usda", width_mode="mirrored", profile_length=0.0),  # smooth-across-views
        layer("bad/painted_band.usda", baked="../shared/painted_front.png", effects=("base", "baked")),  # edges
        layer("bad/mask_effect_off.usda", mask="Hair_mask_cap_black.png", effects=("base", "highlight")),
    ]
    # a value out of range, as a hand edit in a DCC would leave it (the library would refuse to write it)
    from pxr import Sdf

    path = layer("bad/opacity_out_of_range.usda")
    stage_layer = Sdf.Layer.FindOrOpen(str(path))
    stage_layer.GetAttributeAtPath("/Character.kirikomi:opacity").default = 1.5
    stage_layer.Save()
    written.append(path)
    return written


if __name__ == "__main__":
    target = Path(sys.argv[1] if len(sys.argv) > 1 else "fixtures")
    for path in write_fixtures(target) + write_variants(target / "variants") + write_validation_fixtures(
            target / "validation"):
        print(path)
