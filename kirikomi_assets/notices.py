"""Progress notices: the library saying that a step will take long (a first unwrap of a million triangles).

:func:`notice` hands the text to the listeners installed with :func:`listening` (the command line prints them
as progress lines, a validate worker keeps them for its parent); with none, to the ``kirikomi_assets`` logger at
INFO, for a host program's own logging. ``logging`` is imported only then: a short command does not pay its
import (~13 ms, 1.5 % of ``process`` on the demo) for notices it rarely has. A plugin's long step tells the user
through :func:`notice` too: records it logs itself reach the logger, which the command line no longer prints.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

LOGGER_NAME = "kirikomi_assets"
_LISTENERS: list[Callable[[str], None]] = []


def notice(message: str) -> None:
    """Tell the listeners ``message`` (one line); where there are none, log it at INFO."""
    if _LISTENERS:
        for listener in list(_LISTENERS):
            listener(message)
        return
    import logging

    logging.getLogger(LOGGER_NAME).info("%s", message)


@contextlib.contextmanager
def listening(listener: Callable[[str], None]) -> Iterator[None]:
    """Send this process's notices to ``listener`` (not to the logger) while the block runs; with several
    installed, each gets every notice."""
    _LISTENERS.append(listener)
    try:
        yield
    finally:
        _LISTENERS.remove(listener)
