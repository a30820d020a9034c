"""The WMR NMPC closed loop as one compiled function: the real-time iteration over the held plant.

:func:`wmr_symbolic.studies.compare.rhc_closed_loop` runs the receding horizon sample by sample
from Python (``RealTimeNMPC.step``, then the sampled plant).  :class:`NMPCLoop` is the same
closed loop with no Python between samples:

* a **sample** is the compiled real-time iteration
  (:attr:`wmr_symbolic.engines.rti_compiled.CompiledRTI.sample`: linearisation, one QP by the
  Riccati recursion, the applied ``u_r``, the shifted iterate, a status) at the measured
  ``s = (x, theta, t)``, then the plant held over the sample: ``sample / dt_sim`` RK4 steps of
  the plant + observer + cost right-hand side ``rhs`` the sampled plant of the comparison is
  integrated from (:func:`wmr_symbolic.robot.held_plant.held_plant_rhs`, whose run input
  ``theta`` carries the plant parameters, the disturbance settings, the observer gain, the
  torque bound and the compensation of ``d_nominal`` of a run), with the same RK4 step,
  times and torque maximum;
* the run is the sample folded over ``t_final / sample`` samples (``mapaccum``), mapped over
  ``width`` runs per call and compiled once (:func:`wmr_symbolic.engines.build.compile_function`,
  through the build cache).

State of a run: ``z = (xp (5), eta (2), J (1))`` (the sampled plant's state; no critic), the
RTI iterate and a status.  Run inputs: ``z0``, the initial iterate and, if ``rhs`` has inputs
after ``(z, u_r, t)``, those (e.g. ``theta``), one value per run: one compiled loop serves
every plant draw of a Monte Carlo study.

The actuator (``actuator``, as ``controller.actuator``): the right-hand side applies it (with
``"saturate"`` the torque is clipped to the run's bound) and reports ``tau_excess = max |tau_i|
- torque_bound``; an RK4 step that starts with ``tau_excess >= 0`` counts as saturated
(:attr:`NMPCRun.saturation_time`, as the batched loop's ``saturation_time``), and with
``"stop"`` a sample with ``tau_excess > 0`` at a step stops the run with ``torque_bound``.

Statuses (:data:`LOOP_STATUS`), in the order ``rhc_closed_loop`` checks them at a sample: the
RTI sample failed (``"solver_failed"``, its control is not applied; the RTI's reason is in the
message), the plant state after the sample is non-finite (``"non_finite_state"``), with
``"stop"`` the largest torque over the sample exceeds the bound (``"torque_bound"``).  A run
stops at its first failure: its state is frozen from there and its cost is not defined, as in
``rhc_closed_loop``.  :class:`NMPCRun` gives the cost, the final error, the convergence time,
the peak torque, the saturation time and the outcome
(:func:`~wmr_symbolic.robot.outcome.run_outcome`) as the other loops do.

A run's trajectory (:func:`nmpc_trajectory`, ``wmr roa --rerun`` of an NMPC row): the run's
applied controls held over the plant again, every RK4 step of the same right-hand side
recorded, as a :class:`~wmr_symbolic.robot.results.SimulationResult` (figures, metrics).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from wmr_symbolic.core.checks import as_array, check_real
from wmr_symbolic.core.errors import ConfigError, ParameterError, ShapeError, WMRTypeError
from wmr_symbolic.engines.build import compile_function
from wmr_symbolic.engines.discretisation import positive_integer
from wmr_symbolic.engines.evaluate import NumpyFunction
from wmr_symbolic.engines.integrate import rk4_step
from wmr_symbolic.engines.rti_compiled import RTI_STATUS, CompiledRTI
from wmr_symbolic.robot.outcome import convergence_time, run_outcome
from wmr_symbolic.robot.scenarios import ACTUATORS

__all__ = ["LOOP_STATUS", "LOOP_FLAGS", "NMPCRun", "NMPCLoop", "nmpc_trajectory"]

#: Status codes of a run (index = code; 0 = running or finished).
LOOP_STATUS: tuple[str, ...] = ("ok", "solver_failed", "non_finite_state", "torque_bound")

#: Compiler flags of the compiled loop (as the RTI stage and the sampled plant: -O1).
LOOP_FLAGS = ("-O1",)

_NZ_PLANT = 8   # z = (xp (5), eta (2), J (1)), the state of the sampled plant
_THETA, _J = 2, 7


@dataclass(frozen=True, kw_only=True, eq=False)
class NMPCRun:
    """One run of :class:`NMPCLoop`, scored like ``RHCRun`` of the comparison.

    Attributes
    ----------
    cost, running_cost, terminal_cost : float or None
        ``running_cost + x(T)^T P x(T)``; None when the run stopped.
    status : str
        One of :data:`LOOP_STATUS`.
    failure : str or None
        What stopped the run, when, and (``solver_failed``) the RTI's status.
    t : numpy.ndarray, shape (K,)
        Sample times of the valid samples [s].
    x : numpy.ndarray, shape (K, 4)
        Error state at those samples.
    u_r : numpy.ndarray, shape (K-1, 2)
        Applied controls [N m].
    tau_max : numpy.ndarray, shape (K-1,)
        Largest applied torque magnitude over each applied sample [N m].
    convergence_time : float or None
        [s] (:func:`~wmr_symbolic.robot.outcome.convergence_time` of |e_p| at the samples).
    saturation_time : float
        [s] time of the applied samples spent at the torque bound: the RK4 steps that start
        with ``max |tau_i| >= torque_bound``, times ``dt_sim`` (0 with ``"stop"`` unless a
        torque is exactly at the bound).
    """

    cost: float | None
    running_cost: float | None
    terminal_cost: float | None
    status: str
    failure: str | None
    t: np.ndarray
    x: np.ndarray
    u_r: np.ndarray
    tau_max: np.ndarray
    convergence_time: float | None
    saturation_time: float

    @property
    def outcome(self) -> str:
        """:func:`~wmr_symbolic.robot.outcome.run_outcome`: ``"ok"``, ``"not_converged"`` or
        the failure cause."""
        return run_outcome(self.status, self.convergence_time)

    @property
    def final_error(self) -> float:
        """|e_p| [m] at the last valid sample."""
        return float(np.hypot(self.x[-1, 0], self.x[-1, 1]))

    @property
    def peak_torque(self) -> float | None:
        """max |tau_i| [N m] over the applied samples; None when none was applied."""
        return float(self.tau_max.max()) if self.tau_max.size else None

    @property
    def t_end(self) -> float:
        """[s] the last valid sample time."""
        return float(self.t[-1])


class NMPCLoop:
    """The NMPC closed loop of one scenario, compiled once, ``width`` runs per call.

    Parameters
    ----------
    rti : CompiledRTI
        The real-time iteration on the prediction model of ``s = (x (4), theta, t)``.
    rhs : casadi.Function
        ``(z (8), u_r (2), t, *run_params) -> (z_dot (8), x (4), tau_max, tau_excess)``: plant +
        observer + cost of the held plant, the largest applied torque [N m] and its excess over
        the bound [N m] (:attr:`HeldPlantRHS.rhs <wmr_symbolic.robot.held_plant.HeldPlantRHS>`).
        Inputs after the third are run inputs.
    w : array_like, shape (nw,)
        The prediction model's exogenous input (the reference's phase times ``bm.w``).
    P : array_like, shape (4, 4)
        Terminal weight of the score ``x(T)^T P x(T)``.
    sample : float
        Sampling period of the NMPC [s] (the RTI's interval).
    dt_sim : float
        RK4 step of the plant [s]; ``sample`` is an integer multiple of it.
    t_final : float
        Length of a run [s], an integer multiple of ``sample``.
    actuator : {"saturate", "stop"}
        ``controller.actuator`` of the plant ``rhs`` was built for: with ``"stop"`` a sample
        with ``tau_excess > 0`` stops the run (``torque_bound``); ``"saturate"`` never stops.
    width : int
        Runs per call of the compiled function (``Function.map``).
    build_cache : BuildCache or ResultCache, optional
        Where the compiled loop is kept and found again.
    compile : bool
        Compile to C (default True); False evaluates the same graph in CasADi's virtual machine.

    Attributes
    ----------
    function : casadi.Function
        ``nmpc_loop(z0 (8, width), zbar0 (nz, width), *run_params) -> (z (8, width),
        status, rti_status, k_stop (1, width), x (4, steps width), u_r (2, steps width),
        tau_max (1, steps width), sat_steps (1, steps width))`` (compiled if ``compile``).
    compile_time : float
        [s] spent building and compiling.
    """

    def __init__(self, *, rti: CompiledRTI, rhs: ca.Function, w, P, sample: float,
                 dt_sim: float, t_final: float, actuator: str, width: int = 1,
                 build_cache=None, compile: bool = True):
        t0 = time.perf_counter()
        if not isinstance(rti, CompiledRTI):
            raise WMRTypeError(f"rti: expected CompiledRTI, found {type(rti).__name__}")
        if not isinstance(rhs, ca.Function) or rhs.n_in() < 3 or rhs.n_out() != 4:
            raise WMRTypeError("rhs: expected a casadi.Function (z, u_r, t, ...) -> (z_dot, x, "
                               f"tau_max, tau_excess), found {rhs!r}")
        if rhs.size_in(0) != (_NZ_PLANT, 1) or rhs.size_in(1) != (2, 1):
            raise ShapeError(f"rhs: expected inputs z (8) and u_r (2), found {rhs.size_in(0)} "
                             f"and {rhs.size_in(1)}")
        if rti.dyn.nx != 6 or rti.dyn.nu != 2:
            raise ShapeError(f"rti: expected the model of s = (x, theta, t) (6) and u_r (2), "
                             f"found {rti.dyn.nx} and {rti.dyn.nu}")
        if not isinstance(compile, bool):
            raise WMRTypeError(f"compile: expected a bool, found {compile!r}")
        if not isinstance(actuator, str) or actuator not in ACTUATORS:
            raise ConfigError(f"actuator: expected one of {', '.join(ACTUATORS)}, found "
                              f"{actuator!r}")
        self.rti, self.rhs, self.actuator = rti, rhs, actuator
        self.w = rti.w_vector(w)
        self.P = as_array(P, "P", (4, 4))
        self.sample = check_real(sample, "sample", positive=True)
        self.dt_sim = check_real(dt_sim, "dt_sim", positive=True)
        self.t_final = check_real(t_final, "t_final", positive=True)
        self.width = positive_integer(width, "width")
        if abs(self.sample - rti.settings.dt) > 1e-12 * self.sample:
            raise ParameterError(f"sample: expected the RTI interval {rti.settings.dt:g} s, "
                                 f"found {self.sample:g} s")
        self.substeps = int(round(self.sample / self.dt_sim))
        self.steps = int(round(self.t_final / self.sample))
        if abs(self.substeps * self.dt_sim - self.sample) > 1e-9 * self.sample:
            raise ParameterError(f"dt_sim: expected sample = {self.sample:g} s to be a multiple "
                                 f"of {self.dt_sim:g} s")
        if abs(self.steps * self.sample - self.t_final) > 1e-9 * self.t_final:
            raise ParameterError(f"t_final: expected a multiple of {self.sample:g} s, found "
                                 f"{self.t_final:g} s")
        self.param_sizes = tuple(rhs.size_in(i) for i in range(3, rhs.n_in()))
        zs, ts, ps = ca.SX.sym("z", _NZ_PLANT), ca.SX.sym("t"), self._sx_params()
        self.meas_x = ca.Function("meas_x", [zs, ts, *ps], [rhs(zs, ca.DM.zeros(2), ts, *ps)[1]],
                                  ["z", "t"] + [f"p{i}" for i in range(len(ps))], ["x"])
        f = self._loop_function().map(self.width)
        if compile:
            f = compile_function(f, name="wmr_nmpc_loop", flags=LOOP_FLAGS,
                                 build_cache=build_cache)
        self.function = f
        self._numpy = NumpyFunction(f)
        self.compile_time = time.perf_counter() - t0

    # -- construction --------------------------------------------------------------------------
    def _sx_params(self):
        return [ca.SX.sym(f"p{i}", *sz) for i, sz in enumerate(self.param_sizes)]

    def _plant_step(self) -> ca.Function:
        """``(z, tmax, emax, nsat, u_r, t, *params) -> (z_next, tmax', emax', nsat')``: the RK4
        step of the sampled plant (the step of ``hold_function``), with the running torque
        maximum, the running maximum of the excess over the bound and the count of steps that
        start saturated."""
        z, ur, t = ca.SX.sym("z", _NZ_PLANT), ca.SX.sym("u_r", 2), ca.SX.sym("t")
        tm0, em0, ns0 = ca.SX.sym("tmax"), ca.SX.sym("emax"), ca.SX.sym("nsat")
        ps = self._sx_params()
        z_next, (_, tm, ex) = rk4_step(lambda zs, ts: self.rhs(zs, ur, ts, *ps), z, self.dt_sim,
                                       t=t)
        return ca.Function("plant_step", [z, tm0, em0, ns0, ur, t, *ps],
                           [z_next, ca.fmax(tm0, tm), ca.fmax(em0, ex),
                            ns0 + ca.if_else(ex >= 0, 1, 0)],
                           ["z", "tmax", "emax", "nsat", "u_r", "t"]
                           + [f"p{i}" for i in range(len(ps))],
                           ["z_next", "tmax_next", "emax_next", "nsat_next"])

    def _sample_function(self) -> ca.Function:
        """One sample of a run: ``(z, zbar, status, rti_status, k_stop, t, k, *params) ->
        (z', zbar', status', rti_status', k_stop', x, u_r, tau_max, sat_steps)``."""
        nz = self.rti.nz
        z, zbar = ca.MX.sym("z", _NZ_PLANT), ca.MX.sym("zbar", nz)
        st, rst, kst = ca.MX.sym("status"), ca.MX.sym("rti_status"), ca.MX.sym("k_stop")
        t, k = ca.MX.sym("t"), ca.MX.sym("k")
        ps = [ca.MX.sym(f"p{i}", *sz) for i, sz in enumerate(self.param_sizes)]
        x_meas = self.rhs(z, ca.DM.zeros(2), t, *ps)[1]
        s = ca.vertcat(x_meas, z[_THETA], t)
        u, zbar_next, code = self.rti.sample(zbar, s, ca.DM(self.w))
        n = self.substeps
        times = t + ca.DM([[j * self.dt_sim for j in range(n)]])   # T0 + k dt_sim, as hold
        step = self._plant_step().mapaccum("plant_sample", n, [0, 1, 2, 3], [0, 1, 2, 3])
        zs, tms, ems, nss = step(z, 0, -np.inf, 0, u, times, *ps)
        zn, tmax, emax, nsat = zs[:, -1], tms[:, -1], ems[:, -1], nss[:, -1]
        x_end = self.rhs(zn, u, t + n * self.dt_sim, *ps)[1]
        running = st == 0
        finite = ca.sum1(ca.fabs(zn)) < np.inf      # a sum keeps a NaN (mmax drops it)
        over = emax > 0 if self.actuator == "stop" else ca.MX(0)
        new = ca.if_else(code != 0, 1, ca.if_else(finite, ca.if_else(over, 3, 0), 2))
        fail_now = ca.logic_and(running, new != 0)
        ok_now = ca.logic_and(running, new == 0)
        st_out = ca.if_else(running, new, st)
        rst_out = ca.if_else(ca.logic_and(running, code != 0), code, rst)
        kst_out = ca.if_else(fail_now, k, kst)
        z_out = ca.if_else(ok_now, zn, z)
        zbar_out = ca.if_else(ok_now, zbar_next, zbar)
        return ca.Function("nmpc_sample", [z, zbar, st, rst, kst, t, k, *ps],
                           [z_out, zbar_out, st_out, rst_out, kst_out, x_end, u, tmax, nsat],
                           ["z", "zbar", "status", "rti_status", "k_stop", "t", "k"]
                           + [f"p{i}" for i in range(len(ps))],
                           ["z_next", "zbar_next", "status_next", "rti_status_next",
                            "k_stop_next", "x", "u_r", "tau_max", "sat_steps"])

    def _loop_function(self) -> ca.Function:
        """The run: :meth:`_sample_function` folded over the samples (one run)."""
        N = self.steps
        acc = self._sample_function().mapaccum("nmpc_run", N, [0, 1, 2, 3, 4], [0, 1, 2, 3, 4])
        z0, zb0 = ca.MX.sym("z0", _NZ_PLANT), ca.MX.sym("zbar0", self.rti.nz)
        ps = [ca.MX.sym(f"p{i}", *sz) for i, sz in enumerate(self.param_sizes)]
        times = ca.DM([[k * self.sample for k in range(N)]])      # t = k h, as rhc_closed_loop
        ks = ca.DM([list(range(N))])
        Z, ZB, S, RS, KS, X, U, TM, NS = acc(z0, zb0, 0, 0, -1, times, ks, *ps)
        return ca.Function("nmpc_loop", [z0, zb0, *ps],
                           [Z[:, -1], S[:, -1], RS[:, -1], KS[:, -1], X, U, TM, NS],
                           ["z0", "zbar0"] + [f"p{i}" for i in range(len(ps))],
                           ["z", "status", "rti_status", "k_stop", "x", "u_r", "tau_max",
                            "sat_steps"])
    # -- runs ----------------------------------------------------------------------------------
    def initial_state(self, *, xp0, eta0) -> np.ndarray:
        """``z0 = (xp0, eta0, 0)`` (8,)."""
        return np.r_[as_array(xp0, "xp0", (5,)), as_array(eta0, "eta0", (2,)), 0.0]

    def measured_state(self, z0, params=()) -> np.ndarray:
        """``s = (x, theta, 0)`` (6,) the RTI measures at ``z0`` (8,) and ``t = 0``, with the
        run inputs ``params`` of ``rhs`` (one array each): what its initial iterate starts
        from."""
        z0 = as_array(z0, "z0", (_NZ_PLANT,))
        if len(params) != len(self.param_sizes):
            raise ShapeError(f"params: expected {len(self.param_sizes)} arrays, found "
                             f"{len(params)}")
        x = np.array(self.meas_x(z0, 0.0, *params)).ravel()
        return np.r_[x, z0[_THETA], 0.0]

    def run(self, *, z0, zbar0, params=()) -> list[NMPCRun]:
        """Run ``R`` closed loops (any ``R``; ``width`` per call of :attr:`function`).

        Parameters
        ----------
        z0 : array_like, shape (R, 8)
            Initial states ``(xp, eta, 0)``.
        zbar0 : array_like, shape (R, nz)
            Initial RTI iterates (``CompiledRTI.iterate`` of a guess from ``s0``).
        params : sequence of array_like, shape (R, size)
            One array per run input of ``rhs`` (none for an rhs without them).

        Returns
        -------
        list of NMPCRun
        """
        z0 = np.atleast_2d(np.asarray(z0, dtype=float))
        R = z0.shape[0]
        z0 = as_array(z0, "z0", (R, _NZ_PLANT))
        zbar0 = as_array(np.atleast_2d(zbar0), "zbar0", (R, self.rti.nz))
        if len(params) != len(self.param_sizes):
            raise ShapeError(f"params: expected {len(self.param_sizes)} arrays, found "
                             f"{len(params)}")
        params = [as_array(np.asarray(p, dtype=float).reshape(R, -1), f"params[{i}]",
                           (R, sz[0] * sz[1])) for i, (p, sz) in
                  enumerate(zip(params, self.param_sizes))]
        wdt = self.width
        out = []
        for a in range(0, R, wdt):
            b = min(a + wdt, R)
            pad = wdt - (b - a)
            cols = [np.vstack([v[a:b], np.repeat(v[b - 1:b], pad, axis=0)]).T
                    for v in (z0, zbar0, *params)]
            res = self._numpy(*cols)
            out += [self._result(res, j, self.measured_state(
                z0[a + j], [v[a + j] for v in params])[:4]) for j in range(b - a)]
        return out

    def _result(self, res, j, x0) -> NMPCRun:
        Z, S, RS, KS, X, U, TM, NS = res
        N, h = self.steps, self.sample
        code, rcode, kst = int(S[0, j]), int(RS[0, j]), int(KS[0, j])
        X = X[:, j * N:(j + 1) * N].T
        U = U[:, j * N:(j + 1) * N].T
        TM = TM[0, j * N:(j + 1) * N]
        NS = NS[0, j * N:(j + 1) * N]
        K = N if code == 0 else kst                 # applied samples
        xs = np.vstack([x0[None, :], X[:K]])
        status = LOOP_STATUS[code]
        failure = None
        if code == 1:
            failure = (f"RTI (riccati) returned {RTI_STATUS[rcode]!r} at t = {kst * h:.3g} s")
        elif code == 2:
            failure = f"plant state non-finite at t = {kst * h + h:.3g} s"
        elif code == 3:
            failure = f"|tau| = {TM[kst]:.3g} N m at t ~ {kst * h:.3g} s"
        t = np.arange(K + 1) * h
        if code == 0:
            run = float(Z[_J, j])
            term = float(xs[-1] @ self.P @ xs[-1])
            cost = run + term
        else:
            run = term = cost = None
        tc = convergence_time(t, np.hypot(xs[:, 0], xs[:, 1]), finished=code == 0)
        return NMPCRun(cost=cost, running_cost=run, terminal_cost=term, status=status,
                       failure=failure, t=t, x=xs, u_r=U[:K].copy(), tau_max=TM[:K].copy(),
                       convergence_time=tc, saturation_time=float(NS[:K].sum()) * self.dt_sim)


# ====================================================================== a run's trajectory
def _held_monitor(plant) -> ca.Function:
    """``held_monitor(z, u_r, t, theta) -> (x, tau, d_hat, ref, pose_rate, d)`` of the sampled
    plant ``plant`` (:class:`~wmr_symbolic.robot.held_plant.HeldPlantRHS`): the controller's
    error state, the applied torque and the estimate, built from the same functions as
    :func:`~wmr_symbolic.robot.held_plant.held_plant_rhs` (checked: the trajectory's cost,
    errors and torques are the run's, ``tests/test_roa.py``), and the reference, the pose
    rate and the true disturbance the observer estimates (d − d_nominal when compensated), as
    :meth:`SimulationResult.from_run <wmr_symbolic.robot.results.SimulationResult.from_run>`
    records them."""
    from wmr_symbolic.robot.batch_inputs import N_THETA, THETA_SLICES
    from wmr_symbolic.robot.control import estimated_disturbance
    from wmr_symbolic.robot.held_plant import unit_interface
    from wmr_symbolic.robot.model import build_model
    from wmr_symbolic.robot.plant import XP, applied_torque, measurement
    from wmr_symbolic.robot.scenarios import disturbance_signals
    cfg = plant.config
    obs1, interface = unit_interface(cfg)
    z, ur, t = ca.SX.sym("z", _NZ_PLANT), ca.SX.sym("u_r", 2), ca.SX.sym("t")
    th = ca.SX.sym("theta", N_THETA)
    p_true, k_obs = th[THETA_SLICES["p_plant"]], th[THETA_SLICES["observer_gain"]]
    comp = th[THETA_SLICES["compensate_nominal"]]
    ref = cfg.reference.expression(t)
    sr, sa, td = disturbance_signals(t, **{k: th[THETA_SLICES[k]] for k in (
        "tau_d", "tau_d_frequency", "slip_long", "slip_lat", "slip_frequency", "onset")})
    xp, eta = z[XP], z[5:7]
    meas = measurement(xp, sr, p_true)
    eta_in = eta + (k_obs - 1) * obs1.rho_function(interface(meas, ref, ca.DM.zeros(2),
                                                             comp)[0])
    x, _, u_d, d_hat, _ = interface(meas, ref, eta_in, comp)
    tau = applied_torque(ur + u_d, actuator=cfg.controller.actuator,
                         torque_bound=th[THETA_SLICES["torque_bound"]])
    m = build_model()
    # the observer estimates d - d_nominal where the run compensates d_nominal (theta)
    d = estimated_disturbance(m, xp, ref, (sr, sa, td), p_true, ca.DM(cfg.params.vector()),
                              comp)
    return ca.Function("held_monitor", [z, ur, t, th],
                       [x, tau, d_hat, ref, m.pose_rate(xp, sr, p_true), d],
                       ["z", "u_r", "t", "theta"], ["x", "tau", "d_hat", "ref", "pose_rate", "d"])


def nmpc_trajectory(*, plant, run: NMPCRun, cfg, sample: float):
    """The trajectory of an NMPC run at every RK4 step, as a ``SimulationResult``.

    The run's applied controls ``run.u_r`` are held over the sampled plant again from the
    run's initial state: the same right-hand side ``plant.rhs``, the same RK4 step ``cfg.dt``
    and the same step times (``k · sample + j · dt``) as :class:`NMPCLoop`, in CasADi's
    virtual machine, so the trajectory is the run's to rounding.  Recorded at every step:
    the plant state, the observer state and the cost; the error state, applied torque,
    estimate, reference, pose rate and true disturbance of :func:`_held_monitor`.  As every
    ``SimulationResult``, the final sample repeats the previous controller output (``tau``,
    ``u_r``, ``d_hat``); its error state ``x`` is measured there (``x(T)``, where the NMPC's
    ``final_error`` is taken).  There is no critic: ``W`` has no columns.

    Parameters
    ----------
    plant : HeldPlantRHS
        The sampled plant the run was made on (``CompiledRHC.plant``).
    run : NMPCRun
        The run (its ``u_r``, ``status`` and ``failure``).
    cfg : ScenarioConfig
        The run's configuration (initial state, run inputs ``theta``, name).
    sample : float
        The NMPC's sampling period [s], an integer multiple of ``cfg.dt``.

    Returns
    -------
    SimulationResult
        Its metrics (:func:`~wmr_symbolic.robot.results.compute_metrics`) are of the samples
        every ``dt``: the cost, final error, peak torque and saturation time are the run's
        (to rounding); the convergence time is on that finer grid where the sweep row's is at
        the NMPC's samples, so they can differ by up to one sample.
    """
    from wmr_symbolic.robot.held_plant import held_theta
    from wmr_symbolic.robot.results import SimulationResult, compute_metrics
    if not isinstance(run, NMPCRun):
        raise WMRTypeError(f"run: expected NMPCRun, found {type(run).__name__}")
    t0 = time.perf_counter()
    dt = cfg.dt
    h = check_real(sample, "sample", positive=True)
    n = int(round(h / dt))
    if n < 1 or abs(n * dt - h) > 1e-9 * h:
        raise ParameterError(f"sample: expected a multiple of dt = {dt:g} s, found {h:g} s")
    theta = held_theta(cfg)
    z0 = np.array(plant.initial(np.r_[cfg.pose0, cfg.wheel_speeds0], cfg.d_hat0,
                                theta)[0]).ravel()
    K = run.u_r.shape[0]
    steps = K * n
    z, ur, t = ca.SX.sym("z", _NZ_PLANT), ca.SX.sym("u_r", 2), ca.SX.sym("t")
    th = ca.DM(theta)
    z_next = rk4_step(lambda zs, ts: plant.rhs(zs, ur, ts, th), z, dt, t=t)[0]
    step = ca.Function("held_step", [z, ur, t], [z_next], ["z", "u_r", "t"], ["z_next"])
    U = np.repeat(run.u_r.reshape(-1, 2), n, axis=0).T                    # (2, steps)
    times = (np.arange(K)[:, None] * h + np.arange(n)[None, :] * dt).ravel()
    if steps:
        Z = np.array(step.mapaccum("held_run", steps)(z0, U, times[None, :]))
        Z = np.hstack([z0[:, None], Z])
    else:
        Z = z0[:, None]
    t_grid = np.arange(steps + 1) * dt
    U_all = np.hstack([U, U[:, -1:]]) if steps else np.zeros((2, 1))
    mon = _held_monitor(plant).map(steps + 1)
    x, tau, d_hat, ref, prate, d = (np.array(a) for a in mon(Z, U_all, t_grid[None, :],
                                                              np.tile(theta[:, None],
                                                                      (1, steps + 1))))
    if steps:   # the final sample repeats the previous controller output
        tau[:, -1], d_hat[:, -1] = tau[:, -2], d_hat[:, -2]
    res = dict(t=t_grid, xp=Z[0:5].T, W=np.zeros((steps + 1, 0)), eta=Z[5:7].T, J=Z[_J],
               x=x.T, tau=tau.T, u_r=U_all.T, d_hat=d_hat.T, d=d.T, ref=ref.T, pose_rate=prate.T)
    metrics = compute_metrics(res, status=run.status, failure=run.failure,
                              wall_time=time.perf_counter() - t0, method="rk4", dt=dt,
                              torque_bound=float(cfg.controller.torque_bound))
    return SimulationResult(name=cfg.name, status=run.status, metrics=metrics,
                            config=cfg.to_dict(), **res)
