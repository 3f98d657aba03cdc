"""kirikomi setup checks as ``pxr.UsdValidation`` validators, so any USD pipeline's validation run checks them.

Registered (Python registration in the ``ValidationRegistry``, keyword ``kirikomi``) as soon as both this package
and ``pxr.UsdValidation`` are imported, in either order: importing ``pxr.UsdValidation`` costs ~0.12 s, which most
commands (``process``, ``preview`` ...) never need, so the package does not import it; :func:`register_when_imported`
registers at once when it is already imported and otherwise the moment anything imports it. A pipeline that
validates with every registered validator (``ValidationContext(registry.GetOrLoadAllValidators())``) or by keyword
(``kirikomi``) has imported it by then, and finds:

==============================  ===============================================================================
validator                       checks
==============================  ===============================================================================
``kirikomi:StoredParameters``   every band parameter and sphere/head-frame attribute of ``KirikomiHighlightAPI``
                                is authored, of its type, and in range (the package's one parameter table)
``kirikomi:SphereSane``         the sphere is finite with a positive radius, A and B are non-zero and not
                                parallel, and the sphere's centre lies inside the hair's bounds, its radius in
                                proportion to the hair's horizontal half-size
``kirikomi:HairTargets``        ``rel kirikomi:hair`` lists hair prims, each existing with ``KirikomiHairAPI``
``kirikomi:HairMask``           a hair prim's mask is authored and resolves to a readable file, its UV primvar
                                exists (on the prim or the mesh a GeomSubset belongs to), ``uv_source`` is valid
==============================  ===============================================================================

Unlike ``kirikomi validate`` these look only at the stored data, not at rendered pixels: they are the cheap part
of the gate that every USD tool can run.
"""

from __future__ import annotations

import math

KEYWORD = "kirikomi"
#: radius / hair horizontal half-size outside this range is an error (the pixel gate is stricter)
RADIUS_RATIO_RANGE = (0.25, 4.0)

_registered = False


def _error(prim, name: str, message: str, warning: bool = False):
    from pxr import UsdValidation

    kind = UsdValidation.ValidationErrorType.Warn if warning else UsdValidation.ValidationErrorType.Error
    site = UsdValidation.ValidationErrorSite(prim.GetStage(), prim.GetPath())
    return UsdValidation.ValidationError(name, kind, [site], f"{prim.GetPath()}: {message}")


def check_stored_parameters(prim, _time_range=None) -> list:
    from .errors import ParameterError
    from .parameters import PARAMETERS
    from .usd_schema import NS, SETUP_ATTRIBUTES, _python_value

    # authored, not only the schema's fallback: a DCC without this package's plugin sees only authored values
    errors = []
    for name in SETUP_ATTRIBUTES:
        attr = prim.GetAttribute(name)
        if not attr or not attr.HasAuthoredValue():
            errors.append(_error(prim, "MissingAttribute", f"{name} is not authored"))
    values = {}
    for spec in PARAMETERS:
        attr = prim.GetAttribute(NS + spec.name)
        value = attr.Get() if attr and attr.HasAuthoredValue() else None
        if value is None:
            errors.append(_error(prim, "MissingAttribute", f"{NS}{spec.name} is not authored"))
            continue
        try:
            values[spec.name] = spec.check(_python_value(spec, value))
        except (ParameterError, TypeError, ValueError) as exc:
            errors.append(_error(prim, "ParameterOutOfRange", f"{NS}{spec.name}: {exc}"))
    if "upper_limit" in values and "lower_limit" in values and values["upper_limit"] < values["lower_limit"]:
        errors.append(_error(prim, "ParameterOutOfRange", f"{NS}upper_limit ({values['upper_limit']}) is below "
                                                          f"{NS}lower_limit ({values['lower_limit']})"))
    return errors


def _vec(prim, name):
    import numpy as np

    attr = prim.GetAttribute("kirikomi:" + name)
    value = attr.Get() if attr else None
    return None if value is None else np.asarray(value, dtype=np.float64).reshape(-1)


def check_sphere(prim, _time_range=None) -> list:
    import numpy as np
    from pxr import Usd, UsdGeom

    errors = []
    center, up, forward = _vec(prim, "sphere:center"), _vec(prim, "head:up"), _vec(prim, "head:forward")
    radius_attr = prim.GetAttribute("kirikomi:sphere:radius")
    radius = radius_attr.Get() if radius_attr else None
    if center is None or radius is None or up is None or forward is None:
        return errors  # check_stored_parameters reports what is missing
    if not (np.all(np.isfinite(center)) and math.isfinite(radius) and radius > 0):
        return [_error(prim, "SphereInvalid", f"sphere centre {center.tolist()} / radius {radius} must be finite with "
                                              "radius > 0")]
    if not (np.linalg.norm(up) > 0 and np.linalg.norm(forward) > 0):
        errors.append(_error(prim, "HeadFrameInvalid", "head:up (A) and head:forward (B) must be non-zero"))
    elif np.linalg.norm(np.cross(up / np.linalg.norm(up), forward / np.linalg.norm(forward))) < 1e-6:
        errors.append(_error(prim, "HeadFrameInvalid", "head:forward (B) is parallel to head:up (A)"))
    rel = prim.GetRelationship("kirikomi:hair")
    hair = [prim.GetStage().GetPrimAtPath(t) for t in (rel.GetTargets() if rel else [])]
    hair = [h for h in hair if h]
    if not hair:
        return errors
    cache = UsdGeom.BBoxCache(Usd.TimeCode.Default(), [UsdGeom.Tokens.default_, UsdGeom.Tokens.render])
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for h in hair:
        # a GeomSubset has no extent of its own: bound the mesh it belongs to
        target = h.GetParent() if h.GetTypeName() == "GeomSubset" else h
        box = cache.ComputeWorldBound(target).ComputeAlignedRange()
        if not box.IsEmpty():
            lo = np.minimum(lo, np.asarray(box.GetMin()))
            hi = np.maximum(hi, np.asarray(box.GetMax()))
    if not np.all(np.isfinite(lo)):
        return errors
    slack = 1e-6 * max(1.0, float(np.abs(hi).max()))
    if np.any(center < lo - slack) or np.any(center > hi + slack):
        errors.append(_error(prim, "SphereOutsideHair", f"sphere centre {np.round(center, 6).tolist()} lies outside "
                                                        f"the hair's bounds {np.round(lo, 6).tolist()} .. "
                                                        f"{np.round(hi, 6).tolist()}"))
    a = up / np.linalg.norm(up)
    horizontal = [i for i in range(3) if abs(a[i]) < 0.9]
    half = 0.5 * max(float(hi[i] - lo[i]) for i in horizontal)
    ratio = radius / half if half > 0 else math.inf
    if not RADIUS_RATIO_RANGE[0] <= ratio <= RADIUS_RATIO_RANGE[1]:
        errors.append(_error(prim, "SphereOutOfProportion", f"sphere radius {radius:g} is {ratio:.2f}x the hair's "
                                                            f"horizontal half-size {half:g}"))
    return errors


def check_hair_targets(prim, _time_range=None) -> list:
    from .usd_schema import HAIR_API

    rel = prim.GetRelationship("kirikomi:hair")
    targets = rel.GetTargets() if rel else []
    if not targets:
        return [_error(prim, "NoHair", "kirikomi:hair lists no hair prims")]
    errors = []
    for t in targets:
        hp = prim.GetStage().GetPrimAtPath(t)
        if not hp:
            errors.append(_error(prim, "HairTargetMissing", f"kirikomi:hair target {t} does not exist"))
        elif not hp.HasAPI(HAIR_API):
            errors.append(_error(prim, "HairTargetMissing", f"kirikomi:hair target {t} lacks {HAIR_API}"))
    return errors


def check_hair_mask(prim, _time_range=None) -> list:
    from pxr import Ar, UsdGeom

    errors = []
    attr = prim.GetAttribute("kirikomi:mask")
    asset = attr.Get() if attr else None
    if asset is None or not asset.path:
        errors.append(_error(prim, "MaskMissing", "kirikomi:mask is not authored"))
    elif not asset.resolvedPath or not Ar.GetResolver().OpenAsset(Ar.ResolvedPath(asset.resolvedPath)):
        errors.append(_error(prim, "MaskUnresolved", f"kirikomi:mask @{asset.path}@ does not resolve to a file"))
    source = prim.GetAttribute("kirikomi:uv_source")
    if source and source.Get() not in (None, "source", "xatlas"):
        errors.append(_error(prim, "UvSourceInvalid", f"kirikomi:uv_source '{source.Get()}' is not source or xatlas"))
    uv_attr = prim.GetAttribute("kirikomi:uv_primvar")
    uv_name = uv_attr.Get() if uv_attr else None
    if not uv_name:
        errors.append(_error(prim, "UvPrimvarMissing", "kirikomi:uv_primvar is not authored"))
    else:
        mesh = prim.GetParent() if prim.GetTypeName() == "GeomSubset" else prim
        primvar = UsdGeom.PrimvarsAPI(mesh).GetPrimvar(str(uv_name))
        if not primvar or not primvar.HasValue():
            errors.append(_error(prim, "UvPrimvarMissing", f"UV primvar '{uv_name}' named by kirikomi:uv_primvar is "
                                                           f"not on {mesh.GetPath()}"))
    return errors


VALIDATORS = (
    ("StoredParameters", "KirikomiHighlightAPI", check_stored_parameters,
     "Every kirikomi band parameter and sphere/head-frame attribute is authored, of its type, and in range."),
    ("SphereSane", "KirikomiHighlightAPI", check_sphere,
     "The highlight sphere is finite and positive, the head frame well formed, and the sphere sits in the hair."),
    ("HairTargets", "KirikomiHighlightAPI", check_hair_targets,
     "kirikomi:hair lists existing hair prims that carry KirikomiHairAPI."),
    ("HairMask", "KirikomiHairAPI", check_hair_mask,
     "A hair prim's mask resolves, its UV primvar exists and its uv_source is valid."),
)


def register_validators() -> list[str]:
    """Register the kirikomi validators with ``pxr.UsdValidation`` (idempotent); returns their names."""
    global _registered
    names = [f"{KEYWORD}:{name}" for name, *_ in VALIDATORS]
    if _registered:
        return names
    from pxr import UsdValidation

    registry = UsdValidation.ValidationRegistry()
    for (_short, schema, fn, doc), full in zip(VALIDATORS, names, strict=True):
        if registry.HasValidator(full):
            continue
        metadata = UsdValidation.ValidatorMetadata(name=full, doc=doc, keywords=[KEYWORD], schemaTypes=[schema])
        registry.RegisterPrimValidator(metadata, fn)
    _registered = True
    return names


def register_when_imported() -> None:
    """Register the validators now if ``pxr.UsdValidation`` is imported, else the moment it is (idempotent)."""
    from .import_hooks import call_on_import

    call_on_import("pxr.UsdValidation", register_validators)
