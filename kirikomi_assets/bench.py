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
from .highlight import HighlightParams
from .masks import MaskOptions
from .pipeline import build_setup
from .render.buffers import FrameBuffers
from .render.camera import named_camera
from .render.images import write_png
from .render.renderer import RenderOptions, render_view
from .render.scene import RenderScene


@dataclass
class BenchReport:
    text: str
    data: dict


def bench_render(faces: int = 80000, sizes: tuple[int, ...] = (512, 1024), repeat: int = 7,
                 progress=lambda m, i, n: None) -> BenchReport:
    """Median time of a whole view and its parts vs embree primary visibility alone for the same rays."""
    progress(f"building a {faces}-face demo character", 0, 1)
    character = generate_demo(DemoOptions(faces=faces))
    _, setup = build_setup(character, HighlightParams(), mask_options=MaskOptions(size=1024))
    t0 = time.perf_counter()
    scene = RenderScene(character, setup)
    bvh_time = time.perf_counter() - t0
    camera = named_camera("front", setup.frame, setup.sphere)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for size in sizes:
            options = RenderOptions(width=size, height=size)
            fb = FrameBuffers(scene, setup, camera, size, size)
            directions = fb.get("rays")
            origins = np.broadcast_to((camera.eye - scene.offset).astype(np.float32), directions.shape)
            render_view(scene, setup, camera, options)  # warm-up
            scene.visibility.first_hits(origins, directions)
            samples: dict[str, list[float]] = {k: [] for k in
                                               ("view", "render", "visibility", "effects", "composite", "write",
                                                "embree")}
            for k in range(repeat):
                progress(f"{size}x{size}: run {k + 1}/{repeat}", k, repeat)
                t = time.perf_counter()
                result = render_view(scene, setup, camera, options)
                t_write = time.perf_counter()
                write_png(Path(tmp) / "view.png", result.color)
                end = time.perf_counter()
                samples["view"].append(end - t)
                samples["render"].append(t_write - t)
                samples["write"].append(end - t_write)
                for part in ("visibility", "effects", "composite"):
                    samples[part].append(result.timings[part])
                t = time.perf_counter()
                scene.visibility.first_hits(origins, directions)
                samples["embree"].append(time.perf_counter() - t)
            med = {k: statistics.median(v) for k, v in samples.items()}
            rows.append({"size": size, **{f"{k}_ms": 1000 * v for k, v in med.items()},
                         "ratio_render_to_embree": med["render"] / med["embree"],
                         "ratio_view_to_embree": med["view"] / med["embree"]})
    header = (f"kirikomi bench render: demo character {scene.face_count} triangles, front view, 1 ray/pixel, "
              f"analytic band edge, effects {','.join(setup.params.effects)}; median of {repeat} "
              f"(BVH build {1000 * bvh_time:.0f} ms, once per character)")
    cols = {"size": "size", "view_ms": "view ms", "render_ms": "render ms", "visibility_ms": "visibility",
            "effects_ms": "effects", "composite_ms": "composite", "write_ms": "PNG write", "embree_ms": "embree alone",
            "ratio_render_to_embree": "render/embree", "ratio_view_to_embree": "view/embree"}
    lines = [header, "  ".join(f"{label:>13}" for label in cols.values())]
    for r in rows:
        lines.append("  ".join(f"{r[c]:>13.2f}" if isinstance(r[c], float) else f"{r[c]:>13}" for c in cols))
    lines.append("render = rays + visibility + G-buffer + sphere + band + mask + composite (in memory); "
                 "view = render + PNG write; embree alone = the same rays through embree, interleaved.")
    return BenchReport(text="\n".join(lines), data={"faces": scene.face_count, "repeat": repeat, "rows": rows})
