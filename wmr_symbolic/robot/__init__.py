"""The wheeled mobile robot: parameters, the symbolic derivation (the single source of truth),
its independent Newton-Euler check, the CasADi model, scenarios, the closed loop, its results
and the numpy/scipy baseline.

``robot`` builds on :mod:`wmr_symbolic.engines` and :mod:`wmr_symbolic.core`; it never imports
the studies or the commands.
"""
