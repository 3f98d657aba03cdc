"""Output: every file written atomically, every output folder committed as one step, nothing else touched.

Rules (one place; the README's "what kirikomi reads and writes" states them for users):

* **Single files** are written to a temporary name beside their final name and renamed into place
  (:func:`atomic_path`): a crash leaves the old file or the new one, never half of one.
* **Output folders** (``-o OUT`` of process, preview, mask, bake) are written whole into a staging folder
  beside OUT, and committed by one rename (:func:`staged_directory`): Linux ``renameat2(RENAME_EXCHANGE)``
  swaps the staging folder and the old OUT atomically, so a reader sees the old OUT or the new one, never
  a mix and never stale files of the earlier run; without it (another OS or file system) the old OUT is
  renamed aside and the new one renamed in, which leaves an instant with no OUT but still no mix. The old
  OUT is then deleted. Every OUT carries ``.kirikomi-output.json`` (the manifest, written last into the
  stage): readers can trust a folder that has it.
* **What may be replaced**: only a folder kirikomi wrote (it has the manifest) or an empty one. An existing
  file, a path under a file, ``""``, a symlink, or a non-empty folder without the manifest (a user's folder,
  ``.``) is refused with a message; so is an OUT that holds one of the run's inputs (committing it would
  delete the input). A single output file must not be an input either (``attach X.usda -o X.usda``), and an
  existing one is replaced only when kirikomi wrote it (:func:`written_by_kirikomi`: every file kirikomi
  writes where a user names it carries the mark ``kirikomi_assets``, in the place its format keeps such a
  thing), so a re-run replaces its own file and a user's file of the same name is refused.
* **A batch OUT** (``kirikomi batch -o OUT``) is written into, never replaced whole: its store, a folder per
  asset (each committed as above) and the roll-up. It is a fresh or empty folder, or one a batch wrote, which
  the batch marks with ``.kirikomi-batch.json`` before it writes anything else (:func:`check_batch_dir`,
  :func:`mark_batch_dir`).
* **One writer per OUT**: a lock file beside OUT (``flock``, non-blocking) names the process holding it; a
  second writer is refused with that process's id instead of interleaving.
* **Interrupted runs**: a killed run leaves its staging folder behind; the next run that takes the lock on
  the same OUT deletes every staging and trash folder of that OUT (nobody else can be using them).
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import json
import os
import shutil
import sys
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from .errors import InputError

MANIFEST = ".kirikomi-output.json"
#: the mark of a folder ``kirikomi batch`` writes into (its OUT); see :func:`check_batch_dir`
BATCH_MARKER = ".kirikomi-batch.json"
#: what every file kirikomi writes under a name a user gives carries (JSON ``tool``, HTML ``generator`` meta,
#: PNG ``Software`` text, glTF ``asset.generator``, USD layer documentation); see :func:`written_by_kirikomi`
WRITTEN_BY = "kirikomi_assets"
_STAGE_TAG = "staging"  # ".staging." in the name: what kirikomi batch's garbage collection looks for
_TRASH_TAG = "kirikomi-trash"
_LOCK_TAG = "kirikomi-lock"
_FILES_TAG = "kirikomi-files"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _publish_mode(path: Path, directory: bool = False) -> None:
    """Give a temp file/dir the permissions a plain open() would have (mkstemp makes them private)."""
    os.chmod(path, (0o777 if directory else 0o666) & ~_umask())


def same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """Whether ``a`` and ``b`` name one file (by inode where both exist, else by their resolved paths)."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


def check_writable(path: str | os.PathLike, what: str = "output") -> None:
    """Refuse an output ``path`` whose folder cannot be written (a read-only file system, no permission):
    before the work, not at its end. The nearest existing folder above ``path`` is the one asked."""
    folder = Path(os.path.abspath(path)).parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if os.access(folder, os.W_OK | os.X_OK):
        return
    try:
        read_only = bool(os.statvfs(folder).f_flag & os.ST_RDONLY)
    except (OSError, AttributeError):
        read_only = False
    reason = "it is on a read-only file system" if read_only else "no permission to write there"
    raise InputError(f"{what} '{path}': cannot write in '{folder}' ({reason}); write elsewhere")


def _make_parent(path: Path, what: str) -> None:
    """Create the folders above ``path``, refusing a path that runs through a file."""
    for parent in reversed(path.parents):
        if parent.exists() and not parent.is_dir():
            raise InputError(f"{what} '{path}' lies under '{parent}', which is a file, not a folder")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{what} '{path}': cannot create its folder ({exc.strerror})") from exc


def _format_of(head: bytes) -> str:
    """The format the first bytes of a file announce: ``png``, ``glb``, ``usd`` (text, crate or package),
    ``json``, ``html`` or ``other``: the one sniffing that :func:`file_kind` and :func:`written_by_kirikomi`
    share."""
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
        return "png"
    if head.startswith(b"glTF"):
        return "glb"
    if head.startswith((b"#usda", b"PXR-USDC", b"PK\x03\x04")):
        return "usd"
    text = head.lstrip().lower()
    if text.startswith((b"{", b"[")):
        return "json"
    if text.startswith((b"<!doctype html", b"<html")):
        return "html"
    return "other"


def file_kind(path: str | os.PathLike) -> str:
    """What an existing file holds, by its bytes: ``png``, ``glb``, ``usd-layer`` (a kirikomi setup layer),
    ``usd`` (any other USD: geometry, a model), ``json``, ``html``, or ``other``."""
    try:
        with open(path, "rb") as f:
            kind = _format_of(f.read(4096))
    except OSError:
        return "other"
    if kind == "usd":
        from .usd_schema import _layer_is_ours

        return "usd-layer" if _layer_is_ours(path, setup_only=True) else "usd"
    return kind


def check_output_file(path: str | os.PathLike, inputs: Iterable[str | os.PathLike] = (), what: str = "output",
                      kind: str | None = None) -> Path:
    """Refuse an output file that is ``""``, a folder, under a file, one of ``inputs``, or an existing file
    kirikomi did not write (:func:`written_by_kirikomi`); returns it as a Path.

    ``kind`` (see :func:`file_kind`) is what will be written: a file kirikomi wrote is replaced only by one of
    its kind, so ``validate --json`` aimed at a setup's ``geometry.usdc`` or ``demo -o`` at a setup layer is
    refused instead of destroying them."""
    if str(path) == "":
        raise InputError(f"{what} '' names no file")
    final = Path(path)
    if final.is_dir():
        raise InputError(f"{what} '{final}' is a folder; give a file name")
    if final.exists() and not final.is_file():
        raise InputError(f"{what} '{final}' exists and is not a regular file")
    for source in inputs:
        if source and final.exists() and same_file(final, Path(source)):
            raise InputError(f"{what} '{final}' is the input '{source}': inputs are never modified; write "
                             f"elsewhere")
        # 'sub/../X.usda' names the input though 'sub' does not exist yet (so exists() is False)
        if source and os.path.realpath(final) == os.path.realpath(source):
            raise InputError(f"{what} '{final}' is the input '{source}': inputs are never modified")
    if final.exists() and not written_by_kirikomi(final):
        raise InputError(f"{what} '{final}' exists and was not written by kirikomi (it has no {WRITTEN_BY} "
                         f"mark); inputs and other files are never replaced: write elsewhere")
    if final.name in (MANIFEST, BATCH_MARKER):  # what marks a folder as kirikomi's is never a command's output
        raise InputError(f"{what} '{final}' is the marker of a folder kirikomi writes; write elsewhere")
    if kind is not None and final.exists():
        existing = file_kind(final)
        if existing != kind:
            names = {"usd-layer": "kirikomi setup layer", "usd": "USD file", "glb": "glTF binary", "png": "PNG",
                     "json": "JSON file", "html": "HTML page"}
            raise InputError(f"{what} '{final}' is a {names.get(existing, existing)} kirikomi wrote, and this "
                             f"writes a {names.get(kind, kind)}: a file is replaced only by one of its kind; "
                             "write elsewhere")
    check_writable(final, what)
    _make_parent(final, what)
    return final


#: how much of an existing output file is read to find kirikomi's mark (reports and plans are JSON of a few MB)
_MARK_READ_LIMIT = 64 * 1024 * 1024


def _is_mark(value) -> bool:
    return isinstance(value, str) and value.startswith(WRITTEN_BY)


def _json_mark(data: bytes) -> bool:
    try:
        doc = json.loads(data)
    except (ValueError, UnicodeDecodeError, RecursionError):
        return False
    if not isinstance(doc, dict):
        return False
    asset = doc.get("asset")
    return _is_mark(doc.get("tool")) or _is_mark(doc.get("written_by")) or (
        isinstance(asset, dict) and _is_mark(asset.get("generator")))


def _png_mark(f) -> bool:
    """A ``tEXt`` chunk ``Software`` holding the mark, before the image data (where encode_png and Pillow write it)."""
    f.seek(8)
    while True:
        header = f.read(8)
        if len(header) < 8:
            return False
        length, kind = int.from_bytes(header[:4], "big"), header[4:]
        if kind in (b"IDAT", b"IEND") or length > 1 << 20:
            return False
        body = f.read(length)
        f.seek(4, os.SEEK_CUR)  # the CRC
        if kind == b"tEXt" and b"\0" in body:
            key, _, text = body.partition(b"\0")
            if key == b"Software" and text.decode("latin-1").startswith(WRITTEN_BY):
                return True


def _glb_mark(f) -> bool:
    """The JSON chunk (the first chunk of a GLB) with ``asset.generator`` holding the mark."""
    f.seek(12)
    header = f.read(8)
    if len(header) < 8 or header[4:] != b"JSON":
        return False
    length = int.from_bytes(header[:4], "little")
    return length <= _MARK_READ_LIMIT and _json_mark(f.read(length))


def png_text() -> dict[str, str]:
    """The ``Software`` text of every PNG kirikomi writes (a ``tEXt`` chunk): kirikomi's mark."""
    from . import __version__

    return {"Software": f"{WRITTEN_BY} {__version__}"}


def png_mark():
    """:func:`png_text` as Pillow's ``pnginfo=``, for a PNG Pillow writes (an optimised texture)."""
    from PIL.PngImagePlugin import PngInfo

    info = PngInfo()
    for key, value in png_text().items():
        info.add_text(key, value)
    return info


def written_by_kirikomi(path: str | os.PathLike) -> bool:
    """Whether the existing regular file ``path`` carries kirikomi's mark (:data:`WRITTEN_BY`), i.e. may be
    replaced by a run that writes it again.

    The mark sits where each format keeps its writer: a JSON object's ``tool`` or ``written_by`` (a glTF's
    ``asset.generator``), an HTML ``<meta name='generator'>``, a PNG's ``Software`` text, a GLB's JSON
    chunk, a USD layer's documentation (or a prim with the kirikomi schema applied, see
    :func:`kirikomi_assets.usd_schema.is_kirikomi_usd`). Anything else, an unreadable file or a special file,
    is not kirikomi's.
    """
    import stat

    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError:
        return False
    with os.fdopen(fd, "rb") as f:
        try:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                return False
            head = f.read(4096)
            kind = _format_of(head)
            if kind == "png":
                return _png_mark(f)
            if kind == "glb":
                return _glb_mark(f)
            if kind == "usd":
                from .usd_schema import is_kirikomi_usd

                return is_kirikomi_usd(path)
            if head.lstrip().startswith(b"{"):  # a JSON object (kirikomi writes no top-level arrays)
                f.seek(0)
                return _json_mark(f.read(_MARK_READ_LIMIT))  # a longer file is cut short: no JSON, not ours
            lowered = head.lower()
            return any(f"<meta name={q}generator{q} content={q}{WRITTEN_BY}".encode() in lowered for q in "'\"")
        except OSError:
            return False


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` when the block succeeds.

    The temporary keeps the final suffix (``.usdc``, ``.png`` ...) because some writers pick the
    format from it. On an exception the temporary is removed and ``path`` is left untouched.
    """
    final = Path(path)
    if str(path) == "" or final.is_dir():
        raise InputError(f"output '{final}' is a folder; a file was expected")
    _make_parent(final, "output")
    suffix = final.suffix if suffix is None else suffix
    fd, tmp_name = tempfile.mkstemp(prefix=f".{final.stem[:80]}.", suffix=".tmp" + suffix, dir=final.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        if tmp.is_file():
            _publish_mode(tmp)
        os.replace(tmp, final)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    return write_bytes_atomic(path, text.encode("utf-8"))


# ---------------------------------------------------------------------------------------------------
# the lock
# ---------------------------------------------------------------------------------------------------
class OutputLock:
    """An exclusive, non-blocking lock on an output path, held through a lock file beside it.

    The file holds the holder's process id and command, so a refused writer can say who holds it. It is
    removed on release; the kernel drops the lock of a killed process by itself.
    """

    #: locks this process holds, by lock file, with how many times each is entered (a run may take the lock
    #: early, before its long work, and again where it commits)
    _held: dict[Path, int] = {}

    def __init__(self, target: str | os.PathLike):
        target = Path(os.path.abspath(target))
        self.target = target
        self.path = target.parent / f".{target.name}.{_LOCK_TAG}"
        self.fd: int | None = None

    def __enter__(self) -> OutputLock:
        import fcntl

        if self.path in OutputLock._held:
            OutputLock._held[self.path] += 1
            return self
        _make_parent(self.path, "output")
        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o644)
            except OSError as exc:
                raise InputError(f"{self.target}: cannot write beside it to lock it ({exc.strerror})") from exc
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                holder = os.read(fd, 4096).decode("utf-8", "replace").strip() or "another process"
                os.close(fd)
                if exc.errno in (errno.EAGAIN, errno.EACCES):
                    raise InputError(f"{self.target}: another kirikomi run is writing it ({holder}); wait for it "
                                     f"to finish or stop it") from exc
                raise InputError(f"{self.target}: cannot lock it ({exc.strerror})") from exc
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:  # else the previous holder removed the file between our open and lock: retry
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.write(fd, f"pid {os.getpid()}: {' '.join(sys.argv[:1] + sys.argv[1:3])}".encode())
        self.fd = fd
        OutputLock._held[self.path] = 1
        return self

    def __exit__(self, *exc) -> None:
        OutputLock._held[self.path] -= 1
        if OutputLock._held[self.path]:
            return
        del OutputLock._held[self.path]
        if self.fd is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)
            os.close(self.fd)
            self.fd = None


# ---------------------------------------------------------------------------------------------------
# output folders
# ---------------------------------------------------------------------------------------------------
def _is_ours(folder: Path) -> bool:
    return (folder / MANIFEST).is_file()


def _check_folder_path(out_dir: str | os.PathLike, why_not_here: str) -> Path:
    """The checks every ``-o`` folder passes: not ``""``, not a file or under one, not the working folder."""
    if str(out_dir) == "":
        raise InputError("-o '' names no folder; give the output folder (it is created)")
    final = Path(out_dir)
    if final.exists() and not final.is_dir():
        raise InputError(f"-o '{final}' is a file, not a folder; kirikomi writes a folder there")
    for parent in final.absolute().parents:
        if parent.exists() and not parent.is_dir():
            raise InputError(f"-o '{final}' lies under '{parent}', which is a file, not a folder")
    real_out = Path(os.path.realpath(final))
    cwd = Path(os.path.realpath(os.getcwd()))
    if cwd == real_out or cwd.is_relative_to(real_out):
        raise InputError(f"-o '{final}' is the folder you are working in (or holds it); {why_not_here}: give a "
                         f"new folder")
    return final


def check_output_dir(out_dir: str | os.PathLike, inputs: Iterable[str | os.PathLike] = ()) -> Path:
    """Refuse an ``-o`` folder kirikomi must not replace (see the module docstring); returns it as a Path."""
    if str(out_dir) != "" and Path(out_dir).is_symlink():
        raise InputError(f"-o '{out_dir}' is a symbolic link; give the folder itself")
    final = _check_folder_path(out_dir, "committing the output replaces that folder whole")
    real_out = Path(os.path.realpath(final))
    for source in inputs:
        if not source:
            continue
        real = Path(os.path.realpath(source))
        if real == real_out or real.is_relative_to(real_out):
            raise InputError(f"-o '{final}' holds the input '{source}'; committing the output would delete it "
                             f"(inputs are never modified): write elsewhere")
    if final.is_dir() and (final / BATCH_MARKER).is_file():
        raise InputError(f"-o '{final}' is a kirikomi batch's folder (it has {BATCH_MARKER}); this command "
                         f"replaces its output folder whole, so give a new or empty folder (or run kirikomi batch "
                         f"into it)")
    if final.is_dir() and any(final.iterdir()) and not _is_ours(final):
        raise InputError(f"-o '{final}' is a folder kirikomi did not write (it has no {MANIFEST}); kirikomi "
                         f"replaces its output folder whole, so give a new or empty folder")
    check_writable(final, "-o")  # the output is staged beside it and renamed into place
    return final


def check_batch_dir(out_dir: str | os.PathLike) -> Path:
    """Refuse a batch ``-o`` folder kirikomi must not write into; returns it as a Path.

    A batch writes into its OUT (``batch.json``, ``batch.html``, ``.batch/``, a folder per asset) instead of
    replacing it, so OUT must be kirikomi's: missing, empty, or marked by an earlier batch
    (:data:`BATCH_MARKER`, written by :func:`mark_batch_dir`). A symbolic link to such a folder is taken
    (OUT itself is never renamed); ``""``, a file, the working folder and any other folder are refused.
    """
    final = _check_folder_path(out_dir, "a batch writes its reports and a folder per asset into OUT")
    if final.is_dir() and not (final / BATCH_MARKER).is_file() and any(final.iterdir()) and not _legacy_batch(final):
        if _is_ours(final):
            raise InputError(f"-o '{final}' is the output of a single kirikomi command (it has {MANIFEST}, not "
                             f"{BATCH_MARKER}); give the batch a new or empty folder")
        raise InputError(f"-o '{final}' is a folder kirikomi did not write (it has no {BATCH_MARKER}); a batch "
                         f"writes batch.json, batch.html, .batch/ and a folder per asset into OUT, so give a new or "
                         f"empty folder")
    check_writable(final / BATCH_MARKER if final.is_dir() else final, "-o")
    return final


def _legacy_batch(folder: Path) -> bool:
    """A batch OUT written before batches marked theirs (0.1.0): its store and a batch.json kirikomi wrote. It
    is taken (and marked), so its cache survives the upgrade."""
    report = folder / "batch.json"
    return (folder / ".batch").is_dir() and report.is_file() and written_by_kirikomi(report)


def mark_batch_dir(out_dir: str | os.PathLike) -> Path:
    """Create the batch OUT ``out_dir`` (checked by :func:`check_batch_dir`) and mark it as a batch's."""
    from . import __version__

    final = Path(out_dir)
    if not (final / BATCH_MARKER).is_file():
        write_text_atomic(final / BATCH_MARKER, json.dumps(
            {"written_by": f"{WRITTEN_BY} {__version__}", "kind": "batch",
             "note": "kirikomi batch writes into this folder; other kirikomi commands do not replace it"},
            indent=1) + "\n")
    return final


def _cleanup_stale(final: Path) -> None:
    """Delete staging and trash folders that earlier runs on ``final`` left (the caller holds the lock)."""
    for prefix in (f".{final.name}.{_STAGE_TAG}.", f".{final.name}.{_TRASH_TAG}."):
        for leftover in final.parent.glob(glob_escape(prefix) + "*"):
            if leftover.is_dir() and not leftover.is_symlink():
                shutil.rmtree(leftover, ignore_errors=True)


def glob_escape(text: str) -> str:
    return "".join(f"[{c}]" if c in "*?[" else c for c in text)


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two paths with Linux renameat2(RENAME_EXCHANGE); False where that is unavailable."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False  # the kernel or the file system cannot exchange: use the fallback
    raise OSError(err, os.strerror(err), str(b))


def commit_directory(stage: Path, final: Path) -> None:
    """Make ``stage`` the folder ``final`` in one step and delete what ``final`` held before."""
    if not final.exists():
        os.rename(stage, final)
        return
    if _exchange(stage, final):
        shutil.rmtree(stage, ignore_errors=True)  # now holds the old OUT
        return
    trash = Path(tempfile.mkdtemp(prefix=f".{final.name}.{_TRASH_TAG}.", dir=final.parent))
    os.rename(final, trash / "old")
    os.rename(stage, final)
    shutil.rmtree(trash, ignore_errors=True)


def _manifest(stage: Path) -> dict:
    from . import __version__

    files = sorted(str(p.relative_to(stage)) for p in stage.rglob("*") if p.is_file())
    return {"written_by": f"kirikomi_assets {__version__}", "files": files}


@contextlib.contextmanager
def staged_directory(out_dir: str | os.PathLike, inputs: Iterable[str | os.PathLike] = (), *,
                     store: bool = False) -> Iterator[Path]:
    """Yield a staging folder beside ``out_dir``; on success it becomes ``out_dir`` in one rename.

    ``inputs``: every file the run reads (the asset, its layers, option files): an OUT holding one is
    refused. The previous OUT (a kirikomi output or an empty folder) is replaced whole, with no stale file
    left; on an exception nothing changes. See the module docstring for the rules.

    ``store``: ``out_dir`` is a folder of kirikomi's own store (``kirikomi batch``'s ``OUT/.batch/``), not a
    user's output: it is committed the same way, but without the user-folder checks, the lock (identical
    retries of a unit may commit the same content concurrently; the last one wins whole), the manifest or
    the clean-up of stale staging (the store's owner collects its garbage).
    """
    if store:
        final = Path(os.path.abspath(out_dir))
        if final.exists() and not final.is_dir():
            raise InputError(f"{final}: a file stands where kirikomi's store keeps a folder")
        _make_parent(final, "store folder")
        with _staged_commit(final, manifest=False) as stage:
            yield stage
        return
    final = Path(os.path.abspath(check_output_dir(out_dir, inputs)))
    _make_parent(final, "-o")
    with OutputLock(final):
        _cleanup_stale(final)
        check_output_dir(final, inputs)  # again, under the lock
        with _staged_commit(final, manifest=True) as stage:
            yield stage


@contextlib.contextmanager
def _staged_commit(final: Path, manifest: bool) -> Iterator[Path]:
    """A staging folder beside ``final`` that becomes ``final`` (:func:`commit_directory`) when the block succeeds,
    with the manifest written last when ``manifest``; removed when it fails."""
    stage = Path(tempfile.mkdtemp(prefix=f".{final.name}.{_STAGE_TAG}.{os.getpid()}.", dir=final.parent))
    try:
        yield stage
        if manifest:
            (stage / MANIFEST).write_text(json.dumps(_manifest(stage), indent=1) + "\n")
        for sub in [stage, *(p for p in stage.rglob("*") if p.is_dir())]:
            _publish_mode(sub, directory=True)
        commit_directory(stage, final)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise


def link_or_copy(source: Path, target: Path) -> None:
    """Put ``source``'s content at ``target`` (a hard link where the file system allows, else a copy)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(source, target)
    except OSError:
        shutil.copy2(source, target)


@contextlib.contextmanager
def staged_files(folder: str | os.PathLike, final_name: str, inputs: Iterable[str | os.PathLike] = (),
                 check_replaced=None) -> Iterator[Path]:
    """For outputs that live in a folder the user shares (``attach -o setup.usda``): yield a staging folder;
    on success move each of its files into ``folder`` (each rename atomic, ``final_name`` last, so the layer
    never names a file that is not there yet). Files of ``folder`` the run does not write are left alone;
    a file the run would overwrite must not be an input. ``check_replaced(paths)``, when given, sees the
    existing files the run would replace first and may refuse (another layer in the folder uses them).
    """
    folder = Path(os.path.abspath(folder))
    _make_parent(folder / final_name, "-o")
    with OutputLock(folder / final_name):
        # beside the folder, not in it: the layer's relative paths (to its geometry, its source) are computed
        # from where it is written, so the stage must sit at the folder's depth
        prefix = f".{folder.name or 'root'}.{final_name}.{_FILES_TAG}."
        for leftover in folder.parent.glob(glob_escape(prefix) + "*"):
            if leftover.is_dir() and not leftover.is_symlink():
                shutil.rmtree(leftover, ignore_errors=True)
        stage = Path(tempfile.mkdtemp(prefix=f"{prefix}{os.getpid()}.", dir=folder.parent))
        try:
            yield stage
            files = sorted((p for p in stage.rglob("*") if p.is_file()),
                           key=lambda p: (p.relative_to(stage) == Path(final_name), str(p)))
            for src in files:
                check_output_file(folder / src.relative_to(stage), inputs, kind=file_kind(src))
            if check_replaced is not None:
                check_replaced([folder / src.relative_to(stage) for src in files
                                if (folder / src.relative_to(stage)).exists()])
            for src in files:
                dst = folder / src.relative_to(stage)
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.replace(src, dst)
        finally:
            shutil.rmtree(stage, ignore_errors=True)
