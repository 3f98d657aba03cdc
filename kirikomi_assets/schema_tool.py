"""Regenerate ``schemas/generatedSchema.usda`` and ``schemas/plugInfo.json`` from ``schema.usda``.

Run ``python -m kirikomi_assets.schema_tool`` after editing ``schemas/schema.usda``. It runs the
``usdGenSchema`` that ships with usd-core (it needs ``jinja2``) in codeless mode and fills in the
plugInfo paths so the folder registers as-is with ``Plug.Registry().RegisterPlugins``.
"""

from __future__ import annotations

import json
import runpy
import sys
from pathlib import Path

SCHEMA_DIR = Path(__file__).resolve().parent.parent / "schemas"


def regenerate(schema_dir: Path = SCHEMA_DIR) -> None:
    import pxr.Usd

    gen = Path(pxr.Usd.__file__).parent / "usdGenSchema.py"
    argv = sys.argv
    try:
        sys.argv = [str(gen), "-q", str(schema_dir / "schema.usda"), str(schema_dir)]
        runpy.run_path(str(gen), run_name="__main__")
    except SystemExit as exc:
        if exc.code not in (0, None):
            raise
    finally:
        sys.argv = argv
    info_path = schema_dir / "plugInfo.json"
    lines = [ln for ln in info_path.read_text().splitlines() if not ln.lstrip().startswith("#")]
    info = json.loads("\n".join(lines))
    for plugin in info["Plugins"]:
        plugin.update({"LibraryPath": "", "ResourcePath": ".", "Root": "."})
    info_path.write_text(json.dumps(info, indent=4, sort_keys=True) + "\n")


if __name__ == "__main__":
    regenerate()
