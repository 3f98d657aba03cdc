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
    written += write_real_character_cases(out)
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
# real-character failure classes (issue 10): each file reproduces one class the names alone get wrong
# ---------------------------------------------------------------------------------------------------
def _revolve(profile, cols: int, center=None):
    """A surface of revolution about the head's vertical axis: ``profile`` [(radius, height), ...] top to
    bottom, ``cols`` segments around. Returns vertices (V, 3) and faces (F, 3) (single-sided, any winding)."""
    from .demo import HEAD_CENTER, _drop_degenerate, _grid_faces

    center = HEAD_CENTER if center is None else np.asarray(center)
    lon = np.linspace(0.0, 2.0 * np.pi, cols + 1)
    r = np.array([p[0] for p in profile])[:, None]
    y = np.array([p[1] for p in profile])[:, None] * np.ones_like(lon)
    v = np.stack([center[0] + r * np.sin(lon), y, center[2] + r * np.cos(lon)], axis=-1).reshape(-1, 3)
    return v, _drop_degenerate(v, _grid_faces(len(profile) - 1, cols))


def _hat_pieces() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """A top hat worn low on the demo's head: a crown rising well above the hair, a brim wider than the hair
    at the brow line, a band. Heights are world y in metres (the demo's hair top is at 1.642, its widest
    half-size about 0.11; the default band position A.N = 0.45 sits at about 1.58, under the brim)."""
    crown = _revolve([(0.0, 1.72), (0.085, 1.719), (0.100, 1.71), (0.106, 1.675), (0.112, 1.62), (0.118, 1.55)],
                     48)
    brim = _revolve([(0.117, 1.558), (0.14, 1.556), (0.17, 1.55), (0.178, 1.543)], 48)
    band = _revolve([(0.1215, 1.585), (0.1215, 1.56)], 48)
    return {"Crown": crown, "Brim": brim, "Band": band}


def _merge_parts(parts) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices, faces and per-face part index of several (vertices, faces) pairs in one mesh."""
    verts, faces, which, offset = [], [], [], 0
    for k, (v, f) in enumerate(parts):
        verts.append(v)
        faces.append(f + offset)
        which.append(np.full(len(f), k))
        offset += len(v)
    return np.concatenate(verts), np.concatenate(faces), np.concatenate(which)


def hat_in_head_character():
    """Class 1: the small demo wearing a top hat modelled inside the head, as parts whose names say head
    (``Head_Crown``, ``HeadBrim``, ``Head_Band``) in materials that name nothing."""
    from .character import Material, MeshPart

    c = generate_demo(SMALL)
    pieces = _hat_pieces()
    for name, label in (("Crown", "Head_Crown"), ("Brim", "HeadBrim"), ("Band", "Head_Band")):
        c.materials.append(Material(f"Material_{len(c.materials)}", (0.08, 0.08, 0.09) if name != "Band"
                                    else (0.55, 0.08, 0.10)))
        v, f = pieces[name]
        c.parts.append(MeshPart(label, f"/Character/{label}", v, f, material=len(c.materials) - 1))
    return c


def _write_hat_material_subsets(path: Path) -> Path:
    """Class 1 in USD: the head and its hat as ONE mesh ``Head`` whose materials are GeomSubsets (``Skin``,
    ``HatFelt``, ``HatRibbon``), as DCCs export a multi-material head; face, hair and body stay separate."""
    from pxr import Gf, Sdf, UsdGeom, UsdShade, Vt

    from .files import atomic_path
    from .naming import prim_name

    c = generate_demo(SMALL)
    head = c.part("Head")
    pieces = _hat_pieces()
    verts, faces, which = _merge_parts([(head.vertices, head.faces), pieces["Crown"], pieces["Brim"], pieces["Band"]])
    subset_material = {"Skin": [0], "HatFelt": [1, 2], "HatRibbon": [3]}
    colours = {"Skin": c.materials[head.material].base_color, "HatFelt": (0.08, 0.08, 0.09),
               "HatRibbon": (0.55, 0.08, 0.10)}
    with atomic_path(path) as tmp:
        stage = _y_up_stage()
        root = UsdGeom.Xform.Define(stage, "/Character")
        stage.SetDefaultPrim(root.GetPrim())

        def material(name, colour):
            m = UsdShade.Material.Define(stage, f"/Character/Materials/{prim_name(name)}")
            sh = UsdShade.Shader.Define(stage, m.GetPath().AppendChild("PreviewSurface"))
            sh.CreateIdAttr("UsdPreviewSurface")
            sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*colour))
            m.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
            return m

        def mesh(prim_path, v, f, uvs=None):
            m = UsdGeom.Mesh.Define(stage, prim_path)
            m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(v.astype(np.float32)))
            m.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(f), 3, np.int32)))
            m.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(f.reshape(-1).astype(np.int32)))
            m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
            if uvs is not None:
                st = np.stack([uvs[:, 0], 1 - uvs[:, 1]], axis=1).astype(np.float32)
                UsdGeom.PrimvarsAPI(m).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                     UsdGeom.Tokens.vertex).Set(Vt.Vec2fArray.FromNumpy(st))
            return m

        head_mesh = mesh("/Character/Head", verts, faces)
        binding = UsdShade.MaterialBindingAPI.Apply(head_mesh.GetPrim())
        for name, members in subset_material.items():
            subset = binding.CreateMaterialBindSubset(name, Vt.IntArray.FromNumpy(
                np.flatnonzero(np.isin(which, members)).astype(np.int32)))
            UsdShade.MaterialBindingAPI.Apply(subset.GetPrim()).Bind(material(name, colours[name]))
        binding.SetMaterialBindSubsetsFamilyType(UsdGeom.Tokens.partition)
        for part in c.parts:
            if part.name == "Head":
                continue
            m = mesh(f"/Character/{prim_name(part.name)}", part.vertices, part.faces, part.uvs)
            mat = c.materials[part.material]
            UsdShade.MaterialBindingAPI.Apply(m.GetPrim()).Bind(material(mat.name, mat.base_color))
        stage.GetRootLayer().Export(str(tmp))
    return path


def brow_pieces():
    """Eyebrows and lashes on the demo's face: each a thin arc of a flattened ellipsoid above / on an eye.

    Returns [(name, vertices, faces)] in world space (metres), two brows and two lashes.
    """
    from .demo import HEAD_CENTER, _drop_degenerate, _ellipsoid

    out = []
    for side, label in ((-1, "R"), (1, "L")):
        for kind, dy, dz, radii in (("brow", 0.030, 0.093, (0.020, 0.0045, 0.005)),
                                    ("lash", 0.011, 0.099, (0.018, 0.0025, 0.003))):
            centre = HEAD_CENTER + np.array([0.037 * side, dy, dz])
            v, f = _ellipsoid(centre, np.array(radii), 4, 12)
            f = _drop_degenerate(v, f)
            # bend the arc: the outer end lower, like a drawn brow
            x = (v[:, 0] - centre[0]) / radii[0]
            v[:, 1] -= 0.004 * x**2
            out.append((f"{kind}_{label}", v, f))
    return out


def eyebrows_named_hair_character():
    """Class 2: eyebrows and lashes whose meshes and materials are named like hair (``Hair_01``/``Hair_02``,
    as FBX exports number them): the brows as their own meshes ``Object_7``/``Object_8`` in material
    ``Hair_02``, the lashes merged into the hair mesh itself (material ``Hair_01``)."""
    from .character import Material, MeshPart

    c = generate_demo(SMALL)
    hair = c.part("Hair")
    c.materials[hair.material].name = "Hair_01"
    c.materials.append(Material("Hair_02", (0.05, 0.06, 0.18)))
    pieces = brow_pieces()
    lash_v, lash_f, _ = _merge_parts([(v, f) for n, v, f in pieces if n.startswith("lash")])
    offset = len(hair.vertices)
    hair.vertices = np.concatenate([hair.vertices, lash_v])
    hair.faces = np.concatenate([hair.faces, lash_f + offset])
    hair.uvs = np.concatenate([hair.uvs, np.full((len(lash_v), 2), 0.495)])  # flat colour, in the UV gap
    for k, (_, v, f) in enumerate(p for p in pieces if p[0].startswith("brow")):
        c.parts.append(MeshPart(f"Object_{7 + k}", f"/Character/Object_{7 + k}", v, f, material=len(c.materials) - 1))
    return c


#: the forelock's UV (column 64 of a 128-texel hair texture: between the cap's charts and the clumps')
FORELOCK_UV = (0.5, 0.3)


def forelock_in_face_character():
    """Class 3: head, hair and a light forelock in ONE mesh ``Face`` with one textured material ``Face``.
    The hair is skinned to hair joints (found by skin weights); the forelock follows the head joint and is
    white in the texture where the hair is blue, so neither the weights nor the hair's colour find it."""
    from .character import Material, MeshPart
    from .demo import _clump

    c = skinned_demo(merge_hair_into_face=True)
    face = c.part("Face")
    hair_material = (0.10, 0.16, 0.42)
    head_vertices = int((face.skin_joints[:, 0] == 2).sum())  # the head's vertices come first, on joint Head
    rng = np.random.default_rng(7)
    v, f, uv = _clump(rng, 0.0, np.radians(74), np.radians(66), 0.017, 0.0, 14, 10, (*FORELOCK_UV, 0.0, 0.0))
    offset = len(face.vertices)
    n = len(v)
    c.parts[c.parts.index(face)] = MeshPart(
        name="Face", path=face.path, material=face.material,
        vertices=np.concatenate([face.vertices, v]), faces=np.concatenate([face.faces, f + offset]),
        uvs=np.concatenate([np.where(np.arange(offset)[:, None] < head_vertices, 0.002, face.uvs), uv]),
        skin_joints=np.concatenate([face.skin_joints, np.stack([np.full(n, 2), np.zeros(n, np.int64)], 1)]),
        skin_weights=np.concatenate([face.skin_weights, np.stack([np.ones(n), np.zeros(n)], 1)]))
    texture = np.empty((128, 128, 3), np.float32)
    texture[:] = hair_material
    texture[0, 0] = c.materials[0].base_color  # the head's UVs all sit on texel 0: skin
    texture[:, 63:65] = (0.92, 0.92, 0.95)  # the forelock
    c.materials[face.material] = Material("Face", (1.0, 1.0, 1.0), texture)
    return c


def cap_over_hair_character():
    """Class 5: a cap (its own mesh ``Cap``) over the hair down to the brows, with a visor: the default band
    position lies under it, and only the bangs' tips and the side locks below it show hair from the front."""
    from .character import Material, MeshPart
    from .demo import HEAD_CENTER, HEAD_RADII

    c = generate_demo(SMALL)
    lat = np.radians(np.linspace(90, 5, 18))
    lon = np.linspace(0.0, 2 * np.pi, 49)
    # the cap's lower edge: mid-forehead in front (latitude 20), lower at the back (latitude -5)
    front = 0.5 * (1 + np.cos(lon))
    edge = np.radians(-5.0) * (1 - front) + np.radians(20.0) * front
    t = (np.radians(90) - lat)[:, None] / np.radians(85)
    la = np.radians(90) - t * (np.radians(90) - edge[None, :])
    d = np.stack([np.cos(la) * np.sin(lon), np.sin(la) * np.ones_like(lon), np.cos(la) * np.cos(lon)], axis=-1)
    from .demo import _grid_faces

    v = (d * HEAD_RADII * 1.25 + HEAD_CENTER).reshape(-1, 3)
    f = _grid_faces(len(lat) - 1, len(lon) - 1)
    visor = _revolve([(0.11, 1.566), (0.18, 1.556)], 24)
    keep = (visor[0][:, 2] - HEAD_CENTER[2]) > 0.03  # the front third of the ring
    vv, vf = visor[0], visor[1][keep[visor[1]].all(axis=1)]
    c.materials.append(Material("Cap", (0.85, 0.85, 0.80)))
    verts, faces, _ = _merge_parts([(v, f), (vv, vf)])
    c.parts.append(MeshPart("Cap", "/Character/Cap", verts, faces, material=len(c.materials) - 1))
    return c


#: class 4's hair texture: the cap's charts (u < 0.5) brown, the clumps' (u >= 0.5) a darker brown (sRGB)
TEXTURED_HAIR_SRGB = ((97, 63, 39), (60, 38, 24))


def textured_hair_character():
    """Classes 4 and 6: the small demo whose hair colour is a base colour texture (brown; the clumps a darker
    brown than the cap, with darker strand lines) over a white base colour factor."""
    from .character import Material
    from .render.images import srgb_to_linear

    c = generate_demo(SMALL)
    hair = c.part("Hair")
    texture = np.empty((64, 64, 3), np.float32)
    cap, clumps = (srgb_to_linear(np.array(rgb) / 255.0) for rgb in TEXTURED_HAIR_SRGB)
    texture[:, :32], texture[:, 32:] = cap, clumps
    texture[::8] *= 0.8  # strand lines: a texture, not a flat colour
    c.materials[hair.material] = Material("Hair", (1.0, 1.0, 1.0), texture)
    return c


def write_glb_with_textures(character, path: Path) -> Path:
    """:func:`write_glb`, then every material's base colour texture embedded as a PNG and referenced by
    ``baseColorTexture`` (texCoord 0): the generic writer carries colours only."""
    import io

    import pygltflib
    from PIL import Image

    from .files import atomic_path
    from .render.images import linear_to_srgb

    write_glb(character, path)
    doc = pygltflib.GLTF2().load_binary(str(path))
    blob = bytearray(doc.binary_blob())
    doc.samplers = [pygltflib.Sampler(magFilter=9728, minFilter=9728, wrapS=10497, wrapT=10497)]
    for k, material in enumerate(character.materials):
        if material.texture is None:
            continue
        png = io.BytesIO()
        rgb8 = np.round(linear_to_srgb(material.texture) * 255).astype(np.uint8)
        Image.fromarray(rgb8, mode="RGB").save(png, format="PNG", optimize=True)
        while len(blob) % 4:
            blob.append(0)
        doc.bufferViews.append(pygltflib.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(png.getvalue())))
        blob.extend(png.getvalue())
        doc.images.append(pygltflib.Image(bufferView=len(doc.bufferViews) - 1, mimeType="image/png"))
        doc.textures.append(pygltflib.Texture(source=len(doc.images) - 1, sampler=0))
        doc.materials[k].pbrMetallicRoughness.baseColorTexture = pygltflib.TextureInfo(index=len(doc.textures) - 1)
    doc.buffers[0].byteLength = len(blob)
    doc.set_binary_blob(bytes(blob))
    with atomic_path(path) as tmp:
        doc.save_binary(str(tmp))
    return path


def write_real_character_cases(out: str | Path) -> list[Path]:
    """The failure classes of issue 10 as files (``fixtures/variants/``)."""
    out = Path(out)
    return [
        write_glb(hat_in_head_character(), out / "hat_parts_named_head.glb"),
        _write_hat_material_subsets(out / "hat_material_subsets.usda"),
        write_glb(eyebrows_named_hair_character(), out / "eyebrows_named_hair.glb"),
        write_glb_with_textures(forelock_in_face_character(), out / "forelock_in_face.glb"),
        write_glb_with_textures(textured_hair_character(), out / "textured_hair.glb"),
        write_glb(cap_over_hair_character(), out / "cap_over_hair.glb"),
    ]


# ---------------------------------------------------------------------------------------------------
# validation sets: clean/ passes every rule, each file in bad/ breaks exactly one
# ---------------------------------------------------------------------------------------------------
def _painted_rings(character, setup, target, size: int, rings) -> np.ndarray:
    """A band painted into the hair texture by hand, as an artist would: the texels whose surface point's direction
    ``d`` from the sphere's centre lies in one of ``rings`` ``(normal n (3,), f, half_width, keep(d) -> bool)``, i.e.
    ``|n.d - f| < half_width`` where ``keep`` holds (world-space directions). It does not move with the camera.
    Returns RGBA (size, size, 4) float32 linear, straight alpha, the setup's colour and opacity, edges smoothed
    over one texel and dilated across seams like a bake."""
    from .bake import dilate_into_empty, texel_surface

    part = character.part(target.part)
    surf = texel_surface(part.rest, part.faces, target.uvs, size)
    d = surf.points - setup.sphere.center
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    alpha = np.zeros(len(d))
    texel = 2.0 / size * 4  # about one texel of A.N on the demo's hair layout
    for normal, f, half, keep in rings:
        x = np.abs(d @ np.asarray(normal, dtype=np.float64) - f)
        alpha = np.maximum(alpha, np.clip((half - x) / texel + 0.5, 0, 1) * keep(d))
    rgba = np.zeros((size * size, 4), np.float32)
    rgba[surf.texels, :3] = setup.params.color
    rgba[surf.texels, 3] = alpha * setup.params.opacity
    covered = np.zeros(size * size, dtype=bool)
    covered[surf.texels] = True
    return dilate_into_empty(rgba.reshape(size, size, 4), covered.reshape(size, size), 4)


def _validation_character():
    """The small demo with eyebrows in a material named like hair (``Object_7``/``Object_8``, material
    ``Hair_02``, own UVs): names would call them hair; the validator must not."""
    from .character import Material, MeshPart

    c = generate_demo(SMALL)
    c.materials.append(Material("Hair_02", (0.05, 0.06, 0.18)))
    for k, (_, v, f) in enumerate(p for p in brow_pieces() if p[0].startswith("brow")):
        # the ellipsoid's own (longitude, latitude) grid (5 x 13 vertices), one half of the texture per brow
        row, col = np.divmod(np.arange(len(v)), 13)
        uv = np.stack([0.5 * k + 0.02 + 0.46 * col / 12, 0.1 + 0.8 * row / 4], axis=1)
        c.parts.append(MeshPart(f"Object_{7 + k}", f"/Character/Object_{7 + k}", v, f, uvs=uv,
                                material=len(c.materials) - 1))
    return c


def write_validation_fixtures(out: str | Path) -> list[Path]:
    """Kirikomi layers over shared geometry: ``clean/`` and ``bad/`` (see tests/validation_baseline.json)."""
    import dataclasses

    from .bake import bake_view, write_rgba_png
    from .band_color import hair_color
    from .highlight import HighlightParams
    from .io.usd import assign_usd_paths, write_usd_geometry
    from .masks import MaskOptions
    from .pipeline import FitOptions, build_setup
    from .render.camera import named_camera
    from .render.images import linear_to_srgb, write_png
    from .setup import Sphere
    from .usd_schema import write_parameter_layer

    out = Path(out)
    shared = out / "shared"
    character = _validation_character()
    masks = MaskOptions(size=512)
    _, setup = build_setup(character, HighlightParams(), mask_options=masks)
    _, with_brows = build_setup(_validation_character(), HighlightParams(),
                                FitOptions(hair=("Hair", "Object_7", "Object_8")), masks)
    assign_usd_paths(character, "/Character")
    for h in setup.hair + with_brows.hair:
        h.usd_path = character.part(h.part).usd_path
    written = [write_usd_geometry(character, shared / "geometry.usdc")]
    hat = hat_in_head_character()
    assign_usd_paths(hat, "/Character")
    written.append(write_usd_geometry(hat, shared / "geometry_hat.usdc"))
    hair = setup.hair[0]
    # the masks and painted textures lie beside the layers that name them (kirikomi reads a layer's images
    # only from its own folder), the geometry they compose in shared/
    folders = (out / "clean", out / "bad")
    brow_mask = with_brows.hair[1]
    cap_black = hair.mask.copy()
    cap_black[:, : cap_black.shape[1] // 2] = 0  # the cap's charts (u < 0.5) may never carry the band
    for folder in folders:
        written.append(write_png(folder / "masks" / "Hair_mask.png", hair.mask))
        written.append(write_png(folder / "masks" / "Hair_02_mask.png", brow_mask.mask))
        written.append(write_png(folder / "masks" / "Hair_mask_cap_black.png", cap_black))
    painted = bake_view(character, setup, named_camera("front", setup.frame, setup.sphere), 512,
                        front_facing_only=True)[hair.mask_file]
    rgba8 = np.concatenate([linear_to_srgb(painted[..., :3]), painted[..., 3:]], axis=-1)
    from PIL import Image

    from .files import atomic_path

    with atomic_path(out / "bad" / "painted_front.png") as tmp:
        Image.fromarray(np.round(rgba8 * 255).astype(np.uint8), mode="RGBA").save(tmp, format="PNG")
    written.append(out / "bad" / "painted_front.png")
    # bands painted by hand that do not move with the camera, drawn as smooth curves (only the rule aimed at
    # fails): one high on the crown, outside the limits at every pitch; one whose front half is tilted up
    # towards the face (its plane rises forward more steeply than the 30-degree views look down), so its arc
    # does not flip between face up and face down. Both keep to the front and the back (|G.d| small), so the side
    # view shows a short band as the thesis asks.
    A, B, G = setup.frame.up, setup.frame.forward, setup.frame.side
    tilt = np.radians(45.0)
    tilted = np.cos(tilt) * A - np.sin(tilt) * B
    rings = {
        "painted_high.png": [(A, 0.8, 0.07, lambda d: np.abs(d @ G) < 0.3)],
        "painted_tilted.png": [(tilted, 0.45 * np.cos(tilt) - np.sin(tilt) * 0.85, 0.05,
                                lambda d: (d @ B > 0.35) & (np.abs(d @ G) < 0.45)),
                               (A, 0.3, 0.07, lambda d: (d @ B < -0.35) & (np.abs(d @ G) < 0.45))],
    }
    for name, spec in rings.items():
        written.append(write_rgba_png(out / "bad" / name, _painted_rings(character, setup, hair, 512, spec)))

    def layer(name: str, mask: str = "Hair_mask.png", baked: str = "", geometry: str = "geometry.usdc",
              targets=None, sphere=None, **params) -> Path:
        hair_targets = [dataclasses.replace(h, mask_file=f"masks/{Path(h.mask_file).name}")
                        for h in targets] if targets else [dataclasses.replace(
                            hair, mask_file=f"masks/{mask}", baked_file=baked)]
        s = dataclasses.replace(setup, params=dataclasses.replace(setup.params, **params), hair=hair_targets,
                                sphere=sphere or setup.sphere)
        return write_parameter_layer(out / name, s, geometry=shared / geometry, geometry_root="/Character",
                                     layer_root="/Character", up_axis="Y", meters_per_unit=1.0)

    written += [layer("clean/demo.usda"), layer("clean/demo_mirrored.usda", width_mode="mirrored"),
                layer("clean/demo_cut_left.usda", cut_side="left")]
    # far wider than the hair, as a hat in the fit made it (1.66x), centred lower so the band still lands on the
    # hair from the front and the back: only setup-sane can see what is wrong
    big = Sphere(center=setup.sphere.center - 0.25 * setup.sphere.radius * setup.frame.up,
                 radius=1.5 * setup.sphere.radius)
    written += [
        layer("bad/width_zero.usda", width=0.0),  # band-visible-front-back: no extent
        layer("bad/band_under_hat.usda", geometry="geometry_hat.usdc"),  # band-visible-front-back: an occluder
        layer("bad/side_as_long.usda", width_mode="mirrored", profile_length=1.0),  # side-shorter-than-front
        layer("bad/popping.usda", width_mode="mirrored", profile_length=0.0),  # smooth-across-views
        layer("bad/painted_band.usda", baked="painted_front.png", effects=("base", "baked")),  # edges
        layer("bad/painted_high.usda", baked="painted_high.png", effects=("base", "baked")),  # limits
        layer("bad/painted_tilted.usda", baked="painted_tilted.png", effects=("base", "baked")),  # arcs
        layer("bad/mask_effect_off.usda", mask="Hair_mask_cap_black.png", effects=("base", "highlight")),
        layer("bad/band_on_eyebrows.usda", targets=with_brows.hair),  # band-on-hair-and-mask, by geometry
        layer("bad/sphere_too_large.usda", sphere=big),  # setup-sane: far wider than the hair
        # band-contrast: the band in the hair's own colour (near-white hair's automatic band is as close)
        layer("bad/band_like_hair.usda", color=tuple(float(c) for c in hair_color(character, setup.hair)[0])),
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
