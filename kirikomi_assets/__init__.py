"""kirikomi_assets: kirikomi (cut-in) anime hair highlights for character assets.

The library never prints and never exits; ``kirikomi_assets.cli`` is the thin command line on top.
Importing the package registers the kirikomi USD schemas, so that every stage opened afterwards
knows ``KirikomiHighlightAPI`` and ``KirikomiHairAPI`` (the plugin is registered just before ``pxr.Usd`` first
runs, or at once when it ran already: importing the package imports no ``pxr`` module), and the kirikomi
``pxr.UsdValidation`` validators (registered once ``pxr.UsdValidation`` is imported: see ``usd_validators``).

Importing the package imports nothing heavy either (no numpy): the names below load on first use, so that
the command line is running, and reports an interrupt as such, before numpy loads.
"""

from .usd_plugin import register_schema

__version__ = "0.1.0"

register_schema()

#: the package's own names, loaded from their modules on first use
_LAZY = {"HighlightParams": "highlight", "band_signed_distance": "highlight", "view_terms": "highlight"}


def __getattr__(name: str):
    if name in _LAZY:
        from importlib import import_module

        value = getattr(import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = ["HighlightParams", "band_signed_distance", "view_terms", "register_schema", "__version__"]
