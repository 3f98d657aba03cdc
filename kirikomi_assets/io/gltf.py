"""glTF 2.0 / GLB reader and writer (pygltflib for the JSON model and the GLB container).

Reading follows the specification: node transforms are composed from the scene roots; a skinned
mesh ignores its own node transform and is posed by its joints and inverse bind matrices; only
triangle primitives are read; vertices shared by several primitives of one mesh are kept per
primitive but bounds use only the vertices the faces reference.
"""

from __future__ import annotations

import base64
import json
import os
from pathlib import Path

import numpy as np

from ..character import Character, HeadHint, Joint, Material, MeshPart
from ..errors import InputError
from ..files import atomic_path
from ..naming import is_head_joint_name

_COMPONENT_DTYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32,
                     5126: np.float32}
_TYPE_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_NORMALIZE_DIVISORS = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}


def _pygltflib():
    try:
        import pygltflib
    except ImportError as exc:  # pragma: no cover - a declared dependency
        from ..errors import DependencyError

        raise DependencyError("reading glTF needs pygltflib: pip install pygltflib") from exc
    return pygltflib


class _GltfData:
    """A parsed glTF document with its binary buffers resolved."""

    def __init__(self, path: Path):
        pygltflib = _pygltflib()
        self.path = path
        try:
            with path.open("rb") as fh:
                binary = fh.read(4) == b"glTF"
            # decide by content: a .vrm is a GLB, and pygltflib would go by the extension
            self.doc = (pygltflib.GLTF2().load_binary(str(path)) if binary
                        else pygltflib.GLTF2().load_json(str(path)))
        except Exception as exc:  # pygltflib raises many kinds on malformed files
            raise InputError(f"{path}: not a readable glTF/GLB file ({exc})") from exc
        if self.doc is None:
            raise InputError(f"{path}: not a readable glTF/GLB file")
        self._buffers: dict[int, bytes] = {}

    def buffer(self, index: int) -> bytes:
        if index in self._buffers:
            return self._buffers[index]
        buf = self.doc.buffers[index]
        uri = buf.uri
        if uri is None:
            data = self.doc.binary_blob()
            if data is None:
                raise InputError(f"{self.path}: buffer {index} has no uri and the file has no GLB binary chunk")
        elif uri.startswith("data:"):
            data = base64.b64decode(uri.split(",", 1)[1])
        else:
            from urllib.parse import unquote

            file = self.path.parent / unquote(uri)
            if not file.is_file():
                raise InputError(f"{self.path}: buffer {index} refers to '{uri}', which does not exist")
            data = file.read_bytes()
        if len(data) < (buf.byteLength or 0):
            raise InputError(f"{self.path}: buffer {index} holds {len(data)} bytes, byteLength says {buf.byteLength}")
        self._buffers[index] = bytes(data)
        return self._buffers[index]

    def accessor(self, index: int) -> np.ndarray:
        """Accessor data as float64 (or int64 for integer scalars), shape (count, components)."""
        try:
            acc = self.doc.accessors[index]
        except (IndexError, TypeError) as exc:
            raise InputError(f"{self.path}: accessor {index} does not exist") from exc
        dtype = np.dtype(_COMPONENT_DTYPES[acc.componentType]).newbyteorder("<")
        ncomp = _TYPE_SIZES[acc.type]
        out = np.zeros((acc.count, ncomp), dtype=dtype)
        if acc.bufferView is not None:
            view = self.doc.bufferViews[acc.bufferView]
            data = self.buffer(view.buffer)
            start = (view.byteOffset or 0) + (acc.byteOffset or 0)
            elem = dtype.itemsize * ncomp
            stride = view.byteStride or elem
            needed = start + stride * (acc.count - 1) + elem if acc.count else start
            if needed > len(data):
                raise InputError(f"{self.path}: accessor {index} reads past the end of buffer {view.buffer}")
            raw = np.frombuffer(data, dtype=np.uint8, count=needed - start, offset=start)
            if stride == elem:
                out = raw[: acc.count * elem].view(dtype).reshape(acc.count, ncomp).copy()
            else:
                padded = np.zeros(acc.count * stride, dtype=np.uint8)
                padded[: len(raw)] = raw
                out = padded.reshape(acc.count, stride)[:, :elem].copy().view(dtype).reshape(acc.count, ncomp)
        if acc.sparse is not None and acc.sparse.count:
            sp = acc.sparse
            iview = self.doc.bufferViews[sp.indices.bufferView]
            idt = np.dtype(_COMPONENT_DTYPES[sp.indices.componentType]).newbyteorder("<")
            idx = np.frombuffer(self.buffer(iview.buffer), dtype=idt, count=sp.count,
                                offset=(iview.byteOffset or 0) + (sp.indices.byteOffset or 0))
            vview = self.doc.bufferViews[sp.values.bufferView]
            vals = np.frombuffer(self.buffer(vview.buffer), dtype=dtype, count=sp.count * ncomp,
                                 offset=(vview.byteOffset or 0) + (sp.values.byteOffset or 0))
            out = out.copy()
            out[idx.astype(np.int64)] = vals.reshape(sp.count, ncomp)
        if acc.componentType == 5126:
            return out.astype(np.float64)
        if acc.normalized:
            return out.astype(np.float64) / _NORMALIZE_DIVISORS[acc.componentType]
        return out.astype(np.int64)


def _vrm_info(doc) -> tuple[str, int | None]:
    """Which VRM flavour the file is and its humanoid head node index (None when absent)."""
    ext = doc.extensions or {}
    if "VRMC_vrm" in ext:
        try:
            return "vrm1", int(ext["VRMC_vrm"]["humanoid"]["humanBones"]["head"]["node"])
        except (KeyError, TypeError, ValueError):
            return "vrm1", None
    if "VRM" in ext:
        for bone in (ext["VRM"].get("humanoid", {}) or {}).get("humanBones", []) or []:
            if bone.get("bone") == "head" and bone.get("node") is not None:
                return "vrm0", int(bone["node"])
        return "vrm0", None
    return "", None


def _spring_groups(doc) -> dict[int, str]:
    """node index -> spring-bone group label, from VRM 0.x secondaryAnimation or VRMC_springBone."""
    ext = doc.extensions or {}
    out: dict[int, str] = {}
    vrm0 = (ext.get("VRM") or {}).get("secondaryAnimation") or {}
    for k, group in enumerate(vrm0.get("boneGroups") or []):
        label = group.get("comment") or f"boneGroup{k}"
        for node in group.get("bones") or []:
            out.setdefault(int(node), label)
    for k, spring in enumerate((ext.get("VRMC_springBone") or {}).get("springs") or []):
        label = spring.get("name") or f"spring{k}"
        for joint in spring.get("joints") or []:
            if "node" in joint:
                out.setdefault(int(joint["node"]), label)
    return out


def _quat_matrix(q) -> np.ndarray:
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def _trs(t, r, s) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = _quat_matrix(r) * np.asarray(s, dtype=np.float64)[None, :]
    m[:3, 3] = t
    return m


def _slerp(a: np.ndarray, b: np.ndarray, u: float) -> np.ndarray:
    d = float(a @ b)
    if d < 0:
        b, d = -b, -d
    if d > 0.9995:
        q = a + u * (b - a)
    else:
        th = np.arccos(d)
        q = (np.sin((1 - u) * th) * a + np.sin(u * th) * b) / np.sin(th)
    return q / np.linalg.norm(q)


def _sample_animation(data: _GltfData, animation: int, time: float) -> dict[tuple[int, str], np.ndarray]:
    """(node, path) -> value of one animation at ``time`` seconds (clamped to its range).

    STEP and LINEAR (slerp for rotations) follow the spec; CUBICSPLINE uses the keyframe values with
    linear interpolation between them (tangents ignored), which is exact at the keys.
    """
    doc = data.doc
    if not doc.animations:
        raise InputError(f"{data.path}: --frame/--time given, but the file has no animations")
    if not 0 <= animation < len(doc.animations):
        raise InputError(f"{data.path}: animation {animation} does not exist ({len(doc.animations)} in the file)")
    anim = doc.animations[animation]
    out = {}
    for ch in anim.channels:
        if ch.target.node is None or ch.target.path not in ("translation", "rotation", "scale"):
            continue
        sampler = anim.samplers[ch.sampler]
        times = data.accessor(sampler.input)[:, 0]
        values = data.accessor(sampler.output)
        if sampler.interpolation == "CUBICSPLINE":
            values = values.reshape(len(times), 3, -1)[:, 1]
        t = float(np.clip(time, times[0], times[-1]))
        k = int(np.searchsorted(times, t, side="right")) - 1
        k = min(max(k, 0), len(times) - 1)
        if sampler.interpolation == "STEP" or k == len(times) - 1 or times[k + 1] == times[k]:
            v = values[k]
        else:
            u = (t - times[k]) / (times[k + 1] - times[k])
            if ch.target.path == "rotation":
                v = _slerp(values[k], values[k + 1], u)
            else:
                v = values[k] + u * (values[k + 1] - values[k])
        out[(ch.target.node, ch.target.path)] = np.asarray(v, dtype=np.float64)
    return out


def _local_matrix(node, pose: dict | None, index: int) -> np.ndarray:
    """A node's local 4x4 (column vectors): its matrix (never animated), or its TRS with ``pose`` on top."""
    if node.matrix is not None and len(node.matrix) == 16:
        return np.asarray(node.matrix, dtype=np.float64).reshape(4, 4).T
    t = node.translation if node.translation is not None else [0, 0, 0]
    r = node.rotation if node.rotation is not None else [0, 0, 0, 1]
    sc = node.scale if node.scale is not None else [1, 1, 1]
    if pose:
        t = pose.get((index, "translation"), t)
        r = pose.get((index, "rotation"), r)
        sc = pose.get((index, "scale"), sc)
    return _trs(np.asarray(t, dtype=np.float64), np.asarray(r, dtype=np.float64), sc)


def _world_matrices(doc, roots, pose, path) -> tuple[dict[int, np.ndarray], dict[int, str], dict[int, int]]:
    nodes = doc.nodes or []
    world: dict[int, np.ndarray] = {}
    names: dict[int, str] = {}
    parent_of: dict[int, int] = {}
    stack = [(r, np.eye(4), "", -1) for r in roots]
    while stack:
        idx, parent, ppath, pidx = stack.pop()
        if idx in world:
            raise InputError(f"{path}: node {idx} is reached twice (the node graph is not a tree)")
        world[idx] = parent @ _local_matrix(nodes[idx], pose, idx)
        names[idx] = f"{ppath}/{nodes[idx].name or f'node{idx}'}"
        parent_of[idx] = pidx
        for child in nodes[idx].children or []:
            stack.append((child, world[idx], names[idx], idx))
    return world, names, parent_of


def _decode_texture(data: _GltfData, texture_index: int | None) -> np.ndarray | None:
    """A base colour texture as (H, W, 3) float32 linear RGB (at most 1024 px), or None."""
    from ..render.images import decode_texture

    doc = data.doc
    if texture_index is None or not doc.textures or texture_index >= len(doc.textures):
        return None
    source = doc.textures[texture_index].source
    if source is None or not doc.images or source >= len(doc.images):
        return None
    image = doc.images[source]
    try:
        if image.bufferView is not None:
            view = doc.bufferViews[image.bufferView]
            buf = data.buffer(view.buffer)
            raw = buf[(view.byteOffset or 0):(view.byteOffset or 0) + view.byteLength]
        elif image.uri and image.uri.startswith("data:"):
            raw = base64.b64decode(image.uri.split(",", 1)[1])
        elif image.uri:
            from urllib.parse import unquote

            raw = (data.path.parent / unquote(image.uri)).read_bytes()
        else:
            return None
    except (OSError, ValueError, InputError):
        return None  # an unreadable texture only costs the preview its colours
    return decode_texture(raw)


def _head_joint(doc, world: dict[int, np.ndarray], head_node: int | None, flavour: str) -> tuple[int | None, str]:
    if head_node is not None and head_node in world:
        return head_node, f"VRM {'0.x' if flavour == 'vrm0' else '1.0'} humanoid bone 'head'"
    for idx in sorted(world):
        name = doc.nodes[idx].name or ""
        if is_head_joint_name(name):
            return idx, f"rig name '{name}'"
    return None, ""


def read_gltf(path: str | os.PathLike, time: float | None = None, animation: int = 0) -> Character:
    """Load a .gltf/.glb/.vrm file into a :class:`Character` (world space).

    Args:
        time: seconds into ``animation`` to pose the skeleton at; None for the rest pose. The rest
            pose is kept in ``MeshPart.rest_vertices`` and the joints' rest matrices.
    """
    path = Path(path)
    data = _GltfData(path)
    doc = data.doc
    nodes = doc.nodes or []
    scene_index = doc.scene if doc.scene is not None else 0
    if not doc.scenes:
        roots = [i for i in range(len(nodes)) if not any(i in (n.children or []) for n in nodes)]
    else:
        roots = list(doc.scenes[scene_index].nodes or [])

    world, node_paths, parent_of = _world_matrices(doc, roots, None, path)
    posed = world
    if time is not None:
        posed, _, _ = _world_matrices(doc, roots, _sample_animation(data, animation, time), path)

    materials = []
    for mi, mat in enumerate(doc.materials or []):
        color = (0.8, 0.8, 0.8)
        texture = None
        pbr = mat.pbrMetallicRoughness
        if pbr is not None and pbr.baseColorFactor is not None:
            color = tuple(float(c) for c in pbr.baseColorFactor[:3])
        if pbr is not None and pbr.baseColorTexture is not None:
            texture = _decode_texture(data, pbr.baseColorTexture.index)
        materials.append(Material(mat.name or f"material{mi}", color, texture))

    # joints: every node used by a skin, plus the VRM spring-bone and humanoid nodes
    springs = _spring_groups(doc)
    joint_nodes = sorted({j for skin in (doc.skins or []) for j in skin.joints} | set(springs))
    joint_index = {n: k for k, n in enumerate(joint_nodes)}
    joints = []
    for n in joint_nodes:
        group, up = "", n
        while up != -1 and not group:  # a joint below a spring bone belongs to its group
            group = springs.get(up, "")
            up = parent_of.get(up, -1)
        joints.append(Joint(name=nodes[n].name or f"node{n}", node=n, parent=-1, spring_group=group,
                            rest=world.get(n, np.eye(4)), posed=posed.get(n, np.eye(4))))
    for j in joints:
        p = parent_of.get(j.node, -1)
        while p != -1 and p not in joint_index:
            p = parent_of.get(p, -1)
        j.parent = joint_index.get(p, -1)

    parts: list[MeshPart] = []
    for idx in sorted(world):
        node = nodes[idx]
        if node.mesh is None:
            continue
        mesh = doc.meshes[node.mesh]
        skin = doc.skins[node.skin] if node.skin is not None else None
        skin_rest = skin_posed = None
        if skin is not None:
            ibm = (data.accessor(skin.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)
                   if skin.inverseBindMatrices is not None else np.tile(np.eye(4), (len(skin.joints), 1, 1)))
            skin_rest = np.stack([world.get(j, np.eye(4)) @ ibm[k] for k, j in enumerate(skin.joints)])
            skin_posed = np.stack([posed.get(j, np.eye(4)) @ ibm[k] for k, j in enumerate(skin.joints)])
        for pi, prim in enumerate(mesh.primitives):
            if prim.mode not in (None, 4):
                continue
            attrs = prim.attributes
            if attrs.POSITION is None:
                continue
            local = data.accessor(attrs.POSITION)[:, :3]
            local_n = data.accessor(attrs.NORMAL)[:, :3] if attrs.NORMAL is not None else None
            uv = data.accessor(attrs.TEXCOORD_0)[:, :2] if attrs.TEXCOORD_0 is not None else None
            faces = (data.accessor(prim.indices).reshape(-1) if prim.indices is not None
                     else np.arange(len(local)))
            faces = faces[: len(faces) // 3 * 3].reshape(-1, 3)
            skin_joints = skin_weights = None
            if skin is not None and attrs.JOINTS_0 is not None and attrs.WEIGHTS_0 is not None:
                # a skinned mesh ignores its node's transform (glTF 2.0, 3.7.3.3): joints place it
                jl = data.accessor(attrs.JOINTS_0).astype(np.int64)
                weights = data.accessor(attrs.WEIGHTS_0)
                if jl.max(initial=0) >= len(skin.joints):
                    raise InputError(f"{path}: mesh '{mesh.name}' primitive {pi} uses joint {jl.max()} of a "
                                     f"{len(skin.joints)}-joint skin")
                total = weights.sum(axis=1, keepdims=True)
                weights = np.divide(weights, total, out=np.zeros_like(weights), where=total > 0)
                pos, nrm = _skin(local, local_n, jl, weights, skin_posed)
                rest = _skin(local, None, jl, weights, skin_rest)[0] if time is not None else None
                skin_joints = np.asarray([joint_index[j] for j in skin.joints])[jl]
                skin_weights = weights
            else:
                m, m_rest = posed[idx], world[idx]
                pos = local @ m[:3, :3].T + m[:3, 3]
                rest = local @ m_rest[:3, :3].T + m_rest[:3, 3] if time is not None else None
                nrm = local_n @ np.linalg.inv(m[:3, :3]) if local_n is not None else None
                if np.linalg.det(m[:3, :3]) < 0:
                    faces = faces[:, ::-1]
            if nrm is not None:
                length = np.linalg.norm(nrm, axis=1, keepdims=True)
                nrm = np.divide(nrm, length, out=np.zeros_like(nrm), where=length > 0)
            name = node.name or mesh.name or f"mesh{node.mesh}"
            if len(mesh.primitives) > 1:
                name = f"{name}_{pi}"
            part_path = node_paths[idx] + (f"/primitive{pi}" if len(mesh.primitives) > 1 else "")
            parts.append(MeshPart(name=name, path=part_path, vertices=pos, faces=faces, uvs=uv, normals=nrm,
                                  material=prim.material if prim.material is not None else -1,
                                  rest_vertices=rest, skin_joints=skin_joints, skin_weights=skin_weights,
                                  gltf_primitive=(node.mesh, pi)))

    flavour, head_node = _vrm_info(doc)
    hint = HeadHint(forward=np.array([0.0, 0.0, -1.0 if flavour == "vrm0" else 1.0]))
    head_node, reason = _head_joint(doc, world, head_node, flavour)
    if head_node is not None:
        hint.joint_position = world[head_node][:3, 3].copy()
        hint.joint_name = nodes[head_node].name or f"node{head_node}"
        hint.joint_reason = reason
        hint.joint_node = int(head_node)
        hint.motion = posed[head_node] @ np.linalg.inv(world[head_node])
    return Character(source=str(path), format=flavour or "gltf", parts=parts, materials=materials,
                     head_hint=hint, joints=joints, time=time)


def _skin(local: np.ndarray, local_n: np.ndarray | None, joints: np.ndarray, weights: np.ndarray,
          matrices: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Linear blend skinning: positions (V, 3) and normals (V, 3) through (J, 4, 4) joint matrices."""
    mats = np.einsum("vk,vkij->vij", weights, matrices[joints])
    pos = np.einsum("vij,vj->vi", mats[:, :3, :3], local) + mats[:, :3, 3]
    nrm = None
    if local_n is not None:
        inv_t = np.linalg.inv(mats[:, :3, :3] + np.where(np.abs(np.linalg.det(mats[:, :3, :3]))[:, None, None]
                                                         < 1e-30, np.eye(3), 0)).transpose(0, 2, 1)
        nrm = np.einsum("vij,vj->vi", inv_t, local_n)
    return pos, nrm


class GltfLoader:
    """Loader plugin for glTF 2.0 (.gltf, .glb) and VRM (.vrm, a GLB)."""

    name = "gltf"
    extensions = (".glb", ".gltf", ".vrm")

    @staticmethod
    def identify(head: bytes, path: Path) -> bool:
        if head[:4] == b"glTF":
            return True
        text = head.lstrip()[:1]
        if text == b"{" and b'"asset"' in head:
            return True
        return text == b"{" and path.suffix.lower() == ".gltf"

    @staticmethod
    def load(path: Path, time: float | None = None) -> Character:
        return read_gltf(path, time=time)


# ---------------------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------------------
def _decompose(m: np.ndarray) -> tuple[list[float], list[float], list[float]]:
    """TRS of a 4x4 without shear: translation, rotation quaternion (x, y, z, w), scale."""
    lin = m[:3, :3]
    scale = np.linalg.norm(lin, axis=0)
    rot = lin / scale
    if np.linalg.det(rot) < 0:
        scale[0], rot[:, 0] = -scale[0], -rot[:, 0]
    w = np.sqrt(max(0.0, 1 + rot[0, 0] + rot[1, 1] + rot[2, 2])) / 2
    x = np.copysign(np.sqrt(max(0.0, 1 + rot[0, 0] - rot[1, 1] - rot[2, 2])) / 2, rot[2, 1] - rot[1, 2])
    y = np.copysign(np.sqrt(max(0.0, 1 - rot[0, 0] + rot[1, 1] - rot[2, 2])) / 2, rot[0, 2] - rot[2, 0])
    z = np.copysign(np.sqrt(max(0.0, 1 - rot[0, 0] - rot[1, 1] + rot[2, 2])) / 2, rot[1, 0] - rot[0, 1])
    q = np.array([x, y, z, w])
    return m[:3, 3].tolist(), (q / np.linalg.norm(q)).tolist(), scale.tolist()


def write_glb(character: Character, path: str | os.PathLike, extras: dict | None = None, *,
              root_matrix: np.ndarray | None = None, mesh_node_matrix: np.ndarray | None = None,
              extensions: dict | None = None, animation: dict | None = None) -> Path:
    """Write the character as a GLB, one node and mesh per part, atomically.

    Args:
        root_matrix: 4x4 (column vectors) on the root node; geometry and joints are written through its
            inverse, so the world-space result is unchanged (an FBX export's x100 / axis rotation).
        mesh_node_matrix: 4x4 on every *skinned* mesh node, which glTF says to ignore (a fixture trap).
        extensions: top-level glTF extensions (e.g. VRM); ``{node_ref}`` values "joint:NAME" are replaced
            by the joint's node index.
        animation: ``{"times": (K,), "rotations": {joint name: (K, 4) xyzw}}`` for a LINEAR animation.
    Parts with ``skin_joints``/``skin_weights`` are skinned to ``character.joints`` (rest matrices).
    """
    pygltflib = _pygltflib()
    blob = bytearray()
    buffer_views, accessors = [], []
    inv_root = np.linalg.inv(root_matrix) if root_matrix is not None else np.eye(4)

    def add(array: np.ndarray, target: int | None, with_bounds: bool = False) -> int:
        array = np.ascontiguousarray(array)
        while len(blob) % 4:
            blob.append(0)
        offset = len(blob)
        blob.extend(array.tobytes())
        buffer_views.append(pygltflib.BufferView(buffer=0, byteOffset=offset, byteLength=array.nbytes,
                                                 target=target))
        if array.dtype == np.uint32:
            ctype, atype = 5125, "SCALAR"
        elif array.dtype == np.uint16:
            ctype, atype = 5123, "VEC4"
        elif array.ndim == 3:
            ctype, atype = 5126, "MAT4"
        else:
            ctype, atype = 5126, {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4"}[array.shape[1]]
        acc = pygltflib.Accessor(bufferView=len(buffer_views) - 1, componentType=ctype,
                                 count=int(array.shape[0]), type=atype)
        if with_bounds:
            acc.min = array.reshape(len(array), -1).min(axis=0).tolist()
            acc.max = array.reshape(len(array), -1).max(axis=0).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    def local(points: np.ndarray) -> np.ndarray:
        return points @ inv_root[:3, :3].T + inv_root[:3, 3]

    nodes: list = []
    # joints first, as node indices 0..J-1, parented by Joint.parent, placed by their rest matrices
    joint_world = [inv_root @ j.rest for j in character.joints]
    for k, j in enumerate(character.joints):
        parent_world = joint_world[j.parent] if j.parent >= 0 else np.eye(4)
        t, r, sc = _decompose(np.linalg.inv(parent_world) @ joint_world[k])
        nodes.append(pygltflib.Node(name=j.name, translation=t, rotation=r, scale=sc,
                                    children=[c for c, jj in enumerate(character.joints) if jj.parent == k]))
    skin_index = None
    skins = []
    if character.joints:
        ibm = np.stack([np.linalg.inv(w).T for w in joint_world]).astype(np.float32)  # column-major
        skins.append(pygltflib.Skin(joints=list(range(len(character.joints))), inverseBindMatrices=add(ibm, None),
                                    skeleton=next(k for k, j in enumerate(character.joints) if j.parent < 0)))
        skin_index = 0
    meshes = []
    mesh_nodes: list[int] = []
    skinned_nodes: list[int] = []
    for part in character.parts:
        normals = part.vertex_normals() @ inv_root[:3, :3].T
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        # vertices no face uses have no normal; glTF wants unit normals everywhere
        normals = np.where(length > 0, normals / np.maximum(length, 1e-30), [0.0, 1.0, 0.0])
        attrs = pygltflib.Attributes(POSITION=add(local(part.rest).astype(np.float32), 34962, True),
                                     NORMAL=add(normals.astype(np.float32), 34962))
        if part.uvs is not None:
            attrs.TEXCOORD_0 = add(part.uvs.astype(np.float32), 34962)
        skinned = skin_index is not None and part.skin_joints is not None
        if skinned:
            k = part.skin_joints.shape[1]
            joints4 = np.zeros((len(part.vertices), 4), np.uint16)
            weights4 = np.zeros((len(part.vertices), 4), np.float32)
            joints4[:, :min(k, 4)] = part.skin_joints[:, :4]
            weights4[:, :min(k, 4)] = part.skin_weights[:, :4]
            attrs.JOINTS_0 = add(joints4, 34962)
            attrs.WEIGHTS_0 = add(weights4, 34962)
        indices = add(part.faces.reshape(-1).astype(np.uint32), 34963)
        prim = pygltflib.Primitive(attributes=attrs, indices=indices,
                                   material=part.material if part.material >= 0 else None)
        meshes.append(pygltflib.Mesh(name=part.name, primitives=[prim]))
        node = pygltflib.Node(name=part.name, mesh=len(meshes) - 1)
        if skinned:
            node.skin = skin_index
            if mesh_node_matrix is not None:
                node.matrix = np.asarray(mesh_node_matrix, dtype=np.float64).T.reshape(-1).tolist()
        (skinned_nodes if skinned else mesh_nodes).append(len(nodes))
        nodes.append(node)
    root_children = [k for k, j in enumerate(character.joints) if j.parent < 0] + mesh_nodes
    root = pygltflib.Node(name="Character", children=root_children)
    if root_matrix is not None:
        root.matrix = np.asarray(root_matrix, dtype=np.float64).T.reshape(-1).tolist()
    nodes.append(root)
    # skinned mesh nodes sit at the scene root: their transforms are ignored anyway (glTF 3.7.3.3)
    mats = [pygltflib.Material(name=m.name, pbrMetallicRoughness=pygltflib.PbrMetallicRoughness(
        baseColorFactor=[*map(float, m.base_color), 1.0], metallicFactor=0.0, roughnessFactor=0.9))
        for m in character.materials]
    animations = []
    if animation:
        times = np.asarray(animation["times"], dtype=np.float32).reshape(-1, 1)
        t_acc = add(times, None, with_bounds=True)
        samplers, channels = [], []
        for name, rot in animation["rotations"].items():
            node = next(k for k, j in enumerate(character.joints) if j.name == name)
            samplers.append(pygltflib.AnimationSampler(input=t_acc, output=add(np.asarray(rot, np.float32), None),
                                                       interpolation="LINEAR"))
            target = pygltflib.AnimationChannelTarget(node=node, path="rotation")
            channels.append(pygltflib.AnimationChannel(sampler=len(samplers) - 1, target=target))
        animations.append(pygltflib.Animation(name="sway", samplers=samplers, channels=channels))
    doc = pygltflib.GLTF2(
        asset=pygltflib.Asset(version="2.0", generator="kirikomi_assets"),
        scene=0, scenes=[pygltflib.Scene(nodes=[len(nodes) - 1, *skinned_nodes])], nodes=nodes, meshes=meshes,
        materials=mats, accessors=accessors, bufferViews=buffer_views, skins=skins, animations=animations,
        buffers=[pygltflib.Buffer(byteLength=len(blob))],
    )
    if extras:
        doc.asset.extras = json.loads(json.dumps(extras))
    if extensions:
        names = {j.name: k for k, j in enumerate(character.joints)}

        def resolve(v):
            if isinstance(v, str) and v.startswith("joint:"):
                return names[v[6:]]
            if isinstance(v, dict):
                return {k: resolve(x) for k, x in v.items()}
            if isinstance(v, list):
                return [resolve(x) for x in v]
            return v

        doc.extensions = resolve(json.loads(json.dumps(extensions)))
        doc.extensionsUsed = sorted(extensions)
    doc.set_binary_blob(bytes(blob))
    with atomic_path(path) as tmp:
        doc.save_binary(str(tmp))
    return Path(path)
