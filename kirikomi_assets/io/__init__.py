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
    from .resources import read_head

    head = read_head(path, 512)  # a regular file: a FIFO or a device is refused before it is opened
    if not head:
        raise InputError(f"{path}: the file is empty")
    # the content decides: a .glb renamed to .usda is still read as glTF. kirikomi's own loaders are asked
    # first, so the formats they read cost no scan of other packages' plugins
    builtin = plugins.builtin_names("loaders")
    for name in builtin:
        if plugins.load("loaders", name).identify(head, path):
            return name
    for name in plugins.names("loaders"):
        if name not in builtin and plugins.load("loaders", name).identify(head, path):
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


def input_files(path: str | os.PathLike) -> list[str]:
    """Every file that reading ``path`` reads: the asset itself, a glTF's external buffers and images, a USD
    stage's layers and the assets its attributes name (textures, masks). Outputs must never replace any."""
    path = Path(path)
    files = [str(path)]
    name = identify(path)
    if name == "usd":
        from pxr import Tf, UsdUtils

        from ..errors import InputError
        from .resources import package_file
        from .usd import composed_layer_files, tf_message

        composed_layer_files(path)  # a FIFO or device named as a layer would hang USD: refused first
        try:
            layers, assets, _ = UsdUtils.ComputeAllDependencies(str(path))
        except Tf.ErrorException as exc:  # a value USD unpacks only now (a corrupt crate value)
            raise InputError(f"{path}: USD cannot list the files it composes ({tf_message(exc)})") from exc
        files += [package_file(layer.realPath) for layer in layers if layer.realPath]
        files += [package_file(asset) for asset in assets]
    elif name == "gltf":
        from .gltf import GltfDocument
        from .resources import relative_path

        doc = GltfDocument.read(path).doc
        for kind in ("buffers", "images"):
            for k, item in enumerate(doc.get(kind) or []):
                uri = item.get("uri") if isinstance(item, dict) else None
                if isinstance(uri, str) and not uri.startswith("data:"):
                    files.append(str(path.parent / relative_path(uri, f"{path}: {kind}[{k}].uri")))
    return files
