"""Registering kirikomi's USD schema plugin (a leaf: standard library only, and ``pxr`` only once USD runs).

Importing the package calls :func:`register_schema`, which must cost nothing: a command that opens no stage
never imports ``pxr``, and the command line is running (an interrupt is reported, not a traceback) before
numpy is imported.
"""

from __future__ import annotations

from pathlib import Path

_registered = False


def schema_dir() -> Path:
    """The folder holding ``plugInfo.json`` and ``generatedSchema.usda``."""
    from .package_files import schema_folder

    return schema_folder()


def register_schema() -> None:
    """Register the schema plugin with USD before any stage opens (idempotent): now when ``pxr.Usd`` is
    imported already, else just before it is (so a command that opens no stage never imports ``pxr``)."""
    from .import_hooks import call_on_import
    from .usd_validators import register_when_imported

    call_on_import("pxr.Usd", _register_plugins, before=True)
    register_when_imported()


def _register_plugins() -> None:
    global _registered
    if _registered:
        return
    from pxr import Plug

    Plug.Registry().RegisterPlugins(str(schema_dir()))
    _registered = True
