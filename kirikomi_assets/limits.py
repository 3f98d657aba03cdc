"""Resource limits: how much memory one step may plan to use, checked before it starts.

A render, a bake or a validation sweep whose options would need more memory than the budget is refused up
front with the figure (``--size 8192 --samples 16`` asks for about 1.6 TiB), instead of being started and
killed by the operating system or swapping a shared farm machine to a halt. The per-ray and per-texel costs
are peak allocations measured with ``tracemalloc`` on the demo character (renderer ~88 bytes per ray, bake
~430 bytes per texel at 1024^2) with a margin; the budget is 8 GiB, or ``KIRIKOMI_MEMORY_GIB``.
"""

from __future__ import annotations

import math
import os

from .errors import ParameterError

#: peak bytes the renderer allocates per ray (G-buffer passes, effects, composite)
RENDER_BYTES_PER_RAY = 96
#: peak bytes a bake allocates per texel (texel surface, rays, band, dilation)
BAKE_BYTES_PER_TEXEL = 448
#: bytes a validation sweep keeps per pixel per view (the linear RGB image, float32)
SWEEP_BYTES_PER_PIXEL = 12
DEFAULT_BUDGET_GIB = 8.0


#: bytes a loaded triangle costs until the pipeline's end (parts, masks, scene, glTF copy), measured on a hair
#: instanced 100 times (1.5M triangles: 0.8 GB peak), with a margin; instanced meshes count once per node
#: (the glTF and USD readers count what they load against the budget)
BYTES_PER_TRIANGLE = 640
#: ... and a loaded vertex (positions, normals, UVs, rest pose and their copies, float64): 1,500 primitives
#: sharing one 1.4M-vertex accessor (a 195 KB file) filled 13 GB before this counted them
BYTES_PER_VERTEX = 256


#: the most meshes (parts) a character may have: detection's geometric checks compare parts pairwise and trace
#: each part's samples against the hair, so 8,000 parts (2,000 references to one character in a 400 KB file)
#: or 20,000 one-triangle nodes ran for hours; characters have tens to a few hundred, a scene of hair cards as
#: nodes a few thousand
MAX_MESH_PARTS = 4096


def check_part_count(count: int, source: str) -> None:
    """Refuse a character of more than :data:`MAX_MESH_PARTS` meshes, naming the file and the count."""
    from .errors import InputError

    if count > MAX_MESH_PARTS:
        raise InputError(f"{source}: {count:,} meshes (after instancing and references), more than the "
                         f"{MAX_MESH_PARTS:,} kirikomi checks a character with; merge the meshes (one per material), "
                         "or split a scene of many characters into one file each")


def memory_budget() -> int:
    """Bytes one step may plan to use: ``KIRIKOMI_MEMORY_GIB`` (a positive number of GiB) or 8 GiB."""
    text = os.environ.get("KIRIKOMI_MEMORY_GIB", "")
    try:
        gib = float(text) if text else DEFAULT_BUDGET_GIB
    except ValueError as exc:
        raise ParameterError(f"KIRIKOMI_MEMORY_GIB='{text}' is not a number of GiB") from exc
    if not (math.isfinite(gib) and gib > 0):
        raise ParameterError(f"KIRIKOMI_MEMORY_GIB='{text}' must be a positive number of GiB")
    return int(gib * 1024**3)


def check_memory(estimate: float, what: str, advice: str) -> None:
    """Refuse a step whose planned memory ``estimate`` (bytes) exceeds the budget, naming both figures."""
    budget = memory_budget()
    if estimate > budget:
        raise ParameterError(f"{what} needs about {estimate / 1024**3:,.1f} GiB of memory, over the "
                             f"{budget / 1024**3:g} GiB budget; {advice} (or raise KIRIKOMI_MEMORY_GIB)")


#: glibc ``mallopt`` parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD, _M_ARENA_MAX = -1, -2, -3, -8
#: what the command line sets: numpy arrays up to 64 MiB come from the heap, which grows 32 MiB at a time and
#: gives memory back once 256 MiB lie free at its top; one heap for every thread, so that what one view's thread
#: freed serves the next view on another (per-thread heaps each grow to their own peak)
ALLOCATOR_SETTINGS = {_M_MMAP_THRESHOLD: 64 << 20, _M_TOP_PAD: 32 << 20, _M_TRIM_THRESHOLD: 256 << 20,
                      _M_ARENA_MAX: 1}


#: the environment variable that sizes numpy's OpenBLAS thread pool, read once, when numpy loads it
BLAS_THREADS_VARIABLE = "OPENBLAS_NUM_THREADS"
#: the variables OpenBLAS reads for its thread count: where the user set any of them, their choice stands
BLAS_SIZING_VARIABLES = (BLAS_THREADS_VARIABLE, "GOTO_NUM_THREADS", "OMP_NUM_THREADS")


def one_blas_thread() -> bool:
    """Give numpy's OpenBLAS one thread, where numpy is not imported yet and the user has not sized it (the
    ``kirikomi`` command line calls this first; a library leaves its host's BLAS alone). Returns whether it did.

    OpenBLAS starts a thread per core, and after each product keeps them spinning for a while: kirikomi's products
    are small (a scene's vertices times a 3x3 frame), and its own threads (two views side by side, ray bands on
    the cores) then shared the two cores with spinning BLAS threads. At 320k triangles and 512^2 a view took 82 ms
    of CPU for 41 ms instead of 47 for 25 (render/embree 1.40 -> 0.82); ``process`` on the demo 0.849 -> 0.733 s
    in one ``bench startup`` run (5 % in a paired side-by-side one).
    The variable is inherited by the processes a command starts on this machine (a local batch cluster's and
    validate's workers, the xatlas child), not by workers of a remote scheduler.
    """
    import sys

    if "numpy" in sys.modules or any(os.environ.get(name) for name in BLAS_SIZING_VARIABLES):
        return False
    os.environ[BLAS_THREADS_VARIABLE] = "1"
    return True


def keep_freed_memory() -> bool:
    """Tune glibc's allocator for a process of large, short-lived numpy arrays (the ``kirikomi`` command line
    calls this; a library never changes its host process's allocator). Returns whether it applied.

    By default glibc maps every allocation over 128 KiB (raised as they are freed) straight from the kernel and
    unmaps it when freed, and gives each thread a heap of its own, so the image-sized temporaries of a render
    keep costing fresh pages, a page fault each on first touch (~3 us on a virtual machine): ``kirikomi process``
    of the demo took ~41k faults, ~20k of them rendering its five previews; tuned, ~25k and ~11k (its memory at
    the end 188 instead of 217 MiB). Elsewhere (macOS, Windows, musl) nothing changes.
    """
    import sys

    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    applied = [mallopt(param, value) == 1 for param, value in ALLOCATOR_SETTINGS.items()]  # each, whatever fails
    return all(applied)
