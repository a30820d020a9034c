"""wmr_symbolic: symbolic design and verification of robust ADP control for a wheeled mobile robot.

The toolkit derives the robot model of the paper "Robust optimal control for uncertain wheeled
mobile robot based on reinforcement learning: ADP approach" symbolically, runs the ADP +
disturbance-observer closed loop, compares it against LQR and NMPC references and exports the
controller as verified C code.

Layers (``docs/design.md``): :mod:`wmr_symbolic.core` (shared helpers),
:mod:`wmr_symbolic.engines` (generic ADP, observer, LQR, NMPC, code generation, sweeps),
:mod:`wmr_symbolic.robot` (the WMR), :mod:`wmr_symbolic.studies` (what the commands produce) and
:mod:`wmr_symbolic.commands` (the ``wmr`` CLI).

Importing the package changes nothing in the caller's process (no environment variable, no
matplotlib backend, no logging level); see :mod:`wmr_symbolic.core.process`.
"""

__version__ = "0.1.0"
