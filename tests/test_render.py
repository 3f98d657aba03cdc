"""The reference renderer, checked on rendered pixels: the band's shape from the thesis views,
its confinement to hair and mask, the passes an effect set costs, and a golden contact sheet."""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from kirikomi_assets.errors import CameraError
from kirikomi_assets.highlight import HighlightParams
from kirikomi_assets.render.camera import Camera, named_camera, orbit_camera
from kirikomi_assets.render.images import contact_sheet
from kirikomi_assets.render.renderer import RenderOptions, render_view
from kirikomi_assets.render.scene import RenderScene

from .conftest import PROBE, band_pixels

GOLDEN = Path(__file__).parent / "golden"
FAILURES = Path(__file__).parent / "_failures"
SIZE = 192


def probe_setup(setup, **extra):
    s = copy.copy(setup)
    s.params = HighlightParams.from_dict({**PROBE, "effects": ["highlight", "mask"], **extra})
    return s


@pytest.fixture(scope="module")
def scene(demo_setup):
    character, setup = demo_setup
    return RenderScene(character, setup)


def render(scene, setup, view, size=SIZE, **opts):
    cam = named_camera(view, setup.frame, setup.sphere) if isinstance(view, str) else view
    return render_view(scene, setup, cam, RenderOptions(width=size, height=size, band_edge="hard", **opts))


def columns_thickness(band):
    return band.sum(axis=0)


def test_front_band_is_thick_on_one_side_and_tapers(scene, demo_setup):
    _, setup = demo_setup
    band = band_pixels(render(scene, probe_setup(setup), "front").color)
    cols = np.flatnonzero(band.any(axis=0))
    assert len(cols) > SIZE * 0.25, "the front band should cross a good part of the head"
    thickness = columns_thickness(band)[cols[0]:cols[-1] + 1].astype(float)
    third = len(thickness) // 3
    # widest at screen right (the thesis's cut start), thin at the left end
    assert thickness[-third:].mean() > 2.0 * thickness[:third].mean()
    # smooth taper: thickness grows with x overall
    x = np.arange(len(thickness))
    assert np.corrcoef(x, thickness)[0, 1] > 0.7


def test_side_view_band_is_shorter_than_front(scene, demo_setup):
    _, setup = demo_setup
    p = probe_setup(setup)
    front = band_pixels(render(scene, p, "front").color).any(axis=0).sum()
    side = band_pixels(render(scene, p, "side").color).any(axis=0).sum()
    diagonal = band_pixels(render(scene, p, "diagonal").color).any(axis=0).sum()
    assert 0 < side < 0.8 * front
    assert 0 < diagonal < front


def _centre_line_curvature(band):
    cols = np.flatnonzero(band.sum(axis=0) >= 1)
    rows = np.array([np.flatnonzero(band[:, c]).mean() for c in cols])
    a, _, _ = np.polyfit(cols.astype(float), rows, 2)
    return a


def test_face_up_and_face_down_arcs_curve_opposite_ways(scene, demo_setup):
    _, setup = demo_setup
    # a wide band with no cut so the whole arc is visible; limits wide so the band stays on the hair
    p = probe_setup(setup, cut=-1.0, width=0.25, upper_limit=0.8, lower_limit=0.1, profile_length=1.0)
    up = _centre_line_curvature(band_pixels(render(scene, p, "face_up").color))
    down = _centre_line_curvature(band_pixels(render(scene, p, "face_down").color))
    # image rows grow downwards: face up is a cap (the middle higher, a > 0), face down a cup (a < 0)
    assert up > 0 > down


def test_band_stays_on_hair_pixels(scene, demo_setup):
    character, setup = demo_setup
    hair_rgb = character.materials[character.part("Hair").material].base_color
    p = probe_setup(setup)
    off = copy.copy(p)
    off.params = dataclasses.replace(p.params, effects=())
    for view in ("front", "side", "face_down"):
        with_band = render(scene, p, view).color
        without = render(scene, off, view).color
        changed = np.abs(with_band - without).max(axis=0) > 1e-6
        hair_color = np.asarray(hair_rgb, dtype=np.float32)[:, None, None]
        is_hair = np.abs(without - hair_color).max(axis=0) < 1e-3
        assert changed.any()
        assert not (changed & ~is_hair).any(), f"{view}: band pixels outside the hair"


def test_black_mask_texels_never_get_the_band(scene, demo_setup, tmp_path):
    character, setup = demo_setup
    p = probe_setup(setup)
    base = band_pixels(render(scene, p, "front").color).sum()
    # paint the hair cap (u < 0.5 in the demo's atlas) black: only clumps may carry the band
    masked = copy.copy(p)
    hair = [dataclasses.replace(h, mask=h.mask.copy()) for h in setup.hair]
    for h in hair:
        h.mask[:, : h.mask.shape[1] // 2] = 0
    masked.hair = hair
    scene2 = RenderScene(character, masked)
    result = render(scene2, masked, "front")
    band = band_pixels(result.color)
    assert 0 < band.sum() < base
    # every remaining band pixel is a hair point whose UV lands on a white texel
    from kirikomi_assets.render.buffers import FrameBuffers

    fb = FrameBuffers(scene2, masked, named_camera("front", setup.frame, setup.sphere), SIZE, SIZE)
    px, uv = fb.get("pixels"), fb.get("hair_uvs")
    hair_px = px["index"][px["hair"]]
    on_band = band.reshape(-1)[hair_px]
    assert (uv[0, on_band] >= 0.5 - 1.0 / hair[0].mask.shape[1]).all()
    # an all-black mask removes the band entirely
    black = copy.copy(masked)
    black.hair = [dataclasses.replace(h, mask=np.zeros_like(h.mask)) for h in setup.hair]
    assert band_pixels(render(RenderScene(character, black), black, "front").color).sum() == 0


@pytest.mark.parametrize("effects, expected_absent", [
    (("base",), {"sphere", "hair_uvs"}),
    (("highlight",), {"normals", "hair_uvs"}),
    (("highlight", "mask"), {"normals"}),
    (("mask",), {"sphere", "hair_uvs", "normals"}),  # a mask without a highlight has nothing to modify
    (("base", "highlight", "mask"), set()),
])
def test_renderer_computes_only_the_buffers_enabled_effects_need(scene, demo_setup, effects, expected_absent):
    _, setup = demo_setup
    s = copy.copy(setup)
    s.params = dataclasses.replace(setup.params, effects=effects)
    result = render(scene, s, "front", size=64)
    ran = set(result.passes_run)
    assert not (ran & expected_absent), f"{effects} ran {sorted(ran)}"
    assert {"rays", "hits", "pixels"} <= ran
    assert len(result.passes_run) == len(ran), "a pass ran twice"


def test_supersampling_and_analytic_edges_soften_the_band(scene, demo_setup):
    _, setup = demo_setup
    p = probe_setup(setup)
    hard = render(scene, p, "front").highlight
    analytic = render_view(scene, p, named_camera("front", setup.frame, setup.sphere),
                           RenderOptions(width=SIZE, height=SIZE)).highlight
    ss = render(scene, p, "front", samples=3).highlight
    frac = lambda a: np.mean((a > 0.02) & (a < 0.98))  # noqa: E731
    assert frac(hard) == 0
    assert frac(analytic) > 0 and frac(ss) > 0
    # both estimate the same band: total coverage agrees within a few percent
    assert abs(analytic.sum() - ss.sum()) < 0.08 * ss.sum()


def test_cameras_at_or_inside_the_head_are_refused(scene, demo_setup):
    _, setup = demo_setup
    c = setup.sphere.center
    with pytest.raises(CameraError, match="head's centre"):
        render(scene, setup, Camera(eye=c, target=c + [0, 0, 1], up=[0, 1, 0]))
    with pytest.raises(CameraError, match="inside"):
        render(scene, setup, Camera(eye=c + [0, 0, setup.sphere.radius * 0.5], target=c, up=[0, 1, 0]))
    with pytest.raises(CameraError, match="up vector is zero"):
        Camera(eye=c + [0, 0, 1], target=c, up=[0, 0, 0])
    with pytest.raises(CameraError, match="parallel"):
        Camera(eye=c + [0, 0, 1], target=c, up=[0, 0, 1])


def test_orbit_camera_straight_above_is_defined(scene, demo_setup):
    _, setup = demo_setup
    result = render(scene, setup, orbit_camera(setup.frame, setup.sphere, 0, 90), size=48)
    assert np.isfinite(result.color).all()


def _compare_golden(name: str, image: np.ndarray, mean_tol=2.0, pixel_tol=40, frac_tol=0.01):
    path = GOLDEN / name
    if not path.exists():  # first run on a new golden: write it, and fail so a person looks at it
        path.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(image).save(path)
        pytest.fail(f"golden image {path} did not exist; wrote it: look at it and commit it")
    golden = np.asarray(Image.open(path).convert("RGB")).astype(np.int16)
    assert golden.shape == image.shape, f"size changed: {golden.shape} vs {image.shape}"
    diff = np.abs(golden - image.astype(np.int16))
    mean = float(diff.mean())
    frac = float((diff.max(axis=-1) > pixel_tol).mean())
    if mean > mean_tol or frac > frac_tol:
        FAILURES.mkdir(exist_ok=True)
        Image.fromarray(image).save(FAILURES / name)
        Image.fromarray(np.clip(diff * 4, 0, 255).astype(np.uint8)).save(FAILURES / f"diff_{name}")
        pytest.fail(f"{name}: mean abs diff {mean:.2f}/255 (tolerance {mean_tol}), {100 * frac:.2f}% pixels off by "
                    f"> {pixel_tol} (tolerance {100 * frac_tol}%); see {FAILURES}")


def test_golden_contact_sheet_of_the_five_thesis_views(scene, demo_setup):
    from kirikomi_assets.render.camera import THESIS_VIEWS

    _, setup = demo_setup
    results = [render_view(scene, setup, named_camera(v, setup.frame, setup.sphere),
                           RenderOptions(width=160, height=160)) for v in THESIS_VIEWS]
    sheet = contact_sheet([(r.camera.name, r.color) for r in results], title="kirikomi demo (golden)")
    _compare_golden("demo_contact_sheet.png", sheet)
