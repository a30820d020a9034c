"""The closed loops of the comparison, scored on the benchmark problem.

The ADP and LQR closed loops on the plant (:func:`closed_loop_cost`), the sampled plant of the
receding horizon (:func:`hold_function`) and the receding-horizon NMPC over it
(:func:`rhc_controller`, :func:`rhc_closed_loop`, :class:`RHCRun`).  Every cost is
``int_0^T (x^T Q x + u_r^T R u_r) dt + x(T)^T P x(T)`` of the benchmark problem
(:mod:`wmr_symbolic.studies.benchmark_problem`); the comparison of one scenario is in
:mod:`wmr_symbolic.studies.compare_scenario`, of several in
:mod:`wmr_symbolic.studies.compare_run`, the reports in
:mod:`wmr_symbolic.studies.compare_report`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from wmr_symbolic.core.errors import ParameterError, WMRTypeError
from wmr_symbolic.core.progress import report
from wmr_symbolic.engines.evaluate import NumpyFunction
from wmr_symbolic.engines.integrate import rk4_step
from wmr_symbolic.engines.nmpc import NMPCSettings
from wmr_symbolic.engines.rhc import RecedingHorizonNMPC
from wmr_symbolic.engines.rti import RealTimeNMPC, RTISettings
from wmr_symbolic.robot.held_plant import held_plant_rhs, held_theta
from wmr_symbolic.robot.plant import MONITOR_BLOCKS
from wmr_symbolic.robot.outcome import convergence_time, run_outcome
from wmr_symbolic.robot.results import check_failures
from wmr_symbolic.robot.scenarios import ScenarioConfig
from wmr_symbolic.studies.benchmark_problem import (
    BenchmarkModel,
    LQRDesign,
    lqr_guess,
    lqr_rollout_function,
    singularity_bound,
)
from wmr_symbolic.studies.compare_settings import CompareSettings

__all__ = ["HOLD_FLAGS", "ClosedLoopCost", "HeldPlant", "RHCRun", "closed_loop_cost",
           "hold_function", "rhc_settings", "rhc_controller", "rhc_closed_loop"]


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


@dataclass(frozen=True, kw_only=True, eq=False)
class ClosedLoopCost:
    """The score of one ADP or LQR closed loop on the benchmark problem.

    Attributes
    ----------
    cost : float
        ``running_cost + terminal_cost`` (cost units).
    running_cost : float
        ``int_0^T x^T Q x + u_r^T R u_r dt`` up to the last valid sample.
    terminal_cost : float
        ``x(T)^T P x(T)`` with the LQR ``P``, at the last valid sample.
    status : str
        ``"ok"`` or the failure cause (``"singular_kappa"``, ``"torque_bound"``, ...).
    failure : str or None
        The failure's message.
    final_weights : tuple of float
        Critic weights at the last valid sample.
    wall_time : float
        Wall-clock time of the run [s].
    loop : WMRClosedLoop
        The loop that was run (the same failure check and samples as
        :meth:`WMRClosedLoop.simulate`).
    convergence_time : float or None
        [s] (:func:`~wmr_symbolic.robot.outcome.convergence_time`), None if |e_p| did not
        settle.
    """

    cost: float
    running_cost: float
    terminal_cost: float
    status: str
    failure: str | None
    final_weights: tuple
    wall_time: float
    loop: object
    convergence_time: float | None = None

    @property
    def outcome(self) -> str:
        """:func:`~wmr_symbolic.robot.outcome.run_outcome` of the run: ``"ok"``,
        ``"not_converged"`` or the failure cause."""
        return run_outcome(self.status, self.convergence_time)

    @property
    def ok_cost(self) -> float | None:
        """``cost`` where the run is ``"ok"``, else None (a stopped run has no cost to rank)."""
        return self.cost if self.status == "ok" else None


def closed_loop_cost(*, cfg: ScenarioConfig | None = None, design: LQRDesign, policy=None,
                     jit: bool = True, loop=None) -> ClosedLoopCost:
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
        Compile the loop (see :class:`~wmr_symbolic.robot.closedloop.WMRClosedLoop`).
    loop : WMRClosedLoop, optional
        A loop built before (e.g. ``loop.with_initial_state(pose0=...)``): reused as it is, so
        that several initial states share one compiled loop.

    Returns
    -------
    ClosedLoopCost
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
    # the controller's x at the last valid sample
    xT = MON[MONITOR_BLOCKS["x"], min(K, MON.shape[1]) - 1]
    lay = loop.layout
    run = float(Z[lay.J, K - 1])
    term = float(xT @ design.P @ xT)
    xs = MON[MONITOR_BLOCKS["x"], :min(K, MON.shape[1])]
    tc = convergence_time(t[:xs.shape[1]], np.hypot(xs[0], xs[1]), finished=failure is None)
    return ClosedLoopCost(cost=run + term, running_cost=run, terminal_cost=term,
                          status="ok" if failure is None else failure.cause,
                          failure=None if failure is None else str(failure),
                          final_weights=tuple(float(w) for w in Z[lay.W, K - 1]),
                          wall_time=float(wall), loop=loop, convergence_time=tc)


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

    def to_json(self) -> dict:
        """JSON-ready values, the arrays as lists (the form kept in the result cache)."""
        out = {}
        for k in RHCRun.__dataclass_fields__:
            v = getattr(self, k)
            out[k] = (np.asarray(v).tolist() if isinstance(v, np.ndarray)
                      else list(v) if isinstance(v, tuple) else v)
        return out

    @classmethod
    def from_json(cls, d: dict) -> "RHCRun":
        """Inverse of :meth:`to_json`."""
        arrays = {k: np.array(d[k], dtype=float) for k in ("t", "x", "u_r", "solve_times")}
        arrays["x"] = arrays["x"].reshape(-1, 4)
        arrays["u_r"] = arrays["u_r"].reshape(-1, 2)
        return cls(cost=d["cost"], running_cost=d["running_cost"],
                   terminal_cost=d["terminal_cost"], status=d["status"], failure=d["failure"],
                   iterations=np.array(d["iterations"], dtype=int),
                   statuses=tuple(d["statuses"]), **arrays)


#: Compiler flags of the RK4 step of the sampled plant (:func:`hold_function` with
#: ``compile=True``): much faster than the virtual machine; the values differ from it by
#: rounding (1 ulp seen), not more.
HOLD_FLAGS = ("-O1",)


@dataclass(frozen=True, kw_only=True, eq=False)
class HeldPlant:
    """The plant of the receding-horizon loop over one sample of a held ``u_r``.

    Attributes
    ----------
    hold : casadi.Function
        ``hold(z, u_r, t0) -> (z_next, x, tau_max)``: ``z = (xp (5), eta (2), J (1))`` after one
        sample from ``t0`` [s], the controller's error state ``x`` (4,) at its end and the
        largest torque magnitude [N m] over it.
    meas_x : casadi.Function
        ``meas_x(z, t) -> x`` (4,): the error state the controller measures.
    observer : wmr_symbolic.engines.observer.DisturbanceObserver
        The observer of the scenario (its ``eta0_for`` gives the initial ``eta``).
    rhs : casadi.Function
        ``hold_rhs(z, u_r, t) -> (z_dot, x, tau_max)``: the SX right-hand side the sample is
        integrated from: :func:`wmr_symbolic.robot.held_plant.held_plant_rhs` with this
        scenario's run inputs ``theta`` as constants (the compiled NMPC loop,
        :mod:`wmr_symbolic.robot.nmpc_loop`, takes that function with ``theta`` as an input).
    """

    hold: ca.Function
    meas_x: ca.Function
    observer: object
    rhs: ca.Function


def hold_function(cfg: ScenarioConfig, *, sample: float, dt_sim: float, compile: bool = False,
                  build_cache=None) -> HeldPlant:
    """``hold(z, u_r, t0) -> (z_next, x, tau_max)``: plant + observer + cost over one sample.

    ``z = (xp (5), eta (2), J (1))``; ``u_r`` is held over the sample while the measurement and
    the compensation ``u_d`` are continuous, taken from the same
    :func:`wmr_symbolic.robot.control.control_interface` as every other closed loop (so with
    ``compensate_nominal``, ``u_d = -Z^{-1}(d_nominal + d_hat)`` and the nominal plant is
    system (9)); fixed-step RK4 with ``dt_sim``.  The plant and the observer get the torque
    ``u_r + u_d`` as the actuator applies it (``controller.actuator``,
    :func:`wmr_symbolic.robot.plant.applied_torque`), and ``tau_max`` is of that torque.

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
    build_cache : wmr_symbolic.core.cache.BuildCache or ResultCache, optional
        With ``compile``: where the compiled step is kept and found again.

    Returns
    -------
    HeldPlant
    """
    # the sampled plant of the NMPC loops (robot layer), with this scenario's plant, disturbance,
    # observer gain and torque bound as constants
    plant = held_plant_rhs(cfg)
    obs = plant.observer
    z, ur, t = ca.SX.sym("z", 8), ca.SX.sym("u_r", 2), ca.SX.sym("t")
    zdot, x, tau_max, _ = plant.rhs(z, ur, t, ca.DM(held_theta(cfg)))
    rhs = ca.Function("hold_rhs", [z, ur, t], [zdot, x, tau_max],
                      ["z", "u_r", "t"], ["z_dot", "x", "tau_max"])
    h = ca.SX.sym("h")
    z_next, (_, tm) = rk4_step(lambda zs, ts: rhs(zs, ur, ts), z, h, t=t)
    step = ca.Function("step", [z, ur, t, h], [z_next, tm],
                       ["z", "u_r", "t", "h"], ["z_next", "tau_max"])
    if compile:
        from wmr_symbolic.engines.build import compile_function
        step = compile_function(step, name="wmr_rhc_hold_step", flags=HOLD_FLAGS,
                                build_cache=build_cache)
    n = int(round(sample / dt_sim))
    Z = ca.MX.sym("z", 8)
    U = ca.MX.sym("u_r", 2)
    T0 = ca.MX.sym("t0")
    zz, tmax = Z, 0
    for k in range(n):
        zz, tm = step(zz, U, T0 + k * dt_sim, dt_sim)
        tmax = ca.fmax(tmax, tm)
    x_end = rhs(zz, U, T0 + n * dt_sim)[1]
    meas_x = ca.Function("meas_x", [z, t], [x], ["z", "t"], ["x"])
    hold = ca.Function("hold", [Z, U, T0], [zz, x_end, tmax], ["z", "u_r", "t0"],
                       ["z_next", "x", "tau_max"])
    return HeldPlant(hold=hold if compile else hold.expand(), meas_x=meas_x, observer=obs,
                     rhs=rhs)


def rhc_settings(*, cfg: ScenarioConfig, settings: CompareSettings) -> NMPCSettings:
    """The discretisation of the comparison's receding horizon for ``cfg``.

    ``settings.rhc.horizon`` [s] in intervals of ``settings.problem.interval`` [s] (the
    sampling period) with ``settings.problem.substeps`` RK4 steps each, the solver
    ``settings.rhc.solver`` to ``settings.problem.tol`` (the exact mode) and ``e_p1`` bounded
    by :func:`~wmr_symbolic.studies.benchmark_problem.singularity_bound`; the one source of
    :func:`rhc_controller` and the compiled loop
    (:func:`wmr_symbolic.studies.bench_nmpc.compiled_rhc_loop`).
    """
    problem, rhc = settings.problem, settings.rhc
    h = problem.interval
    N = int(round(rhc.horizon / h))
    return NMPCSettings(horizon=N * h, intervals=N, substeps=problem.substeps,
                        solver=rhc.solver, tol=problem.tol, x_lb=singularity_bound(cfg))


def rhc_controller(*, cfg: ScenarioConfig, bm: BenchmarkModel, design: LQRDesign,
                   settings: CompareSettings, cache: dict | None = None, compile: bool = True,
                   store=None):
    """The receding-horizon controller of ``settings.rhc.mode``, reset, built once per cache.

    ``"rti"``: :class:`~wmr_symbolic.engines.rti.RealTimeNMPC` (one Gauss-Newton QP per sample,
    HPIPM, compiled linearisation); ``"exact"``: IPOPT (``settings.rhc.solver``) converged at every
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
        RTI: compile the Gauss-Newton stage (once for the shared model ``bm.F_w``: its
        interval length is an input, so every horizon and sample time of every scenario shares
        the library; a compiled linearisation is much faster than the virtual machine's).
    store : wmr_symbolic.core.cache.ResultCache, optional
        Keep the compiled linearisation there (reused by the next run).
    """
    problem, rhc = settings.problem, settings.rhc
    h = problem.interval
    N = int(round(rhc.horizon / h))
    key = ("rhc", rhc.mode, N, round(h, 12), problem.substeps, rhc.solver, problem.tol, compile)
    if cache is not None and key in cache:
        ctrl = cache[key]
        ctrl.reset()
        return ctrl
    P_aug = np.zeros((6, 6))
    P_aug[:4, :4] = design.P
    nmpc = rhc_settings(cfg=cfg, settings=settings)
    if rhc.mode == "rti":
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
    """Receding-horizon NMPC over the plant at ``1/settings.problem.interval`` Hz (zero-order
    hold).

    The plant (with the scenario's disturbance, if any) and the observer are integrated with
    RK4 at the scenario's ``dt`` between samples (:func:`hold_function`); at each sample the
    controller measures ``s = (x, theta, t)`` and solves the OCP of horizon
    ``settings.rhc.horizon`` (:func:`rhc_controller`: the real-time iteration, or IPOPT to
    convergence), warm started from the LQR closed loop at the first sample and by shifting
    after.  A failed solve ends the run with status ``solver_failed``; its control is never
    applied.  ``compile`` compiles the RTI stage and the plant's RK4 step (``False``: both in
    the virtual machine).  ``store`` (a :class:`~wmr_symbolic.core.cache.ResultCache`) keeps
    the compiled RTI stage and plant step for the next run; ``cache`` (a dict) keeps the
    controllers and the sampled plants (:func:`hold_function`, per scenario and sample time)
    between calls.  ``progress`` (a :class:`~wmr_symbolic.core.progress.Reporter`) gets one
    step per sample.

    Returns
    -------
    RHCRun
    """
    cfg = _scored_config(cfg, pose0=pose0)
    h = settings.problem.interval
    N = int(round(settings.rhc.horizon / h))
    steps = int(round(cfg.t_final / h))
    if abs(steps * h - cfg.t_final) > 1e-9 * cfg.t_final:
        raise ParameterError(f"interval: expected t_final = {cfg.t_final:g} s to be a multiple of "
                             f"{h:g} s")
    ctrl = rhc_controller(cfg=cfg, bm=bm, design=design, settings=settings, cache=cache,
                          compile=compile, store=store)
    memo = {} if cache is None else cache
    # the sampled plant of this scenario and h, shared by every initial pose (not an input of it)
    hkey = ("hold", replace(cfg, pose0=(0.0, 0.0, 0.0)), round(h, 12), compile)
    if hkey not in memo:
        held = hold_function(cfg, sample=h, dt_sim=cfg.dt, compile=compile, build_cache=store)
        memo[hkey] = NumpyFunction(held.hold), NumpyFunction(held.meas_x), held.observer
    hold, meas_x, obs = memo[hkey]
    xp0 = np.r_[cfg.pose0, cfg.wheel_speeds0]
    x0 = meas_x(np.r_[xp0, 0, 0, 0], 0.0)[0].ravel()
    eta0 = np.ravel(obs.eta0_for(x0=x0, d_hat0=np.array(cfg.d_hat0)))
    z = np.r_[xp0, eta0, 0.0]
    xs, us = [x0], []
    status, failure = "ok", None
    lo = singularity_bound(cfg)[0]
    rollout = lqr_rollout_function(bm, design, N=N, h=h, substeps=settings.problem.substeps)
    solver_name = "RTI (hpipm)" if settings.rhc.mode == "rti" else settings.rhc.solver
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
        report(progress, 1, f"sample {k + 1} of {steps}")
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

