"""What must happen when jax or mujoco.mjx loads, hooked onto their import so that `import mjx_gait`
loads neither (the CLIs check their arguments before those 5-20 s of imports).

- `after_import(name, fn)`: `fn(module)` once `name` has been imported (at once if it already is).
- `quiet_missing_warp()`: without warp-lang, importing `mujoco.mjx` (brax and mjx_gait.env do) prints
  `Failed to import warp: ...` and `Failed to import mujoco_warp: ...`. Warp is an optional backend here
  (`impl="auto"` then picks "jax"; `impl="warp"` warns that it falls back, `env.put_model`), so those two
  lines go to this module's logger at debug level; anything else printed is passed on. Where warp-lang
  is installed nothing is hooked, so a broken install still reports itself.
"""

from __future__ import annotations

import contextlib
import importlib.machinery
import importlib.util
import io
import logging
import sys
from collections.abc import Callable

log = logging.getLogger(__name__)

MJX_WARP = "mujoco.mjx.warp"
_MISSING_WARP_LINES = ("Failed to import warp:", "Failed to import mujoco_warp:")


class _Loader:
    """`run(exec_module, module)` in place of the wrapped loader's exec_module; all else is delegated."""

    def __init__(self, loader, run: Callable):
        self._loader = loader
        self._run = run

    def __getattr__(self, name):
        return getattr(self._loader, name)

    def create_module(self, spec):
        return self._loader.create_module(spec)

    def exec_module(self, module):
        self._run(self._loader.exec_module, module)


class _Finder:
    """Finds `name` once, as the finders after it would, with its loader wrapped in `_Loader`."""

    def __init__(self, name: str, run: Callable):
        self.name = name
        self._run = run

    def find_spec(self, fullname, path=None, target=None):
        if fullname != self.name:
            return None
        sys.meta_path.remove(self)  # once: later imports find the module in sys.modules
        for finder in sys.meta_path:
            find = getattr(finder, "find_spec", None)
            spec = find(fullname, path, target) if find is not None else None
            if spec is not None:
                break
        else:
            return None
        if spec.loader is not None:
            spec.loader = _Loader(spec.loader, self._run)
        return spec


def _hook(name: str, run: Callable) -> None:
    if not any(isinstance(f, _Finder) and f.name == name for f in sys.meta_path):
        sys.meta_path.insert(0, _Finder(name, run))


def after_import(name: str, fn: Callable) -> None:
    """Call `fn(module)` when top-level module `name` has been imported; at once if it already is."""
    if name in sys.modules:
        fn(sys.modules[name])
        return

    def run(exec_module, module):
        exec_module(module)
        fn(module)

    _hook(name, run)


def _warp_installed() -> bool:
    try:
        return importlib.util.find_spec("warp") is not None
    except ValueError:  # a module named warp without a spec: it is there
        return True


def quiet_missing_warp() -> None:
    """Log instead of print mujoco.mjx's two lines about the missing warp-lang (see the module docstring)."""
    if MJX_WARP in sys.modules or _warp_installed():
        return

    def run(exec_module, module):
        captured = io.StringIO()
        try:
            with contextlib.redirect_stdout(captured):
                exec_module(module)
        finally:
            for line in captured.getvalue().splitlines():
                if line.startswith(_MISSING_WARP_LINES):
                    log.debug("%s (warp-lang is not installed)", line)
                else:
                    print(line)

    _hook(MJX_WARP, run)
