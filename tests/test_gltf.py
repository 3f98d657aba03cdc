"""glTF output: the KIRIKOMI_hair_highlight extension, validated by Khronos glTF-Validator, and
everything else in the file preserved."""

from __future__ import annotations

import io
import json
import shutil
import subprocess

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
