"""The flat module paths of the first layout, kept for one release with a ``DeprecationWarning``.

The layered layout moved every module into a layer (``core``, ``engines``, ``robot``, ``studies``; see
``docs/design.md``).  ``import wmr_symbolic.model`` and ``from wmr_symbolic.compare import
optimal_cost`` still work: the old name is a thin module that warns once, when it is first
imported, and hands out the very objects of the new modules (so ``isinstance`` checks and
module-level state are shared).  A module of 0.1 that was split re-exports the names of all its
parts.  The aliases are removed in the release after 0.1.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import os
import sys
import warnings

#: old module name (below ``wmr_symbolic``) -> the new modules that hold its names, in lookup order
MOVED: dict[str, tuple[str, ...]] = {
    "errors": ("core.errors",),
    "checks": ("core.checks",),
    "artifacts": ("core.artifacts",),
    "progress": ("core.progress",),
    "adp": ("engines.adp",),
    "basis": ("engines.basis",),
    "observer": ("engines.observer",),
    "lqr": ("engines.lqr",),
    "nmpc": ("engines.nmpc", "engines.rhc"),
    "codegen": ("engines.codegen", "engines.cverify"),
    "sweep": ("engines.sweep", "engines.sweep_spec", "engines.sweep_report"),
    "params": ("robot.params", "core.tomlio"),
    "derivation": ("robot.derivation",),
    "newton_euler": ("robot.newton_euler",),
    "model": ("robot.model",),
    "scenarios": ("robot.scenarios",),
    "closedloop": ("robot.closedloop", "robot.results"),
    "results": ("robot.results",),
    "baseline": ("robot.baseline",),
    "derive": ("studies.derive",),
    "simreport": ("studies.simulate",),
    "compare": ("studies.compare", "studies.benchmark_problem", "studies.compare_result",
                "studies.compare_report", "studies.bench"),
    "wmr_codegen": ("studies.c_export", "studies.c_folder"),
    "wmr_sweep": ("studies.robustness", "studies.robustness_report"),
    "bench": ("studies.bench",),
}

_PACKAGE = "wmr_symbolic"


def _caller_stacklevel() -> int:
    """``stacklevel`` for a warning from ``exec_module`` that names the importing code.

    :func:`warnings.warn` already skips the frozen ``importlib._bootstrap`` frames; the other
    frames of the import machinery (``importlib.import_module``) and of this module are counted
    here and skipped.
    """
    machinery = os.path.dirname(importlib.__file__) + os.sep
    frame, level = sys._getframe(2), 1   # the caller of exec_module
    while frame is not None:
        name = frame.f_code.co_filename
        if not ("importlib" in name and "_bootstrap" in name):
            level += 1
            if name != __file__ and not name.startswith(machinery):
                break
        frame = frame.f_back
    return level


class _AliasFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds ``wmr_symbolic.<old name>`` and builds a re-exporting module for it."""

    def find_spec(self, fullname, path=None, target=None):
        head, _, old = fullname.rpartition(".")
        if head != _PACKAGE or old not in MOVED:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec):
        return None   # the default module object

    def exec_module(self, module):
        old = module.__name__.rpartition(".")[2]
        new = [f"{_PACKAGE}.{name}" for name in MOVED[old]]
        warnings.warn(f"{module.__name__} is a deprecated alias kept for one release (the layered "
                      f"layout moved it): import from {' or '.join(new)}", DeprecationWarning,
                      stacklevel=_caller_stacklevel())
        parts = [importlib.import_module(name) for name in new]
        public = sorted({n for m in parts for n in getattr(m, "__all__", dir(m))
                         if not n.startswith("_")})

        def __getattr__(name):
            for m in parts:
                try:
                    return getattr(m, name)
                except AttributeError:
                    continue
            raise AttributeError(f"module {module.__name__!r} (deprecated alias of "
                                 f"{', '.join(new)}) has no attribute {name!r}")

        module.__getattr__ = __getattr__
        module.__dir__ = lambda: public
        module.__all__ = public
        module.__doc__ = f"Deprecated alias of {', '.join(new)} (the flat layout of 0.1)."


_FINDER = _AliasFinder()


def install() -> None:
    """Put the alias finder last on ``sys.meta_path`` (once); real modules are found first."""
    if not any(isinstance(f, _AliasFinder) for f in sys.meta_path):
        sys.meta_path.append(_FINDER)
