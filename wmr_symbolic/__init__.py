"""wmr_symbolic: symbolic design and verification of robust ADP control for a wheeled mobile robot.

The toolkit derives the robot model of the paper "Robust optimal control for uncertain wheeled
mobile robot based on reinforcement learning: ADP approach" symbolically, runs the ADP +
disturbance-observer closed loop, compares it against LQR and NMPC references and exports the
controller as verified C code.  See ``README.md`` and ``docs/design.md`` for the vocabulary.
"""

__version__ = "0.1.0"
