"""The closed-loop costs and the comparison of issue 4: ADP, frozen ADP, LQR and NMPC against J*.

This module *computes*: the closed loops on the plant (:func:`closed_loop_cost`, the
receding-horizon NMPC of :func:`rhc_closed_loop`), one scenario (:func:`compare_scenario`) and
several (:func:`run_compare`, which returns a
:class:`~wmr_symbolic.studies.compare_result.CompareResult`).  The benchmark problem and its
references (the LQR design, ``J*``) are in :mod:`wmr_symbolic.studies.benchmark_problem`; the
Markdown, JSON and plots in :mod:`wmr_symbolic.studies.compare_report`.

Apples to apples
----------------
Every closed-loop cost is ``int_0^T (x^T Q x + u_r^T R u_r) dt + x(T)^T P x(T)`` with the same
``T``, ``Q``, ``R``, ``P`` and initial plant state; ``J*`` is the optimum of the same functional
over piecewise-constant ``u_r`` (intervals ``h``).  Any closed loop on the nominal plant is a
feasible control of that problem, so up to the zero-order-hold restriction (the
*discretisation gap*, estimated as ``J*(h) - J*(h/2)`` and extrapolated) and the integrator
error no closed loop can be below ``J*``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from wmr_symbolic.core.errors import ConfigError, NumericalFailure, ParameterError
from wmr_symbolic.engines.basis import quadratic_basis
from wmr_symbolic.engines.nmpc import NMPCSettings
from wmr_symbolic.engines.rhc import RecedingHorizonNMPC, StepRecord
from wmr_symbolic.robot.model import build_model
from wmr_symbolic.robot.scenarios import BUILTIN, ScenarioConfig
from wmr_symbolic.studies.benchmark_problem import (
    BenchmarkModel,
    CompareSettings,
    LQRDesign,
    OptimalCost,
    benchmark_model,
    heading_guess,
    lqr_design,
    optimal_cost,
)
from wmr_symbolic.studies.compare_result import CompareResult

__all__ = ["CompareSettings", "DEFAULT_SCENARIOS", "RHCRun", "rhc_closed_loop", "closed_loop_cost",
           "COMPARE_KEYS", "compare_scenario", "check_scenarios", "progress_steps",
           "CompareResult", "run_compare"]

#: Scenarios compared by default: every built-in one.  For the disturbed ones the closed loops
#: run with slip and τ_d (same observer for every controller) while J* is the optimum of the
#: nominal benchmark problem, so their ratios are not bounded below by 1.
DEFAULT_SCENARIOS = tuple(BUILTIN)


# ---------------------------------------------------------------------------------------------
# closed loops
# ---------------------------------------------------------------------------------------------
def _scored_config(cfg: ScenarioConfig, *, pose0=None, W0=None, learning=None) -> ScenarioConfig:
    c = replace(cfg.controller, compensate_nominal=True)
    if learning is not None:
        c = replace(c, learning=learning)
    ch = {"controller": c}
    if pose0 is not None:
        ch["pose0"] = tuple(pose0)
    if W0 is not None:
        ch["W0"] = tuple(float(w) for w in W0)
    return replace(cfg, **ch)


def closed_loop_cost(*, cfg: ScenarioConfig, design: LQRDesign, policy=None, jit: bool = True) -> dict:
    """Run ``WMRClosedLoop`` (compensate_nominal=True) and score it.

    Parameters
    ----------
    cfg : ScenarioConfig
        Already prepared (pose0, W0, learning).
    design : LQRDesign
        Terminal weight ``P``.
    policy : casadi.Function, optional
        Replaces the critic (e.g. ``design.policy``).
    jit : bool

    Returns
    -------
    dict
        ``cost`` (running + terminal), ``running_cost``, ``terminal_cost``, ``status``,
        ``final_weights``, ``wall_time``, ``result`` (SimulationResult).
    """
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    loop = WMRClosedLoop(cfg, jit=jit, policy=policy)
    res = loop.simulate()
    xT = res.x[-1]
    run = float(res.metrics["cost"])
    term = float(xT @ design.P @ xT)
    return {"cost": run + term, "running_cost": run, "terminal_cost": term, "status": res.status,
            "failure": res.metrics["failure"], "final_weights": [float(w) for w in res.W[-1]],
            "wall_time": float(res.metrics["wall_time"]), "result": res, "loop": loop}


@dataclass(frozen=True, kw_only=True, eq=False)
class RHCRun:
    """A receding-horizon NMPC closed loop over the plant.

    Attributes
    ----------
    cost, running_cost, terminal_cost : float
    status : str
        ``"ok"``, ``"solver_failed"`` (first failed solve ends the run; its cost is not used)
        or a plant failure cause.
    failure : str or None
    t : numpy.ndarray (K,)
    x : numpy.ndarray (K, 4)
    u_r : numpy.ndarray (K-1, 2)
    solve_times : numpy.ndarray
    iterations : numpy.ndarray
    statuses : tuple of str
    """

    cost: float | None
    running_cost: float | None
    terminal_cost: float | None
    status: str
    failure: str | None
    t: np.ndarray
    x: np.ndarray
    u_r: np.ndarray
    solve_times: np.ndarray
    iterations: np.ndarray
    statuses: tuple


def _hold_function(cfg: ScenarioConfig, *, sample: float, dt_sim: float) -> tuple:
    """``hold(z, u_r, t0) -> (z_next, x_end, tau_max)``: plant + observer + cost over one sample.

    ``z = (xp (5), eta (2), J (1))``; ``u_r`` is held, the compensation
    ``u_d = -Z^{-1}(d_nominal + d_hat)`` is continuous (as in :class:`WMRClosedLoop` with
    ``compensate_nominal=True``); fixed-step RK4 with ``dt_sim``.

    Returns
    -------
    (casadi.Function, casadi.Function, observer)
        ``hold`` (expanded), ``meas_x(z, t) -> x`` (4,) and the observer of ``cfg``.
    """
    from wmr_symbolic.robot.closedloop import controller_parts
    m = build_model()
    adp, obs = controller_parts(cfg)
    p_true = ca.DM(cfg.plant_params.vector())
    p_nom = ca.DM(cfg.params.vector())
    z, ur, t = ca.SX.sym("z", 8), ca.SX.sym("u_r", 2), ca.SX.sym("t")
    ref = cfg.reference.expression(t)
    sr, sa, td = cfg.disturbance.expression(t)
    xp, eta = z[0:5], z[5:7]
    prate = m.pose_rate(xp, sr, p_true)
    x = m.error_state_from_pose(xp[0:3], prate, ref, p_nom)
    omega = prate[2]
    w_obs = ca.vertcat(omega, m.d_nominal(xp, ref, p_nom))
    d_hat = obs.d_hat(x, eta)
    tau = ur + obs.compensation(x, d_hat, w_obs)
    zdot = ca.vertcat(m.plant_rhs(xp, tau, td, sr, sa, p_true), obs.eta_rate(x, tau, eta, w_obs),
                      ca.bilin(ca.DM(cfg.controller.Q), x, x) + ca.bilin(ca.DM(cfg.controller.R), ur, ur))
    rhs = ca.Function("rhs", [z, ur, t], [zdot, x, ca.mmax(ca.fabs(tau))])
    h = ca.SX.sym("h")
    k1, _, tm = rhs(z, ur, t)
    k2 = rhs(z + h / 2 * k1, ur, t + h / 2)[0]
    k3 = rhs(z + h / 2 * k2, ur, t + h / 2)[0]
    k4 = rhs(z + h * k3, ur, t + h)[0]
    step = ca.Function("step", [z, ur, t, h], [z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), tm])
    n = int(round(sample / dt_sim))
    Z = ca.MX.sym("z", 8)
    U = ca.MX.sym("u_r", 2)
    T0 = ca.MX.sym("t0")
    zz, tmax = Z, 0
    for k in range(n):
        zz, tm = step(zz, U, T0 + k * dt_sim, dt_sim)
        tmax = ca.fmax(tmax, tm)
    x_end = rhs(zz, U, T0 + n * dt_sim)[1]
    meas_x = ca.Function("meas_x", [z, t], [x])
    return ca.Function("hold", [Z, U, T0], [zz, x_end, tmax], ["z", "u_r", "t0"],
                       ["z_next", "x", "tau_max"]).expand(), meas_x, obs


def rhc_closed_loop(*, cfg: ScenarioConfig, bm: BenchmarkModel, design: LQRDesign,
                    settings: CompareSettings, pose0=None, progress=None) -> RHCRun:
    """Receding-horizon NMPC over the plant at ``1/settings.interval`` Hz (zero-order hold).

    The plant (with the scenario's disturbance, if any) and the observer are integrated with
    RK4 at the scenario's ``dt`` between samples (:func:`_hold_function`); at each sample the
    controller measures ``s = (x, theta, t)`` and solves the OCP of horizon
    ``settings.rhc_horizon`` (warm started by shifting).  A failed solve ends the run with
    status ``solver_failed``; its control is never applied.

    Returns
    -------
    RHCRun
    """
    cfg = _scored_config(cfg, pose0=pose0)
    h = settings.interval
    N = int(round(settings.rhc_horizon / h))
    steps = int(round(cfg.t_final / h))
    if abs(steps * h - cfg.t_final) > 1e-9 * cfg.t_final:
        raise ParameterError(f"interval: expected t_final = {cfg.t_final:g} s to be a multiple of "
                             f"{h:g} s")
    P_aug = np.zeros((6, 6))
    P_aug[:4, :4] = design.P
    ctrl = RecedingHorizonNMPC(F=bm.F, Q=bm.Q_aug, R=cfg.controller.R, P_terminal=P_aug,
                               settings=NMPCSettings(horizon=N * h, intervals=N,
                                                     substeps=settings.substeps,
                                                     solver=settings.solver, tol=settings.tol),
                               raise_on_failure=False)
    hold, meas_x, obs = _hold_function(cfg, sample=h, dt_sim=cfg.dt)
    xp0 = np.r_[cfg.pose0, cfg.wheel_speeds0]
    x0 = np.array(meas_x(np.r_[xp0, 0, 0, 0], 0.0)).ravel()
    eta0 = np.ravel(obs.eta0_for(x0=x0, d_hat0=np.array(cfg.d_hat0)))
    z = np.r_[xp0, eta0, 0.0]
    xs, us = [x0], []
    status, failure = "ok", None
    for k in range(steps):
        t = k * h
        s = np.r_[np.array(meas_x(z, t)).ravel(), z[2], t]
        if k == 0:
            N_ = ctrl.settings.intervals
            ctrl._raw = None
            z0 = ctrl.ocp.pack(heading_guess(bm, cfg, s, N_, h), np.zeros((N_, 2)))
            res, raw = ctrl.ocp.solve(x0=s, z0=z0, raise_on_failure=False)
            ctrl.history.append(StepRecord(status=res.status, success=res.success,
                                           iterations=res.iterations, solve_time=res.solve_time,
                                           cost=res.cost, warm_started=False))
            if res.success:
                ctrl._raw = raw
            u = np.array(res.u[0])
        else:
            u = ctrl.step(x=s)
        rec = ctrl.history[-1]
        if not rec.success:
            status = "solver_failed"
            failure = (f"{settings.solver} returned {rec.status!r} after {rec.iterations} "
                       f"iterations at t = {t:.3g} s")
            break
        zn, xe, tmax = hold(z, u, t)
        zn = np.array(zn).ravel()
        if not np.all(np.isfinite(zn)):
            status, failure = "non_finite_state", f"plant state non-finite at t = {t + h:.3g} s"
            break
        if float(tmax) > cfg.controller.torque_bound:
            status, failure = "torque_bound", f"|tau| = {float(tmax):.3g} N m at t ~ {t:.3g} s"
            break
        z = zn
        xs.append(np.array(xe).ravel())
        us.append(u)
        if progress is not None:
            progress(k + 1, steps)
    x_arr = np.array(xs)
    hist = ctrl.history
    if status == "ok":
        run = float(z[7])
        term = float(x_arr[-1] @ design.P @ x_arr[-1])
        cost = run + term
    else:
        run = term = cost = None
    return RHCRun(cost=cost, running_cost=run, terminal_cost=term, status=status, failure=failure,
                  t=np.arange(len(xs)) * h, x=x_arr, u_r=np.array(us).reshape(-1, 2),
                  solve_times=np.array([r.solve_time if r.solve_time is not None else -1.0
                                        for r in hist]),
                  iterations=np.array([r.iterations for r in hist]),
                  statuses=tuple(r.status for r in hist))


# ---------------------------------------------------------------------------------------------
# one scenario, the report
# ---------------------------------------------------------------------------------------------
#: Documented keys of ``compare.json`` (per scenario unless marked).
COMPARE_KEYS = {
    "horizon_s": "T = the scenario's t_final [s]; every cost is int_0^T (x'Qx + u_r'R u_r) dt "
                 "+ x(T)' P x(T) with the LQR P",
    "interval_s": "shooting interval h of J* and sampling period of the RHC [s]",
    "lqr": "K (2x4), P (4x4), weights (quadratic basis), omega_ref [rad/s], Riccati residuals",
    "initial_states": "list, one entry per initial pose: pose0, s0 = (x, theta, t), costs "
                      "{J_star, J_ADP, J_ADP_frozen, J_LQR, J_NMPC, J_LQR_quadratic}, ratios "
                      "(cost / J_star), critic value W'Phi(x0) (learned) and x0'Px0, statuses; "
                      "null = not computed (the reason is in 'notes')",
    "J_star_check": "own x0 only: J*(2T) and the relative change of the doubling; J*(h/2) and the "
                    "discretisation-gap estimate J*(h) - J*(h/2) and the Richardson "
                    "extrapolation J*(h/2) - gap/3 (O(h^2) zero-order-hold error)",
    "rhc": "own x0 only: status, solve-time median/max [s], mean iterations, number of failed "
           "solves (a failed solve ends the run and its cost is null)",
    "hjb_residual": "statistics of adp.hjb_residual(x, W, omega_ref) on sampled states for the "
                    "learned weights and for the LQR weights: mean |r|, median |r|, p95 |r|, max |r|, "
                    "and the same relative to x'Qx + u_r'R u_r",
    "weights": "learned (final, own x0) and LQR quadratic-basis weights, and their labels",
    "notes": "strings: what was not computed and why; caveats",
}


def _oc_dict(oc: OptimalCost | None):
    if oc is None:
        return None
    return {"cost": oc.cost, "running_cost": oc.running_cost, "terminal_cost": oc.terminal_cost,
            "regularization": oc.regularization, "horizon_s": oc.horizon, "interval_s": oc.interval,
            "status": oc.status, "iterations": oc.iterations, "solve_time_s": oc.solve_time,
            "build_time_s": oc.build_time}


def _stats(a):
    a = np.abs(np.asarray(a, dtype=float))
    return {"mean": float(a.mean()), "median": float(np.median(a)),
            "p95": float(np.percentile(a, 95)), "max": float(a.max())}


def _hjb_stats(cfg, design, W_learned, *, samples, seed):
    from wmr_symbolic.robot.closedloop import controller_parts
    adp, _ = controller_parts(_scored_config(cfg))
    rng = np.random.default_rng(seed)
    X = np.column_stack([rng.uniform(-0.2, 0.5, samples), rng.uniform(-0.5, 0.5, samples),
                         rng.uniform(-0.5, 0.5, samples), rng.uniform(-0.5, 0.5, samples)])
    Q, R = cfg.controller.Q, cfg.controller.R
    out, raw = {}, {}
    pol = adp.policy.map(samples)
    res_f = adp.hjb_residual.map(samples)
    for name, W in (("learned", np.asarray(W_learned)), ("lqr", design.weights)):
        r = np.array(res_f(X.T, W, design.omega_ref)).ravel()
        u = np.array(pol(X.T, W, design.omega_ref)).T
        scale = np.einsum("ij,jk,ik->i", X, Q, X) + np.einsum("ij,jk,ik->i", u, R, u)
        out[name] = {"absolute": _stats(r), "relative": _stats(r / scale)}
        raw[name] = r / scale
    return out, raw


def _disturbed(cfg: ScenarioConfig) -> bool:
    """Whether the closed loops of ``cfg`` run on a disturbed plant (slip, tau_d or scaling)."""
    return cfg.disturbance.active or bool(cfg.plant_scale)


def _initial_poses(cfg: ScenarioConfig, settings: CompareSettings) -> list[tuple]:
    """The scenario's own pose first, then the extra poses that differ from it."""
    return [tuple(cfg.pose0)] + [p for p in settings.extra_poses if tuple(p) != tuple(cfg.pose0)]


def compare_scenario(*, cfg: ScenarioConfig, settings: CompareSettings | None = None,
                     progress=None, with_rhc: bool = True) -> tuple[dict, dict]:
    """Compare ADP, frozen ADP, LQR, NMPC and J* on one scenario.

    Parameters
    ----------
    cfg : ScenarioConfig
    settings : CompareSettings, optional
    progress : callable, optional
        ``progress(note)`` called after each unit of work.
    with_rhc : bool
        Run the receding-horizon closed loop (own initial state only).

    Returns
    -------
    report : dict
        JSON-ready, see :data:`COMPARE_KEYS`.
    arrays : dict
        Data for the plots (slices, residuals).
    """
    settings = settings or CompareSettings()
    tick = progress or (lambda note: None)
    disturbed = _disturbed(cfg)
    bm = benchmark_model(cfg, eps=settings.eps)
    design = lqr_design(cfg)
    notes = []
    if disturbed:
        notes.append("disturbed plant: J* is the optimum of the *nominal* benchmark problem and "
                     "is no lower bound here; ratios only show how far the disturbance pushes "
                     "each controller (all use the same observer and compensation)")
    cache: dict = {}
    poses = _initial_poses(cfg, settings)
    entries, W_own = [], None
    for i, pose in enumerate(poses):
        own = i == 0
        xp0 = np.r_[pose, cfg.wheel_speeds0]
        s0 = np.array(bm.state_from_plant(xp0, 0.0)).ravel()
        try:
            js = optimal_cost(cfg=cfg, s0=s0,
                              settings=replace(settings, gap_check=settings.gap_check and own),
                              bm=bm, design=design, check_doubling=own, solver_cache=cache)
        except NumericalFailure as exc:
            if own:
                raise
            notes.append(f"pose {list(pose)}: J* solve failed ({exc}); pose skipped, not used")
            tick("J* failed")
            tick("skipped")
            continue
        tick("J*")
        adp = closed_loop_cost(cfg=_scored_config(cfg, pose0=pose), design=design)
        W = adp["final_weights"]
        frozen = closed_loop_cost(cfg=_scored_config(cfg, pose0=pose, W0=W, learning=False),
                                  design=design)
        lq = closed_loop_cost(cfg=_scored_config(cfg, pose0=pose, learning=False), design=design,
                              policy=design.policy)
        tick("closed loops")
        rhc = None
        if with_rhc and own:
            rhc = rhc_closed_loop(cfg=cfg, bm=bm, design=design, settings=settings, pose0=pose)
            tick("RHC")
        if own:
            W_own = W
        J = js["J_star"].cost
        costs = {"J_star": J,
                 "J_ADP": adp["cost"] if adp["status"] == "ok" else None,
                 "J_ADP_frozen": frozen["cost"] if frozen["status"] == "ok" else None,
                 "J_LQR": lq["cost"] if lq["status"] == "ok" else None,
                 "J_NMPC": rhc.cost if rhc is not None else None,
                 "J_LQR_quadratic": float(s0[:4] @ design.P @ s0[:4])}
        ratios = {k: (None if v is None else v / J) for k, v in costs.items() if k != "J_star"}
        from wmr_symbolic.robot.closedloop import controller_parts
        adp_parts, _ = controller_parts(_scored_config(cfg))
        entry = {"pose0": list(pose), "s0": [float(v) for v in s0], "costs": costs, "ratios": ratios,
                 "critic_value_learned": float(adp_parts.critic_value(s0[:4], W)),
                 "statuses": {"ADP": adp["status"], "ADP_frozen": frozen["status"],
                              "LQR": lq["status"], "NMPC": None if rhc is None else rhc.status,
                              "J_star": js["J_star"].status},
                 "final_weights": W}
        if own:
            e_half = js["J_star_half_h"]
            gap = None if e_half is None else J - e_half.cost
            entry["J_star_check"] = {
                "J_star": _oc_dict(js["J_star"]), "J_star_2T": _oc_dict(js["J_star_2T"]),
                "doubling_relative_change": js["doubling_relative_change"],
                "J_star_half_h": _oc_dict(e_half), "discretization_gap": gap,
                "J_star_extrapolated": None if gap is None else e_half.cost - gap / 3}
            if rhc is not None:
                ok = rhc.solve_times[rhc.solve_times >= 0]
                entry["rhc"] = {"status": rhc.status, "failure": rhc.failure,
                                "solver": settings.solver, "horizon_s": settings.rhc_horizon,
                                "sample_s": settings.interval,
                                "solve_time_median_s": float(np.median(ok[1:] if ok.size > 1 else ok)),
                                "solve_time_max_s": float(ok.max()),
                                "first_solve_time_s": float(ok[0]),
                                "iterations_mean": float(rhc.iterations.mean()),
                                "failed_solves": int(sum(s not in ("Solve_Succeeded",)
                                                         for s in rhc.statuses)),
                                "steps": int(len(rhc.statuses))}
        else:
            notes.append(f"pose {list(pose)}: NMPC closed loop, J*(2T) and J*(h/2) computed for "
                         "the scenario's own initial state only (run time)")
        entries.append(entry)
    hjb, hjb_raw = _hjb_stats(cfg, design, W_own, samples=settings.hjb_samples, seed=settings.seed)
    tick("HJB")
    # value-function slices through the own x0 direction: x0 = a * e_i (theta = 0, t = 0)
    slices = {}
    if settings.slice_points and not disturbed:
        from wmr_symbolic.robot.closedloop import controller_parts
        adp_parts, _ = controller_parts(_scored_config(cfg))
        for idx, lo, hi in ((0, -0.2, 0.5), (1, -0.5, 0.5)):
            a = np.linspace(lo, hi, settings.slice_points)
            js_v, adp_v, lqr_v = [], [], []
            for ai in a:
                s0 = np.zeros(6)
                s0[idx] = ai
                s0[4] = cfg.reference.heading
                try:
                    js_v.append(optimal_cost(cfg=cfg, s0=s0, settings=replace(settings, gap_check=False),
                                             bm=bm, design=design, check_doubling=False,
                                             solver_cache=cache)["J_star"].cost)
                except NumericalFailure as exc:
                    notes.append(f"slice x[{idx}] = {ai:.3g}: J* solve failed ({exc}); plotted as gap")
                    js_v.append(np.nan)  # plot only; never written to JSON
                adp_v.append(float(adp_parts.critic_value(s0[:4], W_own)))
                lqr_v.append(float(s0[:4] @ design.P @ s0[:4]))
            slices[idx] = {"a": a, "J_star": np.array(js_v), "ADP": np.array(adp_v),
                           "LQR": np.array(lqr_v)}
            tick("slice")
    report = {"scenario": cfg.name, "horizon_s": cfg.t_final, "interval_s": settings.interval,
              "disturbed": disturbed,
              "lqr": {"omega_ref": design.omega_ref, "K": design.K.tolist(), "P": design.P.tolist(),
                      "weights": design.weights.tolist(),
                      "riccati_residual": design.riccati_residual,
                      "riccati_residual_relative": design.riccati_residual_relative},
              "initial_states": entries, "hjb_residual": hjb,
              "weights": {"labels": list(quadratic_basis(4).labels), "learned": W_own,
                          "lqr": design.weights.tolist()},
              "model_consistency_error": bm.consistency_error, "notes": notes}
    return report, {"slices": slices, "hjb": hjb_raw}


# ---------------------------------------------------------------------------------------------
# several scenarios
# ---------------------------------------------------------------------------------------------
def check_scenarios(*, scenarios, name: str = "scenarios") -> tuple[str, ...]:
    """Check scenario names against :data:`wmr_symbolic.robot.scenarios.BUILTIN`.

    Parameters
    ----------
    scenarios : sequence of str
        Names to check (at least one).
    name : str
        Name of the quantity in the error message (e.g. ``"--scenarios"`` for the CLI).

    Returns
    -------
    tuple of str
        The names, in the given order.

    Raises
    ------
    ConfigError
        If a name is unknown or none is given.
    """
    names = tuple(scenarios)
    bad = [n for n in names if n not in BUILTIN]
    if bad or not names:
        raise ConfigError(f"{name}: expected names among {', '.join(BUILTIN)}, found "
                          f"{', '.join(map(repr, bad)) or 'none'}")
    return names


def _progress_steps(settings, n_poses, with_rhc, disturbed):
    n = 2 * n_poses + (1 if with_rhc else 0) + 1
    if settings.slice_points and not disturbed:
        n += 2
    return n


def progress_steps(*, scenarios, settings: CompareSettings | None = None,
                   with_rhc: bool = True) -> int:
    """Number of progress updates :func:`run_compare` makes (the total of a progress bar).

    Parameters
    ----------
    scenarios : sequence of str
        Built-in scenario names (checked by :func:`check_scenarios`).
    settings : CompareSettings, optional
    with_rhc : bool
        As given to :func:`run_compare`.

    Returns
    -------
    int
        Per scenario: two per initial pose, one for the RHC (if run), one for the HJB statistics and,
        on the nominal plant with slices, two for the value-function slices.
    """
    settings = settings or CompareSettings()
    total = 0
    for n in check_scenarios(scenarios=scenarios):
        cfg = BUILTIN[n]
        total += _progress_steps(settings, len(_initial_poses(cfg, settings)), with_rhc,
                                 _disturbed(cfg))
    return total


def run_compare(*, scenarios=DEFAULT_SCENARIOS, settings: CompareSettings | None = None,
                progress=None, with_rhc: bool = True) -> CompareResult:
    """Run :func:`compare_scenario` for several built-in scenarios.

    Parameters
    ----------
    scenarios : sequence of str
        Names in :data:`wmr_symbolic.robot.scenarios.BUILTIN`.
    settings : CompareSettings, optional
    progress : wmr_symbolic.core.progress.Progress, optional
        Updated :func:`progress_steps` times.
    with_rhc : bool
        Run the receding-horizon NMPC closed loop of each scenario (own initial state only);
        without it ``J_NMPC`` is null.

    Returns
    -------
    CompareResult
        ``report = {"settings": ..., "scenarios": {name: report}, "keys": COMPARE_KEYS}`` and
        ``arrays = {name: arrays}`` for the plots.
    """
    settings = settings or CompareSettings()
    names = check_scenarios(scenarios=scenarios)
    rep = {"settings": {k: getattr(settings, k) for k in settings.__dataclass_fields__},
           "scenarios": {}, "keys": COMPARE_KEYS}
    arrays = {}
    for name in names:
        cfg = BUILTIN[name]
        def tick(note, _n=name):
            if progress is not None:
                progress.update(1, f"{_n}: {note}")
        rep["scenarios"][name], arrays[name] = compare_scenario(cfg=cfg, settings=settings,
                                                                progress=tick, with_rhc=with_rhc)
    return CompareResult(report=rep, arrays=arrays)
