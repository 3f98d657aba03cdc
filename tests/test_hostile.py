"""Hostile and broken inputs: every one a clean exit 2 naming the file and the field, nothing read outside
the asset's folder, nothing written outside -o, no input touched, no half-written or stale output.

Each class of the issue is reproduced from valid fixtures (structural mutations of their JSON, chunks and
text), through the command line in-process (a traceback is an exception escaping ``main``; a hang trips a
time bound). The random structural fuzz is ``tests/test_fuzz.py``.
"""

from __future__ import annotations

import base64
import json
import os
import re
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from .conftest import FIXTURES
from .hostile import cli, glb_bytes, png_bytes, read_glb, snapshot, write_glb, write_gltf

DEMO = FIXTURES / "demo_small.glb"
ANIMATED = FIXTURES / "variants" / "animated.glb"
VRM0 = FIXTURES / "variants" / "vrm0.vrm"
DEMO_USDA = FIXTURES / "demo_small.usda"
SMALL = ("--size", "16", "--views", "front", "--mask-size", "32", "-q")


def refused(code: int, err: str, *needles: str) -> None:
    assert code == 2, f"exit {code}, expected 2; stderr: {err[-800:]}"
    for needle in needles:
        assert needle in err, f"'{needle}' not in: {err[-800:]}"


# ---------------------------------------------------------------------------------------------------
# glTF structure: indices, counts, types, strides, sparse, base64, transforms
# ---------------------------------------------------------------------------------------------------
def _set(path, value):
    """A mutation setting ``doc[path...] = value`` (a list of keys and indices)."""
    def mutate(doc, blob):
        obj = doc
        for key in path[:-1]:
            obj = obj[key]
        obj[path[-1]] = value
        return doc, blob
    return mutate


def _delete(path):
    def mutate(doc, blob):
        obj = doc
        for key in path[:-1]:
            obj = obj[key]
        del obj[path[-1]]
        return doc, blob
    return mutate


def _sparse(count, index_type=5125, values_count=None):
    """Accessor 6 (hair POSITION) gets a sparse block of ``count`` entries backed by a few bytes only."""
    def mutate(doc, blob):
        doc["bufferViews"].append({"buffer": 0, "byteOffset": 0, "byteLength": 64})
        view = len(doc["bufferViews"]) - 1
        doc["accessors"][6]["sparse"] = {"count": count, "indices": {"bufferView": view, "componentType": index_type},
                                         "values": {"bufferView": view}}
        return doc, blob
    return mutate


def _huge_index(doc, blob):
    blob = bytearray(blob)
    view = doc["bufferViews"][doc["accessors"][9]["bufferView"]]
    struct.pack_into("<I", blob, view["byteOffset"], 10**8)  # the first hair triangle names vertex 1e8
    return doc, bytes(blob)


def _data_uri_buffer(uri):
    def mutate(doc, blob):
        doc["buffers"] = [{"uri": uri, "byteLength": len(blob)}]
        return doc, b""
    return mutate


GLTF_CASES = [
    # id, mutation, needle the message must hold (None: 0 or 2 both fine, as long as it is clean)
    ("componentType", _set(["accessors", 0, "componentType"], 9999), "accessors[0].componentType"),
    ("componentType-float", _set(["accessors", 0, "componentType"], 5126.5), "accessors[0].componentType"),
    ("type", _set(["accessors", 0, "type"], "VEC7"), "accessors[0].type"),
    ("type-matrix-position", _set(["accessors", 0, "type"], "MAT4"), "accessors[0]"),
    ("count-negative", _set(["accessors", 0, "count"], -1), "accessors[0].count"),
    ("count-huge", _set(["accessors", 0, "count"], 10**12), "accessors[0].count"),
    ("count-string", _set(["accessors", 0, "count"], "360"), "accessors[0].count"),
    ("count-float", _set(["accessors", 0, "count"], 3.5), "accessors[0].count"),
    ("count-bool", _set(["accessors", 0, "count"], True), "accessors[0].count"),
    ("count-no-view-huge", _delete(["accessors", 0, "bufferView"]), None),
    ("count-no-view-10e9", lambda d, b: (_set(["accessors", 0, "count"], 10**9)(*_delete(["accessors", 0,
                                                                                 "bufferView"])(d, b))),
     "accessors[0].count"),
    ("accessor-byteOffset", _set(["accessors", 0, "byteOffset"], 10**9), "accessors[0]"),
    ("accessor-byteOffset-negative", _set(["accessors", 0, "byteOffset"], -8), "accessors[0].byteOffset"),
    ("bufferView-index", _set(["accessors", 0, "bufferView"], 999), "accessors[0].bufferView"),
    ("bufferView-negative", _set(["accessors", 0, "bufferView"], -1), "accessors[0].bufferView"),
    ("buffer-index", _set(["bufferViews", 0, "buffer"], 5), "bufferViews[0].buffer"),
    ("view-byteLength", _set(["bufferViews", 0, "byteLength"], 10**10), "bufferViews[0]"),
    ("view-byteOffset", _set(["bufferViews", 0, "byteOffset"], 10**9), "bufferViews[0]"),
    ("byteStride-small", _set(["bufferViews", 0, "byteStride"], 2), "bufferViews[0].byteStride"),
    ("byteStride-odd", _set(["bufferViews", 0, "byteStride"], 13), "bufferViews[0].byteStride"),
    ("byteStride-huge", _set(["bufferViews", 0, "byteStride"], 4096), "bufferViews[0].byteStride"),
    ("byteStride-zero", _set(["bufferViews", 0, "byteStride"], 0), "bufferViews[0].byteStride"),
    ("indices-out-of-range", _huge_index, "meshes[2].primitives[0].indices"),
    ("indices-float", _set(["accessors", 9, "componentType"], 5126), "meshes[2].primitives[0].indices"),
    ("indices-vec3", _set(["accessors", 9, "type"], "VEC3"), "meshes[2].primitives[0].indices"),
    ("position-vec2", _set(["accessors", 6, "type"], "VEC2"), "meshes[2].primitives[0].attributes.POSITION"),
    ("position-index", _set(["meshes", 2, "primitives", 0, "attributes", "POSITION"], 77),
     "meshes[2].primitives[0].attributes.POSITION"),
    ("attributes-list", _set(["meshes", 2, "primitives", 0, "attributes"], [1, 2]),
     "meshes[2].primitives[0].attributes"),
    ("primitives-dict", _set(["meshes", 2, "primitives"], {"a": 1}), "meshes[2].primitives"),
    ("mode-string", _set(["meshes", 2, "primitives", 0, "mode"], "TRIANGLES"), "meshes[2].primitives[0].mode"),
    ("material-index", _set(["meshes", 2, "primitives", 0, "material"], 99), "meshes[2].primitives[0].material"),
    ("node-mesh", _set(["nodes", 0, "mesh"], 99), "nodes[0].mesh"),
    ("node-children", _set(["nodes", 4, "children"], [0, 1, 99]), "nodes[4].children"),
    ("node-cycle", _set(["nodes", 0, "children"], [4]), "nodes[0]"),
    ("node-self-child", _set(["nodes", 4, "children"], [4]), "nodes[4]"),
    ("node-two-parents", _set(["nodes", 0, "children"], [1]), "nodes[1]"),
    ("scene-index", _set(["scene"], 5), "scene"),
    ("scene-nodes", _set(["scenes", 0, "nodes"], [99]), "scenes[0].nodes"),
    ("scenes-not-list", _set(["scenes"], {"nodes": [4]}), "scenes"),
    ("nodes-not-list", _set(["nodes"], "x"), "nodes"),
    ("node-not-object", _set(["nodes", 0], 7), "nodes[0]"),
    ("rotation-3", _set(["nodes", 4, "rotation"], [0, 0, 0]), "nodes[4].rotation"),
    ("rotation-zero", _set(["nodes", 4, "rotation"], [0, 0, 0, 0]), "nodes[4].rotation"),
    ("rotation-strings", _set(["nodes", 4, "rotation"], ["a", 0, 0, 1]), "nodes[4].rotation"),
    ("translation-5", _set(["nodes", 4, "translation"], [0, 0, 0, 0, 0]), "nodes[4].translation"),
    ("matrix-15", _set(["nodes", 4, "matrix"], [1] * 15), "nodes[4].matrix"),
    ("matrix-singular", _set(["nodes", 4, "matrix"], [0] * 16), None),
    ("scale-zero", _set(["nodes", 3, "scale"], [0, 0, 0]), None),
    ("scale-zero-all", _set(["nodes", 4, "scale"], [0, 0, 0]), None),
    ("scale-huge", _set(["nodes", 4, "scale"], [1e300, 1e300, 1e300]), None),
    ("scale-negative", _set(["nodes", 4, "scale"], [-1, 1, 1]), None),
    ("translation-huge", _set(["nodes", 4, "translation"], [1e308, 1e308, 1e308]), None),
    ("sparse-beyond-data", _sparse(100000), "accessors[6].sparse"),
    ("sparse-negative", _sparse(-3), "accessors[6].sparse.count"),
    ("sparse-index-type", _sparse(2, index_type=5126), "accessors[6].sparse.indices.componentType"),
    ("sparse-indices-out-of-range", _sparse(16, index_type=5121), None),
    ("base64-bad", _data_uri_buffer("data:application/octet-stream;base64,@@@not base64@@@"), "buffers[0].uri"),
    ("base64-no-comma", _data_uri_buffer("data:application/octet-stream;base64"), "buffers[0].uri"),
    ("base64-short", _data_uri_buffer("data:application/octet-stream;base64,AAAA"), "buffers[0]"),
    ("buffer-uri-scheme", _data_uri_buffer("http://127.0.0.1:9/x.bin"), "http://127.0.0.1:9/x.bin"),
    ("buffer-uri-file-scheme", _data_uri_buffer("file:///etc/hostname"), "file:///etc/hostname"),
    ("buffer-byteLength-negative", _set(["buffers", 0, "byteLength"], -5), "buffers[0].byteLength"),
    ("buffer-byteLength-huge", _set(["buffers", 0, "byteLength"], 10**15), "buffers[0].byteLength"),
    ("buffers-missing", _delete(["buffers"]), "bufferViews[0].buffer"),
    ("asset-missing", _delete(["asset"]), "asset"),
    ("asset-version", _set(["asset", "version"], "1.0"), "asset.version"),
    ("texture-index", lambda d, b: (_set(["materials", 2, "pbrMetallicRoughness", "baseColorTexture"],
                                         {"index": 42})(d, b)), "materials[2].pbrMetallicRoughness"),
    ("baseColorFactor-short", _set(["materials", 2, "pbrMetallicRoughness", "baseColorFactor"], [0.1]),
     "materials[2].pbrMetallicRoughness.baseColorFactor"),
    ("required-draco", lambda d, b: (_set(["extensionsRequired"], ["KHR_draco_mesh_compression"])(d, b)),
     "KHR_draco_mesh_compression"),
    ("extensions-not-object", _set(["extensions"], [1, 2]), None),
    # the spec forbids normalized 32-bit integers: there is no divisor to scale them by
    ("normalized-uint32", lambda d, b: _set(["accessors", 6, "normalized"], True)(
        *_set(["accessors", 6, "componentType"], 5125)(d, b)), "accessors[6].normalized"),
]


def _mutated_demo(tmp_path, mutate):
    """The demo GLB changed by ``mutate(doc, blob)``, written as ``in/asset.glb``; (its path, a snapshot of ``in/``)."""
    doc, blob = mutate(*read_glb(DEMO))
    path = write_glb(tmp_path / "in" / "asset.glb", doc, blob)
    return path, snapshot(tmp_path / "in")


@pytest.mark.parametrize("case_id, mutate, needle", GLTF_CASES, ids=[c[0] for c in GLTF_CASES])
def test_malformed_gltf_is_refused_cleanly(tmp_path, case_id, mutate, needle):
    path, before = _mutated_demo(tmp_path, mutate)
    code, _, err = cli("inspect", path, "--json", timeout=30)
    if needle is None:
        assert code in (0, 2), err
    else:
        refused(code, err, "asset.glb", needle)
    assert "Traceback" not in err
    assert snapshot(tmp_path / "in") == before


ANIMATION_CASES = [
    ("sampler-index", _set(["animations", 0, "channels", 0, "sampler"], 9), "animations[0].channels[0].sampler"),
    ("target-node", _set(["animations", 0, "channels", 0, "target", "node"], 99),
     "animations[0].channels[0].target.node"),
    ("input-empty", _set(["accessors", 22, "count"], 0), "animations[0].samplers[0]"),
    ("output-short", _set(["accessors", 23, "count"], 1), "animations[0].samplers[0]"),
    ("cubic-wrong-count", _set(["animations", 0, "samplers", 0, "interpolation"], "CUBICSPLINE"),
     "animations[0].samplers[0]"),
    ("interpolation", _set(["animations", 0, "samplers", 0, "interpolation"], "QUADRATIC"),
     "animations[0].samplers[0].interpolation"),
    ("target-path-list", _set(["animations", 0, "channels", 0, "target", "path"], ["rotation"]),
     "animations[0].channels[0].target.path"),
    ("skin-joint", _set(["skins", 0, "joints"], [0, 1, 2, 3, 99]), "skins[0].joints"),
    ("skin-ibm-type", _set(["accessors", 0, "type"], "VEC4"), "skins[0].inverseBindMatrices"),
    ("skin-ibm-count", _set(["accessors", 0, "count"], 2), "skins[0].inverseBindMatrices"),
    ("node-skin", _set(["nodes", 5, "skin"], 3), "nodes[5].skin"),
]


@pytest.mark.parametrize("case_id, mutate, needle", ANIMATION_CASES, ids=[c[0] for c in ANIMATION_CASES])
def test_malformed_skins_and_animations_are_refused_cleanly(tmp_path, case_id, mutate, needle):
    doc, blob = read_glb(ANIMATED)
    mesh_node = next(k for k, n in enumerate(doc["nodes"]) if "mesh" in n and "skin" in n)
    if case_id == "node-skin":
        mutate = _set(["nodes", mesh_node, "skin"], 3)
        needle = f"nodes[{mesh_node}].skin"
    doc, blob = mutate(doc, blob)
    path = write_glb(tmp_path / "in" / "animated.glb", doc, blob)
    code, _, err = cli("preview", path, "-o", tmp_path / "out", "--time", "0.5", *SMALL, timeout=60)
    refused(code, err, "animated.glb", needle)
    assert not (tmp_path / "out").exists()


WRITER_CASES = [
    # fields the loader never reads but the extension writer walks, renumbers or appends to
    ("targets-number", _set(["meshes", 2, "primitives", 0, "targets"], 5), "meshes[2].primitives[0].targets"),
    ("target-string", _set(["meshes", 2, "primitives", 0, "targets"], [{"POSITION": "x"}]),
     "meshes[2].primitives[0].targets[0].POSITION"),
    ("target-out-of-range", _set(["meshes", 2, "primitives", 0, "targets"], [{"POSITION": 999}]),
     "meshes[2].primitives[0].targets[0].POSITION"),
    ("instancing-list", _set(["nodes", 0, "extensions"], {"EXT_mesh_gpu_instancing": [1]}),
     "nodes[0].extensions.EXT_mesh_gpu_instancing"),
    ("unused-skin-ibm", _set(["skins"], [{"joints": [0], "inverseBindMatrices": "a"}]),
     "skins[0].inverseBindMatrices"),
    ("unread-sampler-input", _set(["animations"], [{"samplers": [{"input": 99, "output": 0}], "channels": []}]),
     "animations[0].samplers[0].input"),
    ("unused-image-view", _set(["images"], [{"bufferView": "x"}]), "images[0].bufferView"),
    ("images-object", _set(["images"], {"a": 1}), "images"),
    ("samplers-object", _set(["samplers"], {"a": 1}), "samplers"),
    ("textures-object", _set(["textures"], {"a": 1}), "textures"),
    ("extensionsUsed-string", _set(["extensionsUsed"], "abc"), "extensionsUsed"),
    ("extensionsUsed-numbers", _set(["extensionsUsed"], [1, 2]), "extensionsUsed"),
]


@pytest.mark.parametrize("case_id, mutate, needle", WRITER_CASES, ids=[c[0] for c in WRITER_CASES])
def test_malformed_gltf_is_refused_cleanly_by_the_extension_writer(tmp_path, case_id, mutate, needle):
    path, before = _mutated_demo(tmp_path, mutate)
    code, _, err = cli("process", path, "-o", tmp_path / "out", *SMALL)
    refused(code, err, "asset.glb", needle)
    assert not (tmp_path / "out").exists()
    assert snapshot(tmp_path / "in") == before


@pytest.mark.parametrize("vrm", [
    {"VRM": []}, {"VRM": {"humanoid": {"humanBones": [{"bone": "head", "node": 999}]}}},
    {"VRM": {"humanoid": {"humanBones": [{"bone": "head", "node": "two"}]}}},
    {"VRM": {"humanoid": {"humanBones": "head"}}}, {"VRMC_vrm": {"humanoid": {"humanBones": {"head": {"node": -4}}}}},
    {"VRM": {"secondaryAnimation": {"boneGroups": [{"bones": [1e9, "x", None]}]}}},
    {"VRMC_springBone": {"springs": [{"joints": [{"node": 10**6}], "name": 5}]}},
], ids=["list", "head-999", "head-string", "bones-string", "vrm1-negative", "spring-junk", "spring1-junk"])
def test_malformed_vrm_extensions_are_ignored_or_refused_cleanly(tmp_path, vrm):
    doc, blob = read_glb(VRM0)
    doc["extensions"] = vrm
    path = write_glb(tmp_path / "in" / "v.vrm", doc, blob)
    code, _, err = cli("inspect", path, "--json")
    assert code in (0, 1, 2), err  # 1: listed, and detection fails (without the groups that named the hair)


@pytest.mark.parametrize("vrm, says", [
    ({"VRM": {"humanoid": {"humanBones": {"head": 3}}}}, "extensions.VRM.humanoid.humanBones is"),
    ({"VRM": {"humanoid": {"humanBones": "head"}}}, "extensions.VRM.humanoid.humanBones is"),
    ({"VRMC_vrm": {"humanoid": {"humanBones": [{"head": 3}]}}}, "extensions.VRMC_vrm.humanoid.humanBones is"),
    ({"VRMC_vrm": {"humanoid": {"humanBones": {"head": 7}}}}, "extensions.VRMC_vrm.humanoid.humanBones.head is"),
])
def test_a_vrm_humanoid_of_the_wrong_shape_is_warned_about_not_silently_ignored(tmp_path, vrm, says):
    doc, blob = read_glb(VRM0)
    doc["extensions"] = vrm
    code, _, err = cli("inspect", write_glb(tmp_path / "in" / "v.vrm", doc, blob))
    assert code in (0, 1), err  # 1: listed, and detection fails without the spring-bone groups
    assert "warning" in err and says in err and "head bone is ignored" in err, err


def test_garbage_json_and_containers(tmp_path):
    doc, blob = read_glb(DEMO)
    cases = {
        "list.gltf": b"[1, 2, 3]",
        "nan.gltf": json.dumps(doc).replace('"count": 360', '"count": NaN').encode(),
        "deep.gltf": b'{"asset": {"version": "2.0"}, "extras": ' + b"[" * 100000 + b"]" * 100000 + b"}",
        "bad-utf8.gltf": b'{"asset": {"version": "2.0"}, "nodes": [{"name": "\xff\xfe"}]}',
        "empty-object.gltf": b'{"asset": {"version": "2.0"}}',
        "v1.glb": glb_bytes(doc, blob)[:4] + struct.pack("<I", 1) + glb_bytes(doc, blob)[8:],
        "length-huge.glb": glb_bytes(doc, blob)[:8] + struct.pack("<I", 2**31) + glb_bytes(doc, blob)[12:],
        "chunk-huge.glb": glb_bytes(doc, blob)[:12] + struct.pack("<I", 2**31) + glb_bytes(doc, blob)[16:],
        "no-json-chunk.glb": struct.pack("<4sII", b"glTF", 2, 20) + struct.pack("<II", 0, 0x004E4942),
        "no-bin.glb": glb_bytes(doc, b""),
        "json-not-utf8.glb": glb_bytes(doc, blob, json_bytes=b"\xff\xfe{}"),
        "header-only.glb": b"glTF\x02\x00\x00\x00",
    }
    for name, data in cases.items():
        path = tmp_path / name
        path.write_bytes(data)
        code, _, err = cli("inspect", path, "--json", timeout=30)
        if name == "empty-object.gltf":
            assert code in (0, 2), err
        else:
            refused(code, err, name)


# ---------------------------------------------------------------------------------------------------
# Security: what an asset may make kirikomi read
# ---------------------------------------------------------------------------------------------------
def _textured_gltf(folder: Path, image_uri: str, buffer_uri: str | None = None) -> Path:
    """demo_small as .gltf + .bin whose hair material has a base colour texture at ``image_uri``."""
    doc, blob = read_glb(DEMO)
    doc["images"] = [{"uri": image_uri}]
    doc["textures"] = [{"source": 0}]
    doc["materials"][2]["pbrMetallicRoughness"]["baseColorTexture"] = {"index": 0}
    path = write_gltf(folder, doc, blob)
    if buffer_uri is not None:
        doc = json.loads(path.read_text())
        doc["buffers"][0]["uri"] = buffer_uri
        path.write_text(json.dumps(doc))
    return path


@pytest.fixture()
def secret(tmp_path):
    """A file outside the asset's folder whose bytes must never be read into any output."""
    folder = tmp_path / "private"
    folder.mkdir()
    marker = b"SECRET-" + os.urandom(8).hex().encode()
    png = png_bytes(color=(1, 2, 3))
    # a valid PNG with the marker in a text chunk, so a reader that embeds it would embed the marker
    from PIL import Image, PngImagePlugin

    info = PngImagePlugin.PngInfo()
    info.add_text("k", marker.decode())
    Image.open(__import__("io").BytesIO(png)).save(folder / "secret.png", pnginfo=info)
    (folder / "secret.bin").write_bytes(marker * 100000)
    return folder, marker


def _no_marker_under(folder: Path, marker: bytes) -> None:
    for p in folder.rglob("*"):
        if p.is_file() and not p.is_symlink():
            assert marker not in p.read_bytes(), f"{p} holds bytes of a file outside the asset's folder"


@pytest.mark.parametrize("uri_of", [
    lambda s: str(s / "secret.png"),                       # absolute
    lambda s: "../private/secret.png",                     # climbing
    lambda s: "%2e%2e/private/secret.png",                 # percent-encoded climbing
    lambda s: "%2E%2E%2Fprivate%2Fsecret.png",             # all encoded
    lambda s: "textures/../../private/secret.png",         # climbing from a subfolder
    lambda s: "..\\private\\secret.png",                   # Windows separators
    lambda s: "file://" + str(s / "secret.png"),           # file URL
    lambda s: "%2F" + str(s / "secret.png").lstrip("/"),   # encoded absolute
], ids=["absolute", "dotdot", "pct-dotdot", "pct-all", "subfolder-dotdot", "backslash", "file-url", "pct-abs"])
def test_image_uris_outside_the_folder_are_refused_and_never_embedded(tmp_path, secret, uri_of):
    folder, marker = secret
    src = tmp_path / "asset"
    (src / "textures").mkdir(parents=True)
    path = _textured_gltf(src, uri_of(folder))
    code, _, err = cli("process", path, "-o", tmp_path / "out", *SMALL)
    refused(code, err, "asset.gltf", "images[0].uri")
    assert not (tmp_path / "out").exists()
    _no_marker_under(tmp_path / "asset", marker)


@pytest.mark.parametrize("uri_of", [
    lambda s: str(s / "secret.bin"), lambda s: "../private/secret.bin", lambda s: "%2e%2e%2fprivate%2fsecret.bin",
], ids=["absolute", "dotdot", "pct"])
def test_buffer_uris_outside_the_folder_are_refused(tmp_path, secret, uri_of):
    folder, _ = secret
    path = _textured_gltf(tmp_path / "asset", "tex.png", buffer_uri=uri_of(folder))
    (tmp_path / "asset" / "tex.png").write_bytes(png_bytes())
    code, _, err = cli("inspect", path, "--json")
    refused(code, err, "asset.gltf", "buffers[0].uri")


def test_symlinks_leaving_the_folder_are_refused_inside_ones_are_read(tmp_path, secret):
    folder, marker = secret
    src = tmp_path / "asset"
    path = _textured_gltf(src, "tex.png")
    (src / "tex.png").symlink_to(folder / "secret.png")
    code, _, err = cli("process", path, "-o", tmp_path / "out", *SMALL)
    refused(code, err, "images[0].uri", "tex.png")
    _no_marker_under(tmp_path / "asset", marker)
    (src / "tex.png").unlink()
    (src / "real.png").write_bytes(png_bytes())
    (src / "tex.png").symlink_to("real.png")  # a link that stays inside the folder is fine
    code, _, err = cli("process", path, "-o", tmp_path / "out", *SMALL)
    assert code == 0, err


@pytest.mark.parametrize("kind", ["fifo", "dev-zero", "dev-urandom", "directory", "short", "missing"])
def test_special_files_as_buffers_and_images_are_refused_without_hanging(tmp_path, kind):
    src = tmp_path / "asset"
    src.mkdir()
    for role in ("image", "buffer"):
        name = f"{role}.{'png' if role == 'image' else 'bin'}"
        target = src / name
        path = _textured_gltf(src, name if role == "image" else "ok.png",
                              buffer_uri=name if role == "buffer" else None)
        (src / "ok.png").write_bytes(png_bytes())
        if kind == "fifo":
            os.mkfifo(target)
        elif kind == "dev-zero":
            target.symlink_to("/dev/zero")
        elif kind == "dev-urandom":
            target.symlink_to("/dev/urandom")
        elif kind == "directory":
            target.mkdir()
        elif kind == "short":
            target.write_bytes(b"\x89PNG" if role == "image" else b"\0" * 100)
        code, _, err = cli("inspect", path, "--json", timeout=20)
        if kind == "short" and role == "image":
            assert code == 0, err  # an undecodable texture only costs the preview its colours
        else:
            refused(code, err, f"{role}s[0]", name)
        if target.is_dir() and not target.is_symlink():
            target.rmdir()
        elif target.exists() or target.is_symlink():
            target.unlink()


@pytest.mark.parametrize("kind", ["fifo", "dev-zero", "directory"])
def test_special_files_as_the_asset_or_an_option_file_are_refused(tmp_path, kind):
    target = tmp_path / "thing.glb"
    if kind == "fifo":
        os.mkfifo(target)
    elif kind == "dev-zero":
        target.symlink_to("/dev/zero")
    else:
        target.mkdir()
    code, _, err = cli("inspect", target, timeout=20)
    refused(code, err, "thing.glb")
    code, _, err = cli("process", DEMO, "-o", tmp_path / "o", "--params", target, *SMALL, timeout=20)
    refused(code, err, "thing.glb")
    code, _, err = cli("process", DEMO, "-o", tmp_path / "o", "--mask", target, *SMALL, timeout=20)
    refused(code, err, "thing.glb")
    code, _, err = cli("validate", DEMO, "--config", target, timeout=20)
    refused(code, err, "thing.glb")


def _png_declaring(width: int, height: int) -> bytes:
    """A tiny PNG whose header declares ``width`` x ``height`` pixels (a decompression bomb's header)."""
    import zlib

    data = bytearray(png_bytes(1, 1))
    struct.pack_into(">II", data, 16, width, height)  # IHDR width, height
    struct.pack_into(">I", data, 29, zlib.crc32(bytes(data[12:29])))  # its CRC
    return bytes(data)


@pytest.mark.parametrize("size", [(9000, 9000), (30000, 30000)], ids=["over-the-cap", "pillow-bomb"])
def test_decompression_bomb_texture_is_not_decoded(tmp_path, size):
    src = tmp_path / "asset"
    path = _textured_gltf(src, "bomb.png")
    (src / "bomb.png").write_bytes(_png_declaring(*size))
    code, _, err = cli("inspect", path, "--json", timeout=30)
    assert code == 0, err  # the texture is skipped (preview colours only), with a warning
    assert "bomb.png" in err and "pixels" in err
    code, _, err = cli("process", DEMO, "-o", tmp_path / "o", "--mask", src / "bomb.png", *SMALL)
    refused(code, err, "bomb.png", "pixels")


@pytest.mark.parametrize("junk", [b"", b"\x00\x00\x00\x0dIHDR", b"\xff" * 40], ids=["signature-only", "cut-header",
                                                                                       "junk"])
def test_a_broken_png_is_refused_by_name_and_a_png_reads_without_other_format_plugins(tmp_path, junk):
    """PNGs open through Pillow's PNG plugin alone (no BMP/GIF/JPEG/PPM import on a short command); a file
    with PNG's signature and broken bytes after it is still a clear refusal, or a skipped texture."""
    broken = tmp_path / "asset" / "broken.png"
    path = _textured_gltf(broken.parent, "broken.png")
    broken.write_bytes(b"\x89PNG\r\n\x1a\n" + junk)
    code, _, err = cli("inspect", path, "--json", timeout=30)
    assert code == 0, err
    code, _, err = cli("process", DEMO, "-o", tmp_path / "o", "--mask", broken, *SMALL)
    refused(code, err, "broken.png", "image")
    good = tmp_path / "good.png"
    good.write_bytes(png_bytes(3, 2))
    probe = ("import sys; from kirikomi_assets.render.images import read_image; "
             f"print(read_image({str(good)!r}).shape, 'PIL.JpegImagePlugin' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["(2,", "3,", "3)", "False"]


# ---------------------------------------------------------------------------------------------------
# Security: what a name may make kirikomi write
# ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["../../x", "/abs/x", "..", ".", "", "a/b", "x" * 400, "..\\..\\y", "\0nul"])
def test_camera_names_never_write_outside_the_output(tmp_path, name):
    work = tmp_path / "work"
    work.mkdir()
    out = work / "out"
    code, _, err = cli("preview", DEMO, "-o", out, "--size", "16", "--mask-size", "32", "-q",
                       "--camera", f"eye=0.3,1.6,0.8 target=0,1.52,0 name={name}")
    assert code in (0, 2), err
    outside = [p for p in tmp_path.rglob("*") if not p.is_relative_to(out) and p != out and p != work]
    assert outside == [], outside
    if code == 0:
        assert len(list((out / "previews").glob("*.png"))) == 1


def test_hair_and_material_names_never_write_outside_the_output(tmp_path):
    doc, blob = read_glb(DEMO)
    doc["materials"][2]["name"] = "../../../evil_Hair"
    doc["nodes"][2]["name"] = "/tmp/abs_Hair"
    doc["meshes"][2]["name"] = "..\\Hair" + "x" * 300
    path = write_glb(tmp_path / "in" / "names.glb", doc, blob)
    out = tmp_path / "work" / "out"
    for command in (["process", path, "-o", out, *SMALL, "--hair", "/tmp/abs_Hair"],
                    ["mask", path, "-o", out, "--mask-size", "32", "--unwrap", "always", "--hair", "/tmp/abs_Hair"],
                    ["bake", path, "-o", out, "--size", "16", "--views", "front", "--mask-size", "32",
                     "--hair", "/tmp/abs_Hair"]):
        code, _, err = cli(*command)
        assert code == 0, err
        written = [p for p in tmp_path.rglob("*") if p.is_file() and not p.is_relative_to(out)]
        assert written == [path], written
        assert all(len(p.name) <= 255 for p in out.rglob("*"))


# ---------------------------------------------------------------------------------------------------
# Outputs: never onto an input, never a user's folder, never "" or under a file
# ---------------------------------------------------------------------------------------------------
def test_attach_onto_its_own_input_is_refused(tmp_path):
    layer = tmp_path / "X.usda"
    shutil.copy(DEMO_USDA, layer)
    before = snapshot(tmp_path)
    code, _, err = cli("attach", layer, "-o", layer, "--mask-size", "32")
    refused(code, err, "X.usda", "input")
    assert snapshot(tmp_path) == before
    # a relative spelling or a link of the same file is the same file
    os.symlink(layer, tmp_path / "link.usda")
    before = snapshot(tmp_path)
    code, _, err = cli("attach", layer, "-o", tmp_path / "sub" / ".." / "link.usda", "--mask-size", "32")
    refused(code, err, "input")
    assert snapshot(tmp_path) == before


def test_attach_over_a_file_kirikomi_did_not_write_is_refused(tmp_path):
    (tmp_path / "notes.usda").write_text("#usda 1.0\n")
    code, _, err = cli("attach", DEMO, "-o", tmp_path / "notes.usda", "--mask-size", "32")
    refused(code, err, "notes.usda", "not written by kirikomi")
    assert (tmp_path / "notes.usda").read_text() == "#usda 1.0\n"
    # its own earlier layer is replaced
    assert cli("attach", DEMO, "-o", tmp_path / "k.usda", "--mask-size", "32")[0] == 0
    assert cli("attach", DEMO, "-o", tmp_path / "k.usda", "--mask-size", "32", "--set", "width=0.2")[0] == 0
    assert "0.2" in (tmp_path / "k.usda").read_text()


def test_output_folder_holding_an_input_is_refused(tmp_path):
    src = tmp_path / "work"
    src.mkdir()
    shutil.copy(DEMO, src / "a.glb")
    before = snapshot(tmp_path)
    for out in (src, tmp_path):
        code, _, err = cli("process", src / "a.glb", "-o", out, *SMALL)
        refused(code, err, "a.glb")
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("command", ["process", "preview", "mask", "bake"])
def test_bad_output_paths_are_refused(tmp_path, command, monkeypatch):
    (tmp_path / "file.txt").write_text("user data")
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "thesis.tex").write_text("user data")
    monkeypatch.chdir(tmp_path)
    extra = {"process": SMALL, "preview": SMALL, "mask": ("--mask-size", "32"),
             "bake": ("--size", "16", "--views", "front", "--mask-size", "32")}[command]
    before = snapshot(tmp_path)
    for out, needle in (("file.txt", "is a file"), ("file.txt/sub", "file.txt"), ("", "-o"),
                        ("mine", "kirikomi did not write"), (".", "working in")):
        code, _, err = cli(command, DEMO, "-o", out, *extra)
        refused(code, err, needle)
        assert snapshot(tmp_path) == before, out
    empty = tmp_path / "empty"
    empty.mkdir()
    monkeypatch.chdir(empty)
    for out in (".", "..", str(tmp_path)):  # the working folder, even empty, is never swapped away
        code, _, err = cli(command, DEMO, "-o", out, *extra)
        refused(code, err, "working in")


def _no_cluster(monkeypatch) -> None:
    """A refused batch must refuse before any Dask cluster starts."""
    import kirikomi_assets.batch.runner as runner

    def start_client(*_a, **_k):
        raise AssertionError("a cluster was started for a batch that should have been refused")

    monkeypatch.setattr(runner, "start_client", start_client)


@pytest.mark.parametrize("plan", [False, True], ids=["run", "plan"])
def test_batch_out_must_be_a_folder_a_batch_owns(tmp_path, monkeypatch, plan):
    _no_cluster(monkeypatch)
    (tmp_path / "file.txt").write_text("user data")
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("user data")
    (tmp_path / "mine2").mkdir()
    (tmp_path / "mine2" / "batch.json").write_text('{"mine":1}')
    assert cli("process", DEMO, "-o", tmp_path / "single", *SMALL)[0] == 0  # a process OUT is not a batch's
    monkeypatch.chdir(tmp_path)
    extra = ("--plan", tmp_path / "plan.json") if plan else ()
    before = snapshot(tmp_path)
    for out, needle in (("", "names no folder"), (".", "working in"), ("file.txt", "is a file"),
                        ("file.txt/sub", "file.txt"), ("mine", "kirikomi did not write"),
                        ("mine2", "kirikomi did not write"), ("single", "single kirikomi command")):
        code, _, err = cli("batch", DEMO, "-o", out, *extra, *SMALL)
        refused(code, err, needle)
        assert snapshot(tmp_path) == before, out
    empty = tmp_path / "empty"
    empty.mkdir()
    monkeypatch.chdir(empty)
    for out in (".", "..", str(tmp_path)):  # the working folder, even empty, and the folders holding it
        code, _, err = cli("batch", DEMO, "-o", out, *extra, *SMALL)
        refused(code, err, "working in")
    assert list(empty.iterdir()) == []


def test_a_batch_out_is_marked_and_only_a_batch_writes_into_it(tmp_path, monkeypatch):
    _no_cluster(monkeypatch)
    out, plan = tmp_path / "out", tmp_path / "plan.json"
    (tmp_path / "fresh").mkdir()
    for target in (out, tmp_path / "fresh"):  # a new folder and an empty one are taken, and marked
        assert cli("batch", DEMO, "-o", target, "--plan", plan, *SMALL)[0] == 0
        assert json.loads((target / ".kirikomi-batch.json").read_text())["kind"] == "batch"
    assert cli("batch", DEMO, "-o", out, "--plan", plan, *SMALL)[0] == 0  # again: its own OUT, its own plan
    before = snapshot(tmp_path)
    code, _, err = cli("process", DEMO, "-o", out, *SMALL)  # a single command would replace it whole
    refused(code, err, "batch")
    assert snapshot(tmp_path) == before
    # batch-unit writes only into the marked OUT its plan names
    doc = json.loads(plan.read_text())
    tampered = tmp_path / "tampered.json"
    for edit, needle in ((lambda d: d.update(out=str(tmp_path / "mine")), "kirikomi batch --plan created"),
                         (lambda d: d["tasks"][0]["unit"].update(out=str(tmp_path / "mine")), "not the plan's out")):
        d = json.loads(json.dumps(doc))
        edit(d)
        tampered.write_text(json.dumps(d))
        before = snapshot(tmp_path)
        code, _, err = cli("batch-unit", tampered, d["tasks"][0]["id"])
        refused(code, err, needle)
        assert snapshot(tmp_path) == before


def test_single_output_files_kirikomi_did_not_write_are_refused_and_its_own_replaced(tmp_path):
    user = {"mine.glb": b"glTF my own model", "mine.usda": b"#usda 1.0\n", "mine.json": b'{"mine": 1}\n',
            "mine.html": b"<!doctype html><html><body>my notes</body></html>\n", "mine.png": png_bytes()}
    for name, data in user.items():
        (tmp_path / name).write_bytes(data)
    layer = tmp_path / "k.usda"
    assert cli("attach", DEMO, "-o", layer, "--mask-size", "32")[0] == 0
    commands = [("demo", "-o", "mine.glb"), ("demo", "-o", "mine.usda"),
                ("validate", layer, "--json", "mine.json", "--size", "16", "--sweep", "yaw=0"),
                ("validate", layer, "--html", "mine.html", "--size", "16", "--sweep", "yaw=0"),
                ("batch", DEMO, "-o", "bout", "--plan", "mine.json", *SMALL),
                ("bench", "startup", "--json", "mine.json"), ("bench", "accuracy", "--plot", "mine.png")]
    before = snapshot(tmp_path)
    for command in commands:
        command = [tmp_path / c if str(c).startswith("mine") else c for c in command]
        code, _, err = cli(*command)
        refused(code, err, "mine.", "not written by kirikomi")
        assert snapshot(tmp_path) == before, command
    # what kirikomi wrote there before is replaced by the same command again
    for command in [("demo", "-o", "d.glb", "--faces", "2000"), ("demo", "-o", "d.usdc", "--faces", "2000"),
                    ("validate", layer, "--json", "r.json", "--html", "r.html", "--size", "16", "--sweep", "yaw=0"),
                    ("batch", DEMO, "-o", "bout", "--plan", "plan.json", *SMALL)]:
        command = [tmp_path / c if str(c)[:2] in ("d.", "r.", "pl", "bo") else c for c in command]
        for _ in range(2):
            code, _, err = cli(*command)
            assert code in (0, 1), err  # validate: 1 is findings, the report written all the same


def test_a_file_kirikomi_wrote_is_replaced_only_by_one_of_its_kind(tmp_path):
    """The mark said 'kirikomi wrote this', so any single-file output replaced any marked file: a report over a
    setup's geometry.usdc, a demo model over a setup layer, an HTML page over a model."""
    setup = tmp_path / "setup"
    assert cli("attach", DEMO, "-o", setup / "k.usda", "--mask-size", "32")[0] == 0
    model = tmp_path / "demo.usda"
    assert cli("demo", "-o", model, "--faces", "600")[0] == 0
    before = snapshot(tmp_path)
    for args, needle in ((["validate", DEMO, "--json", setup / "geometry.usdc"], "USD file"),
                         (["validate", DEMO, "--html", model], "USD file"),
                         (["demo", "-o", setup / "k.usda", "--faces", "600"], "kirikomi setup layer"),
                         (["validate", DEMO, "--json", setup / "masks" / "Hair_mask.png"], "PNG")):
        code, _, err = cli(*args, "--size", "16", "--sweep", "yaw=0") if args[0] == "validate" else cli(*args)
        refused(code, err, needle, "replaced only by one of its kind")
    assert snapshot(tmp_path) == before
    # its own kind is replaced, as before
    assert cli("demo", "-o", model, "--faces", "600", "--seed", "3")[0] == 0
    assert cli("attach", DEMO, "-o", setup / "k.usda", "--mask-size", "32")[0] == 0


def test_attach_leaves_a_users_file_where_its_mask_would_go(tmp_path):
    ours = tmp_path / "ours"
    assert cli("attach", DEMO, "-o", ours / "k.usda", "--mask-size", "32")[0] == 0
    mask = next((ours / "masks").iterdir()).relative_to(ours)
    shared = tmp_path / "shared"
    (shared / mask).parent.mkdir(parents=True)
    (shared / mask).write_bytes(png_bytes())  # the user's own picture of that name
    before = snapshot(tmp_path)
    code, _, err = cli("attach", DEMO, "-o", shared / "k.usda", "--mask-size", "32")
    refused(code, err, mask.name, "not written by kirikomi")
    assert snapshot(tmp_path) == before


def test_what_kirikomi_writes_carries_its_mark_and_other_files_do_not(tmp_path):
    from kirikomi_assets.bench import write_accuracy_plot
    from kirikomi_assets.files import written_by_kirikomi

    rows = [{"band_edge": e, "ms_per_view": t, "mean_edge_error": 0.1 / t, "rays_per_pixel": 1}
            for e in ("hard", "analytic") for t in (1.0, 2.0)]
    write_accuracy_plot(rows, str(tmp_path / "plot.png"))
    assert cli("process", DEMO, "-o", tmp_path / "out", *SMALL)[0] == 0
    # every kind of file a user may name as an output (summary.json only ever sits in an OUT its manifest marks)
    ours = [tmp_path / "plot.png", *(p for p in (tmp_path / "out").rglob("*") if p.is_file()
                                     and p.name != "summary.json")]
    assert {p.suffix for p in ours} >= {".png", ".usda", ".usdc", ".json", ".glb"}
    for path in ours:
        assert written_by_kirikomi(path), path
    (tmp_path / "user.gltf").write_text(json.dumps({"asset": {"version": "2.0", "generator": "Blender"}}))
    (tmp_path / "user.png").write_bytes(png_bytes())
    (tmp_path / "user.json").write_text('{"tool": "my tool", "note": "kirikomi_assets"}')
    (tmp_path / "user.html").write_text("<html><head><meta name='generator' content='vim'>kirikomi_assets</head>")
    (tmp_path / "user.usda").write_text('#usda 1.0\n(\n    doc = "my layer"\n)\ndef Xform "A" {}\n')
    (tmp_path / "empty.json").write_text("")
    os.mkfifo(tmp_path / "fifo.json")
    for path in sorted(tmp_path.glob("user.*")) + [tmp_path / "empty.json", tmp_path / "fifo.json",
                                                   tmp_path / "missing.json", DEMO.parent / "bad" / "truncated.glb"]:
        assert not written_by_kirikomi(path), path


# ---------------------------------------------------------------------------------------------------
# Outputs: one atomic commit, no stale files, no staging left, a lock against a second writer
# ---------------------------------------------------------------------------------------------------
def test_rewriting_an_output_leaves_no_stale_files(tmp_path):
    out = tmp_path / "out"
    assert cli("process", DEMO, "-o", out, "--size", "16", "--views", "front,side", "--mask-size", "32", "-q")[0] == 0
    assert (out / "previews" / "side.png").is_file()
    (out / "previews" / "stray.png").write_bytes(b"left by a user")  # inside our own OUT: ours to replace
    assert cli("process", DEMO, "-o", out, *SMALL)[0] == 0
    assert sorted(p.name for p in (out / "previews").iterdir()) == ["front.png"]
    assert [p.name for p in tmp_path.iterdir()] == ["out"], "no staging or trash left beside OUT"


def test_a_failed_run_leaves_the_previous_output_whole(tmp_path):
    out = tmp_path / "out"
    assert cli("process", DEMO, "-o", out, *SMALL)[0] == 0
    before = snapshot(out)
    code, _, err = cli("process", DEMO, "-o", out, *SMALL, "--hair", "NoSuchMesh")
    assert code == 2
    assert snapshot(out) == before
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


def test_interrupted_runs_leave_staging_that_the_next_run_cleans(tmp_path):
    out = tmp_path / "out"
    script = (f"import os, sys; sys.argv = ['kirikomi', 'process', {str(DEMO)!r}, '-o', {str(out)!r}, '--size', '16',"
              f" '--views', 'front', '--mask-size', '32', '-q']\n"
              "import kirikomi_assets.pipeline as p\n"
              "real = p.write_previews\n"
              "def die(*a, **k):\n    real(*a, **k); os._exit(9)\n"
              "p.write_previews = die\n"
              "from kirikomi_assets.cli import main; main(sys.argv[1:])\n")
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert r.returncode == 9, r.stderr
    assert not out.exists()
    leftovers = [p for p in tmp_path.iterdir()]
    assert leftovers, "the killed run left its staging folder"
    assert cli("process", DEMO, "-o", out, *SMALL)[0] == 0
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


@pytest.mark.parametrize("command", ["process", "preview", "bake"])
def test_a_second_writer_is_locked_out_with_the_first_ones_pid(tmp_path, command):
    out = tmp_path / "out"
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time\n"
                               "from kirikomi_assets.files import OutputLock\n"
                               f"with OutputLock({str(out)!r}):\n"
                               "    print('locked', flush=True); time.sleep(60)\n"],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        args = SMALL if command != "bake" else ("--size", "16", "--views", "front", "--mask-size", "32", "-q")
        code, _, err = cli(command, DEMO, "-o", out, *args)
        refused(code, err, "out", f"pid {holder.pid}")
    finally:
        holder.kill()
        holder.wait()
    assert cli("process", DEMO, "-o", out, *SMALL)[0] == 0  # the kernel dropped the dead holder's lock


def test_bake_reuses_unchanged_textures_through_the_atomic_commit(tmp_path):
    out = tmp_path / "baked"
    args = ("bake", DEMO, "-o", out, "--size", "16", "--views", "front,side", "--mask-size", "32", "-q")
    code, first, err = cli(*args)
    assert code == 0, err
    assert "baked 2 textures (0 unchanged)" in first
    code, second, err = cli(*args)
    assert code == 0, err
    assert "baked 0 textures (2 unchanged)" in second
    assert len(list((out / "bake").rglob("*.png"))) == 2
    code, third, err = cli("bake", DEMO, "-o", out, "--size", "16", "--views", "front", "--mask-size", "32", "-q")
    assert "(1 unchanged)" in third
    assert len(list((out / "bake").rglob("*.png"))) == 1, "the side view of the earlier bake is gone"


# ---------------------------------------------------------------------------------------------------
# USD
# ---------------------------------------------------------------------------------------------------
def _usda(tmp_path: Path, edit, name: str = "asset.usda") -> Path:
    text = DEMO_USDA.read_text()
    path = tmp_path / "in" / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(edit(text))
    return path


USD_CASES = [
    ("counts-huge", lambda t: t.replace("int[] faceVertexCounts = [3, 3,", "int[] faceVertexCounts = [3, 300000,", 1),
     "faceVertexCounts"),
    ("counts-negative", lambda t: t.replace("int[] faceVertexCounts = [3, 3,", "int[] faceVertexCounts = [3, -3,", 1),
     "faceVertexCounts"),
    ("counts-fewer", lambda t: t.replace("int[] faceVertexCounts = [3, 3,", "int[] faceVertexCounts = [3,", 1),
     "faceVertexCounts"),
    ("mpu-nan", lambda t: t.replace("metersPerUnit = 1", "metersPerUnit = nan"), "metersPerUnit"),
    ("mpu-zero", lambda t: t.replace("metersPerUnit = 1", "metersPerUnit = 0"), "metersPerUnit"),
    ("mpu-negative", lambda t: t.replace("metersPerUnit = 1", "metersPerUnit = -2"), "metersPerUnit"),
    ("mpu-inf", lambda t: t.replace("metersPerUnit = 1", "metersPerUnit = inf"), "metersPerUnit"),
    ("syntax", lambda t: t[: len(t) // 2], "asset.usda"),
    ("sublayer-missing", lambda t: t.replace('defaultPrim = "Character"', 'defaultPrim = "Character"\n'
                                             '    subLayers = [@gone.usda@]'), "gone.usda"),
    ("reference-missing", lambda t: t.replace('def Mesh "Hair" (', 'def Mesh "Hair" (\n'
                                              '        prepend references = @hair_elsewhere.usda@'),
     "hair_elsewhere.usda"),
    ("sublayer-self", lambda t: t.replace('defaultPrim = "Character"', 'defaultPrim = "Character"\n'
                                          '    subLayers = [@asset.usda@]'), None),
]


@pytest.mark.parametrize("case_id, edit, needle", USD_CASES, ids=[c[0] for c in USD_CASES])
@pytest.mark.parametrize("command", ["inspect", "process"])
def test_malformed_usd_is_refused_cleanly(tmp_path, case_id, edit, needle, command):
    path = _usda(tmp_path, edit)
    args = ["inspect", path, "--json"] if command == "inspect" else ["process", path, "-o", tmp_path / "o", *SMALL]
    code, out, err = cli(*args)
    if needle is None:
        assert code in (0, 2), err
    else:
        refused(code, err, "asset.usda", needle)
    if command == "process" and code == 0:
        json.loads((tmp_path / "o" / "summary.json").read_text())  # strict JSON, no NaN


@pytest.mark.parametrize("command", ["validate", "preview", "bake"])
def test_corrupt_usd_layer_exits_2_for_every_command(tmp_path, command):
    layer = tmp_path / "broken.usda"
    layer.write_text("#usda 1.0\n(\n  defaultPrim = \"C\"\n)\ndef Xform \"C\" {\n  double x = \n")
    args = {"validate": ["validate", layer, "--json", tmp_path / "r.json"],
            "preview": ["preview", layer, "-o", tmp_path / "o", *SMALL],
            "bake": ["bake", layer, "-o", tmp_path / "o", "--size", "16", "--views", "front"]}[command]
    code, _, err = cli(*args)
    refused(code, err, "broken.usda")
    if command == "validate":
        report = json.loads((tmp_path / "r.json").read_text())
        assert report["assets"][0]["status"] == "error" and "broken.usda" in report["assets"][0]["error"]


def _deep_usda(path: Path, levels: int, sublayer: str = "") -> Path:
    """A text layer of ``levels`` nested prims (with braces in a string and a comment, which do not nest)."""
    head = f'#usda 1.0\n(\n    subLayers = [@{sublayer}@]\n)\n' if sublayer else "#usda 1.0\n"
    body = "".join(f'def Xform "x{i}" {{\n' for i in range(levels))
    path.write_text(head + 'def Xform "s" { string note = "}}}}" # }}}}\n}\n' + body + "}\n" * levels)
    return path


@pytest.mark.parametrize("where", ["root", "sublayer", "usdz"])
def test_usd_nested_too_deep_to_open_is_refused_not_crashed(tmp_path, where):
    """~20,000 nested prims (a few hundred KB) crash USD's recursive readers with a segfault: such a layer is
    refused by name before USD parses it (here 2,500 levels: over the limit, under the crash)."""
    from kirikomi_assets.io.usd import MAX_NESTING, usda_nesting

    deep = _deep_usda(tmp_path / "deep.usda", MAX_NESTING + 500)
    assert usda_nesting(deep.read_bytes()) == MAX_NESTING + 500
    asset = deep
    if where == "sublayer":
        asset = _deep_usda(tmp_path / "asset.usda", 3, sublayer="./deep.usda")
    elif where == "usdz":
        from pxr import UsdUtils

        asset = tmp_path / "deep.usdz"
        assert UsdUtils.CreateNewUsdzPackage(str(deep), str(asset))
    code, _, err = cli("inspect", asset)
    refused(code, err, "deep.usda" if where != "usdz" else "deep.usdz", "levels deep" if where != "usdz" else "deep")
    # a folder of assets reports it as one it could not check, and goes on with the others
    folder = tmp_path / "folder"
    folder.mkdir()
    shutil.copy(asset, folder / asset.name)
    if where == "sublayer":
        shutil.copy(deep, folder / "deep.usda")
    shutil.copy(DEMO, folder / "demo.glb")
    code, out, _ = cli("validate", folder, "--size", "32", "--sweep", "yaw=0", "-q")
    assert code == 2 and "could not be checked" in out and "passed" in out


def test_usd_nesting_outside_strings_and_comments_counts():
    from kirikomi_assets.io.usd import usda_nesting

    text = b'#usda 1.0 {{\ndef X "a{{" { string s = """}}\n}}""" \n asset a = @x{@ custom dictionary d = { } }'
    assert usda_nesting(text) == 2
    # USD's C-style comments too: a quote inside one must not hide the nesting after it
    deep = b"{" * 3000 + b"}" * 3000
    assert usda_nesting(b'#usda 1.0\n// """\n' + deep + b'\n// """\n') == 3000
    assert usda_nesting(b'#usda 1.0\n/* """ { */\n' + deep + b'\n/* """ */\n') == 3000
    assert usda_nesting(b'#usda 1.0\n/* {{{{\n{{{{ */ def X "a" { }\n') == 1


def test_a_layer_in_a_subfolder_may_name_textures_beside_the_root_asset(tmp_path):
    """char.usda with looks/mat.usda naming @../textures/skin.png@ (a common layout): the texture lies in the root
    asset's folder, so it is read, though not in the folder of the layer that names it."""
    (tmp_path / "textures").mkdir()
    (tmp_path / "textures" / "tex.png").write_bytes(png_bytes(color=(250, 250, 0)))
    (tmp_path / "looks").mkdir()
    (tmp_path / "looks" / "mat.usda").write_text(
        '#usda 1.0\nover "Character"\n{\nover "Materials"\n{\nover "Hair"\n{\nover "Tex"\n{\n'
        '    asset inputs:file = @../textures/tex.png@\n}\n}\n}\n}\n')
    text = _textured_usda(tmp_path, "./missing.png").read_text()
    text = text.replace("(\n", "(\n    subLayers = [@./looks/mat.usda@]\n", 1)
    path = tmp_path / "textured.usda"
    path.write_text(text.replace("asset inputs:file = @./missing.png@\n", ""))
    code, out, err = cli("inspect", path, "--json", timeout=20)
    assert code == 0 and "warning" not in err, err


@pytest.mark.parametrize("command", ["inspect", "process", "attach"])
def test_a_json_number_beyond_a_float_is_refused_where_it_is_read(tmp_path, command):
    """1e999 is valid JSON that Python reads as inf: the glTF copy's writer then died with a traceback."""
    from .hostile import glb_bytes

    doc, blob = read_glb(DEMO)
    doc["materials"][0].setdefault("pbrMetallicRoughness", {})["roughnessFactor"] = 0.123456
    text = json.dumps(doc, separators=(",", ":")).replace("0.123456", "1e999").encode()
    asset = tmp_path / "huge.glb"
    asset.write_bytes(glb_bytes(doc, blob, json_bytes=text))
    args = {"inspect": ["inspect", asset], "process": ["process", asset, "-o", tmp_path / "o", *SMALL],
            "attach": ["attach", asset, "-o", tmp_path / "o" / "k.usda"]}[command]
    code, _, err = cli(*args)
    refused(code, err, "huge.glb", "1e999", "too large")
    assert not [p for p in (tmp_path / "o").rglob("*") if p.is_file()]  # -o's folder may exist: nothing in it


@pytest.mark.parametrize("command", ["inspect", "fit"])
def test_control_characters_in_names_reach_the_terminal_escaped(tmp_path, command):
    """A material named 'Hair\\r\\0' rewrote the terminal line; an escape sequence or a right-to-left override
    could forge what a log shows. What kirikomi prints escapes them; JSON output escapes them as JSON does."""
    doc, blob = read_glb(DEMO)
    hair_material = next(k for k, m in enumerate(doc["materials"]) if m.get("name") == "Hair")
    doc["materials"][hair_material]["name"] = "Hair\r\x00\x1b[2J\u202eriaH"
    asset = write_glb(tmp_path / "names.glb", doc, blob)
    code, out, err = cli(command, asset)
    assert code == 0, err
    assert not any(c in out + err for c in "\r\x00\x1b\u202e")
    assert "Hair\\x0d\\x00\\x1b[2J\\u202eriaH" in out


def test_a_node_tree_nested_too_deep_is_refused(tmp_path):
    """100,000 nested nodes (3 MB) grew to 24 GB: every node keeps its path. Over 1,000 levels is refused."""
    doc, blob = read_glb(DEMO)
    first = len(doc["nodes"])
    for k in range(1100):
        doc["nodes"].append({"name": f"n{k}", "children": [first + k + 1]} if k < 1099 else {"name": "leaf"})
    doc["scenes"][doc.get("scene", 0)]["nodes"].append(first)
    code, _, err = cli("inspect", write_glb(tmp_path / "deep.glb", doc, blob))
    refused(code, err, "deep.glb", "levels deep")


def test_more_triangles_than_the_memory_budget_holds_are_refused_while_reading(tmp_path, monkeypatch):
    monkeypatch.setenv("KIRIKOMI_MEMORY_GIB", "0.001")
    code, _, err = cli("inspect", DEMO)
    refused(code, err, "demo_small.glb", "triangles and", "KIRIKOMI_MEMORY_GIB")


def _textured_usda(folder: Path, texture: str) -> Path:
    """demo_small.usda whose hair material takes its diffuse colour from a UsdUVTexture reading ``texture``."""
    text = DEMO_USDA.read_text().replace(
        'color3f inputs:diffuseColor = (0.1, 0.16, 0.42)',
        'color3f inputs:diffuseColor.connect = </Character/Materials/Hair/Tex.outputs:rgb>', 1)
    start = text.index('def Material "Hair"')
    end = text.index("\n        }\n", start)  # the end of the hair material
    shader = f"""

            def Shader "Tex"
            {{
                uniform token info:id = "UsdUVTexture"
                asset inputs:file = @{texture}@
                float3 outputs:rgb
            }}"""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "textured.usda"
    path.write_text(text[:end] + shader + text[end:])
    return path


@pytest.mark.parametrize("kind", ["absolute", "dotdot", "fifo", "dev-zero", "inside"])
def test_usd_texture_paths_are_read_only_inside_the_asset(tmp_path, secret, kind):
    folder, _ = secret
    src = tmp_path / "asset"
    src.mkdir()
    texture = {"absolute": str(folder / "secret.png"), "dotdot": "../private/secret.png", "fifo": "./fifo.png",
               "dev-zero": "./zero.png", "inside": "./tex.png"}[kind]
    if kind == "fifo":
        os.mkfifo(src / "fifo.png")
    elif kind == "dev-zero":
        (src / "zero.png").symlink_to("/dev/zero")
    elif kind == "inside":
        (src / "tex.png").write_bytes(png_bytes(color=(250, 250, 0)))
    path = _textured_usda(src, texture)
    code, out, err = cli("inspect", path, "--json", timeout=20)
    if kind == "inside":
        assert code == 0, err
    elif kind == "fifo":
        refused(code, err, "textured.usda", texture.lstrip("./"))
    else:  # never read: the preview shows the material's colour, and says why
        assert code == 0, err
        assert "warning" in err and "textured.usda" in err and "outside" in err and "material's colour" in err


def test_a_sublayer_elsewhere_does_not_open_its_folder_to_the_layers_own_paths(tmp_path, secret):
    """Every composed layer's folder used to be an allowed root: a one-line sublayer pointing at any .usda
    beside a secret made '@/that/folder/secret.png@' readable (its colour showed up in the previews). A path
    is read only inside the folder of the layer that names it."""
    folder, _ = secret
    (folder / "any.usda").write_text("#usda 1.0\n")
    src = tmp_path / "asset"
    src.mkdir()
    path = _textured_usda(src, str(folder / "secret.png"))
    path.write_text(path.read_text().replace("(\n", f"(\n    subLayers = [@{folder / 'any.usda'}@]\n", 1))
    code, _, err = cli("inspect", path, "--json", timeout=20)
    assert code == 0 and "secret.png" in err and "outside" in err and "material's colour" in err, err
    # the same texture named by the layer that lies beside it is that layer's own
    (folder / "tex.usda").write_text('#usda 1.0\nover "Character"\n{\nover "Materials"\n{\nover "Hair"\n{\n'
                                     'over "Tex"\n{\n    asset inputs:file = @./secret.png@\n}\n}\n}\n}\n')
    text = _textured_usda(src, "./missing.png").read_text()
    text = text.replace("(\n", f"(\n    subLayers = [@{folder / 'tex.usda'}@]\n", 1)
    path.write_text(text.replace("asset inputs:file = @./missing.png@\n", ""))
    code, out, err = cli("inspect", path, "--json", timeout=20)
    assert code == 0, err


def test_layer_masks_outside_the_assets_folders_are_refused(tmp_path, secret):
    folder, _ = secret
    out = tmp_path / "o"
    assert cli("attach", DEMO, "-o", out / "k.usda", "--mask-size", "32")[0] == 0
    text = (out / "k.usda").read_text()
    mask = next(line.split("@")[1] for line in text.splitlines() if "kirikomi:mask" in line)
    (out / "k.usda").write_text(text.replace(f"@{mask}@", f"@{folder / 'secret.png'}@"))
    code, _, err = cli("preview", out / "k.usda", "-o", tmp_path / "p", *SMALL)
    refused(code, err, "k.usda", "secret.png")


# ---------------------------------------------------------------------------------------------------
# Options
# ---------------------------------------------------------------------------------------------------
OPTION_CASES = [
    (["preview", DEMO, "--sweep", "yaw=-inf:inf:1"], "yaw"),
    (["preview", DEMO, "--sweep", "yaw=nan:0:1"], "yaw"),
    (["preview", DEMO, "--sweep", "yaw=0:10:nan"], "yaw"),
    (["preview", DEMO, "--sweep", "pitch=inf"], "pitch"),
    (["preview", DEMO, "--sweep", "yaw=0:1e300:1e-300"], "yaw"),
    (["validate", DEMO, "--sweep", "yaw=0:90:inf"], "yaw"),
    (["preview", DEMO, "--size", "8192", "--samples", "16"], "memory"),
    (["preview", DEMO, "--size", "0"], "--size"),
    (["preview", DEMO, "--samples", "-1"], "samples"),
    (["preview", DEMO, "--time", "nan"], "--time"),
    (["preview", DEMO, "--frame", "inf"], "--frame"),
    (["preview", DEMO, "--fps", "nan", "--frame", "1"], "--fps"),
    (["preview", DEMO, "--camera", "eye=nan,1,1 target=0,1.5,0"], "eye"),
    (["preview", DEMO, "--camera", "eye=0,1.5,2 target=0,1.5,0 fov=1e9"], "fov"),
    (["preview", DEMO, "--camera", "eye=0,1.5,2 target=0,1.5,0 fov=nan"], "fov"),
    (["preview", DEMO, "--sphere", "nan,1,0,1"], "--sphere"),
    (["preview", DEMO, "--sphere", "0,1.5,0,inf"], "--sphere"),
    (["preview", DEMO, "--views", ",,"], "--views ',,' names no view"),
    (["preview", DEMO, "--sphere", "0,1.5,0,1e-300"], "--sphere: sphere (centre [0.0, 1.5, 0.0], radius 1e-300)"),
    (["mask", DEMO, "--sphere", "0,1.5,0,1e300"], "--sphere: sphere (centre [0.0, 1.5, 0.0], radius 1e+300) cannot"),
    (["preview", DEMO, "--set", "width=nan"], "width"),
    (["preview", DEMO, "--set", "color=nan,1,1"], "color"),
    (["preview", DEMO, "--mask-size", "99999999"], "size"),
    (["preview", DEMO, "--dilate", "1000000000"], "dilate"),
    (["bake", DEMO, "--size", "8192", "--views", "fibonacci:1024"], "memory"),
    (["bake", DEMO, "--size", "8192", "--views", "front"], "memory"),
    (["bake", DEMO, "--views", "grid", "--sweep", "yaw=-180:180:1", "--sweep", "pitch=-90:90:1"], "64,442 views"),
    (["bake", DEMO, "--distance", "nan"], "distance"),
    (["bake", DEMO, "--fov", "nan"], "fov"),
    (["bake", DEMO, "--fov", "0"], "fov"),
    (["validate", DEMO, "--jobs", "0"], "--jobs"),
    (["validate", DEMO, "--size", "0"], "size"),
    (["validate", DEMO, "--size", "4096", "--sweep", "yaw=0:359:1"], "memory"),
    (["validate", DEMO, "--size", "8192"], "size"),
    (["demo", "--faces", "-5"], "faces"),
    (["demo", "--faces", "1000000000"], "faces"),
]


@pytest.mark.parametrize("args, needle", OPTION_CASES, ids=[" ".join(map(str, a[:1] + a[2:])) for a, _ in OPTION_CASES])
def test_bad_options_are_refused_before_any_work(tmp_path, args, needle):
    args = list(args)
    if args[0] == "demo":
        args += ["-o", tmp_path / "d.glb"]
    elif args[0] != "validate":
        args += ["-o", tmp_path / "o"]
    code, _, err = cli(*args, timeout=30)
    refused(code, err, needle)
    assert not (tmp_path / "o").exists() and not (tmp_path / "d.glb").exists()


def test_memory_budget_message_names_the_figure():
    from kirikomi_assets.errors import ParameterError
    from kirikomi_assets.render.renderer import RenderOptions

    with pytest.raises(ParameterError, match=r"GiB"):
        RenderOptions(width=8192, height=8192, samples=16)
    RenderOptions(width=2048, height=2048, samples=2)  # ordinary final frames pass


@pytest.mark.parametrize("params", [
    "[" * 50000 + "]" * 50000, '{"width": ' + "[" * 5000 + "]" * 5000 + "}", '{"width": NaN}', '{"width": 1e999}',
    '{"color": {"r": 1}}', "\xff", '{"effects": "base"}',
], ids=["deep-list", "deep-value", "nan", "overflow", "color-object", "not-utf8", "effects-string"])
def test_bad_parameter_files_are_refused(tmp_path, params):
    f = tmp_path / "p.json"
    f.write_bytes(params.encode("utf-8", "surrogateescape") if params != "\xff" else b"\xff")
    code, _, err = cli("process", DEMO, "-o", tmp_path / "o", "--params", f, *SMALL)
    refused(code, err, "p.json")


@pytest.mark.parametrize("config", [
    "[]", '{"rules": []}', '{"rules": {"edges-smooth": []}}', '{"rules": {"edges-smooth": {"severity": 3}}}',
    '{"rules": {"edges-smooth": {"thresholds": {"max_roughness_px": "x"}}}}',
    '{"rules": {"edges-smooth": {"thresholds": {"max_roughness_px": NaN}}}}',
    '{"rules": {"edges-smooth": {"thresholds": []}}}', '{"sweep": "yaw=0:90:45"}', '{"sweep": [1, 2]}',
    '{"sweep": []}', '"text"', "[" * 50000 + "]" * 50000, '{"rulez": {"edges-smooth": {"severity": "error"}}}',
    '{"rules": {"edges-smooth": {"severty": "error"}}}',
], ids=["list", "rules-list", "rule-list", "severity-int", "threshold-string", "threshold-nan", "thresholds-list",
        "sweep-string", "sweep-numbers", "sweep-empty", "string", "deep", "misspelt-key", "misspelt-setting"])
def test_bad_validate_configs_are_refused(tmp_path, config):
    f = tmp_path / "c.json"
    f.write_text(config)
    code, _, err = cli("validate", DEMO, "--config", f, "--size", "32")
    refused(code, err, "c.json")
    # kirikomi batch's validate step reads its --config the same way, before it plans anything
    code, _, err = cli("batch", DEMO, "-o", tmp_path / "o", "--steps", "validate", "--config", f,
                       "--plan", tmp_path / "plan.json")
    refused(code, err, "c.json")
    assert not (tmp_path / "plan.json").exists()


@pytest.mark.parametrize("kind", ["fifo", "dev-zero"])
def test_batch_config_that_is_a_special_file_is_refused_without_hanging(tmp_path, kind):
    target = tmp_path / "c.json"
    if kind == "fifo":
        os.mkfifo(target)
    else:
        target.symlink_to("/dev/zero")
    code, _, err = cli("batch", DEMO, "-o", tmp_path / "o", "--config", target, "--plan", tmp_path / "plan.json",
                       timeout=20)
    refused(code, err, "c.json")


def test_batch_refuses_an_unknown_rule_before_it_plans(tmp_path):
    code, _, err = cli("batch", DEMO, "-o", tmp_path / "o", "--steps", "validate", "--rules", "no-such-rule",
                       "--plan", tmp_path / "plan.json")
    refused(code, err, "no-such-rule")
    assert not (tmp_path / "plan.json").exists()


# ---------------------------------------------------------------------------------------------------
# validate: each asset its own status; the report always written
# ---------------------------------------------------------------------------------------------------
def test_validate_a_folder_with_broken_files_reports_each(tmp_path):
    folder = tmp_path / "characters"
    folder.mkdir()
    shutil.copy(FIXTURES / "validation" / "clean" / "demo.usda", folder / "good.usda")
    shutil.copytree(FIXTURES / "validation" / "clean" / "masks", folder / "masks")
    (folder / "good.usda").write_text((folder / "good.usda").read_text().replace(
        "@../shared/", f"@{FIXTURES / 'validation' / 'shared'}/"))
    (folder / "corrupt.usda").write_text("#usda 1.0\ndef Xform \"A\" {\n  int x = [\n")
    (folder / "truncated.glb").write_bytes(DEMO.read_bytes()[:5000])
    (folder / "unreadable.glb").write_bytes(DEMO.read_bytes())
    (folder / "unreadable.glb").chmod(0)
    os.mkfifo(folder / "pipe.glb")
    report = tmp_path / "r.json"
    code, out, err = cli("validate", folder, "--json", report, "--html", tmp_path / "r.html", "--size", "48",
                         "--sweep", "yaw=0:180:90", timeout=300)
    assert code == 2, err
    data = json.loads(report.read_text())
    status = {Path(a["path"]).name: a["status"] for a in data["assets"]}
    assert status["good.usda"] in ("passed", "warnings"), data
    for name in ("corrupt.usda", "truncated.glb", "pipe.glb") + (() if os.geteuid() == 0 else ("unreadable.glb",)):
        assert status[name] == "error", (name, data)
    assert (tmp_path / "r.html").is_file()
    assert "Traceback" not in err


def test_validate_keeps_going_past_a_loader_that_crashes(tmp_path, monkeypatch):
    """An unexpected exception in one asset (a bug, not a bad file) is that asset's error, not the run's end."""
    import kirikomi_assets.validate as v

    real = v.prepare

    def flaky(path, options):
        if "boom" in str(path):
            raise ZeroDivisionError("a bug")
        return real(path, options)

    monkeypatch.setattr(v, "prepare", flaky)
    shutil.copy(DEMO, tmp_path / "boom.glb")
    report = tmp_path / "r.json"
    code, _, err = cli("validate", tmp_path / "boom.glb", FIXTURES / "demo_small.glb", "--json", report,
                       "--size", "32", "--sweep", "yaw=0")
    assert code == 2
    assets = json.loads(report.read_text())["assets"]
    assert assets[0]["status"] == "error" and "ZeroDivisionError" in assets[0]["error"]
    assert assets[1]["status"] in ("passed", "warnings", "failed")


def test_a_data_uri_image_is_still_read(tmp_path):
    """The hardening keeps the normal cases: an embedded data: URI texture is decoded."""
    src = tmp_path / "asset"
    uri = "data:image/png;base64," + base64.b64encode(png_bytes(color=(255, 255, 0))).decode()
    path = _textured_gltf(src, uri)
    code, out, err = cli("process", path, "-o", tmp_path / "out", *SMALL)
    assert code == 0, err


@pytest.mark.parametrize("exchange", [True, False], ids=["renameat2", "fallback"])
def test_commit_replaces_the_folder_whole_with_and_without_renameat2(tmp_path, monkeypatch, exchange):
    from kirikomi_assets import files

    if not exchange:
        monkeypatch.setattr(files, "_exchange", lambda a, b: False)
    else:
        probe_a, probe_b = tmp_path / "a", tmp_path / "b"
        probe_a.mkdir(), probe_b.mkdir()
        if not files._exchange(probe_a, probe_b):
            pytest.skip("renameat2(RENAME_EXCHANGE) is not available here")
        probe_a.rmdir(), probe_b.rmdir()
    out = tmp_path / "out"
    with files.staged_directory(out) as stage:
        (stage / "old.txt").write_text("1")
        (stage / "sub").mkdir()
        (stage / "sub" / "old.png").write_text("1")
    with files.staged_directory(out) as stage:
        (stage / "new.txt").write_text("2")
    assert sorted(p.name for p in out.iterdir()) == [files.MANIFEST, "new.txt"]
    assert json.loads((out / files.MANIFEST).read_text())["files"] == ["new.txt"]
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


def test_an_empty_existing_folder_may_be_the_output(tmp_path):
    (tmp_path / "out").mkdir()
    assert cli("process", DEMO, "-o", tmp_path / "out", *SMALL)[0] == 0
    assert (tmp_path / "out" / "summary.json").is_file()


def test_a_layers_mask_path_never_becomes_an_output_path(tmp_path):
    """A layer may name its mask with ``..`` in the path (``art/../art/m.png``, inside its folder, so it is
    read); re-attaching the layer elsewhere writes the mask as ``masks/m.png`` under the new layer, never at
    the path as written (which could climb out of the new folder)."""
    geo = tmp_path / "geo"
    geo.mkdir()
    shutil.copy(DEMO_USDA, geo / "demo.usda")
    layer_dir = tmp_path / "setup"
    assert cli("attach", geo / "demo.usda", "-o", layer_dir / "k.usda", "--mask-size", "32")[0] == 0
    (layer_dir / "art").mkdir()
    shutil.copy(layer_dir / "masks" / "Hair_mask.png", layer_dir / "art" / "m.png")
    text = (layer_dir / "k.usda").read_text().replace("@masks/Hair_mask.png@", "@art/../art/m.png@")
    (layer_dir / "k.usda").write_text(text)
    out = tmp_path / "deep" / "again"
    before = snapshot(tmp_path)
    code, _, err = cli("attach", layer_dir / "k.usda", "-o", out / "k2.usda")
    assert code == 0, err
    after = snapshot(tmp_path)
    assert {k: v for k, v in after.items() if k in before} == before, "a file outside -o changed"
    assert all(p.startswith("deep/again") or p == "deep" for p in set(after) - set(before)), set(after) - set(before)
    assert (out / "masks" / "m.png").is_file()
    assert "@masks/m.png@" in (out / "k2.usda").read_text()


def _special_layer(path: Path, kind: str) -> Path:
    """What a layer path may name that USD must never open: a FIFO, a device, a folder, or a text layer nested
    3,000 deep (USD's parser recurses per level)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "dev-zero":
        path.symlink_to("/dev/zero")
    elif kind == "directory":
        path.mkdir()
    else:
        path.write_text("#usda 1.0\n" + 'def "a" {' * 3000 + "}" * 3000 + "\n")
    return path


@pytest.mark.parametrize("kind", ["fifo", "dev-zero", "directory"])
@pytest.mark.parametrize("arc", ["subLayers", "references", "payload"])
def test_usd_composition_arcs_to_special_files_are_refused_without_hanging(tmp_path, kind, arc):
    _special_layer(tmp_path / "in" / "special.usda", kind)
    text = DEMO_USDA.read_text()
    if arc == "subLayers":
        text = text.replace('defaultPrim = "Character"',
                            'defaultPrim = "Character"\n    subLayers = [@./special.usda@]')
    else:
        keyword = "references" if arc == "references" else "payload"
        text = text.replace('def Mesh "Hair" (', f'def Mesh "Hair" (\n        prepend {keyword} = @./special.usda@')
    (tmp_path / "in" / "asset.usda").write_text(text)
    code, _, err = cli("inspect", tmp_path / "in" / "asset.usda", "--json", timeout=20)
    refused(code, err, "special.usda")


def test_validate_writes_its_report_even_when_nothing_was_found(tmp_path):
    (tmp_path / "empty").mkdir()
    code, _, err = cli("validate", tmp_path / "empty", "--json", tmp_path / "r.json")
    refused(code, err, "no assets")
    assert json.loads((tmp_path / "r.json").read_text())["summary"]["assets"] == 0


def test_validate_report_must_not_replace_an_input(tmp_path):
    shutil.copy(DEMO, tmp_path / "a.glb")
    before = snapshot(tmp_path)
    code, _, err = cli("validate", tmp_path / "a.glb", "--json", tmp_path / "a.glb")
    refused(code, err, "a.glb", "input")
    assert snapshot(tmp_path) == before


def test_the_hardened_reader_keeps_the_spec_defaults(tmp_path):
    """baseColorFactor defaults to 1 where pbrMetallicRoughness exists (the old reader's pygltflib did this;
    Godette's textured logo and backpack depend on it); a material without the block previews light grey."""
    from kirikomi_assets.io.gltf import read_gltf

    doc, blob = read_glb(DEMO)
    doc["materials"][0]["pbrMetallicRoughness"].pop("baseColorFactor")
    doc["materials"][1].pop("pbrMetallicRoughness")
    character = read_gltf(write_glb(tmp_path / "d.glb", doc, blob))
    assert character.materials[0].base_color == (1.0, 1.0, 1.0)
    assert character.materials[1].base_color == (0.8, 0.8, 0.8)
    assert character.materials[2].base_color == pytest.approx((0.1, 0.16, 0.42))


def test_batch_planning_never_opens_a_fifo_layer(tmp_path):
    """kirikomi batch hashes an asset's dependencies before any unit runs: a FIFO sublayer must not hang it."""
    from kirikomi_assets.batch.settings import asset_files
    from kirikomi_assets.errors import InputError
    from kirikomi_assets.io import input_files

    os.mkfifo(tmp_path / "pipe.usda")
    asset = tmp_path / "a.usda"
    asset.write_text(DEMO_USDA.read_text().replace('defaultPrim = "Character"',
                                                   'defaultPrim = "Character"\n    subLayers = [@./pipe.usda@]'))
    from .hostile import time_limit

    with time_limit(20):
        assert asset_files(asset) == [asset]  # the loader reports the FIFO; planning just does not hang
        with pytest.raises(InputError, match="FIFO"):
            input_files(asset)


def test_a_batch_out_written_before_batches_were_marked_is_still_taken(tmp_path, monkeypatch):
    """0.1.0 batches left OUT/.batch and a batch.json kirikomi wrote, but no marker: a re-run keeps its cache."""
    from kirikomi_assets.errors import InputError
    from kirikomi_assets.files import check_batch_dir, mark_batch_dir

    old = tmp_path / "old"
    (old / ".batch").mkdir(parents=True)
    (old / "batch.json").write_text(json.dumps({"version": 1, "tool": "kirikomi_assets 0.1.0"}))
    assert check_batch_dir(old) == old
    mark_batch_dir(old)
    assert (old / ".kirikomi-batch.json").is_file()
    fake = tmp_path / "fake"  # a user's folder that merely looks like one
    (fake / ".batch").mkdir(parents=True)
    (fake / "batch.json").write_text('{"mine": 1}')
    with pytest.raises(InputError, match="kirikomi did not write"):
        check_batch_dir(fake)


def test_a_second_layer_in_a_folder_never_replaces_what_the_first_uses(tmp_path):
    """attach A -o d/a.usda, then attach B -o d/b.usda: b's geometry.usdc and masks would replace a's, and a.usda
    would show B's character. Refused naming a.usda; the same attach again still replaces its own files."""
    folder = tmp_path / "d"
    assert cli("attach", DEMO, "-o", folder / "a.usda", "--mask-size", "32", "-q")[0] == 0
    before = snapshot(tmp_path)
    code, _, err = cli("attach", FIXTURES / "variants" / "vrm1.vrm", "-o", folder / "b.usda", "--mask-size", "32",
                       "-q")
    refused(code, err, "a.usda", "geometry.usdc", "folder of its own")
    assert snapshot(tmp_path) == before
    assert cli("attach", DEMO, "-o", folder / "a.usda", "--mask-size", "32", "-q")[0] == 0
    assert cli("attach", FIXTURES / "variants" / "vrm1.vrm", "-o", tmp_path / "e" / "b.usda", "--mask-size", "32",
               "-q")[0] == 0


def test_an_up_axis_usd_does_not_define_is_warned_about(tmp_path):
    asset = tmp_path / "w.usda"
    asset.write_text(DEMO_USDA.read_text().replace('upAxis = "Y"', 'upAxis = "W"', 1))
    code, _, err = cli("inspect", asset)
    assert code == 0 and "upAxis is 'W', which USD does not define (Y or Z); read as Y" in err, err


def test_a_stored_value_out_of_range_is_named_with_its_layer_and_prim(tmp_path):
    assert cli("attach", DEMO, "-o", tmp_path / "s" / "k.usda", "--mask-size", "32")[0] == 0
    layer = tmp_path / "s" / "k.usda"
    text = layer.read_text()
    assert "double kirikomi:opacity = 0.8" in text
    layer.write_text(text.replace("double kirikomi:opacity = 0.8", "double kirikomi:opacity = 7"))
    code, _, err = cli("preview", layer, "-o", tmp_path / "p", *SMALL)
    refused(code, err, f"{layer}: /Character: parameter 'opacity' must lie in [0, 1], got 7")


def test_brackets_in_a_folder_name_do_not_widen_where_masks_are_read(tmp_path, secret):
    """Every real path was cut at its first '[' (package syntax), so a layer in 'pack[1]/' could read from the
    folder above. Only a '.usdz[' entry is package syntax."""
    folder, _ = secret
    setup = tmp_path / "pack[1]"
    assert cli("attach", DEMO, "-o", setup / "k.usda", "--mask-size", "32")[0] == 0
    shutil.copy(folder / "secret.png", tmp_path / "outside.png")
    text = (setup / "k.usda").read_text()
    mask = next(line.split("@")[1] for line in text.splitlines() if "kirikomi:mask" in line)
    (setup / "k.usda").write_text(text.replace(f"@{mask}@", "@../outside.png@"))
    code, _, err = cli("preview", setup / "k.usda", "-o", tmp_path / "p", *SMALL)
    refused(code, err, "outside.png", "outside the asset's folder")


def test_depth_composed_by_references_is_refused_not_crashed(tmp_path):
    """Chains each under the per-layer limit, each ending in a reference to the next: the composed stage
    nested 38,000 deep and USD's transform query crashed. The composed depth is checked too."""
    from kirikomi_assets.io.usd import MAX_NESTING

    chain, chains = MAX_NESTING - 100, 2
    lines = ["#usda 1.0\n"]
    for k in range(chains):
        for i in range(chain):
            ref = f' (\n    references = </C{k + 1}>\n)' if i == chain - 1 and k + 1 < chains else ""
            lines.append(f'def Xform "{"C" + str(k) if i == 0 else "x" + str(i)}"{ref}\n{{\n')
        lines.append("}\n" * chain)
    asset = tmp_path / "refs.usda"
    asset.write_text("".join(lines))
    code, _, err = cli("inspect", asset)
    refused(code, err, "refs.usda", "composed prims nest")


def test_one_file_named_for_two_reports_is_refused(tmp_path):
    code, _, err = cli("validate", DEMO, "--json", tmp_path / "r", "--html", tmp_path / "r")
    refused(code, err, "--json and --html name one file")
    assert not (tmp_path / "r").exists()


def test_a_name_with_a_newline_cannot_add_a_line_to_an_error(tmp_path):
    doc, blob = read_glb(DEMO)
    doc["nodes"][0]["name"] = "Head\npassed    all.usda  (0 errors, 0 warnings)"
    code, _, err = cli("fit", write_glb(tmp_path / "nl.glb", doc, blob), "--hair", "nosuch")
    assert code == 2 and err.count("\n") == 1, err


@pytest.mark.parametrize("edit", [lambda u: u.update(deps="x"), lambda u: u.update(kind="report"),
                                  lambda u: u.update(deps=["nope/prepare"])])
def test_a_plan_unit_of_an_unknown_kind_or_dependency_is_refused(tmp_path, edit):
    out, plan_file = tmp_path / "farm" / "out", tmp_path / "plan.json"
    assert cli("batch", DEMO, "-o", out, "--plan", plan_file, "--views", "front", "--size", "16")[0] == 0
    plan = json.loads(plan_file.read_text())
    task = next(t for t in plan["tasks"] if t["id"].endswith("/views0") or t["id"].endswith("/prepare"))
    edit(task["unit"])
    plan_file.write_text(json.dumps(plan))
    code, _, err = cli("batch-unit", plan_file, task["id"])
    refused(code, err, "plan.json", "a plan's units are of the kinds")


def test_a_folders_kirikomi_marker_is_never_a_commands_output(tmp_path):
    out = tmp_path / "o"
    assert cli("process", DEMO, "-o", out, *SMALL)[0] == 0
    before = (out / ".kirikomi-output.json").read_bytes()
    code, _, err = cli("validate", DEMO, "--json", out / ".kirikomi-output.json", "--size", "16", "--sweep", "yaw=0")
    refused(code, err, "marker of a folder kirikomi writes")
    assert (out / ".kirikomi-output.json").read_bytes() == before


def _clips(asset: str) -> str:
    """A Hair prim's value clips metadata naming ``asset`` (USD text: one entry per line)."""
    return ("        clips = {\n            dictionary default = {\n"
            f"                asset[] assetPaths = [{asset}]\n"
            '                string primPath = "/Clip"\n'
            "                double2[] active = [(0, 0)]\n                double2[] times = [(0, 0)]\n"
            "            }\n        }\n")


@pytest.mark.parametrize("kind", ["fifo", "dev-zero", "deep"])
@pytest.mark.parametrize("arc", ["format-args", "clips", "legacy-clips"])
def test_usd_arcs_the_dependency_list_misses_are_checked_before_usd_opens_them(tmp_path, kind, arc):
    """A sublayer named with ':SDF_FORMAT_ARGS:' did not resolve as written, and value clips are no composition
    dependency: both slipped past the checks, and a FIFO hung every command, a 60,000-deep layer crashed it."""
    _special_layer(tmp_path / "in" / "special.usda", kind)
    text = DEMO_USDA.read_text()
    if arc == "format-args":
        text = text.replace('defaultPrim = "Character"',
                            'defaultPrim = "Character"\n    subLayers = [@./special.usda:SDF_FORMAT_ARGS:a=b@]')
    elif arc == "clips":
        text = text.replace('def Mesh "Hair" (', 'def Mesh "Hair" (\n' + _clips("@./special.usda@"))
    else:
        text = text.replace('def Mesh "Hair" (', 'def Mesh "Hair" (\n        asset[] clipAssetPaths = '
                            '[@./special.usda@]\n        string clipPrimPath = "/Clip"\n'
                            '        double2[] clipActive = [(0, 0)]')
    (tmp_path / "in" / "asset.usda").write_text(text)
    code, _, err = cli("inspect", tmp_path / "in" / "asset.usda", "--json", timeout=20)
    refused(code, err, "special.usda")


def test_value_clips_from_regular_files_still_compose_and_templates_are_refused(tmp_path):
    (tmp_path / "clip.usda").write_text('#usda 1.0\ndef "Clip" { }\n')
    text = DEMO_USDA.read_text().replace('def Mesh "Hair" (', 'def Mesh "Hair" (\n' + _clips("@./clip.usda@"))
    (tmp_path / "asset.usda").write_text(text)
    code, out, err = cli("inspect", tmp_path / "asset.usda", "--json")
    assert code == 0, err
    (tmp_path / "templated.usda").write_text(text.replace(
        "asset[] assetPaths = [@./clip.usda@]", "asset templateAssetPath = @./clip.###.usda@"))
    code, _, err = cli("inspect", tmp_path / "templated.usda", "--json")
    refused(code, err, "template")


def test_an_unclosed_usd_comment_or_string_runs_to_the_end_of_the_file():
    """Each unclosed '/*' rescanned the rest of the file: 400 KB of them took 197 s before the refusal. An unclosed
    opener now ends the scan in one match (what USD's parser would refuse anyway)."""
    from kirikomi_assets.io.usd import _USDA_SKIP, usda_nesting

    for rest in (b"/* " * 40000, b'""" ' + b"{ " * 40000, b"''' " + b"{ " * 40000, b"@@@ " + b"{ " * 40000):
        data = b"#usda 1.0\n{\n" + rest
        first = _USDA_SKIP.search(data, 10)  # after the "#usda 1.0" line, itself a comment to USD's scan
        assert first.start() == 12 and first.end() == len(data), rest[:4]
        assert usda_nesting(data) == 1
    assert usda_nesting(b"#usda 1.0\n{ /* closed */ { } }") == 2


def _broken_png() -> bytes:
    """A 64 x 64 PNG whose IDAT length field is halved: Pillow identifies it, then raises SyntaxError on load."""
    data = bytearray(png_bytes(64, 64))
    at = data.index(b"IDAT") - 4
    (length,) = struct.unpack_from(">I", data, at)
    struct.pack_into(">I", data, at, length // 2)
    return bytes(data)


def test_a_broken_texture_costs_the_preview_its_colours_and_a_broken_mask_is_one_line(tmp_path):
    """Pillow raises SyntaxError, NotImplementedError or AttributeError on some broken files: those were
    tracebacks (exit 1) where OSError was a warning or a one-line error."""
    folder = tmp_path / "in"
    folder.mkdir()
    (folder / "hair.png").write_bytes(_broken_png())
    asset = _textured_gltf(folder, "hair.png")
    code, _, err = cli("process", asset, "-o", tmp_path / "out", "-q")
    assert code == 0 and "Traceback" not in err and "not an image the preview can decode" in err, err
    (tmp_path / "mask.png").write_bytes(_broken_png())
    code, _, err = cli("process", DEMO, "-o", tmp_path / "out2", "--mask", tmp_path / "mask.png", "-q")
    refused(code, err, "mask.png", "not a readable image")


def test_one_image_on_many_materials_is_decoded_once_and_written_once(tmp_path):
    """3,000 materials on one texture decoded it 3,000 times (13 GB) and wrote 3,000 PNGs (118 s)."""
    from kirikomi_assets.io import load
    from kirikomi_assets.render import images

    doc, blob = read_glb(DEMO)
    doc["images"] = [{"uri": "data:image/png;base64," + base64.b64encode(png_bytes(64, 64)).decode()}]
    doc["textures"] = [{"source": 0}]
    doc["materials"] += [{"name": f"extra{k}", "pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}
                         for k in range(40)]
    doc["materials"][2]["pbrMetallicRoughness"]["baseColorTexture"] = {"index": 0}
    asset = write_glb(tmp_path / "in" / "asset.glb", doc, blob)
    calls = []
    real = images.decode_texture
    images.decode_texture = lambda *a, **k: calls.append(1) or real(*a, **k)
    try:
        character = load(asset)
    finally:
        images.decode_texture = real
    assert len(calls) == 1
    textured = [m.texture for m in character.materials if m.texture is not None]
    assert len(textured) == 41 and all(t is textured[0] for t in textured)
    code, _, err = cli("process", asset, "-o", tmp_path / "out", "-q")
    assert code == 0, err
    assert len(list((tmp_path / "out" / "textures").iterdir())) == 1


def test_more_meshes_than_the_renderer_indexes_is_one_line(monkeypatch, demo_setup):
    """50,000 nodes of a one-triangle mesh overflowed the renderer's int16 part index (a traceback)."""
    from kirikomi_assets.errors import InputError
    from kirikomi_assets.render import scene

    character, setup = demo_setup
    monkeypatch.setattr(scene, "MAX_PARTS", len([p for p in character.parts if len(p.faces)]) - 1)
    with pytest.raises(InputError, match="meshes with triangles; the renderer draws at most"):
        scene.RenderScene(character, setup)


def test_primitives_sharing_one_vertex_accessor_count_all_of_it_in_the_memory_budget(tmp_path, monkeypatch):
    """Each primitive keeps every vertex of its accessor: 1,500 primitives on one 1.4M-vertex accessor (195 KB)
    filled 13 GB, since the budget counted only triangles."""
    from kirikomi_assets.errors import KirikomiError
    from kirikomi_assets.io import load

    doc, blob = read_glb(DEMO)
    hair = doc["meshes"][2]["primitives"][0]
    # one triangle each, on all of the hair's vertices
    offset = len(blob) + (-len(blob)) % 4
    blob = blob + b"\0" * (offset - len(blob)) + struct.pack("<3H2x", 0, 1, 2)
    doc["buffers"][0]["byteLength"] = len(blob)
    doc["bufferViews"].append({"buffer": 0, "byteOffset": offset, "byteLength": 6})
    doc["accessors"].append({"bufferView": len(doc["bufferViews"]) - 1, "componentType": 5123, "count": 3,
                             "type": "SCALAR"})
    one = {"attributes": {"POSITION": hair["attributes"]["POSITION"]}, "indices": len(doc["accessors"]) - 1}
    doc["meshes"].append({"name": "copies", "primitives": [dict(one) for _ in range(400)]})
    doc["nodes"].append({"name": "copies", "mesh": len(doc["meshes"]) - 1})
    doc["scenes"][doc.get("scene", 0)]["nodes"].append(len(doc["nodes"]) - 1)
    asset = write_glb(tmp_path / "asset.glb", doc, blob)
    vertices = doc["accessors"][hair["attributes"]["POSITION"]]["count"]
    # a budget the character and 400 triangles fit in, but not 400 x the hair's vertices
    monkeypatch.setenv("KIRIKOMI_MEMORY_GIB", str(200 * vertices * 256 / 1024**3))
    with pytest.raises(KirikomiError, match="vertices so far"):
        load(asset)


def test_names_with_line_breaks_or_lone_surrogates_print_on_one_line_and_write(tmp_path):
    """A node named 'Body\\nkirikomi inspect: error: FORGED' printed a line of its own; a lone surrogate in a
    name was a UnicodeEncodeError in inspect and in the glTF copy."""
    doc, blob = read_glb(DEMO)
    doc["nodes"][3]["name"] = "Body\nkirikomi inspect: error: FORGED LINE\n"
    doc["meshes"][3]["name"] = "Body\u2028x"
    doc["materials"][2]["name"] = "Hair\ud800"
    text = json.dumps(doc)  # ASCII JSON: the surrogate as the escape \ud800, as a hostile file has it
    assert "\\ud800" in text
    asset = tmp_path / "in" / "asset.glb"
    asset.parent.mkdir()
    asset.write_bytes(glb_bytes(doc, blob, json_bytes=text.encode("ascii")))
    code, out, err = cli("inspect", asset)
    assert code == 0 and "Traceback" not in err, err
    assert not any(line.startswith("kirikomi inspect: error: FORGED") for line in out.splitlines()), out
    assert "Body\\x0akirikomi inspect: error: FORGED LINE\\x0a" in out
    code, _, err = cli("process", asset, "-o", tmp_path / "out", "-q")
    assert code == 0 and "Traceback" not in err, err
    copy = read_glb(tmp_path / "out" / "asset_kirikomi.glb")[0]
    assert copy["materials"][2]["name"] == "Hair\ufffd"


def test_the_glb_copy_stores_a_file_once_and_names_each_image_by_its_bytes(tmp_path):
    """1,500 buffers (or images) naming one 8 MB file were copied 1,500 times into the output GLB (a MemoryError
    at 12 GB); a WebP or KTX2 image without a mimeType was labelled PNG (two glTF-Validator errors)."""
    folder = tmp_path / "in"
    folder.mkdir()
    doc, blob = read_glb(DEMO)
    (folder / "big.bin").write_bytes(os.urandom(1 << 20))
    webp = b"RIFF" + struct.pack("<I", 26) + b"WEBPVP8 " + b"\0" * 18
    (folder / "hair.webp").write_bytes(webp)
    (folder / "noise.png").write_bytes(png_bytes(8, 8))
    doc["images"] = [{"uri": "hair.webp"}] + [{"uri": "noise.png"} for _ in range(30)]
    doc["textures"] = [{"source": 0, "extensions": {"EXT_texture_webp": {"source": 0}}}]
    doc.setdefault("extensionsUsed", []).append("EXT_texture_webp")
    asset = write_gltf(folder, doc, blob)
    written = json.loads(asset.read_text())
    written["buffers"] += [{"uri": "big.bin", "byteLength": 1 << 20} for _ in range(50)]  # unused, one file
    asset.write_text(json.dumps(written))
    code, _, err = cli("process", asset, "-o", tmp_path / "out", "-q")
    assert code == 0, err
    out_doc, out_blob = read_glb(tmp_path / "out" / "asset_kirikomi.glb")
    assert len(out_blob) < len(blob) + (1 << 20) + 256 * 1024, "big.bin once, noise.png once"
    assert out_doc["images"][0]["mimeType"] == "image/webp"
    noise = out_doc["images"][1:31]
    assert {i["mimeType"] for i in noise} == {"image/png"} and len({i["bufferView"] for i in noise}) == 1


def _overlapping_usdz(path: Path, copies: int) -> Path:
    """A .usdz of the demo layer whose central directory lists its one member ``copies`` times (every entry at
    the same local header): a zip reader that reads each entry reads the member ``copies`` times."""
    import io
    import zipfile

    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_STORED) as package:
        package.writestr("root.usda", DEMO_USDA.read_bytes())
    data = buffer.getvalue()
    eocd = data.rindex(b"PK\x05\x06")
    cd_size, cd_offset = struct.unpack_from("<II", data, eocd + 12)
    central = data[cd_offset:cd_offset + cd_size]
    tail = bytearray(data[eocd:eocd + 22])
    struct.pack_into("<HHII", tail, 8, copies, copies, cd_size * copies, cd_offset)
    path.write_bytes(data[:cd_offset] + central * copies + bytes(tail))
    return path


def test_a_usdz_whose_entries_all_point_at_one_member_reads_it_once(tmp_path, monkeypatch):
    """2,000 central-directory entries on one 10 MB member made the nesting check read 20 GB (a MemoryError)."""
    import zipfile

    package = _overlapping_usdz(tmp_path / "overlap.usdz", 300)
    assert len(zipfile.ZipFile(package).infolist()) == 300
    reads = []
    real = zipfile.ZipFile.read
    monkeypatch.setattr(zipfile.ZipFile, "read", lambda self, name, pwd=None: reads.append(1) or real(self, name, pwd))
    from kirikomi_assets.io.usd import _nesting_problem

    assert _nesting_problem(str(package), str(package)) == ""
    assert len(reads) == 1


def test_usd_composition_that_multiplies_meshes_counts_against_the_memory_budget(tmp_path, monkeypatch):
    """A 470 KB layer of 2,000 internal references to one mesh loaded 2,000 meshes (2.3 GB, minutes; 8,000 ran
    past 15 minutes): the USD reader now counts the composed triangles and points as the glTF reader does."""
    from kirikomi_assets.errors import KirikomiError
    from kirikomi_assets.io import load

    copies = "".join(f'    def "Copy{k}" (\n        references = </Character/Hair>\n    )\n    {{\n    }}\n'
                     for k in range(30))
    text = DEMO_USDA.read_text()
    at = text.rindex("}")  # inside the root prim's block, as its last children
    (tmp_path / "copies.usda").write_text(text[:at] + copies + text[at:])
    assert len(load(tmp_path / "copies.usda").parts) > 30
    monkeypatch.setenv("KIRIKOMI_MEMORY_GIB", "0.02")
    with pytest.raises(KirikomiError, match="points so far"):
        load(tmp_path / "copies.usda")


def test_a_broken_layer_outside_the_assets_folder_is_not_quoted(tmp_path):
    """USD's parse errors quote the file: a sublayer naming any file elsewhere made kirikomi print its lines."""
    (tmp_path / "private").mkdir()
    (tmp_path / "private" / "secret.usda").write_text("#usda 1.0\nSECRET-LINE {{{\n")
    (tmp_path / "asset").mkdir()
    text = DEMO_USDA.read_text().replace('defaultPrim = "Character"',
                                         'defaultPrim = "Character"\n    subLayers = [@../private/secret.usda@]')
    (tmp_path / "asset" / "a.usda").write_text(text)
    code, out, err = cli("inspect", tmp_path / "asset" / "a.usda")
    refused(code, err, "secret.usda", "not quoted")
    assert "SECRET" not in err + out
    # a broken layer beside the asset is its own: USD's message is kept
    (tmp_path / "asset" / "mine.usda").write_text("#usda 1.0\nMINE-LINE {{{\n")
    (tmp_path / "asset" / "b.usda").write_text(text.replace("../private/secret.usda", "./mine.usda"))
    code, _, err = cli("inspect", tmp_path / "asset" / "b.usda")
    refused(code, err, "mine.usda")
    assert "not quoted" not in err


def test_buffers_naming_one_file_with_different_lengths_keep_their_own_bytes(tmp_path):
    """The copy stored a file once per name, cut to the first buffer's length: a longer second buffer's views
    then pointed past the end of the binary chunk (review of the dedupe)."""
    from kirikomi_assets.io.gltf import GltfDocument

    (tmp_path / "a.bin").write_bytes(bytes(range(200)))
    doc = {"asset": {"version": "2.0"}, "buffers": [{"uri": "a.bin", "byteLength": 12},
                                                    {"uri": "a.bin", "byteLength": 200}],
           "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 12},
                           {"buffer": 1, "byteOffset": 100, "byteLength": 12}]}
    source = GltfDocument(tmp_path / "x.gltf", doc)
    packed, blob = source.packed()
    for k in range(2):
        view = packed["bufferViews"][k]
        start = view["byteOffset"]
        assert bytes(blob[start:start + view["byteLength"]]) == bytes(range(100 * k, 100 * k + 12))


def test_memory_running_out_while_decoding_is_not_an_unreadable_image(monkeypatch):
    from kirikomi_assets.io import resources
    from kirikomi_assets.render.images import decode_texture

    def out_of_memory(raw):
        raise MemoryError

    monkeypatch.setattr(resources, "open_image", out_of_memory)
    with pytest.raises(MemoryError):
        decode_texture(png_bytes())


def test_sigterm_stops_a_run_as_ctrl_c_does(tmp_path):
    """SIGTERM (what a farm, CI or timeout sends to cancel a job) killed the process outright: its staging
    folder and lock file stayed beside OUT, with no word. It now stops the run the way Ctrl+C does."""
    out = tmp_path / "out"
    script = (f"import os, signal, sys; sys.argv = ['kirikomi', 'process', {str(DEMO)!r}, '-o', {str(out)!r}, "
              f"'--size', '16', '--views', 'front', '--mask-size', '32', '-q']\n"
              "import kirikomi_assets.pipeline as p\n"
              "real = p.write_previews\n"
              "def term(*a, **k):\n    real(*a, **k); os.kill(os.getpid(), signal.SIGTERM)\n"
              "p.write_previews = term\n"
              "from kirikomi_assets.cli import main; sys.exit(main(sys.argv[1:]))\n")
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert r.returncode == 143 and r.stderr.strip() == "kirikomi: terminated (SIGTERM)", r.stderr
    assert not list(tmp_path.iterdir()), "no OUT, staging folder or lock file"


def test_sigterm_stops_a_parallel_validation_without_finishing_the_queue(tmp_path):
    """validate --jobs 2 under SIGTERM left the pool's 'with' block, which waits for every queued file: 9 s for
    twelve small files, a farm's grace period for a folder. The queue is cancelled and the workers stopped."""
    import signal
    import time

    for k in range(40):  # a queue of ~15 s of work on two workers
        shutil.copy(DEMO, tmp_path / f"a{k}.glb")
    run = subprocess.Popen([sys.executable, "-m", "kirikomi_assets.cli", "validate", str(tmp_path), "--jobs", "2",
                            "--size", "96"], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True,
                           env={**os.environ, "KIRIKOMI_CACHE": str(tmp_path / "cache")})
    try:
        while "validated" not in run.stderr.readline():
            pass
        run.send_signal(signal.SIGTERM)
        sent = time.monotonic()
        rest = run.stderr.read()
        assert run.wait(timeout=120) == 143
        waited = time.monotonic() - sent
    finally:
        if run.poll() is None:
            run.kill()
    assert rest.strip().splitlines()[-1] == "kirikomi: terminated (SIGTERM)", rest
    # a stop, not the rest of the queue worked through first (a bound 40x what it takes, not a benchmark)
    assert waited < 8.0, waited


_SKEL = '''#usda 1.0
def SkelRoot "C"
{
    def Skeleton "Skel"
    {
        uniform token[] joints = [JOINTS]
        REST
    }
    def Mesh "Hair" (prepend apiSchemas = ["SkelBindingAPI"])
    {
        int[] faceVertexCounts = [3]
        int[] faceVertexIndices = [0, 1, 2]
        point3f[] points = [(0, 0, 0), (1, 0, 0), (0, 1, 0)]
        rel skel:skeleton = </C/Skel>
    }
}
'''
_IDENTITY = "((1,0,0,0),(0,1,0,0),(0,0,1,0),(0,0,0,1))"


@pytest.mark.parametrize("joints, rest, named", [
    ('"Root/Head"', f"uniform matrix4d[] restTransforms = [{_IDENTITY}]", "names a parent 'Root'"),
    ('"Head"', "", "1 joints have 0 transforms"),
    ('"Head", "Head"', f"uniform matrix4d[] restTransforms = [{_IDENTITY}, {_IDENTITY}]", "listed twice"),
])
def test_a_skeleton_with_joints_usd_cannot_order_is_named(tmp_path, joints, rest, named):
    """A joint whose parent path is not among the joints, no restTransforms, a joint listed twice: a ValueError or
    IndexError traceback from the skeleton reader (fuzzing)."""
    path = tmp_path / "skel.usda"
    path.write_text(_SKEL.replace("JOINTS", joints).replace("REST", rest))
    code, _, err = cli("inspect", path, timeout=30)
    refused(code, err, "skeleton /C/Skel", named)


def test_a_zip_version_python_cannot_read_is_usd_s_to_refuse(tmp_path):
    """A .usdz whose entry says it needs zip version 12.7 raised NotImplementedError from the nesting check."""
    import io
    import zipfile

    raw = io.BytesIO()
    with zipfile.ZipFile(raw, "w", zipfile.ZIP_STORED) as package:
        package.writestr("a.usda", '#usda 1.0\ndef Mesh "M"\n{\n}\n')
    data = bytearray(raw.getvalue())
    data[4] = 127  # the local header's 'version needed to extract'
    central = data.index(b"PK\x01\x02")
    data[central + 6] = 127  # ... and the central directory's
    path = tmp_path / "v.usdz"
    path.write_bytes(bytes(data))
    code, out, err = cli("inspect", path, timeout=30)
    assert code in (0, 2) and "Traceback" not in err + out, err


def test_a_nan_in_a_vertex_no_triangle_uses_does_not_stop_the_gltf_copy(tmp_path):
    """The copy's POSITION bounds took NaN from a vertex no triangle uses: 'Out of range float values are not JSON
    compliant', a traceback (fuzzing). The bounds are the finite rows'."""
    import numpy as np

    from kirikomi_assets.demo import DemoOptions, generate_demo
    from kirikomi_assets.io.gltf import write_glb as write_character

    character = generate_demo(DemoOptions(faces=3000))
    hair = character.part("Hair")
    hair.vertices = np.vstack([hair.vertices, [[np.nan, np.nan, np.nan]]])
    hair.uvs = np.vstack([hair.uvs, [[0.0, 0.0]]])
    hair.uvs[:, :] = 0.0  # unusable UVs: unwrapped, so the copy re-indexes the primitive
    asset = write_character(character, tmp_path / "nan.glb")
    code, _, err = cli("process", asset, "-o", tmp_path / "o", "--size", "32", "--mask-size", "64", timeout=120)
    assert code == 0 and "Traceback" not in err, err
    doc = read_glb(next((tmp_path / "o").glob("*_kirikomi.glb")))[0]
    assert all(np.all(np.isfinite(a.get("min", [0]))) for a in doc["accessors"])


def test_hair_far_out_or_huge_is_unwrapped_not_looped_on(tmp_path, monkeypatch):
    """xatlas loops forever on coordinates of 1e15 and more: a 1.6 KB file with hair of radius 1e20 and no UVs hung
    'process' (fuzzing). Such a mesh is centred and scaled before the unwrap; an ordinary one goes as it is."""
    import numpy as np

    from kirikomi_assets.demo import DemoOptions, generate_demo
    from kirikomi_assets.io.gltf import write_glb as write_character
    from kirikomi_assets.masks import _xatlas_positions

    ordinary = generate_demo(DemoOptions(faces=3000)).part("Hair").rest
    assert np.array_equal(_xatlas_positions(ordinary), ordinary.astype(np.float32))
    character = generate_demo(DemoOptions(faces=3000))
    for part in character.parts:
        part.vertices = part.vertices * 1e18
    character.part("Hair").uvs = None
    asset = write_character(character, tmp_path / "huge.glb")
    monkeypatch.setenv("KIRIKOMI_CACHE", str(tmp_path / "cache"))  # not unwrapped before
    code, _, err = cli("process", asset, "-o", tmp_path / "o", *SMALL, timeout=120)
    assert code == 0, err


def test_a_character_of_thousands_of_meshes_is_refused_by_its_count():
    """2,000 references to one character (8,004 meshes, a 400 KB file) or 20,000 one-triangle nodes ran detection
    for hours: its checks compare parts pairwise (fuzzing). More than MAX_MESH_PARTS is one line naming the count."""
    import numpy as np

    from kirikomi_assets.character import Character, MeshPart
    from kirikomi_assets.errors import InputError
    from kirikomi_assets.fit import detect_and_fit
    from kirikomi_assets.limits import MAX_MESH_PARTS

    triangle = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    parts = [MeshPart(f"Hair_{k}", f"/Hair_{k}", triangle + [k, 0, 0], np.array([[0, 1, 2]]))
             for k in range(MAX_MESH_PARTS + 1)]
    with pytest.raises(InputError, match=f"{MAX_MESH_PARTS + 1:,} meshes"):
        detect_and_fit(Character(source="many.glb", format="gltf", parts=parts, materials=[]))


@pytest.mark.parametrize("colours", ["red", "gradient", "white", "hdr"])
def test_vertex_colours_tint_the_preview_and_the_automatic_band(tmp_path, colours):
    """Red COLOR_0 hair on a white material previewed white, with a near-white automatic band that hardly showed
    (a trial's). glTF multiplies the base colour by COLOR_0: the mesh now previews with its mean vertex colour
    times the base colour and the band is made from that; colours that vary (a gradient, which previews flat)
    are said once; white ones change nothing."""
    import numpy as np

    from kirikomi_assets.band_color import hair_color
    from kirikomi_assets.pipeline import load_setup

    doc, blob = read_glb(DEMO)
    mesh = next(k for k, m in enumerate(doc["meshes"]) if m["name"] == "Hair")
    primitive = doc["meshes"][mesh]["primitives"][0]
    doc["materials"][primitive["material"]]["pbrMetallicRoughness"]["baseColorFactor"] = [1, 1, 1, 1]
    count = doc["accessors"][primitive["attributes"]["POSITION"]]["count"]
    # hdr: values past 1 (or an integer accessor not marked normalized) are clipped, as a colour is 0..1
    rgba = np.tile(np.float32({"white": [1, 1, 1, 1], "hdr": [204, 0.1, 0.1, 1]}.get(colours, [0.8, 0.1, 0.1, 1])),
                   (count, 1))
    if colours == "gradient":  # half the vertices darker: the mean lies between
        rgba[::2, :3] *= 0.5
    offset = (len(blob) + 3) // 4 * 4
    blob = blob + b"\0" * (offset - len(blob)) + rgba.tobytes()
    doc["buffers"][0]["byteLength"] = len(blob)
    doc["bufferViews"].append({"buffer": 0, "byteOffset": offset, "byteLength": rgba.nbytes})
    doc["accessors"].append({"bufferView": len(doc["bufferViews"]) - 1, "componentType": 5126, "count": count,
                             "type": "VEC4"})
    primitive["attributes"]["COLOR_0"] = len(doc["accessors"]) - 1
    asset = write_glb(tmp_path / "coloured.glb", doc, blob)
    code, _, err = cli("inspect", asset, timeout=60)
    assert code == 0, err
    said = f"1 primitive carries vertex colours that vary (attributes.COLOR_0), each read as its mean over the " \
           f"surface times its material's base colour (meshes[{mesh}].primitives[0] sRGB "
    assert (said in err) == (colours == "gradient"), err
    character, setup, _ = load_setup(asset, None)
    hair = character.part("Hair")
    assert character.material_name(hair) == "Hair", "detection reads the material's own name"
    seen = np.asarray(character.materials[hair.material].base_color)
    if colours == "gradient":
        assert np.all((seen > [0.4, 0.05, 0.05] - np.float64(1e-6)) & (seen < [0.8, 0.1, 0.1])), seen
    else:
        expected = {"white": (1.0, 1.0, 1.0), "hdr": (1.0, 0.1, 0.1)}.get(colours, (0.8, 0.1, 0.1))
        assert np.allclose(seen, expected, atol=1e-6)
    assert np.allclose(hair_color(character, setup.hair)[0], seen, atol=1e-3)
    code, _, err = cli("process", asset, "-o", tmp_path / "out", *SMALL, timeout=120)
    # white hair's band hardly shows (and is said); a red one's does
    assert code == 0 and ("hardly shows" in err) == (colours == "white"), err


def test_hair_under_an_instanceable_prim_is_read_and_its_layer_de_instances_it(tmp_path):
    """Hair referenced as an instanceable asset was never seen ('found no hair'; a trial's): Traverse() does not
    enter instance prototypes. It is read through its instance proxies, and the layer authors instanceable =
    false on the instance (USD composes no opinion under one), so the hair's schema applies and validate passes."""
    from pxr import Sdf, Usd

    source = Sdf.Layer.FindOrOpen(str(DEMO_USDA))
    path = tmp_path / "in" / "instanced.usda"
    path.parent.mkdir()
    layer = Sdf.Layer.CreateNew(str(path))
    layer.TransferContent(source)
    Sdf.PrimSpec(layer, "HairProto", Sdf.SpecifierClass, "Xform")
    Sdf.CopySpec(layer, "/Character/Hair", layer, "/HairProto/Hair")
    del layer.GetPrimAtPath("/Character").nameChildren["Hair"]
    instance = Sdf.PrimSpec(layer.GetPrimAtPath("/Character"), "HairInst", Sdf.SpecifierDef, "Xform")
    instance.SetInfo("instanceable", True)
    instance.referenceList.Prepend(Sdf.Reference(primPath="/HairProto"))
    layer.Save()
    assert Usd.Stage.Open(str(path)).GetPrimAtPath("/Character/HairInst").IsInstance()
    before = snapshot(tmp_path / "in")
    code, out, err = cli("fit", path, timeout=60)
    assert code == 0 and "hair:   Hair" in out, err
    code, _, err = cli("process", path, "-o", tmp_path / "out", *SMALL, timeout=120)
    assert code == 0, err
    written = Usd.Stage.Open(str(tmp_path / "out" / "kirikomi.usda"))
    assert not written.GetPrimAtPath("/Character/HairInst").IsInstance()
    assert written.GetPrimAtPath("/Character/HairInst/Hair").HasAPI("KirikomiHairAPI")
    code, out, err = cli("validate", tmp_path / "out" / "kirikomi.usda", timeout=120)
    assert code == 0 and "passed" in out, out + err
    assert snapshot(tmp_path / "in") == before, "the source is not modified"


def test_a_set_of_many_instanced_props_still_loads(tmp_path):
    """Reading meshes through instance proxies must not turn a dressed set (thousands of instanced props) into
    a refusal for too many meshes: past the first 256 instanceable prims, they are not read, and it is said."""
    from pxr import Sdf

    layer = Sdf.Layer.CreateNew(str(tmp_path / "set.usda"))
    layer.TransferContent(Sdf.Layer.FindOrOpen(str(DEMO_USDA)))
    proto = Sdf.PrimSpec(layer, "Pebble", Sdf.SpecifierClass, "Xform")
    Sdf.CopySpec(layer, "/Character/Body", layer, "/Pebble/Stone")
    assert proto.nameChildren["Stone"]
    for k in range(300):
        prop = Sdf.PrimSpec(layer.GetPrimAtPath("/Character"), f"Pebble_{k}", Sdf.SpecifierDef, "Xform")
        prop.SetInfo("instanceable", True)
        prop.referenceList.Prepend(Sdf.Reference(primPath="/Pebble"))
    layer.Save()
    code, out, err = cli("fit", tmp_path / "set.usda", timeout=120)
    assert code == 0 and "hair:   Hair" in out, err
    assert "44 instanceable prims past the first 256 are not read" in err, err


def test_triangles_with_nan_corners_are_skipped_and_every_command_agrees(tmp_path):
    """A trial's stray NaN vertex, used by no triangle, had fit and process refuse the file while inspect read it;
    NaN corners refused the whole character. Now the triangles with a NaN or infinite corner are skipped with a
    warning naming the mesh, like zero-area ones, and every command reads the same character."""
    import numpy as np

    from kirikomi_assets.demo import DemoOptions, generate_demo
    from kirikomi_assets.io.gltf import write_glb as write_character

    character = generate_demo(DemoOptions(faces=3000))
    hair = character.part("Hair")
    n = len(hair.vertices)
    hair.vertices = np.vstack([hair.vertices, [[np.nan, 1.5, 0.1], [np.inf, 1.6, 0.0], [np.nan, np.nan, np.nan]]])
    hair.uvs = np.vstack([hair.uvs, np.full((3, 2), np.nan)])  # broken UVs too: not a reason to drop the others
    hair.faces = np.vstack([hair.faces, [[n, 10, 11], [n + 1, 12, 13]]])  # the third NaN vertex: used by none
    asset = write_character(character, tmp_path / "nan_corners.glb")
    for command in ("inspect", "fit"):
        code, out, err = cli(command, asset)
        assert code == 0 and "skipped 2 triangles with NaN or infinite corner positions (3 such vertices)" in err, err
    code, _, err = cli("process", asset, "-o", tmp_path / "o", "--size", "32", "--mask-size", "64", timeout=120)
    assert code == 0 and "Traceback" not in err and "non-finite UVs" not in err, err
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert [h["uv_source"] for h in summary["hair"]] == ["source"], "the hair's own UVs kept, not unwrapped"
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(tmp_path / "o" / "geometry.usdc"))
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh):
            assert np.all(np.isfinite(np.asarray(UsdGeom.Mesh(prim).GetPointsAttr().Get()))), prim.GetPath()
    code, _, err = cli("validate", tmp_path / "o" / "kirikomi.usda", "--size", "48")
    assert code == 0, err


def test_nan_points_of_a_usd_mesh_skip_their_triangles_without_numpy_s_warning(tmp_path):
    """A USD mesh's NaN and infinite points: their triangles are skipped (a polygon of four among them) with the
    mesh named, and numpy's 'invalid value encountered in matmul' of the xform does not reach the user."""
    asset = tmp_path / "nan_points.usda"
    asset.write_text('#usda 1.0\n(\n    defaultPrim = "Character"\n    metersPerUnit = 1\n    upAxis = "Y"\n)\n'
                     'def Xform "Character"\n{\n    def Mesh "Hair"\n    {\n'
                     "        int[] faceVertexCounts = [3, 3, 4]\n"
                     "        int[] faceVertexIndices = [0, 1, 2, 2, 1, 3, 0, 2, 4, 5]\n"
                     "        point3f[] points = [(0, 1.5, 0), (0.1, 1.5, 0), (0, 1.6, 0.1), (0.1, 1.6, nan), "
                     "(0.05, 1.55, 0.1), (inf, 0, 0)]\n    }\n}\n")
    code, out, err = cli("inspect", asset)
    assert code == 0 and "mesh '/Character/Hair': skipped 2 triangles with NaN or infinite corner positions" in err
    assert "invalid value" not in err and re.search(r"Hair\s+2 tris", out), (out, err)  # of 4: 0-1-2 and 0-2-4 kept
