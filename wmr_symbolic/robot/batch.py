"""Compile once, run many: the WMR closed loop as one parametric, batched CasADi function.

:class:`~wmr_symbolic.robot.closedloop.WMRClosedLoop` bakes gains, parameters and disturbance
settings into its compiled step, so every configuration of a sweep pays a compile.  Here what a
sweep varies is an *input* of one compiled function, and many runs are evaluated per call:

* the RK4 step of the closed loop (plant + the controller of
  :func:`~wmr_symbolic.robot.control.control_interface`, the ADP critic (18)/(19) or a fixed
  policy, the observer (22)/(21)) with a per-run status carried in the state, so that a run
  stops — its state is frozen — at its first failure;
* folded over ``chunk`` steps (``Function.fold``), mapped over ``width`` runs
  (``Function.map``) and compiled to native code as one function
  (:func:`wmr_symbolic.engines.build.compile_function`, :data:`COMPILE_FLAGS`).  Python calls
  it once per chunk of steps for ``width`` runs at a time; after each chunk the runs still
  going are packed into as few calls as they fill (a failed run costs nothing more), and it
  stops when none is left.

Run inputs (one value per run, :data:`RUN_INPUTS`)
    initial pose, wheel speeds, critic weights and d̂(0); the plant's parameter vector ``p``
    (model error); the disturbance amplitudes, frequencies and onset of
    :class:`~wmr_symbolic.robot.scenarios.DisturbanceSpec`; the observer gain ``k``; α1 and
    α2 of (18); the stopping thresholds ``torque_bound`` and ``kappa_margin``; the phase times
    of the reference; ``compensate_nominal`` (1 or 0).

Compile time (one value per :class:`BatchedClosedLoop`)
    the reference's speed, radius, heading and start, and whether it starts on the line or
    on the circle (:func:`~wmr_symbolic.robot.batch_inputs.reference_class`; its phase times
    are a run input, so a line and a switch share a loop), ``dt``, ``Q``, ``R``, the critic basis, the
    controller's nominal parameters (``params``: also λ and L), the ``actuator``,
    ``learning``, probing, ``stabilizing_switch``, ``critic_interval`` (multi-rate: the
    critic's Euler step at the samples whose index, carried in the state, is a multiple of
    it) and a replacement ``policy`` (e.g. LQR).
    ``weight_bound`` is not supported (the projection makes (18) nonlinear in α1, α2).
    ``t_final`` is a per-call argument (every run of a call has the same horizon).

How the gains become inputs
    The weight rate is ``Ẇ = α1 T1(x, W, ω) + α2 T2(x, W, ω) + E(x, W, ω)``: (18) is linear in
    α1 and α2 (the stabilizing switch, if on, gates T2 by a condition independent of the
    gains), and ``E`` collects what does not depend on them (Bellman-error extrapolation, if
    configured; 0 for the paper's law).  So the engine is built three times, with (α1, α2) =
    (1, 0), (2, 0) and (1, 1): ``T1``, ``T2`` and ``E`` are their differences.  The observer's default
    design ``ρ(x) = k ρ₁(x)`` is linear in the gain: with the unit-gain observer, the state
    ``η`` of the gain-``k`` observer is passed as ``η + (k − 1) ρ₁(x)`` (so the shared
    interface forms ``d̂ = η + k ρ₁(x)`` and the compensation from it) and
    ``η̇ = k η̇₁``.  Both identities are checked numerically when a loop is built
    (:meth:`BatchedClosedLoop._check_linearity`), and the whole loop against
    ``WMRClosedLoop.simulate`` by ``tests/test_batch.py``.  The compensation of ``d_nominal``
    is a switch, not a gain: the loop has the observer of ``compensate_nominal = true`` and
    the run input selects ``d_nominal`` or exact zeros wherever the setting acts (``u_d``, the
    observer's model, the true ``d − d_nominal`` of ``observer_error_rms``;
    :func:`~wmr_symbolic.robot.control.control_interface`), so a run gives the bits of the
    loop compiled with the setting (``x + 0 = x``).

Status and metrics
    Codes :data:`STATUS`: a run stops at the first step ``k`` at which its state or controller
    output is non-finite, ``|e_p1 + L| < kappa_margin`` or, with ``controller.actuator =
    "stop"``, ``max |τ_i| > torque_bound`` (in this priority), or when the next state is
    non-finite (then at ``k + 1``) — the definitions of
    :func:`~wmr_symbolic.robot.results.check_failures`.  With the default ``"saturate"`` the
    applied torque is clipped to ``±torque_bound`` (:func:`~wmr_symbolic.robot.plant.saturate`,
    as the single loop and the guarded C controller) and ``saturation_time`` counts the time
    at the bound.  The metrics of
    :func:`~wmr_symbolic.robot.results.compute_metrics` that need no stored trajectory are
    accumulated in the state over the valid samples (``observer_error_rms_last_10s`` is not).
    The outcome of a run (``ok``, ``not_converged`` or the cause) is
    :meth:`BatchResult.sweep_status`, i.e. :func:`wmr_symbolic.robot.outcome.run_outcome`.
"""

from __future__ import annotations

import time
from dataclasses import fields, replace
from numbers import Integral

import casadi as ca
import numpy as np

from wmr_symbolic.core.errors import ConfigError, ParameterError, WMRTypeError
from wmr_symbolic.engines.evaluate import NumpyFunction
from wmr_symbolic.engines.integrate import rk4_step
from wmr_symbolic.robot.control import (
    check_policy,
    control_interface,
    controller_parts,
    estimated_disturbance,
    policy_control,
)
from wmr_symbolic.robot.model import build_model
from wmr_symbolic.robot.plant import (
    MONITOR_BLOCKS,
    N_MONITOR,
    StateLayout,
    applied_torque,
    join_state,
    measurement,
    monitor,
    plant_rates,
    saturated,
    state_layout,
)
from wmr_symbolic.robot.batch_inputs import (
    INITIAL_KEYS,
    N_THETA,
    RUN_INPUTS,
    THETA_KEYS,
    THETA_SLICES,
    check_inputs,
    compile_key,
    init_layout,
    inputs_for_key,
    run_inputs,
)
from wmr_symbolic.robot.outcome import CONVERGENCE_RADIUS
from wmr_symbolic.robot.results import BatchResult
from wmr_symbolic.robot.scenarios import DisturbanceSpec, ScenarioConfig, disturbance_signals

__all__ = ["RUN_INPUTS", "STATUS", "BatchedClosedLoop", "BatchResult", "run_inputs",
           "compile_key"]

#: Status codes of the batched runs (index = code).
STATUS = ("ok", "non_finite_state", "singular_kappa", "torque_bound")

# augmented state: z (nz = N + 8 for N critic weights), then the run's bookkeeping
_AUX = ("k", "k_end", "status", "k_fail", "J_valid", "peak_tau", "err_sq", "last_out", "err_sq_out",
        "max_after", "last_err", "obs_sq", "d_hat_last1", "d_hat_last2", "tau_fail", "sat_steps",
        "sat_last", "x_last1", "x_last2", "x_last3", "x_last4")


# ====================================================================== signals
#: The run inputs that are the settings of :class:`DisturbanceSpec`.
_DISTURBANCE = tuple(f.name for f in fields(DisturbanceSpec))


def _disturbance(t, theta):
    """(slip_rate, slip_acc, tau_d) of :func:`~wmr_symbolic.robot.scenarios.disturbance_signals`
    with the run's settings taken from ``theta`` (symbols)."""
    return disturbance_signals(t, **{k: theta[THETA_SLICES[k]] for k in _DISTURBANCE})


def _reference(key, t, theta):
    """The reference of the run at ``t``: the key's :func:`~wmr_symbolic.robot.batch_inputs.
    reference_class` at the run's phase times (``theta``)."""
    ph = theta[THETA_SLICES["reference_phases"]]
    return key.reference.expression(t, phases=(ph[0], ph[1]))


def _all_finite(v):
    flags = [ca.fabs(v[i]) < ca.inf for i in range(v.numel())]
    out = flags[0]
    for f in flags[1:]:
        out = ca.logic_and(out, f)
    return out


# ====================================================================== the loop
class BatchedClosedLoop:
    """One compiled, parametric, batched closed loop for every run sharing a compile key.

    Parameters
    ----------
    config : ScenarioConfig
        Supplies the compile-time settings (see the module docstring); its run inputs are
        only defaults.
    policy : casadi.Function, optional
        Replaces the critic's policy, as in ``WMRClosedLoop`` (``(x)`` or ``(x, omega) ->
        u_r``); the critic is then frozen.
    width : int
        Runs per compiled call (a last, shorter call is padded).  Default 2: after each chunk
        only the runs still going are evaluated, packed ``width`` to a call, so a small width
        wastes few columns on stopped runs or padding (on the ``wmr roa`` map of the learned
        preset 2 was the quickest width, and packing the runs still going beat computing whole
        blocks until all of them stopped), while the call overhead stays small against a chunk.
    chunk : int
        Steps per compiled call (default 500); Python loops over chunks and stops when every
        run of the batch has stopped.
    jit : bool
        Compile the fold to C (default); ``False`` uses the virtual machine (slow; tests).
    observer_error : bool
        Accumulate ``observer_error_rms`` (default).  The true lumped disturbance ``d`` costs
        more operations than the rest of a step's monitor, so ``False`` (e.g. for
        region-of-attraction maps) does not compute it and makes a step cheaper; the metric is
        then NaN.
    build_cache : wmr_symbolic.core.cache.BuildCache or ResultCache, optional
        Where the compiled fold is kept and found again, and the derived model loaded from
        (:func:`wmr_symbolic.engines.build.compile_function`); default: compiled once per
        process.

    Attributes (casadi.Function)
    ----------
    rhs : ``batch_rhs(z, t, theta) -> (z_dot, monitor)``
        The closed-loop right-hand side with the run parameters ``theta`` as an input;
        ``monitor = (tau, u_r, x, d_hat, det_kappa, omega, d)`` (14), ``tau`` the applied
        torque, ``d`` zeros without ``observer_error``.
    step : ``batch_step(s) -> s_next``
        One RK4 step of the augmented state ``s = (z, bookkeeping, theta)``.
    initial : ``batch_initial(init, theta) -> (s0, x0)``
        The initial augmented state (as ``WMRClosedLoop.z0``) and error state.

    Raises
    ------
    ConfigError
        ``weight_bound`` is set, or the linearity checks of the gains fail.
    """

    def __init__(self, config: ScenarioConfig, *, policy: ca.Function | None = None,
                 width: int = 2, chunk: int = 500, jit: bool = True,
                 observer_error: bool = True, build_cache=None):
        from wmr_symbolic.core.cache import as_build_cache
        self.build_cache = as_build_cache(build_cache, "build_cache")
        if not isinstance(config, ScenarioConfig):
            raise WMRTypeError(f"config: expected ScenarioConfig, found {type(config).__name__}")
        for name, v in (("width", width), ("chunk", chunk)):
            if isinstance(v, bool) or not isinstance(v, Integral) or v < 1:
                raise ParameterError(f"{name}: expected an integer >= 1, found {v!r}")
        if config.controller.weight_bound is not None:
            raise ConfigError("controller.weight_bound: expected None for the batched loop (the "
                              "projection is nonlinear in alpha1, alpha2), found "
                              f"{config.controller.weight_bound!r}")
        self.key = compile_key(config)
        self.config = config
        self.policy = check_policy(policy)
        self.width, self.chunk, self.jit = int(width), int(chunk), bool(jit)
        if not isinstance(observer_error, bool):
            raise WMRTypeError(f"observer_error: expected true or false, found {observer_error!r}")
        self.observer_error = observer_error
        self.model = build_model(cache=self.build_cache)
        # the observer with the input d_nominal: compensate_nominal is a run input
        unit = replace(self.key, controller=replace(self.key.controller, alpha1=1.0, alpha2=0.0,
                                                     observer_gain=1.0, compensate_nominal=True))
        self._adp1, self.observer1 = controller_parts(unit)             # T1 + E
        #: where xp, W, eta and J are in z (N = the critic's basis size)
        self.layout: StateLayout = state_layout(self._adp1.N)
        #: indices of the bookkeeping in the augmented state, and its size
        self._A = {name: self.layout.nz + i for i, name in enumerate(_AUX)}
        self.NS = self.layout.nz + len(_AUX)
        self._adp12, _ = controller_parts(replace(unit, controller=replace(unit.controller,
                                                                           alpha2=1.0)))  # T1+T2+E
        self._adp2, _ = controller_parts(replace(unit, controller=replace(unit.controller,
                                                                          alpha1=2.0)))   # 2 T1 + E
        self.interface = control_interface(unit, self.observer1, compensation_input=True)
        self._check_linearity()
        self.signals = self._signals()
        self.rhs_signals = self._rhs_signals()
        self.rhs = self._rhs()
        self.bookkeeping = self._bookkeeping()
        self.step = self._step()
        self.initial = self._initial()
        self._compiled = {}

    # ------------------------------------------------------------------ construction
    def _check_linearity(self, n_points: int = 4):
        """Check the gain identities of the module docstring at pseudo-random points."""
        a1, a2, k = 0.37, 0.023, 7.0
        c = replace(self.key.controller, alpha1=a1, alpha2=a2, observer_gain=k,
                    compensate_nominal=True)
        adp_k, obs_k = controller_parts(replace(self.key, controller=c))
        rng = np.random.default_rng(0)
        for _ in range(n_points):
            x, W = rng.standard_normal(4) * 0.5, rng.standard_normal(self.layout.n_weights)
            om, eta, tau = rng.standard_normal(), rng.standard_normal(2), rng.standard_normal(2)
            A = np.array(self._adp1.weight_rate(x, W, om)).ravel()
            T1 = np.array(self._adp2.weight_rate(x, W, om)).ravel() - A
            T2 = np.array(self._adp12.weight_rate(x, W, om)).ravel() - A
            E = A - T1
            ref = np.array(adp_k.weight_rate(x, W, om)).ravel()
            rho1 = np.array(self.observer1.rho_function(x)).ravel()
            w_obs = rng.standard_normal(self.observer1.k)
            e_k = np.array(obs_k.eta_rate(x, tau, eta, w_obs)).ravel()
            e_1 = k * np.array(self.observer1.eta_rate(x, tau, eta + (k - 1) * rho1,
                                                       w_obs)).ravel()
            dh_k = np.array(obs_k.d_hat(x, eta)).ravel()
            dh_1 = np.array(self.observer1.d_hat(x, eta + (k - 1) * rho1)).ravel()
            for what, a, b in (("weight rate (18)", a1 * T1 + a2 * T2 + E, ref),
                               ("observer rate (22)", e_1, e_k), ("d_hat", dh_1, dh_k)):
                if not np.allclose(a, b, rtol=1e-10, atol=1e-12):
                    raise ConfigError(f"batched loop: expected the {what} to be linear in the "
                                      f"gains, found a mismatch {np.max(np.abs(a - b)):.3g}")

    def _signals(self) -> ca.Function:
        """``batch_signals(t, theta) -> (ref, slip_rate, slip_acc, tau_d)``: the reference and
        the run's disturbance signals at time ``t``."""
        t = ca.SX.sym("t")
        th = ca.SX.sym("theta", N_THETA)
        sr, sa, td = _disturbance(t, th)
        return ca.Function("batch_signals", [t, th], [_reference(self.key, t, th), sr, sa, td],
                           ["t", "theta"], ["ref", "slip_rate", "slip_acc", "tau_d"])

    def _rhs(self) -> ca.Function:
        """``batch_rhs(z, t, theta) -> (z_dot, monitor)``: WMRClosedLoop's rhs, parametric
        (:attr:`rhs_signals` at the signals of :attr:`signals`)."""
        z = ca.SX.sym("z", self.layout.nz)
        t = ca.SX.sym("t")
        th = ca.SX.sym("theta", N_THETA)
        out = self.rhs_signals(z, t, th, *self.signals(t, th))
        return ca.Function("batch_rhs", [z, t, th], out, ["z", "t", "theta"],
                           ["z_dot", "monitor"])

    def _rhs_signals(self) -> ca.Function:
        """``batch_rhs_signals(z, t, theta, ref, slip_rate, slip_acc, tau_d) -> (z_dot,
        monitor)``: the right-hand side with the signals as inputs."""
        key, m = self.key, self.model
        p_nom = ca.DM(key.params.vector())
        z = ca.SX.sym("z", self.layout.nz)
        t = ca.SX.sym("t")
        th = ca.SX.sym("theta", N_THETA)
        p_true = th[THETA_SLICES["p_plant"]]
        k_obs, a1, a2 = th[THETA_SLICES["observer_gain"]], th[THETA_SLICES["alpha1"]], th[THETA_SLICES["alpha2"]]
        ref = ca.SX.sym("ref", 6)
        sr, sa, td = ca.SX.sym("slip_rate", 3), ca.SX.sym("slip_acc", 3), ca.SX.sym("tau_d", 2)
        xp, W, eta = z[self.layout.xp], z[self.layout.W], z[self.layout.eta]
        comp = th[THETA_SLICES["compensate_nominal"]]
        meas = measurement(xp, sr, p_true)
        x_pre = self.interface(meas, ref, ca.DM.zeros(2), comp)[0]
        rho1 = self.observer1.rho_function(x_pre)
        eta_in = eta + (k_obs - 1) * rho1
        x, omega, u_d, d_hat, w_obs = self.interface(meas, ref, eta_in, comp)
        if self.policy is None:
            u_r = self._adp1.policy(x, W, omega)
        else:
            u_r = policy_control(self.policy, x, omega)
        # the actuator (clipped to ±torque_bound of the run, or as commanded): the plant and
        # the observer get the applied torque
        tau = applied_torque(u_r + u_d + self._adp1.probe(t), actuator=key.controller.actuator,
                             torque_bound=th[THETA_SLICES["torque_bound"]])
        if key.controller.learning and self.policy is None and not self.multirate:
            W_dot = self._weight_rate(x, W, omega, a1, a2)
        else:   # frozen, or multi-rate: W held between the critic's updates (_critic_update)
            W_dot = ca.SX.zeros(self.layout.n_weights)
        eta_dot = k_obs * self.observer1.eta_rate(x, tau, eta_in, w_obs)
        xp_dot, J_dot = plant_rates(xp, tau, x=x, u_r=u_r, signals=(sr, sa, td), p_plant=p_true,
                                    Q=key.controller.Q, R=key.controller.R)
        if self.observer_error:
            # what the observer estimates: d - d_nominal when compensated (zeros subtracted else)
            d_true = estimated_disturbance(m, xp, ref, (sr, sa, td), p_true, p_nom, comp)
        else:
            d_true = ca.SX.zeros(2)   # not accumulated: not computed
        mon = ca.vertcat(monitor(tau=tau, u_r=u_r, x=x, d_hat=d_hat,
                                 det_kappa=m.det_kappa(x, p_nom), omega=omega), d_true)
        return ca.Function("batch_rhs_signals", [z, t, th, ref, sr, sa, td],
                           [join_state(xp_dot, W_dot, eta_dot, J_dot), mon],
                           ["z", "t", "theta", "ref", "slip_rate", "slip_acc", "tau_d"],
                           ["z_dot", "monitor"])

    def _weight_rate(self, x, W, omega, a1, a2):
        """Ẇ = α1 T1 + α2 T2 + E of the run's gains (the module docstring)."""
        A = self._adp1.weight_rate(x, W, omega)
        T1 = self._adp2.weight_rate(x, W, omega) - A
        T2 = self._adp12.weight_rate(x, W, omega) - A
        return a1 * T1 + a2 * T2 + (A - T1)

    @property
    def multirate(self) -> bool:
        """The critic learns every ``controller.critic_interval`` > 1 samples (as
        :attr:`WMRClosedLoop.multirate <wmr_symbolic.robot.closedloop.WMRClosedLoop.multirate>`)."""
        c = self.key.controller
        return c.critic_interval > 1 and c.learning and self.policy is None

    def _critic_update(self) -> ca.Function:
        """``batch_critic_update(s, theta) -> s``: at the samples whose index (carried in
        ``s``) is a multiple of ``critic_interval`` = k, W advanced by one Euler step of length
        k·dt from the sample's measurement (``OnlineADP.critic_step``, the run's gains), as the
        single loop does before the sample's RK4 step; ``s`` unchanged at the others."""
        s = ca.SX.sym("s", self.NS)
        th = ca.SX.sym("theta", N_THETA)
        k_int, dt = self.key.controller.critic_interval, self.key.dt
        kk = s[self._A["k"]]
        ref, sr = self.signals(kk * dt, th)[0:2]
        xp, W = s[self.layout.xp], s[self.layout.W]
        meas = measurement(xp, sr, th[THETA_SLICES["p_plant"]])
        x, omega = self.interface(meas, ref, ca.DM.zeros(2),
                                  th[THETA_SLICES["compensate_nominal"]])[0:2]
        W_dot = self._weight_rate(x, W, omega, th[THETA_SLICES["alpha1"]],
                                  th[THETA_SLICES["alpha2"]])
        W_new = ca.if_else(ca.fmod(kk, k_int) == 0, W + (k_int * dt) * W_dot, W)
        s_new = ca.vertcat(s[0:self.layout.W.start], W_new, s[self.layout.W.stop:])
        return ca.Function("batch_critic_update", [s, th], [s_new], ["s", "theta"],
                           ["s_updated"], {"cse": True})

    def _step(self) -> ca.Function:
        """``batch_step(s) -> s_next``: one RK4 step with the run's bookkeeping.

        ``s = (z (nz), bookkeeping, theta)`` with ``theta`` passed through unchanged.  Multi-rate:
        the RK4 step starts from :meth:`_critic_update` of ``s``; the bookkeeping keeps the
        state before the update for a run that stops at this sample.
        """
        s = ca.SX.sym("s", self.NS)
        th = ca.SX.sym("theta", N_THETA)
        s_rk = self._critic_update()(s, th) if self.multirate else s
        s_next = self.bookkeeping(s, th, *self._rk4(s_rk, th, self.rhs))
        # theta rides along in the folded state (mapaccum would repeat it per step otherwise)
        s_full = ca.vertcat(s, th)
        return ca.Function("batch_step", [s_full], [s_next], ["s"], ["s_next"], {"cse": True})

    def _rk4(self, s, th, rhs):
        """``(z_next, monitor)``: one RK4 step of ``rhs`` from the state in ``s`` (SX or MX)."""
        dt = self.key.dt
        z = s[0:self.layout.nz]
        t = s[self._A["k"]] * dt
        z_next, (mon,) = rk4_step(rhs, z, dt, t=t, args=(th,))
        return z_next, mon

    def _compiled_step(self) -> ca.Function:
        """:attr:`step` as an MX graph of calls to SX functions (each with common
        subexpressions merged) and one to :attr:`bookkeeping`: the same operations, but its C
        holds the right-hand side once, so it compiles several times faster than the flattened
        step (``wmr bench`` measures it).

        The signals (:attr:`signals`: the reference and the disturbance, sines and cosines of
        the time) are evaluated once per distinct stage time, ``t``, ``t + dt/2`` and
        ``t + dt``, and only the first stage computes the monitor (``batch_stage1``; the true
        disturbance ``d`` of the observer error costs more than the rate), the three others
        the rate alone (``batch_rate``): a called function computes every output, so this
        does not depend on the compiler finding the unused monitors (gcc -O3 does, by cloning
        the function for a null output).  The same operations as :attr:`step`, so the same
        bits."""
        sx_in = self.rhs_signals.sx_in()
        z_dot, mon = self.rhs_signals.call(sx_in)
        names, opts = self.rhs_signals.name_in(), {"cse": True}
        first = ca.Function("batch_stage1", sx_in, [z_dot, mon], names, ["z_dot", "monitor"],
                            opts)
        rate = ca.Function("batch_rate", sx_in, [z_dot], names, ["z_dot"], opts)
        signals = ca.Function("batch_signals", self.signals.sx_in(),
                              self.signals.call(self.signals.sx_in()), self.signals.name_in(),
                              self.signals.name_out(), opts)

        def stage(z, t, th, is_first, sig):
            return first(z, t, th, *sig) if is_first else (rate(z, t, th, *sig),)

        S = ca.MX.sym("s", self.NS + N_THETA)
        s, th = S[:self.NS], S[self.NS:]
        dt = self.key.dt
        # multi-rate: the RK4 step from the critic's update of the sample (as _step)
        z = (self._critic_update()(s, th) if self.multirate else s)[0:self.layout.nz]
        t = s[self._A["k"]] * dt
        # the stage times exactly as rk4_step forms them
        sig = [signals(t, th), signals(t + dt / 2, th), signals(t + dt, th)]
        z_next, (mon0,) = rk4_step(stage, z, dt, t=t, args=(th,),
                                   stage_args=((True, sig[0]), (False, sig[1]),
                                               (False, sig[2])))
        return ca.Function("batch_step", [S], [self.bookkeeping(s, th, z_next, mon0)],
                           ["s"], ["s_next"])

    def _bookkeeping(self) -> ca.Function:
        """``batch_bookkeeping(s, theta, z_next, monitor) -> s_next``: the failure checks,
        accumulated metrics and the frozen state of a failed run around one RK4 step."""
        L = self.key.params.L
        s = ca.SX.sym("s", self.NS)
        th = ca.SX.sym("theta", N_THETA)
        z_next = ca.SX.sym("z_next", self.layout.nz)
        mon = ca.SX.sym("monitor", self.rhs.size1_out(1))
        z = s[0:self.layout.nz]
        kk = s[self._A["k"]]
        tau, x, d_hat = (mon[MONITOR_BLOCKS[k]] for k in ("tau", "x", "d_hat"))
        d_true = mon[N_MONITOR:N_MONITOR + 2]
        alive = ca.logic_and(s[self._A["status"]] == 0, kk < s[self._A["k_end"]])
        fin = _all_finite(ca.vertcat(z, mon[0:N_MONITOR]))
        sing = ca.fabs(x[0] + L) < th[THETA_SLICES["kappa_margin"]]
        tmax = ca.fmax(ca.fabs(tau[0]), ca.fabs(tau[1]))
        bound = th[THETA_SLICES["torque_bound"]]
        if self.key.controller.actuator == "stop":
            over = tmax > bound
            event = ca.logic_or(ca.logic_not(fin), ca.logic_or(sing, over))
            cause = ca.if_else(ca.logic_not(fin), 1, ca.if_else(sing, 2, 3))
        else:   # a saturating actuator never stops a run
            event = ca.logic_or(ca.logic_not(fin), sing)
            cause = ca.if_else(ca.logic_not(fin), 1, 2)
        sat = saturated(tau, bound)
        next_fin = _all_finite(z_next)
        fail_now = ca.logic_and(alive, event)
        fail_next = ca.logic_and(alive, ca.logic_and(ca.logic_not(event), ca.logic_not(next_fin)))
        accept = ca.logic_and(alive, ca.logic_not(event))
        # a run failing at step 0 still reports its sample 0 (as check_failures: K >= 1)
        record = ca.logic_or(accept, ca.logic_and(fail_now, ca.logic_and(kk == 0, fin)))
        advance = ca.logic_and(accept, next_fin)

        def sel(c, a, b):
            return ca.if_else(c, a, b)

        err = ca.sqrt(x[0] ** 2 + x[1] ** 2)
        e2 = err ** 2
        o2 = ca.sumsqr(d_hat - d_true) if self.observer_error else ca.SX(0.0)
        outside = err >= CONVERGENCE_RADIUS
        S = s[self._A["err_sq"]]
        new = {
            "k": sel(advance, kk + 1, kk),
            "k_end": s[self._A["k_end"]],
            "status": sel(fail_now, cause, sel(fail_next, 1, s[self._A["status"]])),
            "k_fail": sel(fail_now, kk, sel(fail_next, kk + 1, s[self._A["k_fail"]])),
            "J_valid": sel(record, z[self.layout.J], s[self._A["J_valid"]]),
            "peak_tau": sel(record, ca.fmax(s[self._A["peak_tau"]], tmax), s[self._A["peak_tau"]]),
            "err_sq": sel(record, S + e2, S),
            "last_out": sel(ca.logic_and(record, outside), kk, s[self._A["last_out"]]),
            "err_sq_out": sel(ca.logic_and(record, outside), S + e2, s[self._A["err_sq_out"]]),
            "max_after": sel(record, sel(outside, 0, ca.fmax(s[self._A["max_after"]], err)),
                             s[self._A["max_after"]]),
            "last_err": sel(record, err, s[self._A["last_err"]]),
            "obs_sq": sel(record, s[self._A["obs_sq"]] + o2, s[self._A["obs_sq"]]),
            "d_hat_last1": sel(record, d_hat[0], s[self._A["d_hat_last1"]]),
            "d_hat_last2": sel(record, d_hat[1], s[self._A["d_hat_last2"]]),
            "tau_fail": sel(fail_now, tmax, s[self._A["tau_fail"]]),
            # saturated samples; the last one is taken off in _result when the run failed (the
            # step from it does not end at a valid sample)
            "sat_steps": sel(record, s[self._A["sat_steps"]] + sat, s[self._A["sat_steps"]]),
            "sat_last": sel(record, sat, s[self._A["sat_last"]]),
            # the controller's error state at the last valid sample (as last_err): x(T) of the
            # terminal cost x(T)ᵀPx(T) (batch_inputs.terminal_cost)
            **{f"x_last{i + 1}": sel(record, x[i], s[self._A[f"x_last{i + 1}"]])
               for i in range(4)},
        }
        z_new = ca.vertcat(*[sel(advance, z_next[i], z[i]) for i in range(self.layout.nz)])
        s_next = ca.vertcat(z_new, *[new[a] for a in _AUX], th)
        return ca.Function("batch_bookkeeping", [s, th, z_next, mon], [s_next],
                           ["s", "theta", "z_next", "monitor"], ["s_next"])

    def _initial(self) -> ca.Function:
        """``batch_initial(init, theta) -> (s0, x0)``: as ``WMRClosedLoop.z0`` (η0 from d̂(0))."""
        key, m = self.key, self.model
        INIT_SLICES, N_INIT = init_layout(self.layout.n_weights)
        ini = ca.SX.sym("init", N_INIT)
        th = ca.SX.sym("theta", N_THETA)
        t0 = ca.SX(0.0)
        tt = ca.SX.sym("t")
        ref_f = ca.Function("ref", [tt, th], [_reference(key, tt, th)])
        sr_f = ca.Function("sr", [tt, th], [_disturbance(tt, th)[0]])
        ref0, sr0 = ref_f(t0, th), sr_f(t0, th)
        xp0 = ca.vertcat(ini[INIT_SLICES["pose0"]], ini[INIT_SLICES["wheel_speeds0"]])
        prate0 = m.pose_rate(xp0, sr0, th[THETA_SLICES["p_plant"]])
        x0 = m.error_state_from_pose(xp0[0:3], prate0, ref0, ca.DM(key.params.vector()))
        eta0 = ini[INIT_SLICES["d_hat0"]] - th[THETA_SLICES["observer_gain"]] * self.observer1.rho_function(x0)
        aux = {a: 0.0 for a in _AUX}
        aux.update(k_fail=-1.0, last_out=-1.0)
        s0 = ca.vertcat(join_state(xp0, ini[INIT_SLICES["W0"]], eta0, 0.0), *[aux[a] for a in _AUX])
        return ca.Function("batch_initial", [ini, th], [s0, x0], ["init", "theta"], ["s0", "x0"])

    def compiled(self) -> ca.Function:
        """``batch_chunk(s) -> s_next`` over ``width`` runs and ``chunk`` steps (cached).

        ``s`` is ``(NS + N_THETA, width)``: state, bookkeeping and run parameters per column.
        """
        if "chunk" not in self._compiled:
            step = self._compiled_step() if self.jit else self.step
            # the fold keeps every intermediate state of its function (mapaccum), so it folds
            # a few steps per call (the largest of 10, 5, 4, 2, 1 that divides the chunk): the
            # same steps in the same order, fewer copies of the state
            unroll = next(u for u in (10, 5, 4, 2, 1) if self.chunk % u == 0)
            S = ca.MX.sym("s", self.NS + N_THETA)
            out = S
            for _ in range(unroll):
                out = step(out)
            steps = ca.Function(f"batch_steps_{unroll}", [S], [out], ["s"], ["s_next"])
            mapped = steps.fold(self.chunk // unroll).map(self.width)
            s = ca.MX.sym("s", self.NS + N_THETA, self.width)
            chunk = ca.Function("batch_chunk", [s], [mapped(s)], ["s"], ["s_next"])
            if self.jit:
                from wmr_symbolic.engines.build import compile_function
                chunk = compile_function(chunk, name="wmr_closed_loop_batch", flags=COMPILE_FLAGS,
                                         build_cache=self.build_cache)
            self._compiled["chunk"] = chunk
        return self._compiled["chunk"]

    def warm_up(self) -> float:
        """Compile now (the first :meth:`simulate` otherwise does); returns the seconds spent."""
        t0 = time.perf_counter()
        self.compiled()
        return time.perf_counter() - t0

    # ------------------------------------------------------------------ simulation
    def inputs_for(self, configs) -> dict:
        """:func:`run_inputs` of ``configs`` after checking that they share this loop's key."""
        return inputs_for_key(configs, self.key)

    def simulate(self, *, inputs=None, configs=None, t_final: float | None = None) -> BatchResult:
        """Run every run to ``t_final`` (or its first failure).

        Parameters
        ----------
        inputs : dict, optional
            name -> array ``(n_runs, size)`` for every key of :data:`RUN_INPUTS`.
        configs : sequence of ScenarioConfig, optional
            Instead of ``inputs``: configurations sharing this loop's compile key.
        t_final : float, optional
            Horizon [s] (default ``config.t_final``), an integer multiple of ``dt``.

        Returns
        -------
        BatchResult
        """
        if (inputs is None) == (configs is None):
            raise ConfigError("simulate: expected exactly one of inputs= or configs=, found "
                              f"{'both' if inputs is not None else 'neither'}")
        if configs is not None:
            configs = list(configs)
            inputs = self.inputs_for(configs)
            if t_final is None and len({c.t_final for c in configs}) > 1:
                raise ConfigError("configs: expected one t_final for all runs, found "
                                  f"{sorted({c.t_final for c in configs})}")
            if t_final is None:
                t_final = configs[0].t_final
        inputs, n = check_inputs(inputs, n_weights=self.layout.n_weights)
        t_final = self.config.t_final if t_final is None else t_final
        dt = self.key.dt
        if isinstance(t_final, bool) or not isinstance(t_final, (int, float)) or not t_final > 0:
            raise ParameterError(f"t_final [s]: expected a number > 0, found {t_final!r}")
        steps = int(round(t_final / dt))
        if steps < 1 or abs(steps * dt - t_final) > 1e-9 * t_final:
            raise ParameterError(f"t_final [s]: expected an integer multiple of dt = {dt:g}, "
                                 f"found {t_final:g}")
        theta = np.hstack([inputs[k] for k in THETA_KEYS]).T           # (N_THETA, n)
        init = np.hstack([inputs[k] for k in INITIAL_KEYS]).T           # (N_INIT, n)
        s0, x0 = (np.array(a) for a in self.initial.map(n)(init, theta))
        f = NumpyFunction(self.compiled())
        t0 = time.perf_counter()
        S = np.vstack([s0, theta])
        S[self._A["k_end"]] = steps
        W = self.width
        live = np.arange(n)
        for _ in range(-(-steps // self.chunk)):
            # the runs still going, packed into as few calls of W columns as they fill (a
            # stopped run's state no longer changes, and the columns are independent, so
            # packing changes no result; the last call is padded with copies of its last run)
            for b in range(0, live.size, W):
                idx = live[b:b + W]
                pad = np.r_[idx, np.full(W - idx.size, idx[-1])]
                S[:, idx] = f(S[:, pad])[0][:, :idx.size]
            live = live[S[self._A["status"], live] == 0]
            if live.size == 0:
                break
        wall = time.perf_counter() - t0
        return self._result(S[:self.NS], x0.T, theta, steps, wall, inputs)

    def _result(self, S, x0, theta, steps, wall, inputs) -> BatchResult:
        dt = self.key.dt
        code = S[self._A["status"]].astype(int)
        ok = code == 0
        k_fail = S[self._A["k_fail"]]
        K = np.where(ok, steps + 1, np.maximum(k_fail, 1))          # valid samples
        t_end = (K - 1) * dt
        last_out = S[self._A["last_out"]]
        last_err = S[self._A["last_err"]]
        # the final sample repeats the last controller output (as SimulationResult.from_run)
        extra_e2 = np.where(ok, last_err ** 2, 0.0)
        err_sq = S[self._A["err_sq"]] + extra_e2
        never_out = last_out < 0
        tc = np.where(never_out, 0.0, np.where(ok & (last_out < steps - 1),
                                               (last_out + 1) * dt, np.nan))
        # samples after convergence: all of them (tc = 0) or those after the last outside step
        n_after = np.where(never_out, K, K - (last_out + 1))
        sum_after = np.where(never_out, err_sq, err_sq - S[self._A["err_sq_out"]])
        with np.errstate(invalid="ignore", divide="ignore"):
            rms_after = np.where(np.isfinite(tc), np.sqrt(np.maximum(sum_after, 0) / n_after), np.nan)
        max_after = np.where(np.isfinite(tc), np.maximum(S[self._A["max_after"]],
                                                         np.where(ok, last_err, 0.0)), np.nan)
        # observer error at the final sample of finished runs: d at the final state
        obs_sq = S[self._A["obs_sq"]].copy()
        if ok.any() and self.observer_error:
            z_fin = S[:self.layout.nz]
            d_fin = np.array(self._d_final().map(S.shape[1])(z_fin, steps * dt, theta))
            dh = np.vstack([S[self._A["d_hat_last1"]], S[self._A["d_hat_last2"]]])
            obs_sq = obs_sq + np.where(ok, np.sum((dh - d_fin) ** 2, axis=0), 0.0)
        cost = np.where(ok, S[self.layout.J], S[self._A["J_valid"]])
        # steps 0 .. K - 2 that start saturated (as compute_metrics): every recorded sample of a
        # finished run, all but the last of a failed one
        sat_steps = S[self._A["sat_steps"]] - np.where(ok, 0.0, S[self._A["sat_last"]])
        metrics = {
            "t_end": t_end, "convergence_time": tc, "final_error": last_err,
            "rms_error_after_convergence": rms_after, "max_error_after_convergence": max_after,
            "running_cost": cost, "peak_torque": S[self._A["peak_tau"]],
            "saturation_time": sat_steps * dt,
            "observer_error_rms": np.sqrt(obs_sq / K) if self.observer_error else np.full(K.size, np.nan),
        }
        return BatchResult(status=np.array([STATUS[c] for c in code]),
                           failure_time=np.where(ok, np.nan, k_fail * dt), metrics=metrics,
                           x0=x0, z_final=S[:self.layout.nz].T.copy(),
                           x_final=np.vstack([S[self._A[f"x_last{i + 1}"]] for i in range(4)]).T,
                           t_final=steps * dt,
                           wall_time=wall,
                           inputs=inputs, tau_at_failure=S[self._A["tau_fail"]].copy(),
                           L=float(self.key.params.L))

    def _d_final(self) -> ca.Function:
        if "d_final" not in self._compiled:
            z = ca.SX.sym("z", self.layout.nz)
            t = ca.SX.sym("t")
            th = ca.SX.sym("theta", N_THETA)
            self._compiled["d_final"] = ca.Function(
                "batch_d_final", [z, t, th], [self.rhs(z, t, th)[1][N_MONITOR:N_MONITOR + 2]],
                ["z", "t", "theta"], ["d"])
        return self._compiled["d_final"]


#: Compiler flags of the batched fold (``-O3``: it is compiled once per process, or once per
#: build cache, and runs for every run of a sweep).  ``-fno-semantic-interposition``: the
#: library is built with ``-fPIC``, where gcc otherwise may not inline CasADi's small global
#: helpers (``casadi_sq``, ``casadi_fabs``, ...) into the step, a call each; inlined, a step
#: takes about a fifth less time, with the same operations and so the same bits.
COMPILE_FLAGS = ("-O3", "-fno-semantic-interposition")
