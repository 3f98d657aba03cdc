"""The fast paths draw the same pictures as the reference numpy passes: the compiled per-pixel kernel, the
rasteriser backend, the 8-bit sRGB table, the mask build and the bake kernel; the numpy passes' own shortcuts
(corner gathers, shared BVHs, flag scatters for unique indices) give their reference results. (Their speed is
measured by ``kirikomi bench render``, never asserted here.)"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image, ImageDraw, ImageFilter

from kirikomi_assets.bake import bake_view, band_alpha_at_points, band_coverage_at_points, texel_surface
from kirikomi_assets.errors import ParameterError
from kirikomi_assets.geometry import distinct_indices, median
from kirikomi_assets.masks import dilate, rasterize_uv_triangles
from kirikomi_assets.render.buffers import FrameBuffers
from kirikomi_assets.render.camera import named_camera, orbit_camera
from kirikomi_assets.render.effects import Effect
from kirikomi_assets.render.images import _to_rgb8_numpy, rgb8_tables, to_rgb8
from kirikomi_assets.render.renderer import RenderOptions, render_view
from kirikomi_assets.render.scene import RenderScene

SIZE = 96


@pytest.fixture(scope="module")
def textured(demo_setup):
    """The demo with a random base colour texture on every non-hair part that has UVs."""
    character, setup = demo_setup
    character = copy.deepcopy(character)
    rng = np.random.default_rng(3)
    hair = {h.part for h in setup.hair}
    for part in character.parts:
        if part.name not in hair and 0 <= part.material < len(character.materials):
            if part.uvs is None:  # the demo's skin and clothes have none: a planar projection, tiled
                part.uvs = part.vertices[:, :2] * 7.0
            character.materials[part.material] = dataclasses.replace(
                character.materials[part.material], texture=rng.random((19, 23, 3)).astype(np.float32))
    scene = RenderScene(character, setup)
    assert scene.textures, "the fixture should exercise the textured path"
    return character, setup, scene


def with_effects(setup, effects, **params):
    s = copy.copy(setup)
    s.params = dataclasses.replace(setup.params, effects=effects, **params)
    return s


def rgb8_difference(a, b) -> np.ndarray:
    return np.abs(to_rgb8(a.color).astype(int) - to_rgb8(b.color).astype(int))


@pytest.mark.parametrize("effects", [("base", "highlight", "mask"), ("highlight", "mask"), ("base",), ("highlight",),
                                     ()])
@pytest.mark.parametrize("edge, samples", [("analytic", 1), ("hard", 1), ("analytic", 2)])
def test_compiled_kernel_draws_the_numpy_passes_picture(textured, effects, edge, samples):
    _, setup, scene = textured
    s = with_effects(setup, effects)
    for cam in (named_camera("front", setup.frame, setup.sphere), orbit_camera(setup.frame, setup.sphere, 35, 20)):
        options = RenderOptions(width=SIZE, height=SIZE, band_edge=edge, samples=samples, fused=True)
        fast = render_view(scene, s, cam, options)
        slow = render_view(scene, s, cam, dataclasses.replace(options, fused=False))
        assert rgb8_difference(fast, slow).max() <= 1, "more than 1/255 apart"
        assert np.abs(fast.highlight - slow.highlight).max() <= 1 / 255
        assert np.array_equal(fast.hair, slow.hair)
        assert fast.passes_run == [p for p in slow.passes_run], "the kernel should stand for the same buffers"
        if "highlight" in effects and cam.name == "front":
            assert fast.highlight.max() > 0.3, "a picture with no band proves nothing"


@pytest.mark.parametrize("cull", [True, False])
def test_ray_culling_on_or_off_gives_the_same_picture(demo_setup, monkeypatch, cull):
    """The renderer culls screen tiles only for scenes with fewer triangles than pixels: both ways, one picture."""
    from kirikomi_assets.render import renderer

    character, setup = demo_setup
    scene = RenderScene(character, setup)
    cam = orbit_camera(setup.frame, setup.sphere, 35, 20)
    options = RenderOptions(width=96, height=96, fused=True)
    monkeypatch.setattr(renderer, "CULL_FACES_PER_PIXEL", 1e9 if cull else 0.0)
    called = []
    original = RenderScene.covered_tiles

    def counted(self, *args):
        called.append(1)
        return original(self, *args)

    monkeypatch.setattr(RenderScene, "covered_tiles", counted)
    fast = render_view(scene, setup, cam, options)
    slow = render_view(scene, setup, cam, dataclasses.replace(options, fused=False))
    assert bool(called) == cull
    assert rgb8_difference(fast, slow).max() <= 1 and np.array_equal(fast.hair, slow.hair)


def _all_rays_traced(fb):
    d = fb.get("rays")
    return fb.scene.visibility.first_hits(np.broadcast_to(fb.eye.astype(np.float32), d.shape), d)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**32 - 1), spread=st.floats(0.05, 3.0), distance=st.floats(0.2, 4.0),
       yaw=st.floats(-180, 180), pitch=st.floats(-80, 80))
def test_the_numpy_passes_trace_only_the_projected_rectangle_and_hit_what_every_ray_hits(seed, spread, distance,
                                                                                          yaw, pitch):
    """Random triangles seen from anywhere (in front, around, behind the eye, crossing its plane): the hits
    of the rectangle-culled trace are every ray's hits, bit for bit, misses included."""
    from kirikomi_assets.render.buffers import FrameBuffers
    from kirikomi_assets.render.camera import Camera
    from kirikomi_assets.render.scene import Hits, PixelGrid

    rng = np.random.default_rng(seed)
    vertices = (rng.normal(size=(30, 3)) * spread).astype(np.float32)
    faces = rng.integers(0, 30, size=(12, 3)).astype(np.int32)

    class Scene:  # the two fields the pass reads, and a real embree BVH
        offset = np.zeros(3)

    from kirikomi_assets.render.scene import EmbreeVisibility
    scene = Scene()
    scene.vertices, scene.faces = vertices, faces
    scene.visibility = EmbreeVisibility(vertices, faces)
    a, b = np.radians(yaw), np.radians(pitch)
    eye = distance * np.array([np.cos(b) * np.sin(a), np.sin(b), np.cos(b) * np.cos(a)])
    cam = Camera(eye=eye, target=np.zeros(3) + rng.normal(size=3) * 0.5, up=np.array([0.0, 1.0, 0.0]), fov_y=50.0)
    fb = FrameBuffers.__new__(FrameBuffers)
    fb.scene, fb.width, fb.height, fb.eye = scene, 41, 29, cam.eye.copy()
    fb.grid = PixelGrid.of(cam, np.zeros(3), 41, 29)
    fb.passes_run, fb.allowed, fb._cache = [], None, {}
    culled = fb.get("hits")
    full = _all_rays_traced(fb)
    assert isinstance(culled, Hits)
    for name in ("face", "u", "v", "t"):
        assert np.array_equal(getattr(culled, name), getattr(full, name)), name
    rectangle = fb.grid.covered_rectangle(vertices, faces)
    if rectangle is not None:
        r0, r1, c0, c1 = rectangle
        hit = (full.face >= 0).reshape(29, 41)
        rows, cols = np.nonzero(hit)
        assert np.all((rows >= r0) & (rows < r1) & (cols >= c0) & (cols < c1)), "a hit outside the rectangle"


@settings(max_examples=30, deadline=None, derandomize=True)
@given(yaw=st.floats(-180, 180), pitch=st.floats(-85, 85), distance=st.floats(1.05, 30.0), size=st.integers(9, 80),
       fov=st.floats(5.0, 120.0))
def test_every_ray_that_meets_the_sphere_is_near_it(demo_setup, yaw, pitch, distance, size, fov):
    from kirikomi_assets.render.buffers import intersect_sphere, sphere_cone

    character, setup = demo_setup
    scene = RenderScene(character, setup)
    cam = orbit_camera(setup.frame, setup.sphere, yaw, pitch, distance=distance * setup.sphere.radius)
    cam = dataclasses.replace(cam, fov_y=fov)
    fb = FrameBuffers(scene, setup, cam, size, size + 3)
    hit, _ = intersect_sphere(cam.eye - setup.sphere.center, fb.get("rays"), setup.sphere.radius)
    near = sphere_cone(fb, 0.25)  # a quarter pixel for rounding at the silhouette
    assert not np.any(hit & ~near), "a ray on the sphere was left out"
    assert np.all(sphere_cone(fb, 2.0) >= near)


def test_the_rectangle_of_a_view_is_the_characters_and_none_when_a_triangle_crosses_the_eye(demo_setup):
    from kirikomi_assets.render.scene import PixelGrid

    character, setup = demo_setup
    scene = RenderScene(character, setup)
    cam = named_camera("front", setup.frame, setup.sphere)
    grid = PixelGrid.of(cam, scene.offset, 200, 200)
    r0, r1, c0, c1 = grid.covered_rectangle(scene.vertices, scene.faces)
    assert 0 < (r1 - r0) * (c1 - c0) < 0.8 * 200 * 200, "the demo's front view leaves a margin around the bust"
    fb = FrameBuffers(scene, setup, cam, 200, 200)
    traced = []
    fb.scene = copy.copy(scene)
    fb.scene.visibility = copy.copy(scene.visibility)
    fb.scene.visibility.first_hits = lambda o, d: traced.append(len(d)) or scene.visibility.first_hits(o, d)
    hit = (fb.get("hits").face >= 0).reshape(200, 200)
    assert traced == [(r1 - r0) * (c1 - c0)], "only the rectangle's rays are traced"
    rows, cols = np.nonzero(hit)
    assert r0 <= rows.min() and rows.max() < r1 and c0 <= cols.min() and cols.max() < c1
    assert rows.min() - r0 <= 2, "the rectangle starts at the crown (hidden triangles may widen it elsewhere)"
    # a triangle across the eye's plane projects without bounds: every ray is traced
    eye = grid.eye.astype(np.float32)
    across = np.array([eye + grid.forward, eye - grid.forward, eye + grid.right], dtype=np.float32)
    assert grid.covered_rectangle(across, np.array([[0, 1, 2]])) is None
    behind = np.array([eye - grid.forward, eye - 2 * grid.forward, eye - grid.forward + grid.up], dtype=np.float32)
    assert grid.covered_rectangle(behind, np.array([[0, 1, 2]])) == (0, 0, 0, 0)


def test_compiled_kernel_draws_a_baked_band_like_the_numpy_passes(demo_setup):
    character, setup = demo_setup
    cam = named_camera("diagonal", setup.frame, setup.sphere)
    textures = bake_view(character, setup, cam, 128)
    s = with_effects(setup, ("base", "baked", "mask"))
    s.hair = [dataclasses.replace(h, baked=textures[h.mask_file]) for h in setup.hair]
    scene = RenderScene(character, s)
    fast = render_view(scene, s, cam, RenderOptions(width=SIZE, height=SIZE, fused=True))
    slow = render_view(scene, s, cam, RenderOptions(width=SIZE, height=SIZE, fused=False))
    assert fast.highlight.max() > 0.3
    assert rgb8_difference(fast, slow).max() <= 1
    assert np.abs(fast.highlight - slow.highlight).max() <= 1 / 255


def test_kept_buffers_of_a_kernel_render_are_the_numpy_passes_buffers(demo_setup):
    character, setup = demo_setup
    scene = RenderScene(character, setup)
    cam = named_camera("side", setup.frame, setup.sphere)
    fast = render_view(scene, setup, cam, RenderOptions(width=SIZE, height=SIZE, fused=True), keep_buffers=True)
    slow = render_view(scene, setup, cam, RenderOptions(width=SIZE, height=SIZE, fused=False), keep_buffers=True)
    for key in ("index", "face", "part", "hair"):
        assert np.array_equal(fast.buffers.get("pixels")[key], slow.buffers.get("pixels")[key])
    assert np.allclose(fast.buffers.get("hair_uvs"), slow.buffers.get("hair_uvs"))


class Tint(Effect):
    """A third-party effect: the compiled kernel does not know it, so the numpy passes must run it."""

    name = "tint"
    requires = ("pixels",)
    order = 40

    def apply(self, fb, state):
        px = fb.get("pixels")
        state.color[:, px["index"]] *= np.float32(0.5)


def test_a_third_party_effect_goes_through_the_numpy_passes(demo_setup):
    from kirikomi_assets import plugins

    character, setup = demo_setup
    scene = RenderScene(character, setup)
    cam = named_camera("front", setup.frame, setup.sphere)
    plugins.register("effects", "tint", Tint)
    try:
        plain = render_view(scene, with_effects(setup, ("base",)), cam, RenderOptions(width=SIZE, height=SIZE))
        tinted = render_view(scene, with_effects(setup, ("base", "tint")), cam, RenderOptions(width=SIZE, height=SIZE))
    finally:
        plugins.unregister("effects", "tint")
    assert tinted.effects_run == ["base", "tint"]
    hit = plain.hair > 0
    assert hit.any() and np.allclose(tinted.color[:, hit], plain.color[:, hit] * 0.5, atol=1e-6)


@pytest.mark.parametrize("view", ["front", "side", "face_down", "back"])
def test_rasteriser_backend_gives_embree_s_picture(demo_setup, view):
    character, setup = demo_setup
    cam = named_camera(view, setup.frame, setup.sphere)
    options = RenderOptions(width=128, height=128)
    a = render_view(RenderScene(character, setup, backend="embree"), setup, cam, options)
    b = render_view(RenderScene(character, setup, backend="raster"), setup, cam, options)
    diff = rgb8_difference(a, b).max(axis=-1)
    # only pixels whose ray passes within rounding of a shared triangle edge may differ
    assert (diff > 2).mean() < 0.001 and diff.mean() < 0.05
    assert np.abs(a.hair - b.hair).mean() < 0.001
    generic = render_view(RenderScene(character, setup, backend="raster"), setup, cam,
                          dataclasses.replace(options, fused=False))
    assert rgb8_difference(b, generic).max() <= 1


def test_unknown_backend_is_refused(demo_setup):
    character, setup = demo_setup
    with pytest.raises(ParameterError, match="backend"):
        RenderScene(character, setup, backend="vulkan")
    with pytest.raises(ParameterError, match="backend"):
        RenderOptions(backend="vulkan")


def test_cli_renders_and_validates_with_the_rasteriser(tmp_path):
    from kirikomi_assets.cli import main

    from .conftest import FIXTURES

    assert main(["process", str(FIXTURES / "demo_small.glb"), "-q", "-o", str(tmp_path / "out"), "--views", "front",
                 "--size", "64", "--backend", "raster"]) == 0
    assert main(["validate", "-q", str(tmp_path / "out" / "kirikomi.usda"), "--backend", "raster", "--size", "64",
                 "--sweep", "yaw=-180:180:90"]) == 0


def test_8bit_srgb_table_gives_the_transfer_function_s_codes():
    rng = np.random.default_rng(5)
    thresholds, _ = rgb8_tables()
    values = np.concatenate([rng.random(200_000, dtype=np.float32), rng.random(50_000, dtype=np.float32) * 0.005,
                             thresholds, np.nextafter(thresholds, np.float32(0)), np.float32([0, 1, -0.5, 3]),
                             np.float32([0.0031308, 0.04045])])
    values = values[: len(values) // 3 * 3].reshape(3, 1, -1)
    from kirikomi_assets.render import kernels  # noqa: F401  (the table path runs once the kernels are loaded)

    assert np.array_equal(to_rgb8(values), _to_rgb8_numpy(values))


def test_mask_build_matches_pillow(demo_setup):
    character, setup = demo_setup
    part = character.part(setup.hair[0].part)
    # the direct fill is what ImageDraw.polygon draws
    img = Image.new("L", (200, 200), 0)
    draw = ImageDraw.Draw(img)
    tri = part.uvs[part.faces]
    tri = tri - np.floor(tri.min(axis=1, keepdims=True))
    for t in (tri * 200 - 0.5).tolist():
        draw.polygon([tuple(t[0]), tuple(t[1]), tuple(t[2])], fill=255)
    assert np.array_equal(rasterize_uv_triangles(part.uvs, part.faces, 200), np.asarray(img, np.float32) / 255)
    # the numpy dilation is Pillow's 3x3 max filter repeated, borders included
    rng = np.random.default_rng(2)
    for size, texels in ((64, 4), (31, 2), (9, 7)):
        mask = (rng.random((size, size)) > 0.97) * rng.choice([1.0, 0.5], (size, size))
        ref = Image.fromarray(np.round(mask * 255).astype(np.uint8), mode="L")
        for _ in range(texels):
            ref = ref.filter(ImageFilter.MaxFilter(3))
        assert np.array_equal(dilate(mask.astype(np.float32), texels), np.asarray(ref, np.float32) / 255)


def test_bake_kernel_gives_the_numpy_band(demo_setup):
    from kirikomi_assets.render.renderer import compiled_kernels

    assert compiled_kernels() is not None  # loaded: band_alpha_at_points takes the compiled path
    character, setup = demo_setup
    part = character.part(setup.hair[0].part)
    surf = texel_surface(part.vertices, part.faces, setup.hair[0].uvs, 128)
    for yaw, pitch in ((0, 0), (60, -20), (170, 35)):
        cam = orbit_camera(setup.frame, setup.sphere, yaw, pitch)
        ref = band_coverage_at_points(setup, cam, surf.points)
        out = np.zeros(128 * 128, np.float32)
        band_alpha_at_points(setup, cam, surf.points, np.full(len(ref), 0.5, np.float32), surf.texels, out)
        got = out[surf.texels] / 0.5
        assert ref.sum() > 20
        # float32 (numpy) and float64 (kernel) may disagree only on texels at the band's edge
        assert (got != ref).sum() <= max(2, 0.005 * ref.sum())


def test_bench_render_prints_the_side_by_side_table():
    from kirikomi_assets.bench import bench_render
    from kirikomi_assets.render.gl_peer import gl_available

    report = bench_render(faces=(3000,), sizes=(64,), repeat=1)
    header = report.text.splitlines()[1].split()
    for label in ("render/embree", "view/embree", "raster/embree", "GL/embree", "render/GL"):
        assert label in header
    (row,) = report.data["rows"]
    assert row["size"] == 64 and row["embree_ms"] > 0 and row["raster_ms"] > 0
    skipped = gl_available()
    assert (skipped in report.text) if skipped else row["gl_ms"] > 0


def test_compiled_kernel_on_a_real_textured_character():
    from kirikomi_assets.pipeline import load_setup

    from .conftest import shared_asset

    character, setup, _ = load_setup(shared_asset("godette_lowpoly.vrm"), None)
    scene = RenderScene(character, setup)
    assert scene.textures
    cam = named_camera("diagonal", setup.frame, setup.sphere)
    fast = render_view(scene, setup, cam, RenderOptions(width=SIZE, height=SIZE, fused=True))
    slow = render_view(scene, setup, cam, RenderOptions(width=SIZE, height=SIZE, fused=False))
    assert rgb8_difference(fast, slow).max() <= 1
    assert np.abs(fast.highlight - slow.highlight).max() <= 1 / 255


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 40), st.integers(0, 40), st.integers(0, 40)), max_size=30),
       st.integers(41, 60))
def test_distinct_indices_are_numpy_s_unique(faces, vertex_count):
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    expected = np.unique(faces)
    assert np.array_equal(distinct_indices(faces, vertex_count), expected)
    assert np.array_equal(distinct_indices(faces), expected)


@settings(max_examples=80, deadline=None)
@given(st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=40), st.sampled_from([None, 0, 1]),
       st.sampled_from([None, float("nan"), float("inf")]))
def test_median_is_numpy_s_median(values, axis, odd):
    a = np.asarray(values + ([odd] if odd is not None else []))
    if axis is not None:
        a = np.resize(a, (len(a), 3)) * np.array([1.0, -2.0, 0.5]) if axis == 0 else np.resize(a, (3, len(a)))
    got, expected = median(a, axis=axis), np.median(a, axis=axis)
    assert np.array_equal(np.asarray(got), np.asarray(expected), equal_nan=True)


def test_interpolation_gathers_are_the_reference_barycentric_sum(demo_setup):
    """The corner gathers give ``w a0 + u a1 + v a2`` bit for bit, per component, in that order."""
    character, setup = demo_setup
    scene = RenderScene(character, setup)
    fb = FrameBuffers(scene, setup, named_camera("face_up", setup.frame, setup.sphere), SIZE, SIZE)
    px, hits = fb.get("pixels"), fb.get("hits")
    got = fb.get("normals"), fb.get("hair_uvs")
    u, v = hits.u[px["index"]], hits.v[px["index"]]
    tri = scene.faces[px["face"]]
    raw = np.stack([row[tri[:, 0]] * (1 - u - v) + row[tri[:, 1]] * u + row[tri[:, 2]] * v for row in scene.normals_t])
    d = fb.get("rays")[px["index"]].T
    facing = raw[0] * d[0] + raw[1] * d[1] + raw[2] * d[2]  # the pass's own order
    assert np.allclose(got[0], np.where(facing > 0, -1, 1) * raw / np.linalg.norm(raw, axis=0), atol=1e-6)
    hair = px["hair"]
    uv = np.stack([row[tri[hair, 0]] * (1 - u[hair] - v[hair]) + row[tri[hair, 1]] * u[hair]
                   + row[tri[hair, 2]] * v[hair] for row in scene.mask_uvs_t])
    assert np.array_equal(got[1], uv)


def test_scenes_of_the_same_triangles_share_one_bvh(demo_setup):
    character, setup = demo_setup
    first = RenderScene(character, setup)
    flat = dataclasses.replace(setup, params=dataclasses.replace(setup.params, effects=("highlight",)))
    assert RenderScene(character, flat).visibility is first.visibility  # the placement check's, then the previews'
    moved = dataclasses.replace(setup, sphere=dataclasses.replace(setup.sphere, center=setup.sphere.center + 0.01))
    other = RenderScene(character, moved)  # head-relative vertices moved: another BVH
    assert other.visibility is not first.visibility
    cam = named_camera("front", setup.frame, setup.sphere)
    assert np.array_equal(render_view(other, moved, cam, RenderOptions(width=SIZE, height=SIZE)).hair,
                          render_view(first, setup, cam, RenderOptions(width=SIZE, height=SIZE)).hair)
    for k in range(3):  # only the last few are kept
        RenderScene(character, dataclasses.replace(setup, sphere=dataclasses.replace(
            setup.sphere, center=setup.sphere.center + 0.02 * (k + 1))))
    assert RenderScene(character, setup).visibility is not first.visibility


@settings(max_examples=40, deadline=None)
@given(height=st.integers(1, 40), width=st.integers(1, 40), channels=st.sampled_from([0, 3, 4]),
       seed=st.integers(0, 2**32 - 1), flat=st.booleans())
def test_png_encoder_s_pixels_are_what_pillow_reads(height, width, channels, seed, flat):
    """encode_png (the Up filter over zlib) round-trips every 8-bit grey, RGB and RGBA image through Pillow."""
    import io

    from kirikomi_assets.render.images import encode_png

    rng = np.random.default_rng(seed)
    shape = (height, width) + ((channels,) if channels else ())
    pixels = np.full(shape, 200, np.uint8) if flat else rng.integers(0, 256, shape, dtype=np.uint8)
    with Image.open(io.BytesIO(encode_png(pixels, {"Software": "kirikomi_assets test"}))) as img:
        assert img.mode == {0: "L", 3: "RGB", 4: "RGBA"}[channels]
        assert np.array_equal(np.asarray(img), pixels)
        assert img.text == {"Software": "kirikomi_assets test"}


def test_written_previews_carry_kirikomi_s_mark_and_refuse_other_shapes(tmp_path):
    from kirikomi_assets.files import written_by_kirikomi
    from kirikomi_assets.render.images import encode_png, write_png

    path = write_png(tmp_path / "grey.png", np.linspace(0, 1, 64, dtype=np.float32).reshape(8, 8))
    assert written_by_kirikomi(path)
    with Image.open(path) as img:
        assert img.mode == "L" and np.asarray(img)[7, 7] == 255
    with pytest.raises(ValueError, match="shape"):
        encode_png(np.zeros((4, 4, 2), np.uint8))


@settings(max_examples=30, deadline=None)
@given(rows=st.integers(1, 4), count=st.integers(0, 60), picks=st.integers(0, 80), seed=st.integers(0, 2**32 - 1))
def test_row_by_row_gathers_and_scatters_are_numpy_s_2d_fancy_index(rows, count, picks, seed):
    from kirikomi_assets.render.buffers import columns_at, set_columns_at

    rng = np.random.default_rng(seed)
    a = rng.random((rows, count), dtype=np.float32)
    index = rng.integers(0, count, picks if count else 0).astype(np.int16)
    assert np.array_equal(columns_at(a, index), a[:, index])
    assert np.array_equal(columns_at(a.T.copy().T, index), a[:, index])  # strided rows
    unique = np.unique(index)
    values = rng.random((rows, len(unique)), dtype=np.float32)
    mine, theirs = a.copy(), a.copy()
    set_columns_at(mine, unique, values)
    theirs[:, unique] = values
    assert np.array_equal(mine, theirs)
