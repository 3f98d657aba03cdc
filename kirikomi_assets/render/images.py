"""Image output: 8-bit sRGB PNG (:func:`encode_png`; Pillow reads images), linear half-float EXR (OpenImageIO),
contact sheets."""

from __future__ import annotations

import os
import zlib
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from ..errors import DependencyError, InputError
from ..files import atomic_path, png_text
from ..srgb import linear_to_srgb, srgb_to_linear  # the one definition; importable from here too


def _to_rgb8_numpy(color: np.ndarray) -> np.ndarray:
    return np.round(linear_to_srgb(np.moveaxis(color, 0, -1)) * 255.0).astype(np.uint8)


_RGB8_TABLES: list = []


def rgb8_tables() -> tuple[np.ndarray, np.ndarray]:
    """Where the 8-bit sRGB code of a float32 linear value steps up, found once by bisection over the float32
    values with the numpy conversion itself (so the compiled conversion is that function, not a second one).

    Returns ``(thresholds, start)``: ``thresholds[k]`` (255,) float32 is the smallest value coded k + 1 or more;
    ``start[i]`` (4097,) uint8 is the code of ``i / 4096``, from which at most a step or two remain.
    """
    if not _RGB8_TABLES:
        def code(c):
            return _to_rgb8_numpy(np.asarray(c, dtype=np.float32).reshape(1, 1, -1).repeat(3, axis=0))[0, :, 0]

        # bisection on the float32 bit patterns of [0, 1] (monotonic in value), all 255 codes at once
        lo = np.zeros(255, np.int64)
        hi = np.full(255, np.float32(1.0).view(np.int32), np.int64)
        levels = np.arange(1, 256)
        while np.any(hi - lo > 1):
            mid = (lo + hi) // 2
            below = code(mid.astype(np.int32).view(np.float32)) < levels
            lo = np.where(below, mid, lo)
            hi = np.where(below, hi, mid)
        thresholds = hi.astype(np.int32).view(np.float32)
        start = code(np.arange(4097, dtype=np.float32) / np.float32(4096)).astype(np.uint8)
        _RGB8_TABLES.append((thresholds, start))
    return _RGB8_TABLES[0]


def to_rgb8(color: np.ndarray) -> np.ndarray:
    """(3, H, W) linear float -> (H, W, 3) uint8 sRGB (:func:`linear_to_srgb`, rounded).

    Where the compiled kernels are loaded (a view was rendered), a table look-up gives the same codes in a
    tenth of the time; otherwise numpy computes the transfer function.
    """
    import sys

    if "kirikomi_assets.render.kernels" in sys.modules and color.dtype == np.float32 and color.ndim == 3:
        from .kernels import linear_to_rgb8

        thresholds, start = rgb8_tables()
        out = np.empty((color.shape[1], color.shape[2], 3), dtype=np.uint8)
        linear_to_rgb8(np.ascontiguousarray(color), thresholds, start, out)
        return out
    return _to_rgb8_numpy(color)


def _png_chunk(kind: bytes, body: bytes) -> bytes:
    return len(body).to_bytes(4, "big") + kind + body + zlib.crc32(kind + body).to_bytes(4, "big")


def encode_png(pixels: np.ndarray, text: dict[str, str] | None = None, level: int = 1) -> bytes:
    """An 8-bit PNG of ``pixels``: shape (H, W) grey, (H, W, 3) RGB or (H, W, 4) RGBA, uint8; ``text`` becomes
    ``tEXt`` chunks (Latin-1) before the image data.

    Every row is stored with the PNG "Up" filter (its difference from the row above, one numpy subtraction)
    and deflated at zlib ``level``: files of the size Pillow writes at its level 1 in under half its time
    (Pillow chooses a filter per row by trying them all: 12.6 vs 5.8 ms for a 512^2 preview), and zlib lets
    go of the GIL, so previews encode side by side. Pillow reads them back (and every other image we read).
    """
    pixels = np.ascontiguousarray(pixels, dtype=np.uint8)
    if pixels.ndim == 2:
        pixels = pixels[..., None]
    height, width, channels = pixels.shape
    if channels not in (1, 3, 4) or width == 0 or height == 0:
        raise ValueError(f"cannot encode pixels of shape {pixels.shape} as PNG")
    rows = pixels.reshape(height, width * channels)
    scanlines = np.empty((height, width * channels + 1), dtype=np.uint8)
    scanlines[:, 0] = 2  # filter type Up
    scanlines[0, 1:] = rows[0]  # the row above the first is zeros
    np.subtract(rows[1:], rows[:-1], out=scanlines[1:, 1:])  # modulo 256, as the filter is defined
    colour_type = {1: 0, 3: 2, 4: 6}[channels]
    header = width.to_bytes(4, "big") + height.to_bytes(4, "big") + bytes([8, colour_type, 0, 0, 0])
    chunks = [_png_chunk(b"IHDR", header)]
    chunks += [_png_chunk(b"tEXt", key.encode("latin-1") + b"\0" + value.encode("latin-1"))
               for key, value in (text or {}).items()]
    chunks += [_png_chunk(b"IDAT", zlib.compress(scanlines.data, level)), _png_chunk(b"IEND", b"")]
    return b"\x89PNG\r\n\x1a\n" + b"".join(chunks)


def write_png(path: str | os.PathLike, color: np.ndarray) -> Path:
    """Write (3, H, W) linear RGB as 8-bit sRGB PNG, or (H, W) [0, 1] as 8-bit grey (no transfer)."""
    pixels = np.round(np.clip(color, 0, 1) * 255).astype(np.uint8) if color.ndim == 2 else to_rgb8(color)
    return write_pixels_png(path, pixels)


def write_pixels_png(path: str | os.PathLike, pixels: np.ndarray, marked: bool = True) -> Path:
    """Write uint8 ``pixels`` (see :func:`encode_png`) as a PNG, atomically; ``marked`` adds kirikomi's
    ``Software`` text (:func:`~kirikomi_assets.files.png_text`), which lets a later run replace the file."""
    data = encode_png(pixels, png_text() if marked else None)
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_exr(path: str | os.PathLike, color: np.ndarray, alpha: np.ndarray | None = None) -> Path:
    """Write (3, H, W) linear RGB (+ optional (H, W) alpha) as a half-float, zip-compressed EXR."""
    try:
        import OpenImageIO as oiio
    except ImportError as exc:
        raise DependencyError("writing EXR needs OpenImageIO: pip install OpenImageIO") from exc
    pixels = np.moveaxis(color, 0, -1)
    if alpha is not None:
        pixels = np.concatenate([pixels, alpha[..., None]], axis=-1)
    pixels = np.ascontiguousarray(pixels, dtype=np.float32)
    h, w, c = pixels.shape
    spec = oiio.ImageSpec(w, h, c, oiio.HALF)
    spec.attribute("compression", "zip")
    spec.channelnames = ("R", "G", "B", "A")[:c]
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None or not out.open(str(tmp), spec):
            raise InputError(f"{path}: OpenImageIO cannot write EXR ({oiio.geterror()})")
        ok = out.write_image(pixels)
        out.close()
        if not ok:
            raise InputError(f"{path}: OpenImageIO failed writing ({oiio.geterror()})")
    return Path(path)


def read_image(path: str | os.PathLike, grey: bool = False) -> np.ndarray:
    """Read an image as float32 (H, W, C) in [0, 1] (8/16-bit scaled; no transfer applied): C = 3 or 4 (RGBA
    where the file has alpha), 1 for a 16-bit grey file, and with ``grey`` also for an 8-bit grey one (a
    mask: a third of the memory and time of its RGB copy).

    ``path`` may name an entry of a .usdz package as USD resolves one (``/a/b.usdz[masks/m.png]``, what
    :func:`~kirikomi_assets.io.usd.checked_asset_file` returns for a mask of a packaged layer): it is read from
    the package through USD's resolver (:func:`~kirikomi_assets.io.usd.read_asset_bytes`).
    """
    from ..io.resources import MAX_IMAGE_FILE_BYTES, image_problem, is_package_relative, open_image, read_regular_file

    text = os.fspath(path)
    if is_package_relative(text):
        from ..io.usd import read_asset_bytes

        data = read_asset_bytes(text, text, MAX_IMAGE_FILE_BYTES)
    else:
        # a regular file of a sane size whose header declares a sane picture (no FIFO, device or bomb)
        data = read_regular_file(Path(text), text, limit=MAX_IMAGE_FILE_BYTES)
    path = text
    problem = image_problem(data)
    if problem:
        raise InputError(f"{path}: {problem}")
    try:
        with open_image(data) as img:
            img.load()
            mode = img.mode
            if mode in ("I;16", "I;16B", "I"):
                arr = np.asarray(img, dtype=np.float32) / 65535.0
                return arr[..., None]
            if grey and mode == "L":
                return (np.asarray(img, dtype=np.float32) * np.float32(1 / 255.0))[..., None]
            arr = np.asarray(img.convert("RGBA" if "A" in mode else "RGB"), dtype=np.float32) / 255.0
            return arr
    except Image.UnidentifiedImageError as exc:  # its message names the in-memory buffer, not the file
        raise InputError(f"{path}: not an image kirikomi reads (PNG, JPEG, TIFF, BMP ...); a file of another "
                         f"kind renamed?") from exc
    except MemoryError:
        raise
    except Exception as exc:  # noqa: BLE001 - Pillow's decoders raise SyntaxError, NotImplementedError ... on junk
        raise InputError(f"{path}: not a readable image ({type(exc).__name__}: {exc})") from exc


def decode_texture(data: bytes, max_size: int = 1024, srgb: bool = True) -> np.ndarray | None:
    """Image bytes (PNG, JPEG ...) -> (H, W, 3) float32 linear RGB, at most ``max_size`` px; None if unreadable.

    ``srgb`` says the file holds sRGB colours (base colour textures do); otherwise values are taken as they are.
    """
    from ..io.resources import open_image

    try:
        with open_image(data) as img:
            img = img.convert("RGBA").convert("RGB") if img.mode == "P" else img.convert("RGB")
            if max(img.size) > max_size:
                img.thumbnail((max_size, max_size))
            values = np.asarray(img, dtype=np.float32) / 255.0
    except MemoryError:
        raise
    except Exception:  # noqa: BLE001 - Pillow's decoders raise SyntaxError, NotImplementedError ... on junk
        return None  # an unreadable texture only costs the preview its colours
    return srgb_to_linear(values).astype(np.float32) if srgb else values


def _font(size: int):
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow without FreeType
        return ImageFont.load_default()


def contact_sheet(images: list[tuple[str, np.ndarray]], columns: int | None = None, title: str = "",
                  tile: int | None = None) -> np.ndarray:
    """Labelled grid of views.

    Args:
        images: (label, image) pairs, all the same size; each image (H, W, 3) uint8 sRGB (``RenderResult.rgb8``)
            or (3, H, W) float linear RGB (converted with :func:`to_rgb8`).
        columns: tiles per row (default: all in one row up to 5).
        title: text at the top.
        tile: tile width in pixels (None: the images' own size). A whole fraction of the size is a box filter
            (``Image.reduce``), anything else Lanczos.
    Returns:
        (H_sheet, W_sheet, 3) uint8 sRGB.
    """
    if not images:
        raise ValueError("contact sheet needs at least one image")
    tiles = [Image.fromarray(c if c.dtype == np.uint8 else to_rgb8(c)) for _, c in images]
    if tile and tile != tiles[0].width:
        factor = tiles[0].width // tile
        if tile * factor == tiles[0].width and tiles[0].height % factor == 0:
            tiles = [t.reduce(factor) for t in tiles]
        else:
            tiles = [t.resize((tile, tile * t.height // t.width), Image.Resampling.LANCZOS) for t in tiles]
    tw, th = tiles[0].size
    cols = columns or min(len(tiles), 5)
    rows = (len(tiles) + cols - 1) // cols
    label_h = max(18, th // 14)
    title_h = label_h + 8 if title else 0
    pad = 6
    sheet = Image.new("RGB", (cols * (tw + pad) + pad, title_h + rows * (th + label_h + pad) + pad), (32, 34, 40))
    draw = ImageDraw.Draw(sheet)
    font = _font(int(label_h * 0.8))
    if title:
        draw.text((pad, pad), title, fill=(235, 235, 240), font=font)
    for k, ((label, _), img) in enumerate(zip(images, tiles, strict=True)):
        r, c = divmod(k, cols)
        x = pad + c * (tw + pad)
        y = title_h + pad + r * (th + label_h + pad)
        sheet.paste(img, (x, y + label_h))
        draw.text((x + 2, y + 1), label, fill=(235, 235, 240), font=font)
    return np.asarray(sheet)
