"""What the toolkit may change in its caller's process, in one place, and only on request.

Importing the package changes nothing in the process.  Two things that act process-wide are
here, each done only by the code that needs it:

- :data:`KERNEL_PINS`, the numerical kernels the committed artifacts are made with, set in the
  environment by the ``wmr`` entry point (:func:`pin_kernels`, before NumPy loads) and by
  ``tests/conftest.py``; ``python -m wmr_symbolic.core.process`` prints them as shell
  ``export`` lines, for a shell script that starts other processes;
- :func:`logger_level`, a logger's level for the length of a ``with`` block, restored on exit.

See ``docs/design.md``, "Reproducible artifacts".
"""

from __future__ import annotations

import logging
import os
import sys
from contextlib import contextmanager
from typing import MutableMapping

__all__ = ["KERNEL_PINS", "pin_kernels", "logger_level"]

#: Environment variables that pin the numerical kernels of OpenBLAS and NumPy.  OpenBLAS (NumPy's,
#: SciPy's and the one of CasADi's MUMPS) chooses its kernels by CPU when it loads, and NumPy
#: dispatches its loops to AVX-512 where the CPU has it; both change the last bits of results
#: from one machine to another.  The AVX2 kernels ("Haswell", also what OpenBLAS picks on AMD
#: Zen) run on every x86-64 CPU of the last decade.  They act only when set before NumPy loads.
KERNEL_PINS = {"OPENBLAS_CORETYPE": "Haswell",
               "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR"}


def pin_kernels(environ: MutableMapping[str, str] | None = None) -> dict:
    """Set :data:`KERNEL_PINS` in ``environ`` (default ``os.environ``) where they are not set.

    A variable the caller has set is left as it is.  Into ``os.environ`` the pins are written
    only while NumPy is not loaded yet: after that they would reach the child processes (Dask
    workers, worker pools) but not this one, and the two would compute with different kernels.

    Parameters
    ----------
    environ : mutable mapping of str to str, optional
        The environment to complete (e.g. a copy for a subprocess).

    Returns
    -------
    dict
        The variables that were set by this call.
    """
    if environ is None:
        if "numpy" in sys.modules:
            return {}
        environ = os.environ
    added = {k: v for k, v in KERNEL_PINS.items() if k not in environ}
    environ.update(added)
    return added


@contextmanager
def logger_level(name: str, level: int):
    """Set the level of the logger ``name`` inside a ``with`` block; restore it on exit.

    Parameters
    ----------
    name : str
        Logger name, e.g. ``"distributed.nanny"``.
    level : int
        Level inside the block, e.g. ``logging.ERROR``.
    """
    logger = logging.getLogger(name)
    old = logger.level
    logger.setLevel(level)
    try:
        yield logger
    finally:
        logger.setLevel(old)


if __name__ == "__main__":  # pragma: no cover - shell exports: eval "$(python -m ...)"
    for _key, _value in KERNEL_PINS.items():
        print(f"export {_key}=${{{_key}:-'{_value}'}}")
