"""Loaded by each worker process of ``kirikomi batch``'s local cluster as it starts (a Dask preload).

Ctrl+C reaches the whole process group: a worker that took it printed its KeyboardInterrupt traceback while
the batch command stopped the cluster anyway. Each worker (and each one Dask restarts after a crash) ignores
SIGINT; the command closes the cluster on the way out.
"""

from __future__ import annotations


def dask_setup(worker) -> None:  # noqa: ARG001 - Dask's preload hook passes the worker
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
