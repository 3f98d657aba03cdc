"""Benchmarks (``kirikomi bench ...``): medians and ratios measured side by side in one run.

Speed is never asserted in tests; these commands print the figures the notes and the README quote.
Measurements are interleaved (view, then visibility alone, then view ...) so machine noise hits both.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .demo import DemoOptions, generate_demo
from .errors import KirikomiError
from .highlight import HighlightParams
from .masks import MaskOptions
from .pipeline import build_setup
from .render.buffers import FrameBuffers
from .render.camera import named_camera
from .render.images import write_png
from .render.renderer import RenderOptions, render_view
from .render.scene import RenderScene


def plot_mark() -> dict:
    """Matplotlib's PNG metadata for a plot: kirikomi's mark (see :func:`kirikomi_assets.files.written_by_kirikomi`),
    so that a re-run may replace the plot and a user's file of the same name is refused."""
    from . import __version__
    from .files import WRITTEN_BY

    return {"Software": f"{WRITTEN_BY} {__version__}"}


@dataclass
class BenchReport:
    text: str
    data: dict


def bench_render(faces: int | tuple[int, ...] = 80000, sizes: tuple[int, ...] = (512, 1024), repeat: int = 7,
                 gl: bool = True, progress=lambda m, i, n: None) -> BenchReport:
    """Median time of a whole view and its parts vs embree primary visibility alone for the same rays, with the
    rasteriser backend, the numpy passes and (when moderngl is installed) an OpenGL peer on llvmpipe, all
    measured interleaved in one run."""
    import dataclasses
    from functools import partial

    from .render.gl_peer import GLPeer, gl_available
    from .render.renderer import compiled_kernels
    from .render.scene import EmbreeVisibility, embree_available

    face_counts = (faces,) if isinstance(faces, int) else tuple(faces)
    kernels = compiled_kernels()
    if kernels is not None:
        kernels.warm_up()  # numba's import and the kernels' loading are start-up costs, not a view's
    gl_note = gl_available() if gl else "GL peer not asked for"
    rows, notes = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for count in face_counts:
            progress(f"building a {count}-face demo character", 0, 1)
            character = generate_demo(DemoOptions(faces=count))
            _, setup = build_setup(character, HighlightParams(), mask_options=MaskOptions(size=1024))
            scene = RenderScene(character, setup)  # shares the BVH the placement check built (visibility_for)
            t0 = time.perf_counter()
            if embree_available():
                EmbreeVisibility(scene.vertices, scene.faces)  # what building one costs: a new one, timed alone
            bvh_time = time.perf_counter() - t0
            raster = RenderScene(character, setup, backend="raster")
            baseline = scene.visibility if embree_available() else None
            if baseline is not None and not isinstance(baseline, EmbreeVisibility):
                baseline = EmbreeVisibility(scene.vertices, scene.faces)
            peer = GLPeer(scene, setup) if not gl_note else None
            camera = named_camera("front", setup.frame, setup.sphere)
            notes.append(f"{scene.face_count} triangles: BVH build {1000 * bvh_time:.0f} ms, once per character")
            for size in sizes:
                options = RenderOptions(width=size, height=size, fused=True)
                numpy_options = dataclasses.replace(options, fused=False)
                fb = FrameBuffers(scene, setup, camera, size, size)
                directions = fb.get("rays")
                origins = np.broadcast_to((camera.eye - scene.offset).astype(np.float32), directions.shape)
                steps = {
                    "view": None,  # render + PNG write, timed below
                    "embree": partial(baseline.first_hits, origins, directions, threads=1) if baseline else None,
                    "raster": partial(render_view, raster, setup, camera, options),
                    "numpy": partial(render_view, scene, setup, camera, numpy_options),
                    "gl": partial(peer.render, camera, size) if peer else None,
                }
                render_view(scene, setup, camera, options)  # warm-up
                for step in steps.values():
                    if step:
                        step()
                samples: dict[str, list[float]] = {k: [] for k in ("view", "render", "visibility", "effects",
                                                                   "composite", "write", "render_cpu",
                                                                   "embree_cpu", *steps)}
                for k in range(repeat):
                    progress(f"{scene.face_count} triangles, {size}x{size}: run {k + 1}/{repeat}", k, repeat)
                    t, cpu = time.perf_counter(), time.process_time()
                    result = render_view(scene, setup, camera, options)
                    samples["render_cpu"].append(time.process_time() - cpu)
                    t_write = time.perf_counter()
                    write_png(Path(tmp) / "view.png", result.color)
                    end = time.perf_counter()
                    samples["view"].append(end - t)
                    samples["render"].append(t_write - t)
                    samples["write"].append(end - t_write)
                    for part in ("visibility", "effects", "composite"):
                        samples[part].append(result.timings[part])
                    for name, step in steps.items():
                        if name != "view" and step:
                            t, cpu = time.perf_counter(), time.process_time()
                            step()
                            samples[name].append(time.perf_counter() - t)
                            if name == "embree":
                                samples["embree_cpu"].append(time.process_time() - cpu)
                med = {k: statistics.median(v) if v else float("nan") for k, v in samples.items()}
                row = {"faces": scene.face_count, "size": size, **{f"{k}_ms": 1000 * v for k, v in med.items()}}
                for name in ("render", "view", "raster", "numpy", "gl"):
                    row[f"ratio_{name}_to_embree"] = med[name] / med["embree"]
                row["ratio_render_to_gl"] = med["render"] / med["gl"]
                row["ratio_render_cpu_to_embree_cpu"] = med["render_cpu"] / med["embree_cpu"]
                rows.append(row)
    header = (f"kirikomi bench render: demo character, front view, 1 ray/pixel, analytic band edge, effects "
              f"{','.join(HighlightParams().effects)}; median of {repeat}, interleaved")
    cols = {"faces": "triangles", "size": "size", "view_ms": "view ms", "render_ms": "render ms",
            "visibility_ms": "visibility", "effects_ms": "effects", "write_ms": "PNG write",
            "embree_ms": "embree alone", "ratio_render_to_embree": "render/embree",
            "ratio_view_to_embree": "view/embree", "ratio_render_cpu_to_embree_cpu": "CPU render/e.",
            "numpy_ms": "numpy passes", "raster_ms": "raster render",
            "ratio_raster_to_embree": "raster/embree", "gl_ms": "GL peer", "ratio_gl_to_embree": "GL/embree",
            "ratio_render_to_gl": "render/GL"}
    lines = [header, " ".join(f"{label:>13}" for label in cols.values())]
    for r in rows:
        lines.append(" ".join(f"{r[c]:>13.2f}" if isinstance(r[c], float) else f"{r[c]:>13}" for c in cols))
    lines.append("render = rays + visibility + the whole composite, in memory (the compiled kernel, row bands on the "
                 "cores); view = render + PNG write; embree alone = the same rays in one embree call on one thread; "
                 "numpy passes = the same view through the generic numpy passes; raster render = the same view with "
                 "the rasteriser backend (where embree is missing); GL peer = the view as a fragment shader on Mesa "
                 "llvmpipe, read back. Visibility/effects split the render's wall time in proportion to their "
                 "thread time. CPU render/e. = the render's CPU time (all threads) over embree alone's: the work "
                 "ratio, which machine load does not skew; render/embree below it is the cores' doing.")
    lines += notes
    if gl_note:
        lines.append(gl_note)
    return BenchReport(text="\n".join(lines), data={"repeat": repeat, "rows": rows, "gl": gl_note or "measured"})


# ---------------------------------------------------------------------------------------------------
# short commands against the imports they cannot avoid
# ---------------------------------------------------------------------------------------------------
def bench_startup(repeat: int = 5, progress=lambda m, i, n: None) -> BenchReport:
    """Wall time of ``kirikomi process`` (the built-in demo) and ``kirikomi validate`` (its layer), each a fresh
    process, against a process that only imports numpy, Pillow and pxr; interleaved, medians and ratios.

    Every process, the baseline too, reads compiled bytecode from one private cache (``PYTHONPYCACHEPREFIX``)
    that the warm-up runs fill, as an installed package has its ``.pyc`` files: a checkout run with
    ``PYTHONDONTWRITEBYTECODE`` would otherwise compile kirikomi's modules on every start (~0.07 s) while
    numpy's and pxr's come precompiled, which measures the checkout, not the tool.
    """
    import os
    import subprocess
    import sys

    def run(cmd: list[str]) -> None:
        done = subprocess.run(cmd, capture_output=True, env=env, text=True)
        if done.returncode != 0:
            lines = (done.stderr or done.stdout or "").strip().splitlines()
            raise KirikomiError(f"bench startup: '{' '.join(cmd[2:]) or cmd[1]}' exited {done.returncode}: "
                                f"{lines[-1] if lines else 'no output'}")

    with tempfile.TemporaryDirectory() as tmp:
        env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
        env["PYTHONPYCACHEPREFIX"] = f"{tmp}/pycache"
        # the processes run small scripts, as the kirikomi entry point runs: a script's folder leads the import path,
        # not the current one ("python -c" at a checkout's root would import its source folder, not the install)
        Path(tmp, "kirikomi_cli.py").write_text("import sys\nfrom kirikomi_assets.cli import main\n"
                                                "sys.exit(main(sys.argv[1:]))\n")
        Path(tmp, "imports.py").write_text("import numpy, PIL.Image, pxr.Usd\n")
        exe = [sys.executable, f"{tmp}/kirikomi_cli.py"]
        commands = {
            "imports": [sys.executable, f"{tmp}/imports.py"],
            "process": [*exe, "process", "-q", "-o", f"{tmp}/out"],
            "validate": [*exe, "validate", "-q", f"{tmp}/out/kirikomi.usda"],
            "validate_glb": [*exe, "validate", "-q", f"{tmp}/demo.glb"],
        }
        run([*exe, "demo", "-o", f"{tmp}/demo.glb"])
        for cmd in commands.values():  # warm the disk caches and the bytecode cache
            run(cmd)
        samples: dict[str, list[float]] = {k: [] for k in commands}
        for k in range(repeat):
            progress(f"run {k + 1}/{repeat}", k, repeat)
            for name, cmd in commands.items():
                t = time.perf_counter()
                run(cmd)
                samples[name].append(time.perf_counter() - t)
    med = {k: statistics.median(v) for k, v in samples.items()}
    lines = [f"kirikomi bench startup: fresh processes, median of {repeat}, interleaved, bytecode cached as installed",
             f"{'command':>35} {'s':>7} {'x imports':>10}"]
    labels = {"imports": "import numpy, PIL.Image, pxr.Usd", "process": "kirikomi process -o OUT (demo)",
              "validate": "kirikomi validate OUT/kirikomi.usda", "validate_glb": "kirikomi validate demo.glb"}
    for name, label in labels.items():
        lines.append(f"{label:>35} {med[name]:>7.3f} {med[name] / med['imports']:>10.2f}")
    return BenchReport(text="\n".join(lines), data={"repeat": repeat, "median_s": med,
                                                     "ratio_to_imports": {k: v / med["imports"]
                                                                          for k, v in med.items()}})


# ---------------------------------------------------------------------------------------------------
# accuracy of band edges
# ---------------------------------------------------------------------------------------------------
ACCURACY_SETTINGS = [(edge, n) for n in (1, 2, 3, 4) for edge in ("hard", "analytic")]


def bench_accuracy(size: int = 256, reference_samples: int = 16, repeat: int = 5, faces: int = 20000,
                   views: tuple[str, ...] = ("front", "diagonal", "face_down"), plot: str | None = None,
                   progress=lambda m, i, n: None) -> BenchReport:
    """Band-edge error of each anti-aliasing setting against a high-sample reference, and its time.

    Error is measured on the band's composited opacity (the ``highlight`` image, which isolates the band
    from the hair's own silhouette aliasing) over *edge pixels*: those the reference covers partially
    (0.001 < coverage < 0.999). The reference is ``reference_samples`` x ``reference_samples`` rays per
    pixel with the hard (thesis) test: a box filter of the exact band.
    """
    character = generate_demo(DemoOptions(faces=faces))
    _, setup = build_setup(character, HighlightParams(), mask_options=MaskOptions(size=1024))
    scene = RenderScene(character, setup)
    cams = [named_camera(v, setup.frame, setup.sphere) for v in views]
    refs = []
    for k, cam in enumerate(cams):
        progress(f"reference {cam.name}: {reference_samples}x{reference_samples} rays per pixel", k, len(cams))
        refs.append(render_view(scene, setup, cam, RenderOptions(width=size, height=size, band_edge="hard",
                                                                 samples=reference_samples)).highlight)
    rows = []
    for k, (edge, samples) in enumerate(ACCURACY_SETTINGS):
        progress(f"setting {edge} x{samples}", k, len(ACCURACY_SETTINGS))
        options = RenderOptions(width=size, height=size, band_edge=edge, samples=samples)
        errors, maxima, times = [], [], []
        for cam, ref in zip(cams, refs, strict=True):
            result = render_view(scene, setup, cam, options)
            edge_px = (ref > 0.001) & (ref < 0.999)
            diff = np.abs(result.highlight - ref)[edge_px]
            errors.append(float(diff.mean()))
            maxima.append(float(diff.max()))
            for _ in range(repeat):
                t = time.perf_counter()
                render_view(scene, setup, cam, options)
                times.append(time.perf_counter() - t)
        rows.append({"setting": f"{edge} x{samples}", "band_edge": edge, "samples": samples,
                     "rays_per_pixel": samples * samples, "mean_edge_error": float(np.mean(errors)),
                     "max_edge_error": float(np.max(maxima)), "ms_per_view": 1000 * statistics.median(times)})
    cheapest = min(r["ms_per_view"] for r in rows)
    for r in rows:
        r["time_ratio"] = r["ms_per_view"] / cheapest
    header = (f"kirikomi bench accuracy: demo {scene.face_count} triangles, {size}x{size}, views "
              f"{', '.join(views)}; reference hard x{reference_samples} ({reference_samples ** 2} rays/pixel); "
              f"error of the band opacity on edge pixels; time median of {repeat} per view")
    lines = [header, f"{'setting':>14} {'rays/px':>8} {'mean err':>9} {'max err':>8} {'ms/view':>8} {'x cheapest':>10}"]
    for r in rows:
        lines.append(f"{r['setting']:>14} {r['rays_per_pixel']:>8} {r['mean_edge_error']:>9.4f} "
                     f"{r['max_edge_error']:>8.3f} {r['ms_per_view']:>8.1f} {r['time_ratio']:>10.2f}")
    data = {"size": size, "reference_samples": reference_samples, "views": list(views), "rows": rows}
    if plot:
        write_accuracy_plot(rows, plot, title=header.split(";")[0])
        lines.append(f"plot: {plot}")
    return BenchReport(text="\n".join(lines), data=data)


def write_accuracy_plot(rows: list[dict], path: str, title: str = "") -> None:
    """Mean edge error against time per view, one line per band-edge mode, points labelled by rays/pixel."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .files import atomic_path

    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=110)
    for edge, style in (("hard", "o-"), ("analytic", "s-")):
        sel = [r for r in rows if r["band_edge"] == edge]
        ax.plot([r["ms_per_view"] for r in sel], [r["mean_edge_error"] for r in sel], style, label=f"{edge} edge")
        for r in sel:
            ax.annotate(f"{r['rays_per_pixel']} rays/px", (r["ms_per_view"], r["mean_edge_error"]),
                        textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_xlabel("time per view (ms, median)")
    ax.set_ylabel("mean abs error of band opacity on edge pixels")
    ax.set_yscale("log")
    ax.grid(True, alpha=0.3)
    ax.legend()
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", metadata=plot_mark())
    plt.close(fig)


# ---------------------------------------------------------------------------------------------------
# bake accuracy against cost
# ---------------------------------------------------------------------------------------------------
def bench_bake(counts=(4, 8, 16, 32, 64), sizes=(256, 512, 1024, 2048), held_out: int = 12, faces: int = 20000,
               image: int = 160, k: int = 3, seed: int = 7, plot: str | None = None,
               progress=lambda m, i, n: None) -> BenchReport:
    """Error of the run-time look-up (k nearest baked views blended) against the exact composite on held-out
    random views, per view count and texture size, with bake time and bytes on disk."""
    import dataclasses
    import io

    from PIL import Image

    from .bake import BakedView, bake_to_dir, bake_view, blend_baked, fibonacci_views, head_direction, lookup_weights
    from .render.images import linear_to_srgb
    from .render.renderer import compiled_kernels

    kernels = compiled_kernels()
    if kernels is not None:
        kernels.warm_up()  # a bake of many views runs compiled: measure that, without numba's start-up
    character = generate_demo(DemoOptions(faces=faces))
    _, setup = build_setup(character, HighlightParams(), mask_options=MaskOptions(size=1024))
    scene = RenderScene(character, setup)
    rng = np.random.default_rng(seed)
    tests = [BakedView(f"held{i}", float(rng.uniform(-180, 180)), float(rng.uniform(-40, 40)), 6.76, 30.0)
             for i in range(held_out)]
    options = RenderOptions(width=image, height=image, band_edge="hard")
    refs = []
    for v in tests:
        cam = v.camera(setup.frame, setup.sphere)
        refs.append((cam, render_view(scene, setup, cam, options)))
    mask_file = setup.hair[0].mask_file
    rows = []
    total = len(sizes) * len(counts)
    setup_times, files_ms = {}, {}
    for si, size in enumerate(sizes):
        surfaces: dict = {}
        # the UV rasterisation, mask resampling and dilation map are per layout, not per view: paid once
        t0 = time.perf_counter()
        bake_view(character, setup, tests[0].camera(setup.frame, setup.sphere), size, surfaces)
        setup_times[size] = time.perf_counter() - t0
        for ci, n in enumerate(counts):
            progress(f"{n} views at {size}^2", si * len(counts) + ci, total)
            views = fibonacci_views(n, 6.76, 30.0)
            t0 = time.perf_counter()
            textures = [bake_view(character, setup, v.camera(setup.frame, setup.sphere), size, surfaces)[mask_file]
                        for v in views]
            bake_s = time.perf_counter() - t0
            sample = textures[: min(4, n)]
            nbytes = []
            for tex in sample:
                buf = io.BytesIO()
                rgba = np.concatenate([linear_to_srgb(tex[..., :3]), tex[..., 3:]], axis=-1)
                Image.fromarray(np.round(rgba * 255).astype(np.uint8), mode="RGBA").save(buf, format="PNG",
                                                                                           compress_level=6)
                nbytes.append(buf.tell())
            errors, p95s, ious = [], [], []
            for cam, ref in refs:
                weights = lookup_weights(views, head_direction(setup.frame, setup.sphere, cam.eye), k=k)
                blended = blend_baked(textures, weights)
                s2 = dataclasses.replace(setup, params=dataclasses.replace(setup.params, effects=("base", "baked")),
                                         hair=[dataclasses.replace(h, baked=blended) for h in setup.hair])
                got = render_view(scene, s2, cam, options)
                hair = ref.hair > 0
                diff = np.abs(ref.highlight - got.highlight)[hair] / max(setup.params.opacity, 1e-6)
                errors.append(float(diff.mean()))
                p95s.append(float(np.percentile(diff, 95)))
                a, b = ref.highlight > 0.4 * setup.params.opacity, got.highlight > 0.4 * setup.params.opacity
                ious.append(float((a & b).sum() / max((a | b).sum(), 1)))
            rows.append({"views": n, "size": size, "mean_error": float(np.mean(errors)),
                         "p95_error": float(np.mean(p95s)), "band_iou": float(np.mean(ious)), "bake_s": bake_s,
                         "mbytes": float(np.mean(nbytes)) * n / 1e6})
        # the whole per-view step of `kirikomi bake` (band, dilation, input hash, PNG, index), layout excluded:
        # N views minus one view, over N - 1
        views = fibonacci_views(max(counts), 6.76, 30.0)
        if len(views) > 1:
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                bake_to_dir(character, setup, views[:1], size, Path(tmp) / "one")
                one = time.perf_counter() - t0
                t0 = time.perf_counter()
                bake_to_dir(character, setup, views, size, Path(tmp) / "all")
                files_ms[size] = 1000 * (time.perf_counter() - t0 - one) / (len(views) - 1)
    header = (f"kirikomi bench bake: demo {scene.face_count} triangles; {held_out} held-out random views (yaw any, "
              f"pitch -40..40) at {image}^2; look-up = {k} nearest of a Fibonacci view set, inverse-angle weights; "
              "errors of the band opacity over hair pixels; bytes = PNG (mean of up to 4 textures x views); "
              "bake s excludes the once-per-layout UV rasterisation: "
              + ", ".join(f"{sz}^2 {t:.2f} s" for sz, t in setup_times.items())
              + "; with files (band, dilation, input hash, PNG, index; layout excluded): "
              + ", ".join(f"{sz}^2 {t:.1f} ms/view" for sz, t in files_ms.items()))
    lines = [header, f"{'views':>6} {'size':>6} {'mean err':>9} {'p95 err':>8} {'band IoU':>9} {'bake s':>8} "
                     f"{'MB':>8}"]
    for r in rows:
        lines.append(f"{r['views']:>6} {r['size']:>6} {r['mean_error']:>9.4f} {r['p95_error']:>8.3f} "
                     f"{r['band_iou']:>9.3f} {r['bake_s']:>8.2f} {r['mbytes']:>8.2f}")
    if plot:
        write_bake_plot(rows, plot, header.split(";")[0])
        lines.append(f"plot: {plot}")
    return BenchReport(text="\n".join(lines), data={"rows": rows, "held_out": held_out, "k": k,
                                                     "layout_setup_s": setup_times, "files_ms_per_view": files_ms})


def write_bake_plot(rows: list[dict], path: str, title: str = "") -> None:
    """Mean error against bake time, one curve per texture size, points labelled by view count."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .files import atomic_path

    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=110)
    for size in sorted({r["size"] for r in rows}):
        sel = sorted((r for r in rows if r["size"] == size), key=lambda r: r["views"])
        ax.plot([r["bake_s"] for r in sel], [r["mean_error"] for r in sel], "o-", label=f"{size}^2")
        for r in sel:
            ax.annotate(str(r["views"]), (r["bake_s"], r["mean_error"]), textcoords="offset points", xytext=(3, 3),
                        fontsize=7)
    ax.set_xscale("log")
    ax.set_xlabel("bake time for the whole view set (s)")
    ax.set_ylabel("mean abs error of the band on hair pixels")
    ax.grid(True, alpha=0.3)
    ax.legend(title="texture size")
    ax.set_title(title + " (labels: baked views)", fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", metadata=plot_mark())
    plt.close(fig)
