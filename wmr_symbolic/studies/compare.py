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

from wmr_symbolic.core.checks import check_real
from wmr_symbolic.core.errors import (
    ConfigError,
    NumericalFailure,
    ParameterError,
    WMRTypeError,
)
from wmr_symbolic.engines.basis import quadratic_basis
from wmr_symbolic.engines.evaluate import NumpyFunction
from wmr_symbolic.engines.nmpc import NMPCSettings
from wmr_symbolic.engines.rhc import RecedingHorizonNMPC
from wmr_symbolic.engines.rti import RealTimeNMPC, RTISettings
from wmr_symbolic.robot.control import control_interface, controller_parts
from wmr_symbolic.robot.model import build_model
from wmr_symbolic.robot.results import check_failures
from wmr_symbolic.robot.scenarios import BUILTIN, PRESETS, ScenarioConfig, with_preset
from wmr_symbolic.studies.benchmark_problem import (
    BenchmarkModel,
    CompareSettings,
    LQRDesign,
    OptimalCost,
    benchmark_model,
    lqr_design,
    lqr_guess,
    lqr_rollout_function,
    optimal_cost,
    problem_key,
    singularity_bound,
)
from wmr_symbolic.studies.compare_result import CompareResult

__all__ = ["CompareSettings", "DEFAULT_SCENARIOS", "RHCRun", "hold_function", "rhc_closed_loop",
           "closed_loop_cost",
           "COMPARE_KEYS", "compare_scenario", "check_scenarios", "progress_steps",
           "CompareResult", "run_compare"]

#: Scenarios compared by default: every built-in one.  For the disturbed ones the closed loops
#: run with slip and τ_d (same observer for every controller) while J* is the optimum of the
#: nominal benchmark problem, so their ratios are not bounded below by 1.
DEFAULT_SCENARIOS = tuple(BUILTIN)

#: Suffix of each preset's keys in the report (``J_ADP`` = paper, ``J_ADP_learned`` = learned).
PRESET_TAGS = tuple("" if p == "paper" else f"_{p}" for p in PRESETS)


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


def closed_loop_cost(*, cfg: ScenarioConfig | None = None, design: LQRDesign, policy=None,
                     jit: bool = True, loop=None) -> dict:
    """Run ``WMRClosedLoop`` (compensate_nominal=True) and score it.

    Parameters
    ----------
    cfg : ScenarioConfig, optional
        Already prepared (pose0, W0, learning); not needed when ``loop`` is given.
    design : LQRDesign
        Terminal weight ``P``.
    policy : casadi.Function, optional
        Replaces the critic (e.g. ``design.policy``).
    jit : bool
    loop : WMRClosedLoop, optional
        A loop built before (e.g. ``loop.with_initial_state(pose0=...)``): reused as it is, so
        that several initial states share one compiled loop.

    Returns
    -------
    dict
        ``cost`` (running + terminal), ``running_cost``, ``terminal_cost``, ``status``,
        ``failure``, ``final_weights``, ``wall_time``, ``loop`` (the run as
        :meth:`WMRClosedLoop.simulate` would score it: the same failure check and samples).
    """
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    if loop is None:
        if cfg is None:
            raise WMRTypeError("cfg: expected a ScenarioConfig when no loop is given, found None")
        loop = WMRClosedLoop(cfg, jit=jit, policy=policy)
    # the raw run, scored as SimulationResult would (same failure check, same samples) but
    # without its post-processing (disturbance, metrics), which costs more than the run
    Z, MON, wall = loop.trajectory()
    t = np.arange(Z.shape[1]) * loop.config.dt
    K, failure = check_failures(t=t, Z=Z, MON=MON, config=loop.config)
    xT = MON[4:8, min(K, MON.shape[1]) - 1]   # the controller's x at the last valid sample
    run = float(Z[17, K - 1])
    term = float(xT @ design.P @ xT)
    return {"cost": run + term, "running_cost": run, "terminal_cost": term,
            "status": "ok" if failure is None else failure.cause,
            "failure": None if failure is None else str(failure),
            "final_weights": [float(w) for w in Z[5:15, K - 1]], "wall_time": float(wall),
            "loop": loop}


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


#: Compiler flags of the RK4 step of the sampled plant (:func:`hold_function` with
#: ``compile=True``): one sample of 0.1 s (100 steps) takes 0.2 ms instead of 2.3 ms in the
#: virtual machine; the values differ from it by rounding (1 ulp seen), not more.
HOLD_FLAGS = ("-O1",)


def hold_function(cfg: ScenarioConfig, *, sample: float, dt_sim: float, compile: bool = False,
                  build_cache=None) -> tuple:
    """``hold(z, u_r, t0) -> (z_next, x, tau_max)``: plant + observer + cost over one sample.

    ``z = (xp (5), eta (2), J (1))``; ``u_r`` is held over the sample while the measurement and
    the compensation ``u_d`` are continuous, taken from the same
    :func:`wmr_symbolic.robot.control.control_interface` as every other closed loop (so with
    ``compensate_nominal``, ``u_d = -Z^{-1}(d_nominal + d_hat)`` and the nominal plant is
    system (9)); fixed-step RK4 with ``dt_sim``.

    Parameters
    ----------
    cfg : ScenarioConfig
        Scored as given (``compensate_nominal`` is *not* forced here).
    sample : float
        Hold time [s], an integer multiple of ``dt_sim``.
    dt_sim : float
        RK4 step [s].
    compile : bool
        Chain calls to the RK4 step compiled to C (:data:`HOLD_FLAGS`, one library per
        scenario: the step length and time are inputs) instead of expanding the sample into
        one SX graph for the virtual machine.
    build_cache : wmr_symbolic.core.cache.ResultCache, optional
        With ``compile``: where the compiled step is kept and found again.

    Returns
    -------
    (casadi.Function, casadi.Function, observer)
        ``hold``, ``meas_x(z, t) -> x`` (4,) and the observer of ``cfg``.
    """
    m = build_model()
    _, obs = controller_parts(cfg)
    interface = control_interface(cfg, obs)
    p_true = ca.DM(cfg.plant_params.vector())
    z, ur, t = ca.SX.sym("z", 8), ca.SX.sym("u_r", 2), ca.SX.sym("t")
    ref = cfg.reference.expression(t)
    sr, sa, td = cfg.disturbance.expression(t)
    xp, eta = z[0:5], z[5:7]
    meas = ca.vertcat(xp[0:3], m.pose_rate(xp, sr, p_true), xp[3:5])
    x, _, u_d, _, w_obs = interface(meas, ref, eta)
    tau = ur + u_d
    zdot = ca.vertcat(m.plant_rhs(xp, tau, td, sr, sa, p_true), obs.eta_rate(x, tau, eta, w_obs),
                      ca.bilin(ca.DM(cfg.controller.Q), x, x) + ca.bilin(ca.DM(cfg.controller.R), ur, ur))
    rhs = ca.Function("rhs", [z, ur, t], [zdot, x, ca.mmax(ca.fabs(tau))])
    h = ca.SX.sym("h")
    k1, _, tm = rhs(z, ur, t)
    k2 = rhs(z + h / 2 * k1, ur, t + h / 2)[0]
    k3 = rhs(z + h / 2 * k2, ur, t + h / 2)[0]
    k4 = rhs(z + h * k3, ur, t + h)[0]
    step = ca.Function("step", [z, ur, t, h], [z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), tm],
                       ["z", "u_r", "t", "h"], ["z_next", "tau_max"])
    if compile:
        from wmr_symbolic.engines.nmpc import compile_function
        step = compile_function(step, name="wmr_rhc_hold_step", flags=HOLD_FLAGS,
                                cache=build_cache)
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
    hold = ca.Function("hold", [Z, U, T0], [zz, x_end, tmax], ["z", "u_r", "t0"],
                       ["z_next", "x", "tau_max"])
    return (hold if compile else hold.expand()), meas_x, obs


def rhc_controller(*, cfg: ScenarioConfig, bm: BenchmarkModel, design: LQRDesign,
                   settings: CompareSettings, cache: dict | None = None, compile: bool = True,
                   store=None):
    """The receding-horizon controller of ``settings.rhc_mode``, reset, built once per cache.

    ``"rti"``: :class:`~wmr_symbolic.engines.rti.RealTimeNMPC` (one Gauss-Newton QP per sample,
    HPIPM, compiled linearisation); ``"exact"``: IPOPT (``settings.solver``) converged at every
    sample, :class:`~wmr_symbolic.engines.rhc.RecedingHorizonNMPC`.  Both bound ``e_p1`` by
    :func:`~wmr_symbolic.studies.benchmark_problem.singularity_bound`.  Their model is the
    shared ``bm.F_w``: every ``step`` takes ``w=bm.w`` (the reference's phase times).

    Parameters
    ----------
    cfg, bm, design, settings
        As in :func:`rhc_closed_loop`.
    cache : dict, optional
        Controllers by (mode, horizon, interval), reused (after ``reset()``) between runs of
        the same benchmark problem.
    compile : bool
        RTI: compile the Gauss-Newton stage (3 s once for the shared model ``bm.F_w``: its
        interval length is an input, so every horizon and sample time of every scenario shares
        the library; then a linearisation takes 0.23 ms instead of 2.4 ms at N = 20).
    store : wmr_symbolic.core.cache.ResultCache, optional
        Keep the compiled linearisation there (reused by the next run).
    """
    h = settings.interval
    N = int(round(settings.rhc_horizon / h))
    key = ("rhc", settings.rhc_mode, N, round(h, 12), settings.substeps, settings.solver,
           settings.tol, compile)
    if cache is not None and key in cache:
        ctrl = cache[key]
        ctrl.reset()
        return ctrl
    P_aug = np.zeros((6, 6))
    P_aug[:4, :4] = design.P
    nmpc = NMPCSettings(horizon=N * h, intervals=N, substeps=settings.substeps,
                        solver=settings.solver, tol=settings.tol, x_lb=singularity_bound(cfg))
    if settings.rhc_mode == "rti":
        ctrl = RealTimeNMPC(F=bm.F_w, Q=bm.Q_aug, R=cfg.controller.R, P_terminal=P_aug,
                            settings=RTISettings.from_nmpc(nmpc, compile=compile),
                            raise_on_failure=False, build_cache=store)
    else:
        ctrl = RecedingHorizonNMPC(F=bm.F_w, Q=bm.Q_aug, R=cfg.controller.R, P_terminal=P_aug,
                                   settings=nmpc, raise_on_failure=False)
    if cache is not None:
        cache[key] = ctrl
    return ctrl


def rhc_closed_loop(*, cfg: ScenarioConfig, bm: BenchmarkModel, design: LQRDesign,
                    settings: CompareSettings, pose0=None, progress=None,
                    cache: dict | None = None, compile: bool = True, store=None) -> RHCRun:
    """Receding-horizon NMPC over the plant at ``1/settings.interval`` Hz (zero-order hold).

    The plant (with the scenario's disturbance, if any) and the observer are integrated with
    RK4 at the scenario's ``dt`` between samples (:func:`hold_function`); at each sample the
    controller measures ``s = (x, theta, t)`` and solves the OCP of horizon
    ``settings.rhc_horizon`` (:func:`rhc_controller`: the real-time iteration, or IPOPT to
    convergence), warm started from the LQR closed loop at the first sample and by shifting
    after.  A failed solve ends the run with status ``solver_failed``; its control is never
    applied.  ``compile`` compiles the RTI stage and the plant's RK4 step (``False``: both in
    the virtual machine).  ``store`` (a :class:`~wmr_symbolic.core.cache.ResultCache`) keeps
    the compiled RTI stage and plant step for the next run; ``cache`` (a dict) keeps the
    controllers and the sampled plants (:func:`hold_function`, per scenario and sample time)
    between calls.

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
    ctrl = rhc_controller(cfg=cfg, bm=bm, design=design, settings=settings, cache=cache,
                          compile=compile, store=store)
    memo = {} if cache is None else cache
    hkey = ("hold", cfg, round(h, 12), compile)  # the sampled plant of this scenario and h
    if hkey not in memo:
        hold_f, meas_f, obs = hold_function(cfg, sample=h, dt_sim=cfg.dt, compile=compile,
                                            build_cache=store)
        memo[hkey] = NumpyFunction(hold_f), NumpyFunction(meas_f), obs
    hold, meas_x, obs = memo[hkey]
    xp0 = np.r_[cfg.pose0, cfg.wheel_speeds0]
    x0 = meas_x(np.r_[xp0, 0, 0, 0], 0.0)[0].ravel()
    eta0 = np.ravel(obs.eta0_for(x0=x0, d_hat0=np.array(cfg.d_hat0)))
    z = np.r_[xp0, eta0, 0.0]
    xs, us = [x0], []
    status, failure = "ok", None
    lo = singularity_bound(cfg)[0]
    rollout = lqr_rollout_function(bm, design, N=N, h=h, substeps=settings.substeps)
    solver_name = "RTI (hpipm)" if settings.rhc_mode == "rti" else settings.solver
    for k in range(steps):
        t = k * h
        s = np.r_[meas_x(z, t)[0].ravel(), z[2], t]
        if k == 0:  # warm start from the LQR closed loop on the prediction model
            X, U = lqr_guess(rollout, s, h=h, lower=lo)
            ctrl.initialize(x=X, u=U)
        u = ctrl.step(x=s, w=bm.w)
        rec = ctrl.history[-1]
        if not rec.success:
            status = "solver_failed"
            failure = (f"{solver_name} returned {rec.status!r} after {rec.iterations} "
                       f"iterations at t = {t:.3g} s")
            break
        zn, xe, tmax = hold(z, u, t)
        zn, tmax = zn.ravel(), float(tmax[0, 0])
        if not np.all(np.isfinite(zn)):
            status, failure = "non_finite_state", f"plant state non-finite at t = {t + h:.3g} s"
            break
        if tmax > cfg.controller.torque_bound:
            status, failure = "torque_bound", f"|tau| = {tmax:.3g} N m at t ~ {t:.3g} s"
            break
        z = zn
        xs.append(xe.ravel())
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


def _rhc_to_json(run: RHCRun) -> dict:
    out = {}
    for k in RHCRun.__dataclass_fields__:
        v = getattr(run, k)
        out[k] = (np.asarray(v).tolist() if isinstance(v, np.ndarray)
                  else list(v) if isinstance(v, tuple) else v)
    return out


def _rhc_from_json(d: dict) -> RHCRun:
    arrays = {k: np.array(d[k], dtype=float) for k in ("t", "x", "u_r", "solve_times")}
    arrays["x"] = arrays["x"].reshape(-1, 4)
    arrays["u_r"] = arrays["u_r"].reshape(-1, 2)
    return RHCRun(cost=d["cost"], running_cost=d["running_cost"],
                  terminal_cost=d["terminal_cost"], status=d["status"], failure=d["failure"],
                  iterations=np.array(d["iterations"], dtype=int),
                  statuses=tuple(d["statuses"]), **arrays)


def _rhc_run(*, cfg: ScenarioConfig, bm: BenchmarkModel, design: LQRDesign,
             settings: CompareSettings, pose0, cache: dict, store=None) -> RHCRun:
    """:func:`rhc_closed_loop` from ``pose0``, kept in ``store`` (a
    :class:`~wmr_symbolic.core.cache.ResultCache`) and reused from it.  Like the horizon
    study it does not depend on the critic (its gains and update law), only on the plant, the
    observer and compensation, the benchmark problem and the receding horizon's settings
    (:func:`_study_inputs` with the fields of the receding horizon), so after a change of a
    critic gain it is not run again.  The stored run is the computed one bit for bit (solve
    times included: those of the run that stored it)."""
    if store is None:
        return rhc_closed_loop(cfg=cfg, bm=bm, design=design, settings=settings, pose0=pose0,
                               cache=cache)
    inputs = _study_inputs(_scored_config(cfg, pose0=pose0), bm, design, settings,
                           fields=_RHC_FIELDS, samples=(settings.interval,))
    hit = store.get("rhc_closed_loop", inputs)
    if hit is not None:
        return _rhc_from_json(hit)
    run = rhc_closed_loop(cfg=cfg, bm=bm, design=design, settings=settings, pose0=pose0,
                          cache=cache, store=store)
    store.put("rhc_closed_loop", inputs, _rhc_to_json(run))
    return run


def horizon_study(*, cfg: ScenarioConfig, bm: BenchmarkModel, design: LQRDesign,
                  settings: CompareSettings, solver_cache: dict | None = None,
                  store=None) -> dict:
    """J_NMPC / J* of the real-time NMPC against its horizon H and sample time h.

    Every (H, h) of ``settings.study_horizons`` x ``settings.study_samples`` (H a multiple of
    h) runs the receding horizon of :func:`rhc_closed_loop` (mode ``settings.rhc_mode``, the
    linearisation not compiled: each (H, h) is a new function) on the nominal plant from the
    scenario's own pose, over ``settings.study_t_final`` seconds; its cost is divided by
    ``J*`` of the same horizon at the comparison's interval, and ``J*(h)`` (the optimum over
    controls held for h) is given beside it, so that the report separates what the slower
    hold costs from what the shorter horizon costs.  ``store`` (a
    :class:`~wmr_symbolic.core.cache.ResultCache`) keeps the study (and its ``J*`` solutions)
    across runs: it does not depend on the ADP or observer gains of the scenario's
    controllers, only on the plant, the benchmark problem and the settings of the study.

    Returns
    -------
    dict
        ``t_final_s``, ``J_star`` (at ``settings.interval``), ``J_star_by_sample``
        {h: J*(h)}, ``rows`` [{horizon_s, sample_s, status, J_NMPC, ratio, iterations_mean}]
        (``J_NMPC``/``ratio`` null when the run failed, with ``failure``).
    """
    c = _scored_config(replace(cfg, t_final=settings.study_t_final))
    inputs = None
    if store is not None:
        inputs = _study_inputs(c, bm, design, settings)
        hit = store.get("horizon_study", inputs)
        if hit is not None:
            return hit
    study = _horizon_study(c, bm, design, settings, solver_cache, store)
    if store is not None:
        store.put("horizon_study", inputs, study)
    return study


_STUDY_FIELDS = ("interval", "substeps", "tol", "solver", "eps", "rhc_mode", "study_horizons",
                 "study_samples", "study_t_final", "compile_j_star")
_RHC_FIELDS = ("interval", "substeps", "tol", "solver", "eps", "rhc_mode", "rhc_horizon")


def _study_inputs(c: ScenarioConfig, bm: BenchmarkModel, design: LQRDesign,
                  settings: CompareSettings, *, fields=_STUDY_FIELDS, samples=None) -> dict:
    """What the horizon study depends on (its cache key): the benchmark problem, the initial
    state, the serialised prediction model and sampled plants (plant, disturbance, observer,
    compensation), the LQR design, the settings of the study, and the source of the modules
    that run it; not the critic's settings, which no run of the study uses.  With ``fields``
    and ``samples`` (sample times of the plants, default ``settings.study_samples``) the same
    for another receding-horizon result (:func:`_rhc_run`)."""
    import hashlib
    import sys

    from wmr_symbolic.core.cache import source_hash
    from wmr_symbolic.engines import lqr, nmpc, observer, rhc, rti
    from wmr_symbolic.studies import benchmark_problem

    def digest(f):
        return hashlib.sha256(f.serialize().encode()).hexdigest()

    samples = settings.study_samples if samples is None else samples
    d, ctrl = c.to_dict(), c.to_dict()["controller"]
    used = {"problem": problem_key(c), "t_final": d["t_final"], "dt": d["dt"],
            "pose0": d["pose0"], "wheel_speeds0": d["wheel_speeds0"], "d_hat0": d["d_hat0"],
            "disturbance": d["disturbance"], "plant_scale": d["plant_scale"],
            "torque_bound": ctrl["torque_bound"],
            "observer_gain": ctrl["observer_gain"],
            "compensate_nominal": ctrl["compensate_nominal"]}
    return {"config": used, "model": digest(bm.F_w), "w": [float(v) for v in bm.w],
            "plants": {f"{h:g}": digest(hold_function(c, sample=h, dt_sim=c.dt)[0])
                       for h in samples},
            "K": np.asarray(design.K).tolist(), "P": np.asarray(design.P).tolist(),
            "settings": {k: getattr(settings, k) for k in fields}, "casadi": ca.__version__,
            "source": source_hash(sys.modules[__name__], benchmark_problem, lqr, nmpc, observer,
                                  rhc, rti)}


def _horizon_study(c, bm, design, settings, solver_cache, store) -> dict:
    xp0 = np.r_[c.pose0, c.wheel_speeds0]
    s0 = np.array(bm.state_from_plant(xp0, 0.0)).ravel()
    cache = {} if solver_cache is None else solver_cache
    js = {}
    for h in settings.study_samples:
        st = replace(settings, interval=h, rhc_horizon=h, gap_check=False)  # J* only
        js[h] = optimal_cost(cfg=c, s0=s0, settings=st, bm=bm, design=design,
                             check_doubling=False, solver_cache=cache,
                             store=store)["J_star"].cost
    J = js[settings.interval] if settings.interval in js else optimal_cost(
        cfg=c, s0=s0, settings=replace(settings, gap_check=False), bm=bm, design=design,
        check_doubling=False, solver_cache=cache, store=store)["J_star"].cost
    rows, loops = [], {}
    for h in settings.study_samples:
        for H in settings.study_horizons:
            n = H / h
            if abs(n - round(n)) > 1e-9 * n or round(n) < 1:
                continue
            st = replace(settings, interval=h, rhc_horizon=H)
            # one compiled RTI stage serves every (H, h) and one sampled plant every H of an h
            run = rhc_closed_loop(cfg=c, bm=bm, design=design, settings=st, cache=loops,
                                  store=store)
            rows.append({"horizon_s": H, "sample_s": h, "status": run.status,
                         "failure": run.failure, "J_NMPC": run.cost,
                         "ratio": None if run.cost is None else run.cost / J,
                         "iterations_mean": float(run.iterations.mean())})
    return {"t_final_s": settings.study_t_final, "mode": settings.rhc_mode, "J_star": J,
            "J_star_by_sample": {f"{h:g}": v for h, v in js.items()}, "rows": rows}


def slice_states(cfg: ScenarioConfig, settings: CompareSettings) -> dict:
    """Initial states of the value-function slices: ``s0 = a e_i`` (theta the reference
    heading, t = 0) for ``a`` on ``settings.slice_points`` points, ``i = 0`` (a in
    [-0.2, 0.5] m) and ``i = 1`` (a in [-0.5, 0.5] m).

    Returns
    -------
    dict
        ``{i: (a (slice_points,), s0 list)}``.
    """
    out = {}
    for idx, lo, hi in ((0, -0.2, 0.5), (1, -0.5, 0.5)):
        a = np.linspace(lo, hi, settings.slice_points)
        states = []
        for ai in a:
            s0 = np.zeros(6)
            s0[idx] = ai
            s0[4] = cfg.reference.heading
            states.append(s0)
        out[idx] = (a, states)
    return out


def slice_costs(*, cfg: ScenarioConfig, settings: CompareSettings, bm: BenchmarkModel,
                design: LQRDesign, solver_cache: dict | None = None, store=None,
                progress=None) -> tuple[dict, list]:
    """``J*`` along the slices of :func:`slice_states` (one progress call per slice).

    Returns
    -------
    j_star : dict
        ``{i: (a, s0 list, J* values)}``; NaN where a solve failed (plotted as a gap, never
        written to JSON).
    notes : list of str
        One per failed solve.
    """
    tick = progress or (lambda note: None)
    notes, out = [], {}
    solver_cache = {} if solver_cache is None else solver_cache  # one NLP for every point
    for idx, (a, states) in slice_states(cfg, settings).items():
        values = []
        for ai, s0 in zip(a, states):
            try:
                values.append(optimal_cost(cfg=cfg, s0=s0, settings=replace(settings, gap_check=False),
                                           bm=bm, design=design, check_doubling=False,
                                           solver_cache=solver_cache, store=store)["J_star"].cost)
            except NumericalFailure as exc:
                notes.append(f"slice x[{idx}] = {ai:.3g}: J* solve failed ({exc}); plotted as gap")
                values.append(np.nan)  # plot only; never written to JSON
        out[idx] = (a, states, np.array(values))
        tick("slice")
    return out, notes


def slice_arrays(*, cfg: ScenarioConfig, design: LQRDesign, weights: dict, j_star: dict) -> dict:
    """The slices of the plots: ``J*`` (:func:`slice_costs`), each preset's critic value with
    its final ``weights`` and the LQR value ``x'Px`` at the same states."""
    adp_parts, _ = controller_parts(_scored_config(cfg))
    slices = {}
    for idx, (a, pts, js_v) in j_star.items():
        slices[idx] = {"a": a, "J_star": js_v,
                       **{f"ADP {p}": np.array([float(adp_parts.critic_value(s0[:4], weights[p]))
                                                for s0 in pts]) for p in PRESETS},
                       "LQR": np.array([float(s0[:4] @ design.P @ s0[:4]) for s0 in pts])}
    return slices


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
                      "{J_star, J_ADP, J_ADP_frozen (paper preset), J_ADP_learned, "
                      "J_ADP_learned_frozen (learned preset), J_LQR, J_NMPC, J_LQR_quadratic}, "
                      "ratios (cost / J_star), critic_value W'Phi(x0) of each preset's final "
                      "weights, final_weights per preset, statuses; null = not computed (the "
                      "reason is in 'notes')",
    "presets": "the controller presets compared (wmr_symbolic.robot.scenarios.PRESETS)",
    "J_star_check": "own x0 only: J*(2T) and the relative change of the doubling; J*(h/2) and the "
                    "discretisation-gap estimate J*(h) - J*(h/2) and the Richardson "
                    "extrapolation J*(h/2) - gap/3 (O(h^2) zero-order-hold error)",
    "rhc": "own x0 only: status, solve-time median/max [s], mean iterations, number of failed "
           "solves (a failed solve ends the run and its cost is null)",
    "hjb_residual": "statistics of adp.hjb_residual(x, W, omega_ref) on sampled states for each "
                    "preset's final weights (own x0) and for the LQR weights: mean |r|, median "
                    "|r|, p95 |r|, max |r|, and the same relative to x'Qx + u_r'R u_r",
    "weights": "final weights of each preset (own x0) and the LQR quadratic-basis weights, and "
               "their labels",
    "horizon_study": "study scenario only (CompareSettings.study_scenario): J_NMPC / J* of the "
                     "receding horizon (rhc mode) against its horizon H and sample time h, over "
                     "t_final_s from the own pose; J_star at the comparison's interval and "
                     "J_star_by_sample = J*(h) of controls held for h",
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
    adp, _ = controller_parts(_scored_config(cfg))
    rng = np.random.default_rng(seed)
    X = np.column_stack([rng.uniform(-0.2, 0.5, samples), rng.uniform(-0.5, 0.5, samples),
                         rng.uniform(-0.5, 0.5, samples), rng.uniform(-0.5, 0.5, samples)])
    Q, R = cfg.controller.Q, cfg.controller.R
    out, raw = {}, {}
    pol = adp.policy.map(samples)
    res_f = adp.hjb_residual.map(samples)
    sets = [(p, np.asarray(W)) for p, W in W_learned.items()] + [("lqr", design.weights)]
    for name, W in sets:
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
                     progress=None, with_rhc: bool = True,
                     problem_cache: dict | None = None,
                     with_study: bool = True, store=None,
                     with_slices: bool = True) -> tuple[dict, dict]:
    """Compare ADP, frozen ADP, LQR, NMPC and J* on one scenario.

    Parameters
    ----------
    cfg : ScenarioConfig
    settings : CompareSettings, optional
    progress : callable, optional
        ``progress(note)`` called after each unit of work.
    with_rhc : bool
        Run the receding-horizon closed loop (own initial state only).
    problem_cache : dict, optional
        Shared between scenarios with the same
        :func:`~wmr_symbolic.studies.benchmark_problem.problem_key`: the prediction model, the
        LQR design and the ``J*`` solvers (which remember their solutions per initial state).
        ``settings`` must be the same for every scenario that shares it.
    with_study : bool
        Run the horizon study here when ``cfg`` is ``settings.study_scenario`` (with the
        RHC); :func:`run_compare` runs it as a task of its own instead.
    store : wmr_symbolic.core.cache.ResultCache, optional
        Reuse ``J*`` solutions and the NMPC closed loop of earlier runs and keep new ones, and
        keep the compiled closed loops and RTI linearisation (the report is the same either
        way).
    with_slices : bool
        Compute the value-function slices here (:func:`slice_costs`, :func:`slice_arrays`);
        :func:`run_compare` computes them as tasks of their own instead.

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
    shared = {} if problem_cache is None else problem_cache
    if "bm" not in shared:
        shared.update(bm=benchmark_model(cfg, eps=settings.eps), design=lqr_design(cfg),
                      solvers={})
    bm, design = shared["bm"], shared["design"]
    notes = []
    if disturbed:
        notes.append("disturbed plant: J* is the optimum of the *nominal* benchmark problem and "
                     "is no lower bound here; ratios only show how far the disturbance pushes "
                     "each controller (all use the same observer and compensation)")
    cache: dict = shared["solvers"]
    loops: dict = {}
    poses = _initial_poses(cfg, settings)
    entries, W_own = [], None
    for i, pose in enumerate(poses):
        own = i == 0
        xp0 = np.r_[pose, cfg.wheel_speeds0]
        s0 = np.array(bm.state_from_plant(xp0, 0.0)).ravel()
        lo = singularity_bound(cfg)[0]
        if s0[0] < lo:
            # every path to e = 0 crosses e_p1 + L = 0, where kappa is singular: no feasible
            # control of system (9) exists from here (and no closed loop through it is valid)
            msg = (f"starts beyond kappa's singular set (e_p1 + L = {s0[0] + cfg.params.L:.3g} m "
                   f"< kappa_margin = {cfg.controller.kappa_margin:g} m): the benchmark problem "
                   "has no feasible control from it")
            if own:
                raise NumericalFailure("singular_kappa", f"own initial pose {list(pose)} {msg}",
                                       where="compare", state=s0)
            notes.append(f"pose {list(pose)}: {msg}; pose skipped")
            tick("J* infeasible")
            tick("skipped")
            continue
        try:
            js = optimal_cost(cfg=cfg, s0=s0,
                              settings=replace(settings, gap_check=settings.gap_check and own),
                              bm=bm, design=design, check_doubling=own, solver_cache=cache,
                              store=store)
        except NumericalFailure as exc:
            if own:
                raise
            notes.append(f"pose {list(pose)}: J* solve failed ({exc}); pose skipped, not used")
            tick("J* failed")
            tick("skipped")
            continue
        tick("J*")
        if not loops:  # one compiled loop per controller, shared by every initial pose
            from wmr_symbolic.robot.closedloop import WMRClosedLoop
            for preset in PRESETS:
                loops[preset] = WMRClosedLoop(_scored_config(with_preset(cfg, preset)),
                                              build_cache=store)
            # a frozen critic has no update law: one loop serves both presets' weights
            loops["frozen"] = WMRClosedLoop(_scored_config(cfg, learning=False), build_cache=store)
            loops["lqr"] = WMRClosedLoop(_scored_config(cfg, learning=False), policy=design.policy,
                                         build_cache=store)
        adps, frozens, Ws = {}, {}, {}
        for preset in PRESETS:
            adps[preset] = closed_loop_cost(loop=loops[preset].with_initial_state(pose0=pose),
                                            design=design)
            Ws[preset] = adps[preset]["final_weights"]
            frozens[preset] = closed_loop_cost(
                loop=loops["frozen"].with_initial_state(pose0=pose, W0=Ws[preset]), design=design)
        lq = closed_loop_cost(loop=loops["lqr"].with_initial_state(pose0=pose), design=design)
        tick("closed loops")
        rhc = None
        if with_rhc and own:
            rhc = _rhc_run(cfg=cfg, bm=bm, design=design, settings=settings, pose0=pose,
                           cache=shared, store=store)
            tick("RHC")
        if own:
            W_own = Ws
        J = js["J_star"].cost

        def ok_cost(run):
            return run["cost"] if run["status"] == "ok" else None

        costs = {"J_star": J}
        statuses = {}
        for preset, tag in zip(PRESETS, PRESET_TAGS):
            costs[f"J_ADP{tag}"] = ok_cost(adps[preset])
            costs[f"J_ADP{tag}_frozen"] = ok_cost(frozens[preset])
            statuses[f"ADP{tag}"] = adps[preset]["status"]
            statuses[f"ADP{tag}_frozen"] = frozens[preset]["status"]
        costs.update({"J_LQR": ok_cost(lq), "J_NMPC": rhc.cost if rhc is not None else None,
                      "J_LQR_quadratic": float(s0[:4] @ design.P @ s0[:4])})
        statuses.update({"LQR": lq["status"], "NMPC": None if rhc is None else rhc.status,
                         "J_star": js["J_star"].status})
        ratios = {k: (None if v is None else v / J) for k, v in costs.items() if k != "J_star"}
        adp_parts, _ = controller_parts(_scored_config(cfg))
        entry = {"pose0": list(pose), "s0": [float(v) for v in s0], "costs": costs, "ratios": ratios,
                 "critic_value": {p: float(adp_parts.critic_value(s0[:4], Ws[p])) for p in PRESETS},
                 "statuses": statuses, "final_weights": Ws}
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
                                "mode": settings.rhc_mode,
                                "solver": ("hpipm (RTI)" if settings.rhc_mode == "rti"
                                           else settings.solver),
                                "horizon_s": settings.rhc_horizon,
                                "sample_s": settings.interval,
                                "solve_time_median_s": float(np.median(ok[1:] if ok.size > 1 else ok)),
                                "solve_time_max_s": float(ok.max()),
                                "first_solve_time_s": float(ok[0]),
                                "iterations_mean": float(rhc.iterations.mean()),
                                "failed_solves": int(sum(s not in ("Solve_Succeeded",
                                                                   "qp_solved")
                                                         for s in rhc.statuses)),
                                "steps": int(len(rhc.statuses))}
        else:
            notes.append(f"pose {list(pose)}: NMPC closed loop, J*(2T) and J*(h/2) computed for "
                         "the scenario's own initial state only (run time)")
        entries.append(entry)
    hjb, hjb_raw = _hjb_stats(cfg, design, W_own, samples=settings.hjb_samples, seed=settings.seed)
    tick("HJB")
    study = None
    if with_rhc and settings.study_scenario == cfg.name and with_study:
        study = horizon_study(cfg=cfg, bm=bm, design=design, settings=settings,
                              solver_cache=cache, store=store)
        tick("horizon study")
    slices = {}
    if with_slices and settings.slice_points and not disturbed:
        js_slices, slice_notes = slice_costs(cfg=cfg, settings=settings, bm=bm, design=design,
                                             solver_cache=cache, store=store, progress=tick)
        slices = slice_arrays(cfg=cfg, design=design, weights=W_own, j_star=js_slices)
        notes.extend(slice_notes)
    report = {"scenario": cfg.name, "horizon_s": cfg.t_final, "interval_s": settings.interval,
              "disturbed": disturbed,
              "lqr": {"omega_ref": design.omega_ref, "K": design.K.tolist(), "P": design.P.tolist(),
                      "weights": design.weights.tolist(),
                      "riccati_residual": design.riccati_residual,
                      "riccati_residual_relative": design.riccati_residual_relative},
              "initial_states": entries, "hjb_residual": hjb,
              "weights": {"labels": list(quadratic_basis(4).labels), **W_own,
                          "lqr": design.weights.tolist()},
              "presets": {p: PRESETS[p][0] for p in PRESETS},
              "model_consistency_error": bm.consistency_error, "notes": notes}
    if study is not None:
        report["horizon_study"] = study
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


def _progress_steps(settings, n_poses, with_rhc, disturbed, name=None):
    n = 2 * n_poses + (1 if with_rhc else 0) + 1
    if with_rhc and name is not None and settings.study_scenario == name:
        n += 1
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
        Per scenario: two per initial pose, one for the RHC (if run), one for the HJB statistics,
        on the nominal plant with slices two for the value-function slices, and one for the
        horizon study (its scenario, with the RHC).
    """
    settings = settings or CompareSettings()
    total = 0
    for n in check_scenarios(scenarios=scenarios):
        cfg = BUILTIN[n]
        total += _progress_steps(settings, len(_initial_poses(cfg, settings)), with_rhc,
                                 _disturbed(cfg), n)
    return total


_QUEUE = None  # progress queue of a worker process (set by _init_worker)


def _init_worker(queue):
    global _QUEUE
    _QUEUE = queue


def _ticker(name, progress):
    def tick(note):
        if progress is not None:
            progress.update(1, f"{name}: {note}")
        elif _QUEUE is not None:
            _QUEUE.put(f"{name}: {note}")
    return tick


def _run_group(names, settings, with_rhc, progress=None, store=None):
    """One task of :func:`run_compare`: compare the given scenarios of one benchmark problem
    (they share its J* solutions in memory) without their slices, or run the horizon study
    (``names = ("study", name)``), or compute the J* of a scenario's value-function slices
    (``names = ("slices", name)``).  Returns the outputs and the cache counts
    ``(hits, misses)`` of ``store`` in this task."""
    hits0, misses0 = (store.hits, store.misses) if store is not None else (0, 0)

    def counts():
        return (0, 0) if store is None else (store.hits - hits0, store.misses - misses0)

    if names[0] == "prepare_rti":  # compile the RTI linearisation into the store, no output
        cfg = BUILTIN[names[1]]
        rhc_controller(cfg=cfg, bm=benchmark_model(cfg, eps=settings.eps), design=lqr_design(cfg),
                       settings=settings, compile=True, store=store)
        return [], counts()
    if names[0] in ("study", "slices"):
        cfg = BUILTIN[names[1]]
        bm, design = benchmark_model(cfg, eps=settings.eps), lqr_design(cfg)
        tick = _ticker(names[1], progress)
        if names[0] == "study":
            out = horizon_study(cfg=cfg, bm=bm, design=design, settings=settings, store=store)
            tick("horizon study")
        else:
            out = slice_costs(cfg=cfg, settings=settings, bm=bm, design=design, store=store,
                              progress=tick)
        return [(names[0], names[1], out)], counts()
    out, cache = [], {}
    for name in names:
        rep, arr = compare_scenario(cfg=BUILTIN[name], settings=settings,
                                    progress=_ticker(name, progress), with_rhc=with_rhc,
                                    problem_cache=cache, with_study=False, store=store,
                                    with_slices=False)
        out.append((name, rep, arr))
    return out, counts()


def _collect(first, second, third, done, studies, slices):
    """Sort one output of :func:`_run_group`: ``("study", name, study)``,
    ``("slices", name, (j_star, notes))`` or ``(name, report, arrays)``."""
    if first == "study":
        studies[second] = third
    elif first == "slices":
        slices[second] = third
    else:
        done[first] = (second, third)


def _run_parallel(groups, other_tasks, settings, with_rhc, progress, cache, workers,
                  done, studies, slices) -> tuple[int, int]:
    """The parallel path of :func:`run_compare`: forked workers (they inherit the derived
    model).  The first scenario of each benchmark problem runs as a task of its own; the others
    of that problem (a disturbed twin) are submitted when it has finished, so that they reuse
    its ``J*`` solutions and its compiled RTI linearisation from the cache, instead of waiting
    in one long task.  Without a ``cache`` a temporary one serves this run only.  Returns the
    hits and misses of ``cache``."""
    import multiprocessing as mp
    import queue as queue_mod
    import tempfile
    from concurrent.futures import ProcessPoolExecutor

    from wmr_symbolic.core.cache import ResultCache
    heads = [names[0] for names in groups.values()]
    followers = {names[0]: names[1:] for names in groups.values()}
    n_tasks = sum(len(names) for names in groups.values()) + len(other_tasks)
    hits = misses = 0
    with tempfile.TemporaryDirectory(prefix="wmr_compare_") as tmp:
        store = cache if cache is not None else ResultCache(tmp)
        ctx = mp.get_context("fork")
        q = ctx.Queue()

        def drain(block):
            while True:
                try:
                    note = q.get(timeout=0.2) if block else q.get_nowait()
                except queue_mod.Empty:
                    return
                block = False
                if progress is not None:
                    progress.update(1, note)

        with ProcessPoolExecutor(max_workers=min(workers, n_tasks), mp_context=ctx,
                                 initializer=_init_worker, initargs=(q,)) as pool:
            def submit(group):
                return pool.submit(_run_group, group, settings, with_rhc, None, store)
            # the longest tasks first: the problems' first scenarios, the slices, the study;
            # before them the RTI linearisation, which every problem shares (one library for
            # the line, circle and switch models): it compiles on one worker while the first
            # problem compiles its shooting interval on the other, instead of after it
            futures = {}
            if with_rhc and settings.rhc_mode == "rti":
                futures[submit(["prepare_rti", heads[0]])] = None
            futures.update({submit([h]): h for h in heads})
            futures.update({submit(task): None for task in other_tasks})
            results, pending = [], set(futures)
            while pending:
                drain(True)
                for f in [f for f in pending if f.done()]:
                    pending.discard(f)
                    results.append(f)
                    head = futures[f]
                    if head is not None and f.exception() is None:
                        for name in followers[head]:
                            g = submit([name])
                            futures[g] = None
                            pending.add(g)
            drain(False)  # what the workers said last
            for f in results:
                outs, (h, m) = f.result()  # re-raises a worker's failure
                hits, misses = hits + h, misses + m
                for name, rep, arr in outs:
                    _collect(name, rep, arr, done, studies, slices)
    return (hits, misses) if cache is not None else (0, 0)


def run_compare(*, scenarios=DEFAULT_SCENARIOS, settings: CompareSettings | None = None,
                progress=None, with_rhc: bool = True, workers: int = 1,
                cache=None) -> CompareResult:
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
    workers : int
        Worker processes.  With one worker, scenarios that share a benchmark problem
        (:func:`~wmr_symbolic.studies.benchmark_problem.problem_key`, e.g. a nominal scenario
        and its disturbed twin) run as one task and share its ``J*`` solutions in memory; the
        value-function slices of each nominal scenario and the horizon study are tasks of their
        own.  With ``workers > 1`` the tasks run in parallel in forked processes (POSIX) that
        inherit the derived model, and each scenario is a task of its own: the others of a
        problem start when its first has finished and take its ``J*`` solutions from the
        ``cache`` (a temporary one if none is given).  The result is the same as with one
        worker, number for number.
    cache : wmr_symbolic.core.cache.ResultCache, optional
        Reuse the derived model, the ``J*`` solutions (own state, ``2T``, ``h/2``, slices), the
        NMPC closed loops (:func:`_rhc_run`), the horizon study and the compiled closed loops
        that an earlier run with exactly the same inputs and code stored there, and store the
        new ones.  None of them depends on the critic, so after a change of a critic gain only
        the ADP and LQR closed loops run again (after an observer gain, also the NMPC loops
        and the study; ``J*`` does not depend on any controller).  The result is
        the same with or without it, number for number; ``result.cache_counts`` gives
        ``(reused, computed)`` (with ``workers > 1``, the solutions a disturbed twin takes
        from its nominal scenario in the same run count as reused).

    Returns
    -------
    CompareResult
        ``report = {"settings": ..., "scenarios": {name: report}, "keys": COMPARE_KEYS}`` and
        ``arrays = {name: arrays}`` for the plots.
    """
    from wmr_symbolic.core.cache import check_cache
    check_cache(cache, "cache")
    settings = settings or CompareSettings()
    names = check_scenarios(scenarios=scenarios)
    workers = int(check_real(workers, "workers", positive=True, integer=True))
    groups: dict = {}
    for name in names:
        groups.setdefault(problem_key(BUILTIN[name]), []).append(name)
    # the longest tasks first (closed loops and RHC of a problem, then the slices, the study)
    extra = []
    if settings.slice_points:
        extra += [["slices", n] for n in names if not _disturbed(BUILTIN[n])]
    if with_rhc and settings.study_scenario in names:
        extra.append(["study", settings.study_scenario])
    tasks = list(groups.values()) + extra
    build_model(cache=cache)  # the derived model is loaded from the cache if it is there
    done: dict = {}
    studies: dict = {}
    slices: dict = {}
    hits = misses = 0
    if workers == 1 or len(tasks) == 1:
        for group in tasks:
            outs, (h, m) = _run_group(group, settings, with_rhc, progress, cache)
            hits, misses = hits + h, misses + m
            for name, rep, arr in outs:
                _collect(name, rep, arr, done, studies, slices)
    else:
        hits, misses = _run_parallel(groups, extra, settings, with_rhc, progress, cache,
                                     workers, done, studies, slices)
    for name, (j_star, notes) in slices.items():  # as compare_scenario would have done
        rep, arr = done[name]
        cfg = BUILTIN[name]
        arr["slices"] = slice_arrays(cfg=cfg, design=lqr_design(cfg), j_star=j_star,
                                     weights={p: rep["weights"][p] for p in PRESETS})
        rep["notes"].extend(notes)
    for name, study in studies.items():
        done[name][0]["horizon_study"] = study
    rep = {"settings": {k: getattr(settings, k) for k in settings.__dataclass_fields__},
           "scenarios": {n: done[n][0] for n in names}, "keys": COMPARE_KEYS}
    return CompareResult(report=rep, arrays={n: done[n][1] for n in names},
                         cache_counts=(hits, misses))
