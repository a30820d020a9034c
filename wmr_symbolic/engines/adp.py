"""Generic online ADP engine (single critic, paper section 3.1, eqs. (18)-(19)).

The engine is not WMR specific: it works for any control-affine system

    ẋ = f(x, w) + g(x, w) u,        x ∈ Rⁿ, u ∈ Rᵐ, w ∈ Rᵏ (exogenous, measured; k may be 0)

with the critic V̂(x) = Wᵀ Φ(x) of a :class:`~wmr_symbolic.engines.basis.CriticBasis`.

Equations (Φ_x = ∂Φ/∂x, shape N×n, by CasADi AD):

* policy (19):  u_r = −½ R⁻¹ gᵀ Φ_xᵀ W
* update law (18), exactly as written in the paper:

      Ẇ = −α1 σ̂ / (σ̂ᵀσ̂ + 1)² · (σ̂ᵀW + xᵀQx + u_rᵀRu_r) + ½ α2 Φ_x g R⁻¹ gᵀ x,
      σ̂ = Φ_x ẋ,  ẋ = f(x, w) + g(x, w) u_r.

  ẋ in σ̂ is the *model* nominal closed loop (9) with the current policy u_r; it does **not**
  include the probing signal (nor any disturbance).  With this choice the Bellman residual
  σ̂ᵀW + r vanishes at the true weights for every x, so probing only excites the state and
  does not bias the fixed point.
* HJB residual (12): H = Φ_x-gradient of V̂ along f + g u_r plus the running cost.

Options beyond the paper (all off by default, see :class:`ADPSettings`): probing signal,
stabilizing switch for the α2 term, weight bound, and Bellman-error extrapolation
(:class:`ExtrapolationSettings`).

Bellman-error extrapolation (option, off by default)
----------------------------------------------------
Model-based extrapolation (Kamalapurkar, Walters & Dixon, Automatica 64, 2016; the
state-following set as in Kamalapurkar, Rosenfeld & Dixon, Automatica 74, 2016) evaluates the
Bellman error of the current critic at P extrapolation states x_1, ..., x_P, not only at the
current state.  The states are a fixed, seeded set (box or ball, or explicit points) and/or the
current state plus fixed offsets, x_i = x + o_i.  At each x_i, with the *current* policy (19)
there and the current exogenous signal w (no probing, no disturbance):

    u_i = −½ R⁻¹ g(x_i, w)ᵀ Φ_x(x_i)ᵀ W
    ω_i = Φ_x(x_i) (f(x_i, w) + g(x_i, w) u_i)                     (σ̂ of (18) at x_i)
    δ_i = ω_iᵀ W + x_iᵀ Q x_i + u_iᵀ R u_i                          (Bellman error)
    ρ_i = 1 + ν ω_iᵀ ω_i                                            (normalisation)

Because u_i minimises the Hamiltonian, ∂δ_i/∂W = ω_i exactly (the u-dependence drops out), so
ω_i is the Jacobian of the residual δ_i.  Two gain laws:

* ``"gauss_newton"`` (default), the normalised Gauss–Newton step on ½ Σ_i δ_i²/ρ_i:

      S = Σ_i ω_i ω_iᵀ / ρ_i,      b = Σ_i ω_i δ_i / ρ_i,
      Ẇ_ext = −α (S + ε_S I)⁻¹ b,   ε_S = ε · max(tr(S)/N, 2.2e-308).

  Linearised, it makes the (projected) residual decay like e^{−αt} *independently of the scale
  of x_i*: this is what removes the |x|⁴ stall of (18) near the origin.  ε is relative to the
  mean eigenvalue of S, so the step is invariant to a rescaling of the points; the floor only
  keeps (S + ε_S I) invertible when every ω_i is 0 (then b = 0 and the step is 0).  The N×N
  solve is an explicit symbolic Cholesky factorisation (S + ε_S I is positive definite), so it
  needs **no extra ODE state**.
* ``"gradient"``, the normalised gradient of the references with Γ = I (kept for comparison;
  it stalls near the origin like (18)):

      Ẇ_ext = −(α/P) Σ_i ω_i δ_i / ρ_i².

The full law is Ẇ = [(18) if ``trajectory_term``] + Ẇ_ext, then the weight-bound projection
(if any).  Its rank condition is checkable: with the points in general position
λ_min(Σ_i ω_i ω_iᵀ/ρ_i²) > 0 (see :func:`excitation_diagnostics`).
:attr:`OnlineADP.law_markdown` gives the active law as Markdown.

Excitation diagnostics
----------------------
:func:`excitation_diagnostics` evaluates a saved run post hoc (no extra ODE state), all samples at
once with ``Function.map``: λ_min of the information along the trajectory
∫₀ᵗ σ̂σ̂ᵀ/(1 + σ̂ᵀσ̂)² dτ, with extrapolation λ_min(Σ_i ω_iω_iᵀ/ρ_i²) at every sample, and the
relative weight error ‖W(t) − W_ref‖/‖W_ref‖.

Divergence
----------
:meth:`OnlineADP.simulate` reports ``status = "diverged"`` (time and state in ``failure``) when
max|x_j| or max|W_j| exceeds :attr:`ADPSettings.divergence_bound` (default 1e8), and
``"non_finite_state"`` if the run turns non-finite (also when it left the bound first).

The simulation time loop is a fixed-step RK4 step function folded over the horizon with
``casadi.Function.mapaccum`` (the loop runs inside CasADi).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from wmr_symbolic.core.checks import as_array, check_depends_only, check_real, check_spd
from wmr_symbolic.core.errors import (
    NumericalFailure,
    ParameterError,
    ShapeError,
    WMRInputError,
    WMRTypeError,
)
from wmr_symbolic.engines.basis import CriticBasis

__all__ = ["ControlAffineSystem", "ExtrapolationSettings", "ADPSettings", "OnlineADP",
           "ADPSimulation", "ExcitationDiagnostics", "excitation_diagnostics", "GOLDEN_ANGLE",
           "DEFAULT_DIVERGENCE_BOUND"]

#: Phase increment [rad] between probing channels/frequencies (golden angle, 2π(1 − 1/φ)).
GOLDEN_ANGLE = float(np.pi * (3.0 - np.sqrt(5.0)))

#: Default :attr:`ADPSettings.divergence_bound`: 1e8 on max|x_j| and max|W_j|.  Every run of the
#: tests, examples and scenarios stays below 1e2, a meaningful state in SI units is far below
#: 1e8, and above it RK4 with the steps used here has long stopped resolving the dynamics.
DEFAULT_DIVERGENCE_BOUND = 1e8

_TINY = float(np.finfo(float).tiny)


def _is_symbolic_column(v) -> bool:
    return isinstance(v, ca.SX) and v.size2() == 1 and v.is_valid_input()


@dataclass(frozen=True, kw_only=True, eq=False)
class ControlAffineSystem:
    """Control-affine system ẋ = f(x, w) + g(x, w) u (symbolic, CasADi SX).

    Parameters
    ----------
    x : casadi.SX, shape (n, 1)
        Purely symbolic state.
    f : casadi.SX, shape (n, 1)
        Drift f(x, w) [units of x per second].
    g : casadi.SX, shape (n, m)
        Input matrix g(x, w) [units of x per second per unit of u].
    w : casadi.SX, shape (k, 1), optional
        Purely symbolic exogenous signal the dynamics depend on (e.g. a measured yaw rate);
        ``None`` (default) means k = 0.
    w_name : str
        Name used for ``w`` in the ``name_in`` of every generated ``casadi.Function``
        (e.g. ``"omega"`` for the WMR, see ``docs/design.md``).

    Raises
    ------
    ShapeError, WMRInputError, WMRTypeError
        If a shape is wrong, a symbol is not purely symbolic, or f/g depend on anything
        other than x and w.
    """

    x: ca.SX
    f: ca.SX
    g: ca.SX
    w: ca.SX | None = None
    w_name: str = "w"

    def __post_init__(self):
        for nm in ("x", "f", "g"):
            val = getattr(self, nm)
            if isinstance(val, (ca.MX, ca.DM)) or not isinstance(val, ca.SX):
                if nm != "x" and isinstance(val, (ca.DM, np.ndarray, list, float, int)):
                    object.__setattr__(self, nm, ca.SX(ca.DM(val)))
                else:
                    raise WMRTypeError(f"system {nm}: expected casadi.SX, found {type(val).__name__}")
        w = ca.SX(0, 1) if self.w is None else self.w
        if not isinstance(w, ca.SX):
            raise WMRTypeError(f"system w: expected casadi.SX or None, found {type(w).__name__}")
        object.__setattr__(self, "w", w)
        if not _is_symbolic_column(self.x) or self.x.size1() < 1:
            raise ShapeError(f"system x: expected a purely symbolic column (n, 1), found shape "
                             f"{self.x.shape}")
        if w.size1() > 0 and not _is_symbolic_column(w):
            raise ShapeError(f"system w: expected a purely symbolic column (k, 1), found shape "
                             f"{w.shape}")
        if w.size1() > 0 and w.size2() != 1:
            raise ShapeError(f"system w: expected shape (k, 1), found {w.shape}")
        n = self.x.size1()
        if self.f.shape != (n, 1):
            raise ShapeError(f"system f: expected shape ({n}, 1), found {self.f.shape}")
        if self.g.size1() != n or self.g.size2() < 1:
            raise ShapeError(f"system g: expected shape ({n}, m) with m >= 1, found {self.g.shape}")
        xs = ca.symvar(self.x)
        for s in ca.symvar(w):
            if any(ca.is_equal(s, a) for a in xs):
                raise WMRInputError(f"system w: expected symbols distinct from x, found {s} in both")
        check_depends_only(self.f, [self.x, w], "system f", "x and w")
        check_depends_only(self.g, [self.x, w], "system g", "x and w")
        if not isinstance(self.w_name, str) or not self.w_name.isidentifier() or self.w_name in (
                "x", "W", "t", "u", "u_r", "eta", "d_hat", "dt"):
            raise ParameterError(f"system w_name: expected an identifier not already used as an "
                                 f"I/O name, found {self.w_name!r}")

    @property
    def n(self) -> int:
        """State dimension n."""
        return self.x.size1()

    @property
    def m(self) -> int:
        """Input dimension m."""
        return self.g.size2()

    @property
    def k(self) -> int:
        """Exogenous-signal dimension k (may be 0)."""
        return self.w.size1()


def _matrix_tuple_ok(value, name):
    arr = as_array(value, name, (-1, -1))
    if arr.shape[0] != arr.shape[1]:
        raise ShapeError(f"{name}: expected a square matrix, found shape {arr.shape}")
    arr = check_spd(arr, name, arr.shape[0]).copy()
    arr = 0.5 * (arr + arr.T)
    arr.setflags(write=False)
    return arr


def _point_array(value, name: str) -> np.ndarray:
    """(P, n) float array of points or offsets, read-only (n is checked against the system)."""
    arr = as_array(value, name, (-1, -1))
    if arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ShapeError(f"{name}: expected shape (P, n) with P >= 1 and n >= 1, found {arr.shape}")
    arr = arr.copy()
    arr.setflags(write=False)
    return arr


_REGIONS = ("box", "ball")
_GAINS = ("gauss_newton", "gradient")


@dataclass(frozen=True, kw_only=True, eq=False)
class ExtrapolationSettings:
    """Bellman-error extrapolation of the critic update (module docstring, all keyword-only).

    The extrapolation states are the union of three optional parts: ``n_points`` seeded random
    points of a ``region`` (box or ball), the explicit ``points``, and the state-following set
    x + ``offsets``.  At least one part must be non-empty.

    Parameters
    ----------
    region : {"box", "ball"} or None
        Shape of the fixed random set: the box ``centre + radius·[-1, 1]ⁿ`` (uniform) or the
        ball ``|x − centre|₂ <= radius`` (uniform); ``None`` for no random set.  Default
        ``"box"``.
    radius : float
        Half side of the box or radius of the ball [units of x], > 0.  Default 1: the unit box,
        for states scaled to order one; a generic engine cannot know the scale, so set it for
        the problem.  The fit is over the region: for a nonlinear system the fitted quadratic
        critic is the LQR value function only as radius → 0, and a larger region fits the value
        function over the states the run visits instead (WMR model, ω = 0, 40 points: 0.09 %
        from the LQR weights for radius 0.01, 0.34 % for 0.02, 6 % for 0.1, 19 % for 1).
    centre : array_like, shape (n,), optional
        Centre of the region [units of x]; default the origin.
    n_points : int
        Number of random points, >= 1.  Default 40 ("a few tens"): four times the N = 10
        weights of a 4-state quadratic basis, so the fit is well over-determined and the rank
        condition holds for points in general position (also with mirror pairs, 20 distinct
        ω_i for a linear system), while the symbolic update stays moderate: its size grows
        linearly with the number of points (4-state WMR model: ``weight_rate`` has 543 SX
        instructions with law (18) alone and about 11 300 with 40 points).
    seed : int
        Seed of ``numpy.random.default_rng`` for the random set, >= 0.  Default 0.
    symmetric : bool
        Draw the random set in mirror pairs (c + d, c − d) about the centre (``n_points`` must
        then be even).  Default true: about an equilibrium at the origin, the leading (cubic)
        Bellman error of the LQR weights is odd in x, so over a symmetric set it cancels in the
        least-squares fit and the fitted quadratic critic is off by O(radius²) instead of
        O(radius) (WMR model, ω = 0, box of radius 0.01: 0.09 % from the LQR weights instead of
        1.6 %).  For a linear system the two points of a pair give the same ω_i, so count pairs
        for the rank condition (>= N of them).
    points : array_like, shape (P, n), optional
        Explicit fixed points [units of x], used besides the random set.
    offsets : array_like, shape (M, n), optional
        Offsets o_j [units of x] of the state-following set x + o_j (StaF-like).  Default none.
    gain : {"gauss_newton", "gradient"}
        Gain law.  Default ``"gauss_newton"`` (the rate does not vanish near the origin).
    rate : float
        Rate α > 0 [1/s] of the extrapolation term.  Default 2: with Gauss–Newton the residual
        decays like e^{−αt}, so the weights settle to 0.1 % in about ln(1000)/α ≈ 3.5 s, fast
        against the 10 s targets, yet slow enough that the policy changes smoothly and fixed
        RK4 steps of 0.01 s resolve the weight dynamics (α·dt = 0.02).
    normalization : float
        ν >= 0 of ρ_i = 1 + ν ω_iᵀω_i.  Default 1 (as in the references); it down-weights
        points with a large |ω_i| (far from the origin or of a fast closed loop).
    regularization : float
        ε >= 1e-12 of ε_S = ε·tr(S)/N (relative to the mean eigenvalue of S).  Default 1e-6:
        directions of S with eigenvalue above 1e-4 of the mean converge at >= 99 % of α, and
        (S + ε_S I) stays safely positive definite for the Cholesky factorisation.
    trajectory_term : bool
        Keep the on-trajectory law (18) (both its α1 and α2 terms) besides the extrapolation
        term.  Default true (the references combine both; the α1 term vanishes at the ideal
        weights, the α2 term only while x ≠ 0); set ``alpha2 = 0`` in :class:`ADPSettings` to
        keep the α1 term only.  The weight bound of :class:`ADPSettings` acts on the sum.

    Raises
    ------
    ParameterError, ShapeError, WMRTypeError
        Bad values, inconsistent dimensions of ``centre``/``points``/``offsets``, or an empty set.
    """

    region: str | None = "box"
    radius: float = 1.0
    centre: np.ndarray | None = None
    n_points: int = 40
    seed: int = 0
    symmetric: bool = True
    points: np.ndarray | None = None
    offsets: np.ndarray | None = None
    gain: str = "gauss_newton"
    rate: float = 2.0
    normalization: float = 1.0
    regularization: float = 1e-6
    trajectory_term: bool = True

    def __post_init__(self):
        if self.region is not None and self.region not in _REGIONS:
            raise ParameterError(f"region: expected one of {_REGIONS} or None, found "
                                 f"{self.region!r}")
        object.__setattr__(self, "radius", check_real(self.radius, "radius", positive=True))
        object.__setattr__(self, "n_points",
                           check_real(self.n_points, "n_points", positive=True,
                                      integer=True))
        object.__setattr__(self, "seed", check_real(self.seed, "seed", nonnegative=True,
                                                    integer=True))
        if not isinstance(self.symmetric, bool):
            raise WMRTypeError(f"symmetric: expected bool, found {type(self.symmetric).__name__}")
        if self.region is not None and self.symmetric and self.n_points % 2:
            raise ParameterError(f"n_points: expected an even number with symmetric=True (mirror "
                                 f"pairs), found {self.n_points}")
        dims = {}
        if self.centre is not None:
            c = as_array(self.centre, "centre", (-1,))
            if c.size < 1:
                raise ShapeError(f"centre: expected shape (n,) with n >= 1, found {c.shape}")
            c.setflags(write=False)
            object.__setattr__(self, "centre", c)
            dims["centre"] = c.size
        for nm in ("points", "offsets"):
            if getattr(self, nm) is not None:
                arr = _point_array(getattr(self, nm), nm)
                object.__setattr__(self, nm, arr)
                dims[nm] = arr.shape[1]
        if len(set(dims.values())) > 1:
            raise ShapeError("extrapolation centre/points/offsets: expected the same state "
                             f"dimension n, found {dims}")
        if self.region is None and self.points is None and self.offsets is None:
            raise ParameterError("extrapolation states: expected a region, points or offsets, "
                                 "found none (region=None, points=None, offsets=None)")
        if self.gain not in _GAINS:
            raise ParameterError(f"gain: expected one of {_GAINS}, found {self.gain!r}")
        object.__setattr__(self, "rate", check_real(self.rate, "rate", positive=True))
        object.__setattr__(self, "normalization",
                           check_real(self.normalization, "normalization", nonnegative=True))
        eps = check_real(self.regularization, "regularization", positive=True)
        if eps < 1e-12:
            raise ParameterError(f"regularization: expected a value >= 1e-12 (positive definite "
                                 f"factorisation), found {eps!r}")
        object.__setattr__(self, "regularization", eps)
        if not isinstance(self.trajectory_term, bool):
            raise WMRTypeError(f"trajectory_term: expected bool, found "
                               f"{type(self.trajectory_term).__name__}")

    def fixed_points(self, n: int) -> np.ndarray:
        """The fixed extrapolation states (random set, then explicit points).

        Parameters
        ----------
        n : int
            State dimension (>= 1); must match ``centre``/``points``/``offsets`` if given.

        Returns
        -------
        numpy.ndarray, shape (P_fixed, n)
            Deterministic for a given seed; P_fixed may be 0 (only a state-following set).
        """
        n = check_real(n, "n", positive=True, integer=True)
        self._check_dimension(n)
        parts = []
        if self.region is not None:
            rng = np.random.default_rng(self.seed)
            c = np.zeros(n) if self.centre is None else self.centre
            draws = self.n_points // 2 if self.symmetric else self.n_points
            if self.region == "box":
                pts = rng.uniform(-1.0, 1.0, (draws, n))
            else:
                d = rng.standard_normal((draws, n))
                d /= np.linalg.norm(d, axis=1, keepdims=True)
                pts = d * rng.uniform(0.0, 1.0, (draws, 1)) ** (1.0 / n)
            if self.symmetric:
                pts = np.vstack([pts, -pts])
            parts.append(c + self.radius * pts)
        if self.points is not None:
            parts.append(np.array(self.points))
        return np.vstack(parts) if parts else np.zeros((0, n))

    def moving_offsets(self, n: int) -> np.ndarray:
        """Offsets of the state-following set, shape (M, n) (M = 0 without ``offsets``)."""
        n = check_real(n, "n", positive=True, integer=True)
        self._check_dimension(n)
        return np.zeros((0, n)) if self.offsets is None else np.array(self.offsets)

    def _check_dimension(self, n: int) -> None:
        for nm in ("centre", "points", "offsets"):
            val = getattr(self, nm)
            if val is not None and (val.shape[-1] != n):
                raise ShapeError(f"extrapolation {nm}: expected {n} columns (the state dimension), "
                                 f"found shape {val.shape}")

    def describe(self) -> str:
        """One line naming the extrapolation set (reports, :attr:`OnlineADP.law_markdown`)."""
        parts = []
        c = "0" if self.centre is None else np.array2string(self.centre, precision=4,
                                                            separator=", ")
        kind = ("in mirror pairs about the centre" if self.symmetric else "independently")
        if self.region == "box":
            parts.append(f"{self.n_points} seeded points (seed {self.seed}) uniform in the box "
                         f"|x − {c}|∞ ≤ {self.radius:g}, drawn {kind}")
        elif self.region == "ball":
            parts.append(f"{self.n_points} seeded points (seed {self.seed}) uniform in the ball "
                         f"|x − {c}|₂ ≤ {self.radius:g}, drawn {kind}")
        if self.points is not None:
            parts.append(f"{self.points.shape[0]} explicit point"
                         f"{'s' if self.points.shape[0] > 1 else ''}")
        if self.offsets is not None:
            r = float(np.abs(self.offsets).max())
            M = self.offsets.shape[0]
            parts.append(f"{M} point{'s' if M > 1 else ''} following the state, x + o_j with "
                         f"max|o_j| = {r:g}")
        return "; ".join(parts)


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
        A run of :meth:`OnlineADP.simulate` whose max|x_j| or max|W_j| exceeds this (> 0, in
        the units of x and W) ends with status ``"diverged"``.  Default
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


@dataclass(frozen=True, kw_only=True, eq=False)
class ADPSimulation:
    """Result of :meth:`OnlineADP.simulate`.

    Attributes
    ----------
    t : numpy.ndarray, shape (K,)
        Sample times [s], ``t[0] = 0``.
    x : numpy.ndarray, shape (K, n)
        State at the sample times.
    W : numpy.ndarray, shape (K, N)
        Critic weights at the sample times.
    u : numpy.ndarray, shape (K, m)
        Applied input u = u_r + probing at the sample times (RK4 evaluates u at its own stage
        points; this is the value at the sample).
    status : str
        ``"ok"`` or the cause of the failure: ``"non_finite_state"`` (a value turned
        non-finite) or ``"diverged"`` (max|x_j| or max|W_j| exceeded
        :attr:`ADPSettings.divergence_bound`).
    failure : NumericalFailure or None
        Details when ``status != "ok"``: ``time`` of the first bad sample and ``state`` (for
        ``"non_finite_state"`` the last finite state, the arrays stop at the last all-finite
        sample; for ``"diverged"`` the state that left the bound, the arrays stop at that
        sample).  No NaN is ever returned.
    """

    t: np.ndarray
    x: np.ndarray
    W: np.ndarray
    u: np.ndarray
    status: str = "ok"
    failure: NumericalFailure | None = None

    @property
    def ok(self) -> bool:
        """True if the simulation reached ``t_final`` with finite values inside the bound."""
        return self.status == "ok"

    def raise_for_status(self) -> "ADPSimulation":
        """Raise :attr:`failure` if the simulation failed, else return ``self``."""
        if self.failure is not None:
            raise self.failure
        return self


def _lower_gram(A: ca.SX, B: ca.SX) -> ca.SX:
    """A Bᵀ for A Bᵀ known to be symmetric: the lower triangle computed, mirrored above.

    Parameters
    ----------
    A, B : casadi.SX, shape (n, P)

    Returns
    -------
    casadi.SX, shape (n, n)
        Entry (i, j), i >= j, is ``dot(A[i, :], B[j, :])`` (as in ``mtimes``), and (j, i) is
        the same expression: about half the operations of ``mtimes(A, B.T)``.
    """
    n = A.size1()
    rows = [[None] * n for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            rows[i][j] = rows[j][i] = ca.dot(A[i, :], B[j, :])
    return ca.vertcat(*[ca.horzcat(*r) for r in rows])


def _spd_solve(M: ca.SX, r: ca.SX) -> ca.SX:
    """Solve M y = r for a symmetric positive definite SX matrix M by an explicit Cholesky.

    Only the lower triangle of M is read.  The factorisation is written out element by element
    (about n³/6 + n² operations, n = 10: a few hundred), which CasADi's SX keeps much smaller
    than its generic symbolic ``solve`` (a symbolic QR).

    Parameters
    ----------
    M : casadi.SX, shape (n, n)
    r : casadi.SX, shape (n, 1)

    Returns
    -------
    casadi.SX, shape (n, 1)
    """
    n = M.size1()
    L = [[ca.SX(0)] * n for _ in range(n)]
    for j in range(n):
        d = M[j, j]
        for k in range(j):
            d = d - L[j][k] * L[j][k]
        L[j][j] = ca.sqrt(d)
        for i in range(j + 1, n):
            s = M[i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            L[i][j] = s / L[j][j]
    y = [ca.SX(0)] * n
    for i in range(n):
        s = r[i]
        for k in range(i):
            s = s - L[i][k] * y[k]
        y[i] = s / L[i][i]
    z = [ca.SX(0)] * n
    for i in reversed(range(n)):
        s = y[i]
        for k in range(i + 1, n):
            s = s - L[k][i] * z[k]
        z[i] = s / L[i][i]
    return ca.vertcat(*z)


class OnlineADP:
    """Online single-critic ADP for a :class:`ControlAffineSystem`.

    Parameters
    ----------
    system : ControlAffineSystem
        Dynamics ẋ = f(x, w) + g(x, w) u with n states, m inputs, k exogenous signals.
    basis : CriticBasis
        Critic basis Φ with ``basis.n == system.n`` (its symbol is substituted by ``system.x``).
    settings : ADPSettings
        Q (n×n), R (m×m), gains and options.

    Attributes (casadi.Function, ``wn`` = ``system.w_name``)
    ----------
    policy : ``(x, W, wn) -> u_r``                       policy (19), shape (m, 1)
    critic_value : ``(x, W) -> V``                        V̂ = WᵀΦ(x)
    weight_rate : ``(x, W, wn) -> W_dot``                 update law (18) (+ enabled options,
                                                          extrapolation included)
    hjb_residual : ``(x, W, wn) -> hjb_residual``         (∂V̂/∂x)ᵀ(f + g u_r) + xᵀQx + u_rᵀRu_r
    bellman_error : ``(x, W, wn) -> (sigma, delta)``      σ̂ (N×1) and δ = σ̂ᵀW + r at x
    trajectory_information : ``(x, W, wn) -> info``       σ̂σ̂ᵀ/(1 + σ̂ᵀσ̂)² (N×N)
    extrapolation_rate : ``(x, W, wn) -> W_dot_ext``      extrapolation term alone (None if off)
    extrapolation_information : ``(x, W, wn) -> info``    Σ_i ω_iω_iᵀ/ρ_i² (N×N; None if off)
    probe : ``(t) -> u_probe``                            probing signal (zero when disabled)
    closed_loop : ``(x, W, wn, t) -> (x_dot, W_dot, u)``  rhs with u = u_r + probe(t)
    rk4_step : ``(x, W, wn, t, dt) -> (x_next, W_next, u)`` one RK4 step (u at step start)

    Other attributes: ``extrapolation_points`` (numpy array (P_fixed, n), the fixed
    extrapolation states, (0, n) if off), ``extrapolation_offsets`` ((M, n)),
    :attr:`law_markdown`.
    """

    def __init__(self, *, system: ControlAffineSystem, basis: CriticBasis, settings: ADPSettings):
        if not isinstance(system, ControlAffineSystem):
            raise WMRTypeError(f"system: expected ControlAffineSystem, found {type(system).__name__}")
        if not isinstance(basis, CriticBasis):
            raise WMRTypeError(f"basis: expected CriticBasis, found {type(basis).__name__}")
        if not isinstance(settings, ADPSettings):
            raise WMRTypeError(f"settings: expected ADPSettings, found {type(settings).__name__}")
        n, m = system.n, system.m
        if basis.n != n:
            raise ShapeError(f"basis: expected a basis of an {n}-vector, found n = {basis.n}")
        if settings.Q.shape != (n, n):
            raise ShapeError(f"Q: expected shape ({n}, {n}), found {settings.Q.shape}")
        if settings.R.shape != (m, m):
            raise ShapeError(f"R: expected shape ({m}, {m}), found {settings.R.shape}")
        self.system, self.basis, self.settings = system, basis, settings
        self.n, self.m, self.k, self.N = n, m, system.k, basis.size
        s = settings
        ext = s.extrapolation
        x, w, f, g = system.x, system.w, system.f, system.g
        wn = system.w_name
        W = ca.SX.sym("W", self.N)
        t = ca.SX.sym("t")
        dt = ca.SX.sym("dt")
        Q, R = ca.DM(s.Q), ca.DM(s.R)
        Rinv = ca.DM(np.linalg.inv(s.R))
        phi = basis.function(x)                      # (N, 1)
        Phi_x = ca.jacobian(phi, x)                   # (N, n)
        u_r = -0.5 * ca.mtimes([Rinv, g.T, Phi_x.T, W])
        xdot_nom = f + ca.mtimes(g, u_r)
        cost = ca.bilin(Q, x, x) + ca.bilin(R, u_r, u_r)
        # σ̂ and δ with the drift as an input F (the extrapolation passes a folded f(x_i, w))
        F = ca.SX.sym("f", n)
        sigma_F = ca.mtimes(Phi_x, F + ca.mtimes(g, u_r))
        delta_F = ca.dot(sigma_F, W) + cost
        self._bellman_error_f = ca.Function("bellman_error_f", [x, W, w, F], [sigma_F, delta_F],
                                            ["x", "W", wn, "f"], ["sigma", "delta"])
        sigma, e_bellman = ca.substitute([sigma_F, delta_F], [F], [f])
        term1 = -s.alpha1 * sigma / (ca.dot(sigma, sigma) + 1) ** 2 * e_bellman
        term2 = 0.5 * s.alpha2 * ca.mtimes([Phi_x, g, Rinv, g.T, x])
        if s.stabilizing_switch:
            Ls_dot = ca.dot(x, xdot_nom)
            term2 = ca.if_else(Ls_dot > 0, term2, ca.SX.zeros(self.N))
        self.bellman_error = ca.Function("bellman_error", [x, W, w], [sigma, e_bellman],
                                         ["x", "W", wn], ["sigma", "delta"])
        info_traj = ca.mtimes(sigma, sigma.T) / (1 + ca.dot(sigma, sigma)) ** 2
        self.trajectory_information = ca.Function("trajectory_information", [x, W, w],
                                                  [info_traj], ["x", "W", wn], ["info"])
        self.extrapolation_points = self.extrapolation_offsets = np.zeros((0, n))
        self.extrapolation_points.setflags(write=False)
        self.extrapolation_rate = None
        self.extrapolation_information = None
        if ext is None:
            W_dot = term1 + term2
        else:
            W_ext, info_ext = self._extrapolation_terms(ext, x, W, w)
            self.extrapolation_rate = ca.Function("extrapolation_rate", [x, W, w], [W_ext],
                                                  ["x", "W", wn], ["W_dot_ext"])
            self.extrapolation_information = ca.Function(
                "extrapolation_information", [x, W, w], [info_ext], ["x", "W", wn], ["info"])
            W_dot = term1 + term2 + W_ext if ext.trajectory_term else W_ext
        if s.weight_bound is not None:
            b = s.weight_bound
            out = ca.logic_or(ca.logic_and(W >= b, W_dot > 0), ca.logic_and(W <= -b, W_dot < 0))
            W_dot = ca.if_else(out, ca.SX.zeros(self.N), W_dot)   # elementwise for SX
        # Probing signal.
        if s.probing:
            chans = []
            for i in range(m):
                e = ca.SX(0)
                for j, om in enumerate(s.probe_frequencies):
                    e = e + ca.sin(om * t + GOLDEN_ANGLE * (i + 1) * (j + 1))
                chans.append(e)
            probe = ca.if_else(t < s.probe_t_end, s.probe_amplitude * ca.vertcat(*chans),
                               ca.SX.zeros(m))
        else:
            probe = ca.SX.zeros(m) + 0 * t
        u = u_r + probe
        x_dot = f + ca.mtimes(g, u)
        hjb = ca.dot(ca.mtimes(Phi_x.T, W), xdot_nom) + cost

        self.policy = ca.Function("policy", [x, W, w], [u_r], ["x", "W", wn], ["u_r"])
        self.critic_value = ca.Function("critic_value", [x, W], [ca.dot(W, phi)], ["x", "W"], ["V"])
        self.weight_rate = ca.Function("weight_rate", [x, W, w], [W_dot], ["x", "W", wn], ["W_dot"])
        self.hjb_residual = ca.Function("hjb_residual", [x, W, w], [hjb], ["x", "W", wn],
                                        ["hjb_residual"])
        self.probe = ca.Function("probe", [t], [probe], ["t"], ["u_probe"])
        self.closed_loop = ca.Function("closed_loop", [x, W, w, t], [x_dot, W_dot, u],
                                       ["x", "W", wn, "t"], ["x_dot", "W_dot", "u"])
        # RK4 step (w held constant over the step).
        F = self.closed_loop
        k1x, k1w, u0 = F(x, W, w, t)
        k2x, k2w, _ = F(x + dt / 2 * k1x, W + dt / 2 * k1w, w, t + dt / 2)
        k3x, k3w, _ = F(x + dt / 2 * k2x, W + dt / 2 * k2w, w, t + dt / 2)
        k4x, k4w, _ = F(x + dt * k3x, W + dt * k3w, w, t + dt)
        x_next = x + dt / 6 * (k1x + 2 * k2x + 2 * k3x + k4x)
        W_next = W + dt / 6 * (k1w + 2 * k2w + 2 * k3w + k4w)
        if s.weight_bound is not None:
            W_next = ca.fmin(ca.fmax(W_next, -s.weight_bound), s.weight_bound)
        self.rk4_step = ca.Function("rk4_step", [x, W, w, t, dt], [x_next, W_next, u0],
                                    ["x", "W", wn, "t", "dt"], ["x_next", "W_next", "u"])
        self._loops: dict[int, ca.Function] = {}

    def _extrapolation_terms(self, ext: ExtrapolationSettings, x, W, w):
        """Extrapolation term Ẇ_ext (N×1) and Σ_i ω_iω_iᵀ/ρ_i² (N×N) as SX of (x, W, w).

        At a fixed point x_i the drift f(x_i, w) is a function of w alone; where it is affine
        in w (its Jacobian does not depend on w: the WMR model), it enters as
        f(x_i, 0) + ∂f/∂w(x_i)·w with both coefficients evaluated once, instead of the
        model's expression with every constant of x_i left in it (the same values to rounding,
        about a quarter fewer operations in the step and two thirds fewer divisions).  Only the
        lower triangle of the symmetric S is formed (all that the Cholesky solve reads).
        """
        n, N = self.n, self.N
        fixed = ext.fixed_points(n)
        offsets = ext.moving_offsets(n)
        fixed.setflags(write=False)
        offsets.setflags(write=False)
        self.extrapolation_points, self.extrapolation_offsets = fixed, offsets
        omegas, deltas = [], []
        at_point = self._bellman_error_at_point()
        for xi in fixed:                        # symbolic, once at construction
            om_i, de_i = at_point(xi, W, w)
            omegas.append(om_i)
            deltas.append(de_i)
        for o in offsets:
            om_i, de_i = self.bellman_error(x + ca.DM(o), W, w)
            omegas.append(om_i)
            deltas.append(de_i)
        Om = ca.hcat(omegas)                                        # (N, P)
        De = ca.hcat(deltas)                                        # (1, P)
        P = Om.size2()
        rho = 1 + ext.normalization * ca.sum1(Om * Om)              # (1, P)
        info = ca.mtimes(Om / ca.repmat(rho ** 2, N, 1), Om.T)
        if ext.gain == "gauss_newton":
            Om_w = Om / ca.repmat(rho, N, 1)
            S = _lower_gram(Om_w, Om)
            b = ca.mtimes(Om_w, De.T)
            eps_s = ext.regularization * ca.fmax(ca.trace(S) / N, _TINY)
            W_ext = -ext.rate * _spd_solve(S + eps_s * ca.SX.eye(N), b)
        else:
            W_ext = -(ext.rate / P) * ca.mtimes(Om, (De / rho ** 2).T)
        return W_ext, info

    def _bellman_error_at_point(self):
        """``(x_i, W, w) -> (ω_i, δ_i)`` at a numeric state x_i (numpy, shape (n,)): the Bellman
        error of :attr:`bellman_error` with f(x_i, w) folded to its affine form in w where it
        is affine (see :meth:`_extrapolation_terms`)."""
        sysm = self.system
        w = sysm.w
        with_f = self._bellman_error_f
        drift = ca.Function("drift", [sysm.x, w], [sysm.f, ca.jacobian(sysm.f, w)])
        w0 = ca.DM.zeros(w.sparsity())

        def at_point(xi, W_, w_):               # w_: a symbol of w's shape
            xi = ca.DM(xi)
            f_i, J_i = drift(xi, w_)
            if not ca.depends_on(J_i, w_):
                f0, J0 = drift(xi, w0)
                f_i = ca.DM(f0) + ca.mtimes(ca.DM(J0), w_)
            return with_f(xi, W_, w_, f_i)

        return at_point

    @property
    def law_markdown(self) -> str:
        """Short Markdown description (LaTeX in ``$$``) of the active critic update law."""
        s, ext = self.settings, self.settings.extrapolation
        lines = []
        traj = ext is None or ext.trajectory_term
        sw = (r" \cdot \mathbb{1}[x^\top(f + g u_r) > 0]" if s.stabilizing_switch else "")
        eq18 = (r"-\alpha_1 \frac{\hat\sigma}{(\hat\sigma^\top\hat\sigma + 1)^2}"
                r"\left(\hat\sigma^\top W + x^\top Q x + u_r^\top R u_r\right)"
                r" + \tfrac12 \alpha_2 \Phi_x g R^{-1} g^\top x" + sw)
        pol = (r"u_r = -\tfrac12 R^{-1} g^\top \Phi_x^\top W, \qquad "
               r"\hat\sigma = \Phi_x \left(f(x, w) + g(x, w) u_r\right)")
        if ext is None:
            lines.append(f"Critic update: the paper's law (18), α1 = {s.alpha1:g}, "
                         f"α2 = {s.alpha2:g}{' (stabilizing switch on)' if sw else ''}:")
            lines += ["", f"$$\\dot W = {eq18}, \\qquad {pol}$$"]
        else:
            P = self.extrapolation_points.shape[0] + self.extrapolation_offsets.shape[0]
            head = ("law (18) along the trajectory (α1 = {:g}, α2 = {:g}) plus ".format(
                s.alpha1, s.alpha2) if traj else "")
            lines.append(f"Critic update: {head}model-based Bellman-error extrapolation over "
                         f"P = {P} states ({ext.describe()}), evaluated with the model's f, g "
                         f"and the current policy (19), no probing:")
            pts = (r"\omega_i = \Phi_x(x_i)\left(f(x_i, w) + g(x_i, w) u_i\right), \quad "
                   r"u_i = -\tfrac12 R^{-1} g(x_i, w)^\top \Phi_x(x_i)^\top W, \quad "
                   r"\delta_i = \omega_i^\top W + x_i^\top Q x_i + u_i^\top R u_i, \quad "
                   r"\rho_i = 1 + \nu\, \omega_i^\top \omega_i")
            lines += ["", f"$${pts}$$", ""]
            if ext.gain == "gauss_newton":
                lines.append(f"Normalised Gauss–Newton gain, α = {ext.rate:g} 1/s, "
                             f"ν = {ext.normalization:g}, ε = {ext.regularization:g} "
                             f"(no extra state):")
                law = (r"\dot W_{ext} = -\alpha \left(S + \varepsilon_S I\right)^{-1} "
                       r"\sum_i \frac{\omega_i \delta_i}{\rho_i}, \quad "
                       r"S = \sum_i \frac{\omega_i \omega_i^\top}{\rho_i}, \quad "
                       r"\varepsilon_S = \varepsilon \frac{\operatorname{tr} S}{N}")
            else:
                lines.append(f"Normalised gradient gain, α = {ext.rate:g} 1/s, "
                             f"ν = {ext.normalization:g}:")
                law = (r"\dot W_{ext} = -\frac{\alpha}{P} \sum_i "
                       r"\frac{\omega_i \delta_i}{\rho_i^2}")
            lines += ["", f"$${law}$$", ""]
            if traj:
                lines += [f"$$\\dot W = {eq18} + \\dot W_{{ext}}, \\qquad {pol}$$"]
            else:
                lines += [r"$$\dot W = \dot W_{ext}, \qquad "
                          r"u_r = -\tfrac12 R^{-1} g^\top \Phi_x^\top W$$"]
        if s.weight_bound is not None:
            lines += ["", f"Weights projected onto |W_j| ≤ {s.weight_bound:g}."]
        if s.probing:
            lines += ["", f"Probing: amplitude {s.probe_amplitude:g}, "
                      f"{len(s.probe_frequencies)} frequencies, until t = {s.probe_t_end:g} s "
                      f"(applied input only)."]
        return "\n".join(lines) + "\n"

    def horizon_function(self, steps: int) -> ca.Function:
        """RK4 step folded ``steps`` times with ``mapaccum``.

        Returns
        -------
        casadi.Function
            ``(x, W, wn, t, dt) -> (x_next, W_next, u)`` where x (n×1) and W (N×1) are the
            initial values, ``wn`` is (k×steps) (one column per step, or k×1 broadcast),
            ``t`` is (1×steps) step start times and ``dt`` (1×1) the step [s]; outputs are the
            states after each step (n×steps, N×steps) and the input at each step start (m×steps).
        """
        steps = check_real(steps, "steps", positive=True, integer=True)
        if steps not in self._loops:
            self._loops[steps] = self.rk4_step.mapaccum("adp_horizon", steps, 2)
        return self._loops[steps]

    def simulate(self, *, x0, W0, t_final: float, dt: float, w=None) -> ADPSimulation:
        """Simulate the closed loop (x, W) with fixed-step RK4 (time loop inside CasADi).

        Parameters
        ----------
        x0 : array_like, shape (n,)
            Initial state.
        W0 : array_like, shape (N,)
            Initial critic weights.
        t_final : float
            Final time [s] (> 0, an integer multiple of ``dt`` up to 1e-6 relative).
        dt : float
            Step [s] (> 0).
        w : array_like, shape (k,) or (steps, k), optional
            Exogenous signal, constant or one row per step (zero-order hold); default zeros.

        Returns
        -------
        ADPSimulation
            Samples at ``t = 0, dt, ..., t_final``.  If a value turns non-finite, ``status`` is
            ``"non_finite_state"``, ``failure`` holds a :class:`NumericalFailure` and the arrays
            stop at the last finite sample.  Otherwise, if max|x_j| or max|W_j| exceeds
            ``settings.divergence_bound``, ``status`` is ``"diverged"``, ``failure`` gives the
            time and the state of the first sample outside the bound, and the arrays stop there.

        Raises
        ------
        NumericalFailure
            ``"non_finite_input"`` if the input is already non-finite at t = 0 (nothing finite
            to return).
        ParameterError
            If ``x0`` or ``W0`` is already outside ``settings.divergence_bound``.
        """
        x0 = as_array(x0, "x0", (self.n,))
        W0 = as_array(W0, "W0", (self.N,))
        bound = self.settings.divergence_bound
        for nm, val in (("x0", x0), ("W0", W0)):
            if np.abs(val).max() > bound:
                raise ParameterError(f"{nm}: expected max |{nm}_j| <= divergence_bound = "
                                     f"{bound:g}, found {np.abs(val).max():g}")
        t_final = check_real(t_final, "t_final", positive=True)
        dt = check_real(dt, "dt", positive=True)
        steps = int(round(t_final / dt))
        if steps < 1 or abs(steps * dt - t_final) > 1e-6 * t_final:
            raise ParameterError(f"t_final: expected an integer multiple of dt = {dt:g}, "
                                 f"found {t_final:g}")
        if w is None:
            wv = np.zeros((self.k, 1))
        else:
            wa = np.asarray(w, dtype=float)
            if wa.ndim == 2 and wa.shape[0] == steps and not (wa.shape == (1, self.k) and steps != 1):
                wv = as_array(wa, self.system.w_name, (steps, self.k)).T
            else:
                wv = as_array(wa, self.system.w_name, (self.k,)).reshape(self.k, 1)
        tk = (np.arange(steps) * dt).reshape(1, steps)
        res = self.horizon_function(steps)(x0, W0, wv, tk, dt)
        xs = np.vstack([x0, np.array(res[0]).T])
        Ws = np.vstack([W0, np.array(res[1]).T])
        u_steps = np.array(res[2]).T
        w_last = wv[:, -1]
        u_last = np.array(self.closed_loop(xs[-1], Ws[-1], w_last, steps * dt)[2]).reshape(1, -1)
        us = np.vstack([u_steps, u_last])
        t = np.arange(steps + 1) * dt
        good = np.all(np.isfinite(xs), axis=1) & np.all(np.isfinite(Ws), axis=1) & np.all(
            np.isfinite(us), axis=1)
        with np.errstate(invalid="ignore"):
            inside = (good & (np.abs(xs).max(axis=1) <= bound)
                      & (np.abs(Ws).max(axis=1) <= bound))
        if inside.all():
            return ADPSimulation(t=t, x=xs, W=Ws, u=us)
        kout = int(np.argmin(inside))
        if not good.all():
            kbad = int(np.argmin(good))
            if kbad == 0:
                # x0, W0 are finite, so only the input at t = 0 can be non-finite.
                raise NumericalFailure("non_finite_input", "the policy is non-finite at the "
                                       "initial state", time=0.0, where="adp.simulate", state=x0)
            msg = "state, weights or input turned non-finite"
            if kout < kbad:
                msg += (f" (max |x_j|, |W_j| exceeded divergence_bound = {bound:g} first at "
                        f"t = {t[kout]:.6g} s)")
            failure = NumericalFailure("non_finite_state", msg, time=float(t[kbad]),
                                       where="adp.simulate", state=xs[kbad - 1])
            return ADPSimulation(t=t[:kbad], x=xs[:kbad], W=Ws[:kbad], u=us[:kbad],
                                 status="non_finite_state", failure=failure)
        xmax, wmax = float(np.abs(xs[kout]).max()), float(np.abs(Ws[kout]).max())
        failure = NumericalFailure(
            "diverged", f"max |x_j|, |W_j| expected <= divergence_bound = {bound:g}, found "
            f"max |x_j| = {xmax:.3g}, max |W_j| = {wmax:.3g}", time=float(t[kout]),
            where="adp.simulate", state=xs[kout])
        k1 = kout + 1
        return ADPSimulation(t=t[:k1], x=xs[:k1], W=Ws[:k1], u=us[:k1], status="diverged",
                             failure=failure)


@dataclass(frozen=True, kw_only=True, eq=False)
class ExcitationDiagnostics:
    """Excitation diagnostics of one ADP run (from :func:`excitation_diagnostics`).

    Attributes
    ----------
    t : numpy.ndarray, shape (K,)
        Sample times [s].
    trajectory_min_eig : numpy.ndarray, shape (K,)
        λ_min of the information matrix along the trajectory,
        I(t) = ∫₀ᵗ σ̂σ̂ᵀ/(1 + σ̂ᵀσ̂)² dτ (σ̂ of (18) at the samples, trapezoidal rule) [units of
        σ̂² · s]; 0 at t = 0.  It stops growing when the run stops exciting the critic.
    extrapolation_min_eig : numpy.ndarray, shape (K,) or None
        λ_min of Σ_i ω_iω_iᵀ/ρ_i² over the extrapolation states at each sample (the rank
        condition of the extrapolated law); None when extrapolation is off.
    weight_error : numpy.ndarray, shape (K,) or None
        ‖W(t) − W_ref‖₂ / ‖W_ref‖₂; None without ``W_ref``.

    Both information matrices are positive semidefinite by construction; eigenvalues below 0 from
    rounding are reported as 0.
    """

    t: np.ndarray
    trajectory_min_eig: np.ndarray
    extrapolation_min_eig: np.ndarray | None = None
    weight_error: np.ndarray | None = None

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays that are present, by attribute name (for NPZ/JSON files)."""
        out = {"t": self.t, "trajectory_min_eig": self.trajectory_min_eig}
        for nm in ("extrapolation_min_eig", "weight_error"):
            if getattr(self, nm) is not None:
                out[nm] = getattr(self, nm)
        return out


def _mapped_matrices(fn: ca.Function, X, Wt, wv) -> np.ndarray:
    """Evaluate an ``(x, W, w) -> (N×N)`` Function on K samples at once: (K, N, N)."""
    K = X.shape[1]
    out = np.array(fn.map(K)(X, Wt, wv))             # (N, N·K), sample j in columns jN..jN+N-1
    N = out.shape[0]
    return out.reshape(N, K, N).transpose(1, 0, 2)


def excitation_diagnostics(adp: OnlineADP, *, t, x, W, w=None, W_ref=None) -> ExcitationDiagnostics:
    """Excitation diagnostics of a saved ADP trajectory (post hoc; no extra ODE state).

    Parameters
    ----------
    adp : OnlineADP
        The engine of the run (its σ̂ and extrapolation states are used).
    t : array_like, shape (K,)
        Sample times [s], non-decreasing, K >= 1.
    x : array_like, shape (K, n)
        State samples.
    W : array_like, shape (K, N)
        Critic weight samples.
    w : array_like, shape (k,) or (K, k), optional
        Exogenous signal at the samples (constant or one row per sample); default zeros.
    W_ref : array_like, shape (N,), optional
        Reference weights (e.g. the exact or LQR weights), not all zero.

    Returns
    -------
    ExcitationDiagnostics

    Notes
    -----
    All samples are evaluated at once by ``Function.map`` (no Python loop over samples), and the
    eigenvalues by one batched ``numpy.linalg.eigvalsh``.
    """
    if not isinstance(adp, OnlineADP):
        raise WMRTypeError(f"adp: expected OnlineADP, found {type(adp).__name__}")
    t = as_array(t, "t", (-1,))
    K = t.size
    if K < 1:
        raise ShapeError("t: expected shape (K,) with K >= 1, found (0,)")
    if np.any(np.diff(t) < 0):
        raise WMRInputError("t: expected non-decreasing sample times, found a decrease")
    x = as_array(x, "x", (K, adp.n)) if adp.n > 1 or np.ndim(x) == 2 else as_array(
        x, "x", (K,)).reshape(K, 1)
    W = as_array(W, "W", (K, adp.N)) if adp.N > 1 or np.ndim(W) == 2 else as_array(
        W, "W", (K,)).reshape(K, 1)
    wn = adp.system.w_name
    if w is None:
        wv = np.zeros((adp.k, K))
    else:
        wa = np.asarray(w, dtype=float)
        if wa.ndim == 2 and wa.shape[0] == K and not (wa.shape == (1, adp.k) and K != 1):
            wv = as_array(wa, wn, (K, adp.k)).T
        else:
            wv = np.repeat(as_array(wa, wn, (adp.k,)).reshape(adp.k, 1), K, axis=1)
    X, Wt = x.T, W.T
    M = _mapped_matrices(adp.trajectory_information, X, Wt, wv)
    dts = np.diff(t)[:, None, None]
    info = np.concatenate([np.zeros((1,) + M.shape[1:]),
                           np.cumsum(0.5 * (M[1:] + M[:-1]) * dts, axis=0)], axis=0)
    lam_traj = np.maximum(np.linalg.eigvalsh(info)[:, 0], 0.0)
    lam_ext = None
    if adp.extrapolation_information is not None:
        Me = _mapped_matrices(adp.extrapolation_information, X, Wt, wv)
        lam_ext = np.maximum(np.linalg.eigvalsh(Me)[:, 0], 0.0)
    err = None
    if W_ref is not None:
        W_ref = as_array(W_ref, "W_ref", (adp.N,))
        nref = float(np.linalg.norm(W_ref))
        if nref == 0.0:
            raise WMRInputError("W_ref: expected a non-zero reference (relative error), found "
                                "all zeros")
        err = np.linalg.norm(W - W_ref, axis=1) / nref
    for nm, arr in (("trajectory_min_eig", lam_traj), ("extrapolation_min_eig", lam_ext)):
        if arr is not None and not np.all(np.isfinite(arr)):
            raise NumericalFailure("non_finite_diagnostic", f"{nm} is not finite",
                                   where="adp.excitation_diagnostics")
    for arr in (t, lam_traj, lam_ext, err):
        if arr is not None:
            arr.setflags(write=False)
    return ExcitationDiagnostics(t=t, trajectory_min_eig=lam_traj, extrapolation_min_eig=lam_ext,
                                 weight_error=err)
