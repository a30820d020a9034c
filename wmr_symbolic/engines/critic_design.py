"""Offline design of a critic: least-squares policy iteration at fixed points (not WMR-specific).

The Galerkin approximation of the HJB equation (Beard, Saridis & Wen, Automatica 33, 1997;
Abu-Khalaf & Lewis, Automatica 41, 2005) for a control-affine system
ẋ = f(x, w) + g(x, w) u (:class:`~wmr_symbolic.engines.control_affine.ControlAffineSystem`),
the cost ∫ xᵀQx + uᵀRu dt and a critic V̂(x) = WᵀΦ(x)
(:class:`~wmr_symbolic.engines.basis.CriticBasis`), at P fixed points x_i with the exogenous
signal w_i there:

1. *policy evaluation*: with the policy u_k fixed, the Bellman residual

       δ_i(W) = Φ_x(x_i) (f(x_i, w_i) + g(x_i, w_i) u_k(x_i)) · W + r(x_i, u_k(x_i)),
       r(x, u) = xᵀQx + uᵀRu,

   is linear in W, and W_{k+1} = argmin_W Σ_i δ_i(W)² is one linear least-squares solve;
2. *policy improvement* by (19): u_{k+1}(x) = −½ R⁻¹ g(x, w)ᵀ Φ_x(x)ᵀ W_{k+1};
3. repeat from a stabilising u_0 (given weights W0, or a policy function such as an LQR law)
   until ‖W_{k+1} − W_k‖₂ ≤ ``tolerance`` · ‖W_{k+1}‖₂.

For a linear system and the quadratic basis this is Kleinman's iteration (each evaluation solves
the Lyapunov equation exactly, W_k → the Riccati weights quadratically).  The fixed point is the
W whose own policy (19) makes the Bellman errors at the points zero in least squares, the point
the Gauss–Newton extrapolation law (:mod:`wmr_symbolic.engines.extrapolation`) moves to.

Numerics
--------
What depends on the points only is evaluated once, by one CasADi function mapped over them
(:attr:`CriticDesigner.point_data`): Φ(x_i), a_i = Φ_x f, G_i = Φ_x g (N×m), q_i = x_iᵀQx_i.
An iteration is numpy on these: u_i = −½ R⁻¹ G_iᵀ W, the row a_i + G_i u_i, the right-hand side
−(q_i + u_iᵀRu_i) (with ``row_weights="relative"`` each row and its right-hand side divided
by q_i + u_iᵀRu_i).  The columns are scaled to unit 2-norm (monomials of different degrees differ
by orders of magnitude over a small region) and the scaled problem is solved by QR and an SVD of
the N×N factor; the condition number is the scaled matrix's, and the regression is
*rank-deficient* when P < N or its smallest singular value is ≤ ``rank_tolerance`` × its largest.

Stability check
---------------
After each evaluation the new critic must be positive at every point x_i ≠ 0,
V_{k+1}(x_i) = W_{k+1}ᵀ Φ(x_i) > 0, else the design ends with status ``"unstable_policy"``:
V_{k+1} is the cost-to-go of the evaluated policy u_k, positive only if u_k stabilises (for a
linear system (A − BK)ᵀP + P(A − BK) = −(Q + KᵀRK) has P ≻ 0 exactly when A − BK is Hurwitz, so
a destabilising start is caught at the first evaluation).  The check uses the arrays at hand and
needs no simulation horizon, step or divergence bound (which a generic engine cannot choose); it
certifies the points only: closed loops from given initial states are the caller's to run.

The points where V̇_{k+1} = W_{k+1}ᵀ Φ_x (f + g u_{k+1}) ≥ 0 along the improved policy are
counted, not a stop.  Exact policy iteration has V̇_{k+1} = −xᵀQx − u_{k+1}ᵀRu_{k+1}
− (u_{k+1} − u_k)ᵀR(u_{k+1} − u_k) < 0, but a basis that cannot represent the value function
leaves HJB residuals as large as r at some points, where V̇ ≥ 0 while the policy stabilises (WMR
model, quadratic basis, box of radius 0.3: 1 of 60 points in the 2nd evaluation, stable loop).

:meth:`CriticDesigner.design` returns a :class:`CriticDesign` whose ``status`` is one of
:data:`STATUSES` (it raises only for bad input; :meth:`CriticDesign.raise_for_status`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields

import casadi as ca
import numpy as np

from wmr_symbolic.core.checks import as_array, check_real, check_spd
from wmr_symbolic.core.errors import NumericalFailure, ParameterError, ShapeError, WMRTypeError
from wmr_symbolic.engines.basis import CriticBasis
from wmr_symbolic.engines.control_affine import ControlAffineSystem
from wmr_symbolic.engines.evaluate import NumpyFunction
from wmr_symbolic.engines.extrapolation import ExtrapolationSettings
from wmr_symbolic.engines.lqr import readonly_copy

__all__ = ["CriticDesignSettings", "CriticDesigner", "CriticDesign", "IterationRecord",
           "HJBSummary", "STATUSES"]

#: How a design ends: ``"converged"`` (relative weight change ≤ tolerance), ``"max_iterations"``
#: (not within ``max_iterations``), ``"rank_deficient"`` (the regression cannot determine W),
#: ``"unstable_policy"`` (the stability check of the module docstring failed) and
#: ``"non_finite"`` (the model or the policy is not finite at a point).
STATUSES = ("converged", "max_iterations", "rank_deficient", "unstable_policy", "non_finite")

_REGIONS = ("box", "ball")
_ROW_WEIGHTS = ("none", "relative")
_REGION_KEYS = ("region", "radius", "centre", "points_per_weight", "seed", "symmetric")


@dataclass(frozen=True, kw_only=True, eq=False)
class CriticDesignSettings:
    """Settings of :meth:`CriticDesigner.design` (all keyword-only).

    Parameters
    ----------
    region : {"box", "ball"}
        Where the seeded points are drawn when no explicit points are given: uniform in the box
        ``centre + radius·[-1, 1]ⁿ`` or the ball ``|x − centre|₂ ≤ radius`` (the sampler of
        ``ExtrapolationSettings.fixed_points``).  Default box.
    radius : float or array_like, shape (n,)
        Half side of the box or radius of the ball [units of x], > 0.  Default 1 (states scaled
        to order one; a generic engine cannot know the scale, set it for the problem).  For the
        box also one half side per component, the box ``centre ± radius`` (each > 0), drawn from
        the same seeded unit box as a scalar radius.
    centre : array_like, shape (n,), optional
        Centre of the region [units of x]; default the origin.
    points_per_weight : float
        P = ⌈points_per_weight · N⌉ fitting points (+1 if odd with ``symmetric``), > 0; below 1
        the regression is rank-deficient (reported, not raised).  Default 6 (WMR model, 65
        weights, box of radius 0.3: held-out p95 relative HJB residual 0.055 with 2 per weight,
        0.031–0.043 with 3 to 10; the frozen policy's cost varied more with the seed than with
        the count, within 0.2 % of J*).
    symmetric : bool
        Draw the region's points in mirror pairs about the centre.  Default false: a rich basis
        fits the odd part of the value function, and for a linear system the two points of a
        pair give the same regression row (half the information).
    seed : int
        Seed of the fitting points, >= 0.  Default 0.
    held_out : int
        Number of held-out states for the reported HJB residual, >= 0 (0: none): drawn from the
        region with ``held_out_seed`` when no points are given; with given points and no given
        held-out states, this many of the points, chosen with ``held_out_seed``, are left out
        of the fit.  Default 200 (a p95 from 10 states beyond it).
    held_out_seed : int
        Seed of the held-out states, >= 0.  Default 1 (other states than the fit's seed 0).
    tolerance : float
        Stop when ‖W_{k+1} − W_k‖₂ ≤ tolerance · ‖W_{k+1}‖₂, in (0, 1).  Default 1e-9: Kleinman's
        iteration converges quadratically (error after the stop ~ tolerance²); on the WMR model
        the change fell by 0.2–0.6 per evaluation (bases of degrees 2 to 4), so the weight error
        at the stop is at most 1.5 × the tolerance, far below what changes a closed-loop cost.
    max_iterations : int
        Policy evaluations at most, >= 1.  Default 100: enough for a change falling by 0.8 per
        evaluation from 1 to the default tolerance (0.8¹⁰⁰ ≈ 2e-10); the WMR designs took 15–50.
    rank_tolerance : float
        The scaled regression is rank-deficient when its smallest singular value is
        ≤ rank_tolerance × its largest, in (0, 1).  Default 1e-10: a condition number above 1e10
        leaves fewer than 6 significant digits of W in double precision.
    also_regions : tuple of CriticDesignSettings
        Further regions whose seeded points are added to this region's fitting points (when no
        explicit points are given): each entry's ``region``, ``radius``, ``centre``,
        ``points_per_weight``, ``seed`` and ``symmetric`` draw its points, its other settings
        are not used (and its own ``also_regions`` must be empty).  Default none.  E.g. a wide
        box where the controller is judged plus a denser inner box where its runs spend their
        time.
    row_weights : {"none", "relative"}
        Weighting of the regression rows of a policy evaluation.  ``"none"`` (default): min_W
        Σ δ_i², the absolute Bellman residual (cost units per second), dominated by the points
        far from 0 where r is large.  ``"relative"``: min_W Σ (δ_i / r_i)² with
        r_i = r(x_i, u_k(x_i)) of the evaluated policy, the relative HJB residual that
        :class:`HJBSummary` reports (``median_rel``), every point counting alike.  Every fitting
        point must then have x_iᵀQx_i > 0 (x_i ≠ 0; raised otherwise: the relative residual is
        undefined there).  Both have the same exact solution when the basis represents the
        value function of the evaluated policy (a zero residual at every point), so Kleinman's
        iteration and the Vamvoudakis–Lewis example reach the same W*.  WMR model, 65 weights:
        the scaled regression's condition number 16–25 instead of 56–140 (boxes; closed-loop
        trajectories plus a box), and on trajectory points plus a box policy iteration
        converged in 12–19 evaluations where the unweighted one ended in
        ``"max_iterations"`` for some seeds.
    """

    region: str = "box"
    radius: float = 1.0
    centre: np.ndarray | None = None
    points_per_weight: float = 6.0
    symmetric: bool = False
    seed: int = 0
    held_out: int = 200
    held_out_seed: int = 1
    tolerance: float = 1e-9
    max_iterations: int = 100
    rank_tolerance: float = 1e-10
    also_regions: tuple = ()
    row_weights: str = "none"

    def __post_init__(self):
        if self.region not in _REGIONS:
            raise ParameterError(f"region: expected one of {_REGIONS}, found {self.region!r}")
        regions = self.also_regions
        if (isinstance(regions, (str, bytes, CriticDesignSettings))
                or not hasattr(regions, "__iter__")):
            raise WMRTypeError(f"also_regions: expected a tuple of CriticDesignSettings, found "
                               f"{regions!r}")
        object.__setattr__(self, "also_regions", tuple(regions))
        for i, r in enumerate(self.also_regions):
            if not isinstance(r, CriticDesignSettings):
                raise WMRTypeError(f"also_regions[{i}]: expected CriticDesignSettings, found "
                                   f"{type(r).__name__}")
            if r.also_regions:
                raise ParameterError(f"also_regions[{i}].also_regions: expected none (one "
                                     f"level), found {len(r.also_regions)}")
        if self.row_weights not in _ROW_WEIGHTS:
            raise ParameterError(f"row_weights: expected one of {_ROW_WEIGHTS}, found "
                                 f"{self.row_weights!r}")
        if np.ndim(self.radius) == 0:
            object.__setattr__(self, "radius", check_real(self.radius, "radius", positive=True))
        else:
            r = as_array(self.radius, "radius", (-1,))
            if self.region != "box" or r.size < 1 or not np.all(r > 0):
                raise ParameterError(f"radius: expected a float > 0, or half sides > 0 per "
                                     f"component for the box, found {r.tolist()} for the "
                                     f"{self.region}")
            object.__setattr__(self, "radius", readonly_copy(r))
        if self.centre is not None:
            object.__setattr__(self, "centre",
                               readonly_copy(as_array(self.centre, "centre", (-1,))))
        object.__setattr__(self, "points_per_weight",
                           check_real(self.points_per_weight, "points_per_weight", positive=True))
        if not isinstance(self.symmetric, bool):
            raise WMRTypeError(f"symmetric: expected bool, found {type(self.symmetric).__name__}")
        for nm in ("seed", "held_out", "held_out_seed", "max_iterations"):
            object.__setattr__(self, nm, check_real(getattr(self, nm), nm, integer=True, **(
                {"positive": True} if nm == "max_iterations" else {"nonnegative": True})))
        for nm in ("tolerance", "rank_tolerance"):
            v = check_real(getattr(self, nm), nm, positive=True)
            if v >= 1:
                raise ParameterError(f"{nm}: expected a value in (0, 1), found {v!r}")
            object.__setattr__(self, nm, v)

    def n_points(self, N: int) -> int:
        """The number P of fitting points drawn for N weights."""
        P = max(1, math.ceil(self.points_per_weight * N - 1e-9))
        return P + 1 if self.symmetric and P % 2 else P

    def _draw(self, n: int, count: int, seed: int, symmetric: bool) -> np.ndarray:
        if np.ndim(self.radius) == 0:
            return ExtrapolationSettings(region=self.region, radius=self.radius,
                                         centre=self.centre, n_points=count, seed=seed,
                                         symmetric=symmetric).fixed_points(n)
        if self.radius.size != n:
            raise ShapeError(f"radius: expected {n} half sides, found {self.radius.size}")
        unit = ExtrapolationSettings(region="box", radius=1.0, n_points=count, seed=seed,
                                     symmetric=symmetric).fixed_points(n)
        return (np.zeros(n) if self.centre is None else self.centre) + self.radius * unit

    def region_points(self, n: int, N: int) -> np.ndarray:
        """The seeded fitting points of the region, shape (P, n) with P = :meth:`n_points`,
        followed by those of each of :attr:`also_regions` (their own :meth:`n_points`)."""
        own = self._draw(n, self.n_points(N), self.seed, self.symmetric)
        return np.vstack([own] + [r.region_points(n, N) for r in self.also_regions])

    def held_out_states(self, n: int) -> np.ndarray:
        """The seeded held-out states of the region (not of :attr:`also_regions`), shape
        (held_out, n)."""
        return (self._draw(n, self.held_out, self.held_out_seed, False)
                if self.held_out else np.zeros((0, n)))

    def to_json(self) -> dict:
        """The settings as JSON values."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        return {**d, "centre": None if self.centre is None else self.centre.tolist(),
                "radius": self.radius if np.ndim(self.radius) == 0 else self.radius.tolist(),
                "also_regions": [{k: v for k, v in r.to_json().items() if k in _REGION_KEYS}
                                 for r in self.also_regions]}


def _json_float(v):
    return None if v is None or not math.isfinite(v) else float(v)


class _Record:
    def to_json(self) -> dict:
        """The fields as JSON values (a non-finite float, e.g. an infinite condition number,
        as None)."""
        return {f.name: (_json_float(v) if isinstance(v, float) else v)
                for f in fields(self) for v in (getattr(self, f.name),)}


@dataclass(frozen=True, kw_only=True)
class IterationRecord(_Record):
    """One policy evaluation of :meth:`CriticDesigner.design`.

    Attributes
    ----------
    iteration : int
        1-based.
    weight_change : float or None
        ‖W_k − W_{k−1}‖₂ / ‖W_k‖₂ (None for the first evaluation after a policy function).
    condition_number : float
        Of the column-scaled regression matrix (``inf`` if singular).
    rank : int
        Numerical rank of the scaled regression (``rank_tolerance``).
    residual : float or None
        ‖A W − b‖₂ / ‖b‖₂ of the regression, its rows weighted as ``row_weights`` says (None
        if rank-deficient: no W).
    nonpositive_values : int
        Points x_i ≠ 0 with V_k(x_i) ≤ 0 (stability check).
    nonnegative_rates : int
        Points x_i ≠ 0 with V̇_k(x_i) ≥ 0 along the improved policy (reported only).
    """

    iteration: int
    weight_change: float | None
    condition_number: float
    rank: int
    residual: float | None
    nonpositive_values: int = 0
    nonnegative_rates: int = 0


@dataclass(frozen=True, kw_only=True)
class HJBSummary(_Record):
    """The HJB residual H(x) = ∇V̂ᵀ(f + g u) + r(x, u) of a critic with its policy (19).

    Attributes
    ----------
    count : int
        States evaluated.
    median_abs, p95_abs, max_abs : float
        Of |H| (cost units per second).
    median_rel, p95_rel : float
        Of |H| / r(x, u) over the states with r > 0 (dimensionless).
    """

    count: int
    median_abs: float
    p95_abs: float
    max_abs: float
    median_rel: float
    p95_rel: float


@dataclass(frozen=True, kw_only=True, eq=False)
class CriticDesign:
    """Result of :meth:`CriticDesigner.design` (arrays are read-only).

    Attributes
    ----------
    status : str
        One of :data:`STATUSES`.
    message : str
        What happened, in words (the failing iteration and check for a failure).
    W : numpy.ndarray, shape (N,), or None
        The weights of the last evaluation (those that failed the check for
        ``"unstable_policy"``; for ``"rank_deficient"`` the evaluation before, W0 or None).
    labels : tuple of str
        Basis labels, one per weight.
    iterations : tuple of IterationRecord
        One per policy evaluation.
    points, points_w : numpy.ndarray, shapes (P, n), (P, k)
        The fitting points and the exogenous signal at each.
    held_out, held_out_w : numpy.ndarray, shapes (H, n), (H, k)
        The held-out states and their signal.
    points_source : dict
        How the points and held-out states were chosen (``"region"`` with seeds, ``"given"``).
    hjb_points, hjb_held_out : HJBSummary or None
        HJB residual of :attr:`W` at the points and at the held-out states (None without).
    settings : CriticDesignSettings
    wall_time : float
        Wall-clock time of the design [s] (not in :meth:`to_json`: reports stay reproducible).
    """

    status: str
    message: str
    W: np.ndarray | None
    labels: tuple
    iterations: tuple
    points: np.ndarray
    points_w: np.ndarray
    held_out: np.ndarray
    held_out_w: np.ndarray
    points_source: dict
    hjb_points: HJBSummary | None
    hjb_held_out: HJBSummary | None
    settings: CriticDesignSettings
    wall_time: float

    converged = property(lambda self: self.status == "converged",
                         doc='True if the status is ``"converged"``.')

    @property
    def condition_number(self) -> float | None:
        """Condition number of the last regression (None before any)."""
        return self.iterations[-1].condition_number if self.iterations else None

    @property
    def residual(self) -> float | None:
        """Relative residual of the last regression (None before any, or if rank-deficient)."""
        return self.iterations[-1].residual if self.iterations else None

    def raise_for_status(self) -> "CriticDesign":
        """Raise :class:`NumericalFailure` (cause = status) unless converged, else return self."""
        if not self.converged:
            raise NumericalFailure(self.status, self.message, where="critic_design")
        return self

    def to_json(self) -> dict:
        """The design as JSON values (weights, labels, iterations, HJB residuals, settings)."""
        opt = lambda v: None if v is None else v.to_json()  # noqa: E731
        return {"status": self.status, "message": self.message,
                "weights": None if self.W is None else self.W.tolist(),
                "labels": list(self.labels), "iterations": [r.to_json() for r in self.iterations],
                "condition_number": _json_float(self.condition_number),
                "residual": _json_float(self.residual),
                "points": {**self.points_source, "count": int(self.points.shape[0]),
                           "held_out": int(self.held_out.shape[0])},
                "hjb_points": opt(self.hjb_points), "hjb_held_out": opt(self.hjb_held_out),
                "settings": self.settings.to_json()}


@dataclass(frozen=True)
class _Data:
    """Point data: phi (P, N), a (P, N), G (P, N, m), q (P,)."""

    phi: np.ndarray
    a: np.ndarray
    G: np.ndarray
    q: np.ndarray

    def finite(self) -> bool:
        return all(np.all(np.isfinite(v)) for v in (self.phi, self.a, self.G, self.q))


class CriticDesigner:
    """Least-squares policy iteration for one system, basis and cost (module docstring).

    Parameters
    ----------
    system : ControlAffineSystem
        ẋ = f(x, w) + g(x, w) u, n states, m inputs, k exogenous signals.
    basis : CriticBasis
        Φ with ``basis.n == system.n`` (its symbol is substituted by ``system.x``).
    Q : array_like, shape (n, n)
        State weight (symmetric positive definite).
    R : array_like, shape (m, m)
        Input weight (symmetric positive definite).

    Attributes
    ----------
    point_data : casadi.Function
        ``(x, wn) -> (phi, a, G, q)``: Φ (N×1), Φ_x f (N×1), Φ_x g (N×m), xᵀQx
        (``wn`` = ``system.w_name``).
    """

    def __init__(self, *, system: ControlAffineSystem, basis: CriticBasis, Q, R):
        if not isinstance(system, ControlAffineSystem):
            raise WMRTypeError(f"system: expected ControlAffineSystem, found "
                               f"{type(system).__name__}")
        if not isinstance(basis, CriticBasis):
            raise WMRTypeError(f"basis: expected CriticBasis, found {type(basis).__name__}")
        if basis.n != system.n:
            raise ShapeError(f"basis: expected a basis of an {system.n}-vector, found "
                             f"n = {basis.n}")
        self.system, self.basis = system, basis
        self.n, self.m, self.k, self.N = system.n, system.m, system.k, basis.size
        Q, R = check_spd(Q, "Q", self.n), check_spd(R, "R", self.m)
        self.Q, self.R = readonly_copy(0.5 * (Q + Q.T)), readonly_copy(0.5 * (R + R.T))
        self._Rinv = np.linalg.inv(self.R)
        x, phi = system.x, basis.function(system.x)
        self._Phi_x = Phi_x = ca.jacobian(phi, x)
        outs = [phi, ca.mtimes(Phi_x, system.f), ca.mtimes(Phi_x, system.g),
                ca.bilin(ca.DM(self.Q), x, x)]
        self.point_data = ca.Function("critic_design_point", [x, system.w], outs,
                                      ["x", system.w_name], ["phi", "a", "G", "q"])
        self._maps: dict[int, NumpyFunction] = {}

    def frozen_policy(self, W) -> ca.Function:
        """Policy (19) with fixed weights: ``(x, wn) -> u_r`` (``(x) -> u_r`` when k = 0)."""
        W = as_array(W, "W", (self.N,))
        s = self.system
        u = -0.5 * ca.mtimes([ca.DM(self._Rinv), s.g.T, self._Phi_x.T, ca.DM(W)])
        if self.k == 0:
            return ca.Function("critic_policy", [s.x], [u], ["x"], ["u_r"])
        return ca.Function("critic_policy", [s.x, s.w], [u], ["x", s.w_name], ["u_r"])

    # -- point data --------------------------------------------------------------------------
    def _data(self, X: np.ndarray, Wx: np.ndarray) -> _Data:
        P = X.shape[0]
        if P not in self._maps:
            self._maps[P] = NumpyFunction(self.point_data.map(P))
        phi, a, G, q = self._maps[P](X.T, Wx.T)
        G = G.reshape(self.N, self.m, P, order="F").transpose(2, 0, 1)   # blocks N×m side by side
        return _Data(phi=phi.T, a=a.T, G=G, q=q.reshape(-1))

    def _policy_at(self, d: _Data, W: np.ndarray) -> np.ndarray:
        return -0.5 * np.einsum("pnm,n->pm", d.G, W) @ self._Rinv.T          # (P, m)

    def _rows(self, d: _Data, u: np.ndarray):
        """Regression rows Φ_x(f + g u) (P, N) and running costs r (P,) of the inputs u (P, m)."""
        return d.a + np.einsum("pnm,pm->pn", d.G, u), d.q + np.einsum("pi,ij,pj->p", u, self.R, u)

    def _hjb(self, d: _Data, W: np.ndarray) -> HJBSummary:
        u = self._policy_at(d, W)
        A, r = self._rows(d, u)
        H = np.abs(A @ W + r)
        rel = H[r > 0] / r[r > 0]
        q_rel = np.percentile(rel, [50, 95]) if rel.size else (math.inf, math.inf)
        return HJBSummary(count=int(H.size), median_abs=float(np.median(H)),
                          p95_abs=float(np.percentile(H, 95)), max_abs=float(H.max()),
                          median_rel=float(q_rel[0]), p95_rel=float(q_rel[1]))

    def hjb_summary(self, *, W, states, w=None) -> HJBSummary:
        """HJB residual of the critic ``W`` (N,) with its policy (19) at ``states`` (P >= 1, n)
        with the signal ``w`` ((k,) or (P, k); None when k = 0)."""
        X, W = as_array(states, "states", (-1, self.n)), as_array(W, "W", (self.N,))
        if X.shape[0] < 1:
            raise ShapeError(f"states: expected at least one state, found shape {X.shape}")
        return self._hjb(self._data(X, self._signal(w, X.shape[0], "w")), W)

    def _signal(self, w, P: int, name: str) -> np.ndarray:
        k = self.k
        if w is None and k:
            raise ParameterError(f"{name}: expected the exogenous signal {self.system.w_name} "
                                 f"as shape ({k},) or ({P}, {k}), found None")
        if w is None or np.shape(w) == (P, k):
            return np.zeros((P, 0)) if w is None else as_array(w, name, (P, k))
        return np.tile(as_array(w, name, (k,)), (P, 1))

    # -- the design --------------------------------------------------------------------------
    def _point_sets(self, s: CriticDesignSettings, points, w, held_out_points, held_out_w):
        n = self.n
        if points is None:
            X = s.region_points(n, self.N)
            source = {"source": "region", "region": s.region, "seed": s.seed,
                      "symmetric": s.symmetric}
            if s.also_regions:
                source["also_regions"] = len(s.also_regions)
        else:
            X = as_array(points, "points", (-1, n))
            source = {"source": "given"}
        if X.shape[0] < 1:
            raise ShapeError(f"points: expected at least one point, found shape {X.shape}")
        Wx = self._signal(w, X.shape[0], "w")
        hw = w if held_out_w is None else held_out_w
        if held_out_points is not None:
            Xh = as_array(held_out_points, "held_out_points", (-1, n))
            source["held_out_source"] = "given"
        elif points is None:
            Xh = s.held_out_states(n)
            source.update(held_out_source="region", held_out_seed=s.held_out_seed)
        elif s.held_out == 0:
            Xh = np.zeros((0, n))
            if held_out_w is None:      # no held-out states: no signal there (w may be per point)
                return X, Wx, Xh, Wx[:0], source
        else:                           # hold out some of the given points
            if s.held_out >= X.shape[0]:
                raise ParameterError(f"held_out: expected fewer than the {X.shape[0]} given "
                                     f"points (the rest is the fit), found {s.held_out}")
            out = np.zeros(X.shape[0], dtype=bool)
            out[np.random.default_rng(s.held_out_seed).choice(X.shape[0], s.held_out,
                                                             replace=False)] = True
            source.update(held_out_source="given points", held_out_seed=s.held_out_seed)
            return X[~out], Wx[~out], X[out], Wx[out], source
        return X, Wx, Xh, self._signal(hw, Xh.shape[0], "held_out_w"), source

    def design(self, *, settings: CriticDesignSettings, W0=None, policy=None, points=None, w=None,
               held_out_points=None, held_out_w=None) -> CriticDesign:
        """Least-squares policy iteration from a stabilising initial policy.

        Parameters
        ----------
        settings : CriticDesignSettings
        W0 : array_like, shape (N,), optional
            Initial weights: u_0 is their policy (19).  Exactly one of ``W0`` and ``policy``.
        policy : casadi.Function, optional
            Initial policy ``(x) -> u`` or ``(x, w) -> u`` (u of shape (m, 1)), e.g. an LQR law.
        points : array_like, shape (P, n), optional
            Fitting points (e.g. states along closed-loop trajectories); default the seeded
            region of ``settings``.
        w : array_like, shape (k,) or (P, k), optional
            Exogenous signal at the points, constant or one row per point; required if k > 0.
        held_out_points : array_like, shape (H, n), optional
            States for the reported HJB residual; default see ``settings.held_out``.
        held_out_w : array_like, shape (k,) or (H, k), optional
            Signal at the held-out states; default ``w`` when it is constant.

        Returns
        -------
        CriticDesign
            ``status`` says whether it converged (see :data:`STATUSES`); no exception for a
            design that fails.
        """
        if not isinstance(settings, CriticDesignSettings):
            raise WMRTypeError(f"settings: expected CriticDesignSettings, found "
                               f"{type(settings).__name__}")
        if (W0 is None) == (policy is None):
            raise ParameterError("W0, policy: expected exactly one initial policy, found "
                                 f"{'both' if W0 is not None else 'neither'}")
        if settings.centre is not None and settings.centre.size != self.n:
            raise ShapeError(f"centre: expected shape ({self.n},), found {settings.centre.shape}")
        for i, r in enumerate((settings,) + settings.also_regions):
            where = "" if i == 0 else f"also_regions[{i - 1}]."
            if r.centre is not None and r.centre.size != self.n:
                raise ShapeError(f"{where}centre: expected shape ({self.n},), found "
                                 f"{r.centre.shape}")
            if np.ndim(r.radius) and r.radius.size != self.n:
                raise ShapeError(f"{where}radius: expected a float or shape ({self.n},), found "
                                 f"{r.radius.shape}")
        W_prev = None if W0 is None else as_array(W0, "W0", (self.N,))
        if policy is not None:
            self._check_policy(policy)
        t0 = time.perf_counter()
        X, Wx, Xh, Whx, source = self._point_sets(settings, points, w, held_out_points, held_out_w)
        d, dh = self._data(X, Wx), (self._data(Xh, Whx) if Xh.shape[0] else None)
        if W_prev is not None:
            u = self._policy_at(d, W_prev)
        else:
            args = [X.T] + ([Wx.T] if policy.n_in() == 2 else [])
            u = np.array(policy.map(X.shape[0])(*args), dtype=float).reshape(self.m, -1).T
        s, status, message = settings, None, ""
        for what, ok in (("model at the fitting points", d.finite()),
                         ("model at the held-out states", dh is None or dh.finite()),
                         ("initial policy at the fitting points", np.all(np.isfinite(u)))):
            if not ok:
                status, message = "non_finite", f"the {what} is not finite"
                break
        records, W, it, nonzero = [], W_prev, 0, d.q > 0
        relative = s.row_weights == "relative"
        if relative and status is None and not nonzero.all():
            raise ParameterError(f"points: expected x != 0 (x'Qx > 0) at every fitting point with "
                                 f"row_weights='relative' (the relative residual is undefined "
                                 f"at x = 0), found {int(np.sum(~nonzero))} with x'Qx = 0")
        while status is None and it < s.max_iterations:
            it += 1
            A, r = self._rows(d, u)
            if relative:                 # min Σ (δ_i / r_i)²; r_i >= x_i'Qx_i > 0
                A, r = A / r[:, None], np.ones_like(r)
            W_new, cond, rank, resid = _solve(A, -r, s.rank_tolerance)
            if W_new is None:
                records.append(IterationRecord(iteration=it, weight_change=None,
                                               condition_number=cond, rank=rank, residual=None))
                status = "rank_deficient"
                message = (f"evaluation {it}: the regression over {A.shape[0]} points has rank "
                           f"{rank} < {self.N} weights (condition number {cond:.3g})")
                break
            u = self._policy_at(d, W_new)
            n_v = int(np.sum((d.phi @ W_new)[nonzero] <= 0))
            n_r = int(np.sum((self._rows(d, u)[0] @ W_new)[nonzero] >= 0))
            change = (None if W is None else
                      float(np.linalg.norm(W_new - W) / max(np.linalg.norm(W_new), 1e-300)))
            records.append(IterationRecord(iteration=it, weight_change=change,
                                           condition_number=cond, rank=rank, residual=resid,
                                           nonpositive_values=n_v, nonnegative_rates=n_r))
            W = W_new
            if n_v:
                status = "unstable_policy"
                message = (f"evaluation {it}: the value of the evaluated policy is not positive at "
                           f"{n_v} of {int(nonzero.sum())} points x != 0 (the policy does not "
                           f"stabilise there)")
            elif change is not None and change <= s.tolerance:
                status = "converged"
                message = (f"relative weight change {change:.3g} <= {s.tolerance:g} after {it} "
                           f"evaluations")
        if status is None:
            status = "max_iterations"
            message = (f"relative weight change {records[-1].weight_change or math.inf:.3g} still "
                       f"> {s.tolerance:g} after {s.max_iterations} evaluations")
        ok_w = W is not None and status != "non_finite"
        return CriticDesign(
            status=status, message=message, W=None if W is None else readonly_copy(W),
            labels=self.basis.labels, iterations=tuple(records), points=readonly_copy(X),
            points_w=readonly_copy(Wx), held_out=readonly_copy(Xh), held_out_w=readonly_copy(Whx),
            points_source=source, hjb_points=self._hjb(d, W) if ok_w else None,
            hjb_held_out=self._hjb(dh, W) if ok_w and dh is not None else None,
            settings=s, wall_time=time.perf_counter() - t0)

    def _check_policy(self, pol) -> None:
        if not isinstance(pol, ca.Function) or pol.n_in() not in (1, 2):
            raise WMRTypeError(f"policy: expected a casadi.Function (x) -> u or (x, w) -> u, found "
                               f"{pol!r}")
        want = [(self.n, 1), (self.k, 1)][:pol.n_in()]
        got = [pol.size_in(i) for i in range(pol.n_in())]
        if got != want or pol.size_out(0) != (self.m, 1):
            raise ShapeError(f"policy: expected inputs of shapes {want} and an output of shape "
                             f"({self.m}, 1), found inputs {got}, output {pol.size_out(0)}")


def _solve(A: np.ndarray, b: np.ndarray, rank_tolerance: float):
    """min ‖A W − b‖ with unit-norm columns: (W, condition number, rank, relative residual),
    W and the residual None when the scaled matrix has rank < N (P < N included)."""
    P, N = A.shape
    d = np.linalg.norm(A, axis=0)
    d = np.where(d > 0, d, 1.0)
    if P < N:
        sv = np.linalg.svd(A / d, compute_uv=False)
        return None, math.inf, int(np.sum(sv > rank_tolerance * sv[0])) if sv[0] > 0 else 0, None
    Qm, Rm = np.linalg.qr(A / d)                 # the SVD of the small N×N factor only
    U, sv, Vt = np.linalg.svd(Rm)
    smax, smin = float(sv[0]), float(sv[-1])
    cond = smax / smin if smin > 0 else math.inf
    rank = int(np.sum(sv > rank_tolerance * smax)) if smax > 0 else 0
    if rank < N:
        return None, cond, rank, None
    W = (Vt.T @ ((U.T @ (Qm.T @ b)) / sv)) / d
    nb = float(np.linalg.norm(b))
    res = float(np.linalg.norm(A @ W - b))
    return W, cond, rank, res / nb if nb > 0 else res
