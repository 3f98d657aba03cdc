"""glTF output: the KIRIKOMI_hair_highlight extension, validated by Khronos glTF-Validator, and
everything else in the file preserved."""

from __future__ import annotations

import io
import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from kirikomi_assets.gltf_ext import EXTENSION, read_accessor, read_container, read_highlight_extension
from kirikomi_assets.highlight import HighlightParams
from kirikomi_assets.pipeline import ProcessOptions, ViewSpec, process
from kirikomi_assets.render.renderer import RenderOptions

from .conftest import FIXTURES, ROOT, SHARED_ASSETS

TOOLS = ROOT / ".tools" / "gltf-validator"
VALIDATOR_VERSION = "2.0.0-dev.3.10"


@pytest.fixture(scope="session")
def gltf_validator():
    """Khronos glTF-Validator from the npm registry, installed once into .tools/ by the test setup."""
    if not (TOOLS / "node_modules" / "gltf-validator").is_dir():
        if not shutil.which("npm") or not shutil.which("node"):
            pytest.skip("node/npm are not installed: cannot run Khronos glTF-Validator")
        TOOLS.mkdir(parents=True, exist_ok=True)
        r = subprocess.run(["npm", "install", "--prefix", str(TOOLS), "--no-audit", "--no-fund", "--silent",
                            f"gltf-validator@{VALIDATOR_VERSION}"], capture_output=True, text=True)
        if r.returncode != 0:
            pytest.skip(f"npm could not install gltf-validator: {r.stderr.strip()[-300:]}")

    def validate(*paths):
        r = subprocess.run(["node", str(ROOT / "tests" / "gltf_validate.js"), *map(str, paths)],
                           capture_output=True, text=True, env={"NODE_PATH": str(TOOLS / "node_modules"),
                                                                "PATH": shutil.os.environ.get("PATH", "")})
        assert r.returncode == 0, r.stderr
        return [json.loads(line) for line in r.stdout.splitlines()]

    return validate


def run(source, out, **kw):
    options = ProcessOptions(render=RenderOptions(width=48, height=48), views=ViewSpec(names=("front",)), **kw)
    summary = process(source, out, options)
    return summary, out / summary["files"]["gltf"]


CASES = ["demo_small.glb", "demo_collapsed_uv.glb", "variants/hair_in_face.glb", "variants/vrm0.vrm",
         "variants/vrm1.vrm", "variants/animated.glb", "variants/fbx_x100.glb"]


def extension_pointers(path) -> set[str]:
    """JSON pointers of what only the extension references: its mask and bake textures, generated UV sets."""
    doc, _ = read_container(path)
    ext = doc["extensions"][EXTENSION]
    out = set()
    for hair in ext["hair"]:
        for ref in [hair["mask"], *hair.get("bake", [])]:
            out.add(f"/textures/{ref['index']}")
            if ref["texCoord"]:
                out.add(f"/meshes/{hair['mesh']}/primitives/{hair['primitive']}/attributes/TEXCOORD_{ref['texCoord']}")
    return out


def new_unused(before: dict, after: dict, out) -> dict[str, int]:
    """Kinds of object (accessors, bufferViews, ...) of which the output leaves more unused than its source,
    not counting what only the extension references (indices may shift, so counts are compared)."""
    from collections import Counter

    def kinds(pointers):
        return Counter(p.split("/")[1] for p in pointers)

    extension = extension_pointers(out)
    grown = kinds(p for p in after["unused"] if p not in extension) - kinds(before["unused"])
    return dict(grown)


@pytest.mark.parametrize("name", CASES)
def test_output_passes_the_khronos_validator_with_no_new_issues(tmp_path, gltf_validator, name):
    source = FIXTURES / name
    _, out = run(source, tmp_path / "o")
    before, after = gltf_validator(source, out)
    assert after["errors"] == 0, after["error_messages"]
    assert set(after["warning_codes"]) <= set(before["warning_codes"])
    # issue 10.7: nothing unused beyond what the source left unused and what the extension references
    assert new_unused(before, after, out) == {}, after["unused"]


def test_godette_output_passes_the_validator(tmp_path, gltf_validator):
    source = SHARED_ASSETS / "godette_lowpoly.vrm"
    if not source.is_file():
        pytest.skip(f"{source} is not present")
    _, out = run(source, tmp_path / "o")
    assert out.suffix == ".vrm"
    before, after = gltf_validator(source, out)
    assert after["errors"] == 0, after["error_messages"]
    assert set(after["warning_codes"]) <= set(before["warning_codes"])
    assert new_unused(before, after, out) == {}, after["unused"]
    doc_in, _ = read_container(source)
    doc_out, _ = read_container(out)
    assert doc_out["extensions"]["VRM"] == doc_in["extensions"]["VRM"]
    assert doc_out["materials"] == doc_in["materials"] and doc_out["skins"] == doc_in["skins"]


def test_everything_else_is_preserved(tmp_path):
    source = FIXTURES / "variants" / "vrm0.vrm"
    _, out = run(source, tmp_path / "o")
    a, blob_a = read_container(source)
    b, blob_b = read_container(out)
    for key in ("asset", "scene", "scenes", "nodes", "skins", "materials", "animations"):
        assert a.get(key) == b.get(key), key
    assert b["extensions"]["VRM"] == a["extensions"]["VRM"]
    assert EXTENSION in b["extensionsUsed"] and set(a["extensionsUsed"]) <= set(b["extensionsUsed"])
    assert blob_b[: len(blob_a)] == blob_a, "the original binary data is kept; new data is appended"
    for i, (ma, mb) in enumerate(zip(a["meshes"], b["meshes"], strict=True)):
        assert ma == mb, f"mesh {i} changed though its UVs were usable"


def test_extension_round_trips_and_names_the_masks(tmp_path):
    params = HighlightParams(width=0.22, cut_side="left", opacity=0.5)
    summary, out = run(FIXTURES / "demo_small.glb", tmp_path / "o", params=params)
    ext = read_highlight_extension(out)
    # color=auto (the default) is stored resolved, as RGB: the colour the summary reports
    resolved = {**params.to_dict(), "color": summary["band_color"]["color"]}
    assert summary["band_color"]["auto"] and len(ext["parameters"]["color"]) == 3
    assert ext["parameters"] == {k: v for k, v in resolved.items() if k != "effects"}
    assert ext["effects"] == list(params.effects)
    assert ext["sphere"]["center"] == pytest.approx(summary["sphere"]["center"])
    doc, blob = read_container(out)
    hair = ext["hair"][0]
    assert doc["meshes"][hair["mesh"]]["name"] == "Hair" and hair["mask"]["texCoord"] == 0
    image = doc["images"][doc["textures"][hair["mask"]["index"]]["source"]]
    view = doc["bufferViews"][image["bufferView"]]
    png = bytes(blob[view["byteOffset"]: view["byteOffset"] + view["byteLength"]])
    assert png == (tmp_path / "o" / summary["hair"][0]["mask"]).read_bytes()
    assert Image.open(io.BytesIO(png)).size == (1024, 1024)


def test_generated_uvs_become_a_new_texcoord_set_on_the_hair_primitive(tmp_path):
    source = FIXTURES / "demo_collapsed_uv.glb"
    _, out = run(source, tmp_path / "o")
    a, blob_a = read_container(source)
    b, blob_b = read_container(out)
    hair = read_highlight_extension(out)["hair"][0]
    assert hair["uv_source"] == "xatlas" and hair["mask"]["texCoord"] == 1
    prim_a = a["meshes"][hair["mesh"]]["primitives"][hair["primitive"]]
    prim_b = b["meshes"][hair["mesh"]]["primitives"][hair["primitive"]]
    n_old = a["accessors"][prim_a["attributes"]["POSITION"]]["count"]
    pos_a = read_accessor(a, blob_a, prim_a["attributes"]["POSITION"])
    pos_b = read_accessor(b, blob_b, prim_b["attributes"]["POSITION"])
    assert np.array_equal(pos_b[:n_old], pos_a), "old vertices unchanged; seam copies appended"
    tris_a = read_accessor(a, blob_a, prim_a["indices"]).reshape(-1, 3)
    tris_b = read_accessor(b, blob_b, prim_b["indices"]).reshape(-1, 3)
    # the same triangles, now through the unwrapped copies
    assert np.allclose(pos_b[tris_b], pos_a[tris_a])
    uv = read_accessor(b, blob_b, prim_b["attributes"]["TEXCOORD_1"])
    assert len(uv) == len(pos_b) and uv[n_old:].min() >= 0 and uv[n_old:].max() <= 1


@pytest.mark.parametrize("name", ["variants/hair_in_face.glb", "shared:godette_lowpoly.vrm"])
def test_hair_split_out_of_a_shared_primitive_has_a_uv_set_where_only_its_triangles_see_white(tmp_path, name):
    """Hair inside the face (or body) primitive: an engine applies the extension's mask to the whole primitive, so
    the mask's UV set must map every non-hair triangle onto black, whatever the source UVs share with the hair
    (on Godette the body primitive's own UVs put 816 of its 2,188 other triangles on white mask texels)."""
    from kirikomi_assets.fit import detect_and_fit
    from kirikomi_assets.io import load

    from .conftest import shared_asset

    source = shared_asset(name.split(":", 1)[1]) if name.startswith("shared:") else FIXTURES / name
    summary, out = run(source, tmp_path / "o")
    doc, blob = read_container(out)
    character = load(source)
    detect_and_fit(character)
    for hair in read_highlight_extension(out)["hair"]:
        assert hair["mask"]["texCoord"] >= 1  # a set of its own (generated, or copied for the split)
        prim = doc["meshes"][hair["mesh"]]["primitives"][hair["primitive"]]
        uv = read_accessor(doc, blob, prim["attributes"][f"TEXCOORD_{hair['mask']['texCoord']}"])
        tris = read_accessor(doc, blob, prim["indices"]).reshape(-1, 3)
        mask_file = next(h["mask"] for h in summary["hair"] if h["part"] == hair["name"])
        mask = np.asarray(Image.open(tmp_path / "o" / mask_file).convert("L"), dtype=float) / 255
        h, w = mask.shape
        centre = uv[tris].mean(axis=1)
        seen = mask[np.clip((centre[:, 1] * h).astype(int), 0, h - 1),
                    np.clip((centre[:, 0] * w).astype(int), 0, w - 1)]
        is_hair = np.zeros(len(tris), dtype=bool)
        is_hair[character.part(hair["name"]).triangle_ids()] = True  # the output keeps the triangle order
        assert 0 < is_hair.sum() < len(tris)
        assert seen[~is_hair].max() == 0, f"{hair['name']}: a non-hair triangle samples white mask texels"
        assert (seen[is_hair] > 0.5).mean() > 0.9


def _to_gltf_with_external_files(glb, folder):
    """A .gltf + .bin + image files copy of a GLB, as exporters write them."""
    doc, blob = read_container(glb)
    folder.mkdir(parents=True, exist_ok=True)
    for k, image in enumerate(doc.get("images", [])):
        if "bufferView" in image:
            view = doc["bufferViews"][image.pop("bufferView")]
            data = bytes(blob[view.get("byteOffset", 0): view.get("byteOffset", 0) + view["byteLength"]])
            name = f"image{k}.{'jpg' if image.get('mimeType') == 'image/jpeg' else 'png'}"
            (folder / name).write_bytes(data)
            image["uri"] = name
            image.pop("mimeType", None)
    (folder / "buffer0.bin").write_bytes(bytes(blob))
    doc["buffers"] = [{"uri": "buffer0.bin", "byteLength": len(blob)}]
    out = folder / (glb.stem + ".gltf")
    out.write_text(json.dumps(doc))
    return out


@pytest.mark.parametrize("source", [FIXTURES / "demo_small.glb", SHARED_ASSETS / "godette_lowpoly.vrm"])
def test_gltf_with_external_buffers_and_images_is_read_and_packed(tmp_path, gltf_validator, source):
    if not source.is_file():
        pytest.skip(f"{source} is not present")
    gltf = _to_gltf_with_external_files(source, tmp_path / "src")
    assert list((tmp_path / "src").glob("*.bin"))
    summary, out = run(gltf, tmp_path / "o")
    assert out.suffix == (".vrm" if source.suffix == ".vrm" else ".glb")  # packed into one GLB container
    direct, _ = run(source, tmp_path / "o2")
    assert summary["sphere"]["center"] == pytest.approx(direct["sphere"]["center"], abs=1e-6)
    (report,) = gltf_validator(out)
    assert report["errors"] == 0, report["error_messages"]
    (before,) = gltf_validator(gltf)  # the helper leaves the views its images came from unused
    assert new_unused(before, report, out) == {}, report["unused"]


def test_triangle_list_follows_the_gltf_strip_and_fan_winding():
    from kirikomi_assets.io.gltf import triangle_list

    idx = np.array([10, 11, 12, 13, 14])
    assert triangle_list(idx[:3], 4).tolist() == [[10, 11, 12]]
    # strip: p_i = {v_i, v_{i+(1+i%2)}, v_{i+(2-i%2)}}; fan: p_i = {v_{i+1}, v_{i+2}, v_0} (glTF 2.0, 3.7.2.1)
    assert triangle_list(idx, 5).tolist() == [[10, 11, 12], [11, 13, 12], [12, 13, 14]]
    assert triangle_list(idx, 6).tolist() == [[11, 12, 10], [12, 13, 10], [13, 14, 10]]
    assert triangle_list(idx[:2], 5).shape == (0, 3) and triangle_list(idx[:0], 6).shape == (0, 3)


def _as_strip(triangles: np.ndarray) -> np.ndarray:
    """One triangle strip drawing ``triangles`` (F, 3) in their winding, joined by zero-area triangles."""
    strip: list[int] = []
    for a, b, c in triangles.tolist():
        if strip:
            strip += [strip[-1], a, a]  # the bridge: every triangle over it repeats a vertex, no area
            if (len(strip) - 1) % 2:  # start each real triangle at an even index, where the winding is kept
                strip.append(a)
        else:
            strip.append(a)
        strip += [b, c]
    return np.asarray(strip, dtype=np.uint32)


def test_hair_drawn_as_a_triangle_strip_is_read_and_written_as_triangles(tmp_path, gltf_validator):
    """A strip (mode 5) was skipped without a word, so its hair was 'not found'. Now it is read as the
    triangles it draws, and the glTF copy rewrites the primitive as a list when it adds the hair's UV set."""
    from kirikomi_assets.pipeline import load_character as load_gltf

    from .hostile import read_glb, write_glb

    source = FIXTURES / "demo_collapsed_uv.glb"  # the hair gets generated UVs: the copy edits its primitive
    doc, blob = read_glb(source)
    plain = load_gltf(source)
    hair_mesh = next(m for m in doc["meshes"] if m.get("name") == "Hair" or
                     any(n.get("name") == "Hair" and n.get("mesh") == doc["meshes"].index(m) for n in doc["nodes"]))
    prim = hair_mesh["primitives"][0]
    triangles = read_accessor(doc, blob, prim["indices"]).reshape(-1, 3).astype(np.int64)
    strip = _as_strip(triangles)
    blob = bytearray(blob)
    while len(blob) % 4:
        blob.append(0)
    doc["bufferViews"].append({"buffer": 0, "byteOffset": len(blob), "byteLength": strip.nbytes, "target": 34963})
    blob.extend(strip.tobytes())
    doc["buffers"][0]["byteLength"] = len(blob)
    doc["accessors"].append({"bufferView": len(doc["bufferViews"]) - 1, "componentType": 5125,
                             "count": len(strip), "type": "SCALAR"})
    prim["indices"], prim["mode"] = len(doc["accessors"]) - 1, 5
    asset = write_glb(tmp_path / "strip.glb", doc, bytes(blob))

    def winding(faces):  # each triangle from its smallest index, its turn kept
        faces = np.asarray(faces)
        k = faces.argmin(axis=1)
        return sorted(map(tuple, np.stack([faces[np.arange(len(faces)), (k + j) % 3] for j in range(3)], 1).tolist()))

    read = load_gltf(asset)
    assert winding(read.part("Hair").faces) == winding(plain.part("Hair").faces)
    summary, out = run(asset, tmp_path / "out")
    assert summary["hair"][0]["part"] == "Hair"
    doc_out, _ = read_container(out)
    ref = doc_out["extensions"][EXTENSION]["hair"][0]
    assert doc_out["meshes"][ref["mesh"]]["primitives"][ref["primitive"]].get("mode", 4) == 4
    (report,) = gltf_validator(out)
    assert report["errors"] == 0, report["error_messages"]


def test_a_hair_mesh_instanced_by_many_nodes_is_written_once(tmp_path, gltf_validator):
    """Each instance of a shared hair mesh extended the one primitive again, copying the grown accessors: 100
    instances of a 15k-triangle hair asked for an 8 GB buffer. The UV set is added once and shared."""
    from .hostile import read_glb, write_glb

    doc, blob = read_glb(FIXTURES / "demo_collapsed_uv.glb")
    hair_node = next(k for k, n in enumerate(doc["nodes"]) if n.get("name") == "Hair")
    for k in range(12):  # instances side by side on the same head (a layered-cards rig does this)
        doc["nodes"].append({"name": f"HairCopy{k}", "mesh": doc["nodes"][hair_node]["mesh"],
                             "translation": [0.0, 0.0005 * (k + 1), 0.0]})
        doc["scenes"][doc.get("scene", 0)]["nodes"].append(len(doc["nodes"]) - 1)
    asset = write_glb(tmp_path / "instanced.glb", doc, blob)
    from kirikomi_assets.pipeline import KirikomiWarning

    with pytest.warns(KirikomiWarning, match="instances the mesh of 'Hair'"):  # each unwrap made its own mask
        summary, out = run(asset, tmp_path / "out")
    assert len(summary["hair"]) == 13
    assert out.stat().st_size < 3 * asset.stat().st_size
    ext = read_container(out)[0]["extensions"][EXTENSION]
    assert len({(h["mesh"], h["primitive"], h["mask"]["texCoord"]) for h in ext["hair"]}) == 1
    (report,) = gltf_validator(out)
    assert report["errors"] == 0, report["error_messages"]


def test_names_on_the_gltf_mesh_and_not_its_node_are_read(tmp_path):
    """Exporters that name nodes Object_N keep the artist's names on the meshes: 'found no hair' came out, and
    --hair Hair was refused. The mesh's own name is read with the node's (and shown in inspect)."""
    import pygltflib

    from kirikomi_assets.fit import detect_and_fit
    from kirikomi_assets.io import load

    doc = pygltflib.GLTF2().load(str(FIXTURES / "demo_small.glb"))
    for k, node in enumerate(doc.nodes):
        if node.mesh is not None:
            node.name = f"Object_{k}"
    for material in doc.materials:
        material.name = f"Material.{doc.materials.index(material):03d}"
    doc.save(str(tmp_path / "names_on_meshes.glb"))
    character = load(tmp_path / "names_on_meshes.glb")
    assert {p.mesh_name for p in character.parts} >= {"Hair", "Head"}
    fit = detect_and_fit(character)
    assert [character.part(h).mesh_name for h in fit.hair_parts] == ["Hair"]
    assert "glTF mesh 'Hair'" in next(c.reason for c in fit.candidates if c.part == fit.hair_parts[0])
    plain = detect_and_fit(load(FIXTURES / "demo_small.glb"))
    assert np.allclose(fit.sphere.center, plain.sphere.center) and fit.sphere.radius == plain.sphere.radius
    forced = detect_and_fit(load(tmp_path / "names_on_meshes.glb"), hair=["Hair"], head="Head")
    assert forced.sphere.radius == plain.sphere.radius
    done = subprocess.run([sys.executable, "-m", "kirikomi_assets.cli", "inspect", "--json",
                           str(tmp_path / "names_on_meshes.glb")], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    meshes = json.loads(done.stdout)["meshes"]
    assert {m.get("gltf_mesh") for m in meshes} >= {"Hair", "Head"}


def test_hair_asked_for_by_its_gltf_mesh_name_takes_every_primitive_of_it():
    """A glTF mesh of two primitives is two parts (Object_3_0, Object_3_1): --hair with the mesh's name took
    the first only."""
    from kirikomi_assets.demo import generate_demo
    from kirikomi_assets.fit import detect_and_fit

    character = generate_demo()
    hair = character.part("Hair")
    front = hair.subset(np.arange(len(hair.faces)) % 2 == 0, "Object_3_0", "/Object_3/primitive0")
    back = hair.subset(np.arange(len(hair.faces)) % 2 == 1, "Object_3_1", "/Object_3/primitive1")
    front.mesh_name = back.mesh_name = "Hair"
    character.parts = [p for p in character.parts if p is not hair] + [front, back]
    assert [p.name for p in character.parts_named("Hair")] == ["Object_3_0", "Object_3_1"]
    fit = detect_and_fit(character, hair=["Hair"])
    assert fit.hair_parts == ["Object_3_0", "Object_3_1"]
