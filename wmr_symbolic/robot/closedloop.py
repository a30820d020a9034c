"""The WMR closed loop: plant (slip, τ_d) + online ADP (18)/(19) + observer (22)/(21).

The controller measures the pose, its rate and the wheel speeds; from them it forms the error
state x = (e_p, ė_p + λ e_p) and the yaw rate ω exactly (a measurement, so with the plant's
true kinematics).  Its *model* f(x, ω), g_u(x) uses the nominal parameters.  The controller's
torque is τ = u_r + u_d (+ probing, if enabled), u_r from the critic (19), u_d = −Z⁻¹ d̂ (21);
the actuator applies it clipped to ±``torque_bound`` (``controller.actuator = "saturate"``, as
the guarded C controller) or as it is (``"stop"``: the run stops where it exceeds the bound),
and the plant and the observer get the applied torque.

Simulation state ``z = (xp (5), W (N), eta (2), J (1))``, N the size of the critic's basis
(``controller.critic``; :attr:`WMRClosedLoop.layout`, :func:`wmr_symbolic.robot.plant.state_layout`;
:mod:`wmr_symbolic.robot.plant`, whose measurement and plant rates the loop is built from); J
accumulates ∫ xᵀQx + u_rᵀRu_r dt.
With ``controller.critic_interval = k > 1`` (multi-rate) W is held in the RK4 state (Ẇ = 0)
and advanced by :attr:`WMRClosedLoop.critic_step` (an Euler step of length k·dt) at the samples
j = 0, k, 2k, ... before the policy of that sample uses it: ``Z[:, j + 1]`` holds the updated
weights, ``Z[:, j]`` those before the update (:func:`update_flags`, the step's ``update`` input).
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
    StateLayout,
    applied_torque,
    join_state,
    measurement,
    monitor,
    plant_rates,
    state_layout,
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
    #: (z, t, dt) -> (z_next, monitor); multi-rate (critic_interval > 1, learning):
    #: (z, t, dt, update) -> ..., the critic's Euler step first where update != 0
    step: ca.Function
    signals: ca.Function    # t -> (ref, slip_rate, slip_acc, tau_d)
    #: the step folded over n steps (``WMRClosedLoop._fold``), by n
    folds: dict = field(default_factory=dict, compare=False, repr=False)


def _rk4_step(rhs: ca.Function, sym) -> ca.Function:
    """``closed_loop_step(z, t, dt) -> (z_next, monitor)``: one RK4 step of ``rhs(z, t)``,
    flattened into one SX graph (``sym = casadi.SX``) or as four calls to ``rhs`` (``casadi.MX``);
    ``monitor`` is taken at the start of the step."""
    z, t, dt = sym.sym("z", rhs.size1_in(0)), sym.sym("t"), sym.sym("dt")
    z_next, (mon0,) = rk4_step(rhs, z, dt, t=t)
    return ca.Function("closed_loop_step", [z, t, dt], [z_next, mon0],
                       ["z", "t", "dt"], ["z_next", "monitor"])


def _multirate_step(rhs: ca.Function, update: ca.Function, sym) -> ca.Function:
    """``closed_loop_step(z, t, dt, update) -> (z_next, monitor)``: the multi-rate step.

    Where ``update`` (the sample's flag, 1 at the critic's update samples) is nonzero, the state
    is first replaced by ``critic_update(z, t, dt)`` (the critic's Euler step from the
    measurement at ``t``); then one RK4 step of ``rhs`` (whose ``W_dot`` is 0) from that state,
    as :func:`_rk4_step`, so the policy of the sample already uses the updated weights."""
    z, t, dt, flag = (sym.sym("z", rhs.size1_in(0)), sym.sym("t"), sym.sym("dt"),
                      sym.sym("update"))
    z1 = ca.if_else(flag != 0, update(z, t, dt), z)
    z_next, (mon0,) = rk4_step(rhs, z1, dt, t=t)
    return ca.Function("closed_loop_step", [z, t, dt, flag], [z_next, mon0],
                       ["z", "t", "dt", "update"], ["z_next", "monitor"])


def update_flags(start: int, n: int, interval: int) -> np.ndarray:
    """The critic's update flags of samples ``start .. start + n − 1``: 1.0 where the sample
    index is a multiple of ``interval`` (the first update at sample 0, t = 0), else 0.0;
    shape (1, n)."""
    return ((start + np.arange(n)) % interval == 0).astype(float)[None, :]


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

    Attributes
    ----------
    layout : wmr_symbolic.robot.plant.StateLayout
        Where ``xp``, ``W``, ``eta`` and ``J`` are in ``z`` (N = the critic's basis size).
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
        self.layout: StateLayout = state_layout(self.adp.N)
        #: measurement and compensation, shared with every other closed loop of the toolkit
        self.interface = control_interface(config, self.observer)
        self.fns = self._build()

    # ------------------------------------------------------------------ construction
    def _control_expressions(self, meas, ref, W, eta, t) -> dict:
        """The controller's expressions at symbols ``meas, ref, W, eta, t``: ``tau`` (the
        controller's torque ``u_r + u_d`` + probing, before the actuator), ``W_dot``, ``u_r``,
        ``d_hat``, ``x`` and the observer's inputs ``w_obs``."""
        x, omega, u_d, d_hat, w_obs = self.interface(meas, ref, eta)
        if self.policy is None:
            u_r = self.adp.policy(x, W, omega)
        else:
            u_r = policy_control(self.policy, x, omega)
        tau = u_r + u_d + self.adp.probe(t)
        learning = self.config.controller.learning and self.policy is None
        # multi-rate: W is held between the critic's updates (critic_step), so no rate here
        continuous = learning and not self.multirate
        W_dot = self.adp.weight_rate(x, W, omega) if continuous else ca.SX.zeros(W.numel())
        return {"tau": tau, "W_dot": W_dot, "u_r": u_r, "d_hat": d_hat, "x": x, "w_obs": w_obs}

    @property
    def critic_interval(self) -> int:
        """``controller.critic_interval``: control samples per critic update (1: continuous)."""
        return self.config.controller.critic_interval

    @property
    def multirate(self) -> bool:
        """Whether the critic learns at a lower rate than the control sample: it learns
        (``controller.learning``, no replacement policy) and ``critic_interval > 1``."""
        return (self.critic_interval > 1 and self.config.controller.learning
                and self.policy is None)

    def _critic_step(self) -> ca.Function:
        """The multi-rate critic update as a function of what the controller measures.

        ``critic_step(meas, ref, W, eta, h) -> W_next``: the error state and ω from the
        measurement (the controller's interface; ``eta`` does not enter them, it is an input so
        that the call matches the controller step's), then
        :attr:`wmr_symbolic.engines.adp.OnlineADP.critic_step` of length ``h`` [s] (``h =
        critic_interval · dt`` in the loops and the exported C).
        """
        meas = ca.SX.sym("meas", 8)
        ref = ca.SX.sym("ref", 6)
        W = ca.SX.sym("W", self.layout.n_weights)
        eta = ca.SX.sym("eta", 2)
        h = ca.SX.sym("h")
        x, omega = self.interface(meas, ref, eta)[0:2]
        return ca.Function("critic_step", [meas, ref, W, eta, h],
                           [self.adp.critic_step(x, W, omega, h)],
                           ["meas", "ref", "W", "eta", "h"], ["W_next"])

    def _critic_update(self, signals: ca.Function) -> ca.Function:
        """``critic_update(z, t, dt) -> z_updated``: ``z`` with W advanced by :attr:`critic_step` of
        length ``critic_interval · dt`` from the measurement at ``t`` (plant's true kinematics
        and slip, as the right-hand side measures)."""
        lay = self.layout
        z, t, dt = ca.SX.sym("z", lay.nz), ca.SX.sym("t"), ca.SX.sym("dt")
        ref, sr = signals(t)[0:2]
        xp, W, eta = z[lay.xp], z[lay.W], z[lay.eta]
        meas = measurement(xp, sr, ca.DM(self.config.plant_params.vector()))
        W_next = self.critic_step(meas, ref, W, eta, self.critic_interval * dt)
        return ca.Function("critic_update", [z, t, dt],
                           [join_state(xp, W_next, eta, z[lay.J])], ["z", "t", "dt"],
                           ["z_updated"])

    def _controller(self) -> ca.Function:
        """The controller as one function of what it measures (nominal parameters baked in).

        ``controller(meas, ref, W, eta, t) -> (tau, W_dot, eta_dot, u_r, d_hat, x)`` with
        ``meas = (x_M, y_M, θ, ẋ_M, ẏ_M, θ̇, φ̇_R, φ̇_L)`` (pose, pose rate, wheel speeds):
        the controller's own torque (before the actuator, as the exported
        ``wmr_controller_step``) and the observer rate of that torque.  The closed loop
        (:meth:`_rhs_signals`) feeds the plant and the observer the applied torque
        (:func:`~wmr_symbolic.robot.plant.applied_torque`).
        """
        meas = ca.SX.sym("meas", 8)
        ref = ca.SX.sym("ref", 6)
        W = ca.SX.sym("W", self.layout.n_weights)
        eta = ca.SX.sym("eta", 2)
        t = ca.SX.sym("t")
        c = self._control_expressions(meas, ref, W, eta, t)
        eta_dot = self.observer.eta_rate(c["x"], c["tau"], eta, c["w_obs"])
        return ca.Function("controller", [meas, ref, W, eta, t],
                           [c["tau"], c["W_dot"], eta_dot, c["u_r"], c["d_hat"], c["x"]],
                           ["meas", "ref", "W", "eta", "t"],
                           ["tau", "W_dot", "eta_dot", "u_r", "d_hat", "x"])

    def _rhs_signals(self) -> ca.Function:
        """Closed-loop right-hand side with the exogenous signals as inputs.

        ``closed_loop_rhs_signals(z, t, ref, slip_rate, slip_acc, tau_d) -> (z_dot, monitor)``;
        shared by the simulator (signals from the scenario) and the C code generator (signals
        as inputs).  The plant and the observer get the torque the actuator applies
        (``controller.actuator``, :func:`~wmr_symbolic.robot.plant.applied_torque`), which the
        monitor reports as ``tau``.
        """
        cfg, m = self.config, self.model
        p_true = ca.DM(cfg.plant_params.vector())
        p_nom = ca.DM(cfg.params.vector())
        lay = self.layout
        z = ca.SX.sym("z", lay.nz)
        t = ca.SX.sym("t")
        ref = ca.SX.sym("ref", 6)
        sr = ca.SX.sym("slip_rate", 3)
        sa = ca.SX.sym("slip_acc", 3)
        td = ca.SX.sym("tau_d", 2)
        xp, W, eta = z[lay.xp], z[lay.W], z[lay.eta]
        meas = measurement(xp, sr, p_true)
        c = self._control_expressions(meas, ref, W, eta, t)
        u_r, d_hat, x, W_dot = c["u_r"], c["d_hat"], c["x"], c["W_dot"]
        # the actuator (clipped to ±torque_bound, or as commanded): the plant and the observer
        # get the applied torque
        tau = applied_torque(c["tau"], actuator=cfg.controller.actuator,
                             torque_bound=cfg.controller.torque_bound)
        eta_dot = self.observer.eta_rate(x, tau, eta, c["w_obs"])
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
        z = ca.SX.sym("z", self.layout.nz)
        z_dot, mon = self.rhs_signals(z, t, ref, sr, sa, td)
        rhs = ca.Function("closed_loop_rhs", [z, t], [z_dot, mon], ["z", "t"], ["z_dot", "monitor"])
        #: the multi-rate critic update (meas, ref, W, eta, h) -> W_next; None when the critic's
        #: law is continuous (critic_interval = 1) or it does not learn
        self.critic_step = self._critic_step() if self.multirate else None
        update = self._critic_update(signals) if self.multirate else None

        def form(sym):
            if update is None:
                return _rk4_step(rhs, sym)
            return _multirate_step(rhs, update, sym)
        if self.jit:
            # the RK4 step as an MX graph of four calls to the SX right-hand side: its C holds
            # the right-hand side once, so gcc -O1 compiles it in a fraction of the time of the
            # flattened step (bit for bit the same results)
            from wmr_symbolic.engines.build import compile_function
            step = compile_function(form(ca.MX), name="wmr_closed_loop_step",
                                    flags=COMPILE_FLAGS, build_cache=self.build_cache)
        else:
            step = form(ca.SX)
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
        W0 : array_like, shape (N,), optional
            Initial critic weights (N = ``layout.n_weights``).

        Returns
        -------
        WMRClosedLoop
        """
        changes = {}
        if pose0 is not None:
            changes["pose0"] = tuple(float(v) for v in as_array(pose0, "pose0", (3,)))
        if W0 is not None:
            changes["W0"] = tuple(float(v) for v in as_array(W0, "W0",
                                                             (self.layout.n_weights,)))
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
            ``Z`` (nz, K) simulation states from t = 0 (it ends early at the first non-finite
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
            if self.fns.step.n_in() == 4:   # multi-rate: the critic's flags of the samples
                zn, mon = self._fold(n)(z, tgrid, dt,
                                        update_flags(done, n, self.critic_interval))
            else:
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

        Returns the state matrix ``(nz, K)`` at ``t = 0, dt, ...`` up to ``t_final``.
        The critic's law must be continuous (``critic_interval = 1`` or no learning): the
        multi-rate update is a discrete map of the control samples, not an ODE.
        """
        if self.multirate:
            from wmr_symbolic.core.errors import ConfigError
            raise ConfigError(f"controller.critic_interval: expected 1 (a continuous critic "
                              f"law) for the CVODES reference, found {self.critic_interval}")
        cfg = self.config
        NZ = self.layout.nz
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
