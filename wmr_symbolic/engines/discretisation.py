"""The discretisation of a multiple-shooting optimal control problem (not WMR-specific).

One set of settings for every controller built on the multiple-shooting OCP:
:class:`Discretisation` holds the horizon ``T``, the number of shooting intervals ``N``, the RK4
substeps per interval and the box bounds on the controls and the node states, with their
validation.  :class:`wmr_symbolic.engines.nmpc.NMPCSettings` (the NLP solved to convergence)
and :class:`wmr_symbolic.engines.rti.RTISettings` (the real-time iteration) extend it with
their solver settings, so both take the same keywords with the same meaning and the same
checks.

The decision vector of the problem is ``z = [x_0, u_0, x_1, u_1, ..., u_{N-1}, x_N]``;
:func:`decision_bounds` gives its bounds and :func:`w_trajectory` the exogenous input held on
each interval.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wmr_symbolic.core.checks import as_array, check_real
from wmr_symbolic.core.errors import ParameterError, ShapeError, WMRTypeError

__all__ = ["Discretisation", "decision_bounds", "positive_integer", "w_trajectory"]

_BOUNDS = ("u_lb", "u_ub", "x_lb", "x_ub")


def positive_integer(value, name: str) -> int:
    """``value`` as an ``int`` >= 1 (a settings field: ``intervals``, ``max_iter``, ...).

    Raises
    ------
    ParameterError, WMRTypeError
        Not a real number, not an integer, or < 1.
    """
    if check_real(value, name, positive=True, integer=True) < 1:
        raise ParameterError(f"{name}: expected an integer >= 1, found {value!r}")
    return int(value)


def _bounds_tuple(value, name):
    if value is None:
        return None
    try:
        arr = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise WMRTypeError(f"{name}: expected a sequence of numbers, found {type(value).__name__}") from exc
    if np.any(np.isnan(arr)):
        raise ParameterError(f"{name}: expected numbers or +-inf, found NaN")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True, kw_only=True)
class Discretisation:
    """Horizon, shooting grid and bounds of a multiple-shooting OCP (validated at construction).

    The base of :class:`~wmr_symbolic.engines.nmpc.NMPCSettings` and
    :class:`~wmr_symbolic.engines.rti.RTISettings`.

    Attributes
    ----------
    horizon : float
        Prediction horizon ``T`` [s], > 0.
    intervals : int
        Number of shooting intervals ``N`` >= 1 (interval length ``h = T / N``).
    substeps : int
        RK4 steps per shooting interval (>= 1).
    u_lb, u_ub : tuple of float, optional
        Control bounds on ``u_0..u_{N-1}``, length ``m`` (``+-inf`` allowed).
    x_lb, x_ub : tuple of float, optional
        State bounds on ``x_1..x_N`` (not on the measured ``x_0``), length ``n``.

    Raises
    ------
    ParameterError, ShapeError, WMRTypeError
        A value out of range, bounds of different lengths or a lower bound above its upper
        bound.
    """

    horizon: float
    intervals: int
    substeps: int = 4
    u_lb: tuple | None = None
    u_ub: tuple | None = None
    x_lb: tuple | None = None
    x_ub: tuple | None = None

    def __post_init__(self):
        object.__setattr__(self, "horizon", check_real(self.horizon, "horizon", positive=True))
        for nm in ("intervals", "substeps"):
            object.__setattr__(self, nm, positive_integer(getattr(self, nm), nm))
        for nm in _BOUNDS:
            object.__setattr__(self, nm, _bounds_tuple(getattr(self, nm), nm))
        for lo, hi in (("u_lb", "u_ub"), ("x_lb", "x_ub")):
            a, b = getattr(self, lo), getattr(self, hi)
            if a is not None and b is not None:
                if len(a) != len(b):
                    raise ShapeError(f"{lo}, {hi}: expected equal lengths, found {len(a)} and "
                                     f"{len(b)}")
                if any(x > y for x, y in zip(a, b)):
                    raise ParameterError(f"{lo}, {hi}: expected {lo} <= {hi}, found {a} and {b}")

    @property
    def dt(self) -> float:
        """Shooting interval length ``h = T / N`` [s] (the sampling period of a controller)."""
        return self.horizon / self.intervals

    def check_bound_lengths(self, *, nx: int, nu: int) -> None:
        """Check the bounds against the state size ``nx`` and the control size ``nu``.

        Raises
        ------
        ShapeError
            A bound whose length is not ``nu`` (controls) or ``nx`` (states).
        """
        for nm, length in (("u_lb", nu), ("u_ub", nu), ("x_lb", nx), ("x_ub", nx)):
            val = getattr(self, nm)
            if val is not None and len(val) != length:
                raise ShapeError(f"settings.{nm}: expected length {length}, found {len(val)}")


def decision_bounds(settings: Discretisation, *, nx: int, nu: int) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of the decision vector ``z = [x_0, u_0, ..., u_{N-1}, x_N]``.

    ``settings.x_lb``/``x_ub`` on ``x_1..x_N`` (not on the measured ``x_0``) and
    ``settings.u_lb``/``u_ub`` on ``u_0..u_{N-1}``; ``+-inf`` where not given.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        ``lb``, ``ub``, shape (N (nx + nu) + nx,).
    """
    N = settings.intervals
    nz = N * (nx + nu) + nx
    lb, ub = np.full(nz, -np.inf), np.full(nz, np.inf)
    for k in range(N + 1):
        i = k * (nx + nu)
        if k >= 1:
            if settings.x_lb is not None:
                lb[i:i + nx] = settings.x_lb
            if settings.x_ub is not None:
                ub[i:i + nx] = settings.x_ub
        if k < N:
            if settings.u_lb is not None:
                lb[i + nx:i + nx + nu] = settings.u_lb
            if settings.u_ub is not None:
                ub[i + nx:i + nx + nu] = settings.u_ub
    return lb, ub


def w_trajectory(dyn, w, N) -> np.ndarray:
    """The exogenous input per interval, shape (N, nw).

    Parameters
    ----------
    dyn : wmr_symbolic.engines.lqr.Dynamics
    w : array_like, shape (nw,) (constant) or (N, nw) (per interval), or None
        None (or empty) only when ``F`` has no ``w`` input: there is no default value.
    N : int
        Number of intervals.

    Raises
    ------
    ShapeError, WMRTypeError
        ``w`` missing for an ``F`` with a ``w`` input, given for one without, or of another
        shape.
    """
    if not dyn.has_w:
        if w is not None and np.size(w) != 0:
            raise ShapeError(f"w: F has no 'w' input, expected None or empty, found size {np.size(w)}")
        return np.zeros((N, 0))
    if w is None:
        raise ShapeError(f"w: F has a 'w' input of size {dyn.nw}, expected its values (shape "
                         f"({dyn.nw},) or ({N}, {dyn.nw})), found None")
    try:
        arr = np.array(w, dtype=float)
    except (TypeError, ValueError) as exc:
        raise WMRTypeError(f"w: expected a numeric array, found {type(w).__name__}") from exc
    if arr.ndim == 2 and arr.shape == (N, dyn.nw):
        return as_array(arr, "w", (N, dyn.nw))
    if arr.ndim == 1 or (arr.ndim == 2 and 1 in arr.shape and arr.size == dyn.nw):
        return np.tile(as_array(arr, "w", (dyn.nw,)), (N, 1))
    raise ShapeError(f"w: expected shape ({dyn.nw},) or ({N}, {dyn.nw}), found {arr.shape}")
