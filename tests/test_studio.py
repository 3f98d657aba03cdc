"""The live tuning studio: the page's band against the reference renderer in a real browser (headless Chromium,
WebGL2 through SwiftShader, driven by Playwright), the command's contract, the server's security and Save."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from kirikomi_assets.errors import ParameterError
from kirikomi_assets.masks import MaskOptions
from kirikomi_assets.render.camera import EXTRA_VIEWS, THESIS_VIEWS, Camera, named_camera
from kirikomi_assets.render.images import to_rgb8
from kirikomi_assets.render.renderer import RenderOptions, render_view
from kirikomi_assets.render.scene import RenderScene
from kirikomi_assets.studio import browser
from kirikomi_assets.studio.bench import band_iou as iou
from kirikomi_assets.studio.bench import probe_pixels as probe_mask
from kirikomi_assets.studio.server import MAX_BODY_BYTES, StudioServer
from kirikomi_assets.studio.session import StudioOptions, StudioSession

from .conftest import FIXTURES, PROBE

SIZE = 192
NO_BROWSER = browser.missing()
needs_browser = pytest.mark.skipif(bool(NO_BROWSER), reason=f"no headless browser here: {NO_BROWSER}")


# ---------------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------------
def cpu_image(session: StudioSession, camera: Camera, params: dict | None = None, sphere=None) -> np.ndarray:
    """The reference renderer's picture of the session's setup: (H, W, 3) uint8 sRGB."""
    settings = {}
    if params:
        settings["params"] = params
    if sphere:
        settings["sphere"] = sphere
    setup = session.settings_setup(settings)
    result = render_view(RenderScene(session.character, setup), setup, camera, RenderOptions(width=SIZE, height=SIZE))
    return to_rgb8(result.color)


def compare(gpu: np.ndarray, cpu: np.ndarray) -> tuple[float, float, int]:
    """(band IoU, mean colour difference on band pixels in 1/255, band pixels) of two probe images.

    Band pixels are where either image shows the band with any coverage: the CPU's composite differs from
    its no-band picture there (edge pixels included, so the colour figure covers the anti-aliased edge).
    """
    a, b = probe_mask(gpu), probe_mask(cpu)
    band = a | b
    diff = np.abs(gpu.astype(np.int32) - cpu.astype(np.int32)).mean(axis=2)
    return iou(a, b), float(diff[band].mean()) if band.any() else 0.0, int(band.sum())


def camera_query(camera: Camera) -> str:
    return "camera=" + "+".join([f"eye={','.join(f'{v:.9g}' for v in camera.eye)}",
                                 f"target={','.join(f'{v:.9g}' for v in camera.target)}",
                                 f"up={','.join(f'{v:.9g}' for v in camera.up)}", f"fov={camera.fov_y:g}"])


def random_cameras(session: StudioSession, count: int, seed: int) -> list[Camera]:
    """Cameras around the head at random directions, distances, targets near the head and rolls."""
    rng = np.random.default_rng(seed)
    sphere = session.setup.sphere
    cams = []
    while len(cams) < count:
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        if abs(direction @ session.setup.frame.up) > 0.8:
            continue
        eye = sphere.center + direction * sphere.radius * rng.uniform(5.0, 9.0)
        target = sphere.center + rng.normal(size=3) * sphere.radius * 0.25
        up = session.setup.frame.up + rng.normal(size=3) * 0.2
        cams.append(Camera(eye=eye, target=target, up=up, fov_y=float(rng.uniform(24, 40)), name=f"random{len(cams)}"))
    return cams


def page_camera(page, camera: Camera) -> np.ndarray:
    page.evaluate("(c) => { window.kirikomi.applyCamera(c); window.kirikomi.draw(); }",
                  {"eye": camera.eye.tolist(), "target": camera.target.tolist(), "up": camera.up.tolist(),
                   "fov": camera.fov_y})
    return browser.canvas_pixels(page)


def probe_query() -> str:
    return "&".join(f"set={k}={','.join(map(str, v)) if isinstance(v, list) else v}" for k, v in PROBE.items())


def tilted_hair_in_face_glb(path: Path) -> tuple[Path, np.ndarray]:
    """The hard case: hair inside the face mesh (known by skin weights only), its UVs collapsed (so they are
    generated) and the whole character tilted 20 degrees sideways and 12 forward. Returns (file, rotation)."""
    from kirikomi_assets.fixtures import _rotation_x, skinned_demo
    from kirikomi_assets.io.gltf import write_glb

    character = skinned_demo(merge_hair_into_face=True)
    face = character.part("Face")
    face.uvs = np.full_like(face.uvs, 0.5)
    a, b = np.radians(20.0), np.radians(12.0)
    roll = np.array([[np.cos(a), -np.sin(a), 0, 0], [np.sin(a), np.cos(a), 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    pivot = np.eye(4)
    pivot[:3, 3] = (0, 1.4, 0)
    turn = pivot @ roll @ _rotation_x(np.degrees(b)) @ np.linalg.inv(pivot)
    for part in character.parts:
        part.vertices = part.vertices @ turn[:3, :3].T + turn[:3, 3]
    for joint in character.joints:
        joint.rest = turn @ joint.rest
        joint.posed = joint.rest.copy()
    return write_glb(character, path), turn[:3, :3]




@pytest.fixture(scope="module")
def demo_studio(tmp_path_factory):
    from kirikomi_assets.demo import DemoOptions, generate_demo
    from kirikomi_assets.io.gltf import write_glb

    folder = tmp_path_factory.mktemp("studio_demo")
    asset = write_glb(generate_demo(DemoOptions(seed=0, faces=12000)), folder / "demo.glb")
    session = StudioSession(asset, StudioOptions(out_dir=folder / "tuned", mask=MaskOptions(size=256)))
    with StudioServer(session) as server:
        yield session, server, folder
    session.close()


@pytest.fixture(scope="module")
def hard_studio(tmp_path_factory):
    folder = tmp_path_factory.mktemp("studio_hard")
    asset, rotation = tilted_hair_in_face_glb(folder / "tilted_hair_in_face.glb")
    session = StudioSession(asset, StudioOptions(out_dir=folder / "tuned", mask=MaskOptions(size=256)))
    session.set_frame(rotation @ session.setup.frame.up, rotation @ session.setup.frame.forward)
    with StudioServer(session) as server:
        yield session, server, folder
    session.close()


def open_page(chromium, server: StudioServer, extra: str, size: int = SIZE, ui: bool = False):
    page = chromium.new_page()
    page.goto(f"{server.url}&size={size}{'' if ui else '&ui=0'}&{extra}")
    browser.wait_ready(page)
    return page


# ---------------------------------------------------------------------------------------------------
# parity with the reference renderer
# ---------------------------------------------------------------------------------------------------
FIGURES: dict[str, tuple[float, float, int]] = {}


@needs_browser
@pytest.mark.parametrize("view", [*THESIS_VIEWS, *EXTRA_VIEWS])
def test_demo_thesis_views_match_the_reference_renderer(chromium, demo_studio, view):
    session, server, _ = demo_studio
    page = open_page(chromium, server, f"view={view}&{probe_query()}")
    gpu = browser.canvas_pixels(page)
    page.close()
    assert gpu.shape == (SIZE, SIZE, 3)
    cpu = cpu_image(session, named_camera(view, session.setup.frame, session.setup.sphere), PROBE)
    band_iou, colour, pixels = compare(gpu, cpu)
    FIGURES[f"demo {view}"] = (band_iou, colour, pixels)
    assert pixels > 30, "the probe band should show from every thesis view of the demo"
    assert band_iou >= 0.97, f"{view}: band IoU {band_iou:.4f}"
    assert colour <= 2.0, f"{view}: mean colour difference {colour:.2f}/255 on band pixels"


@needs_browser
def test_demo_random_cameras_and_the_default_colour_match(chromium, demo_studio):
    session, server, _ = demo_studio
    cams = random_cameras(session, 4, seed=7)
    page = open_page(chromium, server, f"{camera_query(cams[0])}&{probe_query()}")
    for k, cam in enumerate(cams):
        gpu = browser.canvas_pixels(page) if k == 0 else page_camera(page, cam)
        band_iou, colour, pixels = compare(gpu, cpu_image(session, cam, PROBE))
        FIGURES[f"demo random {k}"] = (band_iou, colour, pixels)
        assert band_iou >= 0.97 and colour <= 2.0, (cam.to_dict(), band_iou, colour)
    page.close()
    # the default semi-transparent tint: compare colours wherever the CPU composite shows the band
    page = open_page(chromium, server, "view=diagonal")
    gpu = browser.canvas_pixels(page)
    page.close()
    cam = named_camera("diagonal", session.setup.frame, session.setup.sphere)
    cpu = cpu_image(session, cam)
    plain = cpu_image(session, cam, {"effects": ["base"]})
    band = np.abs(cpu.astype(int) - plain.astype(int)).max(axis=2) > 0
    colour = float(np.abs(gpu.astype(int) - cpu.astype(int)).mean(axis=2)[band].mean())
    FIGURES["demo diagonal, default colour"] = (float("nan"), colour, int(band.sum()))
    assert band.sum() > 30 and colour <= 2.0
    # and the whole picture, not only the band, is the preview's
    assert float(np.abs(gpu.astype(int) - cpu.astype(int)).mean()) < 1.0


@needs_browser
def test_set_color_auto_in_the_address_is_the_hair_colour(chromium, demo_studio):
    session, server, _ = demo_studio
    page = open_page(chromium, server, "view=front&set=color=auto&set=opacity=0.9")
    params = page.evaluate("() => window.kirikomi.settings.params")
    page.close()
    assert params["color"] == pytest.approx(list(session.setup.auto_color), abs=1e-6) and params["opacity"] == 0.9


@needs_browser
def test_hard_fixture_matches_the_reference_renderer(chromium, hard_studio):
    """Tilted head frame, hair inside the face mesh (split by skin weights), generated UVs (TEXCOORD_1)."""
    session, server, _ = hard_studio
    hair = session.setup.hair[0]
    assert hair.uv_source == "xatlas" and session.character.part(hair.part).split_reason
    assert abs(session.setup.frame.up @ np.array([0.0, 1.0, 0.0])) < 0.95  # really tilted
    cams = [named_camera(v, session.setup.frame, session.setup.sphere) for v in THESIS_VIEWS]
    cams += random_cameras(session, 3, seed=11)
    page = open_page(chromium, server, f"view=front&{probe_query()}")
    for k, cam in enumerate(cams):
        gpu = browser.canvas_pixels(page) if k == 0 else page_camera(page, cam)
        band_iou, colour, pixels = compare(gpu, cpu_image(session, cam, PROBE))
        FIGURES[f"hard {cam.name}"] = (band_iou, colour, pixels)
        if k < len(THESIS_VIEWS):
            assert pixels > 30, cam.name
        assert band_iou >= 0.97 and colour <= 2.0, (cam.name, band_iou, colour)
    page.close()


@needs_browser
def test_the_minimal_example_page_patches_the_hair_materials(chromium, demo_studio):
    _, server, _ = demo_studio
    page = chromium.new_page()
    page.set_viewport_size({"width": 320, "height": 320})
    page.goto(server.url.replace("/?", "/static/example.html?"))
    browser.wait_ready(page)
    before = browser.canvas_pixels(page)
    page.evaluate("(p) => kirikomiBand.setParams(p)", PROBE)
    page.wait_for_function("() => true")
    page.wait_for_timeout(200)
    after = browser.canvas_pixels(page)
    page.close()
    assert probe_mask(before).sum() == 0
    assert probe_mask(after).sum() > 30  # the band, on the hair's own lit material


@needs_browser
def test_the_minimal_example_runs_from_any_static_server(chromium, tmp_path):
    """An integrator copies the static folder and a *_kirikomi.glb to a plain web server and opens
    example.html?model=...: the band is drawn; a file without the extension is drawn without it, with a message
    and no page error."""
    import functools
    import http.server
    import shutil
    import threading

    from kirikomi_assets.pipeline import ProcessOptions, ViewSpec, process
    from kirikomi_assets.studio.server import STATIC_ROOT

    site = tmp_path / "site"
    shutil.copytree(STATIC_ROOT, site)
    process(FIXTURES / "demo_small.glb", tmp_path / "out", ProcessOptions(
        mask=MaskOptions(size=128), render=RenderOptions(width=16, height=16), views=ViewSpec(names=("front",))))
    shutil.copy(tmp_path / "out" / "demo_small_kirikomi.glb", site / "with.glb")
    shutil.copy(FIXTURES / "demo_small.glb", site / "without.glb")
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(site))
    handler.log_message = lambda *a, **k: None
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    try:
        shown = {}
        for name in ("with", "without"):
            page = chromium.new_page()
            errors = []
            page.on("pageerror", lambda e, errors=errors: errors.append(str(e)))
            page.set_viewport_size({"width": 160, "height": 160})
            page.goto(f"http://127.0.0.1:{httpd.server_address[1]}/example.html?model={name}.glb")
            browser.wait_ready(page)
            if name == "with":
                page.evaluate("(p) => kirikomiBand.setParams(p)", PROBE)
                page.wait_for_timeout(200)
            shown[name] = (probe_mask(browser.canvas_pixels(page)).sum(), page.inner_text("#kirikomi-message"),
                           errors)
            page.close()
    finally:
        httpd.shutdown()
        httpd.server_close()
    assert shown["with"][0] > 30 and shown["with"][2] == [], shown["with"]
    assert "no KIRIKOMI_hair_highlight extension" in shown["without"][1] and shown["without"][2] == [], shown


@needs_browser
def test_the_plugin_patches_mtoon_materials_of_a_real_vrm(chromium, tmp_path):
    """Integrator mode on a VRM loaded through three-vrm: MToon (with its outline as a second material) gets
    the band before its tone mapping."""
    from .conftest import shared_asset

    session = StudioSession(shared_asset("godette_lowpoly.vrm"), StudioOptions(out_dir=tmp_path / "t"))
    try:
        with StudioServer(session) as server:
            page = open_page(chromium, server, "view=front", size=64)
            result = page.evaluate("""async () => {
              const THREE = await import('three');
              const { GLTFLoader } = await import('three/addons/loaders/GLTFLoader.js');
              const { VRMLoaderPlugin } = await import('@pixiv/three-vrm');
              const { KirikomiHighlightPlugin } = await import('/static/kirikomi_highlight.js');
              const loader = new GLTFLoader();
              loader.register((p) => new KirikomiHighlightPlugin(p));
              loader.register((p) => new VRMLoaderPlugin(p));
              const gltf = await loader.loadAsync('/asset/model.vrm');
              const band = gltf.userData.kirikomi;
              band.patchMaterials();
              band.setParams({ color: [0, 1, 0], opacity: 1 });
              const canvas = document.createElement('canvas');
              canvas.width = canvas.height = 256;
              const renderer = new THREE.WebGLRenderer({ canvas, preserveDrawingBuffer: true });
              const scene = new THREE.Scene();
              scene.add(gltf.scene, new THREE.AmbientLight(0xffffff, 2));
              const camera = new THREE.PerspectiveCamera(30, 1, 0.01, 100);
              const c = band.restSphere.center, f = band.restFrame.forward;
              const d = 1.75 * band.restSphere.radius / Math.sin(Math.PI / 12);
              camera.position.set(c[0] + d * f[0], c[1] + d * f[1], c[2] + d * f[2]);
              camera.lookAt(...c);
              band.update(camera, renderer);
              renderer.render(scene, camera);
              const gl = renderer.getContext();
              const px = new Uint8Array(256 * 256 * 4);
              gl.readPixels(0, 0, 256, 256, gl.RGBA, gl.UNSIGNED_BYTE, px);
              let green = 0;
              for (let i = 0; i < px.length; i += 4) if (px[i + 1] > 216 && px[i] < 96 && px[i + 2] < 96) green++;
              const types = band.materials.map((m) => (m.isMToonMaterial ? 'MToonMaterial' : m.type));
              return { green, types, vrm: !!gltf.userData.vrm };
            }""")
            page.close()
    finally:
        session.close()
    assert result["vrm"] and "MToonMaterial" in result["types"]
    assert result["green"] > 100, result


@needs_browser
@pytest.mark.parametrize("query, message", [("view=nowhere", "unknown view"), ("size=3", "size=3"),
                                            ("set=width=-1", "width"), ("set=nothing=1", "unknown parameter"),
                                            ("camera=eye=0,1,2", "target")])
def test_bad_page_addresses_say_what_is_wrong_and_never_claim_ready(chromium, demo_studio, query, message):
    _, server, _ = demo_studio
    page = chromium.new_page()
    page.goto(f"{server.url}&ui=0&{query}")
    with pytest.raises(RuntimeError, match=message) as failure:
        browser.wait_ready(page)
    if query == "view=nowhere":  # the views render.camera knows by name, no more and no fewer
        assert str(failure.value).endswith(f"known: {', '.join({**THESIS_VIEWS, **EXTRA_VIEWS})}")
    assert page.evaluate("() => document.documentElement.dataset.kirikomiReady") is None
    page.close()


def assert_same_terms(js: dict, ref, tolerance: float) -> None:
    """The page's per-view terms (a JSON object) equal :class:`~kirikomi_assets.highlight.ViewTerms`."""
    for name in ("f", "m", "k"):
        assert js[name] == pytest.approx(getattr(ref, name), abs=tolerance), name
    assert js["kb"] == pytest.approx(ref.kb, abs=max(tolerance, 1e-9))  # a quotient near the blend: 1e-9
    assert np.allclose(js["F"], ref.cut_direction, atol=tolerance)


@needs_browser
def test_view_terms_in_the_page_equal_highlight_view_terms(chromium, demo_studio):
    from kirikomi_assets.highlight import view_terms_for

    session, server, _ = demo_studio
    page = open_page(chromium, server, "view=face_up&set=cut_side=left&set=width_mode=mirrored&set=offset=0.3")
    terms = page.evaluate("() => window.kirikomi.band.lastTerms")
    page.close()
    setup = session.settings_setup({"params": {"cut_side": "left", "width_mode": "mirrored", "offset": 0.3}})
    ref = view_terms_for(setup, named_camera("face_up", setup.frame, setup.sphere))
    assert_same_terms(terms, ref, 1e-9)


@needs_browser
def test_the_modules_view_terms_equal_highlight_view_terms_on_random_and_degenerate_views(chromium, demo_studio):
    """viewTerms() in kirikomi_highlight.js against highlight.view_terms: random frames and cameras, both width
    modes and cut sides, and cameras looking straight along A or within 1e-6 of it (the K^.B blend)."""
    from kirikomi_assets.highlight import HighlightParams, view_terms

    _, server, _ = demo_studio
    rng = np.random.default_rng(3)
    cases = []
    for k in range(120):
        a = rng.normal(size=3)
        a /= np.linalg.norm(a)
        b = rng.normal(size=3)
        b -= (b @ a) * a
        b /= np.linalg.norm(b)
        p = rng.normal(size=3)
        if k % 4 == 0:  # along A, exactly or nearly: E x A and K vanish
            h = -a + (rng.normal(size=3) * 1e-6 if k % 8 else 0)
        else:
            h = rng.normal(size=3)
        h /= np.linalg.norm(h)
        o = p - h * rng.uniform(0.5, 5)
        c = np.cross(np.cross(h, rng.normal(size=3)), h)
        lower = float(rng.uniform(-1, 0.5))
        params = {"offset": float(rng.uniform(-1, 1)), "upper_limit": float(rng.uniform(lower, 1)),
                  "lower_limit": lower, "profile_length": float(rng.uniform(0, 1)),
                  "width_mode": ["paper", "mirrored"][k % 2], "cut_side": ["right", "left"][(k // 2) % 2]}
        vectors = [np.asarray(v, float).tolist() for v in (a, b, [0, 1, 0], o, p, c, h)]
        cases.append({"params": params, "vectors": vectors})
    page = open_page(chromium, server, "view=front")
    got = page.evaluate("""async (cases) => {
        const m = await import('/static/kirikomi_highlight.js');
        return cases.map((c) => m.viewTerms(c.params, ...c.vectors)); }""", cases)
    page.close()
    for case, js in zip(cases, got, strict=True):
        ref = view_terms(HighlightParams.from_dict(case["params"]), *case["vectors"])
        assert_same_terms(js, ref, 1e-12)


@needs_browser
def test_a_mouse_drag_on_a_control_changes_the_picture_as_the_renderer_predicts(chromium, demo_studio):
    session, server, _ = demo_studio
    page = open_page(chromium, server, f"view=front&{probe_query()}", ui=True)
    before = browser.canvas_pixels(page)
    slider = page.locator("#param-width")
    box = slider.bounding_box()
    start = page.evaluate("() => window.kirikomi.settings.params.width")
    # grab the thumb where the value puts it and drag it to the left
    spec = page.evaluate("() => [Number(document.getElementById('param-width').min), "
                         "Number(document.getElementById('param-width').max)]")
    x0 = box["x"] + box["width"] * (start - spec[0]) / (spec[1] - spec[0])
    y = box["y"] + box["height"] / 2
    page.mouse.move(x0, y)
    page.mouse.down()
    for k in range(1, 11):
        page.mouse.move(x0 - 2 * k, y)
    page.mouse.up()
    page.wait_for_timeout(100)
    width = page.evaluate("() => window.kirikomi.settings.params.width")
    assert start - 0.25 < width < start - 0.03, (start, width)
    page.evaluate("() => window.kirikomi.draw()")
    after = browser.canvas_pixels(page)
    assert page.evaluate("() => window.kirikomi.history") == 2  # one drag, one undo step
    page.evaluate("() => { window.kirikomi.undo(); }")
    assert page.evaluate("() => window.kirikomi.settings.params.width") == pytest.approx(start)
    page.evaluate("() => { window.kirikomi.redo(); }")
    assert page.evaluate("() => window.kirikomi.settings.params.width") == pytest.approx(width)
    page.close()
    cam = named_camera("front", session.setup.frame, session.setup.sphere)
    predicted = cpu_image(session, cam, {**PROBE, "width": width})
    assert probe_mask(after).sum() < probe_mask(before).sum() * 0.95  # a narrower band
    band_iou, colour, _ = compare(after, predicted)
    FIGURES["demo front after a drag of width"] = (band_iou, colour, int(probe_mask(after).sum()))
    assert band_iou >= 0.97 and colour <= 2.0


@needs_browser
def test_save_round_trips_through_kirikomi_preview(chromium, demo_studio, tmp_path):
    from kirikomi_assets.cli import main
    from kirikomi_assets.parameters import load_params_file

    session, server, folder = demo_studio
    sphere = {"center": (session.setup.sphere.center + [0.0, 0.01, 0.0]).tolist(),
              "radius": session.setup.sphere.radius * 1.05}
    settings = {"params": {**PROBE, "offset": 0.38, "width": 0.22, "cut_side": "left"}, "sphere": sphere}
    page = open_page(chromium, server, "view=front")
    saved = page.evaluate("""async (settings) => {
        const token = new URLSearchParams(location.search).get('token');
        const r = await fetch('/api/save', {method: 'POST', body: JSON.stringify(settings),
            headers: {'Content-Type': 'application/json', 'X-Kirikomi-Token': token}});
        return await r.json(); }""", settings)
    out = Path(saved["out_dir"])
    assert (out / "kirikomi.usda").is_file() and (out / "params.json").is_file()
    assert (out / saved["files"]["gltf"]).is_file() and all((out / m).is_file() for m in saved["files"]["masks"])
    assert load_params_file(out / "params.json")["offset"] == 0.38  # valid against the schema
    page.close()
    # what the page shows with those settings (it starts from the same sphere through its state) ...
    page = open_page(chromium, server, "view=front&" + "&".join(
        f"set={k}={','.join(map(str, v)) if isinstance(v, list) else v}" for k, v in settings["params"].items()))
    page.evaluate("(s) => { window.kirikomi.band.setSphere(s.center, s.radius); window.kirikomi.draw(); }", sphere)
    gpu = browser.canvas_pixels(page)
    page.close()
    # ... is what `kirikomi preview tuned/kirikomi.usda` renders
    cam = named_camera("front", session.setup.frame, session.setup.sphere)
    spec = camera_query(cam)[len("camera="):].replace("+", " ")
    assert main(["preview", str(out / "kirikomi.usda"), "-o", str(tmp_path / "shots"), "--size", str(SIZE),
                 "--camera", spec + " name=front", "-q"]) == 0
    from PIL import Image

    cpu = np.asarray(Image.open(tmp_path / "shots" / "previews" / "front.png").convert("RGB"))
    band_iou, colour, pixels = compare(gpu, cpu)
    FIGURES["saved layer, kirikomi preview"] = (band_iou, colour, pixels)
    assert pixels > 30 and band_iou >= 0.97 and colour <= 2.0


def _at_a_time(chromium, path: Path, time: float | None, tmp_path: Path, hair: tuple[str, ...] = (),
               head_moves: bool = True):
    from kirikomi_assets.pipeline import FitOptions, load_setup, render_setup

    fit = FitOptions(hair=hair)
    session = StudioSession(path, StudioOptions(out_dir=tmp_path / "tuned", mask=MaskOptions(size=256), fit=fit))
    try:
        with StudioServer(session) as server:
            page = open_page(chromium, server, f"view=front&{probe_query()}" + (f"&time={time}" if time else ""))
            gpu = browser.canvas_pixels(page)
            page.close()
        character, setup, _ = load_setup(path, None, PROBE, fit, mask_options=MaskOptions(size=256), time=time)
        posed = render_setup(character, setup)
        cam = named_camera("front", posed.frame, posed.sphere)
        result = render_view(RenderScene(character, posed), posed, cam, RenderOptions(width=SIZE, height=SIZE))
        cpu = to_rgb8(result.color)
        if time and head_moves:  # the pose really moved the head
            assert np.linalg.norm(posed.sphere.center - setup.sphere.center) > 1e-3 * setup.sphere.radius
        whole = float(np.abs(gpu.astype(int) - cpu.astype(int)).mean())
        band_iou, colour, pixels = compare(gpu, cpu)
        FIGURES[f"{path.name} at {time}"] = (band_iou, colour, pixels)
        assert pixels > 30 and band_iou >= 0.97 and colour <= 2.0, (band_iou, colour, pixels)
        assert whole < 1.0, f"the whole picture differs by {whole:.2f}/255 on average (textures? shading?)"
    finally:
        session.close()


@needs_browser
@pytest.mark.parametrize("asset, time", [("variants/animated.glb", 0.6), ("variants/usd_time_samples.usda", 0.5),
                                         ("variants/usdskel_nod.usda", 0.5), ("variants/vrm0.vrm", None),
                                         ("variants/vrm1.vrm", None)])
def test_animation_and_vrm_match_kirikomi_preview_at_a_time(chromium, tmp_path, asset, time):
    """glTF clips (AnimationMixer), USD time samples and UsdSkel (sampled by the server), VRM 0.x/1.0 through
    three-vrm: the sphere and head frame follow the head as --time does."""
    _at_a_time(chromium, FIXTURES / asset, time, tmp_path)


@needs_browser
@pytest.mark.parametrize("asset", ["variants/zup_subtree.usda", "variants/zup_centimetres.usda",
                                   "variants/fbx_x100.glb", "variants/tall_23_units.glb",
                                   "variants/skinned_ignored_transform.glb", "variants/eyebrow_and_hat.glb",
                                   "variants/usd_material_subsets.usda", "demo_collapsed_uv.glb",
                                   "validation/clean/demo_mirrored.usda"])
def test_every_kind_of_fixture_matches_kirikomi_preview(chromium, tmp_path, asset):
    """Z-up stages in centimetres, a Z-up subtree without materials, FBX x100 roots, 23-unit characters, skinned
    meshes whose node transform must be ignored, eyebrows and hats named like hair, USD material subsets,
    collapsed UVs, a mirrored rig: the whole picture, not only the band, is the preview's."""
    _at_a_time(chromium, FIXTURES / asset, None, tmp_path)


@needs_browser
@pytest.mark.parametrize("name, time, hair", [("godette_lowpoly.vrm", None, ()),
                                              ("cesiumman.usdz", 0.5, ("Cesium_Man_2",))])
def test_real_characters_match_kirikomi_preview(chromium, tmp_path, name, time, hair):
    """A textured VRM with hair split out of shared meshes; a textured, walking UsdSkel character (USDZ)."""
    from .conftest import shared_asset

    # Cesium Man has no head joint or head mesh: the sphere stays where it was fitted while he walks
    _at_a_time(chromium, shared_asset(name), time, tmp_path, hair, head_moves=False)


def test_figures_are_reported():
    """Print the measured parity figures (pytest -s shows them); runs last in this module."""
    for name, (band_iou, colour, pixels) in FIGURES.items():
        print(f"{name:<40} IoU {band_iou:.4f}  mean colour diff {colour:.3f}/255  band px {pixels}")


@needs_browser
def test_the_panel_marks_parts_refits_checks_picks_colours_and_saves(chromium, tmp_path):
    """The page's own controls, clicked as a user clicks them."""
    session = StudioSession(FIXTURES / "demo_small.glb", StudioOptions(out_dir=tmp_path / "tuned",
                                                                       mask=MaskOptions(size=128)))
    try:
        with StudioServer(session) as server:
            page = open_page(chromium, server, "view=front", size=320, ui=True)
            canvas = page.locator("#kirikomi-view").bounding_box()
            # click the body in "mark excluded" mode, then Refit on the server
            page.check("input[name=pick][value=exclude]")
            page.mouse.click(canvas["x"] + canvas["width"] * 0.5, canvas["y"] + canvas["height"] * 0.97)
            page.wait_for_function("() => document.querySelector('#parts li.excluded')")
            assert page.inner_text("#parts li.excluded").startswith("Body")
            page.click("#refit")
            page.wait_for_function("() => document.getElementById('status').textContent.startsWith('refitted')")
            assert session.exclude_override == ("Body",) and session.version == 1
            # the colour circle: a click on the disc's left edge (hue 180) gives a cyan band colour
            wheel = page.locator("#color-wheel").bounding_box()
            page.mouse.click(wheel["x"] + 3, wheel["y"] + wheel["height"] / 2)
            color = page.evaluate("() => window.kirikomi.settings.params.color")
            assert color[0] < 0.05 and color[1] > 0.5 and color[2] > 0.5, color
            from kirikomi_assets.parameters import parse_color

            assert parse_color(page.input_value("#color-hex")) == pytest.approx(color, abs=0.01)  # sRGB hex
            # the colour's default is auto: the reset goes back to the colour derived from the hair
            page.click("#color-reset")
            assert page.evaluate("() => window.kirikomi.settings.params.color") == pytest.approx(
                list(session.setup.auto_color), abs=1e-6)
            page.mouse.click(wheel["x"] + 3, wheel["y"] + wheel["height"] / 2)
            # the sphere: a drag of the radius slider changes the band's sphere and shows the wireframe
            radius = page.evaluate("() => window.kirikomi.band.restSphere.radius")
            box = page.locator("#sphere-radius").bounding_box()
            page.mouse.move(box["x"] + box["width"] * 0.4, box["y"] + box["height"] / 2)
            page.mouse.down()
            page.mouse.move(box["x"] + box["width"] * 0.9, box["y"] + box["height"] / 2, steps=5)
            page.mouse.up()
            assert page.evaluate("() => window.kirikomi.band.restSphere.radius") > radius
            # a thesis view button puts the camera where render.camera puts it
            page.click("#view-side")
            eye = page.evaluate("() => window.kirikomi.orbitCamera(90, 0).eye")
            side = named_camera("side", session.setup.frame, session.settings_setup(
                {"sphere": page.evaluate("() => window.kirikomi.settings.sphere")}).sphere)
            assert np.allclose(eye, side.eye, atol=1e-9)
            # live checks on demand, and Save
            page.click("#check")
            page.wait_for_function("() => /passed|warnings|failed/.test(document.getElementById('checks').textContent)",
                                   timeout=120_000)
            page.click("#save")
            page.wait_for_function("() => document.getElementById('save-result').textContent.startsWith('wrote')",
                                   timeout=120_000)
            assert (tmp_path / "tuned" / "kirikomi.usda").is_file()
            saved = json.loads((tmp_path / "tuned" / "params.json").read_text())
            assert saved["color"] == pytest.approx(color)
            page.close()
    finally:
        session.close()


@needs_browser
def test_leaving_the_usd_pose_puts_the_character_back_at_rest(chromium, tmp_path):
    """USD time samples pose the vertex data itself: the procedural turn (which starts at rest) must start from
    the geometry as loaded, also when the USD pose is still on its way from the server when the clip changes."""
    session = StudioSession(FIXTURES / "variants" / "usdskel_nod.usda",
                            StudioOptions(out_dir=tmp_path / "tuned", mask=MaskOptions(size=128)))
    positions = """() => { let sum = 0; window.kirikomi.scene.traverse((o) => { if (o.isMesh) {
        for (const v of o.geometry.getAttribute('position').array) sum += Math.abs(v); } }); return sum; }"""
    to_procedural = """() => { const clip = document.getElementById('clip'); clip.value = 'procedural';
        clip.dispatchEvent(new Event('change')); }"""
    try:
        with StudioServer(session) as server:
            page = open_page(chromium, server, f"view=front&{probe_query()}", size=96, ui=True)
            assert page.input_value("#clip") == "usd"
            rest, rest_sum = browser.canvas_pixels(page), page.evaluate(positions)
            page.evaluate("async () => { await window.kirikomi.setTime(0.5); window.kirikomi.draw(); }")
            posed = browser.canvas_pixels(page)
            assert np.abs(posed.astype(int) - rest).mean() > 2.0, "the USD pose at 0.5 s should bow the head"
            assert page.evaluate(positions) != pytest.approx(rest_sum, rel=1e-6)
            page.evaluate(to_procedural)  # procedural at 0 s: the rest pose
            page.evaluate("() => window.kirikomi.draw()")
            assert page.evaluate(positions) == rest_sum
            assert np.array_equal(browser.canvas_pixels(page), rest)
            # back to USD, and away again before the server has answered: its late answer is not applied
            page.select_option("#clip", "usd")
            page.evaluate("async () => { await window.kirikomi.setTime(0.25); }")  # nothing in flight now
            page.evaluate(f"""async () => {{ const pose = window.kirikomi.setTime(0.5); ({to_procedural})();
                await pose; window.kirikomi.draw(); }}""")
            assert page.evaluate(positions) == rest_sum
            assert np.array_equal(browser.canvas_pixels(page), rest)
            page.close()
    finally:
        session.close()


@needs_browser
def test_ctrl_z_in_a_text_field_is_the_fields_own_undo(chromium, demo_studio):
    _, server, _ = demo_studio
    page = open_page(chromium, server, "view=front", size=96, ui=True)
    page.fill("#param-offset-value", "0.3")
    page.press("#param-offset-value", "Enter")  # one step on the page's history
    assert page.evaluate("() => window.kirikomi.history") == 2
    page.fill("#param-width-value", "0.4")  # typed, not yet committed
    page.press("#param-width-value", "Control+z")
    assert page.evaluate("() => window.kirikomi.history") == 2, "Ctrl+Z in a field undid a step of the page"
    assert page.evaluate("() => window.kirikomi.settings.params.offset") == 0.3
    page.press("#color-hex", "Control+z")  # another text field: the same
    assert page.evaluate("() => window.kirikomi.history") == 2
    page.evaluate("() => document.activeElement.blur()")
    steps = page.evaluate("() => window.kirikomi.history")
    page.focus("#param-width")  # a slider has no undo of its own: the page's undo
    page.keyboard.press("Control+z")
    assert page.evaluate("() => window.kirikomi.history") == steps - 1
    page.close()


@needs_browser
def test_sphere_sliders_sit_on_the_fitted_sphere_and_step_back_to_it_exactly(chromium, demo_studio):
    session, server, _ = demo_studio
    fitted = {"center": session.fitted_sphere.center.tolist(), "radius": session.fitted_sphere.radius}
    page = open_page(chromium, server, "view=front", size=96, ui=True)
    assert page.evaluate("() => window.kirikomi.settings.sphere") == fitted
    frame = session.setup.frame
    axes = {"side": frame.side, "up": frame.up, "forward": frame.forward}
    for name in [*axes, "radius"]:
        slider = f"#sphere-{name}"
        # the thumb sits where the value is: the slider's position for the fitted value is the value itself
        assert page.evaluate(f"() => document.querySelector('{slider}').value") == "0", name
        assert float(page.input_value(f"{slider}-value")) == pytest.approx(
            fitted["radius"] if name == "radius" else 0.0, abs=1e-4)
        page.focus(slider)
        page.keyboard.press("ArrowRight")
        moved = page.evaluate("() => window.kirikomi.settings.sphere")
        offset = np.asarray(moved["center"]) - fitted["center"]
        if name == "radius":
            assert moved["radius"] > fitted["radius"] and np.all(offset == 0)
        else:
            # one step along that axis of the head frame and along no other; the radius stays
            assert moved["radius"] == fitted["radius"]
            along = {k: float(offset @ v) for k, v in axes.items()}
            assert along[name] > 0 and all(abs(along[k]) < 1e-12 for k in axes if k != name), along
        page.keyboard.press("ArrowLeft")
        assert page.evaluate("() => window.kirikomi.settings.sphere") == fitted, name
    page.close()


@needs_browser
def test_the_hex_field_takes_six_or_three_digits_with_or_without_hash_and_says_what_else_is_wrong(
        chromium, demo_studio):
    from kirikomi_assets.parameters import parse_color

    _, server, _ = demo_studio
    page = open_page(chromium, server, "view=front", size=96, ui=True)

    def enter(text):
        page.fill("#color-hex", text)
        page.press("#color-hex", "Enter")
        return page.evaluate("() => window.kirikomi.settings.params.color")

    for text, srgb in [("ffd700", "#ffd700"), ("#FFF", "#ffffff"), ("0a8", "#00aa88"), (" #1E90FF ", "#1e90ff")]:
        assert enter(text) == pytest.approx(parse_color(srgb), abs=1e-9), text
        assert page.input_value("#color-hex") == srgb and page.inner_text("#color-hex-error") == ""
    steps = page.evaluate("() => window.kirikomi.history")
    for text in ("gold", "#ffd70", "ffd7000", "#12"):
        assert enter(text) == pytest.approx(parse_color("#1e90ff"), abs=1e-9), text  # unchanged
        assert "not a colour" in page.inner_text("#color-hex-error"), text
        assert page.get_attribute("#color-hex", "aria-invalid") == "true"
    assert page.evaluate("() => window.kirikomi.history") == steps
    enter("fff")
    assert page.inner_text("#color-hex-error") == ""
    page.close()


@needs_browser
def test_the_status_line_is_outside_the_canvas_and_unsaved_changes_warn_on_unload(chromium, demo_studio):
    _, server, _ = demo_studio
    page = open_page(chromium, server, "view=front", size=96, ui=True)
    page.evaluate("() => { document.getElementById('status').textContent = 'a long message '.repeat(40); }")
    canvas, status = page.locator("#kirikomi-view").bounding_box(), page.locator("#status").bounding_box()
    assert status["y"] >= canvas["y"] + canvas["height"], (canvas, status)
    assert not page.evaluate("() => window.kirikomi.unsaved")
    page.focus("#param-width")
    page.keyboard.press("ArrowRight")
    assert page.evaluate("() => window.kirikomi.unsaved")
    dialogs = []
    page.on("dialog", lambda dialog: (dialogs.append(dialog.type), dialog.accept()))
    page.close(run_before_unload=True)
    page.wait_for_event("close")
    assert dialogs == ["beforeunload"]


@needs_browser
def test_names_from_the_asset_are_text_not_html(chromium, tmp_path):
    """A mesh named like markup (an untrusted file) shows as its name; nothing is injected into the page."""
    from kirikomi_assets.demo import DemoOptions, generate_demo
    from kirikomi_assets.io.gltf import write_glb

    character = generate_demo(DemoOptions(seed=1, faces=3000))
    character.part("Body").name = '<img id="injected" src="x">'
    asset = write_glb(character, tmp_path / "markup.glb")
    session = StudioSession(asset, StudioOptions(out_dir=tmp_path / "tuned", mask=MaskOptions(size=128)))
    try:
        with StudioServer(session) as server:
            page = open_page(chromium, server, "view=front", ui=True)
            assert page.locator("#injected").count() == 0
            assert '<img id="injected" src="x">' in page.inner_text("#parts")
            page.close()
    finally:
        session.close()


# ---------------------------------------------------------------------------------------------------
# the server's security, in-process
# ---------------------------------------------------------------------------------------------------
def _request(url: str, body: bytes | None = None, headers: dict | None = None, method: str | None = None):
    req = urllib.request.Request(url, data=body, headers=headers or {}, method=method)
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.status, r.read(), dict(r.headers)
    except urllib.error.HTTPError as e:
        return e.code, e.read(), dict(e.headers)


def test_token_host_and_paths(demo_studio):
    _, server, _ = demo_studio
    base = f"http://127.0.0.1:{server.port}"
    token = server.token
    status, body, headers = _request(server.url)
    assert status == 200 and b'id="kirikomi-view"' in body
    assert f"kirikomi_{server.port}={token}" in headers["Set-Cookie"] and "HttpOnly" in headers["Set-Cookie"]
    assert _request(base + "/")[0] == 403
    assert _request(base + "/?token=wrong")[0] == 403
    assert _request(base + "/static/studio.js")[0] == 403
    assert _request(base + "/static/studio.js", headers={"Cookie": f"kirikomi_{server.port}={token}"})[0] == 200
    assert _request(base + "/api/state", headers={"X-Kirikomi-Token": token})[0] == 200
    for path in ("/static/../server.py", "/static/%2e%2e/server.py", "/static/vendor/../../session.py",
                 "/static/.hidden", "/etc/passwd", "/asset/other.glb", "/static/", "/static/vendor"):
        assert _request(f"{base}{path}?token={token}")[0] == 404, path
    status, body, _ = _request(f"{base}/asset/model.glb?token={token}")
    assert status == 200 and body[:4] == b"glTF" and b"KIRIKOMI_hair_highlight" in body
    # another Host (DNS rebinding) is refused even with the token
    assert _request(server.url, headers={"Host": f"evil.example:{server.port}"})[0] == 403


def test_request_bodies_are_limited_and_schema_checked_and_nothing_is_written(demo_studio):
    session, server, folder = demo_studio
    base = f"http://127.0.0.1:{server.port}"
    json_headers = {"X-Kirikomi-Token": server.token, "Content-Type": "application/json"}
    out = Path(session.options.out_dir)
    before = sorted(out.rglob("*")) if out.exists() else []

    def post(path, body, headers=json_headers):
        return _request(base + path, body if isinstance(body, bytes) else json.dumps(body).encode(), headers)

    # a cookie alone cannot post (another site could make the browser send it)
    assert post("/api/save", {"params": {}}, {"Cookie": f"kirikomi_{server.port}={server.token}",
                                              "Content-Type": "application/json"})[0] == 403
    cases = [
        b"x" * (MAX_BODY_BYTES + 1),
        b"{not json",
        {"params": {"width": -1}},
        {"params": {"width": "wide"}},
        {"params": {"upper_limit": 0.1, "lower_limit": 0.5}},
        {"params": {"colour": [1, 1, 1]}},
        {"params": {}, "sphere": {"center": [0, 1, 0], "radius": -1}},
        {"params": {}, "sphere": {"center": [0, "a", 0], "radius": 1}},
        {"params": {}, "path": "/etc"},
        [1, 2, 3],
    ]
    for body in cases:
        status, answer, _ = post("/api/save", body)
        assert status == 400, body
        assert json.loads(answer)["error"], body
    assert (sorted(out.rglob("*")) if out.exists() else []) == before
    assert post("/api/nothing", {})[0] == 404
    status, answer, _ = post("/api/check", {"params": {"e": 0.2, "color": "#ff0000"}})
    assert status == 200 and json.loads(answer)["params"]["width"] == 0.2
    assert json.loads(answer)["params"]["color"] == [1.0, 0.0, 0.0]


def test_live_checks_report_the_validators_rules(demo_studio):
    session, _, _ = demo_studio
    good = session.validate({"params": {}})
    assert good["status"] in ("passed", "warnings") and good["views"]
    bad = session.validate({"params": {"width": 0.0}})
    assert bad["status"] == "failed"
    assert "band-visible-front-back" in {f["rule"] for f in bad["findings"]}
    assert "front" in bad["failing_views"]


def test_refit_and_pick(hard_studio):
    session, _, _ = hard_studio
    state = session.state()
    hair = [p for p in state["parts"] if p["role"] == "hair"]
    assert hair and hair[0]["gltf"] is not None
    mesh, primitive = hair[0]["gltf"]
    hair_part = session.character.part(hair[0]["name"])
    assert session.pick(mesh, primitive, int(hair_part.triangle_ids()[0])) == hair[0]["name"]
    with pytest.raises(ParameterError):
        session.pick(mesh, primitive, -1)
    with pytest.raises(ParameterError):
        session.refit(["no such part"], [])
    # excluding the hair leaves no hair: refused, and the session keeps its setup
    version = session.version
    with pytest.raises(Exception, match="hair"):
        session.refit([], [hair[0]["name"]])
    assert session.version == version


def test_sessions_accept_usd_sources_and_kirikomi_layers(tmp_path):
    from kirikomi_assets.gltf_ext import EXTENSION, read_container
    from kirikomi_assets.pipeline import ProcessOptions, process

    for asset in (FIXTURES / "demo_small.usda", FIXTURES / "variants" / "usdskel_hair_in_face.usda"):
        session = StudioSession(asset, StudioOptions(out_dir=tmp_path / "t", mask=MaskOptions(size=128)))
        assert session.converted and session.model_bytes[:4] == b"glTF"
        glb = tmp_path / "m.glb"
        glb.write_bytes(session.model_bytes)
        doc, _ = read_container(glb)
        assert doc["extensions"][EXTENSION]["hair"]
        session.close()
    summary = process(FIXTURES / "demo_small.glb", tmp_path / "p",
                      replace(ProcessOptions(), views=replace(ProcessOptions().views, names=("front",)),
                              mask=MaskOptions(size=128)))
    layer = tmp_path / "p" / summary["files"]["layer"]
    session = StudioSession(layer, StudioOptions(out_dir=tmp_path / "t2", mask=MaskOptions(size=128)))
    assert session.is_layer and session.state()["fit_method"] == "read from the layer"
    files = session.save({"params": {"width": 0.2}})["files"]
    assert (tmp_path / "t2" / files["layer"]).is_file()
    session.close()


# ---------------------------------------------------------------------------------------------------
# the command's contract, as scripts and CI use it
# ---------------------------------------------------------------------------------------------------
def _studio_process(asset: Path, out: Path):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "kirikomi_assets.cli", "studio", str(asset), "-o", str(out),
                             "--no-browser", "--mask-size", "256"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)
    deadline = time.monotonic() + 30
    line = ""
    while time.monotonic() < deadline and not line:
        line = proc.stdout.readline()
    return proc, line.strip()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_command_prints_the_address_first_and_stops_cleanly(tmp_path, sig):
    proc, first = _studio_process(FIXTURES / "demo_small.glb", tmp_path / "tuned")
    try:
        assert first.startswith("studio: http://127.0.0.1:"), first
        url = first.split(" ", 1)[1]
        assert "/?token=" in url
        assert _request(url)[0] == 200
        assert _request(url.split("?")[0])[0] == 403
        proc.send_signal(sig)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert not (tmp_path / "tuned").exists()  # nothing is written until Save


def test_command_refuses_bad_input_with_exit_2(tmp_path, capsys):
    from kirikomi_assets.cli import main

    assert main(["studio", str(tmp_path / "missing.glb"), "--no-browser"]) == 2
    assert "missing.glb" in capsys.readouterr().err
    assert main(["studio", str(FIXTURES / "bad" / "not_a_model.glb"), "--no-browser"]) == 2
    assert main(["studio", str(FIXTURES / "demo_small.glb"), "--no-browser", "--set", "width=-3"]) == 2
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["studio", str(FIXTURES / "demo_small.glb"), "--no-browser", "--port", str(port),
                     "--mask-size", "64", "-q"]) == 2
    assert f"127.0.0.1:{port}" in capsys.readouterr().err



def test_save_never_replaces_the_folder_the_asset_lives_in(tmp_path):
    """A layer tuned again with -o its own folder: Save would replace that folder whole (the layer, its geometry
    and masks, the inputs of this very session). Refused when the session starts, so no tuning is lost, and
    again at Save. (A layer the studio saved there, with its studio.json, opens its source instead: see
    test_studio_usability.py.)"""
    from kirikomi_assets.errors import InputError
    from kirikomi_assets.studio.session import SAVE_RECORD

    first = StudioSession(FIXTURES / "demo_small.glb", StudioOptions(out_dir=tmp_path / "tuned",
                                                                     mask=MaskOptions(size=64)))
    try:
        first.save({"params": {"width": 0.2}})
    finally:
        first.close()
    (tmp_path / "tuned" / SAVE_RECORD).unlink()  # a layer as process writes it: no record of a studio source
    layer = tmp_path / "tuned" / "kirikomi.usda"
    before = {p: p.read_bytes() for p in sorted((tmp_path / "tuned").rglob("*")) if p.is_file()}
    with pytest.raises(InputError, match="holds the input"):
        StudioSession(layer, StudioOptions(out_dir=tmp_path / "tuned", mask=MaskOptions(size=64)))
    session = StudioSession(layer, StudioOptions(out_dir=tmp_path / "elsewhere", mask=MaskOptions(size=64)))
    try:
        session.options = replace(session.options, out_dir=tmp_path / "tuned")  # the folder named after the start
        with pytest.raises(InputError, match="holds the input"):
            session.save({"params": {"width": 0.3}})
    finally:
        session.close()
    assert {p: p.read_bytes() for p in sorted((tmp_path / "tuned").rglob("*")) if p.is_file()} == before



def test_a_session_that_cannot_start_leaves_no_work_folder(tmp_path, monkeypatch):
    """An asset that reads but cannot be set up (here: --hair names no part) exits 2 with nothing left behind."""
    import tempfile

    from kirikomi_assets.pipeline import FitOptions

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    with pytest.raises(ParameterError, match="no_such_part"):
        StudioSession(FIXTURES / "demo_small.glb", StudioOptions(out_dir=tmp_path / "tuned",
                                                                 fit=FitOptions(hair=("no_such_part",))))
    assert list((tmp_path / "tmp").iterdir()) == []


CHECK_AND_SAVE = """
import sys
from kirikomi_assets.studio.session import StudioOptions, StudioSession
session = StudioSession(sys.argv[1], StudioOptions(out_dir=sys.argv[2], live_check_size=48))
started = {m for m in sys.modules if m.startswith("pxr")}
state = session.state()
settings = {"params": state["params"], "sphere": state["sphere"]}
session.validate(settings)
session.save(settings)
session.close()
print("late:", sorted({m for m in sys.modules if m.startswith("pxr")} - started))
"""


@pytest.mark.parametrize("asset", ["demo_small.glb", "demo_small.usda"])
def test_a_studio_loads_every_pxr_library_before_its_server_threads_run(tmp_path, asset):
    """The server checks (numpy, on one thread) while it saves (on another): a pxr library loaded for the first
    time by that save could hang both for ever (see io.usd.load_usd_writers). The session loads them at start."""
    r = subprocess.run([sys.executable, "-c", CHECK_AND_SAVE, str(FIXTURES / asset), str(tmp_path / "tuned")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "late: []" in r.stdout, r.stdout
    assert (tmp_path / "tuned" / "kirikomi.usda").is_file()
