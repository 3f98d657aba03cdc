"""color=auto: the band colour from the hair's colour (issue 10, class 4), explicit colours winning, stored RGB."""

from __future__ import annotations

import colorsys
import copy

import numpy as np
import pytest

from kirikomi_assets.band_color import (
    DESATURATE,
    LIGHT_FADE,
    LIGHT_FROM,
    LIGHTEN,
    band_color_from_hair,
    saturation_factor,
    srgb8,
)
from kirikomi_assets.highlight import HighlightParams
from kirikomi_assets.masks import MaskOptions
from kirikomi_assets.parameters import AUTO, AUTO_COLOR_FALLBACK, parse_color
from kirikomi_assets.pipeline import build_setup
from kirikomi_assets.render.camera import named_camera
from kirikomi_assets.render.images import linear_to_srgb
from kirikomi_assets.render.renderer import RenderOptions, render_view
from kirikomi_assets.render.scene import RenderScene


def _hsv(linear):
    return colorsys.rgb_to_hsv(*(float(c) for c in linear_to_srgb(np.asarray(linear))))


@pytest.mark.parametrize("hair", [(0.10, 0.16, 0.42), (0.12, 0.05, 0.02), (0.75, 0.5, 0.18), (0.01, 0.01, 0.012)])
def test_the_band_is_the_hair_colour_lighter_and_less_saturated(hair):
    h0, s0, v0 = _hsv(hair)
    h1, s1, v1 = _hsv(band_color_from_hair(hair))
    assert h1 == pytest.approx(h0, abs=2e-3) or s0 < 1e-3  # the hue is kept
    assert v1 == pytest.approx(v0 + LIGHTEN * (1 - v0), abs=2e-3) and v1 > v0
    # light hair (the third: blond) loses saturation faster, so that its band shows
    fade = 1.0 - LIGHT_FADE * max(0.0, v0 - LIGHT_FROM) / (1.0 - LIGHT_FROM)
    assert s1 == pytest.approx(DESATURATE * fade * s0, abs=2e-3) and (fade < 1.0) == (v0 > LIGHT_FROM)
    assert saturation_factor(v0) == pytest.approx(DESATURATE * fade)


def test_a_light_hair_s_band_is_pale_enough_to_show():
    """Blond hair (sRGB 225, 194, 108) got a band (246, 220, 150) that hardly showed in a trial's previews (its
    CIE lightness 9 above the hair's); the band of light hair is paler now. Dark hair keeps its band."""
    from kirikomi_assets.srgb import srgb_to_linear

    def lightness(linear):  # CIE L* of the colour's luminance
        y = float(np.dot([0.2126, 0.7152, 0.0722], linear))
        return 116.0 * y ** (1 / 3) - 16.0 if y > 0.008856 else 903.3 * y

    blond = srgb_to_linear(np.array([225, 194, 108]) / 255)
    assert lightness(band_color_from_hair(blond)) - lightness(blond) > 11
    assert srgb8(band_color_from_hair(blond)) == "244,227,179"
    dark_blue = srgb_to_linear(np.array([89, 111, 173]) / 255)
    assert srgb8(band_color_from_hair(dark_blue)) == "144,165,226"


def test_auto_is_the_default_and_parses_everywhere():
    assert HighlightParams().color == AUTO
    assert parse_color("auto") == AUTO and parse_color(" AUTO ") == AUTO
    assert HighlightParams.from_dict({"color": "auto"}).color == AUTO
    assert HighlightParams.from_dict({"color": "#ffffff"}).color == pytest.approx((1, 1, 1))


def test_setup_from_the_demo_resolves_auto_from_its_hair_and_renders_that_colour(demo_character):
    character = copy.deepcopy(demo_character)
    hair_rgb = np.asarray(character.materials[character.part("Hair").material].base_color)
    fit, setup = build_setup(character, HighlightParams(opacity=1.0), mask_options=MaskOptions(size=128))
    expected = band_color_from_hair(hair_rgb)
    assert setup.params.color == pytest.approx(expected, abs=1e-6)
    assert fit.band_color["auto"] and fit.band_color["hair_color"] == pytest.approx(hair_rgb, abs=1e-6)
    # on the pixels: with opacity 1 the band pixels are exactly the resolved colour
    cam = named_camera("front", setup.frame, setup.sphere)
    r = render_view(RenderScene(character, setup), setup, cam, RenderOptions(width=96, height=96, band_edge="hard"))
    band = r.highlight > 0.99
    assert band.sum() > 50
    assert np.abs(r.color[:, band] - np.asarray(expected, np.float32)[:, None]).max() < 1e-5
    # parameters assigned later with color=auto take the setup's hair-derived colour, not a fixed one
    setup.params = HighlightParams(width=0.2)
    assert setup.params.color == pytest.approx(expected)


def test_an_explicit_colour_wins(demo_character):
    character = copy.deepcopy(demo_character)
    fit, setup = build_setup(character, HighlightParams(color=(0.9, 0.2, 0.1)), mask_options=MaskOptions(size=64))
    assert setup.params.color == (0.9, 0.2, 0.1) and not fit.band_color["auto"]


def test_a_setup_without_a_character_falls_back(demo_setup):
    from kirikomi_assets.setup import HighlightSetup

    _, setup = demo_setup
    bare = HighlightSetup(sphere=setup.sphere, frame=setup.frame, params=HighlightParams(), world_up=setup.world_up)
    assert bare.params.color == AUTO_COLOR_FALLBACK


def test_the_layer_stores_the_resolved_rgb(tmp_path):
    from pxr import Usd

    from kirikomi_assets.pipeline import ProcessOptions, ViewSpec, process
    from kirikomi_assets.render.renderer import RenderOptions as RO

    summary = process(None, tmp_path / "o", ProcessOptions(views=ViewSpec(names=("front",)),
                                                           render=RO(width=48, height=48),
                                                           mask=MaskOptions(size=64)))
    stage = Usd.Stage.Open(str(tmp_path / "o" / "kirikomi.usda"))
    stored = stage.GetDefaultPrim().GetAttribute("kirikomi:color").Get()
    assert tuple(stored) == pytest.approx(summary["band_color"]["color"])
    assert summary["parameters"]["color"] == pytest.approx(summary["band_color"]["color"])


def test_auto_samples_the_hair_texture_under_the_mask(tmp_path):
    """The textured fixture: the cap's charts (u < 0.5) brown, the clumps' (u >= 0.5) darker. A painted mask that
    keeps the band off the clumps keeps their colour out of the band's too."""
    from PIL import Image

    from kirikomi_assets.fixtures import TEXTURED_HAIR_SRGB
    from kirikomi_assets.io import load
    from kirikomi_assets.render.images import srgb_to_linear

    from .conftest import FIXTURES

    cap, clumps = (srgb_to_linear(np.array(rgb) / 255.0) for rgb in TEXTURED_HAIR_SRGB)
    fit, setup = build_setup(load(FIXTURES / "variants" / "textured_hair.glb"), HighlightParams(),
                             mask_options=MaskOptions(size=128))
    hair = np.asarray(fit.band_color["hair_color"])
    assert "texture of material 'Hair'" in fit.band_color["how"]
    assert np.all(hair <= np.maximum(cap, clumps) + 1e-6) and np.all(hair >= 0.8 * np.minimum(cap, clumps) - 1e-6)
    assert _hsv(setup.params.color)[2] > _hsv(hair)[2] + 0.2  # lighter than the hair: a highlight
    painted = np.full((64, 64), 255, np.uint8)
    painted[:, 32:] = 0
    Image.fromarray(painted).save(tmp_path / "cap_only.png")
    fit, setup = build_setup(load(FIXTURES / "variants" / "textured_hair.glb"), HighlightParams(),
                             mask_options=MaskOptions(size=128, artist_mask=str(tmp_path / "cap_only.png")))
    hair = np.asarray(fit.band_color["hair_color"])
    # the cap's brown with its strand lines (every 8th texel row at 0.8): nothing of the clumps' darker brown
    assert hair == pytest.approx(cap * (1 - 0.2 / 8), rel=0.03)
    assert setup.params.color == pytest.approx(band_color_from_hair(hair), abs=1e-6)


def test_hair_too_light_for_its_automatic_band_is_warned_about(demo_character):
    from kirikomi_assets.band_color import contrast_problem
    from kirikomi_assets.pipeline import KirikomiWarning

    dark_blue, white = (0.10, 0.16, 0.42), (0.8, 0.8, 0.8)
    assert contrast_problem(dark_blue, band_color_from_hair(dark_blue)) == ""
    assert "hardly shows" in contrast_problem(white, band_color_from_hair(white))
    character = copy.deepcopy(demo_character)
    character.materials[character.part("Hair").material].base_color = white
    with pytest.warns(KirikomiWarning, match="hardly shows; set a colour by hand"):
        fit, _ = build_setup(character, HighlightParams(), mask_options=MaskOptions(size=128))
    assert fit.band_color["problem"]
    import warnings

    with warnings.catch_warnings():  # an explicit colour on the same hair: nothing to say
        warnings.simplefilter("error", KirikomiWarning)
        build_setup(character, HighlightParams(color=(1.0, 0.9, 0.5)), mask_options=MaskOptions(size=128))


def test_a_dense_hair_s_colour_from_spread_triangles_is_its_whole_colour(monkeypatch):
    """Beyond COLOR_FACES triangles a hair part's colour is sampled on evenly spread ones that keep its area: the
    textured fixture's colour within 1/255, and two parts of one hair keep their weights by area."""
    from kirikomi_assets import band_color
    from kirikomi_assets.io import load

    from .conftest import FIXTURES

    character = load(FIXTURES / "variants" / "textured_hair.glb")
    fit, setup = build_setup(character, HighlightParams(), mask_options=MaskOptions(size=128))
    whole = band_color.hair_color(character, setup.hair)[0]
    faces = len(character.part(setup.hair[0].part).faces)
    monkeypatch.setattr(band_color, "COLOR_FACES", faces // 9)
    spread = band_color.hair_color(character, setup.hair)[0]
    assert np.abs(linear_to_srgb(spread) - linear_to_srgb(whole)).max() < 1 / 255
    # the same hair as two targets, one of them sampled sparsely: the mix stays the whole hair's
    target = setup.hair[0]
    part = character.part(target.part)
    half = len(part.faces) // 3
    index = np.arange(len(part.faces))
    first, second = part.subset(index < half, "HairA", "/HairA"), part.subset(index >= half, "HairB", "/HairB")
    character.parts += [first, second]
    targets = [copy.copy(target) for _ in range(2)]
    for t, p in zip(targets, (first, second), strict=True):
        t.part, t.uvs = p.name, p.uvs
    monkeypatch.setattr(band_color, "COLOR_FACES", half // 5)
    mixed = band_color.hair_color(character, targets)[0]
    assert np.abs(linear_to_srgb(mixed) - linear_to_srgb(whole)).max() < 1 / 255
