"""``kirikomi batch``: the pipeline over many assets on Dask, resumable and fault-tolerant.

| module | what |
|---|---|
| :mod:`.inputs` | PATHs (assets, folders, JSON/CSV manifests) -> :class:`BatchInput` with unique output names |
| :mod:`.settings` | :class:`BatchSettings` (the steps' options, JSON both ways) and the content keys |
| :mod:`.units` | the work units (prepare, views, validate, bake, finish), the worker cache and the store |
| :mod:`.runner` | the unit graph, Dask, retries, progress events, ``batch.json``, plans for other farms |
| :mod:`.report` | ``batch.html`` |
| :mod:`.bench` | ``kirikomi bench batch`` |

Layout of OUT: ``OUT/<name>/`` per asset, as the single commands write it (``kirikomi process`` into the
folder itself, ``validate --json/--html`` as ``validation.json``/``validation.html``, ``kirikomi bake`` into
``baked/``); ``OUT/batch.json`` and ``OUT/batch.html``; ``OUT/.batch/`` the store (content-keyed unit
outputs and records that make re-runs resumable). Importing this package does not import Dask.
"""

from .inputs import BatchInput, collect_inputs
from .runner import BatchOptions, BatchResult, run_batch, run_plan_unit, write_plan
from .settings import BatchSettings, ValidationSettings

__all__ = ["BatchInput", "BatchOptions", "BatchResult", "BatchSettings", "ValidationSettings", "collect_inputs",
           "run_batch", "run_plan_unit", "write_plan"]
