"""``kirikomi bench batch``: batch throughput with 1 and 2 workers, and what the scheduler costs per task.

On generated demo variants (seeds 0..N-1) the process step runs as a batch on a LocalCluster of one
worker and one of two, the runs interleaved (1, 2, 2, 1, 1, 2 ...) so machine noise falls on both; the
same assets also run through ``pipeline.process`` in a plain loop in this process, as the baseline
without Dask. Every batch run starts cold: a fresh OUT and empty worker caches. Figures are medians.

Overhead per task is measured two ways: no-op tasks through the same scheduler (what Dask itself costs
per task, round trip), and, for the batch's own units, ``(wall x workers - work) / units``, where
work is the seconds the units report; that second figure also holds the workers' idle time at the end
of a run, so it is an upper bound.
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from pathlib import Path

from ..bench import BenchReport


def _noop(x):
    return x


def _variants(folder: Path, assets: int, faces: int) -> list[str]:
    from ..demo import DemoOptions, generate_demo
    from ..io.gltf import write_glb

    paths = []
    for k in range(assets):
        path = folder / f"variant{k:02d}.glb"
        write_glb(generate_demo(DemoOptions(seed=k, faces=faces, long_hair=k % 2 == 0)), path)
        paths.append(str(path))
    return paths


def bench_batch(assets: int = 6, faces: int = 20000, views: int = 10, size: int = 256, repeat: int = 3,
                noop_tasks: int = 2000, progress=lambda m, i, n: None) -> BenchReport:
    import logging

    from distributed import Client, LocalCluster, wait

    from ..masks import MaskOptions
    from ..pipeline import ProcessOptions, ViewSpec, process
    from ..render.renderer import RenderOptions
    from .runner import run_batch
    from .settings import BatchSettings
    from .units import clear_cache

    step = 360.0 / views
    view_spec = ViewSpec(sweep=(f"yaw=-180:{180 - step:g}:{step:g}",))
    render = RenderOptions(width=size, height=size)
    mask = MaskOptions(size=512)
    options = ProcessOptions(render=render, views=view_spec, mask=mask)  # the batch's and the plain loop's
    settings = BatchSettings(steps=("process",), process=options)
    rows: dict[str, list[dict]] = {"loop": [], "1": [], "2": []}
    load_before = os.getloadavg()[0]  # the machine is shared: the figures mean little without it
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        progress(f"writing {assets} demo variants of {faces} faces", 0, 1)
        paths = _variants(folder, assets, faces)
        clusters = {n: LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                                    silence_logs=logging.ERROR) for n in (1, 2)}
        clients = {n: Client(c) for n, c in clusters.items()}
        try:
            for n, client in clients.items():  # workers import the package on their first unit: not timed
                warm = ProcessOptions(render=RenderOptions(width=32, height=32), views=ViewSpec(names=("front",)),
                                      mask=mask)
                run_batch(paths[:1], folder / f"warm{n}", BatchSettings(process=warm), client=client)
            for r in range(repeat):
                order = (1, 2) if r % 2 == 0 else (2, 1)
                for n in order:
                    progress(f"run {r + 1}/{repeat}: batch on {n} worker(s)", r, repeat)
                    clients[n].run(clear_cache)
                    out = folder / f"out{n}-{r}"
                    t = time.perf_counter()
                    result = run_batch(paths, out, settings, client=clients[n])
                    wall = time.perf_counter() - t
                    units = [u for e in result.report["assets"] for u in e["units"]]
                    work = sum(u["seconds"] for u in units)
                    cpu = sum(u["cpu_seconds"] for u in units)
                    t = time.perf_counter()
                    again = run_batch(paths, out, settings, client=clients[n])
                    rerun = time.perf_counter() - t
                    if again.report["summary"]["cached"] != assets:  # the re-run figure would mean nothing
                        raise RuntimeError(f"re-run did not find every asset done: {again.report['summary']}")
                    rows[str(n)].append({"wall_s": wall, "work_s": work, "cpu_s": cpu, "units": len(units),
                                         "rerun_s": rerun,
                                         "overhead_per_unit_ms": 1000 * (wall * n - work) / len(units)})
                progress(f"run {r + 1}/{repeat}: plain process loop", r, repeat)
                t, cpu = time.perf_counter(), time.process_time()
                for k, p in enumerate(paths):
                    process(p, folder / f"loop{r}" / str(k), options)
                rows["loop"].append({"wall_s": time.perf_counter() - t, "cpu_s": time.process_time() - cpu})
            progress(f"{noop_tasks} no-op tasks", 0, 1)
            noop = []
            for _ in range(3):
                t = time.perf_counter()
                futures = clients[2].map(_noop, range(noop_tasks), pure=False)
                wait(futures)
                noop.append((time.perf_counter() - t) / noop_tasks)
                del futures
        finally:
            for c in (*clients.values(), *clusters.values()):
                c.close()
    load_after = os.getloadavg()[0]
    med = {k: {f: statistics.median(r[f] for r in v) for f in v[0]} for k, v in rows.items()}
    frames = assets * views
    data = {"assets": assets, "views": views, "faces": faces, "size": size, "repeat": repeat, "runs": rows,
            "median": med, "frames": frames,
            "frames_per_s": {k: frames / m["wall_s"] for k, m in med.items()},
            "speedup_2_over_1": med["1"]["wall_s"] / med["2"]["wall_s"],
            "noop_task_ms": 1000 * statistics.median(noop), "noop_tasks": noop_tasks,
            "load_average": [load_before, load_after], "cores": os.cpu_count()}
    lines = [f"kirikomi bench batch: {assets} demo variants x {views} views at {size}^2 ({faces} faces, masks 512^2, "
             f"process step, chunks of 5 views); median of {repeat}, runs interleaved, each cold",
             f"{'run':>22} {'wall s':>8} {'frames/s':>9} {'CPU s':>7} {'frames/CPU s':>13} {'units':>6} "
             f"{'work s':>7} {'ovh/unit ms':>12} {'re-run s':>9}"]
    labels = {"loop": "process loop (no Dask)", "1": "batch, 1 worker", "2": "batch, 2 workers"}
    for k in ("loop", "1", "2"):
        m = med[k]
        extra = (f" {m['units']:>6.0f} {m['work_s']:>7.2f} {m['overhead_per_unit_ms']:>12.1f} {m['rerun_s']:>9.2f}"
                 if k != "loop" else "")
        lines.append(f"{labels[k]:>22} {m['wall_s']:>8.2f} {frames / m['wall_s']:>9.2f} {m['cpu_s']:>7.2f} "
                     f"{frames / m['cpu_s']:>13.2f}{extra}")
    lines.append("CPU s = CPU seconds of the worker processes (of this process for the loop): what the work costs, "
                 "whatever else runs on the machine; work s = wall seconds of the units")
    lines.append(f"2 workers / 1 worker: {data['speedup_2_over_1']:.2f}x; a no-op task through the scheduler "
                 f"(2 workers, {noop_tasks} tasks): {data['noop_task_ms']:.2f} ms; re-run = same inputs again "
                 "(everything cached, no task submitted)")
    lines.append(f"machine: {os.cpu_count()} cores, load average {load_before:.1f} before and {load_after:.1f} after "
                 "(other work on the machine takes cores from the workers)")
    return BenchReport(text="\n".join(lines), data=data)
