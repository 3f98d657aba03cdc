"""``kirikomi bench studio``: the page's milliseconds per frame (headless Chromium, WebGL2 on SwiftShader) next
to the reference renderer's time for the same view, medians, measured interleaved in one run."""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from ..bench import BenchReport
from ..demo import DemoOptions, generate_demo
from ..io.gltf import write_glb
from ..render.camera import named_camera
from ..render.images import to_rgb8
from ..render.renderer import RenderOptions, render_view
from ..render.scene import RenderScene
from . import browser
from .server import StudioServer
from .session import StudioOptions, StudioSession


def probe_pixels(rgb8: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels showing the pure-green probe band (colour 0,1,0, opacity 1) in an (H, W, 3) uint8 sRGB
    image; edge pixels mostly covered by the band count, the anti-aliased fringe does not."""
    return (rgb8[..., 1] > 216) & (rgb8[..., 0] < 96) & (rgb8[..., 2] < 96)


def band_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two (H, W) bool masks (1 when both are empty)."""
    union = int((a | b).sum())
    return 1.0 if union == 0 else int((a & b).sum()) / union


def bench_studio(faces: int = 80000, sizes: tuple[int, ...] = (512, 1024), repeat: int = 7,
                 progress=lambda m, i, n: None) -> BenchReport:
    """Median ms per page frame (draw + GPU finish) vs one reference-renderer view, the demo's front view."""
    progress(f"building a {faces}-face demo character", 0, 1)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        asset = write_glb(generate_demo(DemoOptions(faces=faces)), Path(tmp) / "demo.glb")
        session = StudioSession(asset, StudioOptions(out_dir=Path(tmp) / "tuned"))
        setup = session.settings_setup({"params": {"color": [0.0, 1.0, 0.0], "opacity": 1.0}})
        scene = RenderScene(session.character, setup)
        camera = named_camera("front", setup.frame, setup.sphere)
        try:
            with StudioServer(session) as server, browser.browser_context(1200, 1200) as context:
                for size in sizes:
                    page = context.new_page()
                    page.set_viewport_size({"width": size + 64, "height": size + 64})
                    t = time.perf_counter()
                    page.goto(f"{server.url}&ui=0&size={size}&view=front&set=color=0,1,0&set=opacity=1")
                    browser.wait_ready(page)
                    load = time.perf_counter() - t
                    # the renderer's steady state: its compiled kernel (a long session loads it anyway)
                    options = RenderOptions(width=size, height=size, fused=True)
                    cpu = render_view(scene, setup, camera, options)  # warm-up both
                    page.evaluate("() => window.kirikomi.frameMs()")
                    gpu_ms, cpu_ms = [], []
                    for k in range(repeat):
                        progress(f"{size}x{size}: run {k + 1}/{repeat}", k, repeat)
                        gpu_ms.append(float(page.evaluate("() => window.kirikomi.frameMs()")))
                        t = time.perf_counter()
                        cpu = render_view(scene, setup, camera, options)
                        cpu_ms.append(1000 * (time.perf_counter() - t))
                    iou = band_iou(probe_pixels(browser.canvas_pixels(page)), probe_pixels(to_rgb8(cpu.color)))
                    page.close()
                    g, c = statistics.median(gpu_ms), statistics.median(cpu_ms)
                    rows.append({"size": size, "page_ms": g, "cpu_ms": c, "ratio_cpu_to_page": c / g,
                                 "page_load_s": load, "band_iou": iou})
        finally:
            session.close()
    header = (f"kirikomi bench studio: demo character {scene.face_count} triangles, front view, page = headless "
              f"Chromium WebGL2 on SwiftShader (draw + GPU finish), CPU = the reference renderer in memory (compiled "
              f"kernel); median of {repeat}, interleaved")
    cols = {"size": "size", "page_ms": "page ms/frame", "cpu_ms": "CPU ms/view", "ratio_cpu_to_page": "CPU/page",
            "page_load_s": "page load s", "band_iou": "band IoU"}
    lines = [header, "  ".join(f"{label:>14}" for label in cols.values())]
    for r in rows:
        lines.append("  ".join(f"{r[c]:>14.3f}" if isinstance(r[c], float) else f"{r[c]:>14}" for c in cols))
    return BenchReport(text="\n".join(lines), data={"faces": scene.face_count, "repeat": repeat, "rows": rows})
