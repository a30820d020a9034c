"""Closed-loop scenarios: reference, disturbance/slip profiles, controller settings, from TOML.

A scenario is a frozen :class:`ScenarioConfig`.  The built-in ones (:data:`BUILTIN`) are what
``wmr all`` runs; ``wmr simulate --config FILE`` starts from a built-in scenario (``base = NAME``)
and overrides any key.  Unknown keys are rejected by name.

TOML layout (every key optional except where noted)::

    base = "circle_disturbed"        # built-in scenario to start from (default: line_nominal)
    preset = "paper" | "learned" | "designed"   # controller preset (PRESETS), applied first
    name = "my_run"
    t_final = 30.0                   # [s]
    dt = 0.001                       # [s] fixed step (1 kHz)
    [reference]   kind = "line" | "circle" | "switch", speed, radius, heading, start, switch_time
    [initial]     pose = [x_M, y_M, theta], wheel_speeds = [.., ..], weights = [... N ...],
                  d_hat = [.., ..]    (weights: one per basis function of the critic; absent =
                  the critic's default, wmr_symbolic.robot.critic.default_weights)
    [controller]  Q_diag = [4 values], R_diag = [2 values], alpha1, alpha2, observer_gain,
                  compensate_nominal, stabilizing_switch, probe_amplitude, probe_frequencies,
                  probe_t_end, weight_bound, torque_bound, kappa_margin,
                  actuator = "saturate" | "stop"   (a torque beyond torque_bound is clipped,
                  as the guarded C controller does, or stops the run),
                  critic_interval = 10   (the critic updated every 10th control sample; 1 =
                  the continuous law, default)
    [controller.extrapolation]  Bellman-error extrapolation (ExtrapolationSettings keys:
                  region, radius, n_points, seed, symmetric, points, offsets, gain, rate,
                  normalization, regularization, trajectory_term); absent = the paper's (18)
                  (with the learned preset: the preset's settings)
    [controller.critic]  the critic's basis (wmr_symbolic.robot.critic.CriticSpec):
                  degrees = [2, 3, 4] or monomials = [[e1, e2, e3, e4], ...], design = false;
                  absent = the quadratic basis of 10 weights (degrees = [2])

Every table overrides what it is based on key by key: the base scenario, then the preset (a
``[controller.extrapolation]`` table with ``rate`` only keeps the preset's region, centre and
points).  A run of a preset other than ``paper`` is named ``<name>_<preset>``
(:func:`preset_name`), whatever the file calls it.
    [disturbance] tau_d = [amp_R, amp_L], tau_d_frequency, slip_long = [amp_R, amp_L],
                  slip_lat, slip_frequency, onset
    [params]      robot parameters of the controller's nominal model (WMRParams keys)
    [plant_scale] factors on the plant's true parameters (model error), e.g. m_G = 1.2
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from numbers import Integral

import casadi as ca
import numpy as np

from wmr_symbolic.core.checks import as_array, check_keys, check_real
from wmr_symbolic.core.errors import ConfigError, ParameterError, WMRTypeError
from wmr_symbolic.core.tomlio import load_toml
from wmr_symbolic.engines.adp_settings import ADPSettings
from wmr_symbolic.engines.extrapolation import ExtrapolationSettings
from wmr_symbolic.robot.critic import DEFAULT_W0, CriticSpec, critic_from_mapping, default_weights
from wmr_symbolic.robot.params import PARAM_NAMES, WMRParams


def _tuple(value, name, n):
    return tuple(float(v) for v in as_array(value, name, (n,)))


#: The switch time that makes a switch reference a line for good (and its negative one that is a
#: circle for good) [s]: beyond any time a run or an OCP reaches (the branch left unused stays
#: finite there).
LINE_ONLY_SWITCH_TIME = 1e9


@dataclass(frozen=True, kw_only=True)
class ReferenceSpec:
    """Desired trajectory of the tracked point.

    Parameters
    ----------
    kind : {"line", "circle", "switch"}
        ``line``: straight line from ``start`` with ``heading`` [rad] at ``speed`` [m/s];
        ``circle``: counter-clockwise circle of ``radius`` [m] starting at ``start`` with
        tangent ``heading``; ``switch``: the line until ``switch_time`` [s], then the circle
        (tangent to the line at the switch, so position and velocity are continuous and the
        acceleration jumps: a change of the desired trajectory mid-run).
    """

    kind: str = "line"
    speed: float = 0.5
    radius: float = 2.0
    heading: float = 0.0
    start: tuple = (0.0, 0.0)
    switch_time: float = 15.0

    def __post_init__(self):
        if self.kind not in ("line", "circle", "switch"):
            raise ConfigError(f"reference.kind: expected 'line', 'circle' or 'switch', found {self.kind!r}")
        object.__setattr__(self, "speed", check_real(self.speed, "reference.speed", positive=True))
        object.__setattr__(self, "radius", check_real(self.radius, "reference.radius", positive=True))
        object.__setattr__(self, "heading", check_real(self.heading, "reference.heading"))
        object.__setattr__(self, "start", _tuple(self.start, "reference.start", 2))
        object.__setattr__(self, "switch_time",
                           check_real(self.switch_time, "reference.switch_time", positive=True))

    def phase_times(self) -> tuple:
        """``(switch_time, circle_time)`` [s] of this reference written as a switch reference
        (see :meth:`expression`): the line holds while ``t < switch_time``, and the circle
        after it is tangent to the line at its point of time ``circle_time``.  A ``switch``:
        ``(switch_time, switch_time)``; a ``circle``: ``(-T, 0)`` (the circle at every time
        a run or an OCP reaches, also a little before 0); a ``line``: ``(T, 0)``, with
        ``T =`` :data:`LINE_ONLY_SWITCH_TIME`."""
        T = LINE_ONLY_SWITCH_TIME
        return {"line": (T, 0.0), "circle": (-T, 0.0),
                "switch": (float(self.switch_time), float(self.switch_time))}[self.kind]

    def expression(self, t, *, phases=None):
        """(x_T, y_T, ẋ_T, ẏ_T, ẍ_T, ÿ_T) as a CasADi expression of the time symbol ``t``.

        With ``phases = (switch_time, circle_time)`` (CasADi symbols or numbers) every kind is
        written as a switch reference: the line while ``t < switch_time``, then the circle
        tangent to the line at its point of time ``circle_time``, at angle
        ``v/R (t − circle_time)``.  Evaluated at :meth:`phase_times` it gives this reference's
        values (the branch not taken is computed and discarded), so one expression serves the
        line, the circle and the switch of the same speed, radius, heading and start (the
        benchmark problem compiles its prediction model once for all three,
        :func:`wmr_symbolic.studies.benchmark_problem.benchmark_model`).
        """
        v, R, psi = self.speed, self.radius, self.heading
        x0, y0 = self.start
        e = np.array([np.cos(psi), np.sin(psi)])
        n = np.array([-np.sin(psi), np.cos(psi)])

        def line(tt):
            return ca.vertcat(x0 + v * tt * e[0], y0 + v * tt * e[1])

        def circle(tt, origin):
            w = v / R
            c = origin + R * n
            ang = w * tt
            return ca.vertcat(c[0] - R * (n[0] * ca.cos(ang) - e[0] * ca.sin(ang)),
                              c[1] - R * (n[1] * ca.cos(ang) - e[1] * ca.sin(ang)))

        if phases is not None:
            ts, tc = phases
            origin = ca.vertcat(x0 + v * tc * e[0], y0 + v * tc * e[1])
            pos = ca.if_else(t < ts, line(t), circle(t - tc, origin))
        elif self.kind == "line":
            pos = line(t)
        elif self.kind == "circle":
            pos = circle(t, np.array([x0, y0]))
        else:
            ts = self.switch_time
            origin = np.array([x0, y0]) + v * ts * e
            pos = ca.if_else(t < ts, line(t), circle(t - ts, origin))
        vel = ca.jacobian(pos, t)
        acc = ca.jacobian(vel, t)
        return ca.vertcat(pos, vel, acc)


@dataclass(frozen=True, kw_only=True)
class DisturbanceSpec:
    """External torque disturbance and wheel slip, switched on smoothly at ``onset`` [s].

    τ_d = s(t) (A_R sin(ω_d t), A_L cos(ω_d t)) [N m];
    μ̇ = s(t) (B_R sin(ω_s t), B_L sin(ω_s t + 1)) [m/s], δ̇ = s(t) C sin(0.5 ω_s t) [m/s],
    with the smooth onset s(t) = 1 − exp(−(t − onset)²) for t > onset, 0 before.
    All zero (default) is the nominal case.
    """

    tau_d: tuple = (0.0, 0.0)
    tau_d_frequency: float = 1.0
    slip_long: tuple = (0.0, 0.0)
    slip_lat: float = 0.0
    slip_frequency: float = 0.5
    onset: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "tau_d", _tuple(self.tau_d, "disturbance.tau_d", 2))
        object.__setattr__(self, "slip_long", _tuple(self.slip_long, "disturbance.slip_long", 2))
        for name in ("tau_d_frequency", "slip_frequency"):
            object.__setattr__(self, name, check_real(getattr(self, name), f"disturbance.{name}",
                                                      positive=True))
        object.__setattr__(self, "slip_lat", check_real(self.slip_lat, "disturbance.slip_lat"))
        object.__setattr__(self, "onset", check_real(self.onset, "disturbance.onset",
                                                     nonnegative=True))

    @property
    def active(self) -> bool:
        return any(self.tau_d) or any(self.slip_long) or self.slip_lat != 0

    def expression(self, t):
        """(slip_rate (3), slip_acc (3), tau_d (2)) as CasADi expressions of ``t``
        (:func:`disturbance_signals` of these settings)."""
        return disturbance_signals(t, **{f.name: getattr(self, f.name) for f in fields(self)})


def disturbance_signals(t, *, tau_d, tau_d_frequency, slip_long, slip_lat, slip_frequency,
                        onset):
    """The signals of :class:`DisturbanceSpec` for settings given as numbers or CasADi symbols.

    One expression for the closed loops whose disturbance settings are constants
    (:meth:`DisturbanceSpec.expression`) and for the batched loop, where they are run inputs
    (:class:`~wmr_symbolic.robot.batch.BatchedClosedLoop`).

    Parameters
    ----------
    t : casadi.SX
        Time [s] (a symbol: the slip acceleration is the derivative with respect to it).
    tau_d, slip_long : pair of floats, or casadi.SX of shape (2, 1)
        Amplitudes (A_R, A_L) [N m] and (B_R, B_L) [m/s].
    tau_d_frequency, slip_lat, slip_frequency, onset : float or casadi.SX
        ω_d [rad/s], C [m/s], ω_s [rad/s] and the onset [s].

    Returns
    -------
    (slip_rate (3), slip_acc (3), tau_d (2)) : casadi.SX
    """
    dt_on = t - onset
    s = ca.if_else(dt_on > 0, 1 - ca.exp(-dt_on ** 2), 0)
    wd, ws = tau_d_frequency, slip_frequency
    tau_d = s * ca.vertcat(tau_d[0] * ca.sin(wd * t), tau_d[1] * ca.cos(wd * t))
    slip_rate = s * ca.vertcat(slip_long[0] * ca.sin(ws * t), slip_long[1] * ca.sin(ws * t + 1),
                               slip_lat * ca.sin(0.5 * ws * t))
    slip_acc = ca.jacobian(slip_rate, t)
    return slip_rate, slip_acc, tau_d


def extrapolation_from_mapping(table, *, where: str,
                               base: ExtrapolationSettings | None = None) -> ExtrapolationSettings:
    """``ExtrapolationSettings`` from a TOML table; unknown keys are rejected by name.

    With ``base`` (the extrapolation of the scenario or preset the table overrides) the table
    changes only the keys it names, as every other TOML table does; without it the keys not
    named take the defaults of ``ExtrapolationSettings``.
    """
    check_keys(table, {f.name for f in fields(ExtrapolationSettings)}, where)
    try:
        if base is not None:
            return replace(base, **table)
        return ExtrapolationSettings(**table)
    except (ParameterError, WMRTypeError) as exc:
        raise type(exc)(f"{where}: {exc}") from None


def _extrapolation_dict(e: ExtrapolationSettings | None):
    if e is None:
        return None
    d = {f.name: getattr(e, f.name) for f in fields(e)}
    return {k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v) for k, v in d.items()}


#: What the actuator does with a torque beyond ``controller.torque_bound``
#: (:attr:`ControllerSettings.actuator`): clip it (``saturate``, as the guarded C controller) or
#: stop the run (``stop``, status ``torque_bound``).
ACTUATORS = ("saturate", "stop")


@dataclass(frozen=True, kw_only=True)
class ControllerSettings:
    """ADP + observer settings of the WMR closed loop.

    Parameters
    ----------
    Q_diag : 4 floats
        Diagonal of Q in r = xᵀQx + u_rᵀRu_r (x = (e_p, x2)).
    R_diag : 2 floats
        Diagonal of R.
    alpha1, alpha2 : float
        Learning rate and stabilizing gain of (18) (paper: 0.25, 0.01).
    observer_gain : float
        k of the default observer design ρ(x) = k x2, so h = [0, kI] and h g_d = k I [1/s];
        0 switches the observer off (η̇ = 0: the estimate stays at ``d_hat0``).
    compensate_nominal : bool
        Beyond the paper: compensate d_nominal (the part of d known from the model) and let the
        observer estimate only the rest.  Default False (the paper's observer for all of d).
    stabilizing_switch, probe_amplitude, probe_frequencies, probe_t_end, weight_bound :
        Options of :class:`wmr_symbolic.engines.adp.ADPSettings` beyond the paper (off by default).
    learning : bool
        False freezes the critic (Ẇ = 0): the policy (19) with fixed weights W0.
    critic : wmr_symbolic.robot.critic.CriticSpec
        The critic's basis Φ(x) (default: the quadratic basis of 10 weights); in TOML a
        ``[controller.critic]`` table (``degrees``, ``monomials``, ``design``).
    extrapolation : wmr_symbolic.engines.extrapolation.ExtrapolationSettings or None
        Beyond the paper: model-based Bellman-error extrapolation with a Gauss–Newton gain
        (see :mod:`wmr_symbolic.engines.extrapolation`).  None (default) is the paper's (18)
        alone.  In TOML a ``[controller.extrapolation]`` table with the keys of
        ``ExtrapolationSettings`` (points and offsets as arrays of rows).
    torque_bound : float
        The actuator's bound on each wheel torque |τ_i| [N m] (see ``actuator``).
    actuator : {"saturate", "stop"}
        What the actuator does with a torque beyond ``torque_bound`` (:data:`ACTUATORS`):
        ``"saturate"`` (default) applies it clipped to ±torque_bound element-wise, as the
        exported guarded C controller does (:func:`wmr_symbolic.robot.plant.saturate`; the
        plant and the observer get the applied torque, the run records the time spent in
        saturation); ``"stop"`` applies it unclipped and stops the run with status
        ``torque_bound`` at the first sample where it exceeds the bound.
    kappa_margin : float
        A run stops with status ``singular_kappa`` when |e_p1 + L| < kappa_margin [m], i.e.
        |det κ| < r² kappa_margin / (2b).
    critic_interval : int
        k >= 1, the critic's update interval in control samples.  1 (default): the critic's
        law is an ODE integrated with the plant (Ẇ in the RK4 state), the paper's continuous
        law.  k > 1 (multi-rate): W is held between updates (Ẇ = 0 in the RK4 state) and
        advanced by one explicit Euler step of length k·dt,
        ``W <- OnlineADP.critic_step(x, W, ω, k·dt)``, at every sample j with j % k == 0
        (the first at t = 0), from that sample's measurement and *before* the policy of that
        sample uses it; the same in the simulated loops and in the exported C (a separate
        ``<prefix>critic_step`` the application calls every k-th sample).  Without learning
        (``learning = false``, or a replacement policy) it changes nothing.
    """

    Q_diag: tuple = (20.0, 20.0, 1.0, 1.0)
    R_diag: tuple = (0.01, 0.01)
    alpha1: float = 0.25
    alpha2: float = 0.01
    observer_gain: float = 20.0
    compensate_nominal: bool = False
    stabilizing_switch: bool = False
    probe_amplitude: float = 0.0
    probe_frequencies: tuple = ()
    probe_t_end: float = 0.0
    weight_bound: float | None = None
    learning: bool = True
    critic: CriticSpec = field(default_factory=CriticSpec)
    extrapolation: ExtrapolationSettings | None = None
    torque_bound: float = 100.0
    actuator: str = "saturate"
    kappa_margin: float = 0.01
    critic_interval: int = 1

    def __post_init__(self):
        q = _tuple(self.Q_diag, "controller.Q_diag", 4)
        rr = _tuple(self.R_diag, "controller.R_diag", 2)
        for name, vals in (("Q_diag", q), ("R_diag", rr)):
            if min(vals) <= 0:
                raise ParameterError(f"controller.{name}: expected entries > 0, found {list(vals)}")
        object.__setattr__(self, "Q_diag", q)
        object.__setattr__(self, "R_diag", rr)
        object.__setattr__(self, "alpha1", check_real(self.alpha1, "controller.alpha1", positive=True))
        object.__setattr__(self, "alpha2", check_real(self.alpha2, "controller.alpha2", nonnegative=True))
        object.__setattr__(self, "observer_gain",
                           check_real(self.observer_gain, "controller.observer_gain",
                                      nonnegative=True))
        for name in ("compensate_nominal", "stabilizing_switch", "learning"):
            if not isinstance(getattr(self, name), bool):
                raise WMRTypeError(f"controller.{name}: expected true or false, found "
                                   f"{getattr(self, name)!r}")
        object.__setattr__(self, "probe_frequencies",
                           tuple(check_real(f, "controller.probe_frequencies", positive=True)
                                 for f in self.probe_frequencies))
        object.__setattr__(self, "probe_amplitude", check_real(
            self.probe_amplitude, "controller.probe_amplitude", nonnegative=True))
        object.__setattr__(self, "probe_t_end", check_real(
            self.probe_t_end, "controller.probe_t_end", nonnegative=True))
        if self.weight_bound is not None:
            object.__setattr__(self, "weight_bound", check_real(
                self.weight_bound, "controller.weight_bound", positive=True))
        object.__setattr__(self, "torque_bound",
                           check_real(self.torque_bound, "controller.torque_bound", positive=True))
        object.__setattr__(self, "kappa_margin",
                           check_real(self.kappa_margin, "controller.kappa_margin", positive=True))
        k = self.critic_interval
        if isinstance(k, bool) or not isinstance(k, Integral) or k < 1:
            raise ParameterError(f"controller.critic_interval: expected an integer >= 1 (control "
                                 f"samples per critic update), found {k!r}")
        object.__setattr__(self, "critic_interval", int(k))
        if not isinstance(self.actuator, str) or self.actuator not in ACTUATORS:
            raise ConfigError(f"controller.actuator: expected one of {', '.join(ACTUATORS)}, "
                              f"found {self.actuator!r}")
        critic = self.critic
        if isinstance(critic, dict):
            critic = critic_from_mapping(critic, where="controller.critic")
        if not isinstance(critic, CriticSpec):
            raise WMRTypeError("controller.critic: expected CriticSpec or a table, found "
                               f"{type(critic).__name__}")
        object.__setattr__(self, "critic", critic)
        if self.extrapolation is not None:
            e = self.extrapolation
            if isinstance(e, dict):
                e = extrapolation_from_mapping(e, where="controller.extrapolation")
            if not isinstance(e, ExtrapolationSettings):
                raise WMRTypeError("controller.extrapolation: expected ExtrapolationSettings, a "
                                   f"table or None, found {type(e).__name__}")
            for nm in ("centre", "points", "offsets"):
                a = getattr(e, nm)
                if a is not None and np.shape(a)[-1] != 4:
                    raise ParameterError(f"controller.extrapolation.{nm}: expected rows of 4 "
                                         f"error-state values, found shape {np.shape(a)}")
            object.__setattr__(self, "extrapolation", e)

    @property
    def Q(self) -> np.ndarray:
        return np.diag(self.Q_diag)

    @property
    def R(self) -> np.ndarray:
        return np.diag(self.R_diag)

    def adp_settings(self) -> ADPSettings:
        """The settings of the critic engine (:class:`~wmr_symbolic.engines.adp.ADPSettings`).

        Every field of ``ADPSettings`` that these settings have by name (``Q`` and ``R`` from
        the diagonals); the others (e.g. ``divergence_bound``) keep their defaults.
        """
        mine = {f.name for f in fields(self)} | {"Q", "R"}
        return ADPSettings(**{f.name: getattr(self, f.name) for f in fields(ADPSettings)
                              if f.name in mine})


#: Default initial critic weights of the quadratic basis (:data:`wmr_symbolic.robot.critic.DEFAULT_W0`,
#: re-exported): V0 = |x|², a deliberately uninformed start so that learning is visible.
DEFAULT_W0 = DEFAULT_W0


@dataclass(frozen=True, kw_only=True)
class ScenarioConfig:
    """Everything one closed-loop run needs (see the module docstring for the TOML form).

    ``W0`` (one weight per basis function of ``controller.critic``; ``None``: the critic's
    default, :func:`wmr_symbolic.robot.critic.default_weights`, resolved here) is checked
    against the basis: a list of another length is an error naming both lengths.
    """

    name: str
    t_final: float = 30.0
    dt: float = 0.001
    reference: ReferenceSpec = field(default_factory=ReferenceSpec)
    pose0: tuple = (-0.5, -0.5, 0.0)
    wheel_speeds0: tuple = (0.0, 0.0)
    W0: tuple | None = None
    d_hat0: tuple = (0.0, 0.0)
    controller: ControllerSettings = field(default_factory=ControllerSettings)
    disturbance: DisturbanceSpec = field(default_factory=DisturbanceSpec)
    params: WMRParams = field(default_factory=WMRParams)
    plant_scale: tuple = ()   # ((name, factor), ...)
    preset: str = "paper"

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f"name: expected a non-empty string, found {self.name!r}")
        if self.preset not in PRESETS:
            raise ConfigError(f"preset: expected one of {', '.join(PRESETS)}, found {self.preset!r}")
        object.__setattr__(self, "t_final", check_real(self.t_final, "t_final", positive=True))
        object.__setattr__(self, "dt", check_real(self.dt, "dt", positive=True))
        steps = round(self.t_final / self.dt)
        if abs(steps * self.dt - self.t_final) > 1e-9 * self.t_final:
            raise ParameterError(f"t_final: expected an integer multiple of dt = {self.dt:g}, "
                                 f"found {self.t_final:g}")
        object.__setattr__(self, "pose0", _tuple(self.pose0, "initial.pose", 3))
        object.__setattr__(self, "wheel_speeds0", _tuple(self.wheel_speeds0, "initial.wheel_speeds", 2))
        n_w = self.controller.critic.n_weights
        if self.W0 is None:
            object.__setattr__(self, "W0", default_weights(self))
        elif np.size(self.W0) != n_w:
            raise ParameterError(f"initial.weights: expected {n_w} weights (one per basis "
                                 f"function of controller.critic), found {np.size(self.W0)}")
        object.__setattr__(self, "W0", _tuple(self.W0, "initial.weights", n_w))
        object.__setattr__(self, "d_hat0", _tuple(self.d_hat0, "initial.d_hat", 2))
        scale = dict(self.plant_scale)
        check_keys(scale, PARAM_NAMES, "plant_scale", what="parameter key")
        for k, v in scale.items():
            check_real(v, f"plant_scale.{k}", positive=True)
        object.__setattr__(self, "plant_scale", tuple(sorted((k, float(v)) for k, v in scale.items())))

    @property
    def steps(self) -> int:
        return int(round(self.t_final / self.dt))

    @property
    def plant_params(self) -> WMRParams:
        """True parameters of the simulated plant (nominal × plant_scale)."""
        return self.params.replace(**{k: getattr(self.params, k) * v for k, v in self.plant_scale})

    def to_dict(self) -> dict:
        d = asdict(replace(self, controller=replace(self.controller, extrapolation=None)))
        d["controller"]["extrapolation"] = _extrapolation_dict(self.controller.extrapolation)
        d["controller"]["critic"] = self.controller.critic.to_dict()
        d["plant_scale"] = dict(self.plant_scale)
        return d


#: Extrapolation of the ``learned`` preset, chosen on the nominal scenarios (closed loops of
#: ``wmr compare``, own x0; J* = 4.596): 24 points in mirror pairs in the box
#: |x - (0.15, 0, 0, 0)|inf <= 0.3 and a Gauss–Newton rate of 20 1/s.
#:
#: * the box covers the error states the runs start from and cross (the HJB residual of the
#:   comparison is sampled on e_p1 in [-0.2, 0.5], the rest in [-0.5, 0.5]): the fitted
#:   quadratic critic is then the best one *there*, not at x = 0 only.  Measured on
#:   line_nominal (learning run / frozen policy / median relative HJB residual; LQR's is 0.142):
#:   radius 0.02 about 0: 1.022 / 1.016 / 0.144 (weights 1.9 % from LQR's); radius 0.1: 1.019 /
#:   1.002 / 0.172; radius 0.3 about 0: 1.063 / 1.017 / 0.180; this box: 1.042 / 1.015 / 0.084
#:   (weights 15 % from LQR's: P is the best quadratic value function near 0 only);
#: * 24 points = 12 mirror pairs for 10 weights: the rank condition with a margin (12 points,
#:   6 pairs, left the information matrix singular and the run at 1.5 J*); the step grows
#:   linearly with the points (compile time);
#: * rate 20 1/s: with the wide box the critic must settle fast for the learning run to stay
#:   below 1.05 J* (rate 10: 1.060, 20: 1.042, 40: 1.031); alpha dt = 0.02 at 1 kHz.
#:
#: A small box (radius <= 0.02) makes the critic converge to the LQR weights instead
#: (``SMALL_BOX`` below, reported in ``summary.md``).
LEARNED_EXTRAPOLATION = ExtrapolationSettings(region="box", radius=0.3,
                                              centre=np.array([0.15, 0.0, 0.0, 0.0]),
                                              n_points=24, seed=0, symmetric=True,
                                              gain="gauss_newton", rate=20.0)

#: The same law over a small box about x = 0 (radius 0.02, rate 10 1/s): the critic then
#: converges to the LQR weights of system (9) (within ~2 % by t = 5 s on line_nominal).
SMALL_BOX = ExtrapolationSettings(region="box", radius=0.02, n_points=24, seed=0,
                                  symmetric=True, gain="gauss_newton", rate=10.0)

#: The critic of the ``designed`` preset: the polynomial basis of degrees 2, 3 and 4 of x
#: (4 + 10 + 20 + 35 = 65 weights; no constant or linear terms, which a value function that is
#: zero with zero gradient at x = 0 does not have), its initial weights designed offline
#: (:func:`wmr_symbolic.robot.critic.designed_weights`).  Frozen, it costs 1.0016–1.0022 × J*₀
#: from the own pose of the nominal scenarios and at most 1.0062 over the comparison's 10 poses
#: each (the quadratic basis so designed 1.034 × J*(h)).
DESIGNED_CRITIC = CriticSpec(degrees=(2, 3, 4), design=True)

#: Online refinement of the ``designed`` preset: Bellman-error extrapolation alone (no
#: trajectory term) at 7 points that follow the state, x + 0.2·{+e1, ±e2, ±e3, ±e4}, with the
#: normalised least-mean-squares gain at rate 50 1/s, the critic updated every
#: :data:`DESIGNED_CRITIC_INTERVAL` = 10 control samples (multi-rate,
#: ``controller.critic_interval``).  Measured with the compare's functional on 10 poses
#: (cost / J*₀, own pose / mean / max):
#:
#: * line_nominal 1.0011 / 1.0012 / 1.0036, circle_nominal 1.0009 / 1.0012 / 1.0042, against
#:   1.0022 / 1.0019 / 1.0053 and 1.0016 / 1.0020 / 1.0062 for the design frozen; the points
#:   below were chosen with an earlier design on the inner box alone (frozen 1.0024 / 1.0029 /
#:   1.0098 on line_nominal), where law (18) + 4 box points with the gradient gain at rate 2
#:   refined nothing (1.0024 own pose);
#: * no −e1 offset: the pose set has e_p1 = −0.279 with L = 0.3, and x − 0.2 e1 lies past κ's
#:   singular set e_p1 = −L (with the symmetric set those poses cost 1.0069 and 1.0043, with
#:   this one 1.0005 and 1.0007);
#: * nlms over the plain gradient (same cost per update, bounded step for any ω_i) and over
#:   Gauss–Newton (a 65×65 solve: about 18 times the operations); rate 50 against 20 and 100:
#:   the best mean and max; the Euler step of the multi-rate update is stable for
#:   rate·h < 2 (here 50 · 0.01 = 0.5);
#: * interval 10: any critic update at every 1 kHz sample breaks the budget of the C step
#:   (the update alone is about 8000 instructions), and k = 10 costs the same as the
#:   continuous law (1.00099 against 1.00102 with rate 20); k = 100 is worse (max 1.0040).
DESIGNED_EXTRAPOLATION = ExtrapolationSettings(
    region=None,
    offsets=0.2 * np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, -1, 0, 0], [0, 0, 1, 0],
                            [0, 0, -1, 0], [0, 0, 0, 1], [0, 0, 0, -1]]),
    gain="nlms", rate=50.0, normalization=1.0, trajectory_term=False)

#: Critic interval of the ``designed`` preset (control samples per critic update; see
#: :data:`DESIGNED_EXTRAPOLATION`).
DESIGNED_CRITIC_INTERVAL = 10

#: Controller presets: name -> (description, controller changes).  ``paper`` is the paper's law
#: (18) with its gains, as every built-in scenario; ``learned`` adds Bellman-error
#: extrapolation with a least-squares gain, everything else unchanged; ``designed`` is a rich
#: critic (65 weights) designed offline and refined online.  A preset sets the critic's basis,
#: so applying one to a configuration of another basis starts from the new basis' default
#: weights (:func:`with_preset`).
PRESETS = {
    "paper": ("the paper's update law (18) and gains",
              {"extrapolation": None, "critic": CriticSpec(), "critic_interval": 1}),
    "learned": ("law (18) + model-based Bellman-error extrapolation, Gauss-Newton gain "
                "(24 points in the box |x - (0.15, 0, 0, 0)| <= 0.3, rate 20 1/s)",
                {"extrapolation": LEARNED_EXTRAPOLATION, "critic": CriticSpec(),
                 "critic_interval": 1}),
    "designed": ("a critic of 65 polynomial weights (degrees 2-4) designed offline by "
                 "least-squares policy iteration, refined online by Bellman-error "
                 "extrapolation alone (nlms gain, rate 50 1/s, 7 points x + 0.2 e_i following "
                 "the state, no -e1: it would cross kappa's singular set from the poses at "
                 "e_p1 = -0.28) every 10th control sample (the update costs about 8000 "
                 "instructions; 10 samples give the continuous law's cost)",
                 {"extrapolation": DESIGNED_EXTRAPOLATION, "critic": DESIGNED_CRITIC,
                  "critic_interval": DESIGNED_CRITIC_INTERVAL}),
}


def with_preset(cfg: ScenarioConfig, preset: str) -> ScenarioConfig:
    """``cfg`` with the controller preset ``preset`` (see :data:`PRESETS`).

    The ``learned`` variant of a scenario is named ``<name>_learned``, so that its reports do
    not overwrite the paper's.
    """
    if preset not in PRESETS:
        raise ConfigError(f"preset: expected one of {', '.join(PRESETS)}, found {preset!r}")
    controller = replace(cfg.controller, **PRESETS[preset][1])
    # another basis has other initial weights: the new critic's default
    W0 = cfg.W0 if controller.critic == cfg.controller.critic else None
    return replace(cfg, name=preset_name(cfg.name, preset), preset=preset, controller=controller,
                   W0=W0)


def preset_name(name: str, preset: str) -> str:
    """The name of a run of ``preset``: ``name`` without any preset suffix, then ``_<preset>``
    unless the preset is ``paper`` (``line_nominal`` -> ``line_nominal_learned``; a file that
    names its run ``heavy`` with ``preset = "learned"`` runs as ``heavy_learned``), so that two
    presets never share a name, nor a report folder."""
    for other in PRESETS:
        if other != "paper":
            name = name.removesuffix(f"_{other}")
    return name if preset == "paper" else f"{name}_{preset}"


def _disturbed() -> DisturbanceSpec:
    return DisturbanceSpec(tau_d=(1.0, 0.8), tau_d_frequency=1.0, slip_long=(0.03, 0.02),
                           slip_lat=0.02, slip_frequency=0.5, onset=2.0)


def _builtin():
    line = ReferenceSpec(kind="line", speed=0.5, heading=0.0, start=(0.0, 0.0))
    circle = ReferenceSpec(kind="circle", speed=0.5, radius=2.0, heading=0.0, start=(0.0, 0.0))
    switch = ReferenceSpec(kind="switch", speed=0.5, radius=2.0, heading=0.0, start=(0.0, 0.0),
                           switch_time=15.0)
    out = {}
    for ref_name, ref in (("line", line), ("circle", circle), ("switch", switch)):
        out[f"{ref_name}_nominal"] = ScenarioConfig(name=f"{ref_name}_nominal", reference=ref)
        out[f"{ref_name}_disturbed"] = ScenarioConfig(name=f"{ref_name}_disturbed", reference=ref,
                                                      disturbance=_disturbed())
    return out


#: Built-in scenarios: {line, circle, switch} × {nominal, disturbed}.
BUILTIN: dict[str, ScenarioConfig] = _builtin()

_TOP_KEYS = {"base", "preset", "name", "t_final", "dt", "reference", "initial", "controller",
             "disturbance", "params", "plant_scale"}
_INITIAL_KEYS = {"pose": "pose0", "wheel_speeds": "wheel_speeds0", "weights": "W0",
                 "d_hat": "d_hat0"}


def scenario_from_mapping(data: dict, *, source: str = "config") -> ScenarioConfig:
    """Build a scenario from a parsed TOML mapping (see the module docstring)."""
    check_keys(data, _TOP_KEYS, source)
    base_name = data.get("base", "line_nominal")
    if base_name not in BUILTIN:
        raise ConfigError(f"{source}: base: expected one of {', '.join(BUILTIN)}, found {base_name!r}")
    cfg = BUILTIN[base_name]
    if "preset" in data:
        cfg = with_preset(cfg, data["preset"])
    changes = {}
    for key in ("name", "t_final", "dt"):
        if key in data:
            changes[key] = data[key]
    sub = {"reference": ReferenceSpec, "controller": ControllerSettings,
           "disturbance": DisturbanceSpec}
    for key, cls in sub.items():
        if key in data:
            check_keys(data[key], {f.name for f in fields(cls)}, f"{source}: [{key}]")
            table = dict(data[key])
            if key == "controller" and isinstance(table.get("extrapolation"), dict):
                # key by key over the base's (the preset's) extrapolation, if it has one
                table["extrapolation"] = extrapolation_from_mapping(
                    table["extrapolation"], where=f"{source}: [controller.extrapolation]",
                    base=cfg.controller.extrapolation)
            if key == "controller" and "critic" in table:
                # key by key over the base's (the preset's) critic
                table["critic"] = critic_from_mapping(
                    table["critic"], where=f"{source}: [controller.critic]",
                    base=cfg.controller.critic)
            try:
                changes[key] = replace(getattr(cfg, key), **table)
            except TypeError as exc:
                raise ConfigError(f"{source}: [{key}]: {exc}") from None
    if "initial" in data:
        check_keys(data["initial"], _INITIAL_KEYS, f"{source}: [initial]")
        for k, v in data["initial"].items():
            changes[_INITIAL_KEYS[k]] = v
    if "W0" not in changes:
        # the critic's default for the final settings (its basis, and for a designed or LQR
        # start the robot, Q and R of the file), unless the file gives [initial] weights
        changes["W0"] = None
    if "params" in data:  # key by key over the base's parameters
        check_keys(data["params"], PARAM_NAMES, f"{source}: [params]", what="parameter key")
        changes["params"] = WMRParams.from_mapping(
            {**{f.name: getattr(cfg.params, f.name) for f in fields(WMRParams)},
             **data["params"]}, source=f"{source}: [params]")
    if "plant_scale" in data:  # key by key over the base's factors
        check_keys(data["plant_scale"], set(PARAM_NAMES), f"{source}: [plant_scale]")
        changes["plant_scale"] = tuple({**dict(cfg.plant_scale), **data["plant_scale"]}.items())
    if "name" not in changes:
        changes["name"] = base_name if not (set(data) - {"base", "preset"}) else f"{base_name}_custom"
    # a preset's runs carry its suffix whatever the file names them (see with_preset)
    changes["name"] = preset_name(changes["name"], cfg.preset)
    return replace(cfg, **changes)


def load_scenario(path) -> ScenarioConfig:
    """Load a scenario TOML file (see the module docstring)."""
    return scenario_from_mapping(load_toml(path, "config file"), source=f"config file {str(path)!r}")


def load_config(*, config=None, scenario=None, preset=None) -> ScenarioConfig:
    """The scenario of a ``wmr simulate`` run: a built-in one, or a TOML file based on one.

    Parameters
    ----------
    config : str or os.PathLike, optional
        TOML scenario file (keys in :mod:`wmr_symbolic.robot.scenarios`); its ``base`` key, or
        else ``scenario``, names the built-in scenario it starts from.
    scenario : str, optional
        Built-in scenario name (default ``line_nominal``).
    preset : str, optional
        Controller preset (:data:`wmr_symbolic.robot.scenarios.PRESETS`); overrides the file's
        ``preset`` key.  Default: the file's, else ``paper``.

    Raises
    ------
    ConfigError
        For an unknown scenario name or a bad file.
    """
    if preset is not None and preset not in PRESETS:
        raise ConfigError(f"--preset: expected one of {', '.join(PRESETS)}, found {preset!r}")
    if config:
        data = load_toml(config, "config file")
        if scenario and "base" not in data:
            data = {**data, "base": scenario}
        if preset is not None:
            data = {**data, "preset": preset}
        return scenario_from_mapping(data, source=f"config file {config!r}")
    name = scenario or "line_nominal"
    if name not in BUILTIN:
        raise ConfigError(f"--scenario: expected one of {', '.join(BUILTIN)}, found {name!r}")
    return with_preset(BUILTIN[name], preset) if preset is not None else BUILTIN[name]
