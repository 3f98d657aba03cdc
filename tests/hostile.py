"""Helpers for the hostile-input tests: building malformed files from valid fixtures, running the command
line in-process under a time bound, and snapshotting folders to prove inputs were not touched.

The GLB container is parsed here with a few lines of ``struct`` of its own, so that the tests do not
depend on the reader they are testing.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import signal
import struct
import sys
from pathlib import Path

from kirikomi_assets.cli import main
from kirikomi_assets.io.gltf import pack_glb

_JSON, _BIN = 0x4E4F534A, 0x004E4942


class Hang(BaseException):
    """A run took longer than its bound (BaseException, so that no ``except Exception`` swallows it)."""


@contextlib.contextmanager
def time_limit(seconds: float):
    """Raise :class:`Hang` after ``seconds``; if the run is stuck inside C code (a FIFO opened by USD), where
    the signal cannot raise, end the whole test process after three times as long, with every thread's
    traceback, rather than let the suite hang."""
    import faulthandler

    def fire(_signum, _frame):
        raise Hang(f"still running after {seconds} s")

    old = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    faulthandler.dump_traceback_later(3 * seconds + 10, exit=True, file=sys.__stderr__)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def cli(*args, timeout: float = 60.0) -> tuple[int, str, str]:
    """Run ``kirikomi ARGS`` in this process: (exit code, stdout, stderr).

    A traceback shows up as the exception escaping ``main`` (the test fails with it); a hang as
    :class:`Hang`. argparse usage errors are exit code 2, as on the command line.
    """
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), time_limit(timeout):
        try:
            code = main([str(a) for a in args])
        except SystemExit as exc:  # argparse
            code = exc.code if isinstance(exc.code, int) else 2
    return code, out.getvalue(), err.getvalue()


def read_glb(path: Path) -> tuple[dict, bytes]:
    raw = Path(path).read_bytes()
    _magic, _version, length = struct.unpack_from("<4sII", raw, 0)
    offset, doc, blob = 12, None, b""
    while offset + 8 <= length:
        size, kind = struct.unpack_from("<II", raw, offset)
        chunk = raw[offset + 8: offset + 8 + size]
        if kind == _JSON:
            doc = json.loads(chunk)
        elif kind == _BIN:
            blob = chunk
        offset += 8 + size
    return doc, blob


def glb_bytes(doc: dict, blob: bytes, json_bytes: bytes | None = None) -> bytes:
    """A GLB of ``doc`` (or of raw ``json_bytes``, for malformed JSON) and ``blob``, packed as kirikomi packs one."""
    return pack_glb(json_bytes if json_bytes is not None else json.dumps(doc, separators=(",", ":")).encode(), blob)


def write_glb(path: Path, doc: dict, blob: bytes) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(glb_bytes(doc, blob))
    return path


def write_gltf(folder: Path, doc: dict, blob: bytes, name: str = "asset.gltf", bin_name: str = "asset.bin") -> Path:
    """A .gltf with its buffer in an external ``bin_name`` beside it (the usual exporter layout)."""
    folder.mkdir(parents=True, exist_ok=True)
    doc = json.loads(json.dumps(doc))
    (folder / bin_name).write_bytes(blob)
    doc["buffers"] = [{"uri": bin_name, "byteLength": len(blob)}]
    path = folder / name
    path.write_text(json.dumps(doc))
    return path


def snapshot(folder: Path) -> dict[str, str]:
    """Relative path -> sha256 (or the link target / kind) of everything under ``folder``."""
    out = {}
    for p in sorted(Path(folder).rglob("*")):
        rel = str(p.relative_to(folder))
        if p.is_symlink():
            out[rel] = "link:" + str(p.readlink())
        elif p.is_file():
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
        elif p.is_dir():
            out[rel] = "dir"
        else:
            out[rel] = "special"
    return out


def png_bytes(width: int = 4, height: int = 4, color=(200, 30, 30)) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.new("RGB", (width, height), color).save(buf, format="PNG")
    return buf.getvalue()
