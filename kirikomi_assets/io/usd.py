"""USD (.usd, .usda, .usdc, .usdz) reader and geometry writer.

Reading composes the stage, walks every ``UsdGeom.Mesh`` that is not hidden, applies its full
local-to-world transform at the default time, fan-triangulates polygons, reads ``primvars:st`` (any
interpolation; face-varying UVs unweld the vertices) and converts ``st`` (v up) to image UVs
(v down). ``upAxis`` and ``metersPerUnit`` come from the stage.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import weakref
from pathlib import Path

import numpy as np

from ..character import Character, HeadHint, Material, MeshPart, mean_tint, tint_summary, tinted
from ..errors import InputError
from ..files import atomic_path
from ..geometry import finite_bounds
from ..limits import BYTES_PER_TRIANGLE, BYTES_PER_VERTEX, check_memory
from ..naming import is_head_joint_name, prim_name
from .resources import package_file

#: familyName of the GeomSubsets a kirikomi layer authors for hair split out of a shared mesh
HAIR_SUBSET_FAMILY = "kirikomi:hair"


def load_usd_writers() -> None:
    """Load the pxr libraries the layer and geometry writers use, and USD's file formats, on this thread.

    Call it before other threads can run numpy beside a first USD write (the studio's server checks on one
    request thread while it saves on another). The first import of a pxr library runs its initialisers inside
    the dynamic loader, under the loader's lock, and they let go of the GIL and take it back; numpy, eliding a
    temporary on a thread it has not seen before, asks the loader who called it (``dladdr``) while holding the
    GIL. Each then waits for the other for ever (seen: previews rendered on threads beside a first layer write
    hung in their first view). Once loaded, the writers take the loader's lock no more.
    """
    from pxr import Gf, Sdf, Vt  # noqa: F401  (Gf and Vt: the values the writers author)

    for suffix in (".usda", ".usdc"):  # the file-format plugins, which load on a format's first use
        Sdf.Layer.CreateAnonymous(suffix)


def _pxr():
    from pxr import Sdf, Usd, UsdGeom, UsdShade

    return Sdf, Usd, UsdGeom, UsdShade


def _triangulate(counts: np.ndarray, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fan-triangulate polygons.

    Args:
        counts: faceVertexCounts, shape (P,), int.
        indices: faceVertexIndices, shape (sum(counts),), int.
    Returns:
        (triangles of vertex indices, shape (T, 3); triangles of corner indices into ``indices``, (T, 3);
        the polygon each triangle came from, shape (T,)).
    """
    counts = np.asarray(counts, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    valid = counts >= 3
    ntri = np.where(valid, counts - 2, 0)
    face_of_tri = np.repeat(np.arange(len(counts)), ntri)
    k = np.arange(ntri.sum()) - np.repeat(np.cumsum(ntri) - ntri, ntri)
    base = starts[face_of_tri]
    corners = np.stack([base, base + k + 1, base + k + 2], axis=1)
    return np.asarray(indices, dtype=np.int64)[corners], corners, face_of_tri


def open_stage(path: str | os.PathLike, load_all: bool = True):
    """Open a USD file as a composed stage, refusing what would hang, crash or silently lose data.

    Before USD opens anything, every layer the file composes (sublayers, references, payloads, recursively)
    that resolves to a file is checked to be a regular file: a FIFO or a device named as a sublayer would
    block or stream forever inside USD. A layer USD cannot parse, and any composition error (a sublayer or
    reference that cannot be found, a reference to a prim its layer lacks), is an :class:`InputError`
    naming the file and the unresolved asset, instead of a warning and a stage with parts missing.
    """
    from pxr import Tf, Usd

    path = Path(path)
    layers = composed_layer_files(path)  # held open until the stage is, so USD reuses them
    with _usd_diagnostics() as said:
        try:
            stage = Usd.Stage.Open(str(path), Usd.Stage.LoadAll if load_all else Usd.Stage.LoadNone)
        except Tf.ErrorException as exc:
            raise InputError(f"{path}: not a readable USD file ({tf_message(exc)})") from exc
    if stage is None:
        raise InputError(f"{path}: not a readable USD file")
    errors = [str(e).strip() for e in stage.GetCompositionErrors()]
    if errors:
        more = f" (and {len(errors) - 3} more)" if len(errors) > 3 else ""
        raise InputError(f"{path}: the stage does not compose: {'; '.join(errors[:3])}{more}")
    if said:  # the character read from this stage says them (read_usd), once however often it was opened
        _OPENING_WARNINGS[stage] = said
    del layers
    return stage


#: USD's warnings while a stage opened (:func:`open_stage`), by stage, until :func:`read_usd` reads it
_OPENING_WARNINGS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _usd_says(path: Path, said: list[str]) -> str:
    """One warning line for USD's warnings about ``path`` (:func:`_usd_diagnostics`), the first three of them."""
    more = f" (and {len(said) - 3} more)" if len(said) > 3 else ""
    return f"{path}: USD says: {'; '.join(said[:3])}{more}"


@contextlib.contextmanager
def _usd_diagnostics():
    """USD's warnings while the block runs, as a list of their texts (de-duplicated, without USD's C++ function,
    source line and stage address), instead of USD printing them on stderr in its own format beside kirikomi's
    messages (a missing reference gave a raw 'Warning: in _ReportErrors at line 3326 of stage.cpp' line and then
    kirikomi's error saying the same). ``Tf.DiagnosticTrap`` catches them where usd-core has it (the installed
    one does), on this thread: USD's own worker threads, and an older usd-core without the trap, print theirs as
    before. Where the block raises, they are left to USD to print, as it would have."""
    from pxr import Tf

    said: list[str] = []
    trap = getattr(Tf, "DiagnosticTrap", None)
    if trap is None:
        yield said
        return
    with trap() as caught:
        yield said  # on an exception, the trap posts what it caught as USD would have (they may explain it)
        texts = dict.fromkeys(re.sub(r"\s*\((?:instantiating|recomposing) stage on stage @[^@]*@ <0x[0-9a-f]+>\)",
                                     "", " ".join(str(w.commentary).split())) for w in caught.GetWarnings())
        said.extend(t for t in texts if t)
        caught.ClearWarnings()  # taken: not posted again when the trap closes (errors still raise)


def export_layer(layer, tmp: str | os.PathLike, target: str | os.PathLike) -> None:
    """``layer.Export(tmp)`` (``tmp``: the temporary file of ``target``, see ``files.atomic_path``), a failure
    being an ``OSError`` naming ``target`` with USD's first message: a full disk made USD raise its whole C++
    diagnostic dump (65 'Error in ...' fragments in one batch unit's message)."""
    from pxr import Tf

    try:
        written = layer.Export(str(tmp))
    except Tf.ErrorException as exc:
        raise OSError(errno.EIO, f"USD could not write it ({tf_message(exc)})", str(target)) from None
    if not written:
        raise OSError(errno.EIO, "USD could not write it", str(target))


def tf_message(exc: Exception) -> str:
    """The first diagnostic of a ``Tf.ErrorException`` without USD's C++ function and source location."""
    try:
        raw = str(exc)
    except UnicodeDecodeError:  # USD's message quotes bytes of the file that are not UTF-8
        raw = "USD's message about it is not text"
    messages = re.findall(r"Error in '[^']*'[^:]*: '(.*?)'\s*(?=\n\s*Error in|$)", raw, flags=re.S)
    text = messages[0] if messages else raw
    text = re.sub(r"pxrInternal_v[0-9_]+__pxrReserved__::", "", " ".join(text.split()))
    return text[:400] or type(exc).__name__


#: the deepest brace nesting kirikomi opens in a text layer, and the deepest prim nesting in any layer: USD's
#: text parser and its spec traversals recurse once per level on the C++ stack, and a file nested ~20,000 deep
#: (a few hundred KB) crashes the process (a segfault, no message); characters nest a few dozen deep
MAX_NESTING = 2000
#: instanceable prims whose meshes are read (through their instance proxies); a character holds a few (a hair
#: asset, mirrored pigtails), a dressed set thousands of props, which would only fill the mesh budget
MAX_READ_INSTANCES = 256
#: what hides braces in USD text: strings, asset paths, comments. An unclosed one runs to the end of the file
#: (``\Z``), so the scan is linear: without that, each unclosed opener rescanned the rest (a 400 KB file of
#: ``/*`` took 197 s); USD's parser refuses such a file anyway
_USDA_SKIP = re.compile(rb'"""(?:\\.|[^\\])*?(?:"""|\Z)|\'\'\'(?:\\.|[^\\])*?(?:\'\'\'|\Z)|"(?:\\.|[^"\\\n])*"|'
                        rb"'(?:\\.|[^'\\\n])*'|@@@.*?(?:@@@|\Z)|@[^@\n]*@|#[^\n]*|//[^\n]*|/\*.*?(?:\*/|\Z)", re.S)


def usda_nesting(data: bytes) -> int:
    """The deepest ``{`` nesting of USD text ``data`` outside strings, asset paths and comments (prims,
    variant sets and dictionaries all count: an upper bound on the prim nesting)."""
    import numpy as np

    code = np.frombuffer(_USDA_SKIP.sub(b" ", data), dtype=np.uint8)
    steps = (code == ord("{")).astype(np.int32) - (code == ord("}"))
    return int(np.cumsum(steps).max(initial=0))


def _nesting_problem(file: str, where: str) -> str:
    """Why a layer file is too deeply nested for USD to open safely ("" when it is not): text layers are
    scanned before USD parses them (the parser is what crashes)."""
    from .resources import MAX_RESOURCE_BYTES, read_head, read_regular_file

    head = read_head(file, 5, where)
    if head.startswith(b"PK\x03\x04"):  # a .usdz: its stored text layers (compressed entries USD refuses)
        import io
        import zipfile

        raw = read_regular_file(file, where, limit=MAX_RESOURCE_BYTES)
        try:
            with zipfile.ZipFile(io.BytesIO(raw)) as package:
                # each stored entry once: a central directory whose thousands of entries all point at one 10 MB
                # member asked for 20 GB; all of them together can hold no more than the package itself
                entries, read = {}, 0
                for i in package.infolist():
                    if i.compress_type == zipfile.ZIP_STORED and i.filename.lower().endswith((".usda", ".usd")) \
                            and i.header_offset not in entries:
                        read += i.file_size
                        if read > len(raw):
                            raise InputError(f"{where}: its zip entries overlap (they hold more than the package's "
                                             f"{len(raw):,} bytes): not a package USD writes")
                        entries[i.header_offset] = i
                texts = [package.read(i) for i in entries.values()]
        except (zipfile.BadZipFile, OSError, ValueError, NotImplementedError):  # NotImplementedError: a zip version
            return ""  # not a package USD opens either: its own error names it
        depth = max((usda_nesting(t) for t in texts if t.startswith(b"#usda")), default=0)
    elif head == b"#usda":
        depth = usda_nesting(read_regular_file(file, where, limit=MAX_RESOURCE_BYTES))
    else:
        return ""
    if depth > MAX_NESTING:
        return (f"{where}: its scene description nests {depth} levels deep (over {MAX_NESTING}); USD's readers "
                "recurse once per level and would crash on it")
    return ""


def _prim_walk(layer) -> tuple[int, list[tuple[str, str]]]:
    """The deepest prim nesting of an opened layer (variants included), walked without recursion, and the files
    its value clips name, as (asset path, what) pairs: USD opens those too, but they are not composition
    dependencies, so the checks before USD opens anything must find them here."""
    deepest, stack, clips = 0, [(layer.pseudoRoot, 0)], []
    while stack:
        spec, depth = stack.pop()
        if depth > deepest:
            deepest = depth
            if deepest > MAX_NESTING:
                return deepest, clips
        if depth:
            clips += _clip_files(spec, layer)
        stack.extend((child, depth + 1) for child in spec.nameChildren)
        for variant_set in spec.variantSets.values():
            stack.extend((v.primSpec, depth + 1) for v in variant_set.variants.values())
    return deepest, clips


def _clip_files(spec, layer) -> list[tuple[str, str]]:
    """The files a prim spec's value clips name (the ``clips`` dictionary's clip sets, and the older
    ``clipAssetPaths`` / ``clipManifestAssetPath`` fields). A clip template (files named by a pattern over
    time) cannot be checked file by file before USD expands it: it is refused."""
    sets = []
    if spec.HasInfo("clips"):
        sets += [(str(name), dict(clip_set)) for name, clip_set in dict(spec.GetInfo("clips")).items()
                 if hasattr(clip_set, "items")]
    legacy = {field: spec.GetInfo(key) for key, field in (("clipAssetPaths", "assetPaths"),
                                                         ("clipManifestAssetPath", "manifestAssetPath"),
                                                         ("clipTemplateAssetPath", "templateAssetPath"))
              if spec.HasInfo(key)}
    if legacy:
        sets.append(("(clip fields)", legacy))
    out = []
    for name, clip_set in sets:
        if clip_set.get("templateAssetPath"):
            raise InputError(f"{layer.identifier}: the value clips '{name}' of {spec.path} name their files by a "
                             "template, which kirikomi cannot check before USD opens them; list them as assetPaths")
        assets = list(clip_set.get("assetPaths") or []) + [clip_set.get("manifestAssetPath")]
        for asset in assets:
            text = getattr(asset, "path", asset)
            if isinstance(text, str) and text:
                out.append((text, f"value clip of {spec.path}"))
    return out


def composed_layer_files(path: str | os.PathLike) -> list:
    """Every layer reachable from ``path`` by sublayers, references and payloads, each checked to be a
    regular file before it is opened (package-internal layers of a .usdz are read from the zip). Call it
    before anything else in USD opens the file's dependencies (``UsdUtils.ComputeAllDependencies`` too)."""
    from pxr import Ar, Sdf, Tf

    path = Path(path)
    from .resources import is_package_relative, read_head

    read_head(path, 1)  # the root itself: a regular file
    home = path.resolve().parent
    resolver = Ar.GetResolver()
    seen: set[str] = set()
    stack = [str(path.resolve())]
    layers = []
    while stack:
        name = stack.pop()
        if name in seen:
            continue
        seen.add(name)
        file = Sdf.Layer.SplitIdentifier(name)[0]  # the file itself, without its :SDF_FORMAT_ARGS:
        problem = "" if is_package_relative(file) else _nesting_problem(file, name)
        if problem:
            raise InputError(problem)
        try:
            layer = Sdf.Layer.FindOrOpen(name)
        except Tf.ErrorException as exc:
            # USD's parse errors quote the file: a layer outside the asset's folder (any file a sublayer names)
            # is not quoted, so that an asset cannot make kirikomi print what another file holds
            inside = is_package_relative(file) or Path(file).resolve().is_relative_to(home)
            why = tf_message(exc) if inside else "it lies outside the asset's folder, so its content is not quoted"
            raise InputError(f"{name}: not a readable USD layer ({why})") from exc
        if layer is None:
            continue  # unresolvable: the composition errors name it if the stage needs it
        deepest, clips = _prim_walk(layer)
        if deepest > MAX_NESTING:  # a binary layer, or text inside a .usdz
            raise InputError(f"{name}: its prims nest over {MAX_NESTING} levels deep; USD's spec traversals "
                             "recurse once per level and would crash on it")
        layers.append(layer)
        for dep, what in [*((d, "composed layer") for d in layer.GetCompositionAssetDependencies()), *clips]:
            # USD opens 'file:SDF_FORMAT_ARGS:k=v' as the file with arguments: the file is what is checked
            dep_file, arguments = Sdf.Layer.SplitIdentifier(dep)
            resolved = resolver.Resolve(layer.ComputeAbsolutePath(dep_file)).GetPathString()
            if not resolved or is_package_relative(resolved):  # missing, or inside a .usdz already checked
                continue
            read_head(resolved, 1, f"{layer.identifier}: {what} @{dep}@")
            stack.append(Sdf.Layer.CreateIdentifier(resolved, arguments) if arguments else resolved)
    return layers


def stage_roots(stage) -> list[Path]:
    """The folders, resolved, of every file the stage composes (a .usdz counts as its own file): a USD
    asset's textures and masks live beside its layers, and kirikomi reads them only there."""
    roots = set()
    for layer in stage.GetUsedLayers():
        real = layer.realPath
        if not layer.anonymous and real:
            roots.add(Path(os.path.realpath(package_file(real))).parent)
    return sorted(roots)


def authoring_roots(attribute) -> list[Path]:
    """The folders a path held by ``attribute`` (a ``Usd.Attribute``) may be read from: that of the layer whose
    opinion gives it its default value, and the stage's root layer's (a ``looks/mat.usda`` naming
    ``../textures/skin.png`` beside the root asset). A .usdz's layer gives the package's folder."""
    from pxr import Usd

    def folder(layer) -> list[Path]:
        real = layer.realPath
        return [Path(os.path.realpath(package_file(real))).parent] if real and not layer.anonymous else []

    root = folder(attribute.GetStage().GetRootLayer())
    for spec in attribute.GetPropertyStack(Usd.TimeCode.Default()):
        if spec.HasDefaultValue():
            return sorted(set(folder(spec.layer) + root))
    return root


def checked_asset_file(asset, attribute, where: str) -> str:
    """The resolved file of a USD asset path that kirikomi reads itself (a texture, a mask), held by
    ``attribute`` (a ``Usd.Attribute``): inside the folder of the layer that authored the value or of the root
    layer (:func:`authoring_roots`; a stage without files on disk: its layers' folders), or inside a .usdz
    package there; else refused. A layer that sublayers a file elsewhere must not make that folder's files
    readable through a path it names itself.
    """
    from .resources import inside, is_package_relative

    roots = authoring_roots(attribute) or stage_roots(attribute.GetStage())
    resolved = asset.resolvedPath if asset is not None else ""
    if not resolved:
        raise InputError(f"{where} @{asset.path if asset is not None else ''}@ cannot be found")
    if is_package_relative(resolved):  # inside a .usdz: read through Ar from the checked package
        inside(package_file(resolved), roots, f"{where} @{asset.path}@")
        return resolved
    return str(inside(resolved, roots, f"{where} @{asset.path}@"))


def read_asset_bytes(resolved: str, where: str, limit: int) -> bytes:
    """Bytes of a file :func:`checked_asset_file` returned: a regular file, or an entry of a .usdz package."""
    from .resources import is_package_relative, read_regular_file

    if not is_package_relative(resolved):
        return read_regular_file(resolved, where, limit=limit)
    from pxr import Ar

    handle = Ar.GetResolver().OpenAsset(Ar.ResolvedPath(resolved))
    if not handle:
        raise InputError(f"{where}: cannot be read from its package")
    if handle.GetSize() > limit:
        raise InputError(f"{where}: {handle.GetSize()} bytes is more than kirikomi reads for one file ({limit})")
    return bytes(handle.GetBuffer())


def _values(value, dtype, columns: int | None, where: str) -> np.ndarray:
    """A USD array value as a numpy array of ``dtype``, shape (N, columns) or (N,); refused naming ``where``
    when it is not one (an attribute of a type USD does not know, or of the wrong shape)."""
    try:
        out = np.asarray(value, dtype=dtype)
        out = out.reshape(-1, columns) if columns else out.reshape(-1)
    except (TypeError, ValueError, OverflowError) as exc:
        raise InputError(f"{where} holds {str(value)[:60]!r}, not an array of "
                         f"{f'{columns}-vectors' if columns else 'numbers'}") from exc
    return out


def _material_color(material, warnings: list[str], decoded: dict | None = None) -> tuple[tuple[float, float, float],
                                                                               np.ndarray | None]:
    """(diffuse colour, diffuse texture (H, W, 3) float32 linear or None) of a UsdPreviewSurface material."""
    _, _, _, UsdShade = _pxr()
    shader = material.ComputeSurfaceSource()[0] if material else None
    color, texture = (0.8, 0.8, 0.8), None

    def rgb(inp, default):
        """An input's value as three finite floats; anything else only costs the preview its colour."""
        value = inp.Get() if inp else None
        if value is None:
            return default
        try:
            out = tuple(float(c) for c in list(value)[:3])
        except (TypeError, ValueError):
            out = ()
        if len(out) != 3 or not all(np.isfinite(out)):
            warnings.append(f"{material.GetPath()}: {inp.GetFullName()} is {str(value)[:40]!r}, not a colour; "
                            f"the preview uses {default}")
            return default
        return out

    if shader:
        inp = shader.GetInput("diffuseColor")
        if inp:
            color = rgb(inp, color)
            sources = inp.GetConnectedSources()[0] if inp.HasConnectedSource() else []
            for src in sources:
                tex = UsdShade.Shader(src.source.GetPrim())
                if tex and tex.GetIdAttr().Get() == "UsdUVTexture":
                    texture = _read_texture(tex, warnings, decoded)
                    color = rgb(tex.GetInput("scale"), (1.0, 1.0, 1.0))
    return color, texture


def _read_texture(shader, warnings: list[str], decoded: dict | None = None) -> np.ndarray | None:
    """The image of a UsdUVTexture, linear float32, at most 1024 px; None (with a warning) when it cannot be
    found, decoded or read where it lies (:func:`checked_asset_file`)."""
    from ..render.images import decode_texture
    from .resources import MAX_RESOURCE_BYTES, image_problem

    file_input = shader.GetInput("file")
    asset = file_input.Get() if file_input else None
    if asset is None or not asset.path:
        return None
    where = f"{shader.GetPrim().GetStage().GetRootLayer().identifier}: {shader.GetPath()}.inputs:file"
    if not asset.resolvedPath:
        warnings.append(f"{where} @{asset.path}@ cannot be found; the preview shows the material's colour")
        return None
    try:
        resolved = checked_asset_file(asset, file_input.GetAttr(), where)
    except InputError as exc:  # outside the folders it may be read from: never read, the colour stands in
        warnings.append(f"{exc}; the preview shows the material's colour")
        return None
    space = shader.GetInput("sourceColorSpace")
    srgb = not (space and space.Get() == "raw")
    if decoded is not None and (resolved, srgb) in decoded:  # one decode per file, however many materials use it
        return decoded[(resolved, srgb)]
    data = read_asset_bytes(resolved, f"{where} @{asset.path}@", MAX_RESOURCE_BYTES)
    problem = image_problem(data)
    texture = None
    if problem:
        warnings.append(f"{where} @{asset.path}@ {problem}; the preview shows the material's colour")
    else:
        texture = decode_texture(data, srgb=srgb)
        if texture is None:
            warnings.append(f"{where} @{asset.path}@ is not an image the preview can decode")
    if decoded is not None:
        decoded[(resolved, srgb)] = texture
    return texture


def _display_colour(prim, points: np.ndarray, tris: np.ndarray, corners: np.ndarray, polygon_of_tri: np.ndarray,
                    n_faces: int, n_corners: int, warnings: list[str], where: str) -> tuple[np.ndarray, bool] | None:
    """The mesh's ``primvars:displayColor`` as (its area-weighted mean, shape (3,), linear RGB; whether it varies
    over the mesh; ``character.mean_tint``), or None (none authored, white, or of a size its interpolation does
    not match: then said).

    Args:
        points: shape (V, 3), the mesh's points (any one space); tris, corners: shape (F, 3), the triangles'
            point and face-vertex indices; polygon_of_tri: shape (F,), each triangle's polygon.
    """
    from pxr import UsdGeom

    primvar = UsdGeom.PrimvarsAPI(prim).GetPrimvar("displayColor")
    if not primvar or not primvar.HasValue() or not len(tris):
        return None
    try:
        values = _values(primvar.ComputeFlattened(), np.float64, 3, f"{where} primvars:displayColor")
    except InputError as exc:
        warnings.append(f"{exc}; the display colour is ignored")
        return None
    interpolation = primvar.GetInterpolation()
    per_triangle = None
    if interpolation == UsdGeom.Tokens.constant and len(values) >= 1:
        per_triangle = np.broadcast_to(values[0], (len(tris), 3))
    elif interpolation == UsdGeom.Tokens.uniform and len(values) == n_faces:
        per_triangle = values[polygon_of_tri]
    elif interpolation in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(values) == len(points):
        per_triangle = values[tris].mean(axis=1)
    elif interpolation == UsdGeom.Tokens.faceVarying and len(values) == n_corners:
        per_triangle = values[corners].mean(axis=1)
    if per_triangle is None:
        warnings.append(f"{where} primvars:displayColor: {len(values)} values do not fit its '{interpolation}' "
                        "interpolation; the display colour is ignored")
        return None
    return mean_tint(points, tris, per_triangle)


def _authored_normals(mesh, prim, n_points: int, n_corners: int, where: str,
                      warnings: list[str]) -> tuple[np.ndarray, str] | None:
    """The mesh's authored normals (``primvars:normals`` over ``normals``, as USD ranks them) in its local
    space, shape (n_points, 3) with kind "vertex" or (n_corners, 3) with kind "corner" (face-varying), float64;
    None where none are authored or they fit neither count (the renderer then computes smooth ones). Artists
    edit face normals for clean toon shading, so computed ones would shade a character differently."""
    from pxr import UsdGeom

    primvar = UsdGeom.PrimvarsAPI(prim).GetPrimvar("normals")
    if primvar and primvar.HasValue():
        raw, interp = primvar.ComputeFlattened(), primvar.GetInterpolation()
    else:
        attr = mesh.GetNormalsAttr()
        if not attr or not attr.HasValue():
            return None
        raw, interp = attr.Get(), mesh.GetNormalsInterpolation()
    try:
        values = _values(raw, np.float64, 3, f"{where} normals")
    except InputError as exc:
        warnings.append(f"{exc}; normals are computed instead")
        return None
    if not np.isfinite(values).all():
        warnings.append(f"{where} normals: not all finite; normals are computed instead")
        return None
    if interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(values) == n_points:
        return values, "vertex"
    if interp == UsdGeom.Tokens.faceVarying and len(values) == n_corners:
        return values, "corner"
    return None


def read_usd(path: str | os.PathLike, time: float | None = None, stage=None) -> Character:
    """Load a USD file into a :class:`Character` (world space).

    Args:
        time: seconds to evaluate xforms and points at (times the stage's timeCodesPerSecond gives the
            time code); None: the default time, the rest pose (kept in ``rest_vertices`` when a time is
            given). Meshes bound to a UsdSkel skeleton are skinned by it at that time.
        stage: the stage of ``path`` when the caller has opened it already (:func:`open_stage`); else it is
            opened here.
    """
    from pxr import Tf

    path = Path(path)
    stage = stage if stage is not None else open_stage(path)
    with _usd_diagnostics() as said:  # what USD warns of while it evaluates (bindings without their API ...)
        try:
            character = _read_stage(stage, path, time)
        except Tf.ErrorException as exc:  # USD refusing data it cannot evaluate (skinning, xforms ...)
            raise InputError(f"{path}: USD cannot evaluate the stage ({tf_message(exc)})") from exc
    said = [*_OPENING_WARNINGS.pop(stage, []), *said]
    if said:
        character.warnings.append(_usd_says(path, list(dict.fromkeys(said))))
    return character


def _read_stage(stage, path: Path, time: float | None) -> Character:
    Sdf, Usd, UsdGeom, UsdShade = _pxr()
    up = UsdGeom.GetStageUpAxis(stage)
    world_up = np.array([0.0, 0.0, 1.0]) if up == UsdGeom.Tokens.z else np.array([0.0, 1.0, 0.0])
    forward = np.array([0.0, -1.0, 0.0]) if up == UsdGeom.Tokens.z else np.array([0.0, 0.0, 1.0])
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    if not (np.isfinite(mpu) and mpu > 0):
        raise InputError(f"{path}: metersPerUnit is {mpu}; it must be a finite number > 0")
    tcps = float(stage.GetTimeCodesPerSecond())
    if time is not None and not (np.isfinite(tcps) and tcps > 0):
        raise InputError(f"{path}: timeCodesPerSecond is {tcps}; it must be a finite number > 0")
    warnings: list[str] = []
    if up not in (UsdGeom.Tokens.y, UsdGeom.Tokens.z):
        warnings.append(f"{path}: upAxis is '{up}', which USD does not define (Y or Z); read as Y")
    seconds = time
    if time is not None:
        time = float(time) * stage.GetTimeCodesPerSecond()
    cache = UsdGeom.XformCache(Usd.TimeCode.Default())
    posed_cache = UsdGeom.XformCache(Usd.TimeCode(time)) if time is not None else cache
    code = Usd.TimeCode(time) if time is not None else Usd.TimeCode.Default()
    materials: list[Material] = []
    material_index: dict[str, int] = {}
    decoded_textures: dict = {}  # by (resolved file, sRGB): one decode per file
    parts: list[MeshPart] = []
    head_hint = HeadHint(up=world_up.copy(), forward=forward)

    skel = _SkelInfo(stage, code)
    from ..usd_schema import HIGHLIGHT_API, stored_sphere

    highlight = None  # a kirikomi layer's highlight prim, found on the way (find_highlight_prim's first)
    display_coloured: list[tuple[str, np.ndarray]] = []  # (mesh without a material, its mean varying displayColor)
    loaded_triangles = loaded_points = 0
    instances: list[str] = []  # instanceable prims whose meshes are read through their instance proxies
    unread: list[str] = []  # those past MAX_READ_INSTANCES, whose meshes are not
    # instance proxies too: hair referenced as an instanceable asset lives in a prototype Traverse() skips
    prims = iter(Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies()))
    for prim in prims:  # parents first: a prim's depth is checked before any query of its ancestors
        # references compose depth across prims of layers that are each shallow: USD's own transform and
        # visibility queries recurse up the composed path
        if prim.GetPath().pathElementCount > MAX_NESTING:
            raise InputError(f"{path}: its composed prims nest over {MAX_NESTING} levels deep; USD's transform "
                             "queries recurse once per level and would crash on it")
        if highlight is None and prim.HasAPI(HIGHLIGHT_API):
            highlight = prim
        if prim.IsInstance():
            if len(instances) >= MAX_READ_INSTANCES:  # a set dressed with instanced props: the character's
                unread.append(str(prim.GetPath()))  # own instances come first in a file that holds one
                prims.PruneChildren()
                continue
            instances.append(str(prim.GetPath()))
        if prim.IsA(UsdGeom.Imageable) and UsdGeom.Imageable(prim).ComputeVisibility() == UsdGeom.Tokens.invisible:
            continue
        if not prim.IsA(UsdGeom.Mesh):
            continue
        mesh = UsdGeom.Mesh(prim)
        where = f"{path}: mesh {prim.GetPath()}"
        points = mesh.GetPointsAttr().Get()
        posed_points = mesh.GetPointsAttr().Get(code) if time is not None else None
        counts = mesh.GetFaceVertexCountsAttr().Get()
        indices = mesh.GetFaceVertexIndicesAttr().Get()
        if points is None or counts is None or indices is None:
            continue
        pts = _values(points, np.float64, 3, f"{where} points")
        if len(pts) == 0:
            continue
        if posed_points is not None:
            posed_points = _values(posed_points, np.float64, 3, f"{where} points (at the asked time)")
        counts_np = _values(counts, np.int64, None, f"{where} faceVertexCounts")
        indices = _values(indices, np.int64, None, f"{where} faceVertexIndices")
        if counts_np.min(initial=0) < 0 or int(counts_np.sum()) != len(indices):
            raise InputError(f"{path}: mesh {prim.GetPath()} has faceVertexCounts that add up to "
                             f"{int(counts_np.sum())} (smallest {int(counts_np.min(initial=0))}), but "
                             f"{len(indices)} faceVertexIndices; they must match")
        tris, corners, polygon_of_tri = _triangulate(counts_np, np.asarray(indices))
        if len(tris) and (tris.max() >= len(pts) or tris.min() < 0):
            raise InputError(f"{path}: mesh {prim.GetPath()} has faceVertexIndices outside its {len(pts)} points")
        display_colour = _display_colour(prim, pts, tris, corners, polygon_of_tri, len(counts_np), len(indices),
                                         warnings, where)
        # the glTF reader's budget: composition multiplies meshes (a 470 KB layer of 2,000 internal references
        # to one mesh took 2.3 GB and minutes), so the composed triangles and points count
        loaded_triangles += len(tris)
        loaded_points += len(pts)
        check_memory(loaded_triangles * BYTES_PER_TRIANGLE + loaded_points * BYTES_PER_VERTEX,
                     f"{path}: {loaded_triangles:,} triangles and {loaded_points:,} points so far (at mesh "
                     f"{prim.GetPath()}; a mesh referenced or instanced several times counts for each)",
                     "simplify the asset or load fewer instances")
        if mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded:
            tris = tris[:, ::-1]
            corners = corners[:, ::-1]
        m = np.asarray(cache.GetLocalToWorldTransform(prim), dtype=np.float64)  # row-vector convention
        rest = None
        with np.errstate(invalid="ignore", over="ignore"):  # NaN or inf points: skipped with their triangles later
            skinned = skel.skin(prim, points, time is not None)
            if skinned is not None:
                # UsdSkel: points are skinned in skeleton space, then placed by the skeleton's world transform
                pts, rest, skin_joints, skin_weights = skinned
            elif time is not None:
                mp = np.asarray(posed_cache.GetLocalToWorldTransform(prim), dtype=np.float64)
                src = np.asarray(posed_points if posed_points is not None and len(posed_points) == len(pts)
                                 else points, dtype=np.float64)
                rest = pts @ m[:3, :3] + m[3, :3]
                pts = src @ mp[:3, :3] + mp[3, :3]
            else:
                pts = pts @ m[:3, :3] + m[3, :3]
        if skinned is None:
            skin_joints = skin_weights = None
        if np.linalg.det(m[:3, :3]) < 0:
            tris = tris[:, ::-1]
            corners = corners[:, ::-1]

        # UV sets: st, and kirikomi:st where we generated one; any face-varying set unwelds the mesh
        uv_sets: dict[str, tuple[np.ndarray, str]] = {}
        for name in ("st", "kirikomi:st"):
            pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar(name)
            if pv and pv.HasValue():
                try:
                    values = _values(pv.ComputeFlattened(), np.float64, 2, f"{where} primvars:{name}")
                except InputError as exc:  # a UV set of another shape or type: read the mesh without it
                    warnings.append(f"{exc}; the UV set is ignored")
                    continue
                interp = pv.GetInterpolation()
                if interp == UsdGeom.Tokens.faceVarying and len(values) == len(indices):
                    uv_sets[name] = (values, "corner")
                elif interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(values) == len(points):
                    uv_sets[name] = (values, "vertex")
        normal_set = None if skinned is not None or posed_points is not None else _authored_normals(
            mesh, prim, len(points), len(indices), where, warnings)
        vertex_of_new = None
        if any(kind == "corner" for _, kind in uv_sets.values()) or (normal_set is not None
                                                                      and normal_set[1] == "corner"):
            vertex_of_new = tris.reshape(-1)
            pts = pts[vertex_of_new]
            rest = rest[vertex_of_new] if rest is not None else None
            if skin_joints is not None:
                skin_joints, skin_weights = skin_joints[vertex_of_new], skin_weights[vertex_of_new]
            tris = np.arange(len(pts)).reshape(-1, 3)
        per_vertex: dict[str, np.ndarray] = {}
        for name, (values, kind) in uv_sets.items():
            if kind == "corner":
                v = values[corners.reshape(-1)]
            elif vertex_of_new is not None:
                v = values[vertex_of_new]
            else:
                v = values
            per_vertex[name] = np.stack([v[:, 0], 1.0 - v[:, 1]], axis=1)  # st (v up) -> image (v down)
        uvs = per_vertex.pop("st", None)
        normals = None
        if normal_set is not None:  # rotated as the points were placed (the inverse transpose, for any scale)
            values, kind = normal_set
            n = values[corners.reshape(-1)] if kind == "corner" else (
                values[vertex_of_new] if vertex_of_new is not None else values)
            placed = mp if time is not None else m
            normals = n @ np.linalg.inv(placed[:3, :3]).T if abs(np.linalg.det(placed[:3, :3])) > 1e-300 else None

        def material_of(bound_prim) -> int:
            mat_prim = UsdShade.MaterialBindingAPI(bound_prim).ComputeBoundMaterial()[0]
            if not mat_prim:
                return -1
            key = str(mat_prim.GetPath())
            if key not in material_index:
                material_index[key] = len(materials)
                color, texture = _material_color(mat_prim, warnings, decoded_textures)
                materials.append(Material(mat_prim.GetPath().name, color, texture))
            return material_index[key]

        whole_path = str(prim.GetPath())

        def shown_colour(material: int, colour=display_colour, mesh=whole_path) -> int:
            """``material``, or where there is none the mesh's displayColor (what renderers show then)."""
            if material >= 0 or colour is None:
                return material
            if colour[1]:
                display_coloured.append((mesh, colour[0]))
            return tinted(materials, None, colour[0], "displayColor")

        material_subsets = UsdShade.MaterialBindingAPI(prim).GetMaterialBindSubsets()
        bound = material_of(prim)
        whole = MeshPart(name=prim.GetName(), path=str(prim.GetPath()), vertices=pts, faces=tris, uvs=uvs,
                         normals=normals, material=bound if material_subsets else shown_colour(bound),
                         usd_path=str(prim.GetPath()),
                         corner_index=corners, corner_count=len(indices), extra_uvs=per_vertex, rest_vertices=rest,
                         skin_joints=skin_joints, skin_weights=skin_weights, polygons=polygon_of_tri)
        # hair a kirikomi layer split out of this mesh (found inside a shared mesh by skin weights or geometry)
        hair_subsets = [g for g in UsdGeom.Subset.GetAllGeomSubsets(UsdGeom.Imageable(prim))
                        if g.GetFamilyNameAttr().Get() == HAIR_SUBSET_FAMILY]
        if not material_subsets and not hair_subsets:
            parts.append(whole)
            continue
        # one part per material subset (DCC exports put several materials on one mesh), a kirikomi hair subset
        # carved out of them first; faces left over stay in a part named after the mesh
        material_of_tri = np.full(len(tris), whole.material, dtype=np.int64)
        for subset in material_subsets:
            faces_in = _values(subset.GetIndicesAttr().Get() or [], np.int64, None, f"{subset.GetPath()} indices")
            material_of_tri[np.isin(polygon_of_tri, faces_in)] = material_of(subset.GetPrim())
        claimed = np.zeros(len(tris), dtype=bool)
        for subset in [*hair_subsets, *material_subsets]:
            faces_in = _values(subset.GetIndicesAttr().Get() or [], np.int64, None, f"{subset.GetPath()} indices")
            sel = np.isin(polygon_of_tri, faces_in) & ~claimed
            if not sel.any():
                continue
            claimed |= sel
            sub = whole.subset(sel, f"{prim.GetName()}_{subset.GetPrim().GetName()}", str(subset.GetPath()))
            sub.material = int(np.bincount(material_of_tri[sel] + 1).argmax()) - 1  # its triangles' material
            sub.usd_path = str(subset.GetPath())
            sub.usd_mesh_path = str(prim.GetPath())
            parts.append(sub)
        if (~claimed).any():
            rest_part = whole.subset(~claimed, prim.GetName(), str(prim.GetPath()))
            rest_part.usd_path = str(prim.GetPath())
            rest_part.usd_mesh_path = ""
            rest_part.material = shown_colour(rest_part.material)  # faces no subset binds show displayColor
            parts.append(rest_part)

    if display_coloured:
        warnings.append(f"{path}: {len(display_coloured)} mesh{'es' if len(display_coloured) > 1 else ''} without a "
                        f"material {'show' if len(display_coloured) > 1 else 'shows'} a primvars:displayColor that "
                        f"varies, read as its mean over the surface ({tint_summary(display_coloured)}): a gradient "
                        "previews flat, and the automatic band colour follows the mean")
    head = next((k for k, j in enumerate(skel.joints) if is_head_joint_name(j.name)), None)
    if head is not None:
        j = skel.joints[head]
        head_hint.joint_position = j.rest[:3, 3].copy()
        head_hint.joint_name = j.name
        head_hint.joint_reason = f"UsdSkel joint '{j.name}'"
        head_hint.motion = j.posed @ np.linalg.inv(j.rest)
    for prim in stage.Traverse() if head is None else ():
        if is_head_joint_name(prim.GetName()) and prim.IsA(UsdGeom.Xformable) and not prim.IsA(UsdGeom.Mesh):
            m = np.asarray(cache.GetLocalToWorldTransform(prim), dtype=np.float64)
            mp = np.asarray(posed_cache.GetLocalToWorldTransform(prim), dtype=np.float64)
            head_hint.motion = (np.linalg.inv(m) @ mp).T  # row-vector matrices -> column convention
            head_hint.joint_position = m[3, :3].copy()
            head_hint.joint_name = str(prim.GetPath())
            head_hint.joint_reason = f"rig name '{prim.GetName()}'"
            break

    default = stage.GetDefaultPrim()
    root = str(default.GetPath()) if default else ""
    if not root:
        roots = [p for p in stage.GetPseudoRoot().GetChildren() if p.IsDefined()]
        root = str(roots[0].GetPath()) if roots else ""
    if unread:
        warnings.append(f"{path}: {len(unread)} instanceable prims past the first {MAX_READ_INSTANCES} are not read "
                        f"(from {unread[0]}); hair under them is not found")
    read_under = [i for i in instances if any(p.path.startswith(i + "/") for p in parts)]
    return Character(source=str(path), format="usd", parts=parts, materials=materials, world_up=world_up,
                     meters_per_unit=mpu, head_hint=head_hint, usd_root=root, time=seconds, joints=skel.joints,
                     warnings=warnings, stored_sphere=stored_sphere(highlight) if highlight is not None else None,
                     usd_instances=read_under)


class _SkelInfo:
    """UsdSkel bindings of a stage: which meshes are skinned by which skeleton, and its joints.

    Joints of every skeleton become :class:`~kirikomi_assets.character.Joint` (named by the last path
    component, world matrices in the column convention at rest and at the evaluated time).
    """

    def __init__(self, stage, code):
        from ..character import Joint

        self.code = code
        self.joints: list[Joint] = []
        self.targets: dict[str, tuple] = {}
        # asked by schema name, so that a stage without a skeleton does not import pxr.UsdSkel (~4 ms)
        roots = [prim for prim in stage.Traverse() if prim.IsA("SkelRoot")]
        if not roots:
            return
        from pxr import Usd, UsdGeom, UsdSkel

        cache = UsdSkel.Cache()
        for prim in roots:
            root = UsdSkel.Root(prim)
            cache.Populate(root, Usd.PrimDefaultPredicate)
            for binding in cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate):
                query = cache.GetSkelQuery(binding.GetSkeleton())
                order = [str(t) for t in query.GetJointOrder()]
                offset = len(self.joints)
                skel_prim = binding.GetSkeleton().GetPrim()
                xf_rest = UsdGeom.XformCache(Usd.TimeCode.Default())
                xf_posed = UsdGeom.XformCache(code)
                skel_rest = np.asarray(xf_rest.GetLocalToWorldTransform(skel_prim), dtype=np.float64)
                skel_posed = np.asarray(xf_posed.GetLocalToWorldTransform(skel_prim), dtype=np.float64)
                rest_joint = np.asarray(query.ComputeJointWorldTransforms(xf_rest))  # time from the cache
                posed_joint = np.asarray(query.ComputeJointWorldTransforms(xf_posed))
                where = f"skeleton {skel_prim.GetPath()}"
                if len(rest_joint) != len(order) or len(posed_joint) != len(order):
                    raise InputError(f"{where}: its {len(order)} joints have {len(rest_joint)} transforms "
                                     "(restTransforms or bindTransforms missing or of another length)")
                index = {name: k for k, name in enumerate(order)}
                if len(index) != len(order):
                    raise InputError(f"{where}: a joint is listed twice in its joints")
                for k, name in enumerate(order):
                    up = name.rsplit("/", 1)[0] if "/" in name else None
                    if up is not None and up not in index:
                        raise InputError(f"{where}: joint '{name}' names a parent '{up}' that is not among its joints "
                                         "(UsdSkel joint paths list every ancestor)")
                    parent = index[up] + offset if up is not None else -1
                    # row-vector (USD) world matrices -> column convention
                    self.joints.append(Joint(name=name.rsplit("/", 1)[-1], node=-1, parent=parent,
                                             rest=rest_joint[k].T.copy(), posed=posed_joint[k].T.copy()))
                for target in binding.GetSkinningTargets():
                    self.targets[str(target.GetPrim().GetPath())] = (query, target, offset, skel_rest, skel_posed)

    def skin(self, prim, points, posed: bool):
        """(posed points, rest points or None, joints (V, K), weights (V, K)) in world space, or None."""
        from pxr import Usd, Vt

        entry = self.targets.get(str(prim.GetPath()))
        if entry is None:
            return None
        query, target, offset, skel_rest, skel_posed = entry
        if not target.HasJointInfluences():
            return None

        def skinned(code, skel_world):
            xf = query.ComputeSkinningTransforms(code)
            pts = Vt.Vec3fArray(points)
            if not target.ComputeSkinnedPoints(xf, pts, code):
                return None
            p = np.asarray(pts, dtype=np.float64)
            return p @ skel_world[:3, :3] + skel_world[3, :3]

        rest = skinned(Usd.TimeCode.Default(), skel_rest)
        if rest is None:
            return None
        now = skinned(self.code, skel_posed) if posed else rest
        indices, weights = target.ComputeJointInfluences()
        n = target.GetNumInfluencesPerComponent()
        joints = np.asarray(indices, dtype=np.int64).reshape(-1, n)
        local_order = target.GetJointOrder()
        if local_order:  # the mesh names its own joint order: map it onto the skeleton's
            skel_order = [str(t) for t in query.GetJointOrder()]
            remap = np.array([skel_order.index(str(t)) if str(t) in skel_order else 0 for t in local_order])
            joints = remap[joints]
        w = np.asarray(weights, dtype=np.float64).reshape(-1, n)
        if target.IsRigidlyDeformed():
            joints = np.repeat(joints, len(points), axis=0)
            w = np.repeat(w, len(points), axis=0)
        return now, (rest if posed else None), joints + offset, w


class UsdLoader:
    """Loader plugin for USD: usda (text), usdc (crate), usdz (zip package)."""

    name = "usd"
    extensions = (".usd", ".usda", ".usdc", ".usdz")

    @staticmethod
    def identify(head: bytes, path: Path) -> bool:
        if head.startswith(b"#usda") or head.startswith(b"PXR-USDC"):
            return True
        # usdz is a zip whose first entry is a USD layer
        return head.startswith(b"PK\x03\x04") and re.search(rb"\.usd[ac]?", head[30:200]) is not None

    @staticmethod
    def load(path: Path, time: float | None = None) -> Character:
        return read_usd(path, time=time)


# ---------------------------------------------------------------------------------------------------
# Writing geometry (the demo as .usda, and glTF sources converted for the parameter layer)
# ---------------------------------------------------------------------------------------------------
def assign_usd_paths(character: Character, root: str = "/Character") -> None:
    """Give every part a unique prim path under ``root`` (for geometry converted to USD)."""
    used: set[str] = set()
    for part in character.parts:
        base = prim_name(part.name)
        name, k = base, 1
        while name in used:
            k += 1
            name = f"{base}_{k}"
        used.add(name)
        part.usd_path = f"{root}/{name}"
    character.usd_root = root


#: the root layer documentation of :func:`write_usd_geometry`'s files: kirikomi's mark
#: (:func:`kirikomi_assets.files.written_by_kirikomi`)
GEOMETRY_DOCUMENTATION = "Character geometry, written by kirikomi_assets."
#: where :func:`write_usd_geometry` puts base colour textures, relative to the geometry file
TEXTURE_FOLDER = "textures"


def _write_texture(image: np.ndarray, path: Path) -> Path:
    """A base colour texture (H, W, 3) float32 linear RGB as an 8-bit sRGB PNG, atomically."""
    from PIL import Image

    from ..files import png_mark
    from ..srgb import linear_to_srgb

    rgb8 = np.round(linear_to_srgb(np.asarray(image)[..., :3]) * 255.0).astype(np.uint8)
    with atomic_path(path) as tmp:
        Image.fromarray(rgb8, mode="RGB").save(tmp, format="PNG", optimize=True, pnginfo=png_mark())
    return path


def sdf_attribute(prim, name: str, type_name: str, value=None, uniform: bool = False, connect: str | None = None):
    """An attribute spec ``name`` on ``prim`` (an ``Sdf.PrimSpec``) of ``Sdf.ValueTypeNames.<type_name>``, with its
    default ``value`` and/or a connection to the property path ``connect``: how every layer kirikomi writes
    authors an attribute (the geometry, the setup layer, the bake layer)."""
    from pxr import Sdf

    spec = Sdf.AttributeSpec(prim, name, getattr(Sdf.ValueTypeNames, type_name),
                             Sdf.VariabilityUniform if uniform else Sdf.VariabilityVarying)
    if value is not None:
        spec.default = value
    if connect is not None:
        spec.connectionPathList.explicitItems.append(Sdf.Path(connect))
    return spec


def _prim(layer, path: str, type_name: str):
    """A ``def`` prim spec of ``type_name`` at ``path`` (its parents made as ``over`` where missing)."""
    from pxr import Sdf

    spec = Sdf.CreatePrimInLayer(layer, path)
    spec.specifier = Sdf.SpecifierDef
    spec.typeName = type_name
    return spec


def _shader(layer, path: str, shader_id: str):
    shader = _prim(layer, path, "Shader")
    sdf_attribute(shader, "info:id", "Token", shader_id, uniform=True)
    return shader


def _textured_surface(layer, material_path: str, surface, mat, texture_file: str) -> None:
    """Connect ``surface``'s ``inputs:diffuseColor`` to a ``UsdUVTexture`` of ``texture_file`` read through a
    ``UsdPrimvarReader_float2`` of ``st`` (the UsdPreviewSurface network DCCs and usdview understand); the
    material's base colour factor becomes the texture's ``scale``, as glTF multiplies them."""
    from pxr import Gf, Sdf

    material = layer.GetPrimAtPath(material_path)
    sdf_attribute(material, "inputs:frame:stPrimvarName", "String", "st")  # Sdr: varname is a string
    reader = _shader(layer, f"{material_path}/PrimvarReader_st", "UsdPrimvarReader_float2")
    sdf_attribute(reader, "inputs:varname", "String", connect=f"{material_path}.inputs:frame:stPrimvarName")
    sdf_attribute(reader, "outputs:result", "Float2")
    texture = _shader(layer, f"{material_path}/BaseColorTexture", "UsdUVTexture")
    sdf_attribute(texture, "inputs:file", "Asset", Sdf.AssetPath(texture_file))
    sdf_attribute(texture, "inputs:st", "Float2", connect=f"{material_path}/PrimvarReader_st.outputs:result")
    sdf_attribute(texture, "inputs:sourceColorSpace", "Token", "sRGB")
    for wrap in ("wrapS", "wrapT"):  # glTF's default sampler repeats
        sdf_attribute(texture, f"inputs:{wrap}", "Token", "repeat")
    sdf_attribute(texture, "inputs:scale", "Float4", Gf.Vec4f(*map(float, mat.base_color), 1.0))
    sdf_attribute(texture, "outputs:rgb", "Float3")
    sdf_attribute(surface, "inputs:diffuseColor", "Color3f", connect=f"{material_path}/BaseColorTexture.outputs:rgb")


def write_usd_geometry(character: Character, path: str | os.PathLike,
                       written: list[Path] | None = None) -> Path:
    """Write the character's meshes (world space, flattened) with materials to a USD file, atomically.

    Parts need ``usd_path`` set (see :func:`assign_usd_paths`). UVs are written as ``primvars:st``
    with v flipped back to USD's v-up convention. A material with a base colour texture gets a
    ``UsdUVTexture`` network reading ``st`` (:func:`_textured_surface`), its image written as an sRGB PNG to
    ``textures/<material>.png`` beside ``path`` (``written`` collects the texture files); others get a
    plain ``diffuseColor``.

    The layer is authored with Sdf specs (what UsdGeom and UsdShade would author: the same file), so writing
    it imports neither schema module nor builds a stage: ~45 ms of a short command.
    """
    from pxr import Gf, Sdf, Vt

    from ..naming import file_stem

    if not character.usd_root:
        assign_usd_paths(character)
    path = Path(path)
    with atomic_path(path) as tmp:
        layer = Sdf.Layer.CreateAnonymous(path.suffix or ".usdc")
        pseudo_root = layer.pseudoRoot
        pseudo_root.SetInfo("upAxis", "Z" if abs(character.world_up[2]) > 0.5 else "Y")
        pseudo_root.SetInfo("metersPerUnit", float(character.meters_per_unit))
        root = _prim(layer, character.usd_root, "Xform")
        layer.defaultPrim = root.name
        root.SetInfo("kind", "component")
        mat_scope = f"{character.usd_root}/Materials"
        _prim(layer, mat_scope, "Scope")
        material_paths: list[str] = []
        texture_names: set[str] = set()
        texture_of: dict[int, str] = {}  # id of a decoded texture -> its file
        for k, mat in enumerate(character.materials):
            mpath = f"{mat_scope}/{prim_name(mat.name)}"
            if mpath in material_paths:
                mpath = f"{mpath}_{k}"
            material = _prim(layer, mpath, "Material")
            surface = _shader(layer, f"{mpath}/PreviewSurface", "UsdPreviewSurface")
            if mat.texture is not None:
                rel = texture_of.get(id(mat.texture))
                if rel is None:  # materials sharing one image share its file (not one file per material)
                    name = file_stem(mpath.rsplit("/", 1)[-1], f"material{k}")
                    while name in texture_names:
                        name += f"_{k}"
                    texture_names.add(name)
                    rel = texture_of[id(mat.texture)] = f"{TEXTURE_FOLDER}/{name}.png"
                    texture_file = _write_texture(mat.texture, path.parent / rel)
                    if written is not None:
                        written.append(texture_file)
                _textured_surface(layer, mpath, surface, mat, "./" + rel)
            else:
                sdf_attribute(surface, "inputs:diffuseColor", "Color3f", Gf.Vec3f(*mat.base_color))
            sdf_attribute(surface, "inputs:roughness", "Float", 0.9)
            sdf_attribute(surface, "outputs:surface", "Token")
            sdf_attribute(material, "outputs:surface", "Token", connect=f"{mpath}/PreviewSurface.outputs:surface")
            material_paths.append(mpath)
        for part in character.parts:
            mesh = _prim(layer, part.usd_path, "Mesh")
            sdf_attribute(mesh, "points", "Point3fArray", Vt.Vec3fArray.FromNumpy(part.rest.astype(np.float32)))
            sdf_attribute(mesh, "faceVertexCounts", "IntArray",
                          Vt.IntArray.FromNumpy(np.full(len(part.faces), 3, dtype=np.int32)))
            sdf_attribute(mesh, "faceVertexIndices", "IntArray",
                          Vt.IntArray.FromNumpy(part.faces.reshape(-1).astype(np.int32)))
            sdf_attribute(mesh, "subdivisionScheme", "Token", "none", uniform=True)
            lo, hi = finite_bounds(part.rest)  # an unused vertex may hold NaN
            sdf_attribute(mesh, "extent", "Float3Array",
                          Vt.Vec3fArray([Gf.Vec3f(*lo.tolist()), Gf.Vec3f(*hi.tolist())]))
            normals = sdf_attribute(mesh, "normals", "Normal3fArray",
                                    Vt.Vec3fArray.FromNumpy(part.vertex_normals().astype(np.float32)))
            normals.SetInfo("interpolation", "vertex")
            if part.uvs is not None:
                st = np.stack([part.uvs[:, 0], 1.0 - part.uvs[:, 1]], axis=1).astype(np.float32)
                primvar = sdf_attribute(mesh, "primvars:st", "TexCoord2fArray", Vt.Vec2fArray.FromNumpy(st))
                primvar.SetInfo("interpolation", "vertex")
            if 0 <= part.material < len(material_paths):
                mesh.SetInfo("apiSchemas", Sdf.TokenListOp.Create(prependedItems=["MaterialBindingAPI"]))
                binding = Sdf.RelationshipSpec(mesh, "material:binding", custom=False)
                binding.targetPathList.explicitItems.append(Sdf.Path(material_paths[part.material]))
        layer.documentation = GEOMETRY_DOCUMENTATION  # the mark that lets a re-run replace it
        export_layer(layer, tmp, path)
    return path
