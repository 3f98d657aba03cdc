"""The kirikomi USD API schemas: registration, writing the parameter layer, reading it back.

Two codeless single-apply API schemas live in ``schemas/`` (``schema.usda`` -> the committed
``generatedSchema.usda`` and ``plugInfo.json``):

* ``KirikomiHighlightAPI`` on the character's root prim: sphere, head frame, band parameters,
  effects, and ``rel kirikomi:hair`` to the hair prims;
* ``KirikomiHairAPI`` on each hair prim: ``asset kirikomi:mask`` and the UV primvar it is laid out in.

Every value is authored explicitly (not left to schema fallbacks), so a DCC without this package
still reads plain attributes. The parameter layer references the geometry (the USD source itself,
or the glTF source converted to ``geometry.usdc``) rather than copying it.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import InputError, ParameterError
from .files import atomic_path
from .parameters import PARAMETERS, HighlightParams
from .setup import HairTarget, HeadFrame, HighlightSetup, Sphere
from .usd_plugin import register_schema, schema_dir  # noqa: F401  (re-exported: the schema's API)

HIGHLIGHT_API = "KirikomiHighlightAPI"
HAIR_API = "KirikomiHairAPI"
NS = "kirikomi:"
GENERATED_UV_PRIMVAR = "kirikomi:st"

#: the band parameters stored on KirikomiHighlightAPI, from the one parameter table
PARAMETER_ATTRIBUTES = tuple(NS + p.name for p in PARAMETERS)
#: the geometric attributes stored beside them
SETUP_ATTRIBUTES = tuple(NS + n for n in ("sphere:center", "sphere:radius", "head:up", "head:forward", "world_up"))


def _usd_value(spec, value):
    from pxr import Gf, Vt

    if spec.kind == "color":
        return Gf.Vec3d(*value)
    if spec.kind == "names":
        return Vt.TokenArray(list(value))
    return value


def _python_value(spec, value):
    """A stored USD value as the parameter's plain Python value (no range check)."""
    if spec.kind == "color":
        return tuple(float(c) for c in value)
    if spec.kind == "names":
        return tuple(str(t) for t in value)
    if spec.kind == "number":
        return float(value)
    return str(value)


def author_parameters(prim_spec, params: HighlightParams) -> None:
    """Author every band parameter of :data:`~kirikomi_assets.parameters.PARAMETERS` on a prim spec (the
    highlight prim of a parameter layer, or an ``over`` of it in a layer above: a bake layer recording what it
    baked with), each explicitly, typed and with the variability the table gives."""
    from .io.usd import sdf_attribute

    for spec in PARAMETERS:
        sdf_attribute(prim_spec, NS + spec.name, spec.usd_type, _usd_value(spec, getattr(params, spec.name)),
                      uniform=spec.uniform)


def _relpath(target: Path, start_dir: Path) -> str:
    rel = os.path.relpath(target.resolve(), start_dir.resolve())
    return "./" + rel.replace(os.sep, "/") if not rel.startswith("..") else rel.replace(os.sep, "/")


def write_parameter_layer(path: str | os.PathLike, setup: HighlightSetup, *, geometry: str | os.PathLike,
                          geometry_root: str, layer_root: str, up_axis: str, meters_per_unit: float,
                          generated_uvs: dict[str, tuple[np.ndarray, int]] | None = None,
                          home: str | os.PathLike | None = None,
                          new_subsets: dict[str, tuple[str, np.ndarray]] | None = None,
                          deinstance: tuple[str, ...] = ()) -> Path:
    """Write the kirikomi parameter layer (usda or usdc by extension), atomically.

    Args:
        path: output layer.
        setup: what to write; ``HairTarget.usd_path`` are paths in the geometry, ``mask_file`` are
            paths relative to the layer.
        geometry: the file to reference.
        geometry_root: the prim of ``geometry`` to reference (its default/root prim).
        layer_root: the root prim of the layer (paths below ``geometry_root`` are re-rooted here).
        up_axis: "Y" or "Z"; meters_per_unit: stage units.
        generated_uvs: hair usd_path -> (face-varying UVs in image convention, shape (corners, 2);
            total corner count; the Mesh prim holding the primvar) to write as ``primvars:kirikomi:st``
            where UVs were generated (on the mesh, also when the hair is a GeomSubset of it).
        home: the folder the layer will be read from when it is written elsewhere first (a batch
            store whose files are linked into place later): a geometry outside the layer's own folder
            is referenced relative to ``home``; one inside it moves with the layer.
        new_subsets: hair usd_path -> (its mesh's path, polygon indices (P,) int): hair split out of a shared
            mesh, authored here as a face ``GeomSubset`` of family ``kirikomi:hair`` under the mesh.
        deinstance: instanceable prims of the geometry that hold hair: authored ``instanceable = false`` here,
            as USD composes no opinion under an instance (the hair's schema and UVs would be dropped).
    """
    from pxr import Gf, Sdf, Vt

    register_schema()
    out = Path(path)
    layer = Sdf.Layer.CreateAnonymous(out.suffix or ".usda")
    layer.pseudoRoot.SetInfo("upAxis", up_axis)
    layer.pseudoRoot.SetInfo("metersPerUnit", float(meters_per_unit))
    layer.defaultPrim = layer_root.strip("/")
    layer.documentation = LAYER_DOCUMENTATION

    root = Sdf.CreatePrimInLayer(layer, layer_root)
    root.specifier = Sdf.SpecifierDef
    # no typeName: the referenced root's type (Xform, SkelRoot ...) composes through; authoring one here would
    # be the stronger opinion and turn a SkelRoot into an Xform, unbinding its skeleton in every DCC
    moves_with_layer = Path(geometry).resolve().is_relative_to(out.parent.resolve())
    base = out.parent if home is None or moves_with_layer else Path(home)
    root.referenceList.Prepend(Sdf.Reference(_relpath(Path(geometry), base), geometry_root))
    root.SetInfo("apiSchemas", Sdf.TokenListOp.Create(prependedItems=[HIGHLIGHT_API]))

    from .io.usd import sdf_attribute

    def attr(spec, name: str, type_name: str, value, uniform: bool = False):
        return sdf_attribute(spec, NS + name, type_name, value, uniform=uniform)

    sphere, frame = setup.sphere, setup.frame
    attr(root, "sphere:center", "Point3d", Gf.Vec3d(*sphere.center.tolist()))
    attr(root, "sphere:radius", "Double", float(sphere.radius))
    attr(root, "head:up", "Vector3d", Gf.Vec3d(*frame.up.tolist()))
    attr(root, "head:forward", "Vector3d", Gf.Vec3d(*frame.forward.tolist()))
    attr(root, "world_up", "Vector3d", Gf.Vec3d(*setup.world_up.tolist()))
    author_parameters(root, setup.params)

    def rerooted(p: str) -> str:
        if p == geometry_root or p.startswith(geometry_root.rstrip("/") + "/"):
            return layer_root + p[len(geometry_root.rstrip("/")):]
        raise InputError(f"hair prim {p} is not below the referenced root {geometry_root}")

    rel = Sdf.RelationshipSpec(root, NS + "hair", custom=False)
    for hair in setup.hair:
        rel.targetPathList.Append(Sdf.Path(rerooted(hair.usd_path)))
    for instance in deinstance:
        spec = layer.GetPrimAtPath(rerooted(instance)) or Sdf.CreatePrimInLayer(layer, rerooted(instance))
        spec.SetInfo("instanceable", False)

    for hair in setup.hair:
        spec = Sdf.CreatePrimInLayer(layer, rerooted(hair.usd_path))
        spec.SetInfo("apiSchemas", Sdf.TokenListOp.Create(prependedItems=[HAIR_API]))
        if new_subsets and hair.usd_path in new_subsets:
            from .io.usd import HAIR_SUBSET_FAMILY

            _mesh, polygons = new_subsets[hair.usd_path]
            spec.specifier = Sdf.SpecifierDef
            spec.typeName = "GeomSubset"
            sdf_attribute(spec, "elementType", "Token", "face", uniform=True)
            sdf_attribute(spec, "familyName", "Token", HAIR_SUBSET_FAMILY, uniform=True)
            sdf_attribute(spec, "indices", "IntArray", Vt.IntArray([int(i) for i in polygons]))
        attr(spec, "mask", "Asset", Sdf.AssetPath(hair.mask_file))
        if getattr(hair, "baked_file", ""):
            attr(spec, "baked", "Asset", Sdf.AssetPath(hair.baked_file))
        uv_name = GENERATED_UV_PRIMVAR if hair.uv_source == "xatlas" else "st"
        attr(spec, "uv_primvar", "Token", uv_name, uniform=True)
        attr(spec, "uv_source", "Token", hair.uv_source, uniform=True)
        if generated_uvs and hair.usd_path in generated_uvs:
            values, _count, mesh_path = generated_uvs[hair.usd_path]
            st = np.stack([values[:, 0], 1.0 - values[:, 1]], axis=1).astype(np.float32)
            mesh_spec = layer.GetPrimAtPath(rerooted(mesh_path)) or Sdf.CreatePrimInLayer(layer, rerooted(mesh_path))
            pv = sdf_attribute(mesh_spec, "primvars:" + GENERATED_UV_PRIMVAR, "TexCoord2fArray",
                               Vt.Vec2fArray.FromNumpy(st))
            pv.SetInfo("interpolation", "faceVarying")

    from .io.usd import export_layer

    with atomic_path(out) as tmp:
        export_layer(layer, tmp, out)
    return out


LAYER_DOCUMENTATION = "Kirikomi hair highlight setup, written by kirikomi_assets."


def _layer_is_ours(path: str | os.PathLike, setup_only: bool = False) -> bool:
    """A USD file :func:`write_parameter_layer` wrote (its documentation, or a prim with the schema applied), or
    (unless ``setup_only``) any USD file kirikomi wrote (its documentation says "written by kirikomi_assets")."""
    from pxr import Sdf, Tf

    from .files import WRITTEN_BY

    try:
        layer = Sdf.Layer.OpenAsAnonymous(str(path))
    except Tf.ErrorException:
        return False
    if layer is None:
        return False
    documentation = layer.documentation
    if documentation == LAYER_DOCUMENTATION or (not setup_only and f"written by {WRITTEN_BY}" in documentation):
        return True
    return any(HIGHLIGHT_API in spec.GetInfo("apiSchemas").GetAddedOrExplicitItems() for spec in layer.rootPrims
               if spec.HasInfo("apiSchemas"))


def is_kirikomi_usd(path: str | os.PathLike) -> bool:
    """Whether the USD file ``path`` was written by kirikomi (a setup layer, converted geometry, the demo), so a
    re-run may replace it (:func:`kirikomi_assets.files.written_by_kirikomi`)."""
    return _layer_is_ours(path)


def refuse_files_of_other_layers(layer_path: str | os.PathLike, replaced: list[Path]) -> None:
    """Refuse to replace files another kirikomi setup layer in ``layer_path``'s folder uses (its
    ``geometry.usdc``, masks, textures): two layers written into one folder would share them, and the first
    would silently show the second's character."""
    from pxr import Tf, UsdUtils

    layer_path = Path(os.path.abspath(layer_path))
    if not replaced:
        return
    wanted = {os.path.realpath(p): p for p in replaced}
    for other in sorted(layer_path.parent.iterdir()):
        if (other.suffix.lower() not in (".usda", ".usdc", ".usd") or other.name == layer_path.name
                or os.path.realpath(other) in wanted or not other.is_file()
                or not _layer_is_ours(other, setup_only=True)):
            continue
        try:
            layers, assets, _ = UsdUtils.ComputeAllDependencies(str(other))
        except Tf.ErrorException:
            continue
        used = {os.path.realpath(x.realPath) for x in layers if x.realPath} | {os.path.realpath(a) for a in assets}
        shared = sorted(str(wanted[u]) for u in used if u in wanted)
        if shared:
            raise InputError(f"-o '{layer_path}': the kirikomi layer '{other}' in that folder uses "
                             f"{', '.join(shared[:3])}{' ...' if len(shared) > 3 else ''}, which this layer would "
                             f"replace (its geometry or masks); give this layer a folder of its own")


def check_replaceable_layer(path: str | os.PathLike) -> None:
    """Refuse to overwrite an existing file unless it is a layer :func:`write_parameter_layer` wrote."""
    path = Path(path)
    if not path.exists():
        return
    from .io.resources import read_head

    read_head(path, 1, f"-o '{path}'")  # a regular file, not a FIFO or device
    if not _layer_is_ours(path, setup_only=True):
        raise InputError(f"-o '{path}' exists and was not written by kirikomi (not a kirikomi setup layer); "
                         f"inputs and other files are never replaced: write the layer elsewhere")


def _where(prim, name: str) -> str:
    return f"{prim.GetStage().GetRootLayer().identifier}: prim {prim.GetPath()} {NS}{name}"


def _get(prim, name: str, required: bool = True):
    a = prim.GetAttribute(NS + name)
    value = a.Get() if a else None
    if value is None and required:
        raise InputError(f"{prim.GetStage().GetRootLayer().identifier}: prim {prim.GetPath()} has no "
                         f"value for {NS}{name}")
    if value is not None and not a.GetTypeName():  # a type USD does not know (a typo in the layer)
        raise InputError(f"{_where(prim, name)} has the unknown type '{a.GetTypeName()}'")
    return value


def _numbers(prim, name: str, count: int) -> np.ndarray:
    """A stored vector (or scalar, ``count`` 1) as finite float64, shape (count,); refused naming the attribute."""
    value = _get(prim, name)
    try:
        out = np.asarray(value, dtype=np.float64).reshape(count)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{_where(prim, name)} holds {str(value)[:60]!r}; {count} number(s) expected") from exc
    if not np.all(np.isfinite(out)):
        raise InputError(f"{_where(prim, name)} holds {out.tolist()}, which is not finite")
    return out


def stored_sphere(prim) -> tuple[np.ndarray, float] | None:
    """The sphere the highlight ``prim`` stores, (centre (3,) float64, radius), where both are authored and
    well-formed; None otherwise (the schema's fallbacks are no stored sphere; :func:`read_setup` names a bad one)."""
    attributes = [prim.GetAttribute(NS + name) for name in ("sphere:center", "sphere:radius")]
    if not all(a and a.HasAuthoredValue() for a in attributes):
        return None
    try:
        center, radius = _numbers(prim, "sphere:center", 3), float(_numbers(prim, "sphere:radius", 1)[0])
    except InputError:
        return None
    return (center, radius) if radius > 0 else None


def find_highlight_prim(stage):
    for prim in stage.Traverse():
        if prim.HasAPI(HIGHLIGHT_API):
            return prim
    return None


def highlight_prim_path(layer_path: str | os.PathLike) -> str:
    """The path of the prim a kirikomi layer applies KirikomiHighlightAPI to, read from its layer stack (the
    file and its sublayers) without composing references: a layer written into a batch store references its
    geometry relative to where it will be read from, which its staging folder is not.

    Raises:
        InputError: no layer of the stack applies the schema.
    """
    from pxr import Sdf

    stack, seen = [str(layer_path)], set()
    while stack:
        layer = Sdf.Layer.FindOrOpen(stack.pop(0))
        if layer is None or layer.identifier in seen:
            continue
        seen.add(layer.identifier)
        found: list[str] = []

        def visit(path, layer=layer, found=found):
            spec = layer.GetPrimAtPath(path)
            if spec is not None and spec.HasInfo("apiSchemas") and \
                    HIGHLIGHT_API in spec.GetInfo("apiSchemas").GetAddedOrExplicitItems():
                found.append(str(path))

        layer.Traverse(Sdf.Path.absoluteRootPath, visit)
        if found:
            return found[0]
        stack += [layer.ComputeAbsolutePath(sub) for sub in layer.subLayerPaths]
    raise InputError(f"{layer_path}: no prim of its layers applies {HIGHLIGHT_API}")


def stored_params(prim) -> dict:
    """The band parameters authored on a KirikomiHighlightAPI prim, as plain Python values (unchecked)."""
    out = {}
    for spec in PARAMETERS:
        value = _get(prim, spec.name)
        try:
            out[spec.name] = _python_value(spec, value)
        except (TypeError, ValueError) as exc:
            raise InputError(f"{_where(prim, spec.name)} holds {str(value)[:60]!r}, not a {spec.kind}") from exc
    return out


def _mask_file_name(path: str, taken: dict[str, str]) -> str:
    """A safe output name ``masks/<stem>.png`` for a mask a layer names (the layer's own path may climb out
    of any folder it is written to), distinct from the names already ``taken``."""
    from .naming import file_stem

    base = stem = file_stem(Path(path.split("[", 1)[-1].rstrip("]")).stem, "mask")
    k = 1
    while f"masks/{stem}.png".lower() in {v.lower() for v in taken.values()}:
        k += 1
        stem = f"{base}_{k}"
    return f"masks/{stem}.png"


def read_setup(stage, character, values: dict | None = None) -> HighlightSetup:
    """Read a :class:`HighlightSetup` from a composed stage written by :func:`write_parameter_layer`.

    ``character`` is the same stage loaded with :func:`kirikomi_assets.io.usd.read_usd`, whose parts
    provide the UVs named by ``kirikomi:uv_primvar``. ``values`` replaces the stored band parameters.
    """
    from .io.usd import checked_asset_file
    from .masks import load_artist_mask
    from .render.images import read_image
    from .srgb import srgb_to_linear

    register_schema()
    prim = find_highlight_prim(stage)
    source = stage.GetRootLayer().identifier
    if prim is None:
        raise InputError(f"{source}: no prim has {HIGHLIGHT_API} applied; run 'kirikomi attach' first")
    params = HighlightParams.from_dict(values) if values is not None else None  # the caller's: named by it
    try:  # a stored value refused by name is named with the layer and prim it was read from
        params = params or HighlightParams.from_dict(stored_params(prim))
        sphere = Sphere(center=_numbers(prim, "sphere:center", 3),
                        radius=float(_numbers(prim, "sphere:radius", 1)[0]))
        frame = HeadFrame(up=_numbers(prim, "head:up", 3), forward=_numbers(prim, "head:forward", 3))
        world_up = _numbers(prim, "world_up", 3)
    except ParameterError as exc:
        if source in str(exc):
            raise
        raise ParameterError(f"{source}: {prim.GetPath()}: {exc}") from exc
    rel = prim.GetRelationship(NS + "hair")
    targets = rel.GetTargets() if rel else []
    if not targets:
        raise InputError(f"{source}: {prim.GetPath()}.{NS}hair lists no hair prims")
    hair = []
    mask_names: dict[str, str] = {}  # mask file read -> the name a re-written layer gives it (masks/<stem>.png)
    for target in targets:
        hp = stage.GetPrimAtPath(target)
        if not hp or not hp.HasAPI(HAIR_API):
            raise InputError(f"{source}: hair prim {target} is missing or lacks {HAIR_API}")
        part = character.part(str(target))
        uv_name = str(_get(hp, "uv_primvar"))
        uvs = part.uvs if uv_name == "st" else part.extra_uvs.get(uv_name)
        if uvs is None:
            raise InputError(f"{source}: hair prim {target} names UV primvar '{uv_name}', which it does not have")
        mask_attr = hp.GetAttribute(NS + "mask").Get()
        mask_path = mask_attr.resolvedPath if mask_attr is not None else ""
        if not mask_path:
            raise InputError(f"{source}: mask of {target} ('{mask_attr.path if mask_attr else ''}') cannot be found")
        mask_path = checked_asset_file(mask_attr, hp.GetAttribute(NS + "mask"), f"{source}: mask of {target}")
        mask = load_artist_mask(mask_path)
        baked = None
        baked_attr = hp.GetAttribute(NS + "baked")
        baked_path = baked_attr.Get() if baked_attr else None
        if baked_path is not None and baked_path.path:
            if not baked_path.resolvedPath:
                raise InputError(f"{source}: baked texture of {target} ('{baked_path.path}') cannot be found")
            baked = read_image(checked_asset_file(baked_path, baked_attr, f"{source}: baked texture of {target}"))
            if baked.shape[-1] == 3:
                baked = np.concatenate([baked, np.ones_like(baked[..., :1])], axis=-1)
            baked[..., :3] = srgb_to_linear(baked[..., :3])
        hair.append(HairTarget(part=part.name, usd_path=str(target), material=character.material_name(part),
                               uvs=uvs, uv_source=str(_get(hp, "uv_source")), mask=mask,
                               mask_file=mask_names.setdefault(mask_path, _mask_file_name(mask_path, mask_names)),
                               baked=baked))
    return HighlightSetup(sphere=sphere, frame=frame, params=params, world_up=world_up, hair=hair)


def validate_stage(path: str | os.PathLike) -> list[str]:
    """Run every registered ``pxr.UsdValidation`` validator on a file; return the error messages."""
    from pxr import Usd, UsdValidation

    register_schema()
    stage = Usd.Stage.Open(str(path))
    registry = UsdValidation.ValidationRegistry()
    validators = registry.GetOrLoadAllValidators()
    context = UsdValidation.ValidationContext(validators)
    errors = context.Validate(stage)
    return [f"{e.GetName()}: {e.GetMessage()}" for e in errors
            if e.GetType() == UsdValidation.ValidationErrorType.Error]
