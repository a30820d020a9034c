"""Plain numpy + scipy baseline of the WMR closed loop (speed reference for ``wmr bench``).

The same closed loop as :class:`wmr_symbolic.robot.closedloop.WMRClosedLoop` (plant with slip and
τ_d, online ADP (18)/(19), observer (22)/(21)), written the straightforward way: numeric model
functions from :func:`sympy.lambdify` on the sympy source of truth
(:func:`wmr_symbolic.robot.derivation.derive`), the signals, the quadratic basis and the controller in
numpy, and the time loop in :func:`scipy.integrate.solve_ivp` (adaptive, one Python call of the
right-hand side per stage).  No CasADi is used in :func:`simulate_baseline`.

Simulation state ``z = (xp (5), W (10), eta (2), J (1))`` as in :mod:`wmr_symbolic.robot.closedloop`
(:func:`~wmr_symbolic.robot.plant.state_layout` of 10 weights).  The baseline has the quadratic
basis only (its Jacobian is written by hand); another ``controller.critic`` is an error.

What is evaluated where (``p_nom`` = ``config.params``, ``p_true`` = ``config.plant_params``):

* plant: ``pose_rate`` of (1) and v̇ = −M⁻¹ (residual of (2) at v̇ = 0, ω = ω(v, μ̇)), with
  ``p_true``;
* measurement: the error state x = (e_p, ė_p + λ e_p) of what the controller measures.  e_p (3)
  uses the nominal L; ė_p = κ v + ξ1 (4) uses the nominal L and the *true* kinematic parameters
  r, b (κ and ξ1 only contain L, r, b: r, b enter through the measured pose rate), so it equals
  the derivative of e_p along the measured pose rate, as in ``error_state_from_pose``.  The
  yaw rate ω is the true θ̇;
* controller model: f = (x2 − λ x1, E (x2 − λ x1)), g_u = (0, Z) with ``p_nom``;
* actuator: with ``controller.actuator = "saturate"`` the torque is clipped to
  ``±controller.torque_bound`` before the plant and the observer get it (a non-finite torque is
  passed on), as in :func:`~wmr_symbolic.robot.plant.applied_torque`.

Only the default controller options are supported (no ``compensate_nominal``, probing,
stabilizing switch or weight bound); others raise :class:`~wmr_symbolic.core.errors.ParameterError`.
"""

from __future__ import annotations

import time
from functools import lru_cache

import numpy as np
import sympy as sp
from scipy.integrate import solve_ivp

from wmr_symbolic.core.checks import as_array, check_real
from wmr_symbolic.core.errors import ParameterError, WMRTypeError
from wmr_symbolic.robot import derivation as D
from wmr_symbolic.robot.params import PARAM_NAMES
from wmr_symbolic.robot.plant import XP, state_layout
from wmr_symbolic.robot.scenarios import ScenarioConfig

__all__ = ["simulate_baseline", "numeric_model", "signals", "BaselineRHS"]

_XP = [D.x_M, D.y_M, D.theta, D.dphi_R, D.dphi_L]
#: The state layout of the baseline: the quadratic basis (10 weights).
_LAYOUT = state_layout(10)
_EP = [D.e_p1, D.e_p2]
_P = list(D.PARAMS)
_IDX = {name: i for i, name in enumerate(PARAM_NAMES)}


@lru_cache(maxsize=1)
def numeric_model() -> dict:
    """Numeric (numpy) model functions, lambdified from :func:`wmr_symbolic.robot.derivation.derive`.

    Returns
    -------
    dict of str -> callable
        Each returns a 2-D numpy array (column vectors as (k, 1)); the parameter vector ``p``
        (:meth:`WMRParams.vector`) is the last argument:

        ``M(p)`` (2×2), ``residual(xp, tau, tau_d, slip_rate, slip_acc, omega, p)`` (2×1, the
        equation of motion (2) at v̇ = 0), ``pose_rate(xp, slip_rate, p)`` (3×1),
        ``e_p(xp, ref, p)`` (2×1), ``kappa(e_p, p)`` (2×2),
        ``xi1(e_p, theta, slip_rate, ref, p)`` (2×1), ``E(e_p, omega, p)`` (2×2),
        ``Z(e_p, p)`` (2×2).
    """
    der = D.derive()
    sr, sa, ref = list(D.slip_rate), list(D.slip_acc), list(D.ref)
    tau, tau_d = list(D.tau), list(D.tau_d)

    def lam(args, expr):
        return sp.lambdify(args, expr, modules="numpy", cse=True)

    residual = der.eom_residual.subs({D.ddphi_R: 0, D.ddphi_L: 0})
    return {
        "M": lam([_P], der.M),
        "residual": lam([_XP, tau, tau_d, sr, sa, D.omega, _P], residual),
        "pose_rate": lam([_XP, sr, _P], der.pose_rate),
        "e_p": lam([_XP, ref, _P], der.e_p_expr),
        "kappa": lam([_EP, _P], der.kappa),
        "xi1": lam([_EP, D.theta, sr, ref, _P], der.xi1),
        "E": lam([_EP, D.omega, _P], der.E),
        "Z": lam([_EP, _P], der.Z),
    }


def signals(config: ScenarioConfig, t: float):
    """Reference, slip and disturbance signals at time ``t`` (numpy re-implementation).

    Same formulas as :meth:`ReferenceSpec.expression` and :meth:`DisturbanceSpec.expression`
    (derivatives written out by hand instead of by AD).

    Parameters
    ----------
    config : ScenarioConfig
    t : float
        Time [s].

    Returns
    -------
    (ref (6,), slip_rate (3,), slip_acc (3,), tau_d (2,)) : tuple of numpy.ndarray
    """
    rs = config.reference
    v, R, psi = rs.speed, rs.radius, rs.heading
    e = np.array([np.cos(psi), np.sin(psi)])
    n = np.array([-np.sin(psi), np.cos(psi)])
    start = np.array(rs.start)

    def line(tt):
        return np.r_[start + v * tt * e, v * e, 0.0, 0.0]

    def circle(tt, origin):
        w = v / R
        c = origin + R * n
        cs, sn = np.cos(w * tt), np.sin(w * tt)
        return np.r_[c - R * (n * cs - e * sn), R * w * (n * sn + e * cs), R * w * w * (n * cs - e * sn)]

    if rs.kind == "line":
        ref = line(t)
    elif rs.kind == "circle":
        ref = circle(t, start)
    else:
        ts = rs.switch_time
        ref = line(t) if t < ts else circle(t - ts, start + v * ts * e)

    ds = config.disturbance
    dt_on = t - ds.onset
    if dt_on > 0:
        g = np.exp(-dt_on ** 2)
        s, s_dot = 1.0 - g, 2.0 * dt_on * g
    else:
        s, s_dot = 0.0, 0.0
    wd, ws = ds.tau_d_frequency, ds.slip_frequency
    tau_d = s * np.array([ds.tau_d[0] * np.sin(wd * t), ds.tau_d[1] * np.cos(wd * t)])
    base = np.array([ds.slip_long[0] * np.sin(ws * t), ds.slip_long[1] * np.sin(ws * t + 1),
                     ds.slip_lat * np.sin(0.5 * ws * t)])
    base_dot = np.array([ds.slip_long[0] * ws * np.cos(ws * t),
                         ds.slip_long[1] * ws * np.cos(ws * t + 1),
                         ds.slip_lat * 0.5 * ws * np.cos(0.5 * ws * t)])
    return ref, s * base, s_dot * base + s * base_dot, tau_d


def _quadratic_basis_jacobian(x: np.ndarray) -> np.ndarray:
    """∂Φ/∂x (10×4) of the quadratic basis in :func:`wmr_symbolic.engines.basis.quadratic_basis` order."""
    out = np.zeros((10, 4))
    k = 0
    for i in range(4):
        for j in range(i, 4):
            out[k, i] += x[j]
            out[k, j] += x[i]
            k += 1
    return out


def _check_supported(config: ScenarioConfig) -> None:
    if not isinstance(config, ScenarioConfig):
        raise WMRTypeError(f"config: expected ScenarioConfig, found {type(config).__name__}")
    c = config.controller
    bad = []
    if c.compensate_nominal:
        bad.append("compensate_nominal = true")
    if c.probe_amplitude > 0:
        bad.append(f"probe_amplitude = {c.probe_amplitude:g}")
    if c.stabilizing_switch:
        bad.append("stabilizing_switch = true")
    if c.weight_bound is not None:
        bad.append(f"weight_bound = {c.weight_bound:g}")
    if not c.critic.quadratic:
        bad.append(f"critic = {c.critic.to_dict()} ({c.critic.n_weights} weights)")
    if bad:
        raise ParameterError("controller: the numpy baseline supports only the default controller "
                             "options (compensate_nominal false, no probing, no stabilizing switch, "
                             f"no weight bound, the quadratic critic basis), found {', '.join(bad)}")


class BaselineRHS:
    """Right-hand side ``z_dot = rhs(t, z)`` of the closed loop in numpy (see module docstring).

    Parameters
    ----------
    config : ScenarioConfig
        Scenario with default controller options.

    Attributes
    ----------
    nfev : int
        Number of right-hand-side evaluations so far.
    """

    def __init__(self, config: ScenarioConfig):
        _check_supported(config)
        self.config = config
        self.fn = numeric_model()
        c = config.controller
        self.p_nom = config.params.vector()
        self.p_true = config.plant_params.vector()
        # kappa, xi1 of the measurement: geometry (L) of the controller, kinematics (r, b) true
        self.p_meas = self.p_nom.copy()
        for name in ("r", "b"):
            self.p_meas[_IDX[name]] = self.p_true[_IDX[name]]
        self.lam = self.p_nom[_IDX["lam"]]
        self.Minv_true = np.linalg.inv(self.fn["M"](self.p_true))
        self.Q, self.R = c.Q, c.R
        self.Rinv = np.linalg.inv(c.R)
        self.alpha1, self.alpha2 = c.alpha1, c.alpha2
        self.k_obs = c.observer_gain
        self.saturate = c.actuator == "saturate"
        self.torque_bound = c.torque_bound
        self.learning = c.learning
        self.nfev = 0

    def measure(self, xp, ref, slip_rate):
        """Error state x (4,) and yaw rate ω the controller measures, and the pose rate (3,)."""
        fn = self.fn
        prate = fn["pose_rate"](xp, slip_rate, self.p_true)[:, 0]
        e_p = fn["e_p"](xp, ref, self.p_nom)[:, 0]
        e_dot = (fn["kappa"](e_p, self.p_meas) @ xp[3:5]
                 + fn["xi1"](e_p, xp[2], slip_rate, ref, self.p_meas)[:, 0])
        return np.r_[e_p, e_dot + self.lam * e_p], prate[2], prate

    def __call__(self, t, z):
        self.nfev += 1
        fn = self.fn
        xp, W, eta = z[XP], z[_LAYOUT.W], z[_LAYOUT.eta]
        ref, sr, sa, td = signals(self.config, t)
        x, omega, prate = self.measure(xp, ref, sr)
        e_p, x2 = x[0:2], x[2:4]
        # controller model f, g_u (nominal parameters)
        E = fn["E"](e_p, omega, self.p_nom)
        Z = fn["Z"](e_p, self.p_nom)
        s = x2 - self.lam * e_p
        f = np.r_[s, E @ s]
        g = np.vstack([np.zeros((2, 2)), Z])
        # critic: policy (19) and update law (18)
        Phi_x = _quadratic_basis_jacobian(x)
        u_r = -0.5 * self.Rinv @ (g.T @ (Phi_x.T @ W))
        sigma = Phi_x @ (f + g @ u_r)
        cost = x @ self.Q @ x + u_r @ self.R @ u_r
        if self.learning:
            W_dot = (-self.alpha1 * sigma / (sigma @ sigma + 1.0) ** 2 * (sigma @ W + cost)
                     + 0.5 * self.alpha2 * Phi_x @ (g @ (self.Rinv @ (g.T @ x))))
        else:
            W_dot = np.zeros(10)
        # observer (22) with rho = k x2 and compensation (21)
        d_hat = eta + self.k_obs * x2
        tau = u_r - np.linalg.solve(Z, d_hat)
        if self.saturate and np.all(np.isfinite(tau)):   # the actuator: plant and observer
            tau = np.clip(tau, -self.torque_bound, self.torque_bound)   # get the applied torque
        eta_dot = -self.k_obs * (d_hat + f[2:4] + Z @ tau)
        # plant
        rest = fn["residual"](xp, tau, td, sr, sa, omega, self.p_true)[:, 0]
        v_dot = -self.Minv_true @ rest
        return np.r_[prate, v_dot, W_dot, eta_dot, cost]

    def z0(self) -> np.ndarray:
        """Initial state: pose, wheel speeds, W0, η0 = d̂0 − k x2(0), J = 0."""
        cfg = self.config
        xp0 = np.r_[cfg.pose0, cfg.wheel_speeds0]
        ref0, sr0, _, _ = signals(cfg, 0.0)
        x0, _, _ = self.measure(xp0, ref0, sr0)
        return np.r_[xp0, cfg.W0, np.asarray(cfg.d_hat0) - self.k_obs * x0[2:4], 0.0]


def _breakpoints(config: ScenarioConfig) -> list[float]:
    """Times in (0, t_final) where a signal is not smooth (integration restarts there)."""
    pts = set()
    if config.disturbance.active and 0 < config.disturbance.onset < config.t_final:
        pts.add(config.disturbance.onset)
    if config.reference.kind == "switch" and config.reference.switch_time < config.t_final:
        pts.add(config.reference.switch_time)
    return sorted(pts)


def simulate_baseline(config: ScenarioConfig, *, method: str = "RK45", rtol: float = 1e-8,
                      atol: float = 1e-10, t_eval=None) -> dict:
    """Simulate the closed loop with :func:`scipy.integrate.solve_ivp` (numpy right-hand side).

    The integration is restarted at the disturbance onset and at the reference switch (where
    signals are not smooth), so the adaptive solver does not step across a kink.

    Parameters
    ----------
    config : ScenarioConfig
        Scenario (default controller options only, see the module docstring).
    method : str
        ``solve_ivp`` method (e.g. ``"RK45"``, ``"DOP853"``, ``"LSODA"``).
    rtol, atol : float
        ``solve_ivp`` tolerances.
    t_eval : array_like, optional
        Increasing output times in [0, t_final]; default the fixed-step grid
        ``0, dt, ..., t_final`` of :meth:`WMRClosedLoop.simulate`.

    Returns
    -------
    dict
        ``t`` (K,), ``z`` (K, 18), ``xp`` (K, 5), ``W`` (K, 10), ``eta`` (K, 2), ``J`` (K,),
        ``wall_time`` [s] (the ``solve_ivp`` calls only), ``build_time`` [s] (lambdify etc.),
        ``nfev`` (right-hand-side evaluations), ``status`` (``"ok"`` or ``"solver_failed"``),
        ``message``, ``method``, ``rtol``, ``atol``.  On failure the arrays stop at the last
        output time reached; nothing non-finite is returned.

    Raises
    ------
    ParameterError
        Unsupported controller options, bad tolerances or ``t_eval`` outside [0, t_final].
    WMRTypeError
        ``config`` is not a ScenarioConfig.
    """
    _check_supported(config)
    rtol = check_real(rtol, "rtol", positive=True)
    atol = check_real(atol, "atol", positive=True)
    if not isinstance(method, str):
        raise WMRTypeError(f"method: expected a solve_ivp method name, found {method!r}")
    T = config.t_final
    if t_eval is None:
        t_eval = np.arange(config.steps + 1) * config.dt
    else:
        t_eval = as_array(t_eval, "t_eval", (-1,))
        if t_eval.size == 0 or t_eval[0] < 0 or t_eval[-1] > T * (1 + 1e-12) or np.any(
                np.diff(t_eval) <= 0):
            raise ParameterError(f"t_eval: expected increasing times in [0, {T:g}], found "
                                 f"{t_eval.size} values in [{t_eval.min():g}, {t_eval.max():g}]")
        t_eval = np.minimum(t_eval, T)
    tb = time.perf_counter()
    rhs = BaselineRHS(config)
    z = rhs.z0()
    build = time.perf_counter() - tb
    edges = [0.0] + _breakpoints(config) + [T]
    ts, zs = [], []
    status, message = "ok", "reached t_final"
    t0 = time.perf_counter()
    for k, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
        sel = (t_eval >= a) & (t_eval <= b) if k == 0 else (t_eval > a) & (t_eval <= b)
        sol = solve_ivp(rhs, (a, b), z, method=method, rtol=rtol, atol=atol, t_eval=t_eval[sel])
        good = np.all(np.isfinite(sol.y), axis=0)
        ts.append(sol.t[good])
        zs.append(sol.y[:, good])
        if sol.status != 0 or not good.all():
            status, message = "solver_failed", f"solve_ivp stopped on [{a:g}, {b:g}] s: {sol.message}"
            break
        # state at the segment end (the last t_eval point need not be b)
        z = _end_state(rhs, sol, a, b, z, method, rtol, atol)
        if not np.all(np.isfinite(z)):
            status, message = "solver_failed", f"non-finite state at t = {b:g} s"
            break
    wall = time.perf_counter() - t0
    t = np.concatenate(ts)
    Zt = np.hstack(zs).T
    return dict(t=t, z=Zt, xp=Zt[:, XP], W=Zt[:, _LAYOUT.W], eta=Zt[:, _LAYOUT.eta],
                J=Zt[:, _LAYOUT.J],
                wall_time=wall, build_time=build, nfev=rhs.nfev, status=status, message=message,
                method=method, rtol=rtol, atol=atol)


def _end_state(rhs, sol, a, b, z, method, rtol, atol):
    if sol.t.size and sol.t[-1] == b:
        return sol.y[:, -1]
    # t_eval missed the segment end: integrate again to b without output points (rare path)
    again = solve_ivp(rhs, (a, b), z, method=method, rtol=rtol, atol=atol)
    return again.y[:, -1]
