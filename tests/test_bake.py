"""Baking the band into textures: consistency with the composite, the run-time look-up, outputs, caching."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from PIL import Image
from pxr import Usd

from kirikomi_assets.bake import (
    BakedView,
    bake_view,
    blend_baked,
    fibonacci_views,
    head_direction,
    lookup_weights,
    parse_view_set,
    read_rgba_png,
)
from kirikomi_assets.cli import main
from kirikomi_assets.errors import ParameterError
from kirikomi_assets.masks import MaskOptions
from kirikomi_assets.pipeline import load_setup
from kirikomi_assets.render.renderer import RenderOptions, render_view
from kirikomi_assets.render.scene import RenderScene

from .conftest import FIXTURES

#: stated tolerance of a bake against the composite from the same view, on the band opacity over hair pixels
BAKE_MEAN_TOLERANCE = 0.02
BAKE_IOU_MIN = 0.85


def consistency(asset, size=1024, image=160):
    character, setup, _ = load_setup(FIXTURES / asset, None, mask_options=MaskOptions(size=size))
    scene = RenderScene(character, setup)
    out = []
    for view in parse_view_set("thesis"):
        cam = view.camera(setup.frame, setup.sphere)
        textures = bake_view(character, setup, cam, size)
        baked = dataclasses.replace(setup, params=dataclasses.replace(setup.params, effects=("base", "baked")),
                                    hair=[dataclasses.replace(h, baked=textures[h.mask_file]) for h in setup.hair])
        ref = render_view(scene, setup, cam, RenderOptions(width=image, height=image, band_edge="hard"))
        got = render_view(RenderScene(character, baked), baked, cam,
                          RenderOptions(width=image, height=image, band_edge="hard"))
        hair = ref.hair > 0
        err = float(np.abs(ref.highlight - got.highlight)[hair].mean())
        a, b = ref.highlight > 0.4, got.highlight > 0.4
        iou = (a & b).sum() / max((a | b).sum(), 1)
        out.append((view.name, err, iou))
    return out


@pytest.mark.parametrize("asset", ["demo_small.glb", "variants/hair_in_face.glb"])
def test_each_baked_view_matches_the_composite_from_that_view(asset):
    for name, err, iou in consistency(asset):
        assert err < BAKE_MEAN_TOLERANCE and iou > BAKE_IOU_MIN, (name, err, iou)


def test_lookup_picks_the_exact_view_and_blends_neighbours():
    views = fibonacci_views(32, 6.76, 30.0)
    w = lookup_weights(views, views[5].direction(), k=3)
    assert w[0][0] == 5 and w[0][1] > 0.999
    assert sum(x for _, x in w) == pytest.approx(1.0)
    dirs = np.stack([v.direction() for v in views])
    j = int(np.argsort(-(dirs @ dirs[5]))[1])  # the nearest neighbour of view 5
    mid = dirs[5] + dirs[j]
    w = lookup_weights(views, mid / np.linalg.norm(mid), k=2)
    assert {i for i, _ in w} == {5, j} and w[0][1] == pytest.approx(0.5, abs=0.05)
    assert lookup_weights(views, [0, 0, 1], k=1)[0][1] == pytest.approx(1.0)


def test_fibonacci_views_are_near_uniform():
    dirs = np.stack([v.direction() for v in fibonacci_views(64, 6.76, 30.0)])
    assert np.allclose(np.linalg.norm(dirs, axis=1), 1)
    assert abs(dirs.mean(axis=0)).max() < 0.05  # balanced over the sphere
    nearest = np.sort(np.arccos(np.clip(dirs @ dirs.T, -1, 1)), axis=1)[:, 1]
    assert nearest.max() / nearest.min() < 2.0


def test_blend_keeps_the_band_colour_and_mixes_alpha():
    a = np.zeros((2, 2, 4), np.float32)
    b = np.zeros((2, 2, 4), np.float32)
    a[..., :3], a[..., 3] = (0.2, 0.4, 1.0), 1.0
    b[..., :3], b[..., 3] = (0.0, 0.0, 0.0), 0.0
    m = blend_baked([a, b], [(0, 0.25), (1, 0.75)])
    assert m[0, 0, :3] == pytest.approx([0.2, 0.4, 1.0]) and m[0, 0, 3] == pytest.approx(0.25)


def test_head_direction_is_in_the_head_frame():
    from kirikomi_assets.setup import HeadFrame, Sphere

    frame = HeadFrame(up=[0, 1, 0], forward=[0, 0, -1])  # a VRM 0.x head faces -Z
    sphere = Sphere(center=np.array([1.0, 2.0, 3.0]), radius=0.1)
    view = BakedView("front", 0.0, 0.0, 6.76, 30.0)
    eye = view.camera(frame, sphere).eye
    assert head_direction(frame, sphere, eye) == pytest.approx(view.direction())


def test_view_sets_and_refusals():
    assert [v.name for v in parse_view_set("thesis")] == ["front", "face_up", "face_down", "side", "diagonal"]
    assert len(parse_view_set("grid", sweep=("yaw=0:90:45", "pitch=-30:30:30"))) == 9
    assert [v.name for v in parse_view_set("front,back")] == ["front", "back"]
    for bad in ("fibonacci:x", "fibonacci:0", "sideways"):
        with pytest.raises(ParameterError):
            parse_view_set(bad)
    with pytest.raises(ParameterError, match="distance"):
        parse_view_set("thesis", distance=0.5)


def test_bake_command_writes_textures_index_layer_and_gltf_and_rebakes_nothing(tmp_path, capsys):
    out = tmp_path / "bake"
    args = ["bake", str(FIXTURES / "demo_small.glb"), "-o", str(out), "--views", "fibonacci:4", "--size", "128",
            "-q", "--mask-size", "256"]
    assert main(args) == 0
    assert "baked 4 textures (0 unchanged)" in capsys.readouterr().out
    index = json.loads((out / "bake" / "index.json").read_text())
    assert index["alpha"] == "straight" and len(index["views"]) == 4 and len(index["textures"]) == 4
    tex = read_rgba_png(out / index["textures"][0]["file"])
    assert tex.shape == (128, 128, 4) and tex[..., 3].max() > 0.5
    # every texel carries the band colour (alpha alone varies): filtering straight alpha never darkens an edge
    with Image.open(out / index["textures"][0]["file"]) as img:
        rgb = np.asarray(img)[..., :3].reshape(-1, 3)
    assert (rgb == rgb[0]).all() and rgb[0].sum() > 0
    stage = Usd.Stage.Open(str(out / "kirikomi_bake.usda"))
    hair = stage.GetPrimAtPath("/Character/Hair")
    assert len(hair.GetAttribute("kirikomi:bake:textures").Get()) == 4
    assert len(hair.GetAttribute("kirikomi:bake:views").Get()) == 4
    assert hair.GetAttribute("kirikomi:mask").Get().resolvedPath  # the setup layer is underneath
    from kirikomi_assets.gltf_ext import read_highlight_extension

    ext = read_highlight_extension(out / "demo_small_kirikomi.glb")
    assert len(ext["bake"]["views"]) == 4 and len(ext["hair"][0]["bake"]) == 4
    stamp = (out / index["textures"][0]["file"]).stat().st_mtime_ns
    assert main(args) == 0
    assert "baked 0 textures (4 unchanged)" in capsys.readouterr().out
    assert (out / index["textures"][0]["file"]).stat().st_mtime_ns == stamp
    assert main([*args, "--set", "width=0.2"]) == 0  # a changed setup re-bakes
    assert "baked 4 textures" in capsys.readouterr().out


def test_bake_from_a_written_layer(tmp_path):
    layer_dir = tmp_path / "l"
    assert main(["attach", str(FIXTURES / "demo_small.usda"), "-o", str(layer_dir / "setup.usda"),
                 "--mask-size", "128"]) == 0
    out = tmp_path / "b"
    assert main(["bake", str(layer_dir / "setup.usda"), "-o", str(out), "--views", "front", "--size", "64",
                 "-q", "--exr"]) == 0
    stage = Usd.Stage.Open(str(out / "kirikomi_bake.usda"))
    assert stage.GetPrimAtPath("/Character/Hair").GetAttribute("kirikomi:bake:textures").Get()
    assert (out / "bake" / "Hair" / "front.exr").is_file()


def test_bake_folders_are_named_after_the_hair_prim(tmp_path):
    """Hair split out of the face mesh (material 'Face'): its textures go to bake/Face_hair/, not bake/Face/."""
    out = tmp_path / "b"
    assert main(["bake", str(FIXTURES / "variants" / "hair_in_face.glb"), "-o", str(out), "--views", "front",
                 "--size", "32", "--mask-size", "64", "-q"]) == 0
    assert sorted(p.name for p in (out / "bake").iterdir() if p.is_dir()) == ["Face_hair"]


def test_a_bake_that_fails_mid_way_leaves_nothing_beside_out(tmp_path, monkeypatch, demo_setup):
    """Textures are written on a thread while the next view bakes: when a later view fails, the writes in flight
    finish before the staging folder is removed, so none of them recreates it beside OUT."""
    import time

    from kirikomi_assets import bake
    from kirikomi_assets.bake import BakeOptions, bake_setup

    character, setup = demo_setup
    write = bake._write_baked_files

    def slow_write(*args):
        time.sleep(0.3)  # still writing when the next view fails
        write(*args)

    calls = []

    def failing_view(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise ParameterError("the second view fails")
        return bake_view(*args, **kwargs)

    monkeypatch.setattr(bake, "_write_baked_files", slow_write)
    monkeypatch.setattr(bake, "bake_view", failing_view)
    out = tmp_path / "out"
    with pytest.raises(ParameterError, match="second view"):
        bake_setup(character, setup, out, BakeOptions(views="front,side", size=32))
    time.sleep(0.5)  # a write left running would land by now
    assert sorted(p.name for p in tmp_path.iterdir()) == [], "a write in flight recreated the staging folder"


def test_a_grid_bakes_each_view_once_into_its_own_file(tmp_path):
    """A yaw sweep over the full circle names one view twice (-180 and 180), as the validator's sweep knows;
    the poles are one view whatever the yaw; views whose names round alike still get files of their own."""
    yaws = [v.yaw for v in parse_view_set("grid", sweep=("yaw=-180:180:90",))]
    assert yaws == [-180.0, -90.0, 0.0, 90.0]
    assert len(parse_view_set("grid", sweep=("yaw=-90:90:45", "pitch=0:90:90"))) == 5 + 1
    out = tmp_path / "b"
    assert main(["bake", str(FIXTURES / "demo_small.glb"), "-o", str(out), "--views", "grid", "--sweep",
                 "yaw=0:1:0.5", "--size", "32", "--mask-size", "64", "-q"]) == 0
    index = json.loads((out / "bake" / "index.json").read_text())
    files = [t["file"] for t in index["textures"]]
    assert [v["yaw"] for v in index["views"]] == [0.0, 0.5, 1.0]  # named yaw+0, yaw+0 and yaw+1
    assert len(set(files)) == 3 and all((out / f).is_file() for f in files)
