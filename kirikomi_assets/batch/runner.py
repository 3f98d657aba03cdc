"""Running a batch: the unit graph, Dask (a local cluster or any scheduler), retries, progress, the roll-up.

| symbol | what |
|---|---|
| :class:`BatchOptions` | where to run: ``local`` (a :class:`distributed.LocalCluster`) or a scheduler address |
| :func:`plan_units` | inputs + settings -> every unit with its key and dependencies (what ``--plan`` writes) |
| :func:`run_batch` | collect, skip what is done, run the rest on Dask, write ``batch.json``/``batch.html`` |
| :func:`write_plan` / :func:`run_plan_unit` | the same units as CLI commands for farms without Dask |

Decisions:

* What is done is decided before the cluster starts, from the store (see :mod:`.units`): units whose
  outputs exist for their key are not submitted, and a re-run with nothing to do starts no cluster.
* Dask's ``retries`` re-run a unit that raised something other than a :class:`KirikomiError` (a full
  disk, a lost NFS mount); a worker that dies mid-unit makes the scheduler move its units to another
  worker, at most ``retries + 1`` times (``distributed.scheduler.allowed-failures`` of the local cluster;
  a remote scheduler keeps its own setting). Outputs are renamed into place complete, and a unit run
  twice writes the same names, so neither a retry nor a death leaves a half-written or duplicate file.
* The settings are sent to the workers once (scattered, broadcast); each unit sends its paths and keys
  (about 1 KB) and returns a record of about as much. Geometry never goes through the scheduler.
* One batch drives an OUT at a time (:func:`batch_lock`).
* With at least as many assets as workers, assets are dealt round the workers and an asset's units prefer
  its worker (a loose restriction), so its views, validation and bake find the geometry in that worker's
  cache; work stealing still moves units to idle workers, and a dead worker's units go elsewhere. With
  fewer assets than workers (a few huge characters) the views spread freely, each worker loading once.
  Units are submitted asset by asset and Dask runs earlier submissions first, so a worker finishes an
  asset before it starts many others.
"""

from __future__ import annotations

import contextlib
import datetime
import importlib.util
import json
import os
import shutil
import socket
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from .. import __version__
from ..errors import DependencyError, InputError, KirikomiError, ParameterError
from .inputs import BatchInput, find_inputs
from .settings import BatchSettings, DigestCache, unit_keys
from .units import STORE, cached_record, execute, record_path, store_dir

Events = Callable[[dict], None]


def _quiet(_event: dict) -> None:
    pass


@dataclass(frozen=True)
class BatchOptions:
    """Where a batch runs.

    Attributes:
        scheduler: ``local`` (a LocalCluster of ``workers`` processes on this machine) or the address of a
            running Dask scheduler (``tcp://host:8786``; its workers must see OUT and the assets at the
            same paths, and have kirikomi_assets installed).
        workers: local worker processes (default: the machine's cores), one thread each.
        retries: times a failed unit is run again.
    """

    scheduler: str = "local"
    workers: int | None = None
    retries: int = 1

    def __post_init__(self) -> None:
        if self.workers is not None and not 1 <= self.workers <= 512:
            raise ParameterError(f"--workers must be in 1..512, got {self.workers}")
        if self.workers is not None and self.scheduler != "local":
            raise ParameterError(f"--workers is the size of a local cluster; the cluster at {self.scheduler} has "
                                 "its own workers")
        if not 0 <= self.retries <= 100:
            raise ParameterError(f"--retries must be in 0..100, got {self.retries}")


@dataclass
class BatchResult:
    """What a batch did: ``report`` is ``batch.json``; ``exit_code`` 0 all ok, 1 findings or errors."""

    report: dict
    exit_code: int


# ---------------------------------------------------------------------------------------------------
# the graph
# ---------------------------------------------------------------------------------------------------
def _problem_message(inp: BatchInput, exc: Exception) -> str:
    """The message the single command gives for an asset that cannot even be hashed."""
    if isinstance(exc, KirikomiError):
        return str(exc)
    from ..io import identify

    try:
        identify(inp.asset)
    except KirikomiError as err:
        return str(err)
    return f"{inp.asset}: cannot be read ({getattr(exc, 'strerror', None) or exc})"


def plan_units(inputs: list[BatchInput], settings: BatchSettings, out: Path, cache: DigestCache | None = None,
               threads: int = 8) -> dict:
    """Every unit of the batch with its key and dependencies, asset by asset.

    Returns ``{"assets": [{"input", "problem"}], "units": [unit, ...]}``; an asset whose content or
    overrides are refused up front has a ``problem`` and no units.
    """
    from ..io import identify

    cache = cache or DigestCache()

    def keys_of(inp: BatchInput):
        if inp.problem:
            return inp.problem
        try:
            identify(inp.asset)  # 512 bytes: a missing file or one no loader reads is refused without a unit
            return unit_keys(settings, inp.asset, inp.overrides, inp.fit, cache)
        except (KirikomiError, OSError) as exc:
            return _problem_message(inp, exc)

    with ThreadPoolExecutor(max_workers=threads) as pool:  # hashing is I/O and hashlib frees the GIL
        all_keys = list(pool.map(keys_of, inputs))
    assets, units = [], []
    for inp, keys in zip(inputs, all_keys, strict=True):
        if isinstance(keys, str):
            assets.append({"input": inp.to_json(), "problem": keys})
            continue
        assets.append({"input": inp.to_json(), "problem": ""})
        base = {"name": inp.name, "out": str(out), "input": inp.to_json(),
                "keys": {"setup": keys["setup"], "rest": keys["rest"], "asset": keys["asset"]}}

        def unit(kind: str, key: str, deps: list[dict], base=base, **extra) -> dict:
            u = {**base, "id": f"{base['name']}/{kind}", "kind": kind, "key": key,
                 "deps": [d["id"] for d in deps], "dep_kinds": [d["kind"] for d in deps], **extra}
            units.append(u)
            return u

        done = []
        prepare = None
        if "process" in settings.steps:
            prepare = unit("prepare", keys["prepare"], [])
            done.append(prepare)
            indices = list(range(len(keys["views"])))
            for c in range(0, len(indices), settings.chunk):
                chunk = indices[c:c + settings.chunk]
                view_keys = [keys["views"][i] for i in chunk]
                u = unit("views", "-".join(view_keys), [prepare], views=chunk, view_keys=view_keys)
                u["id"] = f"{inp.name}/views-{c // settings.chunk}"
                done.append(u)
        for kind in ("validate", "bake"):
            if kind in settings.steps:
                done.append(unit(kind, keys[kind], [prepare] if prepare else []))
        unit("finish", keys["finish"], done)
    return {"assets": assets, "units": units}


# ---------------------------------------------------------------------------------------------------
# the roll-up
# ---------------------------------------------------------------------------------------------------
def _entry(asset: dict, units: list[dict], records: dict[str, dict], settings: BatchSettings) -> dict:
    inp = asset["input"]
    entry = {"asset": inp["asset"], "name": inp["name"], "given": inp["given"], "status": "ok", "message": "",
             "outputs": {"folder": inp["name"], "files": []}, "seconds": 0.0, "worker": "", "units": [],
             "overrides": inp["overrides"]}
    if asset["problem"]:
        entry.update(status="error", message=asset["problem"])
        return entry
    recs = [(u, records.get(u["id"]) or {"status": "error", "message": f"unit {u['id']} did not run"})
            for u in units]
    entry["units"] = [{"unit": u["id"], "status": r["status"], "seconds": round(r.get("seconds", 0.0), 4),
                       "cpu_seconds": round(r.get("cpu_seconds", 0.0), 4), "worker": r.get("worker", "")}
                      for u, r in recs]
    entry["seconds"] = round(sum(r.get("seconds", 0.0) for _, r in recs), 4)
    workers = [r.get("worker", "") for _, r in recs if r["status"] == "done" and r.get("worker")]
    entry["worker"] = workers[0] if workers else ""
    errors = [r for _, r in recs if r["status"] == "error"]
    said = list(dict.fromkeys(w for _, r in recs for w in r.get("warned", []) if isinstance(w, str)))
    if said:
        entry["warnings"] = said
    validation = next((r for u, r in recs if u["kind"] == "validate" and "validation" in r), None)
    if validation:
        entry["validation"] = {k: validation[k] for k in ("validation", "errors", "warnings", "findings")}
    finish = next((r for u, r in recs if u["kind"] == "finish"), {})
    entry["outputs"]["files"] = finish.get("files", [])
    if errors:
        entry.update(status="error", message=errors[0]["message"])
    elif validation and (validation["validation"] == "failed"
                         or (settings.validation.strict and validation["validation"] == "warnings")):
        entry.update(status="findings", message=f"{validation['errors']} errors, {validation['warnings']} warnings")
    elif all(r["status"] == "cached" for _, r in recs):
        entry["status"] = "cached"
    return entry


def build_report(plan: dict, records: dict[str, dict], settings: BatchSettings, *, scheduler: str, seconds: float,
                 started: str, submitted: int, skipped: list[dict] = ()) -> dict:
    """``batch.json``: one entry per asset (schema ``schemas/kirikomi_batch.schema.json``); ``skipped``: the files
    the folder walk found but left to the kirikomi layer composing them, as ``kirikomi validate`` lists them."""
    by_asset: dict[str, list[dict]] = {}
    for u in plan["units"]:
        by_asset.setdefault(u["name"], []).append(u)
    entries = [_entry(a, by_asset.get(a["input"]["name"], []), records, settings) for a in plan["assets"]]
    statuses = ("ok", "findings", "error", "cached")
    return {"version": 1, "tool": f"kirikomi_assets {__version__}", "started": started, "seconds": round(seconds, 3),
            "scheduler": scheduler, "steps": list(settings.steps), "settings": settings.to_json(),
            "summary": {"assets": len(entries), **{s: sum(e["status"] == s for e in entries) for s in statuses},
                        "units": len(plan["units"]), "units_run": submitted, "skipped": len(skipped)},
            "skipped": list(skipped), "assets": entries}


def exit_code(report: dict) -> int:
    """0 every asset ok or cached, 1 any findings or errors."""
    return 0 if all(e["status"] in ("ok", "cached") for e in report["assets"]) else 1


def write_report(out: Path, report: dict) -> None:
    from ..files import write_text_atomic
    from .report import batch_html

    write_text_atomic(out / "batch.json", json.dumps(report, indent=2) + "\n")
    write_text_atomic(out / "batch.html", batch_html(report, out))


def _remove_stale_staging(out: Path, names: list[str]) -> None:
    """Staging folders of commits that a killed worker left beside OUT/<name> (nothing runs by now)."""
    for name in names:
        for stale in out.glob(f".{name}.staging.*"):
            shutil.rmtree(stale, ignore_errors=True)


def _make_store(out: Path) -> None:
    """Mark OUT as a batch's (:func:`kirikomi_assets.files.mark_batch_dir`, first, so that a batch killed at
    any point leaves a folder the next batch recognises) and create its store."""
    from ..files import mark_batch_dir

    try:
        mark_batch_dir(out)
        (out / STORE).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{out}: cannot write the batch here ({exc.strerror})") from exc


@contextlib.contextmanager
def batch_lock(out: Path) -> Iterator[None]:
    """Hold ``OUT/.batch/lock`` while a batch drives OUT: a second batch into the same OUT (two check-in
    hooks at once) is refused instead of interleaving its commits. An advisory ``flock``, released by the
    kernel when the process dies, so a killed batch leaves no stale lock. Units run under a plan are not
    locked: they are meant to run at once."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: no lock
        yield
        return
    path = out / STORE / "lock"
    fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
        os.close(fd)
        raise InputError(f"{out}: another kirikomi batch is running into it ({holder}); wait for it to end or "
                         "give another -o") from exc
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode(), 0)
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


# ---------------------------------------------------------------------------------------------------
# Dask
# ---------------------------------------------------------------------------------------------------
def _dask():
    try:
        import dask
        import distributed
    except ImportError as exc:  # pragma: no cover - a dependency of the package
        raise DependencyError("kirikomi batch runs on Dask: pip install 'dask[distributed]' (or write a plan "
                              "with --plan and run its units on your farm)") from exc
    return dask, distributed


@contextlib.contextmanager
def _quiet_when_stopped():
    """While the batch runs on Dask, its cluster's teardown included: once Ctrl+C or SIGTERM stops it, Dask's
    own logged errors (its scheduler logs each closing comm at CRITICAL: 33 tracebacks on one Ctrl+C; a
    cancelled wait failing inside distributed's ``sync``) and unraisable errors are dropped until the block
    ends; the user asked it to stop, and the command says it was interrupted in one line."""
    import logging
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    stopping = threading.Event()
    unraisable_hook = sys.unraisablehook

    def wrap(previous):
        def handler(signum, frame):
            if not stopping.is_set():
                stopping.set()
                logging.disable(logging.CRITICAL)
                sys.unraisablehook = lambda unraisable: None
            if callable(previous):
                previous(signum, frame)
            elif previous == signal.SIG_DFL:  # what the default would do, after the flag
                signal.signal(signum, signal.SIG_DFL)
                os.kill(os.getpid(), signum)
        return handler

    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    previous = {sig: handler for sig, handler in previous.items() if handler is not None}  # None: not Python's
    for sig, handler in previous.items():
        if handler != signal.SIG_IGN:
            signal.signal(sig, wrap(handler))
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if stopping.is_set():  # the command's own messages after it (not Dask's: it is closed)
            logging.disable(logging.NOTSET)
            sys.unraisablehook = unraisable_hook


@contextlib.contextmanager
def _interrupts_held():
    """Ctrl+C and SIGTERM wait while the local cluster starts, then take effect (its worker processes were
    spawned meanwhile).

    Ctrl+C reaches the whole process group: workers still importing Dask, before their preload ignores it,
    each printed a KeyboardInterrupt traceback, and the command, stopped half-way through starting the
    cluster, printed Dask's own from its exit handlers (a trial: up to 50 tracebacks in the first 2-4 s).
    SIGINT is blocked on this thread and SIGTERM is noted and re-sent: once the cluster is up the signal is
    delivered here, and the batch stops the way it always does. The block does not reach the workers: Dask
    spawns them from a thread of its own, started earlier, whose mask is its own, so a worker still importing
    in the first seconds can print its KeyboardInterrupt traceback (1-4 lines seen in a trial)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "pthread_sigmask"):
        yield
        return
    noted: list[int] = []
    previous_term = signal.getsignal(signal.SIGTERM)
    held_term = previous_term not in (None, signal.SIG_IGN)
    if held_term:
        signal.signal(signal.SIGTERM, lambda signum, frame: noted.append(signum))
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        if held_term:
            signal.signal(signal.SIGTERM, previous_term)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # a pending Ctrl+C is raised now
        if noted:
            os.kill(os.getpid(), signal.SIGTERM)  # to the handler the command had (or the default)


class SchedulerUnreachable(InputError):
    """``--scheduler`` names no scheduler that answers: nothing was run."""


def start_client(options: BatchOptions):
    """A Dask client: on a new LocalCluster, or connected to ``options.scheduler``. Returns (client, cluster,
    description, dashboard link or None, a note when there is no dashboard)."""
    import logging

    dask, distributed = _dask()
    has_bokeh = importlib.util.find_spec("bokeh") is not None
    note = "" if has_bokeh else "no Dask dashboard: it needs bokeh (pip install bokeh)"
    if options.scheduler == "local":
        workers = options.workers or os.cpu_count() or 1
        with dask.config.set({"distributed.scheduler.allowed-failures": options.retries}):
            cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                               dashboard_address=":0",  # a free port: no clash with other clusters
                                               preload=["kirikomi_assets.batch.worker_setup"],  # Ctrl+C is ours
                                               # a unit's failure comes back through its future and is reported
                                               # per asset; the workers' own errors are Dask's plumbing (their
                                               # heartbeats failing as a stopped batch closes the scheduler)
                                               silence_logs=logging.CRITICAL)
            client = distributed.Client(cluster)
            try:  # all registered before a held Ctrl+C closes them: one closed while registering printed tracebacks
                client.wait_for_workers(workers, timeout=60)
            except TimeoutError:  # a slow machine: the scheduler hands out work as they come
                pass
        description = f"local ({workers} worker process{'' if workers == 1 else 'es'})"
    else:
        cluster = None
        try:
            client = distributed.Client(options.scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise SchedulerUnreachable(f"cannot reach the Dask scheduler at {options.scheduler} ({exc})") from exc
        description = f"{options.scheduler} ({len(client.scheduler_info().get('workers', {}))} workers)"
    link = None
    if has_bokeh or cluster is None:
        try:
            link = client.dashboard_link if "dashboard" in client.scheduler_info().get("services", {}) else None
        except (KeyError, AttributeError):
            link = None
        if cluster is None and link is None:
            note = "the scheduler serves no dashboard"
    return client, cluster, description, link, note


def _describe_failure(unit: dict, exc: BaseException) -> str:
    name = type(exc).__name__
    if name == "KilledWorker":
        return (f"{unit['id']}: the workers running it died (killed or out of memory) every time it was tried; "
                f"raise --retries or the workers' memory")
    return f"{unit['id']}: {name}: {exc}"


def run_batch(paths: list[str], out: str | os.PathLike, settings: BatchSettings | None = None,
              options: BatchOptions | None = None, *, client=None, events: Events = _quiet) -> BatchResult:
    """``kirikomi batch``: run ``settings.steps`` on every asset of ``paths`` into ``out``.

    ``client``: an existing :class:`distributed.Client` to run on (its cluster is left running); otherwise
    one is started as ``options`` say, and closed at the end. ``events`` receives dicts: ``start`` (units,
    cached, scheduler, dashboard, note), ``unit`` (done, total, assets_done, assets_total, elapsed, unit,
    status), ``asset`` (name, status, message) and, before them, ``skipped`` (path, composed_by, reason: a file
    found in a folder that is part of a kirikomi layer's stage, see :func:`~kirikomi_assets.batch.inputs.find_inputs`).

    Raises:
        KirikomiError: the batch cannot start (no assets, bad options, OUT not writable, no scheduler).
    """
    from ..files import check_batch_dir

    settings = settings or BatchSettings()
    options = options or BatchOptions()
    t0 = time.perf_counter()
    started = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    out = Path(os.path.abspath(check_batch_dir(out)))  # before anything is read, written or started
    inputs, skipped = find_inputs(paths, exclude=out)
    if not inputs:
        raise InputError(f"no assets found in {', '.join(map(str, paths))}")
    for item in skipped:  # parts of a layer's stage found in a folder: said, not run (as kirikomi validate says it)
        events({"kind": "skipped", **item})
    if "validate" in settings.steps:
        from ..validate import check_options

        check_options(settings.validation.options())
    fresh = not out.exists()
    _make_store(out)
    with batch_lock(out):
        try:
            return _run_locked(inputs, out, settings, options, client, events, t0, started, skipped)
        except SchedulerUnreachable:
            if fresh:  # the folder this run made holds only its marker and an input cache: no stray OUT is left
                shutil.rmtree(out, ignore_errors=True)  # under the lock: no other batch has taken it meanwhile
            raise


def _run_locked(inputs, out, settings, options, client, events, t0, started, skipped) -> BatchResult:
    cache = DigestCache(out / STORE / "digests.json")
    plan = plan_units(inputs, settings, out, cache)
    cache.save()

    records: dict[str, dict] = {}
    pending: list[dict] = []
    for u in plan["units"]:
        failed = next((records[d] for d in u["deps"] if records.get(d, {}).get("status") in ("error", "skipped")),
                      None)
        rec = cached_record(u) if failed is None and all(d in records for d in u["deps"]) else None
        if failed is not None:
            records[u["id"]] = {"status": "skipped", "message": failed["message"], "unit": u["id"], "kind": u["kind"],
                                "key": u["key"], "seconds": 0.0, "worker": ""}
        elif rec is not None and rec.get("status") == "error":
            records[u["id"]] = {**rec, "unit": u["id"], "kind": u["kind"], "key": u["key"], "seconds": 0.0,
                                "worker": "", "cached": True}
        elif rec is not None:
            records[u["id"]] = {**rec, "status": "cached", "unit": u["id"], "kind": u["kind"], "key": u["key"],
                                "seconds": 0.0, "worker": ""}
        else:
            pending.append(u)
    names_with_work = {u["name"] for u in pending}
    assets_total = len(names_with_work)
    scheduler, own = "none (nothing to run)", None
    if pending:
        with _quiet_when_stopped():  # the cluster's teardown included: its errors come as it closes
            try:
                if client is None:
                    with _interrupts_held():
                        client, own_cluster, scheduler, link, note = start_client(options)
                        own = (client, own_cluster)
                else:
                    scheduler, link, note = f"{client.scheduler.address} (given client)", None, ""
                events({"kind": "start", "units": len(pending), "cached": len(records), "assets": assets_total,
                        "scheduler": scheduler, "dashboard": link, "note": note})
                _run_on_dask(client, plan, pending, records, settings, options, assets_total, events, t0)
            finally:
                if own is not None:
                    own[0].close()
                    if own[1] is not None:
                        own[1].close()
    else:
        events({"kind": "start", "units": 0, "cached": len(records), "assets": 0, "scheduler": scheduler,
                "dashboard": None, "note": ""})
    _remove_stale_staging(out, [i.name for i in inputs])
    report = build_report(plan, records, settings, scheduler=scheduler, seconds=time.perf_counter() - t0,
                          started=started, submitted=len(pending), skipped=skipped)
    write_report(out, report)
    return BatchResult(report=report, exit_code=exit_code(report))


def _run_on_dask(client, plan, pending, records, settings, options, assets_total, events, t0) -> None:
    _, distributed = _dask()
    run = uuid.uuid4().hex[:8]
    # one future for the settings, under a key of its own: scattering the dict itself would store each of its
    # entries under its name ('steps', 'chunk', ...), the same keys every run, so that a previous run's futures,
    # released, could delete a later run's data ("Could not find data: ['steps', ...]", its units lost)
    shared = client.scatter([settings.to_json()], broadcast=True, hash=False)[0]
    # with at least as many assets as workers, an asset's units prefer one worker (assets dealt round them),
    # where its geometry stays loaded; the preference is loose, so an idle worker steals units from a busy one
    # and a dead one's go elsewhere. Fewer assets than workers: their views spread freely over the farm.
    workers = sorted(client.scheduler_info().get("workers", {}))
    names = list(dict.fromkeys(u["name"] for u in pending))
    home = {name: workers[k % len(workers)] for k, name in enumerate(names)} \
        if workers and len(names) >= len(workers) else {}
    futures: dict[str, object] = {}
    for u in pending:
        deps = [futures[d] if d in futures else records[d] for d in u["deps"]]
        where = {"workers": [home[u["name"]]], "allow_other_workers": True} if u["name"] in home else {}
        futures[u["id"]] = client.submit(execute, u, shared, *deps, key=f"{u['kind']}-{run}-{u['id']}",
                                         retries=options.retries, pure=False, **where)
    by_key = {f.key: u for u, f in zip(pending, futures.values(), strict=True)}
    done = assets_done = 0
    for future in distributed.as_completed(list(futures.values())):
        unit = by_key[future.key]
        if future.status == "finished":
            rec = future.result()
        else:
            rec = {"status": "error", "message": _describe_failure(unit, future.exception()), "unit": unit["id"],
                   "kind": unit["kind"], "seconds": 0.0, "worker": ""}
        records[unit["id"]] = rec
        done += 1
        if unit["kind"] == "finish":  # every unit of the asset has a record by now
            assets_done += 1
            asset = next(a for a in plan["assets"] if a["input"]["name"] == unit["name"])
            entry = _entry(asset, [u for u in plan["units"] if u["name"] == unit["name"]], records, settings)
            events({"kind": "asset", "name": unit["name"], "status": entry["status"], "message": entry["message"],
                    "warnings": entry.get("warnings", [])})
        events({"kind": "unit", "done": done, "total": len(pending), "assets_done": assets_done,
                "assets_total": assets_total, "elapsed": time.perf_counter() - t0, "unit": unit["id"],
                "status": rec["status"]})
    for f in futures.values():
        f.release()


# ---------------------------------------------------------------------------------------------------
# plans for farms without Dask
# ---------------------------------------------------------------------------------------------------
def write_plan(paths: list[str], out: str | os.PathLike, plan_path: str | os.PathLike,
               settings: BatchSettings | None = None, command: tuple[str, ...] = ("kirikomi",)) -> dict:
    """``kirikomi batch --plan``: write every unit as a CLI command with its dependencies, as JSON.

    Each unit's ``command`` (``kirikomi batch-unit PLAN UNIT``) runs it on any machine that sees OUT and
    the assets; ``depends_on`` lists the units that must have finished first; the last unit, ``report``,
    writes ``batch.json`` and ``batch.html``. Units that are already done find their outputs and return
    at once. Returns the plan (also written to ``plan_path``).
    """
    from ..files import check_batch_dir, check_output_file, write_text_atomic

    settings = settings or BatchSettings()
    out = Path(os.path.abspath(check_batch_dir(out)))
    inputs, skipped = find_inputs(paths, exclude=out)
    if not inputs:
        raise InputError(f"no assets found in {', '.join(map(str, paths))}")
    plan_file = Path(os.path.abspath(check_output_file(plan_path, [i.asset for i in inputs], what="--plan",
                                                       kind="json")))
    _make_store(out)
    cache = DigestCache(out / STORE / "digests.json")
    graph = plan_units(inputs, settings, out, cache)
    cache.save()
    finishes = [u["id"] for u in graph["units"] if u["kind"] == "finish"]
    tasks = [{"id": u["id"], "kind": u["kind"], "asset": u["name"], "depends_on": u["deps"],
              "command": [*command, "batch-unit", str(plan_file), u["id"]], "unit": u} for u in graph["units"]]
    tasks.append({"id": "report", "kind": "report", "asset": "", "depends_on": finishes,
                  "command": [*command, "batch-unit", str(plan_file), "report"]})
    plan = {"version": 1, "tool": f"kirikomi_assets {__version__}", "out": str(out),
            "exit_codes": "units: 0 recorded (an asset's own error is in its record), 2 a dependency has not "
                          "run, other: retry; report: 0 all ok, 1 findings or errors",
            "settings": settings.to_json(), "assets": graph["assets"], "skipped": skipped, "tasks": tasks}
    write_text_atomic(plan_file, json.dumps(plan, indent=1) + "\n")
    return plan


def run_plan_unit(plan_path: str | os.PathLike, unit_id: str) -> int:
    """``kirikomi batch-unit PLAN UNIT``: run one unit of a plan; returns the exit code (see the plan)."""
    try:
        plan = json.loads(Path(plan_path).read_text())
        tasks = {t["id"]: t for t in plan["tasks"]}
        settings = BatchSettings.from_json(plan["settings"], from_plan=True)
    except KirikomiError as exc:  # a setting refused by name
        raise InputError(f"{plan_path}: {exc}") from exc
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise InputError(f"{plan_path}: not a readable kirikomi batch plan ({type(exc).__name__}: {exc})") from exc
    if unit_id not in tasks:
        raise InputError(f"{plan_path}: no unit '{unit_id}' (units are listed under 'tasks')")
    out = Path(plan["out"])
    units = [t["unit"] for t in plan["tasks"] if "unit" in t]
    _check_plan_out(plan_path, out, units, plan.get("assets") if isinstance(plan.get("assets"), list) else [])
    if unit_id == "report":
        records = {}
        for u in units:
            rec = _load_record(out, u)
            if rec is not None:
                records[u["id"]] = rec
        _remove_stale_staging(out, [a["input"]["name"] for a in plan["assets"]])
        report = build_report({"assets": plan["assets"], "units": units}, records, settings,
                              scheduler="plan " + str(plan_path), seconds=0.0,
                              started=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                              # the units that have run (a record), not the plan's count: one a farm lost shows
                              submitted=len(records), skipped=plan.get("skipped", []))
        write_report(out, report)
        return exit_code(report)
    unit = tasks[unit_id]["unit"]
    _check_unchanged(plan_path, unit)
    deps = []
    for dep in unit["deps"]:
        rec = _load_record(out, tasks[dep]["unit"])
        if rec is None:
            raise InputError(f"unit {unit_id} needs {dep}, which has not run (no record at "
                             f"{record_path(out, unit['name'], dep)})")
        deps.append(rec)
    execute(unit, settings, *deps)
    return 0


def _check_unchanged(plan_path, unit: dict) -> None:
    """Refuse a plan's unit whose asset (or a file it references) changed since the plan was made: its results
    would be stored under the plan's key, the old content's, and served as cached for that content later."""
    from .settings import asset_digest

    planned = unit.get("keys", {}).get("asset")
    if not planned:  # a plan written before the keys held the asset's own
        return
    asset = BatchInput.from_json(unit["input"]).asset
    try:
        now = asset_digest(asset)
    except OSError as exc:
        raise InputError(f"{asset}: cannot be read for unit {unit['id']} ({exc.strerror or exc})") from exc
    if now != planned:
        raise InputError(f"{asset} changed since the plan {plan_path} was made (it or a file it references): unit "
                         f"{unit['id']} would store results under the old content's key; write the plan again "
                         "(kirikomi batch ... --plan), which keeps the units done for the unchanged assets")


def _check_plan_out(plan_path, out: Path, units: list[dict], plan_assets: list[dict]) -> None:
    """A plan's units write only into the batch OUT that ``kirikomi batch --plan`` created and marked."""
    from ..files import BATCH_MARKER

    if not out.is_absolute() or not (out / BATCH_MARKER).is_file():
        raise InputError(f"{plan_path}: its out '{out}' is not a folder kirikomi batch --plan created (no "
                         f"{BATCH_MARKER} there); write the plan again with kirikomi batch --plan")
    from ..naming import file_stem

    def plain(name) -> bool:  # one safe file-name component, as unique_names makes them: never out of OUT
        return isinstance(name, str) and name != "" and file_stem(name) == name

    from .units import RUNNERS

    ids = {u.get("id") for u in units if isinstance(u, dict)}
    for u in units:
        if isinstance(u, dict) and (u.get("kind") not in RUNNERS or not isinstance(u.get("deps"), list)
                                    or any(d not in ids for d in u["deps"])):
            raise InputError(f"{plan_path}: unit {u.get('id')!r} has kind {u.get('kind')!r} and depends on "
                             f"{u.get('deps')!r}: a plan's units are of the kinds {', '.join(sorted(RUNNERS))} and "
                             "depend on units of the plan (as kirikomi batch --plan writes them)")
        if not isinstance(u, dict) or u.get("out") != str(out):
            raise InputError(f"{plan_path}: unit {u.get('id') if isinstance(u, dict) else u!r} writes to "
                             f"{u.get('out') if isinstance(u, dict) else '?'!r}, not the plan's out '{out}'")
        name, unit_id, given = u.get("name"), u.get("id"), u.get("input")
        step = unit_id.split("/", 1)[1] if isinstance(unit_id, str) and "/" in unit_id else None
        if not (plain(name) and plain(step) and unit_id == f"{name}/{step}" and isinstance(given, dict)
                and given.get("name") == name):
            raise InputError(f"{plan_path}: unit {unit_id!r} names its folder {name!r}: a plan's units are named "
                             f"by plain folder names under its out (as kirikomi batch --plan writes them)")
    for a in plan_assets:
        given = a.get("input") if isinstance(a, dict) else None
        if not (isinstance(given, dict) and plain(given.get("name"))):
            raise InputError(f"{plan_path}: an asset of the plan is named "
                             f"{given.get('name') if isinstance(given, dict) else given!r}, not a plain folder name")


def _load_record(out: Path, unit: dict) -> dict | None:
    """A unit's record when it ran for this plan's key (a record of other inputs does not count)."""
    try:
        rec = json.loads(record_path(out, unit["name"], unit["id"]).read_text())
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) and rec.get("key") == unit["key"] else None


__all__ = ["BatchOptions", "BatchResult", "build_report", "exit_code", "plan_units", "run_batch", "run_plan_unit",
           "start_client", "store_dir", "write_plan"]
