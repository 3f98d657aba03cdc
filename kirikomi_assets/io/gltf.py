"""glTF 2.0 / GLB: the one reader (for loading characters and for the extension writer) and the GLB writer.

Reading follows the specification: node transforms are composed from the scene roots; a skinned
mesh ignores its own node transform and is posed by its joints and inverse bind matrices; only
triangle primitives are read; vertices shared by several primitives of one mesh are kept per
primitive but bounds use only the vertices the faces reference.

Files come from outside the studio, so :class:`GltfDocument` checks every field where it is used and
refuses a bad one with an :class:`~kirikomi_assets.errors.InputError` naming the file and the field as a
JSON path (``asset.glb: accessors[3].count is -1; ...``): the container's header and chunks, indices
into every array (``nodes[2].mesh``, ``skins[0].joints``, ...), component and element types, counts and
byte ranges against the buffer that holds them (before anything is allocated), byte strides the spec
allows, sparse blocks, base64, node transforms (a 3-number rotation, NaN or a zero quaternion), the node
graph (a cycle or a node with two parents). Buffers and images are read through
:mod:`kirikomi_assets.io.resources`: only ``data:`` URIs and regular files inside the asset's folder.
Legal but degenerate content (zero scale, huge scale) is read; the character's geometry check then drops
or refuses what cannot be used.
"""

from __future__ import annotations

import json
import math
import os
import re
import struct
from pathlib import Path

import numpy as np

from ..character import Character, HeadHint, Joint, Material, MeshPart, mean_tint, tint_summary, tinted
from ..errors import InputError
from ..files import atomic_path
from ..geometry import distinct_indices, finite_bounds
from ..limits import BYTES_PER_TRIANGLE, BYTES_PER_VERTEX, check_memory
from ..naming import is_head_joint_name
from .resources import MAX_RESOURCE_BYTES, image_problem, read_regular_file, read_uri

COMPONENT_DTYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32,
                    5126: np.float32}
TYPE_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_NORMALIZE_DIVISORS = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}
_UNSIGNED_INDEX_TYPES = (5121, 5123, 5125)
GLB_JSON, GLB_BIN = 0x4E4F534A, 0x004E4942
#: the most values (count x components) one accessor may hold; its data must also fit its buffer
MAX_ACCESSOR_VALUES = 2**27
#: the deepest node nesting read (each node keeps its path: depth x nodes of text)
MAX_NODE_DEPTH = 1000
#: the most values of an accessor without a bufferView (zeros, perhaps with a sparse block): nothing in
#: the file bounds its size, so a lower cap keeps a lying count from allocating gigabytes
MAX_ZERO_ACCESSOR_VALUES = 2**22
#: extensions whose data kirikomi cannot decode: a file that needs them is refused, not misread
UNSUPPORTED_EXTENSIONS = ("KHR_draco_mesh_compression", "EXT_meshopt_compression", "KHR_meshopt_compression")

_MISSING = object()


def _describe(value) -> str:
    text = json.dumps(value) if isinstance(value, (int, float, str, bool, type(None))) else type(value).__name__
    return text if len(text) <= 60 else text[:57] + "..."


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value) -> bool:
    return (isinstance(value, (int, float)) and not isinstance(value, bool)) and math.isfinite(value)


def _parse_json(data: bytes, where: str):
    def refuse_constant(name):
        raise ValueError(f"{name} is not JSON")

    def finite_float(text):  # 1e999 is valid JSON that Python reads as inf, which no writer may copy out again
        value = float(text)
        if not math.isfinite(value):
            raise ValueError(f"the number {text[:40]} is too large for a 64-bit float")
        return value

    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{where}: the glTF JSON is not UTF-8 ({exc.reason} at byte {exc.start})") from exc
    try:
        doc = json.loads(text, parse_constant=refuse_constant, parse_float=finite_float)
    except RecursionError as exc:
        raise InputError(f"{where}: the glTF JSON is nested too deeply to read") from exc
    except ValueError as exc:
        raise InputError(f"{where}: not valid glTF JSON ({exc})") from exc
    if _ODD_ESCAPES.search(text):  # only such a file is walked: a string that cannot be printed or written as is
        _clean_strings(doc)
    return doc


#: JSON escapes of what a name must not hold: line breaks and other control characters (which would forge lines
#: of kirikomi's own output), and UTF-16 surrogates (lone ones cannot be encoded as UTF-8 at all)
_ODD_ESCAPES = re.compile(r"\\[nrbf]|\\u(?:00[01][0-9a-fA-F]|007[fF]|[dD][89a-fA-F][0-9a-fA-F]{2}|202[89])")
_CONTROL = {c: f"\\x{c:02x}" for c in [*range(0x00, 0x09), *range(0x0a, 0x20), 0x7f]}
_CONTROL |= {0x2028: "\\u2028", 0x2029: "\\u2029"}


def _clean_strings(doc) -> None:
    """Make every string of a parsed glTF document printable and encodable, in place: a lone surrogate becomes
    U+FFFD; a control character or line separator in a name (any string but a ``uri``) its escape, as text."""
    stack = [doc]
    while stack:
        item = stack.pop()
        pairs = item.items() if isinstance(item, dict) else enumerate(item) if isinstance(item, list) else ()
        for key, value in list(pairs):
            if isinstance(value, (dict, list)):
                stack.append(value)
            elif isinstance(value, str):
                clean = _clean_string(value, uri=key == "uri")
                if clean != value:
                    item[key] = clean
        if isinstance(item, dict) and any(_clean_string(k) != k for k in item):
            for k in list(item):
                item[_clean_string(k)] = item.pop(k)


def _clean_string(text: str, uri: bool = False) -> str:
    """``text`` with lone surrogates as U+FFFD and (but in a URI) control characters as their escapes."""
    clean = text.encode("utf-16", "surrogatepass").decode("utf-16", "replace")
    return clean if uri else clean.translate(_CONTROL)


def parse_glb(raw: bytes, where: str) -> tuple[bytes, bytes | None]:
    """(JSON chunk, BIN chunk or None) of a GLB 2.0 container, every length checked against the file."""
    if len(raw) < 20:
        raise InputError(f"{where}: a GLB needs a 12-byte header and a chunk; the file has {len(raw)} bytes")
    magic, version, length = struct.unpack_from("<4sII", raw, 0)
    if magic != b"glTF":
        raise InputError(f"{where}: not a GLB (no 'glTF' magic)")
    if version != 2:
        raise InputError(f"{where}: GLB container version {version}; kirikomi reads glTF 2.0")
    if length > len(raw):
        raise InputError(f"{where}: the GLB header says {length} bytes, the file has {len(raw)} (truncated?)")
    offset, json_chunk, bin_chunk, k = 12, None, None, 0
    while offset + 8 <= length:
        size, kind = struct.unpack_from("<II", raw, offset)
        if offset + 8 + size > length:
            raise InputError(f"{where}: GLB chunk {k} claims {size} bytes, past the end of the file (truncated?)")
        chunk = raw[offset + 8: offset + 8 + size]
        if k == 0 and kind != GLB_JSON:
            raise InputError(f"{where}: the first GLB chunk must be JSON")
        if kind == GLB_JSON and json_chunk is None:
            json_chunk = chunk
        elif kind == GLB_BIN and bin_chunk is None and k == 1:
            bin_chunk = chunk
        offset += 8 + size
        k += 1
    if json_chunk is None:
        raise InputError(f"{where}: GLB without a JSON chunk")
    return json_chunk, bin_chunk


class GltfDocument:
    """A glTF 2.0 document (``.gltf`` or GLB) and its buffers, every reference checked where it is used.

    Attributes:
        path: the file (messages name it; relative URIs resolve in its folder).
        doc: the JSON as plain Python values, as in the file (the extension writer edits it).
        warnings: things that did not stop the read (an undecodable texture, an ignored VRM field).
    """

    def __init__(self, path: Path, doc, bin_chunk: bytes | bytearray | None = None):
        self.path = Path(path)
        if not isinstance(doc, dict):
            raise InputError(f"{self.path}: the glTF JSON must be an object, got {type(doc).__name__}")
        self.doc = doc
        self.bin_chunk = bin_chunk
        self.warnings: list[str] = []
        self._buffers: dict[int, bytes | bytearray] = {}
        self._views: dict[int, tuple[int, int, int, int | None]] = {}
        #: base colour textures decoded so far, by image index (None: undecodable, warned once)
        self.decoded_images: dict[int, np.ndarray | None] = {}
        asset = doc.get("asset")
        if not isinstance(asset, dict):
            raise InputError(f"{self.path}: asset is missing or not an object (every glTF has asset.version)")
        version = asset.get("version")
        if not isinstance(version, str) or not version.startswith("2."):
            raise InputError(f"{self.path}: asset.version is {_describe(version)}; kirikomi reads glTF 2.x")
        required = doc.get("extensionsRequired", [])
        if not isinstance(required, list):
            raise InputError(f"{self.path}: extensionsRequired must be an array")
        for name in required:
            if name in UNSUPPORTED_EXTENSIONS:
                raise InputError(f"{self.path}: extensionsRequired names {name}, whose compressed data kirikomi "
                                 f"cannot decode; export without it")

    @classmethod
    def read(cls, path: str | os.PathLike) -> GltfDocument:
        """Read a ``.gltf`` or GLB file (decided by its bytes: a ``.vrm`` is a GLB)."""
        path = Path(path)
        raw = read_regular_file(path, str(path), limit=4 * MAX_RESOURCE_BYTES)
        if raw[:4] == b"glTF":
            json_chunk, bin_chunk = parse_glb(raw, str(path))
            return cls(path, _parse_json(json_chunk, str(path)), bin_chunk)
        return cls(path, _parse_json(raw, str(path)), None)

    # -- fields ---------------------------------------------------------------------------------------
    def fail(self, where: str, problem: str) -> InputError:
        return InputError(f"{self.path}: {where} {problem}")

    def array(self, key: str) -> list:
        """A top-level array (``nodes``, ``meshes`` ...); absent is empty."""
        value = self.doc.get(key, [])
        if not isinstance(value, list):
            raise self.fail(key, f"must be an array, got {_describe(value)}")
        return value

    def item(self, key: str, index: int) -> dict:
        """``doc[key][index]`` as an object (the index already checked to be in range)."""
        value = self.array(key)[index]
        if not isinstance(value, dict):
            raise self.fail(f"{key}[{index}]", f"must be an object, got {_describe(value)}")
        return value

    def ref(self, obj: dict, field: str, key: str, where: str, required: bool = False) -> int | None:
        """``obj[field]`` as an index into the top-level array ``key``; None when absent and not required."""
        value = obj.get(field, _MISSING)
        if value is _MISSING or value is None:
            if required:
                raise self.fail(f"{where}.{field}", f"is missing (an index into {key})")
            return None
        items = self.array(key)
        if not _is_int(value) or not 0 <= value < len(items):
            raise self.fail(f"{where}.{field}", f"is {_describe(value)}, not an index into {key} "
                                                f"({len(items)} in the file)")
        return value

    def integer(self, obj: dict, field: str, where: str, default=_MISSING, lo: int = 0, hi: int | None = None) -> int:
        value = obj.get(field, default)
        if value is _MISSING:
            raise self.fail(f"{where}.{field}", "is missing")
        if not _is_int(value) or value < lo or (hi is not None and value > hi):
            bound = f"{lo}..{hi}" if hi is not None else f">= {lo}"
            raise self.fail(f"{where}.{field}", f"is {_describe(value)}; must be a whole number {bound}")
        return value

    def numbers(self, obj: dict, field: str, where: str, count: int, default):
        value = obj.get(field, _MISSING)
        if value is _MISSING or value is None:
            return default
        if not isinstance(value, list) or len(value) != count or not all(_is_number(v) for v in value):
            raise self.fail(f"{where}.{field}", f"is {_describe(value) if not isinstance(value, list) else value!r:.80}"
                                                f"; must be {count} finite numbers")
        return [float(v) for v in value]

    def objects(self, parent: dict, field: str, where: str, required: bool = False) -> list[dict]:
        """``parent[field]`` as an array of objects (``meshes[0].primitives``); absent is empty unless required."""
        value = parent.get(field)
        if value is None and not required:
            return []
        if not isinstance(value, list):
            raise self.fail(f"{where}.{field}", f"must be an array, got {_describe(value)}")
        for k, item in enumerate(value):
            if not isinstance(item, dict):
                raise self.fail(f"{where}.{field}[{k}]", f"must be an object, got {_describe(item)}")
        return value

    def obj(self, parent: dict, field: str, where: str) -> dict:
        value = parent.get(field, {})
        if value is None:
            return {}
        if not isinstance(value, dict):
            raise self.fail(f"{where}.{field}", f"must be an object, got {_describe(value)}")
        return value

    # -- binary data ----------------------------------------------------------------------------------
    def buffer(self, index: int) -> bytes | bytearray:
        """The bytes of ``buffers[index]`` (at least its byteLength; a URI is read only inside the folder)."""
        if index in self._buffers:
            return self._buffers[index]
        where = f"buffers[{index}]"
        buf = self.item("buffers", index)
        length = self.integer(buf, "byteLength", where, lo=1, hi=4 * MAX_RESOURCE_BYTES)
        uri = buf.get("uri")
        if uri is None:
            if index != 0 or self.bin_chunk is None:
                raise self.fail(where, "has no uri and the file has no GLB binary chunk for it")
            data = self.bin_chunk
            if len(data) < length:
                raise self.fail(where, f"byteLength is {length}, the GLB binary chunk holds {len(data)} bytes")
        else:
            data = read_uri(uri, self.path.parent, f"{self.path}: {where}.uri {_describe(uri)}", expected=length)
        self._buffers[index] = data
        return data

    def view(self, index: int, where: str) -> tuple[int, int, int, int | None]:
        """(buffer, byteOffset, byteLength, byteStride or None) of ``bufferViews[index]``, within its buffer."""
        if index in self._views:
            return self._views[index]
        name = f"bufferViews[{index}]"
        view = self.item("bufferViews", index)
        buffer = self.ref(view, "buffer", "buffers", name, required=True)
        offset = self.integer(view, "byteOffset", name, default=0)
        length = self.integer(view, "byteLength", name, lo=1)
        stride = view.get("byteStride")
        if stride is not None:
            stride = self.integer(view, "byteStride", name, lo=4, hi=252)
            if stride % 4:
                raise self.fail(f"{name}.byteStride", f"is {stride}; the spec allows multiples of 4 from 4 to 252")
        data = self.buffer(buffer)
        if offset + length > len(data):
            raise self.fail(name, f"covers bytes {offset}..{offset + length} of buffers[{buffer}], which holds "
                                  f"{len(data)}")
        self._views[index] = (buffer, offset, length, stride)
        return self._views[index]

    def view_bytes(self, index: int, where: str) -> bytes:
        buffer, offset, length, _ = self.view(index, where)
        return bytes(self.buffer(buffer)[offset: offset + length])

    def accessor(self, index: int) -> np.ndarray:
        """``accessors[index]`` in its own component type, shape (count, components); every byte range checked."""
        name = f"accessors[{index}]"
        acc = self.item("accessors", index)
        ctype = acc.get("componentType")
        if not _is_int(ctype) or ctype not in COMPONENT_DTYPES:
            raise self.fail(f"{name}.componentType", f"is {_describe(ctype)}; glTF has "
                                                     f"{', '.join(map(str, COMPONENT_DTYPES))}")
        kind = acc.get("type")
        if not isinstance(kind, str) or kind not in TYPE_SIZES:
            raise self.fail(f"{name}.type", f"is {_describe(kind)}; glTF has {', '.join(TYPE_SIZES)}")
        dtype = np.dtype(COMPONENT_DTYPES[ctype]).newbyteorder("<")
        ncomp = TYPE_SIZES[kind]
        if kind.startswith("MAT") and dtype.itemsize < 4:
            raise self.fail(name, f"is a {kind} of {dtype.itemsize}-byte components; kirikomi reads float matrices")
        count = self.integer(acc, "count", name, lo=1)
        if count * ncomp > MAX_ACCESSOR_VALUES:
            raise self.fail(f"{name}.count", f"is {count}: {count * ncomp} values is more than kirikomi reads for "
                                             f"one accessor ({MAX_ACCESSOR_VALUES})")
        offset = self.integer(acc, "byteOffset", name, default=0)
        elem = dtype.itemsize * ncomp
        view_index = self.ref(acc, "bufferView", "bufferViews", name)
        if view_index is None:
            if count * ncomp > MAX_ZERO_ACCESSOR_VALUES:
                raise self.fail(f"{name}.count", f"is {count} without a bufferView: kirikomi reads at most "
                                                 f"{MAX_ZERO_ACCESSOR_VALUES} values from no data")
            out = np.zeros((count, ncomp), dtype=dtype)
        else:
            buffer, view_offset, view_length, stride = self.view(view_index, name)
            stride = stride or elem
            if stride < elem:
                raise self.fail(f"bufferViews[{view_index}].byteStride", f"is {stride}, less than the {elem}-byte "
                                                                         f"elements of {name}")
            needed = offset + stride * (count - 1) + elem
            if needed > view_length:
                raise self.fail(name, f"needs {needed} bytes of bufferViews[{view_index}] (count {count}, byteOffset "
                                      f"{offset}, stride {stride}), which holds {view_length}")
            start = view_offset + offset
            raw = bytes(self.buffer(buffer)[start: start + needed])
            out = np.ndarray((count, ncomp), dtype=dtype, buffer=raw, strides=(stride, dtype.itemsize)).copy()
        sparse = acc.get("sparse")
        if sparse is not None:
            out = self._apply_sparse(out, sparse, f"{name}.sparse", dtype, ncomp)
        return out

    def _apply_sparse(self, out: np.ndarray, sparse, where: str, dtype, ncomp: int) -> np.ndarray:
        if not isinstance(sparse, dict):
            raise self.fail(where, f"must be an object, got {_describe(sparse)}")
        n = self.integer(sparse, "count", where, lo=1, hi=len(out))
        indices, values = self.obj(sparse, "indices", where), self.obj(sparse, "values", where)
        itype = indices.get("componentType")
        if itype not in _UNSIGNED_INDEX_TYPES or not _is_int(itype):
            raise self.fail(f"{where}.indices.componentType", f"is {_describe(itype)}; sparse indices are 5121, 5123 "
                                                              f"or 5125")
        idt = np.dtype(COMPONENT_DTYPES[itype]).newbyteorder("<")
        chunks = []
        for part, obj, size in (("indices", indices, idt.itemsize), ("values", values, dtype.itemsize * ncomp)):
            view = self.ref(obj, "bufferView", "bufferViews", f"{where}.{part}", required=True)
            offset = self.integer(obj, "byteOffset", f"{where}.{part}", default=0)
            data = self.view_bytes(view, f"{where}.{part}")
            if offset + n * size > len(data):
                raise self.fail(f"{where}.{part}", f"needs {offset + n * size} bytes of bufferViews[{view}] for "
                                                   f"{n} entries; it holds {len(data)}")
            chunks.append(data[offset: offset + n * size])
        idx = np.frombuffer(chunks[0], dtype=idt).astype(np.int64)
        if idx.max(initial=0) >= len(out):
            raise self.fail(f"{where}.indices", f"names element {int(idx.max())} of a {len(out)}-element accessor")
        out = out.copy()
        out[idx] = np.frombuffer(chunks[1], dtype=dtype).reshape(n, ncomp)
        return out

    def accessor_values(self, index: int, where: str, types: tuple[str, ...] | None = None,
                        count: int | None = None, integer: bool = False) -> np.ndarray:
        """An accessor as float64 (normalized integers scaled) or, for ``integer``, int64; shape (count, comps).

        Args:
            where: the field that names the accessor (``meshes[2].primitives[0].attributes.POSITION``).
            types: the element types this use allows.
            count: the element count this use needs (the POSITION count for other attributes).
            integer: this use needs unsigned integers (indices, joints).
        """
        try:
            out = self.accessor(index)
        except InputError as exc:
            raise InputError(f"{exc} (read as {where})") from exc
        acc = self.item("accessors", index)
        kind = acc.get("type")
        if types is not None and kind not in types:
            raise self.fail(where, f"names accessors[{index}] of type {_describe(kind)}; it must be "
                                   f"{' or '.join(types)}")
        ctype = acc.get("componentType")
        if integer and ctype not in _UNSIGNED_INDEX_TYPES:
            raise self.fail(where, f"names accessors[{index}] of componentType {_describe(ctype)}; it must be an "
                                   f"unsigned integer type (5121, 5123, 5125)")
        if count is not None and len(out) != count:
            raise self.fail(where, f"names accessors[{index}] with {len(out)} elements; {count} are needed")
        if integer:
            return out.astype(np.int64)
        if ctype == 5126:
            return out.astype(np.float64)
        if acc.get("normalized") is True:
            if ctype not in _NORMALIZE_DIVISORS:
                raise self.fail(f"accessors[{index}].normalized", f"is true for componentType {ctype}; only 8- and "
                                                                  f"16-bit integers are normalized")
            return np.maximum(out.astype(np.float64) / _NORMALIZE_DIVISORS[ctype], -1.0)
        return out.astype(np.float64)

    def image_bytes(self, index: int) -> bytes | None:
        """The encoded bytes of ``images[index]`` (from a bufferView, a data: URI or a file in the folder)."""
        name = f"images[{index}]"
        image = self.item("images", index)
        view = self.ref(image, "bufferView", "bufferViews", name)
        if view is not None:
            return self.view_bytes(view, name)
        uri = image.get("uri")
        if uri is None:
            raise self.fail(name, "has neither a uri nor a bufferView")
        return read_uri(uri, self.path.parent, f"{self.path}: {name}.uri {_describe(uri)}")

    def packed(self) -> tuple[dict, bytearray]:
        """A copy of the JSON whose buffers and external images all live in one binary chunk, and that chunk.

        The output GLB is written elsewhere, so nothing may refer to files beside the source any more.
        """
        doc = json.loads(json.dumps(self.doc))
        # buffers and images naming one file are stored once (a file of 1,500 buffers on one 8 MB .bin asked for
        # 12 GB), and the whole must fit a GLB (a 32-bit length) and the memory budget before anything is copied
        buffers, images = self.array("buffers"), self.array("images")
        lengths = [self.integer(self.item("buffers", k), "byteLength", f"buffers[{k}]", lo=1)
                   for k in range(len(buffers))]
        # one file cut to one length is one stored buffer (a buffer without a URI is its own)
        keys = [("buffer", b["uri"], lengths[k]) if isinstance(b.get("uri"), str) else ("buffer", k)
                for k, b in enumerate(buffers)]
        first_of: dict[tuple, int] = {}
        planned = 0
        for k, key in enumerate(keys):
            if first_of.setdefault(key, k) == k:
                planned += lengths[k] + 16
        external = [k for k in range(len(images)) if self.item("images", k).get("bufferView") is None
                    and isinstance(self.item("images", k).get("uri"), str)]
        for k in external:
            uri = self.item("images", k)["uri"]
            if first_of.setdefault(("image", uri), k) == k and not uri.startswith("data:"):
                planned += _file_size(self.path.parent, uri)
        if planned > MAX_GLB_BYTES:
            raise InputError(f"{self.path}: its buffers and images would make a glTF binary of {planned / 1024**3:.1f} "
                             f"GiB, more than a GLB holds (4 GiB)")
        check_memory(planned, f"{self.path}: the glTF copy's buffers and images ({planned:,} bytes)",
                     "remove the unused buffers and images from the asset")
        blob = bytearray()
        starts: list[int] = []
        for k, key in enumerate(keys):
            if first_of[key] != k:
                starts.append(starts[first_of[key]])
                continue
            blob.extend(b"\0" * (-len(blob) % 16))
            starts.append(len(blob))
            blob.extend(self.buffer(k)[:lengths[k]])
        views = doc.get("bufferViews", [])
        for k, view in enumerate(views):
            buffer, offset, length, _ = self.view(k, f"bufferViews[{k}]")
            view["byteOffset"] = offset + starts[buffer]
            view["buffer"] = 0
        doc["buffers"] = [{"byteLength": len(blob)}] if blob else []
        stored: dict[str, tuple[int, str]] = {}  # uri -> (its bufferView, its bytes' MIME type)
        for k in external:
            image = doc["images"][k]
            uri = image.pop("uri")
            if uri not in stored:
                data = self.image_bytes(k)
                stored[uri] = append_view(doc, blob, data), image_mime_type(data)
            image["bufferView"], mime = stored[uri]
            image.setdefault("mimeType", mime)
        return doc, blob


#: a GLB's header holds its total length in 32 bits
MAX_GLB_BYTES = 2**32 - 1


def image_mime_type(data: bytes) -> str:
    """The MIME type glTF names for an image's bytes, by their signature (a URI image may omit it; a bufferView
    image must have it): PNG, JPEG, WebP (EXT_texture_webp), KTX2 (KHR_texture_basisu); PNG when unknown."""
    if data[:2] == b"\xff\xd8":
        return "image/jpeg"
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "image/webp"
    if data[:12] == b"\xabKTX 20\xbb\r\n\x1a\n":
        return "image/ktx2"
    return "image/png"


def _file_size(folder: Path, uri: str) -> int:
    """The size of the file a relative URI names (0 where it cannot be found: reading it names the problem)."""
    from urllib.parse import unquote

    try:
        return (folder / unquote(uri)).stat().st_size
    except (OSError, ValueError):
        return 0


def pack_glb(json_bytes: bytes, blob: bytes | bytearray = b"") -> bytes:
    """A GLB container: the 12-byte header, the JSON chunk (space-padded) and, when ``blob`` is not empty, the
    binary chunk (zero-padded), each chunk 4-byte aligned as the spec requires."""
    text = bytes(json_bytes) + b" " * (-len(json_bytes) % 4)
    body = bytes(blob) + b"\0" * (-len(blob) % 4)
    total = 12 + 8 + len(text) + (8 + len(body) if body else 0)
    out = struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<II", len(text), GLB_JSON) + text
    return out + struct.pack("<II", len(body), GLB_BIN) + body if body else out


def append_view(doc: dict, blob: bytearray, data: bytes, target: int | None = None, stride: int | None = None) -> int:
    """Append ``data`` to the single binary chunk as a new bufferView (8-byte aligned); returns its index."""
    blob.extend(b"\0" * (-len(blob) % 8))
    view = {"buffer": 0, "byteOffset": len(blob), "byteLength": len(data)}
    if target is not None:
        view["target"] = target
    if stride:
        view["byteStride"] = stride
    blob.extend(data)
    doc.setdefault("bufferViews", []).append(view)
    if not doc.get("buffers"):
        doc["buffers"] = [{"byteLength": 0}]
    doc["buffers"][0]["byteLength"] = len(blob)
    return len(doc["bufferViews"]) - 1


# ---------------------------------------------------------------------------------------------------
# the scene: VRM data, node transforms, animation
# ---------------------------------------------------------------------------------------------------
def _node_index(value, nodes: int) -> int | None:
    return value if _is_int(value) and 0 <= value < nodes else None


def _vrm_info(data: GltfDocument) -> tuple[str, int | None]:
    """Which VRM flavour the file is and its humanoid head node index (None when absent or unusable)."""
    ext = data.doc.get("extensions")
    ext = ext if isinstance(ext, dict) else {}
    nodes = len(data.array("nodes"))
    if "VRMC_vrm" in ext:
        head = ext["VRMC_vrm"]
        path = "extensions.VRMC_vrm"
        for key in ("humanoid", "humanBones", "head"):
            if isinstance(head, dict) and key in head and not isinstance(head[key], dict):
                data.warnings.append(f"{path}.{key} is {_describe(head[key])}, not an object; the head bone is "
                                     "ignored")
            head = head.get(key) if isinstance(head, dict) else None
            path += f".{key}"
        node = _node_index(head.get("node") if isinstance(head, dict) else None, nodes)
        if head is not None and node is None:
            data.warnings.append("extensions.VRMC_vrm.humanoid.humanBones.head.node is not a node index; ignored")
        return "vrm1", node
    if "VRM" in ext:
        vrm = ext["VRM"] if isinstance(ext["VRM"], dict) else {}
        humanoid = vrm.get("humanoid") if isinstance(vrm.get("humanoid"), dict) else {}
        bones = humanoid.get("humanBones") if isinstance(humanoid.get("humanBones"), list) else []
        if "humanBones" in humanoid and not isinstance(humanoid["humanBones"], list):
            data.warnings.append(f"extensions.VRM.humanoid.humanBones is {_describe(humanoid['humanBones'])}, not "
                                 "the list VRM 0.x defines; its head bone is ignored")
        for bone in bones:
            if isinstance(bone, dict) and bone.get("bone") == "head":
                node = _node_index(bone.get("node"), nodes)
                if node is None:
                    data.warnings.append("extensions.VRM.humanoid.humanBones: the head bone's node is not a node "
                                         "index; ignored")
                return "vrm0", node
        return "vrm0", None
    return "", None


def _spring_groups(data: GltfDocument) -> dict[int, str]:
    """node index -> spring-bone group label, from VRM 0.x secondaryAnimation or VRMC_springBone (junk ignored)."""
    ext = data.doc.get("extensions")
    ext = ext if isinstance(ext, dict) else {}
    nodes = len(data.array("nodes"))
    out: dict[int, str] = {}

    def items(obj, *keys) -> list:
        for key in keys:
            obj = obj.get(key) if isinstance(obj, dict) else None
        return obj if isinstance(obj, list) else []

    for k, group in enumerate(items(ext, "VRM", "secondaryAnimation", "boneGroups")):
        if not isinstance(group, dict):
            continue
        label = group.get("comment") if isinstance(group.get("comment"), str) and group["comment"] else f"boneGroup{k}"
        for node in group.get("bones") if isinstance(group.get("bones"), list) else []:
            if _node_index(node, nodes) is not None:
                out.setdefault(node, label)
    for k, spring in enumerate(items(ext, "VRMC_springBone", "springs")):
        if not isinstance(spring, dict):
            continue
        label = spring.get("name") if isinstance(spring.get("name"), str) and spring["name"] else f"spring{k}"
        for joint in spring.get("joints") if isinstance(spring.get("joints"), list) else []:
            node = _node_index(joint.get("node"), nodes) if isinstance(joint, dict) else None
            if node is not None:
                out.setdefault(node, label)
    return out


def _quat_matrix(q) -> np.ndarray:
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def _trs(t, r, s) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = _quat_matrix(r) * np.asarray(s, dtype=np.float64)[None, :]
    m[:3, 3] = t
    return m


def _unit_quaternion(q, where: str, data: GltfDocument) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    norm = float(np.linalg.norm(q))
    if not norm > 1e-12 or not math.isfinite(norm):
        raise data.fail(where, f"is {q.tolist()}, not a rotation (a quaternion of length 0)")
    return q / norm


def _slerp(a: np.ndarray, b: np.ndarray, u: float) -> np.ndarray:
    d = float(a @ b)
    if d < 0:
        b, d = -b, -d
    if d > 0.9995:
        q = a + u * (b - a)
    else:
        th = np.arccos(d)
        q = (np.sin((1 - u) * th) * a + np.sin(u * th) * b) / np.sin(th)
    return q / np.linalg.norm(q)


_CHANNEL_TYPES = {"translation": "VEC3", "scale": "VEC3", "rotation": "VEC4"}


def _sample_animation(data: GltfDocument, animation: int, time: float) -> dict[tuple[int, str], np.ndarray]:
    """(node, path) -> value of one animation at ``time`` seconds (clamped to its range).

    STEP and LINEAR (slerp for rotations) follow the spec; CUBICSPLINE uses the keyframe values with
    linear interpolation between them (tangents ignored), which is exact at the keys.
    """
    animations = data.array("animations")
    if not animations:
        raise InputError(f"{data.path}: --frame/--time given, but the file has no animations")
    if not 0 <= animation < len(animations):
        raise InputError(f"{data.path}: animation {animation} does not exist ({len(animations)} in the file)")
    name = f"animations[{animation}]"
    anim = data.item("animations", animation)
    samplers = anim.get("samplers", [])
    channels = anim.get("channels", [])
    if not isinstance(samplers, list) or not isinstance(channels, list):
        raise data.fail(name, "must hold arrays of samplers and channels")
    out = {}
    for c, ch in enumerate(channels):
        where = f"{name}.channels[{c}]"
        if not isinstance(ch, dict):
            raise data.fail(where, f"must be an object, got {_describe(ch)}")
        target = data.obj(ch, "target", where)
        path = target.get("path")
        if path is not None and not isinstance(path, str):
            raise data.fail(f"{where}.target.path", f"is {_describe(path)}, not a string")
        if path not in _CHANNEL_TYPES:
            continue  # morph weights and pointer channels do not move the skeleton
        node = data.ref(target, "node", "nodes", f"{where}.target")
        if node is None:
            continue
        s = ch.get("sampler")
        if not _is_int(s) or not 0 <= s < len(samplers) or not isinstance(samplers[s], dict):
            raise data.fail(f"{where}.sampler", f"is {_describe(s)}, not an index into {name}.samplers "
                                                f"({len(samplers)})")
        swhere = f"{name}.samplers[{s}]"
        sampler = samplers[s]
        interpolation = sampler.get("interpolation", "LINEAR")
        if interpolation not in ("LINEAR", "STEP", "CUBICSPLINE"):
            raise data.fail(f"{swhere}.interpolation", f"is {_describe(interpolation)}; glTF has LINEAR, STEP, "
                                                       f"CUBICSPLINE")
        times = data.accessor_values(data.ref(sampler, "input", "accessors", swhere, required=True),
                                     f"{swhere}.input", types=("SCALAR",))[:, 0]
        if not np.all(np.isfinite(times)) or np.any(np.diff(times) < 0):
            raise data.fail(f"{swhere}.input", "must hold finite, non-decreasing key times")
        per_key = 3 if interpolation == "CUBICSPLINE" else 1
        values = data.accessor_values(data.ref(sampler, "output", "accessors", swhere, required=True),
                                      f"{swhere}.output", types=(_CHANNEL_TYPES[path],),
                                      count=len(times) * per_key)
        if not np.all(np.isfinite(values)):
            raise data.fail(f"{swhere}.output", "holds NaN or infinite values")
        if per_key == 3:
            values = values.reshape(len(times), 3, -1)[:, 1]
        t = float(np.clip(time, times[0], times[-1]))
        k = int(np.searchsorted(times, t, side="right")) - 1
        k = min(max(k, 0), len(times) - 1)
        if interpolation == "STEP" or k == len(times) - 1 or times[k + 1] == times[k]:
            v = values[k]
        else:
            u = (t - times[k]) / (times[k + 1] - times[k])
            if path == "rotation":
                v = _slerp(_unit_quaternion(values[k], f"{swhere}.output", data),
                           _unit_quaternion(values[k + 1], f"{swhere}.output", data), u)
            else:
                v = values[k] + u * (values[k + 1] - values[k])
        if path == "rotation":
            v = _unit_quaternion(v, f"{swhere}.output", data)
        out[(node, path)] = np.asarray(v, dtype=np.float64)
    return out


def _local_matrix(data: GltfDocument, index: int, pose: dict | None) -> np.ndarray:
    """A node's local 4x4 (column vectors): its matrix (never animated), or its TRS with ``pose`` on top."""
    node = data.item("nodes", index)
    where = f"nodes[{index}]"
    matrix = data.numbers(node, "matrix", where, 16, None)
    if matrix is not None:
        return np.asarray(matrix, dtype=np.float64).reshape(4, 4).T
    t = data.numbers(node, "translation", where, 3, [0.0, 0.0, 0.0])
    r = data.numbers(node, "rotation", where, 4, [0.0, 0.0, 0.0, 1.0])
    sc = data.numbers(node, "scale", where, 3, [1.0, 1.0, 1.0])
    r = _unit_quaternion(r, f"{where}.rotation", data)
    if pose:
        t = pose.get((index, "translation"), t)
        r = pose.get((index, "rotation"), r)
        sc = pose.get((index, "scale"), sc)
    with np.errstate(over="ignore", invalid="ignore"):  # huge scales overflow; the geometry check refuses inf
        return _trs(np.asarray(t, dtype=np.float64), np.asarray(r, dtype=np.float64), sc)


def _children(data: GltfDocument, index: int) -> list[int]:
    node = data.item("nodes", index)
    children = node.get("children", [])
    n = len(data.array("nodes"))
    if not isinstance(children, list) or not all(_is_int(c) and 0 <= c < n for c in children):
        raise data.fail(f"nodes[{index}].children", f"must be an array of node indices (0..{n - 1})")
    return children


def _scene_roots(data: GltfDocument) -> list[int]:
    nodes = data.array("nodes")
    scenes = data.array("scenes")
    if not scenes:
        children = {c for i in range(len(nodes)) for c in _children(data, i)}
        return [i for i in range(len(nodes)) if i not in children]
    scene = data.doc.get("scene", 0)
    if not _is_int(scene) or not 0 <= scene < len(scenes):
        raise data.fail("scene", f"is {_describe(scene)}, not an index into scenes ({len(scenes)})")
    roots = data.item("scenes", scene).get("nodes", [])
    if not isinstance(roots, list) or not all(_is_int(r) and 0 <= r < len(nodes) for r in roots):
        raise data.fail(f"scenes[{scene}].nodes", f"must be an array of node indices (0..{len(nodes) - 1})")
    return roots


def _world_matrices(data: GltfDocument, roots, pose) -> tuple[dict[int, np.ndarray], dict[int, str], dict[int, int]]:
    world: dict[int, np.ndarray] = {}
    names: dict[int, str] = {}
    parent_of: dict[int, int] = {}
    stack = [(r, np.eye(4), "", -1, 1) for r in roots]
    while stack:
        idx, parent, ppath, pidx, depth = stack.pop()
        if depth > MAX_NODE_DEPTH:
            raise data.fail(f"nodes[{idx}]", f"lies over {MAX_NODE_DEPTH} levels deep in the node tree (a rig "
                                             "nests a few dozen): refused, as each level costs its path")
        if idx in world:
            raise data.fail(f"nodes[{idx}]", f"is reached twice from the scene, again as a child of nodes[{pidx}] "
                                             "(the node graph is not a tree: a cycle or a node with two parents)")
        with np.errstate(over="ignore", invalid="ignore"):
            world[idx] = parent @ _local_matrix(data, idx, pose)
        name = data.item("nodes", idx).get("name")
        names[idx] = f"{ppath}/{name if isinstance(name, str) and name else f'node{idx}'}"
        parent_of[idx] = pidx
        for child in _children(data, idx):
            stack.append((child, world[idx], names[idx], idx, depth + 1))
    return world, names, parent_of


def _inverse(m: np.ndarray, where: str, data: GltfDocument) -> np.ndarray:
    try:
        inv = np.linalg.inv(m)
    except np.linalg.LinAlgError as exc:
        raise data.fail(where, "has a singular transform (a zero scale), which cannot be inverted here") from exc
    if not np.all(np.isfinite(inv)):
        raise data.fail(where, "has a transform too large or too small to invert")
    return inv


# ---------------------------------------------------------------------------------------------------
# materials and textures
# ---------------------------------------------------------------------------------------------------
def _decode_texture(data: GltfDocument, texture_info: dict, where: str) -> np.ndarray | None:
    """A base colour texture as (H, W, 3) float32 linear RGB (at most 1024 px), or None when undecodable.

    A reference that is out of range or a URI outside the asset's folder is refused; bytes that are not an
    image the preview can decode only cost the preview its colours (a warning).
    """
    from ..render.images import decode_texture

    index = data.ref(texture_info, "index", "textures", where, required=True)
    texture = data.item("textures", index)
    source = data.ref(texture, "source", "images", f"textures[{index}]")
    if source is None:
        return None
    if source in data.decoded_images:  # one decode per image, however many materials use it (a file of 3,000
        return data.decoded_images[source]  # materials on one texture decoded it 3,000 times: 13 GB)
    raw = data.image_bytes(source)
    image = image_problem(raw)
    decoded = None
    if image:
        data.warnings.append(f"images[{source}] ({_image_name(data, source)}): {image}; the preview shows the "
                             f"material's colour instead")
    else:
        decoded = decode_texture(raw)
        if decoded is None:
            data.warnings.append(f"images[{source}] ({_image_name(data, source)}) is not an image the preview can "
                                 f"decode; the preview shows the material's colour instead")
    data.decoded_images[source] = decoded
    return decoded


def _image_name(data: GltfDocument, index: int) -> str:
    image = data.item("images", index)
    uri = image.get("uri")
    if isinstance(uri, str) and not uri.startswith("data:"):
        return uri
    return image.get("name") if isinstance(image.get("name"), str) else "embedded"


def _materials(data: GltfDocument) -> list[Material]:
    materials = []
    for mi in range(len(data.array("materials"))):
        where = f"materials[{mi}]"
        mat = data.item("materials", mi)
        # the spec's default factor is 1 where the block exists; a material without one previews light grey
        color = (1.0, 1.0, 1.0) if isinstance(mat.get("pbrMetallicRoughness"), dict) else (0.8, 0.8, 0.8)
        texture = None
        pbr = data.obj(mat, "pbrMetallicRoughness", where)
        pwhere = f"{where}.pbrMetallicRoughness"
        factor = data.numbers(pbr, "baseColorFactor", pwhere, 4, None)
        if factor is not None:
            color = tuple(factor[:3])
        if pbr.get("baseColorTexture") is not None:
            texture = _decode_texture(data, data.obj(pbr, "baseColorTexture", pwhere), f"{pwhere}.baseColorTexture")
        name = mat.get("name")
        materials.append(Material(name if isinstance(name, str) and name else f"material{mi}", color, texture))
    return materials


def _head_joint(data: GltfDocument, world: dict[int, np.ndarray], head_node: int | None,
                flavour: str) -> tuple[int | None, str]:
    if head_node is not None and head_node in world:
        return head_node, f"VRM {'0.x' if flavour == 'vrm0' else '1.0'} humanoid bone 'head'"
    # a rig name on a skin joint first, then on a plain transform node; never on a mesh node: an unrigged file's
    # mesh called "Head" has its node's origin (often the scene's) where a joint would sit at the skull base
    skin_joints = set()
    for k in range(len(data.array("skins"))):
        joints = data.item("skins", k).get("joints")
        skin_joints |= {j for j in joints if _is_int(j)} if isinstance(joints, list) else set()
    for candidates in (sorted(skin_joints & set(world)), sorted(world)):
        for idx in candidates:
            node = data.item("nodes", idx)
            name = node.get("name")
            if isinstance(name, str) and is_head_joint_name(name) and node.get("mesh") is None:
                return idx, f"rig name '{name}'"
    return None, ""


# ---------------------------------------------------------------------------------------------------
# meshes
# ---------------------------------------------------------------------------------------------------
#: glTF primitive modes with a surface: TRIANGLES, TRIANGLE_STRIP, TRIANGLE_FAN
TRIANGLE_MODES = (4, 5, 6)


def triangle_list(indices: np.ndarray, mode: int) -> np.ndarray:
    """The triangles of a primitive's index list (or 0..n-1 without indices), shape (F, 3), int64, in the
    primitive's winding (glTF 2.0, 3.7.2.1): a strip's triangle i is (i, i+1, i+2) for even i and
    (i, i+2, i+1) for odd i; a fan's is (i+1, i+2, 0)."""
    indices = np.asarray(indices, dtype=np.int64).reshape(-1)
    if mode == 4:
        return indices[: len(indices) // 3 * 3].reshape(-1, 3)
    count = max(len(indices) - 2, 0)
    i = np.arange(count)
    if mode == 5:
        odd = i % 2
        return np.stack([indices[i], indices[i + 1 + odd], indices[i + 2 - odd]], axis=1)
    if mode == 6:
        return np.stack([indices[i + 1], indices[i + 2], np.full(count, indices[0] if count else 0)], axis=1)
    raise ValueError(f"primitive mode {mode} has no triangles")


def _primitive_geometry(data: GltfDocument, mesh_index: int, prim_index: int, prim: dict, mode: int = 4):
    """(positions (V, 3), normals (V, 3) or None, uvs (V, 2) or None, faces (F, 3)) of a triangle primitive,
    all local to its node; None for a primitive without POSITION."""
    where = f"meshes[{mesh_index}].primitives[{prim_index}]"
    attrs = data.obj(prim, "attributes", where)
    for key, value in attrs.items():
        if not _is_int(value):
            raise data.fail(f"{where}.attributes.{key}", f"is {_describe(value)}, not an accessor index")
    extensions = prim.get("extensions")
    if isinstance(extensions, dict):
        for name in UNSUPPORTED_EXTENSIONS:
            if name in extensions:
                raise data.fail(where, f"is compressed with {name}, which kirikomi cannot decode")
    pos_index = data.ref(attrs, "POSITION", "accessors", f"{where}.attributes")
    if pos_index is None:
        return None
    local = data.accessor_values(pos_index, f"{where}.attributes.POSITION", types=("VEC3",))
    n = len(local)

    def attribute(name, types):
        index = data.ref(attrs, name, "accessors", f"{where}.attributes")
        if index is None:
            return None
        return data.accessor_values(index, f"{where}.attributes.{name}", types=types, count=n)

    normals = attribute("NORMAL", ("VEC3",))
    uv = attribute("TEXCOORD_0", ("VEC2",))
    colours = attribute("COLOR_0", ("VEC3", "VEC4")) if isinstance(attrs, dict) and "COLOR_0" in attrs else None
    index = data.ref(prim, "indices", "accessors", where)
    if index is None:
        faces = np.arange(n, dtype=np.int64)
    else:
        faces = data.accessor_values(index, f"{where}.indices", types=("SCALAR",), integer=True).reshape(-1)
        if faces.max(initial=0) >= n:
            raise data.fail(f"{where}.indices", f"names vertex {int(faces.max())}; the primitive has {n} "
                                                f"(attributes.POSITION)")
    triangles = triangle_list(faces, mode)
    tint = None
    if colours is not None and len(triangles):
        rgb = np.asarray(colours, dtype=np.float64)[:, :3]
        tint = mean_tint(local, triangles, rgb[triangles].mean(axis=1),
                         spread=rgb[distinct_indices(triangles, len(rgb))])
    return local, normals, uv, triangles, tint


def _skin_data(data: GltfDocument, skin_index: int, world: dict, posed: dict):
    """(joint nodes, rest (J, 4, 4), posed (J, 4, 4)) of ``skins[skin_index]``."""
    where = f"skins[{skin_index}]"
    skin = data.item("skins", skin_index)
    joints = skin.get("joints")
    n = len(data.array("nodes"))
    if not isinstance(joints, list) or not joints or not all(_is_int(j) and 0 <= j < n for j in joints):
        raise data.fail(f"{where}.joints", f"must be a non-empty array of node indices (0..{n - 1})")
    ibm_index = data.ref(skin, "inverseBindMatrices", "accessors", where)
    if ibm_index is None:
        ibm = np.tile(np.eye(4), (len(joints), 1, 1))
    else:
        ibm = data.accessor_values(ibm_index, f"{where}.inverseBindMatrices", types=("MAT4",), count=len(joints))
        ibm = ibm.reshape(-1, 4, 4).transpose(0, 2, 1)
    with np.errstate(over="ignore", invalid="ignore"):
        rest = np.stack([world.get(j, np.eye(4)) @ ibm[k] for k, j in enumerate(joints)])
        now = np.stack([posed.get(j, np.eye(4)) @ ibm[k] for k, j in enumerate(joints)])
    return joints, rest, now


def read_gltf(path: str | os.PathLike, time: float | None = None, animation: int = 0) -> Character:
    """Load a .gltf/.glb/.vrm file into a :class:`Character` (world space).

    Args:
        time: seconds into ``animation`` to pose the skeleton at; None for the rest pose. The rest
            pose is kept in ``MeshPart.rest_vertices`` and the joints' rest matrices.
    """
    path = Path(path)
    data = GltfDocument.read(path)
    nodes = data.array("nodes")
    roots = _scene_roots(data)

    world, node_paths, parent_of = _world_matrices(data, roots, None)
    posed = world
    if time is not None:
        posed, _, _ = _world_matrices(data, roots, _sample_animation(data, animation, time))

    materials = _materials(data)

    # joints: every node used by a skin, plus the VRM spring-bone and humanoid nodes
    springs = _spring_groups(data)
    skins = {}
    for idx in sorted(world):
        node = data.item("nodes", idx)
        skin_index = data.ref(node, "skin", "skins", f"nodes[{idx}]")
        if skin_index is not None and skin_index not in skins:
            skins[skin_index] = _skin_data(data, skin_index, world, posed)
    joint_nodes = sorted({j for joints, _, _ in skins.values() for j in joints} | set(springs))
    joint_index = {n: k for k, n in enumerate(joint_nodes)}
    joints = []
    for n in joint_nodes:
        group, up = "", n
        while up != -1 and not group:  # a joint below a spring bone belongs to its group
            group = springs.get(up, "")
            up = parent_of.get(up, -1)
        name = data.item("nodes", n).get("name")
        joints.append(Joint(name=name if isinstance(name, str) and name else f"node{n}", node=n, parent=-1,
                            spring_group=group, rest=world.get(n, np.eye(4)), posed=posed.get(n, np.eye(4))))
    for j in joints:
        p = parent_of.get(j.node, -1)
        while p != -1 and p not in joint_index:
            p = parent_of.get(p, -1)
        j.parent = joint_index.get(p, -1)

    parts: list[MeshPart] = []
    vertex_coloured: list[tuple[str, np.ndarray]] = []  # (primitive, its mean COLOR_0)
    triangles = vertices = 0
    for idx in sorted(world):
        node = data.item("nodes", idx)
        mesh_index = data.ref(node, "mesh", "meshes", f"nodes[{idx}]")
        if mesh_index is None:
            continue
        mesh = data.item("meshes", mesh_index)
        primitives = data.objects(mesh, "primitives", f"meshes[{mesh_index}]", required=True)
        skin_index = data.ref(node, "skin", "skins", f"nodes[{idx}]")
        skin = skins.get(skin_index) if skin_index is not None else None
        mesh_name = mesh.get("name") if isinstance(mesh.get("name"), str) else ""
        node_name = node.get("name") if isinstance(node.get("name"), str) else ""
        for pi, prim in enumerate(primitives):
            where = f"meshes[{mesh_index}].primitives[{pi}]"
            mode = data.integer(prim, "mode", where, default=4, hi=6)
            if mode not in TRIANGLE_MODES:  # points and lines have no surface for a band
                kind = ("points", "lines", "line loop", "line strip")[mode]
                data.warnings.append(f"{where} ({mesh_name or node_name or 'unnamed'}) draws {kind} (mode {mode}): "
                                     "no surface, skipped")
                continue
            geometry = _primitive_geometry(data, mesh_index, pi, prim, mode)
            if geometry is None:
                continue
            local, local_n, uv, faces, tint = geometry
            triangles += len(faces)
            vertices += len(local)  # each primitive keeps all of its accessor's vertices, whatever it indexes
            check_memory(triangles * BYTES_PER_TRIANGLE + vertices * BYTES_PER_VERTEX,
                         f"{data.path}: {triangles:,} triangles and {vertices:,} vertices so far (at nodes[{idx}], "
                         f"meshes[{mesh_index}]; a mesh instanced by several nodes counts for each, and primitives "
                         "sharing one vertex accessor each count all of it)",
                         "simplify the asset or load fewer instances")
            material = data.ref(prim, "material", "materials", where)
            if tint is not None:  # glTF multiplies the base colour by COLOR_0 (3.9.2): the mesh previews as tinted
                material = tinted(materials, material, tint[0])
                if tint[1]:
                    vertex_coloured.append((where, tint[0]))
            attrs = prim["attributes"]
            skin_joints = skin_weights = None
            if skin is not None and "JOINTS_0" in attrs and "WEIGHTS_0" in attrs:
                # a skinned mesh ignores its node's transform (glTF 2.0, 3.7.3.3): joints place it
                skin_nodes, skin_rest, skin_posed = skin
                jl = data.accessor_values(data.ref(attrs, "JOINTS_0", "accessors", f"{where}.attributes"),
                                          f"{where}.attributes.JOINTS_0", types=("VEC4",), count=len(local),
                                          integer=True)
                weights = data.accessor_values(data.ref(attrs, "WEIGHTS_0", "accessors", f"{where}.attributes"),
                                               f"{where}.attributes.WEIGHTS_0", types=("VEC4",), count=len(local))
                if jl.max(initial=0) >= len(skin_nodes):
                    raise data.fail(f"{where}.attributes.JOINTS_0", f"uses joint {int(jl.max())} of a "
                                                                    f"{len(skin_nodes)}-joint skin")
                if not np.all(np.isfinite(weights)):
                    raise data.fail(f"{where}.attributes.WEIGHTS_0", "holds NaN or infinite weights")
                total = weights.sum(axis=1, keepdims=True)
                weights = np.divide(weights, total, out=np.zeros_like(weights), where=total > 0)
                with np.errstate(over="ignore", invalid="ignore"):
                    pos, nrm = _skin(local, local_n, jl, weights, skin_posed)
                    rest = _skin(local, None, jl, weights, skin_rest)[0] if time is not None else None
                skin_joints = np.asarray([joint_index[j] for j in skin_nodes])[jl]
                skin_weights = weights
            else:
                m, m_rest = posed[idx], world[idx]
                with np.errstate(over="ignore", invalid="ignore"):
                    pos = local @ m[:3, :3].T + m[:3, 3]
                    rest = local @ m_rest[:3, :3].T + m_rest[:3, 3] if time is not None else None
                    nrm = None
                    if local_n is not None and np.all(np.isfinite(m[:3, :3])) and abs(np.linalg.det(m[:3, :3])) > 0:
                        nrm = local_n @ np.linalg.inv(m[:3, :3])  # else normals come from the faces
                    if np.linalg.det(m[:3, :3]) < 0:
                        faces = faces[:, ::-1]
            if nrm is not None:
                length = np.linalg.norm(nrm, axis=1, keepdims=True)
                with np.errstate(invalid="ignore"):
                    nrm = np.divide(nrm, length, out=np.zeros_like(nrm), where=length > 0)
                nrm = nrm if np.all(np.isfinite(nrm)) else None
            name = node_name or mesh_name or f"mesh{mesh_index}"
            if len(primitives) > 1:
                name = f"{name}_{pi}"
            part_path = node_paths[idx] + (f"/primitive{pi}" if len(primitives) > 1 else "")
            parts.append(MeshPart(name=name, path=part_path, vertices=pos, faces=faces, uvs=uv, normals=nrm,
                                  material=material if material is not None else -1,
                                  mesh_name=mesh_name if node_name and mesh_name and mesh_name != node_name else "",
                                  rest_vertices=rest, skin_joints=skin_joints, skin_weights=skin_weights,
                                  gltf_primitive=(mesh_index, pi)))

    if vertex_coloured:
        carry = "primitives carry" if len(vertex_coloured) > 1 else "primitive carries"
        data.warnings.append(f"{len(vertex_coloured)} {carry} vertex colours that vary (attributes.COLOR_0), each "
                             "read as its mean over the surface times its material's base colour "
                             f"({tint_summary(vertex_coloured)}): a gradient previews flat, and the automatic band "
                             "colour follows the mean")
    flavour, head_node = _vrm_info(data)
    hint = HeadHint(forward=np.array([0.0, 0.0, -1.0 if flavour == "vrm0" else 1.0]))
    head_node, reason = _head_joint(data, world, head_node, flavour)
    if head_node is not None:
        name = nodes[head_node].get("name")
        hint.joint_position = world[head_node][:3, 3].copy()
        hint.joint_name = name if isinstance(name, str) and name else f"node{head_node}"
        hint.joint_reason = reason
        hint.joint_node = int(head_node)
        if time is not None:
            hint.motion = posed[head_node] @ _inverse(world[head_node], f"nodes[{head_node}] (the head joint)", data)
    return Character(source=str(path), format=flavour or "gltf", parts=parts, materials=materials,
                     head_hint=hint, joints=joints, time=time, warnings=list(data.warnings))


def _skin(local: np.ndarray, local_n: np.ndarray | None, joints: np.ndarray, weights: np.ndarray,
          matrices: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Linear blend skinning: positions (V, 3) and normals (V, 3) through (J, 4, 4) joint matrices."""
    mats = np.einsum("vk,vkij->vij", weights, matrices[joints])
    pos = np.einsum("vij,vj->vi", mats[:, :3, :3], local) + mats[:, :3, 3]
    nrm = None
    if local_n is not None and np.all(np.isfinite(mats)):
        inv_t = np.linalg.inv(mats[:, :3, :3] + np.where(np.abs(np.linalg.det(mats[:, :3, :3]))[:, None, None]
                                                         < 1e-30, np.eye(3), 0)).transpose(0, 2, 1)
        nrm = np.einsum("vij,vj->vi", inv_t, local_n)
    return pos, nrm


class GltfLoader:
    """Loader plugin for glTF 2.0 (.gltf, .glb) and VRM (.vrm, a GLB)."""

    name = "gltf"
    extensions = (".glb", ".gltf", ".vrm")

    @staticmethod
    def identify(head: bytes, path: Path) -> bool:
        if head[:4] == b"glTF":
            return True
        text = head.lstrip()[:1]
        if text == b"{" and b'"asset"' in head:
            return True
        return text == b"{" and path.suffix.lower() == ".gltf"

    @staticmethod
    def load(path: Path, time: float | None = None) -> Character:
        return read_gltf(path, time=time)


# ---------------------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------------------
def _pygltflib():
    try:
        import pygltflib
    except ImportError as exc:  # pragma: no cover - a declared dependency
        from ..errors import DependencyError

        raise DependencyError("writing GLB needs pygltflib: pip install pygltflib") from exc
    return pygltflib


def _decompose(m: np.ndarray) -> tuple[list[float], list[float], list[float]]:
    """TRS of a 4x4 without shear: translation, rotation quaternion (x, y, z, w), scale."""
    lin = m[:3, :3]
    scale = np.linalg.norm(lin, axis=0)
    rot = lin / scale
    if np.linalg.det(rot) < 0:
        scale[0], rot[:, 0] = -scale[0], -rot[:, 0]
    w = np.sqrt(max(0.0, 1 + rot[0, 0] + rot[1, 1] + rot[2, 2])) / 2
    x = np.copysign(np.sqrt(max(0.0, 1 + rot[0, 0] - rot[1, 1] - rot[2, 2])) / 2, rot[2, 1] - rot[1, 2])
    y = np.copysign(np.sqrt(max(0.0, 1 - rot[0, 0] + rot[1, 1] - rot[2, 2])) / 2, rot[0, 2] - rot[2, 0])
    z = np.copysign(np.sqrt(max(0.0, 1 - rot[0, 0] - rot[1, 1] + rot[2, 2])) / 2, rot[1, 0] - rot[0, 1])
    q = np.array([x, y, z, w])
    return m[:3, 3].tolist(), (q / np.linalg.norm(q)).tolist(), scale.tolist()


def write_glb(character: Character, path: str | os.PathLike, extras: dict | None = None, *,
              root_matrix: np.ndarray | None = None, mesh_node_matrix: np.ndarray | None = None,
              extensions: dict | None = None, animation: dict | None = None) -> Path:
    """Write the character as a GLB, one node and mesh per part, atomically.

    Args:
        root_matrix: 4x4 (column vectors) on the root node; geometry and joints are written through its
            inverse, so the world-space result is unchanged (an FBX export's x100 / axis rotation).
        mesh_node_matrix: 4x4 on every *skinned* mesh node, which glTF says to ignore (a fixture trap).
        extensions: top-level glTF extensions (e.g. VRM); ``{node_ref}`` values "joint:NAME" are replaced
            by the joint's node index.
        animation: ``{"times": (K,), "rotations": {joint name: (K, 4) xyzw}}`` for a LINEAR animation.
    Parts with ``skin_joints``/``skin_weights`` are skinned to ``character.joints`` (rest matrices).
    """
    pygltflib = _pygltflib()
    blob = bytearray()
    buffer_views, accessors = [], []
    inv_root = np.linalg.inv(root_matrix) if root_matrix is not None else np.eye(4)

    def add(array: np.ndarray, target: int | None, with_bounds: bool = False) -> int:
        array = np.ascontiguousarray(array)
        while len(blob) % 4:
            blob.append(0)
        offset = len(blob)
        blob.extend(array.tobytes())
        buffer_views.append(pygltflib.BufferView(buffer=0, byteOffset=offset, byteLength=array.nbytes,
                                                 target=target))
        if array.dtype == np.uint32:
            ctype, atype = 5125, "SCALAR"
        elif array.dtype == np.uint16:
            ctype, atype = 5123, "VEC4"
        elif array.ndim == 3:
            ctype, atype = 5126, "MAT4"
        else:
            ctype, atype = 5126, {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4"}[array.shape[1]]
        acc = pygltflib.Accessor(bufferView=len(buffer_views) - 1, componentType=ctype,
                                 count=int(array.shape[0]), type=atype)
        if with_bounds:
            lo, hi = finite_bounds(array)  # a vertex no triangle uses may hold NaN: JSON cannot
            acc.min, acc.max = lo.tolist(), hi.tolist()
        accessors.append(acc)
        return len(accessors) - 1

    def local(points: np.ndarray) -> np.ndarray:
        return points @ inv_root[:3, :3].T + inv_root[:3, 3]

    nodes: list = []
    # joints first, as node indices 0..J-1, parented by Joint.parent, placed by their rest matrices
    joint_world = [inv_root @ j.rest for j in character.joints]
    for k, j in enumerate(character.joints):
        parent_world = joint_world[j.parent] if j.parent >= 0 else np.eye(4)
        t, r, sc = _decompose(np.linalg.inv(parent_world) @ joint_world[k])
        nodes.append(pygltflib.Node(name=j.name, translation=t, rotation=r, scale=sc,
                                    children=[c for c, jj in enumerate(character.joints) if jj.parent == k]))
    skin_index = None
    skins = []
    if character.joints:
        ibm = np.stack([np.linalg.inv(w).T for w in joint_world]).astype(np.float32)  # column-major
        skins.append(pygltflib.Skin(joints=list(range(len(character.joints))), inverseBindMatrices=add(ibm, None),
                                    skeleton=next(k for k, j in enumerate(character.joints) if j.parent < 0)))
        skin_index = 0
    meshes = []
    mesh_nodes: list[int] = []
    skinned_nodes: list[int] = []
    for part in character.parts:
        normals = part.vertex_normals() @ inv_root[:3, :3].T
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        # vertices no face uses have no normal; glTF wants unit normals everywhere
        normals = np.where(length > 0, normals / np.maximum(length, 1e-30), [0.0, 1.0, 0.0])
        attrs = pygltflib.Attributes(POSITION=add(local(part.rest).astype(np.float32), 34962, True),
                                     NORMAL=add(normals.astype(np.float32), 34962))
        if part.uvs is not None:
            attrs.TEXCOORD_0 = add(part.uvs.astype(np.float32), 34962)
        skinned = skin_index is not None and part.skin_joints is not None
        if skinned:
            k = part.skin_joints.shape[1]
            joints4 = np.zeros((len(part.vertices), 4), np.uint16)
            weights4 = np.zeros((len(part.vertices), 4), np.float32)
            joints4[:, :min(k, 4)] = part.skin_joints[:, :4]
            weights4[:, :min(k, 4)] = part.skin_weights[:, :4]
            attrs.JOINTS_0 = add(joints4, 34962)
            attrs.WEIGHTS_0 = add(weights4, 34962)
        indices = add(part.faces.reshape(-1).astype(np.uint32), 34963)
        prim = pygltflib.Primitive(attributes=attrs, indices=indices,
                                   material=part.material if part.material >= 0 else None)
        meshes.append(pygltflib.Mesh(name=part.name, primitives=[prim]))
        node = pygltflib.Node(name=part.name, mesh=len(meshes) - 1)
        if skinned:
            node.skin = skin_index
            if mesh_node_matrix is not None:
                node.matrix = np.asarray(mesh_node_matrix, dtype=np.float64).T.reshape(-1).tolist()
        (skinned_nodes if skinned else mesh_nodes).append(len(nodes))
        nodes.append(node)
    root_children = [k for k, j in enumerate(character.joints) if j.parent < 0] + mesh_nodes
    root = pygltflib.Node(name="Character", children=root_children)
    if root_matrix is not None:
        root.matrix = np.asarray(root_matrix, dtype=np.float64).T.reshape(-1).tolist()
    nodes.append(root)
    # skinned mesh nodes sit at the scene root: their transforms are ignored anyway (glTF 3.7.3.3)
    mats = [pygltflib.Material(name=m.name, pbrMetallicRoughness=pygltflib.PbrMetallicRoughness(
        baseColorFactor=[*map(float, m.base_color), 1.0], metallicFactor=0.0, roughnessFactor=0.9))
        for m in character.materials]
    animations = []
    if animation:
        times = np.asarray(animation["times"], dtype=np.float32).reshape(-1, 1)
        t_acc = add(times, None, with_bounds=True)
        samplers, channels = [], []
        for name, rot in animation["rotations"].items():
            node = next(k for k, j in enumerate(character.joints) if j.name == name)
            samplers.append(pygltflib.AnimationSampler(input=t_acc, output=add(np.asarray(rot, np.float32), None),
                                                       interpolation="LINEAR"))
            target = pygltflib.AnimationChannelTarget(node=node, path="rotation")
            channels.append(pygltflib.AnimationChannel(sampler=len(samplers) - 1, target=target))
        animations.append(pygltflib.Animation(name="sway", samplers=samplers, channels=channels))
    doc = pygltflib.GLTF2(
        asset=pygltflib.Asset(version="2.0", generator="kirikomi_assets"),
        scene=0, scenes=[pygltflib.Scene(nodes=[len(nodes) - 1, *skinned_nodes])], nodes=nodes, meshes=meshes,
        materials=mats, accessors=accessors, bufferViews=buffer_views, skins=skins, animations=animations,
        buffers=[pygltflib.Buffer(byteLength=len(blob))],
    )
    if extras:
        doc.asset.extras = json.loads(json.dumps(extras))
    if extensions:
        names = {j.name: k for k, j in enumerate(character.joints)}

        def resolve(v):
            if isinstance(v, str) and v.startswith("joint:"):
                return names[v[6:]]
            if isinstance(v, dict):
                return {k: resolve(x) for k, x in v.items()}
            if isinstance(v, list):
                return [resolve(x) for x in v]
            return v

        doc.extensions = resolve(json.loads(json.dumps(extensions)))
        doc.extensionsUsed = sorted(extensions)
    doc.set_binary_blob(bytes(blob))
    with atomic_path(path) as tmp:
        doc.save_binary(str(tmp))
    return Path(path)
