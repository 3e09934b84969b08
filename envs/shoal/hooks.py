"""Run code once a module is imported, without importing it (stdlib only).

``import shoal`` registers its environments with Gymnasium and PettingZoo; importing those two
costs about half a second here, which ``shoal --help`` and ``shoal-agents bench --list`` should
not pay. So ``shoal`` registers at once when they are already imported, and otherwise when they
are (:func:`after_import`): ``import shoal; import gymnasium; gymnasium.make("shoal/...")`` and
``import gymnasium; import shoal; ...`` behave the same.
"""

from __future__ import annotations

import importlib.util
import sys
import threading
from collections.abc import Callable
from importlib.machinery import ModuleSpec
from types import ModuleType
from typing import Any

_LOCK = threading.Lock()


class _AfterImport:
    """A ``sys.meta_path`` finder that runs ``hook(module)`` once ``name`` has executed, then
    removes itself."""

    def __init__(self, name: str, hook: Callable[[ModuleType], None]) -> None:
        self.name, self.hook, self.busy = name, hook, False

    def find_spec(self, fullname: str, path: Any, target: Any = None) -> ModuleSpec | None:
        if fullname != self.name or self.busy:
            return None
        # Stays in sys.meta_path until the module executes: importlib.util.find_spec(name)
        # (a library probing whether it is installed) asks the finders without importing.
        self.busy = True
        try:
            spec = importlib.util.find_spec(fullname)
        finally:
            self.busy = False
        if spec is None or spec.loader is None:
            return spec
        exec_module, hook = spec.loader.exec_module, self.hook

        def run(module: ModuleType) -> None:
            exec_module(module)
            with _LOCK:
                if self in sys.meta_path:
                    sys.meta_path.remove(self)
            hook(module)

        spec.loader.exec_module = run  # type: ignore[method-assign]
        return spec


def after_import(name: str, hook: Callable[[ModuleType], None]) -> Callable[[], None]:
    """Run ``hook(module)`` once the top-level module ``name`` is imported: now, if it is
    already, else right after it executes (once). Returns a function that cancels a hook
    still waiting."""
    module = sys.modules.get(name)
    if module is not None:
        hook(module)
        return lambda: None
    finder = _AfterImport(name, hook)
    with _LOCK:
        sys.meta_path.insert(0, finder)

    def cancel() -> None:
        with _LOCK:
            if finder in sys.meta_path:
                sys.meta_path.remove(finder)

    return cancel
