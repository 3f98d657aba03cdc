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

from ..character import Character, HeadHint, Material, MeshPart
from ..errors import InputError
from ..files import atomic_path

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


def _node_local_matrix(node) -> np.ndarray:
    """4x4 local matrix of a glTF node (column vectors, row-major numpy)."""
    if node.matrix is not None and len(node.matrix) == 16:
        return np.asarray(node.matrix, dtype=np.float64).reshape(4, 4).T
    t = np.asarray(node.translation if node.translation is not None else [0, 0, 0], dtype=np.float64)
    x, y, z, w = node.rotation if node.rotation is not None else [0, 0, 0, 1]
    s = np.asarray(node.scale if node.scale is not None else [1, 1, 1], dtype=np.float64)
    rot = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    m = np.eye(4)
    m[:3, :3] = rot * s[None, :]
    m[:3, 3] = t
    return m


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


_HEAD_JOINT_NAMES = ("head", "j_bip_c_head", "mixamorig:head", "bip01 head", "bip001 head")


def read_gltf(path: str | os.PathLike) -> Character:
    """Load a .gltf/.glb/.vrm file into a :class:`Character` (rest pose, world space)."""
    path = Path(path)
    data = _GltfData(path)
    doc = data.doc
    nodes = doc.nodes or []
    scene_index = doc.scene if doc.scene is not None else 0
    if not doc.scenes:
        roots = [i for i in range(len(nodes)) if not any(i in (n.children or []) for n in nodes)]
    else:
        roots = list(doc.scenes[scene_index].nodes or [])

    world: dict[int, np.ndarray] = {}
    parent_path: dict[int, str] = {}
    stack = [(r, np.eye(4), "") for r in roots]
    while stack:
        idx, parent, ppath = stack.pop()
        if idx in world:
            raise InputError(f"{path}: node {idx} is reached twice (the node graph is not a tree)")
        world[idx] = parent @ _node_local_matrix(nodes[idx])
        name = nodes[idx].name or f"node{idx}"
        parent_path[idx] = f"{ppath}/{name}"
        for child in nodes[idx].children or []:
            stack.append((child, world[idx], parent_path[idx]))

    materials = []
    for mi, mat in enumerate(doc.materials or []):
        color = (0.8, 0.8, 0.8)
        pbr = mat.pbrMetallicRoughness
        if pbr is not None and pbr.baseColorFactor is not None:
            color = tuple(float(c) for c in pbr.baseColorFactor[:3])
        materials.append(Material(mat.name or f"material{mi}", color))

    parts: list[MeshPart] = []
    for idx in sorted(world):
        node = nodes[idx]
        if node.mesh is None:
            continue
        mesh = doc.meshes[node.mesh]
        skin_matrices = None
        if node.skin is not None:
            skin = doc.skins[node.skin]
            ibm = (data.accessor(skin.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)
                   if skin.inverseBindMatrices is not None else np.tile(np.eye(4), (len(skin.joints), 1, 1)))
            skin_matrices = np.stack([world.get(j, np.eye(4)) @ ibm[k] for k, j in enumerate(skin.joints)])
        for pi, prim in enumerate(mesh.primitives):
            if prim.mode not in (None, 4):
                continue
            attrs = prim.attributes
            if attrs.POSITION is None:
                continue
            pos = data.accessor(attrs.POSITION)[:, :3]
            nrm = data.accessor(attrs.NORMAL)[:, :3] if attrs.NORMAL is not None else None
            uv = data.accessor(attrs.TEXCOORD_0)[:, :2] if attrs.TEXCOORD_0 is not None else None
            faces = (data.accessor(prim.indices).reshape(-1) if prim.indices is not None
                     else np.arange(len(pos)))
            faces = faces[: len(faces) // 3 * 3].reshape(-1, 3)
            if skin_matrices is not None and attrs.JOINTS_0 is not None and attrs.WEIGHTS_0 is not None:
                joints = data.accessor(attrs.JOINTS_0).astype(np.int64)
                weights = data.accessor(attrs.WEIGHTS_0)
                mats = np.einsum("vk,vkij->vij", weights, skin_matrices[joints])
                hom = np.concatenate([pos, np.ones((len(pos), 1))], axis=1)
                pos = np.einsum("vij,vj->vi", mats, hom)[:, :3]
                if nrm is not None:
                    nrm = np.einsum("vij,vj->vi", mats[:, :3, :3], nrm)
            else:
                m = world[idx]
                pos = pos @ m[:3, :3].T + m[:3, 3]
                if nrm is not None:
                    nrm = nrm @ np.linalg.inv(m[:3, :3])
                    if np.linalg.det(m[:3, :3]) < 0:
                        faces = faces[:, ::-1]
            if nrm is not None:
                length = np.linalg.norm(nrm, axis=1, keepdims=True)
                nrm = np.divide(nrm, length, out=np.zeros_like(nrm), where=length > 0)
            name = node.name or mesh.name or f"mesh{node.mesh}"
            if len(mesh.primitives) > 1:
                name = f"{name}_{pi}"
            part_path = parent_path[idx] + (f"/primitive{pi}" if len(mesh.primitives) > 1 else "")
            parts.append(MeshPart(name=name, path=part_path, vertices=pos, faces=faces, uvs=uv, normals=nrm,
                                  material=prim.material if prim.material is not None else -1))

    flavour, head_node = _vrm_info(doc)
    hint = HeadHint(forward=np.array([0.0, 0.0, -1.0 if flavour == "vrm0" else 1.0]))
    if head_node is None:
        for idx in world:
            if (nodes[idx].name or "").strip().lower() in _HEAD_JOINT_NAMES:
                head_node = idx
                break
    if head_node is not None and head_node in world:
        hint.joint_position = world[head_node][:3, 3].copy()
        hint.joint_name = nodes[head_node].name or f"node{head_node}"
    return Character(source=str(path), format=flavour or "gltf", parts=parts, materials=materials,
                     head_hint=hint)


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
    def load(path: Path) -> Character:
        return read_gltf(path)


# ---------------------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------------------
def write_glb(character: Character, path: str | os.PathLike, extras: dict | None = None) -> Path:
    """Write the character as a GLB, one node and mesh per part, world space, atomically."""
    pygltflib = _pygltflib()
    blob = bytearray()
    buffer_views, accessors = [], []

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
        else:
            ctype, atype = 5126, {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4"}[array.shape[1]]
        acc = pygltflib.Accessor(bufferView=len(buffer_views) - 1, componentType=ctype,
                                 count=int(array.shape[0]), type=atype)
        if with_bounds:
            acc.min = array.min(axis=0).tolist()
            acc.max = array.max(axis=0).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    meshes, nodes = [], []
    for part in character.parts:
        attrs = pygltflib.Attributes(POSITION=add(part.vertices.astype(np.float32), 34962, True),
                                     NORMAL=add(part.vertex_normals().astype(np.float32), 34962))
        if part.uvs is not None:
            attrs.TEXCOORD_0 = add(part.uvs.astype(np.float32), 34962)
        indices = add(part.faces.reshape(-1).astype(np.uint32), 34963)
        prim = pygltflib.Primitive(attributes=attrs, indices=indices,
                                   material=part.material if part.material >= 0 else None)
        meshes.append(pygltflib.Mesh(name=part.name, primitives=[prim]))
        nodes.append(pygltflib.Node(name=part.name, mesh=len(meshes) - 1))
    root = pygltflib.Node(name="Character", children=list(range(len(nodes))))
    nodes.append(root)
    mats = [pygltflib.Material(name=m.name, pbrMetallicRoughness=pygltflib.PbrMetallicRoughness(
        baseColorFactor=[*map(float, m.base_color), 1.0], metallicFactor=0.0, roughnessFactor=0.9))
        for m in character.materials]
    doc = pygltflib.GLTF2(
        asset=pygltflib.Asset(version="2.0", generator="kirikomi_assets"),
        scene=0, scenes=[pygltflib.Scene(nodes=[len(nodes) - 1])], nodes=nodes, meshes=meshes,
        materials=mats, accessors=accessors, bufferViews=buffer_views,
        buffers=[pygltflib.Buffer(byteLength=len(blob))],
    )
    if extras:
        doc.asset.extras = json.loads(json.dumps(extras))
    doc.set_binary_blob(bytes(blob))
    with atomic_path(path) as tmp:
        doc.save_binary(str(tmp))
    return Path(path)
