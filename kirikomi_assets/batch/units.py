"""The work units of a batch, and the store that makes them resumable and safe to retry.

| unit | does | writes (in the store) |
|---|---|---|
| ``prepare`` | load, fit, masks, resolve the views | layer, masks, ``geometry.usdc``, glTF copy |
| ``views`` | render a chunk of the asset's views | one folder per view: its PNG (and EXR) |
| ``validate`` | the validation sweep and rules on the setup | ``validation.json``, ``validation.html`` |
| ``bake`` | ``kirikomi bake``'s outputs | ``baked/`` |
| ``finish`` | contact sheet and ``summary.json``; commits everything into ``OUT/<name>/`` | ``finish.json`` |

A unit is a JSON-able dict (:func:`execute` takes it with the batch settings and its dependencies'
records) and returns a small JSON-able *record*: units send paths and keys, never arrays. Geometry is
loaded once per asset per worker process: :data:`_CACHE` keeps the last few prepared assets, keyed by the
content key of everything the setup depends on, so the views, validation and bake of an asset that run
where its ``prepare`` ran reuse it, and a worker that has not seen the asset loads it once.

The store (``OUT/.batch/<name>/``) holds each unit's outputs in a folder named by its content key,
renamed into place when complete (:func:`kirikomi_assets.files.staged_directory`). So a unit killed
half-way leaves no folder (only a hidden staging folder, removed by ``finish``); a unit run twice (a
retry on another worker after its first worker died) writes the same content to the same name; a re-run
with unchanged inputs finds every folder and does nothing. ``finish`` hard-links the store's files into a
staging folder beside ``OUT/<name>`` and renames them into place, so ``OUT/<name>/`` changes only once,
when everything for the asset exists; then it removes store folders no longer in use.

Errors: a :class:`KirikomiError` (the asset is bad) becomes the record's ``error`` with the message the
single command would print; any other exception propagates so that the scheduler retries the unit.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import socket
import time
from collections import OrderedDict
from pathlib import Path

import numpy as np

from ..errors import DependencyError, InputError, KirikomiError
from ..files import link_or_copy
from .inputs import BatchInput
from .settings import BatchSettings

STORE = ".batch"
#: prepared assets kept per worker process (characters with their masks and BVH: tens of MB each)
CACHE_SIZE = max(1, int(os.environ.get("KIRIKOMI_BATCH_CACHE", "2")))
_CACHE: OrderedDict[str, object] = OrderedDict()


def store_dir(out: str | os.PathLike, name: str) -> Path:
    return Path(out) / STORE / name


def record_path(out: str | os.PathLike, name: str, unit_id: str) -> Path:
    """Where a unit's record is kept (read by dependent units run by another farm's scheduler)."""
    return store_dir(out, name) / "records" / (unit_id.split("/", 1)[1] + ".json")


def worker_name() -> str:
    """The Dask worker's address, or host:pid outside Dask (plan mode)."""
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return f"{socket.gethostname()}:{os.getpid()}"


def clear_cache() -> int:
    """Forget every prepared asset of this process (benchmarks start cold); returns how many there were."""
    n = len(_CACHE)
    _CACHE.clear()
    return n


def setup_digest(prepared) -> str:
    """Hash of what the renders depend on in a setup: the posed sphere, head frame, hair UVs and masks.

    ``prepare`` records it; a unit that rebuilds the setup on another worker compares, so two machines
    that would disagree (different library versions) fail loudly instead of mixing outputs.
    """
    h = hashlib.sha256()
    s = prepared.posed
    h.update(np.asarray([*s.sphere.center, s.sphere.radius, *s.frame.up, *s.frame.forward]).round(9).tobytes())
    for hair in s.hair:
        h.update(hair.part.encode())
        h.update(np.ascontiguousarray(hair.uvs, dtype=np.float64).round(9).tobytes())
        h.update(np.ascontiguousarray(hair.mask, dtype=np.float32).tobytes())
    return h.hexdigest()[:20]


def _prepared(inp: BatchInput, settings: BatchSettings, key: str, time_s: float | None):
    """The prepared asset for ``key`` from this worker's cache, or loaded and set up now."""
    from ..pipeline import prepare_asset
    from .settings import digest

    # the prepared asset holds its resolved views too: another batch's view list must not hit it
    key = digest(key, dataclasses.asdict(settings.process.views))
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    if inp.problem:
        raise InputError(inp.problem)
    prepared = prepare_asset(inp.asset, settings.process_options(inp.fit, time_s), inp.overrides or None)
    _CACHE[key] = prepared
    while len(_CACHE) > CACHE_SIZE:
        _CACHE.popitem(last=False)
    return prepared


# ---------------------------------------------------------------------------------------------------
# records and the store
# ---------------------------------------------------------------------------------------------------
def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _write_json(path: Path, data: dict) -> None:
    from ..files import write_text_atomic

    write_text_atomic(path, json.dumps(data, indent=1) + "\n")


def _stored(out: str, name: str, folder: str) -> dict | None:
    """The record of a complete store folder, or None when it is not there (not run, or killed half-way)."""
    return _read_json(store_dir(out, name) / folder / "record.json")


def _sizes(folder: Path, files: list[str]) -> dict[str, int]:
    return {f: (folder / f).stat().st_size for f in files}


def _error_path(unit: dict) -> Path:
    return store_dir(unit["out"], unit["name"]) / f"error-{unit['kind']}-{unit['key'][:40]}.json"


def cached_record(unit: dict) -> dict | None:
    """The record of a unit whose outputs exist for its key (nothing to do), else None.

    An asset that was refused (a :class:`KirikomiError` other than a missing dependency) is refused again
    for the same key without running: the same inputs and tool give the same error.
    """
    out, name, kind = unit["out"], unit["name"], unit["kind"]
    refused = _read_json(_error_path(unit))
    if refused is not None:
        return {"status": "error", "message": refused.get("message", "")}
    if kind == "views":
        views = []
        for index, key in zip(unit["views"], unit["view_keys"], strict=True):
            rec = _stored(out, name, f"view-{key}")
            if rec is None:
                return None
            views.append({**rec, "index": index})  # the same view may sit elsewhere in this run's list
        return {"views": views}
    if kind == "finish":
        rec = _read_json(store_dir(out, name) / "finish.json")
        if rec is None or rec.get("key") != unit["key"]:
            return None
        folder = Path(out) / name
        try:
            if _sizes(folder, list(rec["sizes"])) != rec["sizes"]:
                return None
        except (OSError, KeyError, TypeError):
            return None
        return rec
    return _stored(out, name, f"{kind}-{unit['key']}")


def _staged_store(out: str, name: str, folder: str):
    from ..files import staged_directory

    return staged_directory(store_dir(out, name) / folder, store=True)


# ---------------------------------------------------------------------------------------------------
# the units
# ---------------------------------------------------------------------------------------------------
def _is_layer(inp: BatchInput) -> bool:
    from ..pipeline import is_kirikomi_layer

    return not inp.problem and is_kirikomi_layer(inp.asset)


def _run_prepare(unit: dict, inp: BatchInput, settings: BatchSettings, deps: list[dict]) -> dict:
    from ..pipeline import process_summary, write_setup_files
    from .settings import view_definitions

    if _is_layer(inp):
        raise InputError(f"{inp.asset}: is a kirikomi layer (written by process or attach); the process step takes "
                         "source assets: run --steps validate,bake on layers")
    prepared = _prepared(inp, settings, unit["keys"]["setup"], settings.process.time)
    expected = len(view_definitions(settings.process.views))
    if len(prepared.cameras) != expected:  # the batch's view keys must name the cameras process renders
        raise RuntimeError(f"{inp.asset}: {len(prepared.cameras)} views resolved, {expected} planned")
    t = time.perf_counter()
    folder = f"prepare-{unit['key']}"
    with _staged_store(unit["out"], inp.name, folder) as stage:
        files = write_setup_files(prepared, stage, settings.process.layer_name, home=Path(unit["out"]) / inp.name)
        timings = {**prepared.timings, "attach": time.perf_counter() - t}
        record = {"store": folder, "files": files, "digest": setup_digest(prepared),
                  "cameras": [c.to_dict() for c in prepared.cameras], "title": prepared.title,
                  "summary": process_summary(prepared, {}, timings)}
        _write_json(stage / "record.json", record)
    return record


def _run_views(unit: dict, inp: BatchInput, settings: BatchSettings, deps: list[dict]) -> dict:
    from ..pipeline import write_view_images
    from ..render.renderer import render_view

    prepared = _prepared(inp, settings, unit["keys"]["setup"], settings.process.time)
    expected = deps[0].get("digest")
    if expected and setup_digest(prepared) != expected:
        raise RuntimeError(f"{inp.asset}: the setup rebuilt on {worker_name()} differs from the one prepare "
                           "built (different library versions on the workers?)")
    views = []
    for index, key in zip(unit["views"], unit["view_keys"], strict=True):
        folder = f"view-{key}"
        rec = _stored(unit["out"], inp.name, folder)
        if rec is None:  # views of a chunk are cached one by one: a changed view list renders only the new ones
            camera = prepared.cameras[index]
            t = time.perf_counter()
            render = settings.process.render
            result = render_view(prepared.scene(render.backend), prepared.posed, camera, render)
            t_write = time.perf_counter()
            with _staged_store(unit["out"], inp.name, folder) as stage:
                files = write_view_images([result], stage, exr=settings.process.exr)
                rec = {"store": folder, "index": index, "name": camera.name, "camera": camera.to_dict(), "files": files,
                       "timings": {"render": t_write - t, "write": time.perf_counter() - t_write}}
                _write_json(stage / "record.json", rec)
        views.append({**rec, "index": index})
    return {"views": views}


def _run_validate(unit: dict, inp: BatchInput, settings: BatchSettings, deps: list[dict]) -> dict:
    from ..report import write_html_report
    from ..validate import report_json, validate_setup, write_json_report

    options = dataclasses.replace(settings.validation.options(), backend=settings.process.render.backend)
    if _is_layer(inp):  # as kirikomi validate reads a layer: its stored setup, out-of-range values clamped
        from ..validate import prepare

        overrides = {**settings.overrides, **inp.overrides} or None
        character, setup, raw, _ = prepare(inp.asset, dataclasses.replace(options, overrides=overrides))
        result = validate_setup(character, setup, options, path=inp.asset, raw_attributes=raw, is_layer=True)
    else:
        prepared = _prepared(inp, settings, unit["keys"]["rest"], None)
        result = validate_setup(prepared.character, prepared.setup, options, path=inp.asset)
    report = report_json([result], strict=None)  # the gate is batch.json's: a --strict re-run reads this cached
    folder = f"validate-{unit['key']}"
    with _staged_store(unit["out"], inp.name, folder) as stage:
        write_json_report(str(stage / "validation.json"), report)  # as kirikomi validate --json writes it
        write_html_report(str(stage / "validation.html"), [result], report)
        counted = {s: sum(f["severity"] == s for f in result["findings"]) for s in ("error", "warning")}
        record = {"store": folder, "files": ["validation.json", "validation.html"],
                  "validation": result["status"], "errors": counted["error"], "warnings": counted["warning"],
                  "findings": [{k: f[k] for k in ("rule", "severity", "message", "views")}
                               for f in result["findings"] if f["severity"] != "info"]}
        _write_json(stage / "record.json", record)
    return record


def _run_bake(unit: dict, inp: BatchInput, settings: BatchSettings, deps: list[dict]) -> dict:
    from ..bake import bake_setup

    base_layer = None
    if _is_layer(inp):  # as kirikomi bake takes a layer: its stored setup, sublayered by the bake layer
        from ..pipeline import load_setup

        overrides = {**settings.overrides, **inp.overrides} or None
        character, setup, _ = load_setup(inp.asset, None, overrides, time=settings.process.time)
        base_layer = Path(inp.asset)
    else:
        prepared = _prepared(inp, settings, unit["keys"]["setup"], settings.process.time)
        character, setup = prepared.character, prepared.setup
    folder = f"bake-{unit['key']}"
    with _staged_store(unit["out"], inp.name, folder) as stage:
        index = bake_setup(character, setup, stage / "baked", settings.bake, base_layer=base_layer,
                           home=Path(unit["out"]) / inp.name / "baked")
        files = sorted(str(p.relative_to(stage)) for p in (stage / "baked").rglob("*") if p.is_file())
        record = {"store": folder, "files": files, "textures": len(index["textures"]), "views": len(index["views"])}
        _write_json(stage / "record.json", record)
    return record


def _run_finish(unit: dict, inp: BatchInput, settings: BatchSettings, deps: list[dict]) -> dict:
    from ..files import staged_directory
    from ..pipeline import write_contact_sheet
    from ..render.images import read_image

    store = store_dir(unit["out"], inp.name)
    pairs = list(zip(unit["dep_kinds"], deps, strict=True))
    prepare = next((d for k, d in pairs if k == "prepare"), None)
    views = sorted((v for k, d in pairs if k == "views" for v in d["views"]), key=lambda v: v["index"])
    validate = next((d for k, d in pairs if k == "validate"), None)
    bake = next((d for k, d in pairs if k == "bake"), None)
    final = Path(unit["out"]) / inp.name
    written: list[str] = []
    t = time.perf_counter()
    with staged_directory(final, [inp.asset]) as stage:  # OUT/<name>/ holding its own asset is refused
        if prepare is not None:
            files = json.loads(json.dumps(prepare["files"]))
            for rel in [files["layer"], *files["masks"], *(files[k] for k in ("geometry", "gltf") if k in files)]:
                link_or_copy(store / prepare["store"] / rel, stage / rel)
                written.append(rel)
            sheet_items = []
            render_s = write_s = 0.0
            for v in views:
                for kind in ("previews", "previews_exr"):
                    for rel in v["files"].get(kind, []):
                        link_or_copy(store / v["store"] / rel, stage / rel)
                        files.setdefault(kind, []).append(rel)
                        written.append(rel)
                png = store / v["store"] / v["files"]["previews"][0]
                # the PNG holds the render's 8-bit tile (RenderResult.rgb8) as it is
                sheet_items.append((v["name"], np.round(read_image(png) * 255).astype(np.uint8)))
                render_s += v["timings"]["render"]
                write_s += v["timings"]["write"]
            t_sheet = time.perf_counter()
            files["contact_sheet"] = write_contact_sheet(sheet_items, stage, prepare["title"])
            files["summary"] = "summary.json"
            summary = json.loads(json.dumps(prepare["summary"]))
            summary["files"] = files
            summary["views"] = [v["camera"] for v in views]  # a cached prepare may have resolved other views
            summary["timings_s"].update({"render": round(render_s, 4),
                                         "write_previews": round(write_s + time.perf_counter() - t_sheet, 4)})
            (stage / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")  # as process writes it
            written += [files["contact_sheet"], "summary.json"]
        if validate is not None:
            for rel in validate["files"]:
                link_or_copy(store / validate["store"] / rel, stage / rel)
                written.append(rel)
        if bake is not None:
            for rel in bake["files"]:
                link_or_copy(store / bake["store"] / rel, stage / rel)
                written.append(rel)
        sizes = _sizes(stage, written)
    record = {"key": unit["key"], "folder": inp.name, "files": written, "sizes": sizes,
              "seconds_commit": time.perf_counter() - t}
    _write_json(store / "finish.json", record)
    _collect_garbage(store, {d["store"] for d in (prepare, validate, bake) if d} | {v["store"] for v in views})
    return record


def _collect_garbage(store: Path, keep: set[str]) -> None:
    """Remove store folders of this asset that the committed outputs no longer come from, and staging
    folders of units that were killed half-way (nothing of this asset runs once its finish runs)."""
    for entry in store.iterdir():
        if entry.name.startswith("error-"):
            entry.unlink(missing_ok=True)  # the asset ran through: refusals of earlier inputs are moot
            continue
        stale = entry.name.startswith(".") and ".staging." in entry.name
        old = entry.is_dir() and entry.name.split("-", 1)[0] in ("prepare", "view", "validate", "bake") \
            and entry.name not in keep
        if stale or old:
            shutil.rmtree(entry, ignore_errors=True)


RUNNERS = {"prepare": _run_prepare, "views": _run_views, "validate": _run_validate, "bake": _run_bake,
           "finish": _run_finish}


def execute(unit: dict, settings: dict | BatchSettings, *deps: dict) -> dict:
    """Run one unit (or find it done) and return its record; the record is also written to the store.

    Records have ``status`` (``done``, ``cached``, ``error`` or ``skipped`` when a dependency failed),
    ``message`` (for errors: as the single command says it), ``seconds``, ``worker`` and the unit's data.
    """
    settings = settings if isinstance(settings, BatchSettings) else BatchSettings.from_json(settings)
    inp = BatchInput.from_json(unit["input"])
    t, cpu = time.perf_counter(), time.process_time()
    failed = next((d for d in deps if d.get("status") in ("error", "skipped")), None)
    if failed is not None:
        record = {"status": "skipped", "message": failed.get("message", "")}
    else:
        record = cached_record(unit)
        if record is not None:
            record = {**record, "status": record.get("status") if record.get("status") == "error" else "cached"}
        else:
            from ..render.renderer import start_job

            start_job()  # its outputs depend on the unit alone, not on what this worker ran before
            import warnings

            # what loading, fitting and rendering warn about goes into the record, and so into batch.json (a
            # worker's stderr printed them in Python's own format, naming no asset, and the report had none)
            caught: list = []
            try:
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    record = {**RUNNERS[unit["kind"]](unit, inp, settings, list(deps)), "status": "done"}
            except KirikomiError as exc:
                message = exc.with_advice()
                record = {"status": "error", "message": message}
                if not isinstance(exc, DependencyError):  # installing the dependency may mend it: not kept
                    _write_json(_error_path(unit), {"message": message})
            said = list(dict.fromkeys(" ".join(str(w.message).split()) for w in caught))
            if said:  # (a validate unit's "warnings" is its count of warning findings)
                record["warned"] = said
    # CPU seconds of the whole worker process (the renderer's threads included): unlike wall seconds, what
    # other work on a shared machine takes does not show in them
    record.update(unit=unit["id"], kind=unit["kind"], key=unit["key"], seconds=time.perf_counter() - t,
                  cpu_seconds=time.process_time() - cpu, worker=worker_name())
    _write_json(record_path(unit["out"], inp.name, unit["id"]), record)
    return record
