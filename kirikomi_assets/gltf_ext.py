"""The ``KIRIKOMI_hair_highlight`` glTF extension: writing a copy of a glTF/VRM asset that carries the
setup and its masks, and reading it back.

The copy keeps every other part of the file as it was (the JSON is edited as plain JSON, so VRM, MToon
and unknown extensions, extras, skins and animations pass through untouched); new data is appended to
the binary chunk. A ``.gltf`` with external buffers and images is packed into one GLB. Where the hair's
UVs had to be generated, its primitive gets an extra ``TEXCOORD_n`` set: xatlas splits vertices on seams,
so the primitive's vertex attributes are extended (seam copies appended) and its hair triangles
re-indexed; every other triangle and attribute value is unchanged. The extension object is validated
against ``schemas/KIRIKOMI_hair_highlight.schema.json`` before anything is written.
"""

from __future__ import annotations

import base64
import json
import os
import struct
from importlib import resources
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from .errors import InputError
from .files import atomic_path

EXTENSION = "KIRIKOMI_hair_highlight"
SCHEMA_NAME = f"{EXTENSION}.schema.json"
_JSON, _BIN = 0x4E4F534A, 0x004E4942
_DTYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}


def extension_schema() -> dict:
    return json.loads(resources.files("kirikomi_assets.schemas").joinpath(SCHEMA_NAME).read_text())


def validate_extension(data: dict, where: str) -> None:
    import jsonschema

    errors = sorted(jsonschema.Draft202012Validator(extension_schema()).iter_errors(data),
                    key=lambda e: list(e.absolute_path))
    if errors:
        e = errors[0]
        raise InputError(f"{where}: {EXTENSION} '{'/'.join(map(str, e.absolute_path))}': {e.message}")


# ---------------------------------------------------------------------------------------------------
# GLB container
# ---------------------------------------------------------------------------------------------------
def read_container(path: str | os.PathLike) -> tuple[dict, bytearray]:
    """(glTF JSON as a dict, the binary chunk) of a GLB, or of a .gltf packed into one buffer."""
    path = Path(path)
    raw = path.read_bytes()
    if raw[:4] == b"glTF":
        _magic, version, length = struct.unpack_from("<4sII", raw, 0)
        if version != 2 or length > len(raw):
            raise InputError(f"{path}: not a valid GLB 2.0 container")
        offset, doc, blob = 12, None, bytearray()
        while offset + 8 <= length:
            chunk_len, chunk_type = struct.unpack_from("<II", raw, offset)
            chunk = raw[offset + 8: offset + 8 + chunk_len]
            if chunk_type == _JSON:
                doc = json.loads(chunk.decode("utf-8"))
            elif chunk_type == _BIN and not blob:
                blob = bytearray(chunk)
            offset += 8 + chunk_len
        if doc is None:
            raise InputError(f"{path}: GLB without a JSON chunk")
        return doc, blob
    doc = json.loads(raw.decode("utf-8"))
    return _pack(doc, path)


def _resolve_uri(uri: str, base: Path) -> bytes:
    if uri.startswith("data:"):
        return base64.b64decode(uri.split(",", 1)[1])
    file = base.parent / unquote(uri)
    if not file.is_file():
        raise InputError(f"{base}: '{uri}' does not exist")
    return file.read_bytes()


def _pack(doc: dict, path: Path) -> tuple[dict, bytearray]:
    """Move every buffer and image of a .gltf into one binary chunk."""
    blob = bytearray()
    starts = []
    for buf in doc.get("buffers", []):
        while len(blob) % 8:
            blob.append(0)
        starts.append(len(blob))
        blob.extend(_resolve_uri(buf["uri"], path)[: buf["byteLength"]] if "uri" in buf else b"")
    for view in doc.get("bufferViews", []):
        view["byteOffset"] = view.get("byteOffset", 0) + starts[view.get("buffer", 0)]
        view["buffer"] = 0
    doc["buffers"] = [{"byteLength": len(blob)}]
    for image in doc.get("images", []):
        if "uri" in image:
            data = _resolve_uri(image.pop("uri"), path)
            image["bufferView"] = _append_view(doc, blob, data)
            image.setdefault("mimeType", "image/jpeg" if data[:2] == b"\xff\xd8" else "image/png")
    return doc, blob


def _append_view(doc: dict, blob: bytearray, data: bytes, target: int | None = None, stride: int | None = None) -> int:
    while len(blob) % 8:
        blob.append(0)
    view = {"buffer": 0, "byteOffset": len(blob), "byteLength": len(data)}
    if target is not None:
        view["target"] = target
    if stride:
        view["byteStride"] = stride
    blob.extend(data)
    doc.setdefault("bufferViews", []).append(view)
    doc["buffers"][0]["byteLength"] = len(blob)
    return len(doc["bufferViews"]) - 1


def write_container(path: str | os.PathLike, doc: dict, blob: bytes) -> Path:
    text = json.dumps(doc, separators=(",", ":"), ensure_ascii=False).encode("utf-8")
    text += b" " * (-len(text) % 4)
    body = bytes(blob) + b"\0" * (-len(blob) % 4)
    total = 12 + 8 + len(text) + (8 + len(body) if body else 0)
    out = struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<II", len(text), _JSON) + text
    if body:
        out += struct.pack("<II", len(body), _BIN) + body
    with atomic_path(path) as tmp:
        tmp.write_bytes(out)
    return Path(path)


def _read_accessor(doc: dict, blob: bytes, index: int) -> np.ndarray:
    """An accessor's values in their own component type, shape (count, components)."""
    acc = doc["accessors"][index]
    dtype = np.dtype(_DTYPES[acc["componentType"]]).newbyteorder("<")
    ncomp = _SIZES[acc["type"]]
    count = acc["count"]
    out = np.zeros((count, ncomp), dtype=dtype)
    if "bufferView" in acc:
        view = doc["bufferViews"][acc["bufferView"]]
        start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
        elem = dtype.itemsize * ncomp
        stride = view.get("byteStride") or elem
        rows = np.frombuffer(bytes(blob[start:start + stride * (count - 1) + elem]) + b"\0" * (stride - elem),
                             dtype=np.uint8).reshape(count, stride)[:, :elem]
        out = np.ascontiguousarray(rows).view(dtype).reshape(count, ncomp).copy()
    sparse = acc.get("sparse")
    if sparse:
        iv, vv = doc["bufferViews"][sparse["indices"]["bufferView"]], doc["bufferViews"][sparse["values"]["bufferView"]]
        idt = np.dtype(_DTYPES[sparse["indices"]["componentType"]]).newbyteorder("<")
        idx = np.frombuffer(bytes(blob), dtype=idt, count=sparse["count"],
                            offset=iv.get("byteOffset", 0) + sparse["indices"].get("byteOffset", 0))
        vals = np.frombuffer(bytes(blob), dtype=dtype, count=sparse["count"] * ncomp,
                             offset=vv.get("byteOffset", 0) + sparse["values"].get("byteOffset", 0))
        out[idx.astype(np.int64)] = vals.reshape(-1, ncomp)
    return out


def _add_accessor(doc: dict, blob: bytearray, values: np.ndarray, like: dict | None, target: int | None,
                  with_bounds: bool = False) -> int:
    values = np.ascontiguousarray(values)
    ctype = {np.dtype(v).newbyteorder("<"): k for k, v in _DTYPES.items()}[values.dtype.newbyteorder("<")]
    ncomp = values.shape[1] if values.ndim == 2 else 1
    elem = values.dtype.itemsize * ncomp
    # vertex attributes need 4-byte aligned strides (glTF 3.6.2.4)
    stride = (elem + 3) // 4 * 4 if target == 34962 and elem % 4 else None
    data = values.tobytes() if not stride else np.pad(values.reshape(len(values), -1).view(np.uint8),
                                                      ((0, 0), (0, stride - elem))).tobytes()
    acc = {"bufferView": _append_view(doc, blob, data, target, stride), "componentType": ctype,
           "count": int(len(values)), "type": like["type"] if like else {1: "SCALAR", 2: "VEC2", 3: "VEC3",
                                                                         4: "VEC4"}[ncomp]}
    if like and like.get("normalized"):
        acc["normalized"] = True
    if with_bounds:
        acc["min"] = values.reshape(len(values), -1).min(axis=0).tolist()
        acc["max"] = values.reshape(len(values), -1).max(axis=0).tolist()
    doc["accessors"].append(acc)
    return len(doc["accessors"]) - 1


# ---------------------------------------------------------------------------------------------------
# writing the extension
# ---------------------------------------------------------------------------------------------------
def _free_black_uv(mask: np.ndarray) -> tuple[float, float]:
    """The centre of a black texel of ``mask`` (H, W) for vertices that must never get the band."""
    ys, xs = np.nonzero(mask <= 0)
    if len(ys) == 0:
        return (0.0, 0.0)
    h, w = mask.shape
    return ((xs[0] + 0.5) / w, (ys[0] + 0.5) / h)


def _add_generated_uvs(doc: dict, blob: bytearray, part, target, mask: np.ndarray) -> int:
    """Extend ``part``'s source primitive with the unwrap's seam copies and a new TEXCOORD set; returns n."""
    mesh_i, prim_i = part.gltf_primitive
    prim = doc["meshes"][mesh_i]["primitives"][prim_i]
    attrs = prim["attributes"]
    n_old = doc["accessors"][attrs["POSITION"]]["count"]
    vmapping = part.unwrap_vmapping
    for name in list(attrs):
        old = _read_accessor(doc, blob, attrs[name])
        attrs[name] = _add_accessor(doc, blob, np.concatenate([old, old[vmapping]]), doc["accessors"][attrs[name]],
                                    34962, with_bounds=name == "POSITION")
    for morph in prim.get("targets", []):
        for name in list(morph):
            old = _read_accessor(doc, blob, morph[name])
            morph[name] = _add_accessor(doc, blob, np.concatenate([old, old[vmapping]]),
                                        doc["accessors"][morph[name]], 34962, with_bounds=name == "POSITION")
    k = 0
    while f"TEXCOORD_{k}" in attrs:
        k += 1
    uv = np.empty((n_old + len(vmapping), 2), np.float32)
    uv[:n_old] = _free_black_uv(mask)  # the rest of the primitive samples a black texel
    uv[n_old:] = target.uvs
    attrs[f"TEXCOORD_{k}"] = _add_accessor(doc, blob, uv, None, 34962)
    if "indices" in prim:
        tris = _read_accessor(doc, blob, prim["indices"]).reshape(-1).astype(np.int64)
    else:
        tris = np.arange(n_old, dtype=np.int64)
    tris = tris[: len(tris) // 3 * 3].reshape(-1, 3)
    tris[part.triangle_ids()] = n_old + part.faces
    prim["indices"] = _add_accessor(doc, blob, tris.reshape(-1, 1).astype(np.uint32), None, 34963)
    return k


def extension_object(character, setup, hair_refs: list[dict]) -> dict:
    params = setup.params.to_dict()
    effects = params.pop("effects")
    head = {"up": setup.frame.up.tolist(), "forward": setup.frame.forward.tolist()}
    if character.head_hint.joint_node >= 0:
        head["node"] = int(character.head_hint.joint_node)
    return {"version": 1, "sphere": {"center": setup.sphere.center.tolist(), "radius": setup.sphere.radius},
            "head": head, "world_up": setup.world_up.tolist(), "parameters": params, "effects": effects,
            "hair": hair_refs}


def write_gltf_with_highlight(character, setup, out_path: str | os.PathLike, mask_png: dict[str, bytes],
                              bake: dict | None = None) -> Path:
    """Write a GLB copy of ``character.source`` with the extension and its masks.

    Args:
        mask_png: ``HairTarget.mask_file`` -> PNG bytes of that mask.
        bake: optional ``{"views": [...], "png": {mask_file: [PNG bytes per view]}}`` to embed baked
            textures (one texture per view per hair mask, in view order).
    """
    source = Path(character.source)
    doc, blob = read_container(source)
    doc.setdefault("accessors", [])
    doc.setdefault("buffers", [{"byteLength": 0}])
    if not doc["buffers"]:
        doc["buffers"] = [{"byteLength": 0}]
    textures: dict[str, int] = {}
    sampler = None
    refs = []
    for target in setup.hair:
        part = character.part(target.part)
        if part.gltf_primitive is None:
            raise InputError(f"{source}: hair mesh '{part.name}' has no glTF primitive to attach to")
        if target.mask_file not in textures:
            if sampler is None:
                doc.setdefault("samplers", []).append({"magFilter": 9729, "minFilter": 9729, "wrapS": 10497,
                                                       "wrapT": 10497})
                sampler = len(doc["samplers"]) - 1
            view = _append_view(doc, blob, mask_png[target.mask_file])
            doc.setdefault("images", []).append({"bufferView": view, "mimeType": "image/png",
                                                 "name": f"kirikomi mask {target.mask_file}"})
            doc.setdefault("textures", []).append({"source": len(doc["images"]) - 1, "sampler": sampler})
            textures[target.mask_file] = len(doc["textures"]) - 1
        tex_coord = _add_generated_uvs(doc, blob, part, target, target.mask) if target.uv_source == "xatlas" else 0
        ref = {"mesh": part.gltf_primitive[0], "primitive": part.gltf_primitive[1],
               "mask": {"index": textures[target.mask_file], "texCoord": tex_coord},
               "uv_source": target.uv_source, "name": part.name}
        if bake:
            key = f"bake:{target.mask_file}"
            if key not in textures:
                first = len(doc.get("textures", []))
                for k, png in enumerate(bake["png"][target.mask_file]):
                    view = _append_view(doc, blob, png)
                    doc.setdefault("images", []).append({"bufferView": view, "mimeType": "image/png",
                                                         "name": f"kirikomi bake {bake['views'][k]['name']}"})
                    doc.setdefault("textures", []).append({"source": len(doc["images"]) - 1, "sampler": sampler})
                textures[key] = first
            n = len(bake["views"])
            ref["bake"] = [{"index": textures[key] + k, "texCoord": tex_coord} for k in range(n)]
        refs.append(ref)
    ext = extension_object(character, setup, refs)
    if bake:
        ext["bake"] = {"alpha": "straight", "views": [{"name": v["name"], "yaw": v["yaw"], "pitch": v["pitch"]}
                                                      for v in bake["views"]],
                       "distance": bake["views"][0]["distance"], "fov_y": bake["views"][0]["fov_y"]}
    validate_extension(ext, str(out_path))
    doc.setdefault("extensions", {})[EXTENSION] = ext
    used = doc.setdefault("extensionsUsed", [])
    if EXTENSION not in used:
        used.append(EXTENSION)
    return write_container(out_path, doc, blob)


def read_highlight_extension(path: str | os.PathLike) -> dict:
    """The extension object of a written file, schema-checked."""
    doc, _ = read_container(path)
    ext = (doc.get("extensions") or {}).get(EXTENSION)
    if ext is None:
        raise InputError(f"{path}: has no {EXTENSION} extension")
    validate_extension(ext, str(path))
    return ext
