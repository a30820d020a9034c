"""The one definition of a run's outcome, shared by ``wmr simulate``, ``compare``, ``sweep`` and
``roa``.

A closed-loop run ends with a *status*: ``"ok"`` when it reached its final time without a
numerical failure, else the failure cause (``singular_kappa``, ``torque_bound``,
``non_finite_state``, ...; :func:`wmr_symbolic.robot.results.check_failures`).  Its *outcome*
is what every report calls success or failure:

``ok``
    finished without numerical failure **and** converged: |e_p| stays below
    :data:`CONVERGENCE_RADIUS` from the convergence time to the end of the run;
``not_converged``
    finished without numerical failure, but |e_p| did not settle;
the failure cause
    the run stopped early (its quantities after the stop are not reached: reports show "—").
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["CONVERGENCE_RADIUS", "OUTCOME_TEXT", "convergence_time", "run_outcome", "succeeded"]

#: [m] |e_p| below this counts as converged (the ``convergence_time`` metric).
CONVERGENCE_RADIUS = 0.02

#: One sentence for the reports: what ``ok`` means.
OUTCOME_TEXT = (f"`ok` = the run finished without numerical failure and |e_p| stayed below "
                f"{CONVERGENCE_RADIUS:g} m from its convergence time to the end; "
                "`not_converged` = finished, not settled; any other outcome is the cause that "
                "stopped the run (its quantities after the stop show \"—\")")


def run_outcome(status: str, convergence_time) -> str:
    """The outcome of a run from its closed-loop ``status`` and ``convergence_time``.

    Parameters
    ----------
    status : str
        ``"ok"`` (finished) or the failure cause.
    convergence_time : float or None
        [s]; None or NaN when |e_p| never settled below :data:`CONVERGENCE_RADIUS`.

    Returns
    -------
    str
        ``"ok"``, ``"not_converged"`` or ``status`` (the failure cause).
    """
    if status != "ok":
        return str(status)
    if convergence_time is None or not math.isfinite(float(convergence_time)):
        return "not_converged"
    return "ok"


def succeeded(status: str, convergence_time) -> bool:
    """Whether the run's :func:`run_outcome` is ``"ok"``."""
    return run_outcome(status, convergence_time) == "ok"


def convergence_time(t, error, *, finished: bool) -> float | None:
    """First time after which |e_p| stays below :data:`CONVERGENCE_RADIUS` to the end.

    Parameters
    ----------
    t : array_like, shape (K,)
        Sample times [s] of the valid samples.
    error : array_like, shape (K,)
        |e_p| [m] at those samples.
    finished : bool
        Whether the run reached its final time (a stopped run has no convergence time unless it
        never left the radius).

    Returns
    -------
    float or None
        0.0 when |e_p| never reached the radius; None when it did not settle.
    """
    t = np.asarray(t, dtype=float)
    outside = np.flatnonzero(np.asarray(error, dtype=float) >= CONVERGENCE_RADIUS)
    if outside.size == 0:
        return 0.0
    if outside[-1] + 1 < t.size and finished:
        return float(t[outside[-1] + 1])
    return None
