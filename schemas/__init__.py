"""Schema files (USD API schema, JSON Schemas) shipped inside the package.

``FOLDER`` is where they lie: a real folder (USD's plugin registry reads ``plugInfo.json`` from one), found
from this module's own path rather than through ``importlib.resources``, whose import (with ``tempfile``) cost a
short command ~8 ms for a path it already had.
"""

from pathlib import Path

FOLDER = Path(__file__).resolve().parent


def read_text(name: str) -> str:
    """The text of the schema file ``name`` (UTF-8)."""
    return (FOLDER / name).read_text(encoding="utf-8")
