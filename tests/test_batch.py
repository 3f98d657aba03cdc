"""kirikomi batch on a real 2-worker LocalCluster (processes): outputs as the single commands write them, the
roll-up against its schema, resumability, a worker killed mid-unit, plans run as CLI commands, inputs."""

from __future__ import annotations

import io
import json
import logging
import os
import re
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import jsonschema
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kirikomi_assets.bake import BakeOptions, bake_asset
from kirikomi_assets.batch import BatchSettings, ValidationSettings, collect_inputs, run_batch
from kirikomi_assets.batch.inputs import BatchInput, unique_names
from kirikomi_assets.cli import _BatchProgress, main
from kirikomi_assets.errors import KirikomiError, ParameterError
from kirikomi_assets.files import MANIFEST
from kirikomi_assets.masks import MaskOptions
from kirikomi_assets.pipeline import ProcessOptions, ViewSpec, process
from kirikomi_assets.render.renderer import RenderOptions

from .conftest import FIXTURES, ROOT

distributed = pytest.importorskip("distributed")

SCHEMA = json.loads((ROOT / "schemas" / "kirikomi_batch.schema.json").read_text())
# one render path everywhere (the compiled and numpy paths agree within 1/255, and a process picks by its own
# history): byte comparisons across processes then compare the batch's plumbing, not that choice
SMALL = ProcessOptions(render=RenderOptions(width=64, height=64, fused=False), mask=MaskOptions(size=256))
CLI_SMALL = ["--size", "64", "--mask-size", "256", "-q"]


@pytest.fixture(scope="module")
def client():
    """A real LocalCluster: 2 worker processes, one thread each; a dead worker's units move once."""
    import dask

    with dask.config.set({"distributed.scheduler.allowed-failures": 2}):
        cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                           silence_logs=logging.ERROR)
        c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _leftovers(out: Path) -> list[str]:
    """Anything half-written: staging folders or temporaries, anywhere under OUT."""
    return [str(p) for p in out.rglob("*") if ".staging." in p.name or ".tmp" in p.name]


def test_outputs_as_process_writes_them_roll_up_and_one_broken_asset(client, tmp_path):
    out = tmp_path / "out"
    settings = BatchSettings(steps=("process", "validate", "bake"), validation=ValidationSettings(
        size=48, sweep=("yaw=-180:180:90",)), bake=BakeOptions(size=64), process=SMALL)
    assets = [FIXTURES / "demo_small.glb", FIXTURES / "variants" / "zup_subtree.usda",
              FIXTURES / "bad" / "truncated.glb"]
    result = run_batch([str(a) for a in assets], out, settings, client=client)
    assert result.exit_code == 1  # the truncated asset
    report = json.loads((out / "batch.json").read_text())
    jsonschema.validate(report, SCHEMA)
    entries = {e["name"]: e for e in report["assets"]}
    assert [entries[n]["status"] for n in ("demo_small", "zup_subtree", "truncated")] == ["ok", "ok", "error"]
    # the message is the one kirikomi process gives for the same file
    err = io.StringIO()
    sys_stderr, sys.stderr = sys.stderr, err
    try:
        assert main(["process", str(assets[2]), "-o", str(tmp_path / "single_bad"), "-q"]) == 2
    finally:
        sys.stderr = sys_stderr
    assert err.getvalue().strip() == f"kirikomi process: error: {entries['truncated']['message']}"
    assert not (out / "truncated").exists()

    # every file process writes, byte for byte (summary.json: the same but timings and the absolute source)
    for name, asset in (("demo_small", assets[0]), ("zup_subtree", assets[1])):
        single = tmp_path / "single" / name  # same depth below its parent as OUT/<name>
        process(str(asset), single, SMALL)
        mine, theirs = _files(out / name), _files(single)
        assert set(theirs) <= set(mine)
        for rel in theirs:
            if rel.endswith(MANIFEST):  # each output's manifest lists its own files (the batch writes more)
                continue
            if rel == "summary.json":
                a, b = json.loads(mine[rel]), json.loads(theirs[rel])
                for d in (a, b):
                    d.pop("timings_s")
                    d.pop("source")
                assert a == b
            else:
                assert mine[rel] == theirs[rel], f"{name}/{rel} differs from kirikomi process's"
        assert {"validation.json", "validation.html", "baked/kirikomi_bake.usda", "baked/bake/index.json"} <= set(mine)
        bake_asset(str(asset), single / "baked", BakeOptions(size=64), mask_options=SMALL.mask)  # kirikomi bake
        baked = _files(single / "baked")
        assert {f"baked/{rel}": data for rel, data in baked.items()} == {k: v for k, v in mine.items()
                                                                         if k.startswith("baked/")}
        assert sorted(entries[name]["outputs"]["files"]) == sorted(r for r in mine if r != MANIFEST)  # + the commit's
        assert entries[name]["validation"]["validation"] in ("passed", "warnings")  # warnings count with --strict
    assert _leftovers(out) == []
    page = (out / "batch.html").read_text()
    assert page.count("<img alt='contact sheet of") == 2 and "sort" in page and "truncated" in page
    # the embedded roll-up as a page's script reads it (a script element's text is not HTML-decoded)
    embedded = re.search(r"<script type='application/json' id='batch'>(.*?)</script", page, re.S).group(1)
    assert json.loads(embedded)["summary"] == report["summary"]


def test_each_run_s_settings_travel_under_a_key_of_their_own(client, tmp_path, monkeypatch):
    """The settings are scattered as one object under a fresh key per run. Scattered as a dict, each entry was
    stored under its name ('steps', 'chunk', ...), the same keys every run: a released earlier run could delete
    a later run's data, and its units were lost (a flaky failure of the re-run test below)."""
    scattered = []
    real = client.scatter
    monkeypatch.setattr(client, "scatter", lambda *a, **k: scattered.append(real(*a, **k)) or scattered[-1])
    for k in range(2):
        settings = BatchSettings(steps=("process",), chunk=4, process=SMALL, overrides={"width": 0.2 + 0.01 * k})
        assert run_batch([str(FIXTURES / "demo_small.glb")], tmp_path / "out", settings, client=client).exit_code == 0
    futures = [s[0] for s in scattered]
    assert len(futures) == 2 and all(isinstance(f, distributed.Future) for f in futures)
    assert futures[0].key != futures[1].key and not {f.key for f in futures} & set(BatchSettings().to_json())


def test_rerun_runs_nothing_and_an_option_redoes_only_what_depends_on_it(client, tmp_path):
    out = tmp_path / "out"
    assets = [str(FIXTURES / "demo_small.glb"), str(FIXTURES / "variants" / "vrm1.vrm")]
    base = BatchSettings(steps=("process", "validate"), validation=ValidationSettings(size=32, sweep=("yaw=0",)),
                         chunk=2, process=SMALL)  # the five views in three units
    first = run_batch(assets, out, base, client=client)
    assert first.exit_code == 0 and first.report["summary"]["ok"] == 2
    sheet = (out / "vrm1" / "contact_sheet.png").read_bytes()

    again = run_batch(assets, out, base)  # no client: nothing to run must start no cluster
    assert again.exit_code == 0
    assert again.report["summary"]["units_run"] == 0 and again.report["scheduler"].startswith("none")
    assert [e["status"] for e in again.report["assets"]] == ["cached", "cached"]
    assert (out / "vrm1" / "contact_sheet.png").read_bytes() == sheet

    def statuses(report):
        return {u["unit"].split("/")[1]: u["status"] for e in report["assets"] for u in e["units"]}

    # the preview size touches views and the commit only
    bigger = BatchSettings(steps=base.steps, validation=base.validation, chunk=2,
                           process=replace(base.process, render=RenderOptions(width=80, height=80)))
    r = run_batch(assets, out, bigger, client=client)
    assert statuses(r.report) == {"prepare": "cached", "views-0": "done", "views-1": "done", "views-2": "done",
                                  "validate": "cached", "finish": "done"}
    assert len(list((out / "vrm1" / "previews").glob("*.png"))) == 5
    from PIL import Image

    with Image.open(out / "vrm1" / "previews" / "front.png") as img:
        assert img.size == (80, 80)
    # a band parameter touches everything
    r = run_batch(assets, out, BatchSettings(steps=base.steps, validation=base.validation, process=bigger.process,
                                             chunk=2, overrides={"width": 0.2}), client=client)
    assert set(statuses(r.report).values()) == {"done"}
    assert json.loads((out / "vrm1" / "summary.json").read_text())["parameters"]["width"] == 0.2
    # the store keeps only what the committed outputs come from
    store = out / ".batch" / "vrm1"
    before = {p.name: p.stat().st_mtime_ns for p in store.iterdir() if p.name.startswith("view-")}
    assert len(before) == 5
    assert len([p for p in store.iterdir() if p.name.startswith("prepare-")]) == 1
    # the views in another order and one more: that view alone renders, and the outputs follow the new order
    names = ("diagonal", "side", "back", "face_down", "face_up", "front")
    r = run_batch(assets, out, BatchSettings(steps=base.steps, validation=base.validation, chunk=2,
                                             process=replace(bigger.process, views=ViewSpec(names=names)),
                                             overrides={"width": 0.2}), client=client)
    assert statuses(r.report)["prepare"] == "cached" and statuses(r.report)["validate"] == "cached"
    after = {p.name: p.stat().st_mtime_ns for p in store.iterdir() if p.name.startswith("view-")}
    assert len(after) == 6 and all(after[k] == v for k, v in before.items())
    summary = json.loads((out / "vrm1" / "summary.json").read_text())
    assert [v["name"] for v in summary["views"]] == list(names)
    assert summary["files"]["previews"] == [f"previews/{n}.png" for n in names]


class KillOnce(distributed.WorkerPlugin):
    """Kill this worker's process (SIGKILL, as the OOM killer does) once the first views unit is half done:
    when one of its views is in the store and the others are not."""

    def __init__(self, store: str, marker: str):
        self.store, self.marker = store, marker

    def transition(self, key, start, finish, **kwargs):
        import threading

        if finish != "executing" or not str(key).startswith("views-"):
            return
        try:
            fd = os.open(self.marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            return
        os.write(fd, str(os.getpid()).encode())
        os.close(fd)

        def kill_when_half_done():
            import glob
            import signal
            import time

            done = []
            for _ in range(15000):  # up to 30 s: the asset may have to load on this worker first
                done = glob.glob(os.path.join(self.store, "*", "view-*"))
                if done:
                    break
                time.sleep(0.002)
            with open(self.marker + ".views", "w") as fh:
                fh.write(str(len(done)))
            os.kill(os.getpid(), signal.SIGKILL)

        threading.Thread(target=kill_when_half_done, daemon=True).start()


def test_a_worker_killed_mid_unit_loses_nothing_and_duplicates_nothing(client, tmp_path):
    out = tmp_path / "out"
    marker = tmp_path / "killed"
    views = ViewSpec(sweep=("yaw=-180:135:45",))  # 8 views in one unit
    # 9 rays a pixel: each view takes long enough for the watcher to see the first one stored, not all eight
    settings = BatchSettings(steps=("process",), chunk=8, process=ProcessOptions(
        views=views, mask=SMALL.mask, render=RenderOptions(width=64, height=64, samples=3, fused=False)))
    pids_before = set(client.run(os.getpid).values())
    client.register_plugin(KillOnce(str(out / ".batch"), str(marker)), name="kill-once")
    try:
        result = run_batch([str(FIXTURES / "demo_small.glb")], out, settings, client=client)
    finally:
        client.unregister_worker_plugin("kill-once")
    killed = int(marker.read_text())
    assert killed in pids_before  # a worker did die, in the middle of the views unit:
    assert 1 <= int(Path(str(marker) + ".views").read_text()) < 8  # some of its views were stored, not all
    client.wait_for_workers(2, timeout=30)
    assert killed not in set(client.run(os.getpid).values())
    assert result.exit_code == 0, result.report["assets"][0]["message"]
    entry = result.report["assets"][0]
    assert entry["status"] == "ok"
    previews = sorted(p.name for p in (out / "demo_small" / "previews").iterdir())
    assert len(previews) == 8 and len(set(previews)) == 8
    assert len([p for p in (out / ".batch" / "demo_small").iterdir() if p.name.startswith("view-")]) == 8
    summary = json.loads((out / "demo_small" / "summary.json").read_text())
    assert sorted(Path(p).name for p in summary["files"]["previews"]) == previews
    assert _leftovers(out) == []
    # and the same bytes as a run nobody interrupted
    clean = tmp_path / "clean"
    run_batch([str(FIXTURES / "demo_small.glb")], clean, settings, client=client)
    a, b = _files(out / "demo_small"), _files(clean / "demo_small")
    assert set(a) == set(b)
    assert all(a[k] == b[k] for k in a if k != "summary.json")


def test_plan_units_run_as_cli_commands_in_dependency_order(tmp_path):
    out, plan_file = tmp_path / "out", tmp_path / "plan.json"
    assets = [str(FIXTURES / "demo_small.glb"), str(FIXTURES / "bad" / "not_a_model.glb")]
    node_command = [sys.executable, "-m", "kirikomi_assets.cli"]  # how the nodes run kirikomi (not on PATH here)
    assert main(["batch", *assets, "-o", str(out), "--plan", str(plan_file), "--views", "front,side", *CLI_SMALL,
                 "--plan-command", " ".join(node_command)]) == 0
    plan = json.loads(plan_file.read_text())
    tasks = {t["id"]: t for t in plan["tasks"]}
    assert tasks["demo_small/views-0"]["depends_on"] == ["demo_small/prepare"]
    assert set(tasks["report"]["depends_on"]) == {"demo_small/finish"}
    assert not any(t["asset"] == "not_a_model" for t in plan["tasks"])  # refused up front, reported by 'report'
    assert not (out / "demo_small").exists()  # a plan runs nothing

    prefix = len(node_command)
    finish = tasks["demo_small/finish"]["command"]
    assert main(finish[prefix:]) == 2  # its dependencies have not run
    done: set[str] = set()
    while len(done) < len(tasks) - 1:
        for t in plan["tasks"]:
            if t["id"] not in done and t["id"] != "report" and set(t["depends_on"]) <= done:
                assert t["command"][:prefix + 1] == [*node_command, "batch-unit"]
                assert main(t["command"][prefix:]) == 0
                done.add(t["id"])
    # the report as the farm runs it: its command exactly as the plan has it, in a process of its own
    r = subprocess.run(tasks["report"]["command"], capture_output=True, text=True)
    assert r.returncode == 1, r.stderr  # the asset that is not a model
    report = json.loads((out / "batch.json").read_text())
    jsonschema.validate(report, SCHEMA)
    statuses = {e["name"]: e["status"] for e in report["assets"]}
    assert statuses == {"demo_small": "ok", "not_a_model": "error"}
    assert sorted(p.name for p in (out / "demo_small" / "previews").iterdir()) == ["front.png", "side.png"]
    # run again: every unit finds its outputs
    for t in plan["tasks"][:-1]:
        assert main(t["command"][prefix:]) == 0
    rec = json.loads((out / ".batch" / "demo_small" / "records" / "views-0.json").read_text())
    assert rec["status"] == "cached"


def test_cli_batch_exit_codes_and_findings_from_a_manifest(client, tmp_path):
    address = client.scheduler.address
    manifest = tmp_path / "assets.csv"
    demo = FIXTURES / "demo_small.glb"
    manifest.write_text(f"asset,name,width\n{demo},wide,0.3\n{demo},no_band,0\n")
    out = tmp_path / "out"
    args = ["batch", str(manifest), "-o", str(out), "--scheduler", address, "--steps", "validate",
            "--validate-size", "48", "--validate-sweep", "yaw=0", *CLI_SMALL]
    assert main(args) == 1  # width 0: the band is not visible
    assert (out / ".kirikomi-batch.json").is_file()  # what lets the next batch write into OUT again
    report = json.loads((out / "batch.json").read_text())
    jsonschema.validate(report, SCHEMA)
    by_name = {e["name"]: e for e in report["assets"]}
    assert by_name["wide"]["status"] == "ok"
    assert by_name["no_band"]["status"] == "findings"
    assert any(f["rule"] == "band-visible-front-back" for f in by_name["no_band"]["validation"]["findings"])
    assert main(args) == 1  # findings stay findings on a re-run that runs nothing
    assert json.loads((out / "batch.json").read_text())["summary"]["units_run"] == 0

    from kirikomi_assets.batch.runner import batch_lock

    with batch_lock(out):  # another batch is driving this OUT
        assert main(args) == 2

    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["batch", str(empty), "-o", str(tmp_path / "o2"), "-q"]) == 2
    assert main(["batch", str(demo), "-o", str(tmp_path / "o3"), "--steps", "render", "-q"]) == 2
    assert main(["batch", str(demo), "-o", str(tmp_path / "o4"), "--set", "width=-1", "-q"]) == 2
    assert main(["batch", str(tmp_path / "nothing.txt"), "-o", str(tmp_path / "o5"), "-q"]) == 2
    assert main(["batch", str(demo), "-o", str(tmp_path / "o7"), "--scheduler", address, "--workers", "3", "-q"]) == 2
    assert main(["batch", str(demo), "-o", str(tmp_path / "o6"), "--scheduler", address, "--views", "front",
                 *CLI_SMALL]) == 0


def test_a_content_key_covers_the_files_a_layer_references_beside_its_folder(tmp_path):
    """clean/demo.usda references ../shared/geometry.usdc and its masks/Hair_mask.png: editing either must
    change the layer's content key, or a re-run would keep findings and bakes of the old geometry or mask."""
    from kirikomi_assets.batch.settings import DigestCache, asset_digest, asset_files

    for folder in ("clean", "shared"):
        shutil.copytree(FIXTURES / "validation" / folder, tmp_path / folder)
    layer = tmp_path / "clean" / "demo.usda"
    shared, clean = (tmp_path / "shared").resolve(), (tmp_path / "clean").resolve()
    assert {shared / "geometry.usdc", clean / "masks" / "Hair_mask.png"} <= set(asset_files(layer))
    cache = DigestCache()
    before = asset_digest(layer, cache)
    for f in (shared / "geometry.usdc", clean / "masks" / "Hair_mask.png"):
        name = f.name
        original = f.read_bytes()
        f.write_bytes(original + b"\0")
        assert asset_digest(layer, cache) != before, name
        f.write_bytes(original)
        assert asset_digest(layer, cache) == before


def test_settings_go_to_the_workers_as_json_and_come_back_the_same():
    from kirikomi_assets.highlight import HighlightParams
    from kirikomi_assets.pipeline import FitOptions

    settings = BatchSettings(
        steps=("bake", "process"), overrides={"width": 0.2}, chunk=3, bake=BakeOptions(size=64, views="grid",
                                                                                      sweep=("yaw=0:90:45",)),
        validation=ValidationSettings(size=32, rules=("edges-smooth",), config={"rules": {}}, strict=True),
        process=replace(SMALL, params=HighlightParams.from_dict({"color": "#ffeedd", "cut_side": "left"}), time=0.5,
                        exr=True, fit=FitOptions(hair=("Hair",), sphere=(0.0, 1.5, 0.0, 0.1)),
                        views=ViewSpec(names=("front",), cameras=(("eye=0,1.6,1", "target=0,1.5,0"),))))
    assert settings.steps == ("process", "bake") and settings.bake.time == 0.5  # the bake poses as process does
    data = json.loads(json.dumps(settings.to_json()))
    assert BatchSettings.from_json(data) == settings
    assert settings.params().width == 0.2 and settings.params().cut_side == "left"  # overrides over process.params


def test_inputs_folders_manifests_and_unique_names(tmp_path):
    for sub in ("v1", "v2", ".hidden", "out"):
        (tmp_path / "chars" / sub).mkdir(parents=True)
        shutil.copy(FIXTURES / "demo_small.glb", tmp_path / "chars" / sub / "hero.glb")
    (tmp_path / "chars" / "notes.txt").write_text("not an asset")
    found = collect_inputs([str(tmp_path / "chars")], exclude=tmp_path / "chars" / "out")
    assert sorted(i.name for i in found) == ["v1_hero", "v2_hero"]
    # the same stem as a .glb and a .usda in one folder: named by their kind, which says which is which
    shutil.copy(FIXTURES / "demo_small.usda", tmp_path / "chars" / "v1" / "hero.usda")
    found = collect_inputs([str(tmp_path / "chars")], exclude=tmp_path / "chars" / "out")
    assert sorted(i.name for i in found) == ["v1_hero_glb", "v1_hero_usda", "v2_hero"]
    (tmp_path / "chars" / "v1" / "hero.usda").unlink()

    manifest = tmp_path / "m.json"
    manifest.write_text(json.dumps({"assets": ["chars/v1/hero.glb", {"asset": "chars/v1/hero.glb", "name": "loud",
                                                                     "overrides": {"width": 0.4},
                                                                     "hair": ["Hair"], "sphere": [0, 1.5, 0, 0.1]}]}))
    items = {i.name: i for i in collect_inputs([str(manifest)])}
    assert set(items) == {"hero", "loud"} and items["loud"].overrides == {"width": 0.4}
    assert items["loud"].fit == {"hair": ["Hair"], "sphere": [0.0, 1.5, 0.0, 0.1]}
    assert items["hero"].asset == str(tmp_path / "chars" / "v1" / "hero.glb")

    csv_file = tmp_path / "m.csv"
    csv_file.write_text("asset,width,color\nchars/v1/hero.glb,0.2,#ffeedd\nchars/v2/hero.glb,wide,\n")
    rows = collect_inputs([str(csv_file)])
    assert rows[0].overrides == {"width": 0.2, "color": "#ffeedd"} and rows[0].problem == ""
    assert "m.csv:3" in rows[1].problem and "not a number" in rows[1].problem  # that asset's error, not the batch's
    for bad in ('{"assets": [{"asset": "a.glb", "colour": 1}]}', "[1, 2]", "not json"):
        manifest.write_text(bad)
        with pytest.raises(KirikomiError, match="m.json"):
            collect_inputs([str(manifest)])
    csv_file.write_text("file,width\na.glb,0.2\n")
    with pytest.raises(KirikomiError, match="'asset' column"):
        collect_inputs([str(csv_file)])


@settings(max_examples=60, derandomize=True, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["a", "b", "A", "a_b", "x y"]), st.sampled_from(["hero", "Hero", "h.1"]),
                          st.sampled_from([{}, {"width": 0.1}])), min_size=1, max_size=8, unique_by=repr),
       st.randoms(use_true_random=False))
def test_names_are_unique_safe_and_independent_of_order(items, rnd):
    inputs = [BatchInput(asset=f"/assets/{d}/{s}.glb", name="", overrides=o) for d, s, o in items]
    names = {i.asset + json.dumps(i.overrides): i.name for i in unique_names(inputs)}
    assert len({n.lower() for n in names.values()}) == len(inputs)
    assert all("/" not in n and not n.startswith(".") for n in names.values())
    shuffled = list(inputs)
    rnd.shuffle(shuffled)
    assert {i.asset + json.dumps(i.overrides): i.name for i in unique_names(shuffled)} == names


def test_progress_bar_on_a_terminal_and_quiet():
    class Terminal(io.StringIO):
        def isatty(self):
            return True

    screen = Terminal()
    bar = _BatchProgress(False, screen)
    bar({"kind": "start", "units": 4, "cached": 1, "assets": 2, "scheduler": "local (2 worker processes)",
         "dashboard": "http://127.0.0.1:8787/status", "note": ""})
    for k in range(1, 5):
        bar({"kind": "unit", "done": k, "total": 4, "assets_done": k // 2, "assets_total": 2, "elapsed": k * 0.5,
             "unit": "a/prepare", "status": "done"})
    text = screen.getvalue()
    assert "dashboard: http://127.0.0.1:8787/status" in text
    assert "\r[" in text and "4/4 tasks" in text and "2/2 assets" in text and "assets/s" in text and "left" in text
    log = io.StringIO()  # not a terminal: a line per asset, and the note when there is no dashboard
    plain = _BatchProgress(False, log)
    plain({"kind": "start", "units": 1, "cached": 0, "assets": 1, "scheduler": "local (1 worker process)",
           "dashboard": None, "note": "no Dask dashboard: it needs bokeh (pip install bokeh)"})
    plain({"kind": "unit", "done": 1, "total": 1, "assets_done": 1, "assets_total": 1, "elapsed": 1.0,
           "unit": "a/finish", "status": "done"})
    plain({"kind": "asset", "name": "a", "status": "error", "message": "a.glb: found no hair"})
    assert log.getvalue().splitlines() == [
        "kirikomi batch: 1 unit of 1 asset to run (0 done before) on local (1 worker process)",
        "no Dask dashboard: it needs bokeh (pip install bokeh)", "[batch] a: error  a.glb: found no hair"]
    quiet = Terminal()
    q = _BatchProgress(True, quiet)
    q({"kind": "start", "units": 4, "cached": 0, "assets": 2, "scheduler": "x", "dashboard": None, "note": "n"})
    assert quiet.getvalue() == ""


def test_batch_help_teaches_and_bench_batch_is_listed(capsys):
    for argv in (["batch", "--help"], ["batch-unit", "--help"], ["bench", "batch", "--help"]):
        with pytest.raises(SystemExit) as exit_info:
            main(argv)
        assert exit_info.value.code == 0
    text = capsys.readouterr().out
    assert "usage: kirikomi batch" in text and "--scheduler" in text and "--plan" in text and "width [e]" in text
    assert "usage: kirikomi batch-unit" in text and "usage: kirikomi bench batch" in text


def test_the_plan_counts_the_views_process_renders_for_a_full_circle_sweep(demo_setup):
    """-180 and 180 are one view (and at the poles one yaw is enough): the plan's view list must agree, or
    every asset's prepare unit fails with 'N views resolved, N + 1 planned'."""
    from kirikomi_assets.batch.settings import view_definitions

    _, setup = demo_setup
    for sweep in (("yaw=-180:180:90",), ("yaw=-180:180:45", "pitch=-30:90:60")):
        views = ViewSpec(sweep=sweep)
        assert len(view_definitions(views)) == len(views.resolve(setup)), sweep


@pytest.mark.parametrize("name", ["ABSOLUTE", "../x", "../../x", "a/b", ""])
def test_a_plan_whose_units_name_folders_outside_out_is_refused(tmp_path, name, capsys):
    """A plan is a file a farm passes around: unit and asset names join onto OUT, so each must be one plain
    folder name, as kirikomi batch --plan writes them."""
    out, plan_file = tmp_path / "farm" / "out", tmp_path / "plan.json"
    assert main(["batch", str(FIXTURES / "demo_small.glb"), "-o", str(out), "--plan", str(plan_file), "--views",
                 "front", *CLI_SMALL]) == 0
    plan = json.loads(plan_file.read_text())
    name = str(tmp_path / "elsewhere") if name == "ABSOLUTE" else name
    for t in plan["tasks"]:
        if "unit" in t:
            t["unit"]["name"] = t["unit"]["input"]["name"] = name
            t["unit"]["id"] = f"{name}/{t['unit']['id'].split('/', 1)[1]}"
    plan_file.write_text(json.dumps(plan))
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    assert main(["batch-unit", str(plan_file), plan["tasks"][0]["id"]]) == 2
    assert "plain folder name" in capsys.readouterr().err
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before  # elsewhere/ included


@pytest.mark.parametrize("edit, says", [
    (lambda p: p["settings"]["process"].update(layer_name="../../../../escaped.usda"), "layer_name"),
    (lambda p: p["settings"]["process"].update(layer_name=str(Path("/tmp") / "escaped.usda")), "layer_name"),
    (lambda p: p["settings"]["process"]["mask"].update(cache_dir="CACHE"), "cache_dir"),
    (lambda p: p.update(settings="x"), "settings must be a JSON object"),
    (lambda p: p["settings"].update(process=[1]), "settings.process must be a JSON object"),
    (lambda p: p["settings"]["process"].update(render="big"), "settings.process.render must be a JSON object"),
])
def test_a_plan_whose_settings_were_edited_to_write_elsewhere_is_refused(tmp_path, edit, says, capsys):
    """The settings travel in the plan too: a layer name or a cache folder is a path, so a plan edited to name
    one outside OUT must not write there (nor crash with a traceback on a wrong shape)."""
    out, plan_file = tmp_path / "farm" / "out", tmp_path / "plan.json"
    assert main(["batch", str(FIXTURES / "demo_collapsed_uv.glb"), "-o", str(out), "--plan", str(plan_file),
                 "--views", "front", *CLI_SMALL]) == 0
    plan = json.loads(plan_file.read_text())
    edit(plan)
    if isinstance(plan["settings"], dict) and isinstance(plan["settings"].get("process"), dict) and \
            isinstance(plan["settings"]["process"].get("mask"), dict) and \
            plan["settings"]["process"]["mask"].get("cache_dir") == "CACHE":
        plan["settings"]["process"]["mask"]["cache_dir"] = str(tmp_path / "cache_elsewhere")
    plan_file.write_text(json.dumps(plan))
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    prepare = next(t["id"] for t in plan["tasks"] if t["id"].endswith("/prepare"))
    assert main(["batch-unit", str(plan_file), prepare]) == 2
    err = capsys.readouterr().err
    assert says in err and str(plan_file) in err and "Traceback" not in err
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before
    assert not (Path("/tmp") / "escaped.usda").exists()


def test_a_plan_command_with_an_unbalanced_quote_is_a_usage_error(tmp_path, capsys):
    assert main(["batch", str(FIXTURES / "demo_small.glb"), "-o", str(tmp_path / "o"), "--plan",
                 str(tmp_path / "p.json"), "--plan-command", "'"]) == 2
    assert "--plan-command" in capsys.readouterr().err and not (tmp_path / "p.json").exists()


def test_a_cache_folder_chosen_through_the_api_reaches_the_workers_but_a_plan_may_not_name_one(tmp_path):
    from kirikomi_assets.masks import MaskOptions
    from kirikomi_assets.pipeline import ProcessOptions

    settings = BatchSettings(process=ProcessOptions(mask=MaskOptions(cache_dir=str(tmp_path / "cache")),
                                                    layer_name="キャラ setup.usda"))
    again = BatchSettings.from_json(settings.to_json())
    assert again.process.mask.cache_dir == str(tmp_path / "cache") and again.process.layer_name == "キャラ setup.usda"
    with pytest.raises(ParameterError, match="cache_dir"):
        BatchSettings.from_json(settings.to_json(), from_plan=True)


def test_ctrl_c_stops_a_local_batch_in_one_line(tmp_path):
    """Ctrl+C reaches the whole process group: every Dask worker printed its KeyboardInterrupt traceback (and
    distributed logged an error of its own teardown) around 'kirikomi: interrupted'. The workers start with
    SIGINT ignored (this process stops them), and the teardown's logged errors are dropped once stopped."""
    import signal
    import time

    env = {**os.environ, "KIRIKOMI_CACHE": str(tmp_path / "cache")}
    run = subprocess.Popen([sys.executable, "-m", "kirikomi_assets.cli", "batch", str(FIXTURES / "demo_small.glb"),
                            "-o", str(tmp_path / "out"), "--workers", "2", "--steps", "process,validate,bake",
                            "--size", "64"], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env,
                           start_new_session=True)
    try:
        first = run.stderr.readline()
        assert "units of 1 asset" in first, first
        time.sleep(1.0)  # the workers are on their units
        os.killpg(run.pid, signal.SIGINT)  # as a terminal's Ctrl+C: the command and every worker
        rest = run.stderr.read()
        assert run.wait(timeout=120) == 130
    finally:
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGKILL)
    assert "Traceback" not in rest and "ERROR" not in rest, rest
    assert rest.strip().splitlines()[-1] == "kirikomi: interrupted", rest


def test_a_scheduler_that_does_not_answer_leaves_no_new_folder(tmp_path, monkeypatch):
    """--scheduler naming nothing that answers is refused after its timeout; the OUT it had made (a marker and
    an input cache) stayed behind. An OUT that was there before is kept."""
    from kirikomi_assets.batch import runner

    def unreachable(options):
        raise runner.SchedulerUnreachable("cannot reach the Dask scheduler at tcp://127.0.0.1:1 (refused)")

    monkeypatch.setattr(runner, "start_client", unreachable)
    options = runner.BatchOptions(scheduler="tcp://127.0.0.1:1")
    with pytest.raises(runner.SchedulerUnreachable):
        run_batch([str(FIXTURES / "demo_small.glb")], tmp_path / "new", options=options)
    assert not (tmp_path / "new").exists()
    (tmp_path / "old").mkdir()
    with pytest.raises(runner.SchedulerUnreachable):
        run_batch([str(FIXTURES / "demo_small.glb")], tmp_path / "old", options=options)
    assert (tmp_path / "old").is_dir()


def test_a_scheduler_connection_that_fails_is_refused_as_unreachable(monkeypatch):
    """start_client turns the client's connection errors (refused, timed out, a bad address) into the one error
    run_batch cleans a fresh OUT after."""
    from kirikomi_assets.batch import runner

    for error in (OSError("refused"), TimeoutError("timed out"), ValueError("bad address")):
        def failing(*args, error=error, **kwargs):
            raise error

        monkeypatch.setattr(distributed, "Client", failing)
        with pytest.raises(runner.SchedulerUnreachable, match="cannot reach the Dask scheduler at tcp://x:1"):
            runner.start_client(runner.BatchOptions(scheduler="tcp://x:1"))


def test_a_plan_unit_refuses_an_asset_that_changed_since_the_plan(tmp_path, capsys):
    """A farm queues a plan for hours; an asset re-exported meanwhile was processed and stored under the old
    content's key, then served as 'cached' for the old file once it came back (a trial's). The unit now refuses
    it and says to write the plan again; nothing is stored."""
    folder, out, plan_file = tmp_path / "in", tmp_path / "out", tmp_path / "plan.json"
    folder.mkdir()
    asset = folder / "hero.glb"
    shutil.copy(FIXTURES / "demo_small.glb", asset)
    assert main(["batch", str(folder), "-o", str(out), "--plan", str(plan_file), "--views", "front",
                 *CLI_SMALL]) == 0
    plan = json.loads(plan_file.read_text())
    shutil.copy(FIXTURES / "variants" / "cap_over_hair.glb", asset)  # re-exported while queued
    assert main(["batch-unit", str(plan_file), "hero/prepare"]) == 2
    err = capsys.readouterr().err
    assert "changed since the plan" in err and "write the plan again" in err, err
    records = out / ".batch" / "hero" / "records"
    assert not records.exists() or not list(records.iterdir()), "nothing stored"
    shutil.copy(FIXTURES / "demo_small.glb", asset)  # back as planned: the unit runs
    assert main(["batch-unit", str(plan_file), plan["tasks"][0]["id"]]) == 0


def test_what_an_asset_warns_about_is_in_its_batch_entry_and_the_log(tmp_path, capsys):
    """A farm trial's batch said 'ok' for a capped character whose band no view shows: the fit's warning went to a
    worker's stderr in Python's format, naming no asset, and batch.json had none. Each unit's warnings are in its
    record, the asset's entry lists them (schema), and the log says them with the asset's name."""
    out, plan_file = tmp_path / "out", tmp_path / "plan.json"
    asset = FIXTURES / "variants" / "cap_over_hair.glb"
    assert main(["batch", str(asset), "-o", str(out), "--plan", str(plan_file), "--views", "front",
                 *CLI_SMALL]) == 0
    plan = json.loads(plan_file.read_text())
    units = [t for t in plan["tasks"] if t["id"] != "report"]
    assert main(["batch-unit", str(plan_file), "report"]) == 1  # nothing has run yet
    assert json.loads((out / "batch.json").read_text())["summary"]["units_run"] == 0
    for t in plan["tasks"]:
        assert main(["batch-unit", str(plan_file), t["id"]]) in (0, 1)
    capsys.readouterr()
    report = json.loads((out / "batch.json").read_text())
    assert report["summary"]["units_run"] == len(units), "the units that ran, not the plan's count"
    jsonschema.validate(report, SCHEMA)
    (entry,) = report["assets"]
    assert any("Cap" in w and "--auto-place" in w for w in entry["warnings"]), entry
    import io

    from kirikomi_assets.cli import _BatchProgress

    log = io.StringIO()
    _BatchProgress(False, stream=log)({"kind": "asset", "name": "cap", "status": "ok", "message": "",
                                       "warnings": entry["warnings"]})
    lines = log.getvalue().splitlines()
    assert lines[0].startswith("[batch] cap: warning: ") and lines[-1] == "[batch] cap: ok", lines


def test_options_that_do_nothing_in_the_run_are_said_to(tmp_path):
    """--strict without the validate step gated nothing, silently, and --workers with --plan ran nothing (a farm
    trial's)."""
    r = subprocess.run([sys.executable, "-m", "kirikomi_assets.cli", "batch", str(FIXTURES / "demo_small.glb"), "-o",
                        str(tmp_path / "out"), "--plan", str(tmp_path / "plan.json"), "--strict", "--workers", "2",
                        "--views", "front", "-q"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "--strict does nothing without the validate step" in r.stderr
    assert "--workers does nothing with --plan" in r.stderr
    assert "--bake" not in r.stderr and "--plan-command" not in r.stderr
