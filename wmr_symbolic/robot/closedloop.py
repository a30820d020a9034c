"""The WMR closed loop: plant (slip, τ_d) + online ADP (18)/(19) + observer (22)/(21).

The controller measures the pose, its rate and the wheel speeds; from them it forms the error
state x = (e_p, ė_p + λ e_p) and the yaw rate ω exactly (a measurement, so with the plant's
true kinematics).  Its *model* f(x, ω), g_u(x) uses the nominal parameters.  The applied torque
is τ = u_r + u_d (+ probing, if enabled), u_r from the critic (19), u_d = −Z⁻¹ d̂ (21).

Simulation state ``z = (xp (5), W (10), eta (2), J (1))`` (:mod:`wmr_symbolic.robot.plant`,
whose measurement and plant rates the loop is built from); J accumulates ∫ xᵀQx + u_rᵀRu_r dt.
The time loop is a CasADi RK4 step (:func:`wmr_symbolic.engines.integrate.rk4_step`) folded
with ``mapaccum`` over the horizon (:meth:`WMRClosedLoop.simulate`); an adaptive CVODES mode
(:meth:`WMRClosedLoop.simulate_cvodes`) is used to show that the fixed-step result is converged.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field, replace
from functools import cached_property

import casadi as ca
import numpy as np

from wmr_symbolic.core.checks import as_array
from wmr_symbolic.core.progress import check_progress, report
from wmr_symbolic.engines.evaluate import NumpyFunction
from wmr_symbolic.engines.integrate import rk4_step
from wmr_symbolic.robot.control import (
    check_policy,
    control_interface,
    controller_parts,
    policy_control,
)
from wmr_symbolic.robot.model import build_model
from wmr_symbolic.robot.plant import (
    ETA,
    NZ,
    WEIGHTS,
    XP,
    join_state,
    measurement,
    monitor,
    plant_rates,
)
from wmr_symbolic.robot.results import SimulationResult
from wmr_symbolic.robot.scenarios import ScenarioConfig

#: Compiler flags of the step.  The step is generated as an MX graph of four calls to the SX
#: right-hand side, so its C holds the right-hand side once (the flattened step of the
#: ``learned`` preset has about four times the instructions): it compiles several times faster
#: than the flattened step, even at a higher optimisation level, and runs faster.  Same
#: results bit for bit.
COMPILE_FLAGS = ("-O1",)


@dataclass(frozen=True)
class StepFunctions:
    """Named CasADi functions of one closed loop."""

    rhs: ca.Function        # (z, t) -> (z_dot, tau, u_r, x, d_hat, det_kappa, omega)
    step: ca.Function       # (z, t, dt) -> (z_next, monitor)
    signals: ca.Function    # t -> (ref, slip_rate, slip_acc, tau_d)
    #: the step folded over n steps (``WMRClosedLoop._fold``), by n
    folds: dict = field(default_factory=dict, compare=False, repr=False)


def _rk4_step(rhs: ca.Function, sym) -> ca.Function:
    """``closed_loop_step(z, t, dt) -> (z_next, monitor)``: one RK4 step of ``rhs(z, t)``,
    flattened into one SX graph (``sym = casadi.SX``) or as four calls to ``rhs`` (``casadi.MX``);
    ``monitor`` is taken at the start of the step."""
    z, t, dt = sym.sym("z", NZ), sym.sym("t"), sym.sym("dt")
    z_next, (mon0,) = rk4_step(rhs, z, dt, t=t)
    return ca.Function("closed_loop_step", [z, t, dt], [z_next, mon0],
                       ["z", "t", "dt"], ["z_next", "monitor"])


class WMRClosedLoop:
    """Closed loop of one scenario.

    Parameters
    ----------
    config : ScenarioConfig
    policy : casadi.Function, optional
        Replaces the critic's policy (19): ``(x) -> u_r`` or ``(x, omega) -> u_r`` (e.g. an LQR
        or NMPC law); the critic is then frozen.
    jit : bool
        Compile the RK4 step to native code with the system C compiler ``cc``
        (:func:`wmr_symbolic.engines.build.compile_function`: CasADi's C code generation of
        the step as four calls to the right-hand side, :data:`COMPILE_FLAGS`; then much
        faster than CasADi's virtual machine).  ``False`` uses the virtual machine.  A missing
        compiler is an error, not a silent fallback.
    build_cache : wmr_symbolic.core.cache.BuildCache or ResultCache, optional
        Keep the compiled step in the build cache's folder (a result cache: its build cache)
        and load it from there when the same step is compiled again; without it the library is
        compiled in a temporary folder (once per process).  Nothing
        is written to the working directory either way.
    """

    def __init__(self, config: ScenarioConfig, *, jit: bool = True, policy: ca.Function | None = None,
                 build_cache=None):
        from wmr_symbolic.core.cache import as_build_cache
        as_build_cache(build_cache, "build_cache")
        self.build_cache = build_cache
        if not isinstance(config, ScenarioConfig):
            from wmr_symbolic.core.errors import WMRTypeError
            raise WMRTypeError(f"config: expected ScenarioConfig, found {type(config).__name__}")
        self.config = config
        self.jit = bool(jit)
        self.policy = check_policy(policy)
        self.model = build_model(cache=build_cache)
        self.adp, self.observer = controller_parts(config)
        #: measurement and compensation, shared with every other closed loop of the toolkit
        self.interface = control_interface(config, self.observer)
        self.fns = self._build()

    # ------------------------------------------------------------------ construction
    def _controller(self) -> ca.Function:
        """The controller as one function of what it measures (nominal parameters baked in).

        ``controller(meas, ref, W, eta, t) -> (tau, W_dot, eta_dot, u_r, d_hat, x)`` with
        ``meas = (x_M, y_M, θ, ẋ_M, ẏ_M, θ̇, φ̇_R, φ̇_L)`` (pose, pose rate, wheel speeds).
        """
        cfg = self.config
        meas = ca.SX.sym("meas", 8)
        ref = ca.SX.sym("ref", 6)
        W = ca.SX.sym("W", 10)
        eta = ca.SX.sym("eta", 2)
        t = ca.SX.sym("t")
        x, omega, u_d, d_hat, w_obs = self.interface(meas, ref, eta)
        if self.policy is None:
            u_r = self.adp.policy(x, W, omega)
        else:
            u_r = policy_control(self.policy, x, omega)
        tau = u_r + u_d + self.adp.probe(t)
        learning = cfg.controller.learning and self.policy is None
        W_dot = self.adp.weight_rate(x, W, omega) if learning else ca.SX.zeros(10)
        eta_dot = self.observer.eta_rate(x, tau, eta, w_obs)
        return ca.Function("controller", [meas, ref, W, eta, t],
                           [tau, W_dot, eta_dot, u_r, d_hat, x],
                           ["meas", "ref", "W", "eta", "t"],
                           ["tau", "W_dot", "eta_dot", "u_r", "d_hat", "x"])

    def _rhs_signals(self) -> ca.Function:
        """Closed-loop right-hand side with the exogenous signals as inputs.

        ``closed_loop_rhs_signals(z, t, ref, slip_rate, slip_acc, tau_d) -> (z_dot, monitor)``;
        shared by the simulator (signals from the scenario) and the C code generator (signals
        as inputs).
        """
        cfg, m = self.config, self.model
        p_true = ca.DM(cfg.plant_params.vector())
        p_nom = ca.DM(cfg.params.vector())
        z = ca.SX.sym("z", NZ)
        t = ca.SX.sym("t")
        ref = ca.SX.sym("ref", 6)
        sr = ca.SX.sym("slip_rate", 3)
        sa = ca.SX.sym("slip_acc", 3)
        td = ca.SX.sym("tau_d", 2)
        xp, W, eta = z[XP], z[WEIGHTS], z[ETA]
        meas = measurement(xp, sr, p_true)
        tau, W_dot, eta_dot, u_r, d_hat, x = self.controller(meas, ref, W, eta, t)
        xp_dot, J_dot = plant_rates(xp, tau, x=x, u_r=u_r, signals=(sr, sa, td), p_plant=p_true,
                                    Q=cfg.controller.Q, R=cfg.controller.R)
        z_dot = join_state(xp_dot, W_dot, eta_dot, J_dot)
        mon = monitor(tau=tau, u_r=u_r, x=x, d_hat=d_hat, det_kappa=m.det_kappa(x, p_nom),
                      omega=meas[5])
        return ca.Function("closed_loop_rhs_signals", [z, t, ref, sr, sa, td], [z_dot, mon],
                           ["z", "t", "ref", "slip_rate", "slip_acc", "tau_d"],
                           ["z_dot", "monitor"])

    def _build(self) -> StepFunctions:
        cfg = self.config
        t = ca.SX.sym("t")
        ref = cfg.reference.expression(t)
        sr, sa, td = cfg.disturbance.expression(t)
        signals = ca.Function("signals", [t], [ref, sr, sa, td], ["t"],
                              ["ref", "slip_rate", "slip_acc", "tau_d"])
        self.controller = self._controller()
        self.rhs_signals = self._rhs_signals()
        z = ca.SX.sym("z", NZ)
        z_dot, mon = self.rhs_signals(z, t, ref, sr, sa, td)
        rhs = ca.Function("closed_loop_rhs", [z, t], [z_dot, mon], ["z", "t"], ["z_dot", "monitor"])
        if self.jit:
            # the RK4 step as an MX graph of four calls to the SX right-hand side: its C holds
            # the right-hand side once, so gcc -O1 compiles it in a fraction of the time of the
            # flattened step (bit for bit the same results)
            from wmr_symbolic.engines.build import compile_function
            step = compile_function(_rk4_step(rhs, ca.MX), name="wmr_closed_loop_step",
                                    flags=COMPILE_FLAGS, build_cache=self.build_cache)
        else:
            step = _rk4_step(rhs, ca.SX)
        return StepFunctions(rhs=rhs, step=step, signals=signals)

    def with_initial_state(self, *, pose0=None, W0=None) -> "WMRClosedLoop":
        """The same compiled loop from another initial pose and/or critic weights.

        The initial state is an input of the compiled step, so nothing is rebuilt or
        recompiled: the returned loop shares :attr:`fns` and differs only in ``config.pose0``
        and ``config.W0`` (which its results record).

        Parameters
        ----------
        pose0 : array_like, shape (3,), optional
            Initial pose (x_M, y_M, θ) [m, m, rad].
        W0 : array_like, shape (10,), optional
            Initial critic weights.

        Returns
        -------
        WMRClosedLoop
        """
        changes = {}
        if pose0 is not None:
            changes["pose0"] = tuple(float(v) for v in as_array(pose0, "pose0", (3,)))
        if W0 is not None:
            changes["W0"] = tuple(float(v) for v in as_array(W0, "W0", (10,)))
        other = copy.copy(self)
        other.__dict__.pop("horizon", None)
        other.config = replace(self.config, **changes)
        return other

    def z0(self) -> np.ndarray:
        """Initial simulation state (pose, wheel speeds, W0, η0 so that d̂(0) = d_hat0, J = 0)."""
        cfg = self.config
        xp0 = np.r_[cfg.pose0, cfg.wheel_speeds0]
        ref0, sr0, _, _ = self.fns.signals(0.0)
        # the controller's own measurement of x(0) (nominal L and λ), as in _controller
        prate0 = self.model.pose_rate(xp0, sr0, cfg.plant_params.vector())
        x0 = np.array(self.model.error_state_from_pose(xp0[0:3], prate0, ref0,
                                                       cfg.params.vector())).ravel()
        eta0 = self.observer.eta0_for(x0=x0, d_hat0=np.array(cfg.d_hat0))
        return np.r_[xp0, cfg.W0, np.ravel(eta0), 0.0]

    @cached_property
    def horizon(self) -> ca.Function:
        """The RK4 step folded over ``config.steps`` steps (time loop inside CasADi)."""
        return self.fns.step.mapaccum("closed_loop_horizon", self.config.steps, [0], [0])

    # ------------------------------------------------------------------ simulation
    def simulate(self, *, progress=None):
        """Run the fixed-step closed loop; returns a :class:`~wmr_symbolic.robot.results.SimulationResult`.

        The horizon is evaluated in chunks of at most 5000 steps (one compiled ``mapaccum`` per
        chunk length) so that ``progress`` (a :class:`~wmr_symbolic.core.progress.Reporter`) gets
        the steps of each chunk as they are done; failure checks run on every
        sample afterwards.
        """
        Z, MON, wall = self.trajectory(progress=progress)
        return SimulationResult.from_run(loop=self, Z=Z, MON=MON, wall_time=wall, method="rk4")

    def _fold(self, n: int) -> NumpyFunction:
        """The step folded over ``n`` steps, evaluated on numpy arrays (built once per ``n``;
        shared with the loops of :meth:`with_initial_state`)."""
        folds = self.fns.folds
        if n not in folds:
            folds[n] = NumpyFunction(self.fns.step.mapaccum(f"closed_loop_fold_{n}", n, [0], [0]))
        return folds[n]

    def trajectory(self, *, progress=None) -> tuple[np.ndarray, np.ndarray, float]:
        """The raw fixed-step run of :meth:`simulate`, without its result object.

        Returns
        -------
        (numpy.ndarray, numpy.ndarray, float)
            ``Z`` (NZ, K) simulation states from t = 0 (it ends early at the first non-finite
            chunk; :func:`~wmr_symbolic.robot.results.check_failures` finds the failure),
            ``MON`` (12, K - 1) monitor per step and the wall-clock time [s].
        """
        check_progress(progress)
        cfg = self.config
        steps, dt = cfg.steps, cfg.dt
        chunk = min(steps, 5000)
        z_init = self.z0()
        z = z_init
        zs, mons = [], []
        t0 = time.perf_counter()
        done = 0
        while done < steps:
            n = min(chunk, steps - done)
            tgrid = (done + np.arange(n)) * dt
            zn, mon = self._fold(n)(z, tgrid, dt)
            zs.append(zn)
            mons.append(mon)
            z = zn[:, -1]
            done += n
            report(progress, n)
            if not np.all(np.isfinite(z)):
                break
        wall = time.perf_counter() - t0
        Z = np.hstack([z_init[:, None]] + zs)
        MON = np.hstack(mons)
        return Z, MON, wall

    def simulate_cvodes(self, *, t_final=None, rtol=1e-9, atol=1e-9, samples=None):
        """Adaptive-step reference solution (CVODES) sampled on the fixed-step grid.

        Returns the state matrix ``(NZ, K)`` at ``t = 0, dt, ...`` up to ``t_final``.
        """
        cfg = self.config
        t_final = cfg.t_final if t_final is None else t_final
        z = ca.SX.sym("z", NZ)
        t = ca.SX.sym("t")
        zdot, _ = self.fns.rhs(z, t)
        dae = {"x": ca.vertcat(z, t), "ode": ca.vertcat(zdot, 1)}
        k = int(round(t_final / cfg.dt)) if samples is None else samples
        grid = np.linspace(0.0, t_final, k + 1)[1:]
        integ = ca.integrator("cvodes_ref", "cvodes", dae, 0.0, grid,
                              {"abstol": atol, "reltol": rtol, "max_num_steps": 10 ** 7})
        out = np.array(integ(x0=np.r_[self.z0(), 0.0])["xf"])[:NZ]
        return np.hstack([self.z0()[:, None], out])
