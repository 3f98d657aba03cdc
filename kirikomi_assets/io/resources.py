"""What an input may make kirikomi read: files inside the asset's own folder, and ``data:`` URIs. Nothing else.

Assets from outside the studio (marketplace avatars, uploads) name other files: glTF buffers and images by
URI, USD textures and masks by asset path, command options by path. This module is the one place that turns
such a name into bytes, by these rules:

* a ``data:`` URI is decoded where it stands (base64 strictly: a bad character is an error, not skipped);
* any other URI with a scheme (``http:``, ``file:``, ``C:`` ...) is refused: nothing is fetched from the
  network, and absolute locations are not the asset's;
* absolute paths and ``..`` components are refused, also when percent-encoded (``%2e%2e%2f``) or written
  with backslashes; NUL bytes are refused;
* the remaining relative path is resolved with every symlink followed, and must still lie inside the
  asset's folder (a link inside the folder to a file inside it is fine; a link out of it is not);
* only regular files are read: FIFOs, devices (``/dev/zero``, ``/dev/urandom``), sockets and directories
  are refused before they are opened, so nothing blocks or streams forever; the file is opened
  non-blocking and checked again on its descriptor (the same inode, still regular);
* sizes are checked before reading: against what the referring file declares (a glTF buffer's
  ``byteLength``) and against a cap per kind of file, so a lying header cannot make kirikomi allocate more
  than the file holds.

Errors are :class:`~kirikomi_assets.errors.InputError` whose message starts with ``where`` (the referring
file and field, e.g. ``asset.gltf: images[0].uri '../x.png'``) and says what is wrong.
"""

from __future__ import annotations

import base64
import binascii
import os
import re
import stat
from pathlib import Path
from urllib.parse import unquote_to_bytes

from ..errors import InputError

#: one glTF buffer or image, or a USD texture, read into memory
MAX_RESOURCE_BYTES = 2 * 1024**3
#: a file given on the command line that is not an asset (``--params``, ``--config``)
MAX_OPTION_FILE_BYTES = 16 * 1024**2
#: an image given on the command line (``--mask``) or a mask a layer names
MAX_IMAGE_FILE_BYTES = 512 * 1024**2

_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.\-]*:")


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a device"),
                       (stat.S_ISBLK, "a device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def decode_data_uri(uri: str, where: str) -> bytes:
    """The bytes of a ``data:[<type>][;base64],<data>`` URI (RFC 2397)."""
    header, comma, payload = uri[5:].partition(",")
    if not comma:
        raise InputError(f"{where}: a data: URI needs a ',' before its data")
    if header.endswith(";base64"):
        try:
            return base64.b64decode(payload.strip(), validate=True)
        except (binascii.Error, ValueError) as exc:
            raise InputError(f"{where}: the data: URI is not valid base64 ({exc})") from exc
    return unquote_to_bytes(payload)


def relative_path(uri: str, where: str) -> str:
    """A URI reference that names a file relative to its folder, percent-decoded; refuses anything else."""
    if _SCHEME.match(uri):
        raise InputError(f"{where}: only relative paths inside the asset's folder and data: URIs are read; "
                         f"this URI has a scheme (nothing is fetched from the network or from absolute locations)")
    try:
        decoded = unquote_to_bytes(uri).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{where}: the URI does not decode to UTF-8 text") from exc
    if not decoded or "\0" in decoded:
        raise InputError(f"{where}: an empty path or one holding a NUL byte names no file")
    path = decoded.replace("\\", "/")
    if path.startswith("/") or _SCHEME.match(path):
        raise InputError(f"{where}: is an absolute path; only files inside the asset's folder are read")
    if ".." in path.split("/"):
        raise InputError(f"{where}: climbs out of its folder with '..'; only files inside the asset's folder "
                         f"are read")
    return path


def is_package_relative(path: str) -> bool:
    """Whether ``path`` names an entry of a USD package as USD's resolver gives one (``/a/b.usdz[masks/m.png]``),
    rather than a file (whose name may hold brackets: ``hair[1].png``)."""
    return path.endswith("]") and ".usdz[" in path.lower()


def package_file(path: str) -> str:
    """The file on disk that ``path`` lies in: the outer ``.usdz`` of a package entry (``/x/a[1]/b.usdz[m.png]``
    -> ``/x/a[1]/b.usdz``), else ``path`` itself. Brackets in folder or file names are not package syntax."""
    if not is_package_relative(path):
        return path
    return path[: path.lower().index(".usdz[") + len(".usdz")]


def inside(path: str | os.PathLike, roots: list[Path], where: str) -> Path:
    """``path`` with every symlink resolved, if it lies inside one of ``roots`` (resolved folders); else refuse."""
    real = Path(os.path.realpath(path))
    for root in roots:
        if real == root or real.is_relative_to(root):
            return real
    raise InputError(f"{where}: resolves to {real}, outside the asset's folder"
                     + (f" ({', '.join(map(str, roots))})" if len(roots) > 1 else f" {roots[0]}" if roots else "")
                     + "; only files inside it are read")


def _open_regular(path: str | os.PathLike, where: str) -> tuple[int, os.stat_result]:
    """A read-only, non-blocking descriptor of ``path`` and its ``stat``, once the path is known to be a regular
    file: checked before it is opened (a FIFO is never opened, so nothing blocks) and again on the descriptor
    (the same inode, still regular). The caller closes the descriptor."""
    try:
        st = os.stat(path)
    except FileNotFoundError as exc:
        raise InputError(f"{where}: no such file") from exc
    except OSError as exc:
        raise InputError(f"{where}: cannot be read ({exc.strerror})") from exc
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{where}: is {_kind(st.st_mode)}; only regular files are read")
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise InputError(f"{where}: cannot be read ({exc.strerror})") from exc
    now = os.fstat(fd)
    if (now.st_dev, now.st_ino) != (st.st_dev, st.st_ino) or not stat.S_ISREG(now.st_mode):
        os.close(fd)
        raise InputError(f"{where}: was replaced while being opened")
    return fd, st


def read_regular_file(path: str | os.PathLike, where: str, *, expected: int | None = None,
                      limit: int = MAX_RESOURCE_BYTES) -> bytes:
    """The bytes of a regular file, refusing FIFOs, devices, sockets and directories before opening them.

    Args:
        expected: how many bytes the referring file says this one holds (glTF ``byteLength``): a shorter file
            is refused, and only that many bytes are read.
        limit: the most bytes this kind of file may hold.
    """
    fd, st = _open_regular(path, where)
    try:
        want = st.st_size if expected is None else expected
        if expected is not None and st.st_size < expected:
            raise InputError(f"{where}: holds {st.st_size} bytes, fewer than the {expected} its byteLength declares")
        if want > limit:
            raise InputError(f"{where}: {want} bytes is more than kirikomi reads for one such file ({limit} bytes)")
        chunks, left = [], want
        while left > 0:
            chunk = os.read(fd, min(left, 64 * 1024**2))
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
    except OSError as exc:
        raise InputError(f"{where}: cannot be read ({exc.strerror})") from exc
    finally:
        os.close(fd)
    data = b"".join(chunks)
    if len(data) < want:
        raise InputError(f"{where}: ended after {len(data)} of {want} bytes (changed while being read)")
    return data


def read_uri(uri: str, folder: Path, where: str, *, expected: int | None = None,
             limit: int = MAX_RESOURCE_BYTES) -> bytes:
    """The bytes a glTF-style URI names: a ``data:`` URI, or a relative path inside ``folder``."""
    if not isinstance(uri, str):
        raise InputError(f"{where}: must be a string, got {type(uri).__name__}")
    if uri.startswith("data:"):
        data = decode_data_uri(uri, where)
        if expected is not None and len(data) < expected:
            raise InputError(f"{where}: holds {len(data)} bytes, fewer than the {expected} its byteLength declares")
        return data if expected is None else data[:expected]
    rel = relative_path(uri, where)
    root = Path(os.path.realpath(folder))
    real = inside(root / rel, [root], where)
    return read_regular_file(real, where, expected=expected, limit=limit)


def read_option_file(path: str | os.PathLike, what: str, limit: int = MAX_OPTION_FILE_BYTES) -> bytes:
    """A file the user names on the command line (``--params``, ``--config``, ``--mask``): a regular file of a
    sane size, read without blocking on a FIFO or streaming a device."""
    return read_regular_file(path, f"{path}" + (f" ({what})" if what else ""), limit=limit)


def read_head(path: str | os.PathLike, count: int, where: str | None = None) -> bytes:
    """The first ``count`` bytes of a regular file (to identify its format), refusing special files."""
    where = where or str(path)
    fd, _ = _open_regular(path, where)
    try:
        return os.read(fd, count)
    except OSError as exc:
        raise InputError(f"{where}: cannot be read ({exc.strerror})") from exc
    finally:
        os.close(fd)


#: images are decoded for preview colours and masks; a larger picture is refused before it is decoded
MAX_IMAGE_PIXELS = 8192 * 8192


def open_image(raw: bytes):
    """Pillow's lazily decoded image of the encoded bytes ``raw`` (a context manager), as ``Image.open`` gives it.

    A PNG (most masks and textures, and everything kirikomi writes) is opened by Pillow's PNG plugin itself:
    ``Image.open`` first imports five format plugins (~13 ms of a short command). Its refusals are the same
    ``UnidentifiedImageError`` (an ``OSError``); the pixel limit is :func:`image_problem`'s.
    """
    import io
    import struct

    from PIL import Image

    if raw[:8] != b"\x89PNG\r\n\x1a\n":
        return Image.open(io.BytesIO(raw))
    from PIL import PngImagePlugin

    try:
        return PngImagePlugin.PngImageFile(io.BytesIO(raw))
    except (SyntaxError, IndexError, TypeError, struct.error) as exc:  # what Image.open takes for "not this format"
        raise Image.UnidentifiedImageError(f"cannot identify image file: {exc}") from exc


def image_problem(raw: bytes) -> str:
    """Why the encoded image ``raw`` must not be decoded (its header declares too many pixels: a
    decompression bomb), or "" when it may be (undecodable bytes are the decoder's to report)."""
    from PIL import Image

    try:
        with open_image(raw) as img:
            w, h = img.size
    except Image.DecompressionBombError as exc:
        return f"declares more pixels than kirikomi decodes ({exc})"
    except Exception:  # noqa: BLE001 - Pillow raises many kinds on junk; the decoder reports it
        return ""
    if w * h > MAX_IMAGE_PIXELS:
        return f"declares {w} x {h} pixels, more than kirikomi decodes ({MAX_IMAGE_PIXELS})"
    return ""
