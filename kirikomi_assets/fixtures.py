"""Generators of the small test fixtures committed in ``fixtures/``.

Run ``python -m kirikomi_assets.fixtures fixtures`` to regenerate them; the output is deterministic,
and a test checks that the committed files match what this module writes.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from .demo import DemoOptions, generate_demo
from .files import write_bytes_atomic, write_text_atomic
from .io.gltf import write_glb
from .io.usd import write_usd_geometry

SMALL = DemoOptions(seed=1, faces=4000)


def collapsed_uv_character():
    """The small demo whose hair UVs all sit at one point (flat-colour exports do this)."""
    character = generate_demo(SMALL)
    hair = character.part("Hair")
    hair.uvs = np.full_like(hair.uvs, 0.5)
    return character


def write_fixtures(out: str | Path) -> list[Path]:
    out = Path(out)
    written = [write_glb(generate_demo(SMALL), out / "demo_small.glb"),
               write_usd_geometry(generate_demo(SMALL), out / "demo_small.usda"),
               write_glb(collapsed_uv_character(), out / "demo_collapsed_uv.glb")]
    written.append(write_text_atomic(out / "bad" / "not_a_model.glb", "this is a text file renamed to .glb\n"))
    good = (out / "demo_small.glb").read_bytes()
    written.append(write_bytes_atomic(out / "bad" / "truncated.glb", good[:200]))
    written.append(write_text_atomic(out / "params" / "good.json", json.dumps(
        {"width": 0.25, "h": 0.4, "color": "#cfe0ff", "opacity": 0.9, "width_mode": "mirrored"}, indent=2) + "\n"))
    written.append(write_text_atomic(out / "params" / "bad_width.json", json.dumps({"width": -0.1}) + "\n"))
    written.append(write_text_atomic(out / "params" / "bad_limits.json",
                                     json.dumps({"upper_limit": 0.1, "lower_limit": 0.5}) + "\n"))
    return written


if __name__ == "__main__":
    for path in write_fixtures(sys.argv[1] if len(sys.argv) > 1 else "fixtures"):
        print(path)
