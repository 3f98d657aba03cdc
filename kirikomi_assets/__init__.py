"""kirikomi_assets: kirikomi (cut-in) anime hair highlights for character assets.

The library never prints and never exits; ``kirikomi_assets.cli`` is the thin command line on top.
Importing the package registers the kirikomi USD schemas, so that every stage opened afterwards
knows ``KirikomiHighlightAPI`` and ``KirikomiHairAPI`` (the plugin is registered just before ``pxr.Usd`` first
runs, or at once when it ran already: importing the package imports no ``pxr`` module), and the kirikomi
``pxr.UsdValidation`` validators (registered once ``pxr.UsdValidation`` is imported: see ``usd_validators``).
"""

from .highlight import HighlightParams, band_signed_distance, view_terms
from .usd_schema import register_schema

__version__ = "0.1.0"

register_schema()

__all__ = ["HighlightParams", "band_signed_distance", "view_terms", "register_schema", "__version__"]
