"""kirikomi validate: rules on clean and bad fixtures against a committed baseline, reports, exit codes."""

from __future__ import annotations

import base64
import contextlib
import io
import json
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from PIL import Image

from kirikomi_assets.cli import main
from kirikomi_assets.validate import ValidateOptions, measure_sweep, validate_asset

from .conftest import FIXTURES, ROOT

VALIDATION = FIXTURES / "validation"
BASELINE = json.loads((ROOT / "tests" / "validation_baseline.json").read_text())


@dataclass
class Ran:
    returncode: int
    stdout: str
    stderr: str


def run(*args) -> Ran:
    """``kirikomi validate ARGS`` as a user runs it, in this process (the CLI is a thin layer: no subprocess)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["validate", *map(str, args)])
    return Ran(code, out.getvalue(), err.getvalue())


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("val")
    r = run(VALIDATION / "clean", VALIDATION / "bad", "--json", out / "r.json", "--html", out / "r.html",
            "--jobs", "2", "-q")
    return r, json.loads((out / "r.json").read_text()), (out / "r.html").read_text()


def test_findings_match_the_committed_baseline(report):
    r, data, _ = report
    assert r.returncode == 1, r.stderr  # bad/ has errors
    got = {}
    for asset in data["assets"]:
        rel = str(asset["path"]).split("validation/", 1)[1]
        got[rel] = sorted({f["rule"] for f in asset["findings"] if f["severity"] != "info"})
    assert got == BASELINE


def test_each_bad_file_breaks_exactly_one_rule_and_every_rule_has_one():
    from kirikomi_assets import plugins

    bad = [k for k in BASELINE if k.startswith("bad/")]
    assert all(len(BASELINE[k]) == 1 for k in bad)
    assert {BASELINE[k][0] for k in bad} == set(plugins.names("rules")), "every built-in rule has a bad file"


def test_a_band_on_eyebrows_named_like_hair_is_caught_by_geometry(report):
    """The brows' material is Hair_02: the names call them hair (as the old gate's detection did)."""
    from kirikomi_assets.fit import NameDetector
    from kirikomi_assets.io.usd import read_usd

    layer = VALIDATION / "bad" / "band_on_eyebrows.usda"
    roles = {c.part: c.role for c in NameDetector().classify(read_usd(layer))}
    assert roles["Object_7"] == roles["Object_8"] == "hair"
    _, data, _ = report
    asset = next(a for a in data["assets"] if a["path"].endswith("band_on_eyebrows.usda"))
    (finding,) = [f for f in asset["findings"] if f["severity"] == "error"]
    assert finding["rule"] == "band-on-hair-and-mask" and "face_down" in finding["views"]
    assert "'Object_7'" in finding["message"] and "eyebrows or lashes" in finding["message"]
    down = next(v for v in asset["views"] if v["name"] == "face_down")
    assert down["off_hair_parts"] == ["Object_7", "Object_8"] and down["off_hair"] > 5


def test_a_missing_band_names_what_hides_it(report):
    _, data, _ = report
    by_name = {a["path"].split("validation/", 1)[1]: a for a in data["assets"]}
    hat = [f for f in by_name["bad/band_under_hat.usda"]["findings"] if f["severity"] == "error"]
    assert {tuple(f["views"]) for f in hat} == {("front",), ("back",)}
    assert all("covered by 'Head_Band'" in f["message"] for f in hat)
    zero = [f for f in by_name["bad/width_zero.usda"]["findings"] if f["severity"] == "error"]
    assert zero and all("no extent" in f["message"] for f in zero)
    front = next(v for v in by_name["bad/band_under_hat.usda"]["views"] if v["name"] == "front")
    assert front["band_place_pixels"] > 100 and front["covered_by"][0]["kind"] == "occluder"


def test_setup_sane_flags_a_sphere_far_larger_than_the_hair_and_one_off_the_head_joint():
    import dataclasses

    from kirikomi_assets.io import load
    from kirikomi_assets.pipeline import load_setup
    from kirikomi_assets.setup import Sphere
    from kirikomi_assets.validate import validate_setup

    r = validate_asset(VALIDATION / "bad" / "sphere_too_large.usda", ValidateOptions(rules=("setup-sane",),
                                                                                    size=64, keep_images=False))
    (finding,) = r["findings"]
    assert "x the hair's half-width at the head" in finding["message"] and finding["value"] > 1.4
    # a skeleton's head joint: the sphere on the head passes, the same sphere moved up by 1.2 radii does not
    c, setup, _ = load_setup(FIXTURES / "variants" / "hair_in_face.glb", None)
    options = ValidateOptions(rules=("setup-sane",), sweep=("yaw=0", "pitch=0"), size=48, keep_images=False)
    assert validate_setup(c, setup, options)["findings"] == []
    lifted = dataclasses.replace(setup, sphere=Sphere(center=setup.sphere.center + [0, 1.2 * setup.sphere.radius, 0],
                                                      radius=setup.sphere.radius))
    messages = [f["message"] for f in validate_setup(c, lifted, options)["findings"]]
    assert any("the head joint 'Head'" in m for m in messages)
    # a mesh node named Head is not a joint: the unrigged demo has nothing to compare with
    assert load(FIXTURES / "demo_small.glb").joints == []


def test_json_report_follows_its_schema(report):
    _, data, _ = report
    schema = json.loads((ROOT / "schemas" / "kirikomi_validation.schema.json").read_text())
    jsonschema.Draft202012Validator(schema).validate(data)
    finding = next(f for a in data["assets"] for f in a["findings"] if f["rule"] == "side-shorter-than-front"
                   and f["severity"] == "error")
    assert finding["value"] > finding["threshold"] and finding["prim"] == "/Character/Hair"


def test_html_is_self_contained_and_its_plots_match_the_data(report):
    _, data, page = report
    assert "http://" not in page and "https://" not in page.replace("https://json-schema", "")
    images = re.findall(r"<img alt='([^']*)' class='(\w+)'(?: data-series='([^']*)')? src='data:image/png;base64,"
                        r"([^']*)'>", page)
    per_asset = len(data["assets"])
    assert sum(1 for alt, *_ in images if alt == "sweep contact sheet") == per_asset
    plots = [(alt, json.loads(series), base64.b64decode(b)) for alt, cls, series, b in images if cls == "plot"]
    assert len(plots) == 2 * per_asset
    for (alt, series, png), asset in zip(plots[::2], data["assets"], strict=True):
        assert alt == "band length vs yaw"
        expected = sorted((v["yaw"], v["length"]) for v in asset["views"] if v["pitch"] == 0.0)
        assert [tuple(p) for p in series] == expected
        img = Image.open(io.BytesIO(png))
        assert img.size[0] > 200 and np.asarray(img.convert("L")).std() > 5  # a drawn plot, not a blank
    # as a browser reads it: a script element's text up to the first "</script", not HTML-decoded
    embedded = json.loads(re.search(r"<script type='application/json' id='report'>(.*?)</script", page, re.S).group(1))
    assert embedded["summary"] == data["summary"]


def test_embedded_json_survives_markup_in_messages():
    from kirikomi_assets.report import json_script

    data = {"message": "a \"quoted\" </script><b>bold</b> & more", "n": [1, 2.5]}
    element = json_script(data, "report")
    text = re.fullmatch(r"<script type='application/json' id='report'>(.*?)</script>", element, re.S).group(1)
    assert json.loads(text) == data


def test_failing_views_are_marked_on_the_contact_sheet(report):
    _, data, page = report
    sheets = re.findall(r"<img alt='sweep contact sheet' class='sheet' src='data:image/png;base64,([^']*)'>", page)
    idx = next(i for i, a in enumerate(data["assets"]) if a["path"].endswith("width_zero.usda"))
    sheet = np.asarray(Image.open(io.BytesIO(base64.b64decode(sheets[idx]))).convert("RGB")).astype(int)
    red = (sheet[..., 0] > 200) & (sheet[..., 1] < 70) & (sheet[..., 2] < 70)
    assert red.sum() > 500
    clean = next(i for i, a in enumerate(data["assets"]) if a["path"].endswith("clean/demo.usda"))
    sheet = np.asarray(Image.open(io.BytesIO(base64.b64decode(sheets[clean]))).convert("RGB")).astype(int)
    assert ((sheet[..., 0] > 200) & (sheet[..., 1] < 70) & (sheet[..., 2] < 70)).sum() == 0


def test_texture_painted_band_is_saw_toothed_and_kirikomi_is_not():
    """The thesis's claim, measured: the same band baked into the texture from the front and seen from other
    views breaks on the bumpy clumps; the sphere-based band stays a drawn curve."""
    from kirikomi_assets.io.usd import read_usd
    from kirikomi_assets.validate import _sweep_views, prepare

    clean = VALIDATION / "clean" / "demo.usda"
    character, setup, _, _ = prepare(str(clean), ValidateOptions())
    views = _sweep_views(setup, ("yaw=-90:90:45", "pitch=-30:30:30"))
    kirikomi, _ = measure_sweep(character, setup, views, 192)
    _, painted_setup, _, _ = prepare(str(VALIDATION / "bad" / "painted_band.usda"), ValidateOptions())
    painted, _ = measure_sweep(read_usd(VALIDATION / "bad" / "painted_band.usda"), painted_setup, views, 192)
    k = max(v.roughness for v in kirikomi if v.roughness is not None)
    p = max(v.roughness for v in painted if v.roughness is not None)
    assert k < 1.2 < p, (k, p)


def test_exit_codes_and_strict(tmp_path):
    assert run(VALIDATION / "clean", "-q").returncode == 0
    assert run(VALIDATION / "bad" / "popping.usda", "-q").returncode == 0  # a warning only
    assert run(VALIDATION / "bad" / "popping.usda", "-q", "--strict").returncode == 1
    r = run(FIXTURES / "bad" / "not_a_model.glb", "-q")
    assert r.returncode == 2 and "not a format kirikomi reads" in r.stdout
    r = run(tmp_path / "missing.usda", "-q")
    assert r.returncode == 2 and "no such file" in r.stdout


def test_list_rules_and_config_overrides(tmp_path):
    r = run("--list-rules")
    assert r.returncode == 0
    for rule in ("band-visible-front-back", "side-shorter-than-front", "arcs-flip-with-pitch", "edges-smooth",
                 "position-within-limits", "band-on-hair-and-mask", "smooth-across-views", "setup-sane"):
        assert rule in r.stdout
    config = tmp_path / "studio.json"
    config.write_text(json.dumps({"$schema": "studio-config", "_comment": "notes are allowed",
                                  "rules": {"edges-smooth": {"severity": "warning", "_why": "painted bands",
                                                             "thresholds": {"max_roughness_px": 5.0}}}}))
    bad = VALIDATION / "bad" / "painted_band.usda"
    assert run(bad, "-q").returncode == 1
    assert run(bad, "-q", "--config", config).returncode == 0
    config.write_text(json.dumps({"rules": {"edges-smooth": {"thresholds": {"nope": 1}}}}))
    r = run(bad, "-q", "--config", config)
    assert r.returncode == 2 and "no threshold 'nope'" in r.stderr
    assert run(bad, "-q", "--rules", "side-shorter-than-front").returncode == 0
    r = run(bad, "--rules", "bogus")
    assert r.returncode == 2 and "unknown rule 'bogus'" in r.stderr


def test_raw_assets_are_fitted_first_and_params_override():
    r = validate_asset(FIXTURES / "demo_small.glb", ValidateOptions(size=128))
    assert r["status"] == "passed", r["findings"]
    r = validate_asset(FIXTURES / "demo_small.glb", ValidateOptions(size=128, overrides={"width": 0.0}))
    assert "band-visible-front-back" in {f["rule"] for f in r["findings"]}


def test_stored_values_are_used_and_out_of_range_ones_clamped():
    from kirikomi_assets.parameters import tolerant_values

    got = tolerant_values({"width": 0.2, "offset": 0.33, "opacity": 1.5, "upper_limit": 0.1, "lower_limit": 0.4,
                               "width_mode": "sideways", "cut_side": "left", "color": [2, 0.5, -1]})
    assert got["offset"] == 0.33 and got["opacity"] == 1.0 and got["upper_limit"] == got["lower_limit"] == 0.4
    assert "width_mode" not in got and got["cut_side"] == "left" and got["color"] == (1.0, 0.5, 0.0)


@pytest.mark.parametrize("overrides, says", [
    ({"opacity": 0.0}, "opacity is 0: the band is drawn fully transparent"),
    # the artist's case: a thin band the page shows, on visible hair, below half a pixel at the check's size
    ({"offset": 0.95, "width": 0.02}, "is on visible hair, but no pixel there is half covered by it at 48 pixels"),
])
def test_a_band_nothing_hides_is_not_said_to_lie_off_the_hair(overrides, says):
    """The front view shows no band pixel though nothing hides the band: the finding says why (it said "the band
    lies off the hair, on nothing (8%)" for both)."""
    r = validate_asset(FIXTURES / "demo_small.glb", ValidateOptions(
        rules=("band-visible-front-back",), size=48, sweep=("yaw=0", "pitch=0"), keep_images=False,
        overrides=overrides))
    front = [f for f in r["findings"] if f["views"] == ["front"]]
    assert front and says in front[0]["message"] and "off the hair" not in front[0]["message"], r["findings"]


def test_a_band_hidden_by_many_parts_is_said_to_be_hidden():
    """The finding weighs everything that covers the band's place, not only the four parts it names."""
    from kirikomi_assets.highlight import HighlightParams
    from kirikomi_assets.rules import _what_hides
    from kirikomi_assets.validation_api import ViewMeasure

    cover = [{"part": f"Hat_{k}", "kind": "occluder", "share": 0.11} for k in range(8)]
    v = ViewMeasure(name="front", yaw=0, pitch=0, band_pixels=0, length=0, position=None, curvature=None,
                    roughness=None, off_hair=0, on_black=0, columns=0, band_place_pixels=500, covered_by=cover[:4],
                    covered_share=0.88)
    why = _what_hides(v, HighlightParams(), 128)
    assert why.startswith("its place is covered by 'Hat_0'") and "thinner" not in why, why


def test_sweep_without_surface_shading_measures_the_same_and_renders_a_picture_when_asked(demo_setup):
    from kirikomi_assets.validate import ShadedViews, _sweep_views

    character, setup = demo_setup
    views = _sweep_views(setup, ("yaw=0:180:90", "pitch=0"))
    eager_measures, eager_images = measure_sweep(character, setup, views, 48)
    lazy_measures, lazy_images = measure_sweep(character, setup, views, 48, shaded=False)
    assert lazy_measures == eager_measures
    assert isinstance(lazy_images, ShadedViews) and not lazy_images._done  # nothing rendered yet
    assert list(lazy_images) == list(eager_images) and len(lazy_images) == len(views)
    assert np.array_equal(lazy_images["side"], eager_images["side"])  # the whole picture, every effect
    assert list(lazy_images._done) == ["side"]  # only the view looked at


def test_a_sweep_without_pictures_traces_only_rays_near_the_sphere_and_measures_the_same(demo_setup, monkeypatch):
    """The measures read the band, its place on the sphere and a pixel around them: tracing only the rays near
    the sphere (RenderOptions.near_sphere) gives every measure of the default sweep, with fewer rays."""
    from kirikomi_assets.render import renderer
    from kirikomi_assets.render.scene import EmbreeVisibility
    from kirikomi_assets.validate import DEFAULT_SWEEP, _sweep_views

    character, setup = demo_setup
    views = _sweep_views(setup, DEFAULT_SWEEP)
    traced = []
    original = EmbreeVisibility.first_hits

    def counted(self, origins, directions, threads=None):
        traced.append(len(directions))
        return original(self, origins, directions, threads)

    monkeypatch.setattr(EmbreeVisibility, "first_hits", counted)
    # the numpy passes (a process that loaded the compiled kernel renders with it, which traces every ray)
    monkeypatch.setattr(renderer, "kernels_for", lambda fused: None)
    every_ray = measure_sweep(character, setup, views, 72)[0]
    all_rays, traced[:] = sum(traced), []
    near = measure_sweep(character, setup, views, 72, shaded=False)[0]
    assert near == every_ray
    assert sum(traced) < 0.9 * all_rays, "the rays far from the sphere should not be traced"
    assert any(m.band_pixels > 50 for m in near), "a sweep without a band proves nothing"


def test_a_third_party_effect_keeps_the_sweep_shaded_and_images_look_up_without_rendering(demo_setup):
    """An effect kirikomi does not know may read the shaded colours (a band fading on dark surfaces): its setup
    is measured as drawn, shading and all. Membership and the sweep size need no picture."""
    import dataclasses

    from kirikomi_assets import plugins
    from kirikomi_assets.render.effects import Effect
    from kirikomi_assets.validate import ShadedViews, _sweep_views, _without_surface
    from kirikomi_assets.validation_api import SweepContext

    class FadeOnDark(Effect):
        name, requires, order, modifies = "fade-on-dark", ("pixels",), 25, "highlight"

        def apply(self, fb, state):
            state.highlight *= np.clip(state.color.sum(axis=0), 0, 1)

    character, setup = demo_setup
    plugins.register("effects", "fade-on-dark", FadeOnDark)
    try:
        faded = dataclasses.replace(setup, params=dataclasses.replace(
            setup.params, effects=(*setup.params.effects, "fade-on-dark")))
        assert _without_surface(faded) is faded
        assert _without_surface(setup).params.effects == tuple(e for e in setup.params.effects if e != "base")
        views = _sweep_views(setup, ("yaw=0", "pitch=0"))
        assert measure_sweep(character, faded, views, 40, shaded=False)[0] == measure_sweep(character, faded,
                                                                                             views, 40)[0]
    finally:
        plugins.unregister("effects", "fade-on-dark")
    _, images = measure_sweep(character, setup, views, 40, shaded=False)
    assert isinstance(images, ShadedViews) and "front" in images and "nowhere" not in images and not images._done
    ctx = SweepContext(path="", character=character, setup=setup, detected_hair=[], views=[], images=images,
                       raw_attributes={}, is_layer=False)
    assert ctx.size_of("front") == (40, 40) and list(images._done) == ["front"]  # no size given: read off it
    assert dataclasses.replace(ctx, view_size=(40, 40)).size_of("side") == (40, 40) and "side" not in images._done


def test_edge_roughness_leaves_out_where_the_band_stops_at_the_hair_outline():
    """A low-poly hairline cuts the band with its own saw-tooth: that edge is the hair's, not the band's."""
    from kirikomi_assets.validate import _edge_roughness

    h, w = 80, 120
    rng = np.random.default_rng(5)
    cols = np.arange(w)
    hairline = 50 + np.where((cols // 6) % 2 == 0, 0, 7) + rng.integers(0, 2, w)  # a stepped, ragged outline
    rows = np.arange(h)[:, None]
    hair = (rows < hairline[None, :]).astype(np.float32)
    smooth_top = np.round(30 + 0.002 * (cols - w / 2) ** 2).astype(int)
    # the band runs from a smooth top edge down to the hairline, where the hair ends
    band = (rows >= smooth_top[None, :]) & (hair > 0.5)
    assert _edge_roughness(band) > 1.2  # measured without the hair, the outline reads as a saw-tooth
    assert _edge_roughness(band, hair) < 0.5
    # a band with saw-toothed edges inside the hair is still rough
    jagged = (rows >= smooth_top[None, :] + 6 * ((cols // 5) % 2)[None, :]) & (rows < 45)
    assert _edge_roughness(jagged, np.ones((h, w), np.float32)) > 1.2


def test_warnings_from_worker_processes_are_shown_as_kirikomi_shows_its_own(tmp_path):
    """With --jobs 2 a worker's warning was printed in Python's format, with a source line under it."""
    for name in ("demo_small.glb", "variants/cap_over_hair.glb"):  # the cap hides the band: a fit warning
        shutil.copy(FIXTURES / name, tmp_path / Path(name).name)
    done = subprocess.run([sys.executable, "-m", "kirikomi_assets.cli", "validate", str(tmp_path), "--jobs", "2",
                           "--size", "32", "--sweep", "yaw=0", "-q"], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode in (0, 1), done.stderr
    assert "kirikomi validate: warning: " in done.stderr and "cap_over_hair.glb" in done.stderr
    assert "KirikomiWarning" not in done.stderr and ".py:" not in done.stderr


def test_a_setup_with_no_effect_drawing_the_band_is_told_so(demo_setup):
    import dataclasses

    from kirikomi_assets.rules import _what_hides
    from kirikomi_assets.validation_api import ViewMeasure

    v = ViewMeasure(name="front", yaw=0, pitch=0, band_pixels=0, length=0, position=None, curvature=None,
                    roughness=None, off_hair=0, on_black=0, columns=0, band_place_pixels=500, covered_by=[],
                    covered_share=0.0)
    params = dataclasses.replace(demo_setup[1].params, effects=("base", "mask"))
    assert _what_hides(v, params, 128).startswith("no effect draws the band (effects = [base, mask])")
    assert "no effect" not in _what_hides(v, demo_setup[1].params, 128)


def test_the_side_length_advice_offers_only_what_would_change(demo_setup):
    """It advised width_mode=paper, the default, to setups already using it: width_mode changes the back half
    of the turn, never the side, so only profile_length is offered."""
    import dataclasses

    from kirikomi_assets.rules import SideShorterThanFront
    from kirikomi_assets.validation_api import SweepContext, ViewMeasure

    def view(yaw, length):
        return ViewMeasure(name=f"v{yaw}", yaw=yaw, pitch=0.0, band_pixels=500, length=length, position=0.5,
                           curvature=0.0, roughness=0.1, off_hair=0, on_black=0, columns=40, band_place_pixels=600)

    character, setup = demo_setup
    for mode in ("paper", "mirrored"):
        s = dataclasses.replace(setup, params=dataclasses.replace(setup.params, width_mode=mode))
        ctx = SweepContext(path="x", character=character, setup=s, detected_hair=[], views=[view(0.0, 1.0),
                           view(90.0, 0.95)], images={}, raw_attributes={}, is_layer=False)
        [finding] = SideShorterThanFront().check(ctx, SideShorterThanFront.thresholds)
        assert "lower profile_length r, now 0.5" in finding.message
        assert "width_mode" not in finding.message, finding.message


def test_an_arc_is_judged_only_where_enough_of_the_band_shows(demo_setup):
    """A few band pixels at the silhouette or under the fringe give any curvature: the shared VRM failed or passed
    arcs-flip-with-pitch with the width (8-35 of 60-170 place pixels face-up). Such a view is an info."""
    from kirikomi_assets.rules import ArcsFlipWithPitch
    from kirikomi_assets.validation_api import SweepContext, ViewMeasure

    def view(name, pitch, curvature, shown, place):
        return ViewMeasure(name=name, yaw=0.0, pitch=pitch, band_pixels=shown, length=0.5, position=0.5,
                           curvature=curvature, roughness=0.1, off_hair=0, on_black=0, columns=20,
                           band_place_pixels=place)

    character, setup = demo_setup
    rule, t = ArcsFlipWithPitch(), ArcsFlipWithPitch.thresholds

    def check(up, down):
        ctx = SweepContext(path="x", character=character, setup=setup, detected_hair=[], views=[up, down],
                           images={}, raw_attributes={}, is_layer=False)
        return rule.check(ctx, t)

    [hidden] = check(view("face_up", -30.0, 0.0, 17, 104), view("face_down", 30.0, 0.08, 300, 700))
    assert hidden.severity == "info" and "face_up (17 of its 104 pixels" in hidden.message
    [wrong] = check(view("face_up", -30.0, -0.2, 80, 104), view("face_down", 30.0, 0.08, 300, 700))
    assert wrong.severity == "default" and "do not flip" in wrong.message
    assert check(view("face_up", -30.0, 0.2, 80, 104), view("face_down", 30.0, -0.2, 300, 700)) == []


def test_a_baked_band_is_measured_with_every_ray(demo_setup):
    """A baked band is mapped onto the hair by its texture, not evaluated on the sphere: tracing only the rays
    near the sphere changed its measures (review)."""
    import dataclasses

    from kirikomi_assets.validate import _band_on_the_sphere_only

    character, setup = demo_setup
    assert _band_on_the_sphere_only(setup)
    baked = dataclasses.replace(setup, params=dataclasses.replace(setup.params, effects=("base", "baked", "mask")))
    assert not _band_on_the_sphere_only(baked)


def test_a_band_that_cannot_be_seen_on_near_white_hair_fails_the_gate(tmp_path):
    """process warned that the automatic band on platinum hair differs from it by 4/255, and validate passed it
    (also with --strict): the gate never looked at the colours."""
    import dataclasses

    from kirikomi_assets.demo import DemoOptions, generate_demo
    from kirikomi_assets.io.gltf import write_glb

    character = generate_demo(DemoOptions(faces=6000))
    hair = character.part("Hair")
    character.materials[hair.material] = dataclasses.replace(character.materials[hair.material],
                                                             base_color=(0.93, 0.93, 0.95), texture=None)
    asset = write_glb(character, tmp_path / "platinum.glb")
    report = tmp_path / "r.json"
    r = run(asset, "--size", "64", "-q", "--json", report)
    found = [f for f in json.loads(report.read_text())["assets"][0]["findings"] if f["rule"] == "band-contrast"]
    assert r.returncode == 1 and found and found[0]["value"] < 12, found
    # what the fit warned goes into the report, naming the asset (a folder's run said not which file it was)
    said = json.loads(report.read_text())["assets"][0]["warnings"]
    assert any(w.startswith(str(asset)) and "hardly shows" in w for w in said), said
    assert f"warning: {asset}: " in r.stderr
    assert run(asset, "--size", "64", "-q", "--set", "color=#ffd27f").returncode == 0


def test_hair_uvs_in_a_sliver_of_the_texture_are_said_by_process_and_named_by_the_gate(tmp_path, capsys):
    """Hair UVs packed into 2 % of the texture: process said nothing, and validate called the mask (708 texels
    that let the band show) 'empty' (a trial's). By default process now unwraps such UVs (and validate passes);
    kept with --unwrap never, process warns and the gate names the sliver."""
    from kirikomi_assets.demo import DemoOptions, generate_demo
    from kirikomi_assets.io.gltf import write_glb

    character = generate_demo(DemoOptions(faces=6000))
    character.part("Hair").uvs = character.part("Hair").uvs * 0.02
    asset = write_glb(character, tmp_path / "corner.glb")
    assert main(["process", str(asset), "-o", str(tmp_path / "auto"), "--size", "64", "-q"]) == 0
    assert "sliver" not in capsys.readouterr().err
    assert run(tmp_path / "auto" / "kirikomi.usda", "--size", "64", "-q").returncode == 0
    assert main(["process", str(asset), "-o", str(tmp_path / "o"), "--size", "64", "-q", "--unwrap", "never"]) == 0
    err = capsys.readouterr().err
    assert "warning:" in err and "use a sliver of the texture" in err, err
    report = tmp_path / "r.json"
    assert run(tmp_path / "o" / "kirikomi.usda", "--size", "64", "-q", "--json", report).returncode == 1
    messages = [f["message"] for f in json.loads(report.read_text())["assets"][0]["findings"]]
    assert any("lets the band show on" in m and "is empty" not in m for m in messages), messages


def test_a_band_that_shows_on_a_sliver_of_its_place_is_a_warning(tmp_path):
    """process warned 'the band at offset ... shows on only 19 % of its place' and validate passed it with no
    word (a trial's strand-ribbon hair); the gate warns below the same share, naming what hides the rest."""
    report = tmp_path / "r.json"
    low = ("--set", "offset=0.05", "--set", "lower_limit=0.0", "--set", "upper_limit=0.1")
    only = ("--rules", "band-visible-front-back")
    r = run(FIXTURES / "demo_small.glb", "--size", "96", "-q", *low, *only, "--json", report)
    found = [f for f in json.loads(report.read_text())["assets"][0]["findings"]
             if f["rule"] == "band-visible-front-back" and f["severity"] == "warning"]
    assert found and found[0]["value"] < 0.35 and "hidden by 'Head'" in found[0]["message"], found
    assert r.returncode == 0
    assert run(FIXTURES / "demo_small.glb", "--size", "96", "-q", "--strict", *low, *only).returncode == 1


def test_the_json_report_says_which_gate_ran_and_its_exit_code(tmp_path):
    """A CI script reading only the report could not tell a --strict run from a plain one, and a folder with no
    assets (exit 2) wrote a report that looked clean (a farm trial's)."""
    import json

    from kirikomi_assets.cli import main

    (tmp_path / "empty").mkdir()
    assert main(["validate", str(tmp_path / "empty"), "--json", str(tmp_path / "e.json"), "-q"]) == 2
    empty = json.loads((tmp_path / "e.json").read_text())
    assert empty["exit_code"] == 2 and empty["problem"].startswith("no assets found in")
    cap = str(FIXTURES / "variants" / "cap_over_hair.glb")  # warnings only
    args = ["validate", cap, "--size", "48", "--sweep", "yaw=0", "-q"]
    plain = main([*args, "--json", str(tmp_path / "p.json")])
    strict = main([*args, "--strict", "--json", str(tmp_path / "s.json")])
    reports = [json.loads((tmp_path / f"{k}.json").read_text()) for k in "ps"]
    assert [r["strict"] for r in reports] == [False, True]
    assert [r["exit_code"] for r in reports] == [plain, strict] and strict == 1
    schema = json.loads((ROOT / "schemas" / "kirikomi_validation.schema.json").read_text())
    import jsonschema

    for report in (empty, *reports):
        jsonschema.validate(report, schema)


def test_a_band_already_at_its_best_offset_is_not_sent_back_to_auto_place(tmp_path, capsys):
    """A trial's cap covering the hair down to the brows: after process --auto-place, validate warned that the band
    shows on little of its place and advised --auto-place, the option that made the setup. Where no other offset
    shows more of it, the warning says so instead."""
    import numpy as np

    from kirikomi_assets.character import Material, MeshPart
    from kirikomi_assets.demo import HEAD_CENTER, HEAD_RADII, DemoOptions, _grid_faces, generate_demo
    from kirikomi_assets.io.gltf import write_glb

    character = generate_demo(DemoOptions(faces=6000))
    lat, lon = np.radians(np.linspace(90, -30, 41)), np.linspace(0, 2 * np.pi, 65)
    d = np.stack([np.cos(lat)[:, None] * np.sin(lon), np.sin(lat)[:, None] * np.ones_like(lon),
                  np.cos(lat)[:, None] * np.cos(lon)], -1)
    v = (d * HEAD_RADII.max() * 1.2 + HEAD_CENTER + [0, 0.012, 0]).reshape(-1, 3)
    f = _grid_faces(len(lat) - 1, len(lon) - 1)
    f = f[(v[f][:, :, 1] > HEAD_CENTER[1] + 0.02).all(axis=1)]  # a crown down to just above the brows
    character.materials.append(Material("Felt", (0.1, 0.3, 0.1)))
    character.parts.append(MeshPart("Mesh_012", "/Character/Mesh_012", v, f, material=len(character.materials) - 1))
    asset = write_glb(character, tmp_path / "cap.glb")
    out = tmp_path / "o"
    assert main(["process", str(asset), "-o", str(out), "--size", "96", "-q", "--auto-place"]) == 0
    capsys.readouterr()
    report = tmp_path / "r.json"
    run(out / "kirikomi.usda", "--size", "96", "-q", "--json", report)
    messages = [f["message"] for f in json.loads(report.read_text())["assets"][0]["findings"]
                if f["rule"] == "band-visible-front-back"]
    shows_little = [m for m in messages if "of its place from the front" in m]
    assert shows_little and all("--auto-place" not in m and "no offset shows it on much more" in m
                                for m in shows_little), messages


def test_headwear_hiding_the_band_from_the_back_says_how_a_studio_accepts_it(tmp_path):
    """A hood (a trial's) or a cap covers all of the band's place from the back: no offset can show it, and the
    error did not say what to do. It names the config that lowers the check to a warning, and that config passes."""
    from kirikomi_assets.cli import main as kirikomi

    from .conftest import FIXTURES

    out = tmp_path / "o"
    assert kirikomi(["process", str(FIXTURES / "variants" / "cap_over_hair.glb"), "-o", str(out), "--size", "96", "-q",
                     "--auto-place"]) == 0
    ran = run(out / "kirikomi.usda", "--size", "96")
    assert ran.returncode == 1 and "no band visible from the back" in ran.stdout, ran.stdout
    config_text = '{"rules": {"band-visible-front-back": {"severity": "warning"}}}'
    assert config_text in ran.stdout, ran.stdout
    config = tmp_path / "studio.json"
    config.write_text(config_text)
    accepted = run(out / "kirikomi.usda", "--size", "96", "--config", config)
    wanted = "warning band-visible-front-back: no band visible from the back"
    assert accepted.returncode == 0 and wanted in accepted.stdout, accepted.stdout


def test_an_asset_whose_hair_is_not_found_gets_the_way_to_name_it(tmp_path):
    """validate of a file whose meshes have no hair-like names said 'found no hair' and nothing else (a trial's):
    the advice process gives (--hair) is in the result, and a note says to name the hair with process, then
    validate what it wrote."""
    from kirikomi_assets.demo import DemoOptions, generate_demo
    from kirikomi_assets.io.gltf import write_glb

    character = generate_demo(DemoOptions(faces=3000))
    for k, part in enumerate(character.parts):
        part.name = part.path = f"Object_{k}"
    for material in character.materials:
        material.name = "Material"
    asset = write_glb(character, tmp_path / "neutral.glb")
    ran = run(asset, "--size", "64")
    assert ran.returncode == 2 and "found no hair" in ran.stdout and "name the hair meshes with --hair" in ran.stdout
    assert "note: --hair is an option of kirikomi process, not of validate: run kirikomi process ASSET -o OUT with " \
           "it, then kirikomi validate OUT/kirikomi.usda" in ran.stdout, ran.stdout
