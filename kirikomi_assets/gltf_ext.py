"""The ``KIRIKOMI_hair_highlight`` glTF extension: writing a copy of a glTF/VRM asset that carries the
setup and its masks, and reading it back.

The source is read by the one glTF reader (:class:`kirikomi_assets.io.gltf.GltfDocument`, which checks
every field and reads only inside the asset's folder). The copy keeps every other part of the file as it
was (the JSON is edited as plain JSON, so VRM, MToon and unknown extensions, extras, skins and animations
pass through untouched); new data is appended to the binary chunk. A ``.gltf`` with external buffers and
images is packed into one GLB. Where the hair's UVs had to be generated, its primitive gets an extra
``TEXCOORD_n`` set: xatlas splits vertices on seams, so the primitive's vertex attributes are extended
(seam copies appended) and its hair triangles re-indexed; every other triangle and attribute value is
unchanged. Accessors and buffer views that the edit leaves unreferenced (the primitive's old attributes
and indices) are removed, the references renumbered and their bytes cut out of the binary chunk, so the
output holds nothing unused beyond what the extension itself references (:func:`compact`). The extension
object is validated against ``schemas/KIRIKOMI_hair_highlight.schema.json`` before anything is written.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

from .errors import InputError
from .files import atomic_path
from .geometry import finite_bounds
from .io.gltf import COMPONENT_DTYPES, GltfDocument, append_view, pack_glb, triangle_list

EXTENSION = "KIRIKOMI_hair_highlight"
SCHEMA_NAME = f"{EXTENSION}.schema.json"


def extension_schema() -> dict:
    from .package_files import read_schema_text

    return json.loads(read_schema_text(SCHEMA_NAME))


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
    """(glTF JSON as a dict, one binary chunk) of a GLB or .gltf, every buffer and image packed into the chunk."""
    return GltfDocument.read(path).packed()


def read_accessor(doc: dict, blob: bytes | bytearray, index: int, where: str = "<memory>") -> np.ndarray:
    """An accessor of a packed (doc, blob) pair in its own component type, shape (count, components)."""
    return GltfDocument(Path(where), doc, blob).accessor(index)  # a fresh one: the edit renumbers views


def write_container(path: str | os.PathLike, doc: dict, blob: bytes) -> Path:
    text = json.dumps(doc, separators=(",", ":"), ensure_ascii=False, allow_nan=False)
    try:
        encoded = text.encode("utf-8")
    except UnicodeEncodeError:  # a lone surrogate from the source: kept as the JSON escape it came as
        encoded = json.dumps(doc, separators=(",", ":"), ensure_ascii=True, allow_nan=False).encode("ascii")
    out = pack_glb(encoded, blob)
    with atomic_path(path) as tmp:
        tmp.write_bytes(out)
    return Path(path)


# ---------------------------------------------------------------------------------------------------
# compaction: nothing the edit leaves unreferenced stays in the file
# ---------------------------------------------------------------------------------------------------
def _slot_collector(doc: dict, source: str, array: str):
    """(the document, the slots found so far, ``add(container, key, where)``): ``add`` checks that
    ``container[key]``, when present, indexes ``array`` (naming ``where`` in ``source`` when it does not) and keeps
    the slot."""
    data = GltfDocument(Path(source), doc)
    slots: list[tuple[dict, str]] = []

    def add(container: dict, key: str, where: str) -> None:
        if container.get(key) is not None:
            data.ref(container, key, array, where)
            slots.append((container, key))

    return data, slots, add


def _accessor_slots(doc: dict, source: str = "<memory>") -> list[tuple[dict, str]]:
    """Every (container, key) in the JSON that holds an accessor index, as far as core glTF and the
    extensions kirikomi knows define them.

    The edit renumbers every one of them, so each is checked to be an index into ``accessors`` (and every
    container on the way to be of its type): a malformed one, which the loader never read (a morph target, an
    instancing attribute), is refused naming its field (``source`` names the file) before anything is written.
    """
    data, slots, add = _slot_collector(doc, source, "accessors")
    for m in range(len(data.array("meshes"))):
        for p, prim in enumerate(data.objects(data.item("meshes", m), "primitives", f"meshes[{m}]")):
            where = f"meshes[{m}].primitives[{p}]"
            attrs = data.obj(prim, "attributes", where)
            for key in attrs:
                add(attrs, key, f"{where}.attributes")
            add(prim, "indices", where)
            for k, target in enumerate(data.objects(prim, "targets", where)):
                for key in target:
                    add(target, key, f"{where}.targets[{k}]")
    for s in range(len(data.array("skins"))):
        add(data.item("skins", s), "inverseBindMatrices", f"skins[{s}]")
    for a in range(len(data.array("animations"))):
        for s, sampler in enumerate(data.objects(data.item("animations", a), "samplers", f"animations[{a}]")):
            for key in ("input", "output"):
                add(sampler, key, f"animations[{a}].samplers[{s}]")
    for n in range(len(data.array("nodes"))):
        where = f"nodes[{n}].extensions"
        instancing = data.obj(data.obj(data.item("nodes", n), "extensions", f"nodes[{n}]"), "EXT_mesh_gpu_instancing",
                              where)
        attrs = data.obj(instancing, "attributes", f"{where}.EXT_mesh_gpu_instancing")
        for key in attrs:
            add(attrs, key, f"{where}.EXT_mesh_gpu_instancing.attributes")
    return slots


def _view_slots(doc: dict, source: str = "<memory>") -> list[tuple[dict, str]]:
    """Every (container, key) that holds a buffer view index, each checked as :func:`_accessor_slots` checks."""
    data, slots, add = _slot_collector(doc, source, "bufferViews")
    for a in range(len(data.array("accessors"))):
        acc = data.item("accessors", a)
        add(acc, "bufferView", f"accessors[{a}]")
        sparse = data.obj(acc, "sparse", f"accessors[{a}]")
        for part in ("indices", "values"):
            add(data.obj(sparse, part, f"accessors[{a}].sparse"), "bufferView", f"accessors[{a}].sparse.{part}")
    for i in range(len(data.array("images"))):
        add(data.item("images", i), "bufferView", f"images[{i}]")
    return slots


def _referenced(slots) -> set[int]:
    return {c[k] for c, k in slots}


def _drop(doc: dict, key: str, remove: set[int], slots) -> None:
    """Delete ``doc[key][i]`` for i in ``remove`` and renumber every reference in ``slots``."""
    if not remove:
        return
    items = doc[key]
    new_index, kept = {}, []
    for i, item in enumerate(items):
        if i not in remove:
            new_index[i] = len(kept)
            kept.append(item)
    doc[key] = kept
    for container, k in slots:
        container[k] = new_index[container[k]]


def _merged(ranges: list[tuple[int, int]]) -> list[tuple[int, int]]:
    out: list[tuple[int, int]] = []
    for start, end in sorted(ranges):
        if out and start <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], end))
        elif end > start:
            out.append((start, end))
    return out


def _dead_ranges(dead: list[tuple[int, int]], kept: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """Byte ranges of ``dead`` that no ``kept`` range overlaps, each shortened to a multiple of 16 bytes."""
    pieces = []
    kept = _merged(kept)
    for start, end in _merged(dead):
        for ks, ke in kept:
            if ke <= start or ks >= end:
                continue
            if ks > start:
                pieces.append((start, ks))
            start = max(start, ke)
        if end > start:
            pieces.append((start, end))
    return [(s, s + (e - s) // 16 * 16) for s, e in _merged(pieces) if e - s >= 16]


def compact(doc: dict, blob: bytearray, accessors_before: set[int], views_before: set[int],
            n_accessors: int, n_views: int) -> bytearray:
    """Remove the accessors and buffer views an edit left unreferenced, and their bytes.

    Only what the edit orphaned goes: objects that were referenced before it (``*_before``) or that it added
    (index ``>= n_*``, the counts before it) and are referenced by nothing now. Objects the source itself
    left unused stay, so the output has no more unused objects than its source. Bytes are cut out of the
    binary chunk in multiples of 16 (every later view keeps its alignment) where no kept view covers them.

    Returns the compacted binary chunk (``doc`` is edited in place).
    """
    acc_slots = _accessor_slots(doc)
    used = _referenced(acc_slots)
    added = set(range(n_accessors, len(doc.get("accessors", []))))
    _drop(doc, "accessors", ((accessors_before | added) - used), acc_slots)
    view_slots = _view_slots(doc)
    used = _referenced(view_slots)
    added = set(range(n_views, len(doc.get("bufferViews", []))))
    gone = (views_before | added) - used
    views = doc.get("bufferViews", [])
    kept = [(v.get("byteOffset", 0), v.get("byteOffset", 0) + v["byteLength"]) for i, v in enumerate(views)
            if i not in gone]
    dead = sorted((views[i].get("byteOffset", 0), views[i].get("byteOffset", 0) + views[i]["byteLength"])
                  for i in gone)
    _drop(doc, "bufferViews", gone, view_slots)
    cuts = _dead_ranges(dead, kept)
    if not cuts:
        return blob
    out = bytearray()
    position = 0
    for s, e in cuts:
        out += blob[position:s]
        position = e
    out += blob[position:]

    def moved(offset: int) -> int:
        return offset - sum(e - s for s, e in cuts if e <= offset)

    for view in doc.get("bufferViews", []):
        view["byteOffset"] = moved(view.get("byteOffset", 0))
    doc["buffers"][0]["byteLength"] = len(out)
    return out


def _add_accessor(doc: dict, blob: bytearray, values: np.ndarray, like: dict | None, target: int | None,
                  with_bounds: bool = False) -> int:
    values = np.ascontiguousarray(values)
    ctype = {np.dtype(v).newbyteorder("<"): k for k, v in COMPONENT_DTYPES.items()}[values.dtype.newbyteorder("<")]
    ncomp = values.shape[1] if values.ndim == 2 else 1
    elem = values.dtype.itemsize * ncomp
    # vertex attributes need 4-byte aligned strides (glTF 3.6.2.4)
    stride = (elem + 3) // 4 * 4 if target == 34962 and elem % 4 else None
    data = values.tobytes() if not stride else np.pad(values.reshape(len(values), -1).view(np.uint8),
                                                      ((0, 0), (0, stride - elem))).tobytes()
    acc = {"bufferView": append_view(doc, blob, data, target, stride), "componentType": ctype,
           "count": int(len(values)), "type": like["type"] if like else {1: "SCALAR", 2: "VEC2", 3: "VEC3",
                                                                         4: "VEC4"}[ncomp]}
    if like and like.get("normalized"):
        acc["normalized"] = True
    if with_bounds:
        lo, hi = finite_bounds(values)  # a source's unused vertex may hold NaN (kept as it was): JSON cannot
        acc["min"], acc["max"] = lo.tolist(), hi.tolist()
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


def _own_uv_set(part):
    """``part`` (a subset of its glTF primitive, on the primitive's own UVs) as an 'unwrap' onto copies of the
    vertices its triangles use: ``unwrap_vmapping`` (the source vertex of each copy), ``faces`` into the copies,
    ``uvs`` at the copies (image convention), and its ``triangle_ids`` in the primitive."""
    from types import SimpleNamespace

    used, faces = np.unique(part.faces, return_inverse=True)
    return SimpleNamespace(gltf_primitive=part.gltf_primitive, unwrap_vmapping=used,
                           faces=faces.reshape(-1, 3), uvs=part.uvs[used], triangle_ids=part.triangle_ids)


def _add_generated_uvs(doc: dict, blob: bytearray, part, target, mask: np.ndarray) -> int:
    """Extend ``part``'s source primitive with copies of the vertices ``part.unwrap_vmapping`` names and a new
    TEXCOORD set holding ``target.uvs`` (or ``part.uvs``) at the copies and a black mask texel everywhere else;
    the part's triangles are re-indexed onto the copies. Returns the new set's number n (``TEXCOORD_n``)."""
    mesh_i, prim_i = part.gltf_primitive
    prim = doc["meshes"][mesh_i]["primitives"][prim_i]
    attrs = prim["attributes"]
    n_old = doc["accessors"][attrs["POSITION"]]["count"]
    vmapping = part.unwrap_vmapping
    for name in list(attrs):
        old = read_accessor(doc, blob, attrs[name])
        attrs[name] = _add_accessor(doc, blob, np.concatenate([old, old[vmapping]]), doc["accessors"][attrs[name]],
                                    34962, with_bounds=name == "POSITION")
    for morph in prim.get("targets") or []:
        for name in list(morph):
            old = read_accessor(doc, blob, morph[name])
            morph[name] = _add_accessor(doc, blob, np.concatenate([old, old[vmapping]]),
                                        doc["accessors"][morph[name]], 34962, with_bounds=name == "POSITION")
    k = 0
    while f"TEXCOORD_{k}" in attrs:
        k += 1
    uv = np.empty((n_old + len(vmapping), 2), np.float32)
    uv[:n_old] = _free_black_uv(mask)  # the rest of the primitive samples a black texel
    uv[n_old:] = target.uvs if target.uv_source == "xatlas" else part.uvs
    attrs[f"TEXCOORD_{k}"] = _add_accessor(doc, blob, uv, None, 34962)
    if prim.get("indices") is not None:
        tris = read_accessor(doc, blob, prim["indices"]).reshape(-1).astype(np.int64)
    else:
        tris = np.arange(n_old, dtype=np.int64)
    tris = triangle_list(tris, prim.get("mode", 4))
    tris[part.triangle_ids()] = n_old + part.faces
    prim["indices"] = _add_accessor(doc, blob, tris.reshape(-1, 1).astype(np.uint32), None, 34963)
    prim["mode"] = 4  # a strip or fan is rewritten as the triangle list it drew, with the hair re-indexed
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


def _check_appendable(doc: dict, source: Path) -> None:
    """Refuse a file whose arrays the edit appends to (samplers, images, textures, extensionsUsed) are not
    arrays of their items."""
    data = GltfDocument(source, doc)
    for key in ("samplers", "images", "textures"):
        for k in range(len(data.array(key))):
            data.item(key, k)
    used = data.array("extensionsUsed")
    if not all(isinstance(name, str) for name in used):
        raise data.fail("extensionsUsed", "must be an array of extension names")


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
    if not doc.get("buffers"):
        doc["buffers"] = [{"byteLength": 0}]
    # what the edit walks, renumbers or appends to is checked first: a malformed file is refused, not half-edited
    before = (_referenced(_accessor_slots(doc, str(source))), _referenced(_view_slots(doc, str(source))),
              len(doc["accessors"]), len(doc.get("bufferViews", [])))
    _check_appendable(doc, source)
    textures: dict[str, int] = {}
    sampler = None
    refs = []

    def triangles_of(p) -> tuple:  # which primitive and which of its triangles: equal for instances of a mesh
        return p.gltf_primitive, hashlib.blake2b(np.asarray(p.triangle_ids(), np.int64).tobytes()).digest()

    # a mesh that several nodes instance is one primitive: its UV set is added once, by its first instance, and
    # the others refer to it (adding it per instance copied the grown accessors each time: 100 instances of
    # a 15k-triangle hair made an 8 GB buffer)
    first_ref: dict[tuple, dict] = {}
    first_mask: dict[tuple, str] = {}
    warned: set[tuple] = set()
    for target in setup.hair:
        part = character.part(target.part)
        if part.gltf_primitive is None:
            raise InputError(f"{source}: hair mesh '{part.name}' has no glTF primitive to attach to")
        instance = triangles_of(part)
        if instance in first_ref:
            first = first_ref[instance]
            if first_mask[instance] != target.mask_file and instance not in warned:  # one primitive, one mask
                import warnings

                from .errors import KirikomiWarning

                warned.add(instance)
                warnings.warn(f"{source}: hair '{part.name}' (and any other instance) instances the mesh of "
                              f"'{first['name']}', so the glTF copy gives it that one's mask "
                              f"({first_mask[instance]}), not its own ({target.mask_file}); the USD layer keeps "
                              "each", KirikomiWarning, stacklevel=2)
            refs.append({**first, "name": part.name})
            continue
        if target.mask_file not in textures:
            if sampler is None:
                doc.setdefault("samplers", []).append({"magFilter": 9729, "minFilter": 9729, "wrapS": 10497,
                                                       "wrapT": 10497})
                sampler = len(doc["samplers"]) - 1
            view = append_view(doc, blob, mask_png[target.mask_file])
            doc.setdefault("images", []).append({"bufferView": view, "mimeType": "image/png",
                                                 "name": f"kirikomi mask {target.mask_file}"})
            doc.setdefault("textures", []).append({"source": len(doc["images"]) - 1, "sampler": sampler})
            textures[target.mask_file] = len(doc["textures"]) - 1
        if target.uv_source == "xatlas":
            tex_coord = _add_generated_uvs(doc, blob, part, target, target.mask)
        elif any(p is not part and p.gltf_primitive == part.gltf_primitive and triangles_of(p) != instance
                 for p in character.parts):
            # hair split out of a shared primitive (hair inside the face material): the primitive's own UVs
            # would let its other triangles sample white mask texels wherever their UVs meet the hair's (a
            # shared colour swatch, the mask's dilation), so the hair gets a TEXCOORD set of its own and the
            # rest of the primitive a black texel, as for generated UVs
            tex_coord = _add_generated_uvs(doc, blob, _own_uv_set(part), target, target.mask)
        else:
            tex_coord = 0
        ref = {"mesh": part.gltf_primitive[0], "primitive": part.gltf_primitive[1],
               "mask": {"index": textures[target.mask_file], "texCoord": tex_coord},
               "uv_source": target.uv_source, "name": part.name}
        if bake:
            key = f"bake:{target.mask_file}"
            if key not in textures:
                first = len(doc.get("textures", []))
                for k, png in enumerate(bake["png"][target.mask_file]):
                    view = append_view(doc, blob, png)
                    doc.setdefault("images", []).append({"bufferView": view, "mimeType": "image/png",
                                                         "name": f"kirikomi bake {bake['views'][k]['name']}"})
                    doc.setdefault("textures", []).append({"source": len(doc["images"]) - 1, "sampler": sampler})
                textures[key] = first
            n = len(bake["views"])
            ref["bake"] = [{"index": textures[key] + k, "texCoord": tex_coord} for k in range(n)]
        refs.append(ref)
        first_ref[instance], first_mask[instance] = ref, target.mask_file
    ext = extension_object(character, setup, refs)
    if bake:
        ext["bake"] = {"alpha": "straight", "views": [{"name": v["name"], "yaw": v["yaw"], "pitch": v["pitch"]}
                                                      for v in bake["views"]],
                       "distance": bake["views"][0]["distance"], "fov_y": bake["views"][0]["fov_y"]}
    validate_extension(ext, str(out_path))
    blob = compact(doc, blob, *before)
    if not isinstance(doc.get("extensions"), dict):
        doc["extensions"] = {}
    doc["extensions"][EXTENSION] = ext
    used = doc.setdefault("extensionsUsed", [])
    if EXTENSION not in used:
        used.append(EXTENSION)
    return write_container(out_path, doc, blob)


def read_highlight_extension(path: str | os.PathLike) -> dict:
    """The extension object of a written file, schema-checked."""
    doc = GltfDocument.read(path).doc
    ext = doc.get("extensions") if isinstance(doc.get("extensions"), dict) else {}
    ext = ext.get(EXTENSION)
    if ext is None:
        raise InputError(f"{path}: has no {EXTENSION} extension")
    validate_extension(ext, str(path))
    return ext
