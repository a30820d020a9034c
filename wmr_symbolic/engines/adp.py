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

Options beyond the paper (all off by default, see
:class:`~wmr_symbolic.engines.adp_settings.ADPSettings`): probing signal, stabilizing switch for
the α2 term, weight bound, and Bellman-error extrapolation
(:mod:`wmr_symbolic.engines.extrapolation`).  The system is a
:class:`~wmr_symbolic.engines.control_affine.ControlAffineSystem`; the excitation diagnostics of
a saved run are in :mod:`wmr_symbolic.engines.excitation`.  :attr:`OnlineADP.law_markdown`
gives the active law as Markdown.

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

from wmr_symbolic.core.checks import as_array, check_real
from wmr_symbolic.core.errors import NumericalFailure, ParameterError, ShapeError, WMRTypeError
from wmr_symbolic.engines.adp_settings import GOLDEN_ANGLE, ADPSettings
from wmr_symbolic.engines.basis import CriticBasis
from wmr_symbolic.engines.control_affine import ControlAffineSystem
from wmr_symbolic.engines.extrapolation import extrapolation_terms
from wmr_symbolic.engines.integrate import rk4_step

__all__ = ["OnlineADP", "ADPSimulation"]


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
    bellman_error_f : ``(x, W, wn, f) -> (sigma, delta)`` the same with the drift f as an
                                                          input (the extrapolation's)
    trajectory_information : ``(x, W, wn) -> info``       σ̂σ̂ᵀ/(1 + σ̂ᵀσ̂)² (N×N)
    extrapolation_rate : ``(x, W, wn) -> W_dot_ext``      extrapolation term alone (None if off)
    extrapolation_information : ``(x, W, wn) -> info``    Σ_i ω_iω_iᵀ/ρ_i² (N×N; None if off)
    probe : ``(t) -> u_probe``                            probing signal (zero when disabled)
    closed_loop : ``(x, W, wn, t) -> (x_dot, W_dot, u)``  rhs with u = u_r + probe(t)
    rk4_step : ``(x, W, wn, t, dt) -> (x_next, W_next, u)`` one RK4 step (u at step start)
    critic_step : ``(x, W, wn, h) -> W_next``             one explicit Euler step of the critic,
                                                          W + h·W_dot (clipped to the weight
                                                          bound, if any): the multi-rate critic,
                                                          W held over k control samples of dt
                                                          and advanced by ``critic_step`` with
                                                          h = k·dt at every k-th sample, from
                                                          that sample's x and w, before the
                                                          policy uses it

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
        # ∇V̂ = Φ_xᵀ W first (an n-vector), then gᵀ and R⁻¹: the other association forms the
        # m×N matrix R⁻¹ gᵀ Φ_xᵀ of polynomials, several times the operations for a large basis
        u_r = -0.5 * ca.mtimes(Rinv, ca.mtimes(g.T, ca.mtimes(Phi_x.T, W)))
        xdot_nom = f + ca.mtimes(g, u_r)
        cost = ca.bilin(Q, x, x) + ca.bilin(R, u_r, u_r)
        # σ̂ and δ with the drift as an input F (the extrapolation passes a folded f(x_i, w))
        F = ca.SX.sym("f", n)
        sigma_F = ca.mtimes(Phi_x, F + ca.mtimes(g, u_r))
        delta_F = ca.dot(sigma_F, W) + cost
        self._bellman_error_f = ca.Function("bellman_error_f", [x, W, w, F], [sigma_F, delta_F],
                                            ["x", "W", wn, "f"], ["sigma", "delta"])
        self.bellman_error_f = self._bellman_error_f
        sigma, e_bellman = ca.substitute([sigma_F, delta_F], [F], [f])
        term1 = -s.alpha1 * sigma / (ca.dot(sigma, sigma) + 1) ** 2 * e_bellman
        # right to left as u_r: products with vectors, no n×n or N×n matrix of expressions
        term2 = 0.5 * s.alpha2 * ca.mtimes(Phi_x, ca.mtimes(g, ca.mtimes(Rinv, ca.mtimes(g.T, x))))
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
            W_ext, info_ext, fixed, offsets = extrapolation_terms(
                ext, system=system, bellman_error=self.bellman_error,
                bellman_error_f=self._bellman_error_f, x=x, W=W, w=w)
            self.extrapolation_points, self.extrapolation_offsets = fixed, offsets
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
        # RK4 step of (x, W) (w held constant over the step).
        F = self.closed_loop
        (x_next, W_next), (u0,) = rk4_step(lambda xw, ts, ww: F(xw[0], xw[1], ww, ts), (x, W),
                                           dt, t=t, args=(w,))
        if s.weight_bound is not None:
            W_next = ca.fmin(ca.fmax(W_next, -s.weight_bound), s.weight_bound)
        self.rk4_step = ca.Function("rk4_step", [x, W, w, t, dt], [x_next, W_next, u0],
                                    ["x", "W", wn, "t", "dt"], ["x_next", "W_next", "u"])
        # the critic at a lower rate than the control sample: one explicit Euler step of h
        h = ca.SX.sym("h")
        W_step = W + h * W_dot
        if s.weight_bound is not None:
            W_step = ca.fmin(ca.fmax(W_step, -s.weight_bound), s.weight_bound)
        self.critic_step = ca.Function("critic_step", [x, W, w, h], [W_step],
                                       ["x", "W", wn, "h"], ["W_next"])
        self._loops: dict[int, ca.Function] = {}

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
            elif ext.gain == "nlms":
                lines.append(f"Normalised least-mean-squares gain, α = {ext.rate:g} 1/s, "
                             f"ν = {ext.normalization:g} (no extra state, no solve):")
                law = (r"\dot W_{ext} = -\alpha \frac{\sum_i \omega_i \delta_i / \rho_i}"
                       r"{\sum_i \omega_i^\top \omega_i / \rho_i}")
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
