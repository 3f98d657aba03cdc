"""Entry-point registry for loaders, detectors, effects and validation rules.

Plugin metadata (the entry point's name) is readable without importing the plugin; a plugin is
imported on first use. Studio packages add their own by declaring entry points in these groups;
a script (or a test) can also :func:`register` an object in-process, which takes precedence.
"""

from __future__ import annotations

from functools import cache
from importlib.metadata import entry_points
from typing import Any

from .errors import DependencyError, ParameterError

GROUPS = {
    "loaders": "kirikomi_assets.loaders",
    "detectors": "kirikomi_assets.detectors",
    "effects": "kirikomi_assets.effects",
    "rules": "kirikomi_assets.rules",
}


_REGISTERED: dict[str, dict[str, Any]] = {kind: {} for kind in GROUPS}


def register(kind: str, name: str, obj: Any) -> None:
    """Add (or replace) a plugin in this process, without an entry point."""
    _REGISTERED[kind][name] = obj
    load.cache_clear()


def unregister(kind: str, name: str) -> None:
    _REGISTERED[kind].pop(name, None)
    load.cache_clear()


@cache
def _entry_points(kind: str) -> dict[str, Any]:
    group = GROUPS[kind]
    found = {ep.name: ep for ep in entry_points(group=group)}
    if not found:
        raise DependencyError(
            f"no plugins registered in the entry-point group '{group}': is kirikomi-assets installed? "
            "(pip install -e . from the repository)")
    return found


def names(kind: str) -> list[str]:
    """Names of the plugins of one kind, without importing them."""
    return sorted(set(_entry_points(kind)) | set(_REGISTERED[kind]))


@cache
def load(kind: str, name: str) -> Any:
    """The plugin object registered under ``name`` (imported on first use)."""
    if name in _REGISTERED[kind]:
        return _REGISTERED[kind][name]
    eps = _entry_points(kind)
    if name not in eps:
        raise ParameterError(f"unknown {kind[:-1]} '{name}'; known: {', '.join(names(kind))}")
    return eps[name].load()


def load_all(kind: str) -> dict[str, Any]:
    return {name: load(kind, name) for name in names(kind)}
