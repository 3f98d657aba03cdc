"""Entry-point registry for loaders, detectors, effects and validation rules.

Plugin metadata (the entry point's name) is readable without importing the plugin; a plugin is
imported on first use. Studio packages add their own by declaring entry points in these groups;
a script (or a test) can also :func:`register` an object in-process, which takes precedence.

kirikomi's own plugins are also listed here (:data:`BUILTIN`, the same table as ``pyproject.toml``'s
entry points, which a test keeps equal): loading one by name needs no scan of the installed packages'
metadata, which costs a short command ~30 ms (``importlib.metadata`` and one pass per group). Their names
are kirikomi's: an entry point of another package under a built-in name is ignored.
"""

from __future__ import annotations

from functools import cache
from typing import Any

from .errors import ParameterError

GROUPS = {
    "loaders": "kirikomi_assets.loaders",
    "detectors": "kirikomi_assets.detectors",
    "effects": "kirikomi_assets.effects",
    "rules": "kirikomi_assets.rules",
}

#: kirikomi's own plugins, kind -> name -> "module:attribute" (as in pyproject.toml's entry points)
BUILTIN: dict[str, dict[str, str]] = {
    "loaders": {"gltf": "kirikomi_assets.io.gltf:GltfLoader", "usd": "kirikomi_assets.io.usd:UsdLoader"},
    "detectors": {"names": "kirikomi_assets.fit:NameDetector"},
    "effects": {"base": "kirikomi_assets.render.effects:BaseShading",
                "highlight": "kirikomi_assets.render.effects:KirikomiHighlight",
                "mask": "kirikomi_assets.render.effects:HairMask",
                "baked": "kirikomi_assets.render.effects:BakedBand"},
    "rules": {"band-visible-front-back": "kirikomi_assets.rules:BandVisibleFrontBack",
              "side-shorter-than-front": "kirikomi_assets.rules:SideShorterThanFront",
              "arcs-flip-with-pitch": "kirikomi_assets.rules:ArcsFlipWithPitch",
              "position-within-limits": "kirikomi_assets.rules:PositionWithinLimits",
              "band-on-hair-and-mask": "kirikomi_assets.rules:BandOnHairAndMask",
              "edges-smooth": "kirikomi_assets.rules:EdgesSmooth",
              "smooth-across-views": "kirikomi_assets.rules:SmoothAcrossViews",
              "setup-sane": "kirikomi_assets.rules:SetupSane",
              "band-contrast": "kirikomi_assets.rules:BandShowsOverHair"},
}


_REGISTERED: dict[str, dict[str, Any]] = {kind: {} for kind in GROUPS}


def register(kind: str, name: str, obj: Any) -> None:
    """Add a plugin in this process, without an entry point; under a name that is taken (a built-in's, an
    entry point's) it replaces that plugin. A new name adds a plugin: a registered loader is asked after the
    built-in ones, whatever its name."""
    _REGISTERED[kind][name] = obj
    load.cache_clear()


def registered() -> dict[str, dict[str, Any]]:
    """What :func:`register` added in this process, for worker processes to :func:`install` (a snapshot)."""
    return {kind: dict(plugins) for kind, plugins in _REGISTERED.items()}


def install(snapshot: dict[str, dict[str, Any]]) -> None:
    """Register a :func:`registered` snapshot (a worker process's initializer)."""
    for kind, plugins in snapshot.items():
        for name, obj in plugins.items():
            register(kind, name, obj)


def unregister(kind: str, name: str) -> None:
    _REGISTERED[kind].pop(name, None)
    load.cache_clear()


class InstalledEntryPoint:
    """One ``name = module:attribute`` line of an installed package's ``entry_points.txt``."""

    def __init__(self, name: str, value: str):
        self.name, self.value = name, value

    def load(self) -> Any:
        from importlib import import_module

        module, _, attributes = self.value.partition("[")[0].strip().partition(":")
        obj = import_module(module.strip())
        for attribute in filter(None, attributes.strip().split(".")):
            obj = getattr(obj, attribute)
        return obj


def _normalized(distribution: str) -> str:
    import re

    return re.sub(r"[-_.]+", "_", distribution).lower()


def installed_entry_points(group: str) -> list[InstalledEntryPoint] | None:
    """The entry points of ``group`` that the packages installed on ``sys.path`` declare, read from their
    ``*.dist-info`` and ``*.egg-info`` folders as ``importlib.metadata`` finds them (the first folder of a
    distribution on ``sys.path`` wins), or None where a ``sys.path`` entry is not a folder (a zip: then only
    ``importlib.metadata`` reads them). ``importlib.metadata`` itself costs ~25 ms to import (its email and
    zip support) on every command that lists plugins; this reads a few small files, once per process."""
    groups = _installed_groups()
    return None if groups is None else groups.get(group, [])


@cache
def _installed_groups() -> dict[str, list[InstalledEntryPoint]] | None:
    import os
    import sys

    groups: dict[str, list[InstalledEntryPoint]] = {}
    seen: set[str] = set()
    for entry in sys.path:
        folder = entry or "."
        if os.path.isfile(folder):
            return None
        try:
            names = sorted(os.listdir(folder))
        except OSError:  # a missing or unreadable folder holds no distribution
            continue
        for name in names:
            stem, dot, suffix = name.rpartition(".")
            if suffix not in ("dist-info", "egg-info") or not dot:
                continue
            distribution = _normalized(stem.split("-")[0])
            if distribution in seen:
                continue
            seen.add(distribution)
            try:
                with open(os.path.join(folder, name, "entry_points.txt"), encoding="utf-8") as file:
                    text = file.read()
            except (OSError, UnicodeDecodeError):  # no entry points (or an egg-info file): nothing declared
                continue
            section = None
            for line in text.splitlines():
                line = line.strip()
                if not line or line[0] in "#;":
                    continue
                if line.startswith("[") and line.endswith("]"):
                    section = groups.setdefault(line[1:-1].strip(), [])
                elif section is not None and "=" in line:
                    key, value = line.split("=", 1)
                    section.append(InstalledEntryPoint(key.strip(), value.strip()))
    return groups


@cache
def _entry_points(kind: str) -> dict[str, Any]:
    """Other packages' entry points of one kind (the scan of installed metadata, once per process)."""
    points = installed_entry_points(GROUPS[kind])
    if points is None:
        from importlib.metadata import entry_points

        points = list(entry_points(group=GROUPS[kind]))
    return {ep.name: ep for ep in points if ep.name not in BUILTIN[kind]}


def names(kind: str) -> list[str]:
    """Names of the plugins of one kind (built-in, installed and registered), without importing them."""
    return sorted(set(BUILTIN[kind]) | set(_entry_points(kind)) | set(_REGISTERED[kind]))


def builtin_names(kind: str) -> list[str]:
    """kirikomi's own plugins of one kind, in :data:`BUILTIN` order (no metadata scan)."""
    return list(BUILTIN[kind])


@cache
def load(kind: str, name: str) -> Any:
    """The plugin object registered under ``name`` (imported on first use)."""
    if name in _REGISTERED[kind]:
        return _REGISTERED[kind][name]
    if name in BUILTIN[kind]:
        from importlib import import_module

        module, attribute = BUILTIN[kind][name].split(":")
        return getattr(import_module(module), attribute)
    eps = _entry_points(kind)
    if name not in eps:
        raise ParameterError(f"unknown {kind[:-1]} '{name}'; known: {', '.join(names(kind))}")
    return eps[name].load()


def load_all(kind: str) -> dict[str, Any]:
    return {name: load(kind, name) for name in names(kind)}
