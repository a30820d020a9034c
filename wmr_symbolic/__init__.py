"""wmr_symbolic: symbolic design and verification of robust ADP control for a wheeled mobile robot.

The toolkit derives the robot model of the paper "Robust optimal control for uncertain wheeled
mobile robot based on reinforcement learning: ADP approach" symbolically, runs the ADP +
disturbance-observer closed loop, compares it against LQR and NMPC references and exports the
controller as verified C code.

Layers (``docs/design.md``): :mod:`wmr_symbolic.core` (shared helpers),
:mod:`wmr_symbolic.engines` (generic ADP, observer, LQR, NMPC, code generation, sweeps),
:mod:`wmr_symbolic.robot` (the WMR), :mod:`wmr_symbolic.studies` (what the commands produce) and
:mod:`wmr_symbolic.commands` (the ``wmr`` CLI).  The flat module paths of the
first layout (``wmr_symbolic.model`` ...) still import for one more release, with a
``DeprecationWarning`` (:mod:`wmr_symbolic._compat`).
"""

import os as _os

#: Numerical kernels pinned for bit-for-bit reproducible artifacts across x86-64 machines, set
#: (unless already set) before NumPy, SciPy and CasADi load their libraries, i.e. when this
#: package is imported first, as the ``wmr`` command and the test suite do.  OpenBLAS (NumPy's,
#: SciPy's and the one of CasADi's MUMPS) chooses its kernels by CPU at load time and NumPy
#: dispatches its loops to AVX-512 where the CPU has it; both change the last bits of results
#: from one machine to another, and the committed reports print ten digits.  The AVX2 kernels
#: ("Haswell", also what OpenBLAS picks on AMD Zen) run on every x86-64 CPU of the last decade.
#: See ``docs/design.md``, "Reproducible artifacts".
KERNEL_PINS = {"OPENBLAS_CORETYPE": "Haswell",
               "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR"}
for _k, _v in KERNEL_PINS.items():
    _os.environ.setdefault(_k, _v)

__version__ = "0.1.0"

from wmr_symbolic import _compat  # noqa: E402  (after __version__, which core.artifacts reads)

_compat.install()
