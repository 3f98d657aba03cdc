"""Readers and writers per format, chosen by the file's content (not only its extension)."""

from __future__ import annotations

import os
from pathlib import Path

from .. import plugins
from ..character import Character
from ..errors import InputError


def asset_suffixes() -> tuple[str, ...]:
    """Every file suffix a registered loader reads (third-party loader plugins included), lower case."""
    return tuple(sorted({ext.lower() for loader in plugins.load_all("loaders").values() for ext in loader.extensions}))


def identify(path: str | os.PathLike) -> str:
    """Name of the loader plugin that reads ``path``, judged by its first bytes.

    Raises:
        InputError: the file is missing, unreadable, or no loader recognises its content.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if not path.is_file():
        raise InputError(f"{path}: not a file")
    try:
        with path.open("rb") as fh:
            head = fh.read(512)
    except OSError as exc:
        raise InputError(f"{path}: cannot be read ({exc.strerror})") from exc
    if not head:
        raise InputError(f"{path}: the file is empty")
    for name, loader in plugins.load_all("loaders").items():
        # the content decides: a .glb renamed to .usda is still read as glTF
        if loader.identify(head, path):
            return name
    raise InputError(f"{path}: content is not a format kirikomi reads ({', '.join(asset_suffixes())}); "
                     f"a file of another kind renamed?")


def load(path: str | os.PathLike, time: float | None = None) -> Character:
    """Load any supported character asset into a :class:`Character`.

    Args:
        time: seconds into the asset's animation to pose it at (None: the rest pose / default time).
    """
    from ..character import check_geometry

    name = identify(path)
    loader = plugins.load("loaders", name)
    character = loader.load(Path(path)) if time is None else loader.load(Path(path), time=time)
    return check_geometry(character)
