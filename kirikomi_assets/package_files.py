"""Where the package's own data files lie (a leaf module: pathlib only).

The schema files (``plugInfo.json``, ``generatedSchema.usda``, the JSON Schemas) live in the repository's
top-level ``schemas/``, where DCC and engine people look for them; an install maps that folder into the package
as ``kirikomi_assets.schemas``. A source checkout imported directly (``python -m kirikomi_assets.cli`` or
``python -c ...`` at its root, where the folder shadows the installed package) has no such sub-package: then the
top-level folder beside it is the one.
"""

from __future__ import annotations

from pathlib import Path


def schema_folder() -> Path:
    """The folder of the schema files: a real folder (USD's plugin registry reads ``plugInfo.json`` from one),
    found from a module's path rather than through ``importlib.resources`` (whose import cost ~8 ms)."""
    try:
        from . import schemas
    except ImportError:  # kirikomi imported from a source checkout: the repository's own schemas/
        return Path(__file__).resolve().parent.parent / "schemas"
    return Path(schemas.__file__).resolve().parent


def read_schema_text(name: str) -> str:
    """The text of the schema file ``name`` (UTF-8)."""
    return (schema_folder() / name).read_text(encoding="utf-8")
