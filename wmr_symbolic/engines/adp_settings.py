"""Settings of the online ADP engine (:class:`wmr_symbolic.engines.adp.OnlineADP`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wmr_symbolic.core.checks import as_array, check_real, check_spd
from wmr_symbolic.core.errors import ParameterError, ShapeError, WMRTypeError
from wmr_symbolic.engines.extrapolation import ExtrapolationSettings

__all__ = ["ADPSettings", "GOLDEN_ANGLE", "DEFAULT_DIVERGENCE_BOUND"]

#: Phase increment [rad] between probing channels/frequencies (golden angle, 2π(1 − 1/φ)).
GOLDEN_ANGLE = float(np.pi * (3.0 - np.sqrt(5.0)))

#: Default :attr:`ADPSettings.divergence_bound`: 1e8 on max|x_j| and max|W_j|.  Every run of the
#: tests, examples and scenarios stays below 1e2, a meaningful state in SI units is far below
#: 1e8, and above it RK4 with the steps used here has long stopped resolving the dynamics.
DEFAULT_DIVERGENCE_BOUND = 1e8


def _matrix_tuple_ok(value, name):
    arr = as_array(value, name, (-1, -1))
    if arr.shape[0] != arr.shape[1]:
        raise ShapeError(f"{name}: expected a square matrix, found shape {arr.shape}")
    arr = check_spd(arr, name, arr.shape[0]).copy()
    arr = 0.5 * (arr + arr.T)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, kw_only=True, eq=False)
class ADPSettings:
    """Settings of the online ADP engine (all arguments keyword-only).

    Parameters
    ----------
    Q : array_like, shape (n, n)
        State weight of the running cost xᵀQx (symmetric positive definite).
    R : array_like, shape (m, m)
        Input weight of the running cost u_rᵀRu_r (symmetric positive definite).
    alpha1 : float
        Critic learning rate α1 > 0 of (18) (paper: 0.25).
    alpha2 : float
        Gain α2 >= 0 of the stabilizing term of (18) (paper: 0.01).
    probe_amplitude : float
        Amplitude a >= 0 of the probing signal [units of u]; 0 (default) disables probing.
        Channel i (0-based) of the probing signal is
        ``e_i(t) = a · Σ_j sin(ω_j t + GOLDEN_ANGLE·(i+1)·(j+1))`` for ``t < probe_t_end``,
        0 afterwards.  It is added to u_r in the applied input only (not in σ̂).
    probe_frequencies : tuple of float
        Angular frequencies ω_j > 0 [rad/s]; required (non-empty) when probing is enabled.
    probe_t_end : float
        Time [s] at which probing stops (learning phase length); > 0 when probing is enabled.
    stabilizing_switch : bool
        If true, apply the α2 term of (18) only while L̇_s = xᵀ(f + g u_r) > 0, the derivative
        of L_s = ½xᵀx along the nominal closed loop (Dierks/Jagannathan-style switch).
        Default false: the α2 term is always applied, as in the paper.
    weight_bound : float or None
        If given (> 0), keep every weight in the box |W_i| <= weight_bound: the rate of a weight
        on the boundary that points outwards is set to 0 (projection), and the RK4 result is
        clipped to the box after every step.  Default None (no bound).
    extrapolation : ExtrapolationSettings or None
        Bellman-error extrapolation (module docstring).  Default None: the paper's law (18)
        alone, unchanged.
    divergence_bound : float
        A run of :meth:`~wmr_symbolic.engines.adp.OnlineADP.simulate` whose max|x_j| or
        max|W_j| exceeds this (> 0, in the units of x and W) ends with status ``"diverged"``.  Default
        :data:`DEFAULT_DIVERGENCE_BOUND` (1e8, far above every run of today's tests, examples
        and scenarios).  There is no "off": a huge state is never reported as ``"ok"``; pass a
        larger finite bound if the states are legitimately that large.
    """

    Q: np.ndarray
    R: np.ndarray
    alpha1: float = 0.25
    alpha2: float = 0.01
    probe_amplitude: float = 0.0
    probe_frequencies: tuple[float, ...] = ()
    probe_t_end: float = 0.0
    stabilizing_switch: bool = False
    weight_bound: float | None = None
    extrapolation: ExtrapolationSettings | None = None
    divergence_bound: float = DEFAULT_DIVERGENCE_BOUND

    def __post_init__(self):
        object.__setattr__(self, "Q", _matrix_tuple_ok(self.Q, "Q"))
        object.__setattr__(self, "R", _matrix_tuple_ok(self.R, "R"))
        object.__setattr__(self, "alpha1", check_real(self.alpha1, "alpha1", positive=True))
        object.__setattr__(self, "alpha2", check_real(self.alpha2, "alpha2", nonnegative=True))
        object.__setattr__(self, "probe_amplitude",
                           check_real(self.probe_amplitude, "probe_amplitude", nonnegative=True))
        try:
            freqs = tuple(self.probe_frequencies)
        except TypeError as exc:
            raise WMRTypeError(f"probe_frequencies: expected a sequence of float, found "
                               f"{type(self.probe_frequencies).__name__}") from exc
        freqs = tuple(check_real(f, "probe_frequencies", positive=True) for f in freqs)
        object.__setattr__(self, "probe_frequencies", freqs)
        object.__setattr__(self, "probe_t_end",
                           check_real(self.probe_t_end, "probe_t_end", nonnegative=True))
        if self.probe_amplitude > 0:
            if not freqs:
                raise ParameterError("probe_frequencies: expected at least one frequency when "
                                     "probe_amplitude > 0, found ()")
            if self.probe_t_end <= 0:
                raise ParameterError(f"probe_t_end: expected a value > 0 when probe_amplitude > 0, "
                                     f"found {self.probe_t_end!r}")
        if not isinstance(self.stabilizing_switch, bool):
            raise WMRTypeError(f"stabilizing_switch: expected bool, found "
                               f"{type(self.stabilizing_switch).__name__}")
        if self.weight_bound is not None:
            object.__setattr__(self, "weight_bound",
                               check_real(self.weight_bound, "weight_bound", positive=True))
        if self.extrapolation is not None and not isinstance(self.extrapolation,
                                                             ExtrapolationSettings):
            raise WMRTypeError(f"extrapolation: expected ExtrapolationSettings or None, found "
                               f"{type(self.extrapolation).__name__}")
        object.__setattr__(self, "divergence_bound",
                           check_real(self.divergence_bound, "divergence_bound", positive=True))

    @property
    def probing(self) -> bool:
        """True if the probing signal is enabled."""
        return self.probe_amplitude > 0
