"""Fixed-step integration: the classical Runge–Kutta step and the RK4 quadrature of a cost.

Every fixed-step integrator of the toolkit is :func:`rk4_step` (the closed loops of
:mod:`wmr_symbolic.robot`, the sampled plant of the NMPC comparison, the exported closed-loop
step, the critic's own simulator) or :func:`rk4_quadrature` built on it (the shooting
intervals of the optimal control problems).  Both work on CasADi symbols (SX or MX, to build
a step once) and on numbers alike; the expression is always

    x_next = x + dt/6 (k1 + 2 k2 + 2 k3 + k4)

with ``k1 = f(x, t)``, ``k2 = f(x + dt/2 k1, t + dt/2)``, ``k3 = f(x + dt/2 k2, t + dt/2)``
and ``k4 = f(x + dt k3, t + dt)``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from wmr_symbolic.core.errors import WMRTypeError

__all__ = ["rk4_step", "rk4_quadrature"]


def _split(out, n: int | None):
    """``(derivative, other outputs)`` of one call of the right-hand side.

    ``n`` is None for a single state (the derivative is the first output, or the output itself
    when the right-hand side returns one expression) or the number of state parts (the first
    ``n`` outputs are their derivatives)."""
    if isinstance(out, (tuple, list)):
        if n is None:
            return out[0], tuple(out[1:])
        return tuple(out[:n]), tuple(out[n:])
    if n is not None:
        raise WMRTypeError(f"rk4_step: expected rhs to return the derivatives of the {n} state "
                           f"parts, found one {type(out).__name__}")
    return out, ()


def rk4_step(rhs: Callable, x, dt, *, t=None, args: Sequence = (),
             stage_args: Sequence | None = None):
    """One classical RK4 step of ``dx/dt = rhs(x, t, ...)``.

    The stage arguments are exactly those of the module docstring; the step is written as
    ``x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)`` (for CasADi symbols: the same expression
    graph wherever it is used).

    Parameters
    ----------
    rhs : callable
        ``rhs(x_s, [t_s,] *args, [*stage_args[j]])``: a ``casadi.Function`` or any callable of
        CasADi expressions or numbers.  It returns the derivative, or a sequence whose first
        entry is the derivative (the first ``len(x)`` entries when ``x`` is a tuple of state
        parts) followed by other outputs.
    x : casadi.SX, casadi.MX, casadi.DM, numpy.ndarray or tuple of them
        State at the start of the step; a tuple of state parts (e.g. ``(x, W)``) is integrated
        part by part, and ``rhs`` then receives the tuple of stage values as its first argument.
    dt : float or casadi symbol
        Step length.
    t : float or casadi symbol, optional
        Time at the start of the step.  If given, ``rhs`` receives the stage time
        (``t``, ``t + dt/2``, ``t + dt/2``, ``t + dt``) as its second argument; if not, it
        receives none.
    args : sequence
        Further arguments of every call of ``rhs``, held over the step.
    stage_args : sequence of three sequences, optional
        Arguments sampled at the start, the middle and the end of the step (e.g. signals given
        at ``t``, ``t + dt/2`` and ``t + dt``): the call of stage ``k1`` receives
        ``*stage_args[0]``, ``k2`` and ``k3`` ``*stage_args[1]``, ``k4`` ``*stage_args[2]``,
        after ``args``.

    Returns
    -------
    (x_next, outputs)
        The state after the step (a tuple when ``x`` is) and the tuple of the other outputs of
        ``rhs`` at the start of the step (empty when it returns only the derivative).

    Raises
    ------
    WMRTypeError
        ``stage_args`` is not three sequences, or ``rhs`` does not return a derivative for
        every state part.
    """
    n = len(x) if isinstance(x, tuple) else None
    if stage_args is None:
        stage_args = ((), (), ())
    elif len(stage_args) != 3:
        raise WMRTypeError("stage_args: expected three sequences (start, middle, end of the "
                           f"step), found {len(stage_args)}")
    args = tuple(args)

    def call(xs, ts, j):
        lead = (xs,) if t is None else (xs, ts)
        return _split(rhs(*lead, *args, *stage_args[j]), n)

    def shift(a, h, k):
        # a + h() * k for the state or part by part (h() formed anew for each part, as the
        # step was always written: the same expression graph)
        if n is None:
            return a + h() * k
        return tuple(ai + h() * ki for ai, ki in zip(a, k))

    def later(h):
        # the stage time t + h (formed anew for each stage, as the step was always written)
        return None if t is None else t + h

    k1, out0 = call(x, t, 0)
    k2, _ = call(shift(x, lambda: dt / 2, k1), later(dt / 2), 1)
    k3, _ = call(shift(x, lambda: dt / 2, k2), later(dt / 2), 1)
    k4, _ = call(shift(x, lambda: dt, k3), later(dt), 2)
    if n is None:
        return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), out0
    return tuple(xi + dt / 6 * (a + 2 * b + 2 * c + d)
                 for xi, a, b, c, d in zip(x, k1, k2, k3, k4)), out0


def rk4_quadrature(rhs: Callable, x, *, dt, substeps: int):
    """``substeps`` RK4 steps over ``dt`` of a state and its running-cost integral.

    The state and the integral ``q`` of the running cost are integrated together by
    :func:`rk4_step` (the cost depends on the state only, so ``q`` gets the RK4 weights of the
    stage costs: ``q + h/6 (l1 + 2 l2 + 2 l3 + l4)``, ``h = dt / substeps``).

    Parameters
    ----------
    rhs : callable
        ``rhs(x) -> (xdot, l)``: state derivative and running cost (CasADi expressions).
    x : casadi.SX or casadi.MX
        Initial state of the interval.
    dt : float
        Interval length [s].
    substeps : int
        Number of RK4 steps.

    Returns
    -------
    (xf, q)
        State at the end of the interval and the integral of ``l`` over it.
    """
    h = dt / substeps
    xf, q = x, 0
    for _ in range(substeps):
        (xf, q), _ = rk4_step(lambda s: rhs(s[0]), (xf, q), h)
    return xf, q

