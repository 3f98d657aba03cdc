"""Run a function the moment a module is imported (a leaf: standard library only).

kirikomi registers its USD schema plugin and its ``pxr.UsdValidation`` validators this way: a command that
never opens a stage (``validate`` on a glTF) never pays for importing ``pxr`` at all, and one that does gets
them registered before its first stage, whoever imports ``pxr.Usd`` first.
"""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Callable


class _Hook:
    """A meta-path finder that lets ``name`` load as usual and calls ``action`` just before (``before=True``)
    or just after its module runs; it removes itself on first use."""

    def __init__(self, name: str, action: Callable[[], None], before: bool):
        self.name, self.action, self.before = name, action, before

    def find_spec(self, fullname, path=None, target=None):
        if fullname != self.name:
            return None
        sys.meta_path.remove(self)  # find the real module; this hook has done its one job
        spec = importlib.util.find_spec(fullname)
        if spec is None or spec.loader is None:
            return spec
        loader, action, before = spec.loader, self.action, self.before

        class _Loader:
            def create_module(self, spec):
                return loader.create_module(spec)

            def exec_module(self, module):
                if before:
                    action()
                loader.exec_module(module)
                if not before:
                    action()

        spec.loader = _Loader()
        return spec


def call_on_import(name: str, action: Callable[[], None], before: bool = False) -> None:
    """Call ``action`` now if module ``name`` is imported already, else when it is (just before its code runs
    with ``before``, else just after). ``action`` must be idempotent; one hook per (name, action)."""
    if name in sys.modules:
        action()
    elif not any(isinstance(f, _Hook) and f.name == name and f.action is action for f in sys.meta_path):
        sys.meta_path.insert(0, _Hook(name, action, before))
