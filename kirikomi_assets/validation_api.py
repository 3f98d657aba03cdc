"""The validation API: what a rule plugin sees and returns.

A rule (entry-point group ``kirikomi_assets.rules``) subclasses :class:`Rule`, reads the measurements of
one asset's view sweep from a :class:`SweepContext` and returns :class:`Finding` objects; it never raises
for a bad asset. ``validate`` builds the context and runs the rules; ``rules`` holds the built-in ones.
This module is a leaf: both import it, neither imports the other.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from .errors import ParameterError

SEVERITIES = ("info", "warning", "error")


@dataclass
class Finding:
    """One thing a technical artist can act on."""

    rule: str
    severity: str
    message: str
    views: list[str] = field(default_factory=list)
    prim: str = ""
    value: float | None = None
    threshold: float | None = None


@dataclass
class ViewMeasure:
    """What the band looks like in one view (see the module doc for each field)."""

    name: str
    yaw: float
    pitch: float
    band_pixels: int
    length: float
    position: float | None
    curvature: float | None
    roughness: float | None
    off_hair: int
    on_black: int
    columns: int
    band_place_pixels: int = 0
    covered_by: list[dict] = field(default_factory=list)
    covered_share: float = 0.0
    off_hair_parts: list[str] = field(default_factory=list)


@dataclass
class SweepContext:
    """Everything rules look at for one asset. ``detected_hair`` lists the setup's hair parts; which of their
    pieces are hair is the geometry's call (``not_hair``), never the names'."""

    path: str
    character: object
    setup: object
    detected_hair: list[str]
    views: list[ViewMeasure]
    #: each view's shaded picture by name, (3, H, W) float32 linear RGB: a Mapping (a dict, or a
    #: ``validate.ShadedViews`` that renders a view when it is first looked up), so a rule that needs only
    #: sizes reads ``view_size``
    images: Mapping[str, np.ndarray]
    raw_attributes: dict[str, object]
    is_layer: bool
    #: hair parts with pieces that are not hair by their geometry -> why (see ``validate.not_hair_faces``)
    not_hair: dict[str, str] = field(default_factory=dict)
    #: (height, width) of every view of the sweep, pixels (None: read them off ``images``)
    view_size: tuple[int, int] | None = None

    def size_of(self, name: str) -> tuple[int, int]:
        """(height, width) of view ``name``, pixels, without rendering it where the sweep's size is known."""
        return tuple(self.view_size) if self.view_size else tuple(self.images[name].shape[1:])

    def view(self, yaw: float, pitch: float) -> ViewMeasure | None:
        for v in self.views:
            if abs(v.yaw - yaw) < 1e-6 and abs(v.pitch - pitch) < 1e-6:
                return v
        return None


class Rule:
    id = ""
    description = ""
    severity = "error"
    thresholds: dict = {}
    #: thresholds a config may still name from an earlier version: name -> what replaced it (ignored, warned)
    retired_thresholds: dict = {}

    def check(self, ctx: SweepContext, t: dict) -> list[Finding]:  # pragma: no cover - interface
        raise NotImplementedError

    def finding(self, message, views=(), prim="", value=None, threshold=None, severity="default") -> Finding:
        return Finding(rule=self.id, severity=severity, message=message, views=list(views), prim=prim,
                       value=None if value is None else float(value),
                       threshold=None if threshold is None else float(threshold))


def worst(rule: Rule, failures: list[tuple[str, float]], message: str, threshold: float, prim: str,
          higher_is_worse: bool = True) -> list[Finding]:
    """One finding for all failing views: ``message`` is formatted with ``n`` views and the ``worst`` value."""
    if not failures:
        return []
    value = max(v for _, v in failures) if higher_is_worse else min(v for _, v in failures)
    views = list(dict.fromkeys(n for name, _ in failures for n in name.split("->")))  # pairs name both views
    return [rule.finding(message.format(n=len(failures), worst=value), views, prim, value, threshold)]


def rule_settings(rule: Rule, config: dict | None) -> tuple[str, dict]:
    """(severity, thresholds) for a rule after the studio config."""
    entry = ((config or {}).get("rules") or {}).get(rule.id) or {}
    severity = entry.get("severity", rule.severity)
    if severity not in SEVERITIES:
        raise ParameterError(f"config: rule '{rule.id}' severity must be one of {', '.join(SEVERITIES)}, "
                             f"got {severity!r}")
    thresholds = dict(rule.thresholds)
    for key, value in (entry.get("thresholds") or {}).items():
        if key in rule.retired_thresholds:
            import warnings

            from .errors import KirikomiWarning

            warnings.warn(f"config: rule '{rule.id}' threshold '{key}' is retired ({rule.retired_thresholds[key]}); "
                          "it is ignored", KirikomiWarning, stacklevel=2)
            continue
        if key not in thresholds:
            raise ParameterError(f"config: rule '{rule.id}' has no threshold '{key}' "
                                 f"(it has {', '.join(thresholds) or 'none'})")
        thresholds[key] = value
    return severity, thresholds


