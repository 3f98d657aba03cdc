"""Plugins end to end: a third-party loader's suffixes, a chosen detector, effects by what they provide."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from kirikomi_assets import plugins
from kirikomi_assets.cli import main
from kirikomi_assets.demo import DemoOptions, generate_demo
from kirikomi_assets.fit import Candidate
from kirikomi_assets.io import asset_suffixes, load
from kirikomi_assets.render.camera import named_camera
from kirikomi_assets.render.effects import Effect
from kirikomi_assets.render.renderer import RenderOptions, render_view
from kirikomi_assets.render.scene import RenderScene
from kirikomi_assets.validate import expand_paths
from kirikomi_assets.validation_api import Rule

from .conftest import FIXTURES, ROOT


class KcharLoader:
    """A studio's own format: a text file naming the demo seed."""

    name = "kchar"
    extensions = (".kchar",)

    @staticmethod
    def identify(head: bytes, path: Path) -> bool:
        return head.startswith(b"KCHAR")

    @staticmethod
    def load(path: Path, time=None):
        character = generate_demo(DemoOptions(seed=int(path.read_text().split()[1]), faces=3000))
        character.source = str(path)
        return character


class EverythingAboveTheNeckIsHair:
    """A detector that ignores names: the mesh called Hair is hair only because it is the highest one."""

    name = "highest"

    def classify(self, character):
        tops = {p.name: float(p.used_vertices[:, 1].max()) for p in character.parts}
        top = max(tops, key=tops.get)
        return [Candidate(p.name, "hair" if p.name == top else ("head" if p.name == "Head" else "other"),
                          p.name in (top, "Head"), "highest mesh" if p.name == top else "not the highest")
                for p in character.parts]


@pytest.fixture
def studio_plugins():
    plugins.register("loaders", "kchar", KcharLoader)
    plugins.register("detectors", "highest", EverythingAboveTheNeckIsHair)
    yield
    plugins.unregister("loaders", "kchar")
    plugins.unregister("detectors", "highest")


def test_a_third_party_loader_is_used_for_folders_and_reading(studio_plugins, tmp_path):
    (tmp_path / "chars").mkdir()
    (tmp_path / "chars" / "hero.kchar").write_text("KCHAR 3\n")
    (tmp_path / "chars" / "notes.txt").write_text("not an asset")
    assert ".kchar" in asset_suffixes()
    assert expand_paths([str(tmp_path / "chars")]) == [str(tmp_path / "chars" / "hero.kchar")]
    character = load(tmp_path / "chars" / "hero.kchar")
    assert {p.name for p in character.parts} >= {"Hair", "Head"}


def test_a_detector_plugin_can_be_chosen(studio_plugins, tmp_path, capsys):
    (tmp_path / "hero.kchar").write_text("KCHAR 0\n")
    assert main(["fit", str(tmp_path / "hero.kchar"), "--detector", "highest"]) == 0
    assert "highest mesh" in capsys.readouterr().out
    assert main(["fit", str(tmp_path / "hero.kchar"), "--detector", "nonesuch"]) == 2
    assert "unknown detector 'nonesuch'" in capsys.readouterr().err


class Flat(Effect):
    name = "flat-red"
    requires = ("pixels",)
    order = 10
    provides = "surface"

    def apply(self, fb, state):
        px = fb.get("pixels")
        state.color[:, px["index"]] = np.array([[1.0], [0.0], [0.0]], np.float32)


def test_effects_are_composed_by_what_they_provide_not_their_names(demo_setup):
    character, setup = demo_setup
    plugins.register("effects", "flat-red", Flat)
    try:
        scene = RenderScene(character, setup)
        cam = named_camera("front", setup.frame, setup.sphere)
        s = copy.copy(setup)
        s.params = type(setup.params)(effects=("flat-red", "highlight", "mask"))
        r = render_view(scene, s, cam, RenderOptions(width=64, height=64))
        assert r.effects_run == ["flat-red", "highlight", "mask"]
        hit = r.hair + 0 > 0
        assert (r.color[0][hit & (r.highlight == 0)] == pytest.approx(1.0))
        s.params = type(setup.params)(effects=("flat-red", "mask"))  # nothing provides a highlight: mask skipped
        r = render_view(scene, s, cam, RenderOptions(width=64, height=64))
        assert r.effects_run == ["flat-red"] and "hair_uvs" not in r.passes_run
    finally:
        plugins.unregister("effects", "flat-red")


def test_builtin_table_is_the_entry_points_pyproject_declares():
    """plugins.BUILTIN (what loads without a metadata scan) and pyproject.toml's entry points are one list."""
    tomllib = pytest.importorskip("tomllib")
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"]
    assert {kind: declared[group] for kind, group in plugins.GROUPS.items()} == plugins.BUILTIN


def test_loading_builtins_by_name_scans_no_package_metadata():
    """process on the demo and a glTF's identification load kirikomi's plugins without a metadata scan."""
    import subprocess
    import sys

    code = ("from kirikomi_assets import plugins; from kirikomi_assets.io import identify; "
            "plugins.load('effects', 'highlight'); plugins.load('detectors', 'names'); "
            f"assert identify({str(FIXTURES / 'demo_small.glb')!r}) == 'gltf'; "
            "print(plugins._entry_points.cache_info().currsize)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "0"  # no group of installed packages' entry points was read


def test_installed_entry_points_are_the_ones_importlib_metadata_finds():
    """The scan of dist-info folders (no importlib.metadata import on a short command) finds what it finds."""
    from importlib.metadata import entry_points

    everything = entry_points()
    assert everything.groups, "the test environment has installed entry points"
    for group in everything.groups:
        mine = sorted((e.name, e.value) for e in plugins.installed_entry_points(group))
        assert mine == sorted((e.name, e.value) for e in everything.select(group=group)), group


def test_a_package_s_entry_point_rule_is_found_and_loaded(tmp_path, monkeypatch):
    """A studio package on sys.path declaring a rule: listed, loaded, and its first copy on sys.path wins;
    a zip on sys.path hands the scan to importlib.metadata."""
    for folder, description in (("first", "the first copy"), ("second", "a later copy")):
        site = tmp_path / folder
        (site / "Studio_Rules-1.2.dist-info").mkdir(parents=True)
        (site / "Studio_Rules-1.2.dist-info" / "entry_points.txt").write_text(
            "# a comment\n[console_scripts]\nstudio = studio_rules:main\n\n"
            f"[kirikomi_assets.rules]\nstudio-{folder} = studio_rules_{folder}:Checks.Named\n")
        (site / f"studio_rules_{folder}.py").write_text(
            "from kirikomi_assets.validation_api import Rule\n"
            f"class Checks:\n    class Named(Rule):\n        description = {description!r}\n")
        monkeypatch.syspath_prepend(str(site))
    monkeypatch.syspath_prepend(str(tmp_path / "missing"))  # a sys.path folder that does not exist is skipped
    for cached in (plugins._installed_groups, plugins._entry_points, plugins.load):
        cached.cache_clear()
    try:
        # syspath_prepend put "second" before "first": its copy wins, the other is the same distribution
        assert "studio-second" in plugins.names("rules") and "studio-first" not in plugins.names("rules")
        assert plugins.load("rules", "studio-second").description == "a later copy"
        assert [e.value for e in plugins.installed_entry_points("console_scripts") if e.name == "studio"] == [
            "studio_rules:main"]
        zipped = tmp_path / "plugins.zip"
        zipped.write_bytes(b"PK\x05\x06" + bytes(18))  # an empty zip archive
        monkeypatch.syspath_prepend(str(zipped))
        plugins._installed_groups.cache_clear()
        assert plugins.installed_entry_points("kirikomi_assets.rules") is None
    finally:
        for cached in (plugins._installed_groups, plugins._entry_points, plugins.load):
            cached.cache_clear()


class AlwaysNotes(Rule):
    """A studio's rule registered in-process (no entry point): one info finding per asset."""

    id = "always-notes"
    description = "notes every asset"
    severity = "info"

    def check(self, ctx, t):
        return [self.finding("checked by a registered rule")]


def _two_clean_layers() -> list[str]:
    return sorted(str(p) for p in (FIXTURES / "validation" / "clean").glob("*.usda"))[:2]


def test_registered_plugins_reach_validate_worker_processes():
    """validate --jobs runs assets in new (spawned) processes: what register() added here goes with them."""
    from kirikomi_assets.validate import ValidateOptions, validate_paths

    files = _two_clean_layers()
    plugins.register("rules", "always-notes", AlwaysNotes)
    try:
        results = validate_paths(files, ValidateOptions(rules=("always-notes",), size=32, keep_images=False), jobs=2)
    finally:
        plugins.unregister("rules", "always-notes")
    assert [r["status"] for r in results] == ["passed", "passed"], results
    assert all([f["rule"] for f in r["findings"]] == ["always-notes"] for r in results)


def test_a_registered_plugin_that_cannot_go_to_workers_is_refused_before_any_runs():
    from kirikomi_assets.errors import ParameterError
    from kirikomi_assets.validate import ValidateOptions, validate_paths

    local = type("LocalRule", (AlwaysNotes,), {"id": "local-rule"})  # a class pickle cannot find by name
    files = _two_clean_layers()
    plugins.register("rules", "local-rule", local)
    try:
        with pytest.raises(ParameterError, match="cannot be sent"):
            validate_paths(files, ValidateOptions(size=32, keep_images=False), jobs=2)
    finally:
        plugins.unregister("rules", "local-rule")
