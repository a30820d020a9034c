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

__version__ = "0.1.0"

from wmr_symbolic import _compat  # noqa: E402  (after __version__, which core.artifacts reads)

_compat.install()
