"""What a batch runs on: PATHs (assets, folders, manifests) -> :class:`BatchInput` with unique output names.

| symbol | what |
|---|---|
| :class:`BatchInput` | one asset of a batch: its path, output folder name, per-asset overrides |
| :func:`collect_inputs` | PATHs -> inputs (folders searched recursively, manifests read), names made unique |
| :func:`find_inputs` | the same, with the files found in folders that a kirikomi layer among them composes |
| :func:`read_manifest` | a JSON or CSV manifest -> inputs |

Decisions:

* A PATH whose suffix a registered loader reads is an asset (even when it is missing: its entry then says
  "no such file", as ``kirikomi process`` would); a ``.json`` or ``.csv`` is a manifest; a folder is
  searched recursively for every suffix a loader reads (:func:`kirikomi_assets.io.asset_suffixes`),
  skipping hidden folders and the batch's own OUT, so a batch writing inside its input folder does not
  pick up its outputs on the next run. A file a kirikomi layer among the inputs composes (its converted
  ``geometry.usdc``, a bake layer's base) is part of that layer's stage, not an asset: it is skipped, as
  ``kirikomi validate`` skips it.
* Output names are the asset's file stem. Where two assets share one (case-insensitively), each takes
  its parent folder's name in front (``v1_hero``, ``v2_hero``); where that is still not unique, a short hash
  of the path and its overrides follows. A name depends only on the set of inputs, not their order, so a
  re-run finds its outputs again.
* A bad manifest *file* (not JSON/CSV, no ``asset`` column, unknown keys) stops the batch before it starts;
  a bad *row* (a value that does not parse) becomes that asset's error.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError, KirikomiError
from ..naming import file_stem

MANIFEST_SUFFIXES = (".json", ".csv")
#: per-asset detection overrides a manifest may give, beside band parameters
FIT_KEYS = ("head", "hair", "exclude", "sphere")
_ENTRY_KEYS = {"asset", "name", "overrides", *FIT_KEYS}


@dataclass(frozen=True)
class BatchInput:
    """One asset of a batch.

    Attributes:
        asset: absolute path of the asset file.
        name: its output folder under OUT (unique in the batch, a safe file name).
        overrides: band parameters for this asset, applied over the batch's ``--params``/``--set``.
        fit: detection overrides for this asset (``head``, ``hair``, ``exclude``, ``sphere``).
        given: where it came from (the PATH given, or ``manifest.csv:3``), for messages.
        problem: why it cannot run (a manifest row that does not parse); reported as its error.
    """

    asset: str
    name: str
    overrides: dict = field(default_factory=dict)
    fit: dict = field(default_factory=dict)
    given: str = ""
    problem: str = ""

    def to_json(self) -> dict:
        return {"asset": self.asset, "name": self.name, "overrides": self.overrides, "fit": self.fit,
                "given": self.given, "problem": self.problem}

    @classmethod
    def from_json(cls, data: dict) -> BatchInput:
        return cls(**data)


def _fit_values(entry: dict, where: str) -> dict:
    """Per-asset detection overrides, checked for shape (their meaning is checked when the asset runs)."""
    fit: dict = {}
    for key in FIT_KEYS:
        value = entry.get(key)
        if value in (None, "", []):
            continue
        if key == "head":
            if not isinstance(value, str):
                raise KirikomiError(f"{where}: 'head' must be a mesh name, got {value!r}")
            fit[key] = value
        elif key == "sphere":
            if isinstance(value, str):
                try:
                    value = [float(v) for v in value.split(",")]
                except ValueError as exc:
                    raise KirikomiError(f"{where}: 'sphere' '{value}' is not X,Y,Z,R") from exc
            if (not isinstance(value, list) or len(value) != 4
                    or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
                raise KirikomiError(f"{where}: 'sphere' needs four numbers X,Y,Z,R, got {value!r}")
            fit[key] = [float(v) for v in value]
        else:
            items = [v.strip() for v in value.split(";")] if isinstance(value, str) else value
            if not isinstance(items, list) or not all(isinstance(v, str) and v for v in items):
                raise KirikomiError(f"{where}: '{key}' must list mesh names, got {value!r}")
            fit[key] = items
    return fit


def _resolve(asset: str, base: Path) -> str:
    path = Path(os.path.expanduser(asset))
    return os.path.abspath(path if path.is_absolute() else base / path)


def read_manifest(path: str | os.PathLike) -> list[BatchInput]:
    """Read a manifest; asset paths are relative to the manifest's folder. Names are not unique yet.

    JSON: a list (or ``{"assets": [...]}``) of paths or objects ``{"asset": PATH, "name": NAME,
    "overrides": {PARAM: VALUE}, "head": MESH, "hair": [MESH], "exclude": [MESH], "sphere": [X, Y, Z, R]}``.
    CSV: a header row with an ``asset`` column; optional ``name``, ``head``, ``hair`` and ``exclude``
    (``;``-separated), ``sphere`` (``X,Y,Z,R``); every other column is a band parameter (``width``,
    ``color`` ...) typed as ``--set`` types it; an empty cell leaves the parameter alone.

    Raises:
        KirikomiError: the file cannot be read, or is not a manifest of this form.
    """
    from ..parameters import parse_set

    path = Path(path)
    base = Path(os.path.abspath(path)).parent
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise InputError(f"{path}: manifest cannot be read ({exc.strerror})") from exc
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: manifest is not UTF-8 text") from exc
    out: list[BatchInput] = []
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except ValueError as exc:
            raise InputError(f"{path}: manifest is not valid JSON ({exc})") from exc
        entries = data.get("assets") if isinstance(data, dict) else data
        if not isinstance(entries, list):
            raise InputError(f"{path}: a JSON manifest is a list of assets, or an object with an 'assets' list")
        for k, entry in enumerate(entries):
            where = f"{path}: assets[{k}]"
            if isinstance(entry, str):
                entry = {"asset": entry}
            if not isinstance(entry, dict) or not isinstance(entry.get("asset"), str) or not entry["asset"]:
                raise InputError(f"{where}: needs 'asset', the path of an asset file")
            unknown = sorted(set(entry) - _ENTRY_KEYS)
            if unknown:
                raise InputError(f"{where}: unknown key(s) {', '.join(unknown)}; an entry takes "
                                 f"{', '.join(sorted(_ENTRY_KEYS))} (band parameters go in 'overrides')")
            overrides = entry.get("overrides") or {}
            if not isinstance(overrides, dict):
                raise InputError(f"{where}: 'overrides' must be an object of band parameters")
            problem, fit = "", {}
            try:
                fit = _fit_values(entry, where)
            except KirikomiError as exc:
                problem = str(exc)
            out.append(BatchInput(asset=_resolve(entry["asset"], base), name=str(entry.get("name") or ""),
                                  overrides=overrides, fit=fit, given=where, problem=problem))
        return out
    rows = list(csv.reader(text.splitlines()))
    if not rows or "asset" not in [h.strip() for h in rows[0]]:
        raise InputError(f"{path}: a CSV manifest needs a header row with an 'asset' column")
    header = [h.strip() for h in rows[0]]
    for line, row in enumerate(rows[1:], start=2):
        if not any(cell.strip() for cell in row):
            continue
        where = f"{path}:{line}"
        cells = {h: (row[i].strip() if i < len(row) else "") for i, h in enumerate(header)}
        if not cells["asset"]:
            raise InputError(f"{where}: the 'asset' cell is empty")
        problem, fit, overrides = "", {}, {}
        try:
            fit = _fit_values(cells, where)
            overrides = parse_set([f"{h}={v}" for h, v in cells.items() if h not in _ENTRY_KEYS and v])
        except KirikomiError as exc:
            problem = f"{where}: {exc}" if not str(exc).startswith(where) else str(exc)
        out.append(BatchInput(asset=_resolve(cells["asset"], base), name=cells.get("name", ""), overrides=overrides,
                              fit=fit, given=where, problem=problem))
    return out


def _inside(path: Path, folder: Path | None) -> bool:
    return folder is not None and path.resolve().is_relative_to(folder.resolve())


def _search(folder: Path, suffixes: tuple[str, ...], exclude: Path | None) -> list[Path]:
    found = []
    for root, dirs, files in os.walk(folder):
        # hidden folders hold staging and the batch store; OUT holds this batch's own outputs
        dirs[:] = sorted(d for d in dirs if not d.startswith(".") and not _inside(Path(root) / d, exclude))
        found += [Path(root) / f for f in sorted(files) if Path(f).suffix.lower() in suffixes and not f.startswith(".")]
    return found


def _short_hash(item: BatchInput) -> str:
    text = json.dumps([item.asset, item.overrides, item.fit], sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:6]


def unique_names(items: list[BatchInput]) -> list[BatchInput]:
    """Give every input a unique, order-independent output name (see the module notes)."""
    from dataclasses import replace

    named = [replace(it, name=file_stem(it.name or Path(it.asset).stem, "asset")) for it in items]
    groups: dict[str, list[int]] = {}
    for k, it in enumerate(named):
        groups.setdefault(it.name.lower(), []).append(k)
    for indices in groups.values():
        if len(indices) < 2:
            continue
        for k in indices:
            parent = file_stem(Path(named[k].asset).parent.name, "")
            named[k] = replace(named[k], name=f"{parent}_{named[k].name}" if parent else named[k].name)
        seen: dict[str, list[int]] = {}
        for k in indices:
            seen.setdefault(named[k].name.lower(), []).append(k)
        for same in seen.values():
            if len(same) > 1:
                kinds = [Path(named[k].asset).suffix.lower().lstrip(".") for k in same]
                by_kind = len(set(kinds)) == len(same) and all(kinds)
                for k, kind in zip(same, kinds, strict=True):
                    # hero.glb and hero.usda side by side: named by their kind (hero_glb), which says which is
                    # which; only files of one kind (or one file under overrides) get a hash
                    tail = f"_{file_stem(kind, '')}" if by_kind else f"-{_short_hash(named[k])}"
                    named[k] = replace(named[k], name=f"{named[k].name}{tail}")
    return named


def collect_inputs(paths: list[str], exclude: str | os.PathLike | None = None) -> list[BatchInput]:
    """PATHs (assets, folders, JSON/CSV manifests) -> the batch's inputs, duplicates dropped, names unique
    (:func:`find_inputs` without the list of files skipped)."""
    return find_inputs(paths, exclude)[0]


def find_inputs(paths: list[str], exclude: str | os.PathLike | None = None) -> tuple[list[BatchInput], list[dict]]:
    """PATHs (assets, folders, JSON/CSV manifests) -> (the batch's inputs, duplicates dropped, names unique;
    the files found in folders that are not inputs of their own).

    ``exclude`` (the batch's OUT) is never searched. A file found in a folder that a kirikomi layer among the
    inputs composes (its converted geometry, a bake layer's base) is part of that layer's stage, skipped as
    ``kirikomi validate`` skips it (:func:`kirikomi_assets.validate.walk_paths`); each skipped file is
    ``{"path", "composed_by", "reason"}``. Raises :class:`KirikomiError` for a PATH that is neither (an
    unreadable manifest, a file of an unknown suffix): the batch cannot start.
    """
    from ..io import asset_suffixes

    suffixes = asset_suffixes()
    skip = Path(exclude) if exclude is not None else None
    items: list[BatchInput] = []
    walked: set[int] = set()  # indices of the items found in folders
    for given in paths:
        path = Path(given)
        if path.is_dir():
            found = _search(path, suffixes, skip)
            walked.update(range(len(items), len(items) + len(found)))
            items += [BatchInput(asset=os.path.abspath(f), name="", given=str(f)) for f in found]
        elif path.suffix.lower() in suffixes:
            items.append(BatchInput(asset=os.path.abspath(path), name="", given=given))
        elif path.suffix.lower() in MANIFEST_SUFFIXES:
            if not path.is_file():
                raise InputError(f"{path}: no such manifest")
            items += read_manifest(path)
        elif not path.exists():
            raise InputError(f"{path}: no such file or folder")
        else:
            raise InputError(f"{path}: not an asset ({', '.join(suffixes)}), a folder or a manifest (.json, .csv)")
    skipped: list[dict] = []
    if walked:
        from ..pipeline import composed_by_layers

        composed = composed_by_layers(list(dict.fromkeys(it.asset for it in items)))
        given = {it.asset: it.given for it in reversed(items)}  # a layer as the user gave or found it
        kept = []
        for k, it in enumerate(items):
            if k in walked and it.asset in composed:
                layer = given[composed[it.asset]]
                skipped.append({"path": it.given, "composed_by": layer,
                                "reason": f"composed by the kirikomi layer {layer}, run as part of its stage"})
            else:
                kept.append(it)
        items = kept
    unique: dict[str, BatchInput] = {}
    for it in items:
        key = json.dumps([it.asset, it.name, it.overrides, it.fit], sort_keys=True)
        unique.setdefault(key, it)
    return unique_names(list(unique.values())), skipped
