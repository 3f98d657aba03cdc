"""The studio's usability fixes from a user trial: marks that add up across refits, a page opened without its
token, a second studio on the same OUT, number fields that say what they changed, Ctrl+Z after Enter, a server
that has stopped, a character without detectable hair, bad page addresses, the request log."""

from __future__ import annotations

import json
import re
import signal
import urllib.parse
from pathlib import Path

import numpy as np
import pytest

from kirikomi_assets.errors import InputError, ParameterError
from kirikomi_assets.masks import MaskOptions
from kirikomi_assets.parameters import check_params_dict
from kirikomi_assets.pipeline import FitOptions
from kirikomi_assets.studio import browser
from kirikomi_assets.studio.bench import probe_pixels
from kirikomi_assets.studio.server import StudioServer
from kirikomi_assets.studio.session import SAVE_RECORD, StudioOptions, StudioSession

from .conftest import FIXTURES, PROBE
from .test_studio import _request, _studio_process, needs_browser

DEMO = FIXTURES / "demo_small.glb"


def studio(path: Path, out: Path, **options) -> StudioSession:
    return StudioSession(path, StudioOptions(out_dir=out, mask=MaskOptions(size=64), **options))


def open_page(chromium, server: StudioServer, extra: str = "", size: int = 160):
    page = chromium.new_page()
    page.goto(f"{server.url}&size={size}&view=front&{extra}")
    browser.wait_ready(page)
    return page


def status(page) -> str:
    return page.inner_text("#status")


def wait_status(page, pattern: str, timeout: float = 120_000) -> str:
    page.wait_for_function("(p) => new RegExp(p).test(document.getElementById('status').textContent)", arg=pattern,
                           timeout=timeout)
    return status(page)


def click_part(page, name: str, times: int) -> None:
    """The part list cycles a part: marked hair, marked excluded, unmarked."""
    for _ in range(times):
        page.click(f"#parts li[data-part='{name}']")


def refit(page) -> str:
    page.evaluate("() => { document.getElementById('status').textContent = ''; }")
    page.click("#refit")
    return wait_status(page, "^(refitted|refit:)")


# ---------------------------------------------------------------------------------------------------
# 1. marks add up across refits; the list shows what the server uses; Refit says it replaced the sphere
# ---------------------------------------------------------------------------------------------------
@needs_browser
def test_refits_keep_every_earlier_mark_and_the_list_shows_the_servers_roles(chromium, tmp_path):
    session = studio(DEMO, tmp_path / "tuned")
    try:
        with StudioServer(session) as server:
            page = open_page(chromium, server)
            click_part(page, "Body", 2)  # marked excluded
            assert "→ marked excluded" in page.inner_text("#parts li[data-part='Body']")
            assert refit(page).startswith("refitted")
            assert session.exclude_override == ("Body",)
            # after the refit the list shows the server's exclusion, not "other"
            body = page.locator("#parts li[data-part='Body']")
            assert body.get_attribute("class") == "excluded"
            assert body.locator(".note").inner_text().startswith("excluded")
            click_part(page, "Face", 1)  # marked hair
            refit(page)
            assert session.exclude_override == ("Body",), "the second refit dropped the first exclusion"
            assert set(session.hair_override) == {"Hair", "Face"}
            click_part(page, "Body", 1)  # excluded -> unmarked
            refit(page)
            assert set(session.hair_override) == {"Hair", "Face"}, "a refit dropped the earlier hair marks"
            assert session.exclude_override == ()
            assert page.locator("#parts li[data-part='Face'] .note").inner_text().startswith("hair")
            # a hand-set radius: the refit replaces it, says so, and Undo puts it back
            page.fill("#sphere-radius-value", f"{session.fitted_sphere.radius * 1.3:.4f}")
            page.press("#sphere-radius-value", "Enter")
            hand = page.evaluate("() => window.kirikomi.settings.sphere")
            text = refit(page)
            assert "your radius and centre offsets were replaced" in text and "Undo" in text, text
            assert page.evaluate("() => window.kirikomi.settings.sphere.radius") == session.fitted_sphere.radius
            page.click("#undo")
            assert page.evaluate("() => window.kirikomi.settings.sphere") == hand
            page.close()
    finally:
        session.close()


# ---------------------------------------------------------------------------------------------------
# 2. a page opened by the cookie alone, and what a refused page load says
# ---------------------------------------------------------------------------------------------------
@needs_browser
def test_a_page_opened_without_the_token_gets_it_and_can_save(chromium, tmp_path):
    session = studio(DEMO, tmp_path / "tuned")
    try:
        with StudioServer(session) as server:
            page = open_page(chromium, server)  # sets the cookie
            page.goto(f"http://127.0.0.1:{server.port}/?size=96&view=side")
            browser.wait_ready(page)
            query = urllib.parse.parse_qs(urllib.parse.urlsplit(page.url).query)
            assert query["token"] == [server.token] and query["view"] == ["side"] and query["size"] == ["96"]
            page.click("#save")
            page.wait_for_function("() => /^wrote|failed/.test(document.getElementById('save-result').textContent)",
                                   timeout=120_000)
            assert page.inner_text("#save-result").startswith("wrote"), page.inner_text("#save-result")
            page.close()
    finally:
        session.close()


def test_refused_page_loads_answer_a_hint_and_api_calls_json(tmp_path):
    session = studio(DEMO, tmp_path / "tuned")
    try:
        with StudioServer(session) as server:
            base = f"http://127.0.0.1:{server.port}"
            for url in (base + "/", base + "/?token=wrong", base + "/index.html"):
                code, body, headers = _request(url)
                assert code == 403 and headers["Content-Type"].startswith("text/html"), url
                assert b"open the address <code>kirikomi studio</code> printed" in body, body
                assert server.token.encode() not in body
            code, body, headers = _request(base + "/api/state")
            assert code == 403 and json.loads(body)["error"] == "missing or wrong session token"
            # the cookie alone still cannot post, and a page load by cookie is sent to the address with the token
            cookie = {"Cookie": f"kirikomi_{server.port}={server.token}"}
            assert _request(base + "/api/save", b"{}", {**cookie, "Content-Type": "application/json"})[0] == 403
            import http.client

            connection = http.client.HTTPConnection("127.0.0.1", server.port, timeout=30)
            connection.request("GET", "/?view=top", headers=cookie)
            answer = connection.getresponse()
            assert answer.status == 303
            assert answer.getheader("Location") == f"/?token={server.token}&view=top"
            connection.close()
    finally:
        session.close()


def test_only_failed_requests_and_the_notices_are_logged(tmp_path):
    lines: list[str] = []
    session = studio(DEMO, tmp_path / "tuned", fit=FitOptions(exclude=("Hair",)))
    try:
        with StudioServer(session, log=lines.append) as server:
            assert lines and "no hair found" in lines[0]
            del lines[:]
            assert _request(server.url)[0] == 200
            assert _request(f"http://127.0.0.1:{server.port}/api/state", headers={"X-Kirikomi-Token": server.token})[
                0] == 200
            assert lines == []
            assert _request(f"http://127.0.0.1:{server.port}/api/state")[0] == 403
            assert len(lines) == 1 and "403" in lines[0]
    finally:
        session.close()


# ---------------------------------------------------------------------------------------------------
# 3. a second studio on the same OUT continues the save; OUT/kirikomi.usda with -o OUT too
# ---------------------------------------------------------------------------------------------------
def test_a_save_moved_or_copied_with_its_asset_continues_there_and_stale_marks_are_dropped(tmp_path):
    """studio.json kept the source's absolute path: a project folder moved elsewhere refused to start, a copy opened
    the original's asset; a mesh renamed since the save stopped the studio ('no mesh named ...'). Review."""
    import shutil

    project = tmp_path / "project"
    project.mkdir()
    shutil.copy(DEMO, project / "char.glb")
    first = studio(project / "char.glb", project / "tuned")
    try:
        first.refit([], ["Body"])
        first.save({"params": {"width": 0.2}})
    finally:
        first.close()
    record = json.loads((project / "tuned" / SAVE_RECORD).read_text())
    assert record["source"] == "../char.glb"
    copy = tmp_path / "copy"
    shutil.copytree(project, copy)
    shutil.move(project, tmp_path / "moved")
    for folder in (tmp_path / "moved", copy):
        for asset in (folder / "char.glb", folder / "tuned" / "kirikomi.usda"):
            session = studio(asset, folder / "tuned")
            try:
                assert session.asset.resolve() == (folder / "char.glb").resolve(), (asset, session.asset)
                assert session.state()["params"]["width"] == 0.2
            finally:
                session.close()
    record["exclude"] = ["Body_renamed"]
    (copy / "tuned" / SAVE_RECORD).write_text(json.dumps(record))
    session = studio(copy / "char.glb", copy / "tuned")
    try:
        assert any("no longer has (Body_renamed)" in n for n in session.notices), session.notices
        assert session.state()["exclude_override"] == []
    finally:
        session.close()


def test_a_second_studio_on_the_same_out_continues_the_save(tmp_path):
    out = tmp_path / "tuned"
    first = studio(DEMO, out)
    try:
        first.refit([], ["Body"])
        sphere = {"center": (first.fitted_sphere.center + [0.0, 0.01, 0.0]).tolist(),
                  "radius": first.fitted_sphere.radius * 1.2}
        first.save({"params": {"width": 0.2, "offset": 0.3}, "sphere": sphere})
    finally:
        first.close()
    assert json.loads((out / SAVE_RECORD).read_text())["exclude"] == ["Body"]
    for asset in (DEMO, out / "kirikomi.usda"):  # the source again, or the layer the studio saved in OUT
        second = studio(asset, out)
        try:
            assert second.asset.resolve() == DEMO.resolve() and not second.is_layer
            state = second.state()
            assert state["params"]["width"] == 0.2 and state["params"]["offset"] == 0.3
            assert state["sphere"]["center"] == pytest.approx(sphere["center"], abs=1e-12)
            assert state["sphere"]["radius"] == pytest.approx(sphere["radius"])
            assert state["exclude_override"] == ["Body"]
            assert any(f"continuing the studio save in {out}" in n for n in state["notices"]), state["notices"]
            # --set on the command line still wins over the saved value
            overridden = studio(asset, out, overrides={"width": 0.4})
            assert overridden.setup.params.width == 0.4 and overridden.setup.params.offset == 0.3
            overridden.close()
            second.save({"params": state["params"], "sphere": state["sphere"]})  # staged: the input is never hit
        finally:
            second.close()
    assert json.loads((out / "params.json").read_text())["width"] == 0.2
    # another asset into that OUT would replace the first one's save: refused, naming OUT and what to do
    with pytest.raises(InputError, match=f"-o '{out}' holds a studio save of .*demo_small.glb"):
        studio(FIXTURES / "demo_small.usda", out)


def test_two_studios_at_once_on_one_out_never_replace_each_others_save(tmp_path):
    out = tmp_path / "tuned"
    first, second = studio(DEMO, out), studio(DEMO, out)
    try:
        first.save({"params": {"width": 0.2}})
        with pytest.raises(InputError, match=f"{out}/ holds a studio save made since this studio started"):
            second.save({"params": {"width": 0.4}})
        assert json.loads((out / "params.json").read_text())["width"] == 0.2
        first.save({"params": {"width": 0.25}})  # its own save again: fine
        assert json.loads((out / "params.json").read_text())["width"] == 0.25
    finally:
        first.close()
        second.close()


def test_a_layer_in_out_that_is_no_studio_save_is_refused_saying_what_to_do(tmp_path):
    out = tmp_path / "tuned"
    first = studio(DEMO, out)
    try:
        first.save({"params": {"width": 0.2}})
    finally:
        first.close()
    (out / SAVE_RECORD).unlink()  # as process writes it, or a save from before the studio recorded its source
    with pytest.raises(InputError, match=r"Give another folder \(-o .*tuned_2\)"):
        studio(out / "kirikomi.usda", out)
    notice = studio(DEMO, out)
    try:
        assert any("not a studio save; Save replaces it" in n for n in notice.notices)
    finally:
        notice.close()


# ---------------------------------------------------------------------------------------------------
# 4, 5. number fields: empty keeps the value, out of range is clamped with a message; Ctrl+Z after Enter
# ---------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def demo_server(tmp_path_factory):
    folder = tmp_path_factory.mktemp("usability")
    session = studio(DEMO, folder / "tuned")
    with StudioServer(session) as server:
        yield session, server
    session.close()


@needs_browser
def test_number_fields_keep_an_empty_value_and_say_what_they_clamped(chromium, demo_server):
    _, server = demo_server
    page = open_page(chromium, server)
    params = "() => window.kirikomi.settings.params"

    def enter(name: str, text: str, key: str = "Enter") -> dict:
        page.fill(f"#param-{name}-value", text)
        page.press(f"#param-{name}-value", key)
        return page.evaluate(params)

    steps = page.evaluate("() => window.kirikomi.history")
    assert enter("width", "", "Tab")["width"] == 0.3
    assert "empty or not a number; kept 0.3" in page.inner_text("#param-width-error")
    assert page.input_value("#param-width-value") == "0.300"
    assert page.evaluate("() => window.kirikomi.history") == steps
    # the help says range 0…∞ and the field takes it, beyond the slider's 0…1
    assert "range 0…∞" in page.inner_text("#param-width ~ .help")
    assert enter("width", "5")["width"] == 5 and page.inner_text("#param-width-error") == ""
    assert enter("opacity", "1.5")["opacity"] == 1
    assert "set to 1: 1.5 is above the maximum 1" in page.inner_text("#param-opacity-error")
    assert enter("lower_limit", "0.9")["lower_limit"] == 0.6
    text = page.inner_text("#param-lower_limit-error")
    assert "set to 0.6" in text and "upper_limit" in text, text
    assert text in status(page)
    assert enter("upper_limit", "-0.5")["upper_limit"] == 0.6
    text = page.inner_text("#param-upper_limit-error")
    assert "set to 0.6" in text and "lower_limit" in text, text
    page.close()


@needs_browser
def test_ctrl_z_after_enter_in_a_number_field_is_the_pages_undo(chromium, demo_server):
    _, server = demo_server
    page = open_page(chromium, server)
    page.fill("#param-width-value", "0.7")
    page.press("#param-width-value", "Enter")
    assert page.evaluate("() => window.kirikomi.settings.params.width") == 0.7
    page.press("#param-width-value", "Control+z")
    assert page.evaluate("() => window.kirikomi.settings.params.width") == 0.3
    assert page.input_value("#param-width-value") == "0.300"
    page.press("#param-width-value", "Control+Shift+z")
    assert page.evaluate("() => window.kirikomi.settings.params.width") == 0.7
    page.type("#param-width-value", "5")  # typing again: the field's own undo
    steps = page.evaluate("() => window.kirikomi.history")
    page.press("#param-width-value", "Control+z")
    assert page.evaluate("() => window.kirikomi.history") == steps
    page.close()


# ---------------------------------------------------------------------------------------------------
# 6. the server gone: say so, and give the parameters out
# ---------------------------------------------------------------------------------------------------
@needs_browser
def test_when_the_server_is_gone_the_page_says_so_and_gives_the_parameters(chromium, tmp_path):
    proc, first = _studio_process(DEMO, tmp_path / "tuned")
    try:
        assert first.startswith("studio: "), first
        page = chromium.new_page()
        page.goto(first.split(" ", 1)[1] + "&size=96")
        browser.wait_ready(page)
        page.fill("#param-width-value", "0.6")
        page.press("#param-width-value", "Enter")
        proc.send_signal(signal.SIGTERM)  # the command stopped (Ctrl+C, a closed terminal)
        assert proc.wait(timeout=30) == 0
        page.click("#save")
        page.wait_for_function("() => /failed/.test(document.getElementById('save-result').textContent)")
        assert "studio server is gone" in page.inner_text("#save-result")
        assert "Copy parameters" in status(page) and "--params FILE" in status(page)
        assert page.is_visible("#export-text")
        exported = json.loads(page.input_value("#export-text"))
        assert exported == page.evaluate("() => window.kirikomi.settings.params") and exported["width"] == 0.6
        check_params_dict(exported, "the exported parameters")  # what --params FILE takes
        assert "--sphere " in page.inner_text("#export-options")
        page.click("#copy-params")
        assert "parameters" in status(page)
        page.click("#export")  # the button hid the box the page had opened (re-trial): it refreshes it now
        assert page.is_visible("#export-text")
        page.close()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


# ---------------------------------------------------------------------------------------------------
# 7. no hair found: the studio opens, band off, and says what to do
# ---------------------------------------------------------------------------------------------------
def test_a_character_without_detectable_hair_opens_with_no_hair_chosen(tmp_path):
    session = studio(DEMO, tmp_path / "tuned", fit=FitOptions(exclude=("Hair",)))
    try:
        state = session.state()
        assert state["no_hair"] and not [p for p in state["parts"] if p["role"] == "hair"]
        assert state["hair_override"] == [] and "no hair found" in state["notices"][0]
        for what in (lambda: session.save({"params": {}}), lambda: session.validate({"params": {}})):
            with pytest.raises(ParameterError, match="no hair chosen yet"):
                what()
        session.refit(["Hair"], [])
        assert not session.no_hair and session.state()["hair_override"] == ["Hair"]
        assert session.save({"params": {}})["files"]["layer"] == "kirikomi.usda"
    finally:
        session.close()


def test_where_no_hair_is_found_the_stand_ins_are_parts_with_usable_uvs_and_nothing_is_unwrapped(tmp_path,
                                                                                                   monkeypatch):
    """Every part stood in for the hair, so a body with unusable UVs was unwrapped with xatlas (minutes on a real
    one) for a band that is off (review). Parts whose own UVs take a mask stand in where there are any."""
    import shutil

    from kirikomi_assets import masks
    from kirikomi_assets.demo import DemoOptions, generate_demo
    from kirikomi_assets.io.gltf import write_glb

    character = generate_demo(DemoOptions(faces=3000))
    import dataclasses

    for k, part in enumerate(character.parts):  # nothing named hair; only the old hair has UVs of its own
        part.name = f"Object_{k}"
    character.materials = [dataclasses.replace(m, name=f"Material_{k}") for k, m in enumerate(character.materials)]
    asset = write_glb(character, tmp_path / "generic.glb")
    shutil.rmtree(tmp_path / "cache", ignore_errors=True)
    monkeypatch.setenv("KIRIKOMI_CACHE", str(tmp_path / "cache"))

    def no_unwrap(*args, **kwargs):
        raise AssertionError("no unwrap for stand-ins")

    monkeypatch.setattr(masks, "unwrap_xatlas", no_unwrap)
    session = studio(asset, tmp_path / "tuned")
    try:
        assert session.no_hair and [h.part for h in session.setup.hair] == ["Object_2"]
        assert "Object_0" in session.notices[0] and "Object_3" in session.notices[0]
    finally:
        session.close()


@needs_browser
def test_the_page_draws_no_band_until_hair_is_marked_and_refitted(chromium, tmp_path):
    session = studio(DEMO, tmp_path / "tuned", fit=FitOptions(exclude=("Hair",)))
    probe = "&".join(f"set={k}={','.join(map(str, v)) if isinstance(v, list) else v}" for k, v in PROBE.items())
    try:
        with StudioServer(session) as server:
            page = open_page(chromium, server, probe)
            assert "no hair found: click the hair parts" in status(page)
            assert not probe_pixels(browser.canvas_pixels(page)).any()
            page.click("#check")
            page.wait_for_function("() => document.getElementById('checks').innerText.includes('no hair chosen')")
            click_part(page, "Hair", 2)  # excluded on the command line -> marked hair
            assert refit(page).startswith("refitted: Hair as hair")
            assert "no hair chosen" not in page.inner_text("#checks")  # stale after the refit (re-trial)
            page.evaluate("() => window.kirikomi.draw()")
            assert probe_pixels(browser.canvas_pixels(page)).sum() > 20
            page.close()
    finally:
        session.close()


# ---------------------------------------------------------------------------------------------------
# 8. bad page addresses: named, defaults used, the page still usable
# ---------------------------------------------------------------------------------------------------
@needs_browser
@pytest.mark.parametrize("query, message", [
    ("camera=eye=0,0", "camera=eye=0,0: camera eye='0,0' is not x,y,z"),
    ("set=width=abc", "set=width=abc: width takes a number, got 'abc'"),
    ("set=width=-1&set=offset=0.1", "set=width=-1: "),
    # an empty canvas with 'ready' and no word (re-trial), and an upside-down view the command line refuses
    ("camera=eye=0,1.5,0.8+target=0,1.5,0+fov=abc",
     "camera=eye=0,1.5,0.8 target=0,1.5,0 fov=abc: camera fov='abc' must lie in [1, 170] degrees"),
    ("camera=eye=0,1.5,0.8+target=0,1.5,0+fov=999",
     "camera=eye=0,1.5,0.8 target=0,1.5,0 fov=999: camera fov='999' must lie in [1, 170] degrees"),
    ("camera=eye=0,1.5,0+target=0,1.5,0", "camera=eye=0,1.5,0 target=0,1.5,0: camera eye= and target= are one point"),
])
def test_a_bad_address_is_named_and_the_page_stays_usable(chromium, demo_server, query, message):
    _, server = demo_server
    page = chromium.new_page()
    page.goto(f"{server.url}&size=96&{query}")
    with pytest.raises(RuntimeError, match="the studio page failed: " + re.escape(message)):
        browser.wait_ready(page)
    assert message in status(page) and "defaults" in status(page)
    assert message in page.inner_text("#address-error")
    assert "None is not of type" not in status(page)
    # the panel works with the defaults: a control changes the band
    assert page.is_enabled("#save") and page.is_enabled("#param-width-value")
    width = page.evaluate("() => window.kirikomi.settings.params.width")
    assert width == 0.3
    if "offset" in query:  # the good set= items of the address still apply
        assert page.evaluate("() => window.kirikomi.settings.params.offset") == 0.1
    before = browser.canvas_pixels(page)
    page.fill("#param-width-value", "0.6")
    page.press("#param-width-value", "Enter")
    page.evaluate("() => window.kirikomi.draw()")
    assert np.abs(browser.canvas_pixels(page).astype(int) - before).sum() > 0
    page.close()


# ---------------------------------------------------------------------------------------------------
# smaller: the failing view shown is named and marked; the canvas follows the window; Save lists every file
# ---------------------------------------------------------------------------------------------------
@needs_browser
def test_failing_views_are_marked_the_canvas_follows_the_window_and_save_lists_every_file(chromium, tmp_path):
    session = studio(DEMO, tmp_path / "tuned")
    try:
        with StudioServer(session) as server:
            page = chromium.new_page()
            page.set_viewport_size({"width": 1100, "height": 700})
            page.goto(f"{server.url}&view=front&set=width=0")
            browser.wait_ready(page)
            width = page.evaluate("() => document.getElementById('kirikomi-view').width")
            page.set_viewport_size({"width": 1300, "height": 900})
            page.wait_for_function("(w) => document.getElementById('kirikomi-view').width > w", arg=width)
            page.click("#check")
            page.wait_for_selector("#checks .view-link", timeout=120_000)
            button = page.locator("#checks .view-link").first
            name = button.inner_text()
            button.click()
            assert "active" in button.get_attribute("class")
            assert status(page) == f"showing the failing view {name}"
            page.click("#save")
            page.wait_for_function("() => /^wrote|failed/.test(document.getElementById('save-result').textContent)",
                                   timeout=120_000)
            text = page.inner_text("#save-result")
            assert "geometry.usdc" in text and SAVE_RECORD in text and "params.json" in text, text
            page.close()
    finally:
        session.close()
