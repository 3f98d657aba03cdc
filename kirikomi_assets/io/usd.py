"""USD (.usd, .usda, .usdc, .usdz) reader and geometry writer.

Reading composes the stage, walks every ``UsdGeom.Mesh`` that is not hidden, applies its full
local-to-world transform at the default time, fan-triangulates polygons, reads ``primvars:st`` (any
interpolation; face-varying UVs unweld the vertices) and converts ``st`` (v up) to image UVs
(v down). ``upAxis`` and ``metersPerUnit`` come from the stage.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from ..character import Character, HeadHint, Material, MeshPart
from ..errors import InputError
from ..files import atomic_path
from ..naming import is_head_joint_name, prim_name


def _pxr():
    from pxr import Sdf, Usd, UsdGeom, UsdShade

    return Sdf, Usd, UsdGeom, UsdShade


def _triangulate(counts: np.ndarray, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fan-triangulate polygons.

    Args:
        counts: faceVertexCounts, shape (P,), int.
        indices: faceVertexIndices, shape (sum(counts),), int.
    Returns:
        (triangles of vertex indices, shape (T, 3); triangles of corner indices into ``indices``, (T, 3);
        the polygon each triangle came from, shape (T,)).
    """
    counts = np.asarray(counts, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    valid = counts >= 3
    ntri = np.where(valid, counts - 2, 0)
    face_of_tri = np.repeat(np.arange(len(counts)), ntri)
    k = np.arange(ntri.sum()) - np.repeat(np.cumsum(ntri) - ntri, ntri)
    base = starts[face_of_tri]
    corners = np.stack([base, base + k + 1, base + k + 2], axis=1)
    return np.asarray(indices, dtype=np.int64)[corners], corners, face_of_tri


def _material_color(material) -> tuple[tuple[float, float, float], np.ndarray | None]:
    """(diffuse colour, diffuse texture (H, W, 3) float32 linear or None) of a UsdPreviewSurface material."""
    _, _, _, UsdShade = _pxr()
    shader = material.ComputeSurfaceSource()[0] if material else None
    color, texture = (0.8, 0.8, 0.8), None
    if shader:
        inp = shader.GetInput("diffuseColor")
        if inp:
            value = inp.Get()
            if value is not None:
                color = tuple(float(c) for c in value)
            sources = inp.GetConnectedSources()[0] if inp.HasConnectedSource() else []
            for src in sources:
                tex = UsdShade.Shader(src.source.GetPrim())
                if tex and tex.GetIdAttr().Get() == "UsdUVTexture":
                    texture = _read_texture(tex)
                    color = (1.0, 1.0, 1.0)
                    scale = tex.GetInput("scale")
                    if scale and scale.Get() is not None:
                        color = tuple(float(c) for c in list(scale.Get())[:3])
    return color, texture


def _read_texture(shader) -> np.ndarray | None:
    """The image of a UsdUVTexture (inside a .usdz too, through Ar), linear float32, at most 1024 px."""
    from pxr import Ar

    from ..render.images import decode_texture

    file_input = shader.GetInput("file")
    asset = file_input.Get() if file_input else None
    if asset is None or not asset.resolvedPath:
        return None
    handle = Ar.GetResolver().OpenAsset(Ar.ResolvedPath(asset.resolvedPath))
    data = bytes(handle.GetBuffer()) if handle else b""
    if not data:
        return None
    space = shader.GetInput("sourceColorSpace")
    return decode_texture(data, srgb=not (space and space.Get() == "raw"))


def read_usd(path: str | os.PathLike, time: float | None = None) -> Character:
    """Load a USD file into a :class:`Character` (world space).

    Args:
        time: seconds to evaluate xforms and points at (times the stage's timeCodesPerSecond gives the
            time code); None: the default time, the rest pose (kept in ``rest_vertices`` when a time is
            given). Meshes bound to a UsdSkel skeleton are skinned by it at that time.
    """
    Sdf, Usd, UsdGeom, UsdShade = _pxr()
    path = Path(path)
    try:
        stage = Usd.Stage.Open(str(path), Usd.Stage.LoadAll)
    except Exception as exc:  # pxr raises Tf.ErrorException
        raise InputError(f"{path}: not a readable USD file ({str(exc).strip().splitlines()[-1]})") from exc
    if stage is None:
        raise InputError(f"{path}: not a readable USD file")
    up = UsdGeom.GetStageUpAxis(stage)
    world_up = np.array([0.0, 0.0, 1.0]) if up == UsdGeom.Tokens.z else np.array([0.0, 1.0, 0.0])
    forward = np.array([0.0, -1.0, 0.0]) if up == UsdGeom.Tokens.z else np.array([0.0, 0.0, 1.0])
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    seconds = time
    if time is not None:
        time = float(time) * stage.GetTimeCodesPerSecond()
    cache = UsdGeom.XformCache(Usd.TimeCode.Default())
    posed_cache = UsdGeom.XformCache(Usd.TimeCode(time)) if time is not None else cache
    code = Usd.TimeCode(time) if time is not None else Usd.TimeCode.Default()
    materials: list[Material] = []
    material_index: dict[str, int] = {}
    parts: list[MeshPart] = []
    head_hint = HeadHint(up=world_up.copy(), forward=forward)

    skel = _SkelInfo(stage, code)
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Imageable) and UsdGeom.Imageable(prim).ComputeVisibility() == UsdGeom.Tokens.invisible:
            continue
        if not prim.IsA(UsdGeom.Mesh):
            continue
        mesh = UsdGeom.Mesh(prim)
        points = mesh.GetPointsAttr().Get()
        posed_points = mesh.GetPointsAttr().Get(code) if time is not None else None
        counts = mesh.GetFaceVertexCountsAttr().Get()
        indices = mesh.GetFaceVertexIndicesAttr().Get()
        if points is None or counts is None or indices is None or len(points) == 0:
            continue
        pts = np.asarray(points, dtype=np.float64)
        tris, corners, polygon_of_tri = _triangulate(np.asarray(counts), np.asarray(indices))
        if len(tris) and (tris.max() >= len(pts) or tris.min() < 0):
            raise InputError(f"{path}: mesh {prim.GetPath()} has faceVertexIndices outside its {len(pts)} points")
        if mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded:
            tris = tris[:, ::-1]
            corners = corners[:, ::-1]
        m = np.asarray(cache.GetLocalToWorldTransform(prim), dtype=np.float64)  # row-vector convention
        rest = None
        skinned = skel.skin(prim, points, time is not None)
        if skinned is not None:
            # UsdSkel: points are skinned in skeleton space, then placed by the skeleton's world transform
            pts, rest, skin_joints, skin_weights = skinned
        elif time is not None:
            mp = np.asarray(posed_cache.GetLocalToWorldTransform(prim), dtype=np.float64)
            src = np.asarray(posed_points if posed_points is not None and len(posed_points) == len(pts) else points,
                             dtype=np.float64)
            rest = pts @ m[:3, :3] + m[3, :3]
            pts = src @ mp[:3, :3] + mp[3, :3]
        else:
            pts = pts @ m[:3, :3] + m[3, :3]
        if skinned is None:
            skin_joints = skin_weights = None
        if np.linalg.det(m[:3, :3]) < 0:
            tris = tris[:, ::-1]
            corners = corners[:, ::-1]

        # UV sets: st, and kirikomi:st where we generated one; any face-varying set unwelds the mesh
        uv_sets: dict[str, tuple[np.ndarray, str]] = {}
        for name in ("st", "kirikomi:st"):
            pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar(name)
            if pv and pv.HasValue():
                values = np.asarray(pv.ComputeFlattened(), dtype=np.float64).reshape(-1, 2)
                interp = pv.GetInterpolation()
                if interp == UsdGeom.Tokens.faceVarying and len(values) == len(indices):
                    uv_sets[name] = (values, "corner")
                elif interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(values) == len(points):
                    uv_sets[name] = (values, "vertex")
        vertex_of_new = None
        if any(kind == "corner" for _, kind in uv_sets.values()):
            vertex_of_new = tris.reshape(-1)
            pts = pts[vertex_of_new]
            rest = rest[vertex_of_new] if rest is not None else None
            if skin_joints is not None:
                skin_joints, skin_weights = skin_joints[vertex_of_new], skin_weights[vertex_of_new]
            tris = np.arange(len(pts)).reshape(-1, 3)
        per_vertex: dict[str, np.ndarray] = {}
        for name, (values, kind) in uv_sets.items():
            if kind == "corner":
                v = values[corners.reshape(-1)]
            elif vertex_of_new is not None:
                v = values[vertex_of_new]
            else:
                v = values
            per_vertex[name] = np.stack([v[:, 0], 1.0 - v[:, 1]], axis=1)  # st (v up) -> image (v down)
        uvs = per_vertex.pop("st", None)

        def material_of(bound_prim) -> int:
            mat_prim = UsdShade.MaterialBindingAPI(bound_prim).ComputeBoundMaterial()[0]
            if not mat_prim:
                return -1
            key = str(mat_prim.GetPath())
            if key not in material_index:
                material_index[key] = len(materials)
                color, texture = _material_color(mat_prim)
                materials.append(Material(mat_prim.GetPath().name, color, texture))
            return material_index[key]

        whole = MeshPart(name=prim.GetName(), path=str(prim.GetPath()), vertices=pts, faces=tris, uvs=uvs,
                         material=material_of(prim), usd_path=str(prim.GetPath()), corner_index=corners,
                         corner_count=len(indices), extra_uvs=per_vertex, rest_vertices=rest,
                         skin_joints=skin_joints, skin_weights=skin_weights)
        subsets = UsdShade.MaterialBindingAPI(prim).GetMaterialBindSubsets()
        if not subsets:
            parts.append(whole)
            continue
        # one part per material subset (DCC exports put several materials on one mesh); faces left over stay
        claimed = np.zeros(len(tris), dtype=bool)
        for subset in subsets:
            faces_in = np.asarray(subset.GetIndicesAttr().Get() or [], dtype=np.int64)
            sel = np.isin(polygon_of_tri, faces_in) & ~claimed
            if not sel.any():
                continue
            claimed |= sel
            sub = whole.subset(sel, f"{prim.GetName()}_{subset.GetPrim().GetName()}", str(subset.GetPath()))
            sub.material = material_of(subset.GetPrim())
            sub.usd_path = str(subset.GetPath())
            sub.usd_mesh_path = str(prim.GetPath())
            parts.append(sub)
        if (~claimed).any():
            rest_part = whole.subset(~claimed, prim.GetName(), str(prim.GetPath()))
            rest_part.usd_path = str(prim.GetPath())
            parts.append(rest_part)

    head = next((k for k, j in enumerate(skel.joints) if is_head_joint_name(j.name)), None)
    if head is not None:
        j = skel.joints[head]
        head_hint.joint_position = j.rest[:3, 3].copy()
        head_hint.joint_name = j.name
        head_hint.joint_reason = f"UsdSkel joint '{j.name}'"
        head_hint.motion = j.posed @ np.linalg.inv(j.rest)
    for prim in stage.Traverse() if head is None else ():
        if is_head_joint_name(prim.GetName()) and prim.IsA(UsdGeom.Xformable) and not prim.IsA(UsdGeom.Mesh):
            m = np.asarray(cache.GetLocalToWorldTransform(prim), dtype=np.float64)
            mp = np.asarray(posed_cache.GetLocalToWorldTransform(prim), dtype=np.float64)
            head_hint.motion = (np.linalg.inv(m) @ mp).T  # row-vector matrices -> column convention
            head_hint.joint_position = m[3, :3].copy()
            head_hint.joint_name = str(prim.GetPath())
            head_hint.joint_reason = f"rig name '{prim.GetName()}'"
            break

    default = stage.GetDefaultPrim()
    root = str(default.GetPath()) if default else ""
    if not root:
        roots = [p for p in stage.GetPseudoRoot().GetChildren() if p.IsDefined()]
        root = str(roots[0].GetPath()) if roots else ""
    return Character(source=str(path), format="usd", parts=parts, materials=materials, world_up=world_up,
                     meters_per_unit=mpu, head_hint=head_hint, usd_root=root, time=seconds, joints=skel.joints)


class _SkelInfo:
    """UsdSkel bindings of a stage: which meshes are skinned by which skeleton, and its joints.

    Joints of every skeleton become :class:`~kirikomi_assets.character.Joint` (named by the last path
    component, world matrices in the column convention at rest and at the evaluated time).
    """

    def __init__(self, stage, code):
        from pxr import Usd, UsdGeom, UsdSkel

        from ..character import Joint

        self.code = code
        self.joints: list[Joint] = []
        self.targets: dict[str, tuple] = {}
        cache = UsdSkel.Cache()
        for prim in stage.Traverse():
            if not prim.IsA(UsdSkel.Root):
                continue
            root = UsdSkel.Root(prim)
            cache.Populate(root, Usd.PrimDefaultPredicate)
            for binding in cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate):
                query = cache.GetSkelQuery(binding.GetSkeleton())
                order = [str(t) for t in query.GetJointOrder()]
                offset = len(self.joints)
                skel_prim = binding.GetSkeleton().GetPrim()
                xf_rest = UsdGeom.XformCache(Usd.TimeCode.Default())
                xf_posed = UsdGeom.XformCache(code)
                skel_rest = np.asarray(xf_rest.GetLocalToWorldTransform(skel_prim), dtype=np.float64)
                skel_posed = np.asarray(xf_posed.GetLocalToWorldTransform(skel_prim), dtype=np.float64)
                rest_joint = np.asarray(query.ComputeJointWorldTransforms(xf_rest))  # time from the cache
                posed_joint = np.asarray(query.ComputeJointWorldTransforms(xf_posed))
                for k, name in enumerate(order):
                    parent = order.index(name.rsplit("/", 1)[0]) + offset if "/" in name else -1
                    # row-vector (USD) world matrices -> column convention
                    self.joints.append(Joint(name=name.rsplit("/", 1)[-1], node=-1, parent=parent,
                                             rest=rest_joint[k].T.copy(), posed=posed_joint[k].T.copy()))
                for target in binding.GetSkinningTargets():
                    self.targets[str(target.GetPrim().GetPath())] = (query, target, offset, skel_rest, skel_posed)

    def skin(self, prim, points, posed: bool):
        """(posed points, rest points or None, joints (V, K), weights (V, K)) in world space, or None."""
        from pxr import Usd, Vt

        entry = self.targets.get(str(prim.GetPath()))
        if entry is None:
            return None
        query, target, offset, skel_rest, skel_posed = entry
        if not target.HasJointInfluences():
            return None

        def skinned(code, skel_world):
            xf = query.ComputeSkinningTransforms(code)
            pts = Vt.Vec3fArray(points)
            if not target.ComputeSkinnedPoints(xf, pts, code):
                return None
            p = np.asarray(pts, dtype=np.float64)
            return p @ skel_world[:3, :3] + skel_world[3, :3]

        rest = skinned(Usd.TimeCode.Default(), skel_rest)
        if rest is None:
            return None
        now = skinned(self.code, skel_posed) if posed else rest
        indices, weights = target.ComputeJointInfluences()
        n = target.GetNumInfluencesPerComponent()
        joints = np.asarray(indices, dtype=np.int64).reshape(-1, n)
        local_order = target.GetJointOrder()
        if local_order:  # the mesh names its own joint order: map it onto the skeleton's
            skel_order = [str(t) for t in query.GetJointOrder()]
            remap = np.array([skel_order.index(str(t)) if str(t) in skel_order else 0 for t in local_order])
            joints = remap[joints]
        w = np.asarray(weights, dtype=np.float64).reshape(-1, n)
        if target.IsRigidlyDeformed():
            joints = np.repeat(joints, len(points), axis=0)
            w = np.repeat(w, len(points), axis=0)
        return now, (rest if posed else None), joints + offset, w


class UsdLoader:
    """Loader plugin for USD: usda (text), usdc (crate), usdz (zip package)."""

    name = "usd"
    extensions = (".usd", ".usda", ".usdc", ".usdz")

    @staticmethod
    def identify(head: bytes, path: Path) -> bool:
        if head.startswith(b"#usda") or head.startswith(b"PXR-USDC"):
            return True
        # usdz is a zip whose first entry is a USD layer
        return head.startswith(b"PK\x03\x04") and re.search(rb"\.usd[ac]?", head[30:200]) is not None

    @staticmethod
    def load(path: Path, time: float | None = None) -> Character:
        return read_usd(path, time=time)


# ---------------------------------------------------------------------------------------------------
# Writing geometry (the demo as .usda, and glTF sources converted for the parameter layer)
# ---------------------------------------------------------------------------------------------------
def assign_usd_paths(character: Character, root: str = "/Character") -> None:
    """Give every part a unique prim path under ``root`` (for geometry converted to USD)."""
    used: set[str] = set()
    for part in character.parts:
        base = prim_name(part.name)
        name, k = base, 1
        while name in used:
            k += 1
            name = f"{base}_{k}"
        used.add(name)
        part.usd_path = f"{root}/{name}"
    character.usd_root = root


#: where :func:`write_usd_geometry` puts base colour textures, relative to the geometry file
TEXTURE_FOLDER = "textures"


def _write_texture(image: np.ndarray, path: Path) -> Path:
    """A base colour texture (H, W, 3) float32 linear RGB as an 8-bit sRGB PNG, atomically."""
    from PIL import Image

    from ..render.images import linear_to_srgb

    rgb8 = np.round(linear_to_srgb(np.asarray(image)[..., :3]) * 255.0).astype(np.uint8)
    with atomic_path(path) as tmp:
        Image.fromarray(rgb8, mode="RGB").save(tmp, format="PNG", optimize=True)
    return path


def _textured_surface(stage, material, shader, mat, texture_file: str) -> None:
    """Connect ``shader.diffuseColor`` to a ``UsdUVTexture`` of ``texture_file`` read through a
    ``UsdPrimvarReader_float2`` of ``st`` (the UsdPreviewSurface network DCCs and usdview understand); the
    material's base colour factor becomes the texture's ``scale``, as glTF multiplies them."""
    from pxr import Gf, Sdf, UsdShade

    base = material.GetPath()
    st_name = material.CreateInput("frame:stPrimvarName", Sdf.ValueTypeNames.String)  # Sdr: varname is a string
    st_name.Set("st")
    reader = UsdShade.Shader.Define(stage, base.AppendChild("PrimvarReader_st"))
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).ConnectToSource(st_name)
    reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
    texture = UsdShade.Shader.Define(stage, base.AppendChild("BaseColorTexture"))
    texture.CreateIdAttr("UsdUVTexture")
    texture.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(texture_file))
    texture.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
    texture.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
    for wrap in ("wrapS", "wrapT"):  # glTF's default sampler repeats
        texture.CreateInput(wrap, Sdf.ValueTypeNames.Token).Set("repeat")
    texture.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*map(float, mat.base_color), 1.0))
    texture.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(texture.ConnectableAPI(), "rgb")


def write_usd_geometry(character: Character, path: str | os.PathLike,
                       written: list[Path] | None = None) -> Path:
    """Write the character's meshes (world space, flattened) with materials to a USD file, atomically.

    Parts need ``usd_path`` set (see :func:`assign_usd_paths`). UVs are written as ``primvars:st``
    with v flipped back to USD's v-up convention. A material with a base colour texture gets a
    ``UsdUVTexture`` network reading ``st`` (:func:`_textured_surface`), its image written as an sRGB PNG to
    ``textures/<material>.png`` beside ``path`` (``written`` collects the texture files); others get a
    plain ``diffuseColor``.
    """
    Sdf, Usd, UsdGeom, UsdShade = _pxr()
    from pxr import Gf, Vt

    from ..naming import file_stem

    if not character.usd_root:
        assign_usd_paths(character)
    path = Path(path)
    with atomic_path(path) as tmp:
        stage = Usd.Stage.CreateInMemory()
        up = UsdGeom.Tokens.z if abs(character.world_up[2]) > 0.5 else UsdGeom.Tokens.y
        UsdGeom.SetStageUpAxis(stage, up)
        UsdGeom.SetStageMetersPerUnit(stage, character.meters_per_unit)
        root = UsdGeom.Xform.Define(stage, character.usd_root)
        stage.SetDefaultPrim(root.GetPrim())
        Usd.ModelAPI(root.GetPrim()).SetKind("component")
        mat_scope = f"{character.usd_root}/Materials"
        UsdGeom.Scope.Define(stage, mat_scope)
        usd_mats = []
        texture_names: set[str] = set()
        for k, mat in enumerate(character.materials):
            mpath = f"{mat_scope}/{prim_name(mat.name)}"
            if any(str(m.GetPath()) == mpath for m in usd_mats):
                mpath = f"{mpath}_{k}"
            material = UsdShade.Material.Define(stage, mpath)
            shader = UsdShade.Shader.Define(stage, f"{mpath}/PreviewSurface")
            shader.CreateIdAttr("UsdPreviewSurface")
            if mat.texture is not None:
                name = file_stem(mpath.rsplit("/", 1)[-1], f"material{k}")
                while name in texture_names:
                    name += f"_{k}"
                texture_names.add(name)
                rel = f"{TEXTURE_FOLDER}/{name}.png"
                texture_file = _write_texture(mat.texture, path.parent / rel)
                if written is not None:
                    written.append(texture_file)
                _textured_surface(stage, material, shader, mat, "./" + rel)
            else:
                shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*mat.base_color))
            shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.9)
            material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
            usd_mats.append(material)
        for part in character.parts:
            mesh = UsdGeom.Mesh.Define(stage, part.usd_path)
            mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(part.rest.astype(np.float32)))  # the rest pose
            mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(part.faces), 3, dtype=np.int32)))
            mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(part.faces.reshape(-1).astype(np.int32)))
            mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
            lo, hi = part.rest.min(axis=0), part.rest.max(axis=0)
            mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*lo.tolist()), Gf.Vec3f(*hi.tolist())]))
            normals = mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(part.vertex_normals().astype(np.float32)))
            mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
            del normals
            if part.uvs is not None:
                st = np.stack([part.uvs[:, 0], 1.0 - part.uvs[:, 1]], axis=1).astype(np.float32)
                pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                              UsdGeom.Tokens.vertex)
                pv.Set(Vt.Vec2fArray.FromNumpy(st))
            if 0 <= part.material < len(usd_mats):
                UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(usd_mats[part.material])
        stage.GetRootLayer().Export(str(tmp))
    return path
