"""The xatlas unwrap in a process of its own (``python -m kirikomi_assets.xatlas_child``), run by
:func:`kirikomi_assets.masks.unwrap_xatlas`.

xatlas is native code that can crash on some meshes (an 82k-triangle icosphere segfaults xatlas 0.0.11) and runs
for minutes on large ones without returning to Python: in the command's own process a crash killed it with no
message, and Ctrl+C or SIGTERM waited for the unwrap to end. Here a crash is one failed child, and the parent stays
free to stop it.

Protocol: stdin is an ``.npz`` with ``vertices`` (V, 3) float32 and ``faces`` (F, 3) uint32; stdout gets an ``.npz``
with ``vmapping`` (V',) uint32, ``indices`` (F, 3) uint32 and ``uvs`` (V', 2) float32, xatlas's own outputs.
Nothing else is written to stdout. Exit 3 with ``xatlas failed: ...`` on stderr: xatlas refused the mesh; any other
failure is the child's environment (the parent then runs xatlas itself).
"""

from __future__ import annotations

import io
import signal
import sys

#: the first words of the child's last stderr line when xatlas itself refused the mesh (exit 3)
XATLAS_FAILED = "xatlas failed: "


def main() -> int:
    # Ctrl+C reaches the whole process group: the parent stops this child itself (no second traceback)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _end_with_parent()
    import numpy as np
    import xatlas

    with np.load(io.BytesIO(sys.stdin.buffer.read())) as data:
        vertices, faces = data["vertices"], data["faces"]
    try:
        vmapping, indices, uvs = xatlas.parametrize(vertices, faces)
    except Exception as exc:  # noqa: BLE001 - xatlas's own refusal, told apart from a child that could not run
        print(f"{XATLAS_FAILED}{type(exc).__name__}: {exc}", file=sys.stderr)
        return 3
    out = io.BytesIO()
    np.savez(out, vmapping=vmapping, indices=indices, uvs=uvs)
    sys.stdout.buffer.write(out.getvalue())
    sys.stdout.buffer.flush()
    return 0


def _end_with_parent() -> None:
    """On Linux, have the kernel kill this child when the thread that started it ends (a parent killed with
    SIGKILL, an out-of-memory kill): a minutes-long unwrap must not outlive the command. Elsewhere: nothing."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes
    import os

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() == 1:  # the parent ended before the request was made
        os._exit(1)


if __name__ == "__main__":
    sys.exit(main())
