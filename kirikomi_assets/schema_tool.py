"""Regenerate the schema files in ``schemas/`` from the package's one parameter table.

``python -m kirikomi_assets.schema_tool`` rewrites

* ``kirikomi_params.schema.json`` (parameter files) and the ``parameters`` object of
  ``KIRIKOMI_hair_highlight.schema.json`` (the glTF extension) from :data:`~kirikomi_assets.parameters.PARAMETERS`;
* the band-parameter block of ``schema.usda`` (between its BEGIN/END comments), then
  ``generatedSchema.usda`` and ``plugInfo.json`` with the ``usdGenSchema`` that ships with usd-core, in
  codeless mode, with the plugInfo paths filled in so the folder registers as-is with
  ``Plug.Registry().RegisterPlugins``. usdGenSchema imports jinja2: ``pip install 'kirikomi-assets[schema]'``.

``--check`` writes nothing and exits 1 when a committed file differs from what the table gives (the
test suite runs the same comparison).
"""

from __future__ import annotations

import json
import runpy
import sys
from pathlib import Path

from .errors import DependencyError
from .parameters import extension_parameters_schema, params_file_schema, usd_schema_attributes

SCHEMA_DIR = Path(__file__).resolve().parent.parent / "schemas"
BEGIN = "    # BEGIN band parameters"
END = "    # END band parameters"


def _json_text(data: dict) -> str:
    return json.dumps(data, indent=2, ensure_ascii=False) + "\n"


def expected_texts(schema_dir: Path = SCHEMA_DIR) -> dict[Path, str]:
    """What the table-derived schema files should hold: path -> text."""
    ext_path = schema_dir / "KIRIKOMI_hair_highlight.schema.json"
    ext = json.loads(ext_path.read_text())
    ext["properties"]["parameters"] = extension_parameters_schema()
    usda_path = schema_dir / "schema.usda"
    usda = usda_path.read_text()
    a, b = usda.index(BEGIN), usda.index(END)
    head = usda[a:].split("\n", 1)[0]
    usda = usda[:a] + head + "\n" + usd_schema_attributes() + "\n" + usda[b:]
    return {schema_dir / "kirikomi_params.schema.json": _json_text(params_file_schema()), ext_path: _json_text(ext),
            usda_path: usda}


def stale_files(schema_dir: Path = SCHEMA_DIR) -> list[Path]:
    """Committed schema files that differ from what the parameter table gives."""
    return [p for p, text in expected_texts(schema_dir).items() if not p.is_file() or p.read_text() != text]


def run_usd_gen_schema(schema_dir: Path = SCHEMA_DIR) -> None:
    """``usdGenSchema`` (codeless) on ``schema.usda``, then plugInfo paths relative to the folder."""
    try:
        import jinja2  # noqa: F401  (usdGenSchema imports it)
    except ImportError as exc:
        raise DependencyError("regenerating generatedSchema.usda runs usd-core's usdGenSchema, which needs jinja2: "
                              "pip install 'kirikomi-assets[schema]'") from exc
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


def regenerate(schema_dir: Path = SCHEMA_DIR) -> list[Path]:
    """Write every table-derived file, then regenerate the USD schema; returns the files rewritten."""
    changed = []
    for path, text in expected_texts(schema_dir).items():
        if not path.is_file() or path.read_text() != text:
            path.write_text(text)
            changed.append(path)
    run_usd_gen_schema(schema_dir)
    return changed


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if "--check" in args:
        stale = stale_files()
        for p in stale:
            print(f"{p} is out of date with kirikomi_assets/parameters.py; run python -m kirikomi_assets.schema_tool")
        return 1 if stale else 0
    try:
        changed = regenerate()
    except DependencyError as exc:
        print(f"schema_tool: error: {exc}", file=sys.stderr)
        return 2
    print("rewrote " + (", ".join(str(p) for p in changed) if changed else "nothing (already up to date)")
          + "; regenerated generatedSchema.usda and plugInfo.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
