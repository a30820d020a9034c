"""Bellman-error extrapolation of the critic update of the online ADP engine (option).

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
ω_i is the Jacobian of the residual δ_i.  Three gain laws:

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

* ``"nlms"``, the normalised least-mean-squares step (the Gauss–Newton step with S replaced by
  its trace, i.e. by tr(S)·I; Kaczmarz's block step), as cheap as ``"gradient"`` (no N×N
  matrix, no solve):

      Ẇ_ext = −α b / max(tr S, 2.2e-308),   tr S = Σ_i ω_iᵀω_i / ρ_i,   b as above.

  Linearised, Ẇ_ext = −α (S / tr S)(W − W*): the rates α λ_j(S)/tr S lie in (0, α] whatever
  the scale of the x_i (no |x|⁴ stall of the fastest direction, unlike ``"gradient"``), the
  slow directions converge at α λ_j/tr S, and an explicit Euler step of length h of the law is
  stable for α h < 2 (λ_max(S) <= tr S), which a critic updated at a lower rate than the
  control sample needs (:attr:`~wmr_symbolic.engines.adp.OnlineADP.critic_step`).  The floor
  only avoids 0/0 when every ω_i is 0 (then b = 0 and the step is 0).

The full law is Ẇ = [(18) if ``trajectory_term``] + Ẇ_ext, then the weight-bound projection
(if any).  Its rank condition is checkable: with the points in general position
λ_min(Σ_i ω_i ω_iᵀ/ρ_i²) > 0 (see :func:`wmr_symbolic.engines.excitation.excitation_diagnostics`).

The settings are :class:`ExtrapolationSettings` (``ADPSettings(extrapolation=...)``);
:func:`extrapolation_terms` builds Ẇ_ext and the information matrix as SX expressions for
:class:`wmr_symbolic.engines.adp.OnlineADP`.  :func:`looped_extrapolation_rate` is the same
Ẇ_ext as an MX function whose generated C loops over the points instead of unrolling them.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from wmr_symbolic.core.checks import as_array, check_real
from wmr_symbolic.core.errors import ParameterError, ShapeError, WMRTypeError

__all__ = ["ExtrapolationSettings", "extrapolation_terms", "bellman_error_at_point",
           "looped_extrapolation_rate", "REGULARIZATION_FLOORS"]

_TINY = float(np.finfo(float).tiny)
#: The floor of the scale of ε_S per floating-point precision: in double the smallest normal
#: double (the graph's constant); in single precision, where that constant is 0, 2**-86, so
#: that ε·floor stays a normal float for every ε >= 1e-12 (FLT_MIN itself would make ε_S
#: subnormal, flushed to 0 by an FPU in flush-to-zero mode, and the Cholesky factor of 0·I
#: divides 0 by 0).  The single-precision C export writes the second value in place of the
#: first (:func:`wmr_symbolic.engines.cfloat.single_precision_text`, ``floors``).
REGULARIZATION_FLOORS = {"double": _TINY, "single": 2.0 ** -86}


def _point_array(value, name: str) -> np.ndarray:
    """(P, n) float array of points or offsets, read-only (n is checked against the system)."""
    arr = as_array(value, name, (-1, -1))
    if arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ShapeError(f"{name}: expected shape (P, n) with P >= 1 and n >= 1, found {arr.shape}")
    arr = arr.copy()
    arr.setflags(write=False)
    return arr


_REGIONS = ("box", "ball")
_GAINS = ("gauss_newton", "gradient", "nlms")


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
    gain : {"gauss_newton", "gradient", "nlms"}
        Gain law.  Default ``"gauss_newton"`` (the rate does not vanish near the origin; an
        N×N Cholesky per evaluation).  ``"nlms"`` costs what ``"gradient"`` costs and its
        fastest direction converges at α whatever the scale of the points.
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
        weights, the α2 term only while x ≠ 0); set ``alpha2 = 0`` in
        :class:`~wmr_symbolic.engines.adp_settings.ADPSettings` to keep the α1 term only.  The
        weight bound of ``ADPSettings`` acts on the sum.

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
        """One line naming the extrapolation set (reports,
        :attr:`~wmr_symbolic.engines.adp.OnlineADP.law_markdown`)."""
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


def extrapolation_terms(ext: ExtrapolationSettings, *, system, bellman_error: ca.Function,
                        bellman_error_f: ca.Function, x, W, w):
    """Extrapolation term Ẇ_ext (N×1) and Σ_i ω_iω_iᵀ/ρ_i² (N×N) as SX of (x, W, w).

    At a fixed point x_i the drift f(x_i, w) is a function of w alone; where it is affine
    in w (its Jacobian does not depend on w: the WMR model), it enters as
    f(x_i, 0) + ∂f/∂w(x_i)·w with both coefficients evaluated once, instead of the
    model's expression with every constant of x_i left in it (the same values to rounding,
    about a quarter fewer operations in the step and two thirds fewer divisions).  Only the
    lower triangle of the symmetric S is formed (all that the Cholesky solve reads).

    Parameters
    ----------
    ext : ExtrapolationSettings
    system : wmr_symbolic.engines.control_affine.ControlAffineSystem
    bellman_error : casadi.Function
        ``(x, W, w) -> (sigma, delta)`` of the engine
        (:attr:`~wmr_symbolic.engines.adp.OnlineADP.bellman_error`).
    bellman_error_f : casadi.Function
        ``(x, W, w, f) -> (sigma, delta)``: the same with the drift as an input.
    x, W, w : casadi.SX
        The engine's symbols of the state, the weights and the exogenous signal.

    Returns
    -------
    (casadi.SX, casadi.SX, numpy.ndarray, numpy.ndarray)
        Ẇ_ext, the information matrix, the fixed extrapolation states (P_fixed, n) and the
        offsets of the state-following set (M, n) (both read-only).
    """
    n, N = system.n, W.size1()
    fixed = ext.fixed_points(n)
    offsets = ext.moving_offsets(n)
    fixed.setflags(write=False)
    offsets.setflags(write=False)
    omegas, deltas = [], []
    at_point = bellman_error_at_point(system, bellman_error_f)
    for xi in fixed:                        # symbolic, once at construction
        om_i, de_i = at_point(xi, W, w)
        omegas.append(om_i)
        deltas.append(de_i)
    for o in offsets:
        om_i, de_i = bellman_error(x + ca.DM(o), W, w)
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
    elif ext.gain == "nlms":
        b = ca.mtimes(Om / ca.repmat(rho, N, 1), De.T)
        trace = ca.sum2(ca.sum1(Om * Om) / rho)
        W_ext = -ext.rate * b / ca.fmax(trace, _TINY)
    else:
        W_ext = -(ext.rate / P) * ca.mtimes(Om, (De / rho ** 2).T)
    return W_ext, info, fixed, offsets


def bellman_error_at_point(system, bellman_error_f: ca.Function):
    """``(x_i, W, w) -> (ω_i, δ_i)`` at a numeric state x_i (numpy, shape (n,)).

    The Bellman error of ``bellman_error_f`` (the drift as an input) with f(x_i, w) folded to
    its affine form in w where it is affine (see :func:`extrapolation_terms`).
    """
    w = system.w
    drift = ca.Function("drift", [system.x, w], [system.f, ca.jacobian(system.f, w)])
    w0 = ca.DM.zeros(w.sparsity())

    def at_point(xi, W_, w_):               # w_: a symbol of w's shape
        xi = ca.DM(xi)
        f_i, J_i = drift(xi, w_)
        if not ca.depends_on(J_i, w_):
            f0, J0 = drift(xi, w0)
            f_i = ca.DM(f0) + ca.mtimes(ca.DM(J0), w_)
        return bellman_error_f(xi, W_, w_, f_i)

    return at_point


def _reduced_map(point: ca.Function, P: int) -> ca.Function:
    """``point`` summed over P columns of its first input, CasADi's ``MapSum`` itself.

    ``Function.map(P, reduce_in, reduce_out)`` (the bool form) is a ``MapSum``: a serial loop
    that adds each call's outputs into the result (no copy of the non-repeated inputs, no
    per-point outputs kept), inside an MX wrapper whose work vector also holds a copy of the
    mapped input (P × its size, unused by the generated C, but part of the ``w`` a C caller
    allocates).  The ``MapSum`` it calls is returned, so that a graph calls it directly.
    """
    wrapped = point.map(P, [False] + [True] * (point.n_in() - 1), [True] * point.n_out())
    called = [wrapped.get_function(nm) for nm in wrapped.get_function()]
    if len(called) != 1 or called[0].class_name() != "MapSum":
        raise WMRTypeError(f"{point.name()}.map: expected CasADi's MapSum inside the reduced "
                           f"map, found {[f.class_name() for f in called]}")
    return called[0]


def looped_extrapolation_rate(ext: ExtrapolationSettings, *, system,
                              bellman_error_f: ca.Function, name: str = "extrapolation_rate",
                              transform=None):
    """Ẇ_ext of :func:`extrapolation_terms` as an MX function with loops instead of unrolling.

    The same law for a fixed point set, in a form whose generated C has one body for a point
    and a loop over the points instead of P unrolled copies, and a factorisation with loops
    instead of an unrolled Cholesky (for the C export of a microcontroller: the SX form of the
    24 points of the ``learned`` preset is tens of kB of code; the in-memory closed loop keeps
    the SX form, the faster of the two there):

    * per point, one SX function of ``(d_i, W, w)``, where ``d_i`` is x_i and the parts of the
      point's graph that depend on x_i alone (``casadi.extract_parametric`` of the graph at a
      symbolic x_i, with the drift folded to its affine form in w as in
      :func:`bellman_error_at_point`), evaluated once per point: the numbers the SX form has as
      constants.  Gauss–Newton: ``(ω_i, ω_i/ρ_i, ω_i δ_i/ρ_i, ω_iᵀω_i/ρ_i)`` and, in an MX
      function around it, the outer product ``ω_i (ω_i/ρ_i)ᵀ`` by a looped matrix product
      (``casadi_mtimes``), not N(N+1)/2 unrolled products; nlms ``(ω_i δ_i/ρ_i, ω_iᵀω_i/ρ_i)``;
      gradient ``ω_i δ_i/ρ_i²``;
    * the sums over the points by CasADi's ``MapSum`` (:func:`_reduced_map`: one loop that adds
      each point's contribution to the sums, the data ``d_i`` a constant matrix n_d × P): a
      work vector of a few hundred entries, not one copy of ``W`` and one contribution per
      point;
    * Gauss–Newton: ``ε_S`` as in :func:`extrapolation_terms` from the summed traces (the
      trace of S), the shift ``ε_S I`` as a dense constant (a loop, no densification), and the
      solve of ``(S + ε_S I) y = b`` by CasADi's sparse LDLᵀ (``casadi.solve(..., "ldl")``, no
      pivoting: S + ε_S I is positive definite; loops in C) instead of the unrolled Cholesky.

    The sums are those of the SX form in another order (the trace a sum of per-point traces),
    the factorisation is another one: the two forms agree to rounding, not bitwise.

    Parameters
    ----------
    ext : ExtrapolationSettings
        Without ``offsets`` (the state-following set), at least 2 fixed points.
    system : wmr_symbolic.engines.control_affine.ControlAffineSystem
    bellman_error_f : casadi.Function
        ``(x, W, w, f) -> (sigma, delta)``, as for :func:`extrapolation_terms`.
    name : str
        Name of the returned function.
    transform : callable, optional
        Applied to the per-point SX function before it is mapped (e.g. a graph rewrite that
        keeps its values); it must return a function of the same signature.

    Returns
    -------
    casadi.Function
        ``(x, W, <w>) -> W_dot_ext`` (MX; ``x`` is not used, kept for the signature of
        :attr:`~wmr_symbolic.engines.adp.OnlineADP.extrapolation_rate`).

    Raises
    ------
    ParameterError
        A state-following set, or fewer than 2 fixed points (nothing to loop over).
    """
    if not isinstance(ext, ExtrapolationSettings):
        raise WMRTypeError(f"ext: expected ExtrapolationSettings, found {type(ext).__name__}")
    n, w = system.n, system.w
    if ext.offsets is not None:
        raise ParameterError("ext.offsets: expected none (the looped form covers fixed points "
                             f"only), found {ext.offsets.shape[0]} offsets")
    fixed = ext.fixed_points(n)
    P = fixed.shape[0]
    if P < 2:
        raise ParameterError(f"extrapolation points: expected at least 2 fixed points for a "
                             f"loop, found {P}")
    N = bellman_error_f.size1_in(1)
    xs = ca.SX.sym("x_i", n)
    W = ca.SX.sym("W", N)
    ws = ca.SX.sym("w", w.sparsity())
    f = ca.substitute(system.f, ca.vertcat(system.x, w), ca.vertcat(xs, ws))
    J = ca.jacobian(f, ws)
    if not ca.depends_on(J, ws):
        f = ca.substitute(f, ws, ca.DM.zeros(ws.sparsity())) + ca.mtimes(J, ws)
    om, de = bellman_error_f(xs, W, ws, f)
    rho = 1 + ext.normalization * ca.dot(om, om)
    gauss_newton = ext.gain == "gauss_newton"
    if gauss_newton:
        om_w = om / rho
        contrib, names = [om, om_w, om_w * de, ca.dot(om_w, om)], ["omega", "omega_w", "b",
                                                                    "trace"]
    elif ext.gain == "nlms":
        contrib, names = [om * (de / rho), ca.dot(om, om) / rho], ["b", "trace"]
    else:
        contrib, names = [om * (de / rho ** 2)], ["g"]
    expr, symbols, parametric = ca.extract_parametric(contrib, xs)
    d = ca.vertcat(xs, *symbols)               # x_i itself where it enters as it is
    data_fn = ca.Function("point_data", [xs], [ca.vertcat(xs, *parametric)])
    data = ca.horzcat(*[data_fn(ca.DM(xi)) for xi in fixed])          # (n_d, P)
    point = ca.Function("extrapolation_point", [d, W, ws], expr, ["d", "W", "w"], names,
                        {"cse": True})
    if transform is not None:
        point = transform(point)
    if gauss_newton:   # the outer product in a loop: (r, c) is ω_r·(ω_c/ρ), as in _lower_gram
        dm, Wp, wp = (ca.MX.sym(nm, point.sparsity_in(i)) for i, nm in enumerate(("d", "W",
                                                                                  "w")))
        o, o_w, b_i, tr_i = point(dm, Wp, wp)
        point = ca.Function("extrapolation_contribution", [dm, Wp, wp],
                            [ca.mtimes(o, o_w.T), b_i, tr_i], ["d", "W", "w"],
                            ["S", "b", "trace"])
    sums = _reduced_map(point, P)
    Xm, Wm = ca.MX.sym("x", n), ca.MX.sym("W", N)
    wm = ca.MX.sym(system.w_name, w.sparsity())
    out = sums.call([ca.DM(data), Wm, wm])
    if gauss_newton:
        eps_s = ext.regularization * ca.fmax(out[2] / N, _TINY)
        W_ext = -ext.rate * ca.solve(out[0] + eps_s * ca.DM(np.eye(N)), out[1], "ldl")
    elif ext.gain == "nlms":
        W_ext = -ext.rate * out[0] / ca.fmax(out[1], _TINY)
    else:
        W_ext = -(ext.rate / P) * out[0]
    return ca.Function(name, [Xm, Wm, wm], [W_ext], ["x", "W", system.w_name], ["W_dot_ext"])
