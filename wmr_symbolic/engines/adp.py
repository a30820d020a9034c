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
stabilizing switch for the α2 term, weight bound.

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

__all__ = ["ControlAffineSystem", "ADPSettings", "OnlineADP", "ADPSimulation",
           "GOLDEN_ANGLE"]

#: Phase increment [rad] between probing channels/frequencies (golden angle, 2π(1 − 1/φ)).
GOLDEN_ANGLE = float(np.pi * (3.0 - np.sqrt(5.0)))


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
        ``"ok"`` or the cause of the failure (``"non_finite_state"``).
    failure : NumericalFailure or None
        Details (time, where, last finite state) when ``status != "ok"``.  In that case the
        arrays are truncated to the last all-finite sample; no NaN is ever returned.
    """

    t: np.ndarray
    x: np.ndarray
    W: np.ndarray
    u: np.ndarray
    status: str = "ok"
    failure: NumericalFailure | None = None

    @property
    def ok(self) -> bool:
        """True if the simulation reached ``t_final`` with finite values."""
        return self.status == "ok"

    def raise_for_status(self) -> "ADPSimulation":
        """Raise :attr:`failure` if the simulation failed, else return ``self``."""
        if self.failure is not None:
            raise self.failure
        return self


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
    weight_rate : ``(x, W, wn) -> W_dot``                 update law (18) (+ enabled options)
    hjb_residual : ``(x, W, wn) -> hjb_residual``         (∂V̂/∂x)ᵀ(f + g u_r) + xᵀQx + u_rᵀRu_r
    probe : ``(t) -> u_probe``                            probing signal (zero when disabled)
    closed_loop : ``(x, W, wn, t) -> (x_dot, W_dot, u)``  rhs with u = u_r + probe(t)
    rk4_step : ``(x, W, wn, t, dt) -> (x_next, W_next, u)`` one RK4 step (u at step start)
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
        sigma = ca.mtimes(Phi_x, xdot_nom)
        cost = ca.bilin(Q, x, x) + ca.bilin(R, u_r, u_r)
        e_bellman = ca.dot(sigma, W) + cost
        term1 = -s.alpha1 * sigma / (ca.dot(sigma, sigma) + 1) ** 2 * e_bellman
        term2 = 0.5 * s.alpha2 * ca.mtimes([Phi_x, g, Rinv, g.T, x])
        if s.stabilizing_switch:
            Ls_dot = ca.dot(x, xdot_nom)
            term2 = ca.if_else(Ls_dot > 0, term2, ca.SX.zeros(self.N))
        W_dot = term1 + term2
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
            stop at the last finite sample.

        Raises
        ------
        NumericalFailure
            ``"non_finite_input"`` if the input is already non-finite at t = 0 (nothing finite
            to return).
        """
        x0 = as_array(x0, "x0", (self.n,))
        W0 = as_array(W0, "W0", (self.N,))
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
        if good.all():
            return ADPSimulation(t=t, x=xs, W=Ws, u=us)
        kbad = int(np.argmin(good))
        if kbad == 0:
            # x0, W0 are finite, so only the input at t = 0 can be non-finite.
            raise NumericalFailure("non_finite_input", "the policy is non-finite at the initial "
                                   "state", time=0.0, where="adp.simulate", state=x0)
        failure = NumericalFailure("non_finite_state", "state, weights or input turned non-finite",
                                   time=float(t[kbad]), where="adp.simulate", state=xs[kbad - 1])
        return ADPSimulation(t=t[:kbad], x=xs[:kbad], W=Ws[:kbad], u=us[:kbad],
                             status="non_finite_state", failure=failure)
