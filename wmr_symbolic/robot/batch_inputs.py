"""The run inputs of the batched closed loop and its compile key.

:class:`~wmr_symbolic.robot.batch.BatchedClosedLoop` compiles one parametric closed loop per
*compile key* (:func:`compile_key`: everything of a :class:`ScenarioConfig` that is not a run
input) and takes the run inputs (:data:`RUN_INPUTS`) per run.  This module says which settings
are which, turns configurations into input arrays (:func:`run_inputs`, :func:`inputs_for_key`)
and checks arrays given directly (:func:`check_inputs`).  The run inputs form two vectors per
run: the initial state ``init`` (:data:`INITIAL_KEYS`, layout :func:`init_layout` of the number
of critic weights) and the parameters ``theta`` (:data:`THETA_KEYS`, layout
:data:`THETA_SLICES`).

Also here, what the sweeps and maps derive their runs' inputs from: a user's scenario files
checked for the batched loop (:class:`UserScenario`, :func:`load_user_scenarios`), the initial
pose relative to the reference (:func:`relative_pose`) and the LQR reference cost matrix of a
configuration (:func:`lqr_reference`), and the terminal cost of a run (:func:`terminal_cost`,
with the terminal weight of J*'s problem, :func:`terminal_weight`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from functools import lru_cache

import numpy as np

from wmr_symbolic.core.artifacts import inputs_hash
from wmr_symbolic.core.checks import as_array
from wmr_symbolic.core.errors import ConfigError, ParameterError, ShapeError, WMRTypeError
from wmr_symbolic.robot.params import PARAM_NAMES
from wmr_symbolic.robot.scenarios import (
    ControllerSettings,
    DisturbanceSpec,
    ReferenceSpec,
    ScenarioConfig,
)

__all__ = ["RUN_INPUTS", "INITIAL_KEYS", "THETA_KEYS", "THETA_SLICES", "N_THETA", "input_size",
           "init_layout", "compile_key", "reference_class", "run_inputs", "inputs_for_key", "check_inputs",
           "UserScenario", "load_user_scenarios", "configs_digest", "relative_pose",
           "lqr_reference", "terminal_weight", "terminal_cost"]

#: Per-run inputs: name -> (size, unit, meaning); the order of the parameter vector ``theta``.
#: The size of ``W0`` is ``None``: the number N of critic weights of the loop's basis
#: (:func:`input_size`).
RUN_INPUTS: dict = {
    "pose0": (3, "m, m, rad", "initial pose (x_M, y_M, theta)"),
    "wheel_speeds0": (2, "rad/s", "initial wheel speeds"),
    "W0": (None, "-", "initial critic weights (one per basis function of controller.critic)"),
    "d_hat0": (2, "N m", "initial disturbance estimate"),
    "p_plant": (10, "SI", "the plant's true parameter vector WMRParams.vector() (model error)"),
    "tau_d": (2, "N m", "amplitudes (A_R, A_L) of the torque disturbance"),
    "tau_d_frequency": (1, "rad/s", "angular frequency of the torque disturbance"),
    "slip_long": (2, "m/s", "amplitudes of the longitudinal slip rates"),
    "slip_lat": (1, "m/s", "amplitude of the lateral slip rate"),
    "slip_frequency": (1, "rad/s", "angular frequency of the slip"),
    "onset": (1, "s", "onset time of the disturbance"),
    "observer_gain": (1, "1/s", "observer gain k (rho(x) = k x2)"),
    "alpha1": (1, "-", "critic learning rate alpha1 of (18)"),
    "alpha2": (1, "-", "stabilizing gain alpha2 of (18)"),
    "torque_bound": (1, "N m", "the actuator's bound on |tau_i| (controller.actuator: clipped to "
                               "it, or a run stops when max |tau_i| exceeds it)"),
    "kappa_margin": (1, "m", "a run stops when |e_p1 + L| is below it"),
    "reference_phases": (2, "s", "(switch_time, circle_time) of the reference written as a "
                                 "switch reference (ReferenceSpec.phase_times): a line, a "
                                 "circle or a switch of the same speed, radius, heading and start"),
    "compensate_nominal": (1, "-", "1: d_nominal compensated as well as d_hat, u_d = -Z^-1 "
                                   "(d_nominal + d_hat), and the observer estimating d - "
                                   "d_nominal (controller.compensate_nominal = true); 0: u_d = "
                                   "-Z^-1 d_hat"),
}
#: The run inputs that make the initial state ``init``, in its order.
INITIAL_KEYS = ("pose0", "wheel_speeds0", "W0", "d_hat0")
#: The run inputs that make the run parameters ``theta``, in its order.
THETA_KEYS = tuple(k for k in RUN_INPUTS if k not in INITIAL_KEYS)
_POSITIVE = ("tau_d_frequency", "slip_frequency", "alpha1", "torque_bound", "kappa_margin")
_NONNEGATIVE = ("onset", "alpha2", "observer_gain")
_BINARY = ("compensate_nominal",)   # exactly 0 or 1 (a switch, not a factor)


def input_size(key: str, n_weights: int) -> int:
    """The size of the run input ``key`` for a critic of ``n_weights`` weights."""
    size = RUN_INPUTS[key][0]
    return n_weights if size is None else size


def _offsets(keys, n_weights=None):
    out, i = {}, 0
    for k in keys:
        n = input_size(k, n_weights)
        out[k] = slice(i, i + n)
        i += n
    return out, i


#: Slices of each run input in ``theta``, and its size.
THETA_SLICES, N_THETA = _offsets(THETA_KEYS)


def init_layout(n_weights: int) -> tuple:
    """``(slices, size)`` of the initial-state vector ``init`` (:data:`INITIAL_KEYS`) for a
    critic of ``n_weights`` weights."""
    return _offsets(INITIAL_KEYS, int(n_weights))


def compile_key(config: ScenarioConfig) -> ScenarioConfig:
    """The compile-time part of ``config``: run inputs and ``t_final`` reset to fixed values,
    the reference reduced to its :func:`reference_class` (its phase times are a run input).

    ``controller.compensate_nominal`` is a run input (the loops are built with the observer of
    ``compensate_nominal = true`` and select ``d_nominal`` or exact zeros per run,
    :func:`~wmr_symbolic.robot.control.control_interface`): no fixed policy of the sweeps
    depends on it (the LQR of (9) and the designed critic are of the nominal system (9)).

    Two configurations can share one :class:`~wmr_symbolic.robot.batch.BatchedClosedLoop`
    exactly when their keys are equal (any setting not listed in :data:`RUN_INPUTS` is
    compile-time, also settings added to :class:`ScenarioConfig` later).
    """
    if not isinstance(config, ScenarioConfig):
        raise WMRTypeError(f"config: expected ScenarioConfig, found {type(config).__name__}")
    c0 = ControllerSettings()
    ctrl = replace(config.controller, alpha1=c0.alpha1, alpha2=c0.alpha2,
                   observer_gain=c0.observer_gain, torque_bound=c0.torque_bound,
                   kappa_margin=c0.kappa_margin, compensate_nominal=c0.compensate_nominal)
    return replace(config, name="batch", t_final=config.dt, pose0=(0.0, 0.0, 0.0),
                   reference=reference_class(config.reference),
                   wheel_speeds0=(0.0, 0.0), W0=(0.0,) * config.controller.critic.n_weights,
                   d_hat0=(0.0, 0.0),
                   disturbance=DisturbanceSpec(), plant_scale=(), controller=ctrl)


def reference_class(reference: ReferenceSpec) -> ReferenceSpec:
    """The compile-time part of a reference: its speed, radius, heading and start, and whether
    it starts on the circle (a ``circle``) or on the line (a ``line`` or a ``switch``, returned
    as a line).  What is left, the phase times, is the run input ``reference_phases``.

    The class stays compile-time because a fixed policy designed for the reference (the LQR
    of (9) at ``omega_ref``, 0 on the line, v/R on the circle) is built from the key."""
    if not isinstance(reference, ReferenceSpec):
        raise WMRTypeError(f"reference: expected ReferenceSpec, found {type(reference).__name__}")
    return replace(reference, kind="circle" if reference.kind == "circle" else "line",
                   switch_time=ReferenceSpec().switch_time)


def run_inputs(configs) -> dict:
    """The :data:`RUN_INPUTS` of a sequence of configurations, as arrays.

    Parameters
    ----------
    configs : sequence of ScenarioConfig
        Non-empty.

    Returns
    -------
    dict
        name -> ``numpy.ndarray`` of shape ``(n_runs, size)``.
    """
    configs = list(configs)
    if not configs or not all(isinstance(c, ScenarioConfig) for c in configs):
        raise WMRTypeError("configs: expected a non-empty sequence of ScenarioConfig, found "
                           f"{[type(c).__name__ for c in configs[:3]]}")
    rows = {k: [] for k in RUN_INPUTS}
    for c in configs:
        d, ct = c.disturbance, c.controller
        vals = {"pose0": c.pose0, "wheel_speeds0": c.wheel_speeds0, "W0": c.W0,
                "d_hat0": c.d_hat0, "p_plant": c.plant_params.vector(), "tau_d": d.tau_d,
                "tau_d_frequency": d.tau_d_frequency, "slip_long": d.slip_long,
                "slip_lat": d.slip_lat, "slip_frequency": d.slip_frequency, "onset": d.onset,
                "observer_gain": ct.observer_gain, "alpha1": ct.alpha1, "alpha2": ct.alpha2,
                "torque_bound": ct.torque_bound, "kappa_margin": ct.kappa_margin,
                "reference_phases": c.reference.phase_times(),
                "compensate_nominal": 1.0 if ct.compensate_nominal else 0.0}
        for k, v in vals.items():
            rows[k].append(np.ravel(np.asarray(v, dtype=float)))
    return {k: np.vstack(v) for k, v in rows.items()}


def check_inputs(inputs, *, n_weights: int) -> tuple[dict, int]:
    """``(inputs, n_runs)``: run inputs given as arrays, checked (every key of
    :data:`RUN_INPUTS`, one row per run, ``W0`` of ``n_weights`` entries, finite, the bounds of
    each input) and as 2-D float arrays."""
    if not isinstance(inputs, dict):
        raise WMRTypeError(f"inputs: expected a dict name -> array, found {type(inputs).__name__}")
    unknown = sorted(set(inputs) - set(RUN_INPUTS))
    missing = [k for k in RUN_INPUTS if k not in inputs]
    if unknown or missing:
        raise ConfigError("inputs: expected the keys of RUN_INPUTS, found "
                          + (f"unknown {', '.join(map(repr, unknown))}" if unknown else "")
                          + ("; " if unknown and missing else "")
                          + (f"missing {', '.join(map(repr, missing))}" if missing else ""))
    n = -1   # the first input fixes the number of runs
    out = {}
    for k, (_, unit, _) in RUN_INPUTS.items():
        size = input_size(k, n_weights)
        a = inputs[k]
        if size == 1 and np.ndim(a) == 1:
            a = np.reshape(a, (-1, 1))
        a = as_array(a, f"inputs[{k!r}]", (n, size))
        n = a.shape[0]
        if n < 1:
            raise ShapeError(f"inputs[{k!r}]: expected at least one run, found shape {a.shape}")
        bad = ~np.isfinite(a).all(axis=1)
        if k in _POSITIVE:
            bad |= ~(a > 0).all(axis=1)
        if k in _NONNEGATIVE:
            bad |= ~(a >= 0).all(axis=1)
        if k in _BINARY:
            bad |= ~((a == 0) | (a == 1)).all(axis=1)
        if k == "p_plant":
            pos = np.array([nm != "L" for nm in PARAM_NAMES])
            bad |= ~((a[:, pos] > 0).all(axis=1) & (a[:, ~pos] >= 0).all(axis=1))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            rule = ("> 0" if k in _POSITIVE else ">= 0" if k in _NONNEGATIVE else
                    "0 or 1" if k in _BINARY else
                    "> 0 (L >= 0)" if k == "p_plant" else "finite")
            raise ParameterError(f"inputs[{k!r}] [{unit}]: expected finite values {rule}, found "
                                 f"{a[i].tolist()} in run {i}")
        out[k] = a
    return out, n


def inputs_for_key(configs, key: ScenarioConfig) -> dict:
    """:func:`run_inputs` of ``configs`` after checking that their compile key is ``key``.

    Raises
    ------
    WMRTypeError
        An entry is not a ScenarioConfig.
    ConfigError
        An entry has another compile key (the message names the first setting that differs).
    """
    configs = list(configs)
    for i, c in enumerate(configs):
        if not isinstance(c, ScenarioConfig):
            raise WMRTypeError(f"configs[{i}]: expected ScenarioConfig, found {type(c).__name__}")
        if compile_key(c) != key:
            diff = _diff(compile_key(c), key)
            raise ConfigError(f"configs[{i}] ({c.name}): expected the compile-time settings of "
                              f"this batched loop, found a different {diff}")
    return run_inputs(configs)


def _diff(a, b) -> str:
    """The first setting in which two compile keys differ, in words."""
    for f in fields(a):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if va != vb:
            if hasattr(va, "__dataclass_fields__"):
                for g in fields(va):
                    if getattr(va, g.name) != getattr(vb, g.name):
                        return f"{f.name}.{g.name} ({getattr(va, g.name)!r} vs {getattr(vb, g.name)!r})"
            return f"{f.name} ({va!r} vs {vb!r})"
    return "setting"


# ====================================================================== what runs derive from
@dataclass(frozen=True, kw_only=True)
class UserScenario:
    """A user's scenario TOML, loaded as ``wmr simulate --config`` loads it.

    Attributes
    ----------
    file : str
        The file as given.
    config : ScenarioConfig
        Its effective configuration (:func:`wmr_symbolic.robot.scenarios.load_config`).
    """

    file: str
    config: object

    @property
    def name(self) -> str:
        return self.config.name

    def record(self) -> dict:
        """``name``, ``file``, ``sha256`` and the effective ``settings`` (for JSON reports)."""
        d = self.config.to_dict()
        return {"name": self.name, "file": self.file, "sha256": inputs_hash(d), "settings": d}


def load_user_scenarios(files, *, option: str = "--config") -> tuple:
    """Load scenario TOML files for the sweeps (checked before anything runs).

    Parameters
    ----------
    files : sequence of str or os.PathLike
        Non-empty; each is loaded with ``load_config(config=FILE)``.
    option : str
        The option named in error messages.

    Returns
    -------
    tuple of UserScenario

    Raises
    ------
    ConfigError
        A bad file, two files giving one scenario name, or a setting the batched loop does
        not support (``controller.weight_bound``).
    """
    from wmr_symbolic.robot.scenarios import load_config
    if isinstance(files, (str, bytes)) or not files:
        raise ConfigError(f"{option}: expected one or more scenario TOML files, found {files!r}")
    out, seen = [], {}
    for f in files:
        cfg = load_config(config=str(f))
        if cfg.name in seen:
            raise ConfigError(f"{option}: expected configurations with distinct names, found "
                              f"name {cfg.name!r} in {seen[cfg.name]!r} and {str(f)!r}")
        if cfg.controller.weight_bound is not None:
            raise ConfigError(f"{option} {str(f)!r}: controller.weight_bound: expected none for "
                              f"the batched sweeps, found {cfg.controller.weight_bound!r}")
        seen[cfg.name] = str(f)
        out.append(UserScenario(file=str(f), config=cfg))
    return tuple(out)


def configs_digest(configs) -> str:
    """16 hex digits identifying bound configurations (part of the run function's name)."""
    return inputs_hash([c.config.to_dict() if isinstance(c, UserScenario) else c.to_dict()
                        for c in configs])[:16]


@lru_cache(maxsize=16)
def _reference_start(reference) -> tuple:
    import casadi as ca
    t = ca.SX.sym("t")
    r = np.array(ca.Function("ref0", [t], [reference.expression(t)])(0.0)).ravel()
    return float(r[0]), float(r[1]), float(math.atan2(r[3], r[2]))


def relative_pose(reference, L: float, heading_error: float, lateral: float,
                  longitudinal: float) -> tuple:
    """Initial pose (x_M, y_M, θ) from the tracked point's offset to the reference at t = 0.

    Parameters
    ----------
    reference : ReferenceSpec
        The reference (its point and direction θ_T at t = 0).
    L : float
        Offset of the tracked point P ahead of M [m].
    heading_error : float
        θ0 − θ_T(0) [rad].
    lateral, longitudinal : float
        Position of P relative to the reference point, to the left of and along θ_T(0) [m].

    Returns
    -------
    tuple of 3 float
    """
    x_t, y_t, psi = _reference_start(reference)
    px = x_t + longitudinal * math.cos(psi) - lateral * math.sin(psi)
    py = y_t + longitudinal * math.sin(psi) + lateral * math.cos(psi)
    th = psi + heading_error
    return (px - L * math.cos(th), py - L * math.sin(th), th)


def _care(params_vector: tuple, Q_diag: tuple, R_diag: tuple) -> tuple:
    """``(A, B, P)`` of the linearisation at x = 0, ω = 0 (:func:`wmr_symbolic.robot.critic.lqr_solution`)."""
    from wmr_symbolic.robot.critic import _care as care
    return care(params_vector, Q_diag, R_diag, 0.0)


def lqr_reference(cfg) -> np.ndarray:
    """CARE solution ``P`` of the error model linearised at x = 0, ω = 0 (cached per process).

    ``x0ᵀ P x0`` (the sweeps' ``j_lqr``) is the LQR-predicted optimal infinite-horizon cost of
    the linearised, disturbance-free problem from the error state ``x0``, not a simulation.

    ``A = ∂f/∂x (0, 0) = [[-λI, I], [0, 0]]`` and ``B = g_u(0) = [0; Z(0)]`` with the nominal
    parameters of ``cfg``, and the scenario's ``Q``, ``R``.

    Parameters
    ----------
    cfg : ScenarioConfig

    Returns
    -------
    numpy.ndarray, shape (4, 4)
        ``P`` (read-only); ``x0ᵀ P x0`` is the LQR-predicted optimal cost from ``x0``.
    """
    from wmr_symbolic.robot.critic import lqr_solution
    return lqr_solution(cfg, omega=0.0)


def terminal_weight(cfg) -> np.ndarray:
    """The terminal weight ``P`` of the benchmark problem of ``cfg`` (cached per process).

    The CARE solution of system (9) linearised at x = 0 and the reference's yaw rate at t = 0
    (:func:`~wmr_symbolic.robot.critic.reference_yaw_rate`: 0 on a line and a switch, v/R on
    a circle), nominal parameters, the scenario's ``Q`` and ``R``: the matrix of the terminal
    cost x(T)ᵀPx(T) of ``J*`` (``optimal_cost``) and of ``wmr compare``'s scores, i.e.
    ``benchmark_problem.lqr_design(cfg).P`` (``tests/test_mc_optimum.py`` checks that they are
    the same matrix).  Not :func:`lqr_reference` (ω = 0) on a circle.

    Returns
    -------
    numpy.ndarray, shape (4, 4)
        ``P`` (read-only).
    """
    from wmr_symbolic.robot.critic import lqr_solution, reference_yaw_rate
    return lqr_solution(cfg, omega=reference_yaw_rate(cfg))


def terminal_cost(cfg, x_final) -> float:
    """``x(T)ᵀ P x(T)``: the terminal cost of a run of ``cfg`` with :func:`terminal_weight`.

    The one definition of the sweeps' ``terminal_cost`` (the batched loop's rows and the
    NMPC's): ``x_final`` is the controller's error state at the run's last valid sample (where
    its ``final_error`` is taken), so that ``running cost + terminal_cost`` is the cost
    functional of ``J*`` and of ``wmr compare``'s ``J``.

    Parameters
    ----------
    cfg : ScenarioConfig
    x_final : array_like, shape (4,)
        Error state (e_p, x2) [m, m/s].

    Returns
    -------
    float
        Cost units.
    """
    x = as_array(x_final, "x_final", (4,))
    return float(x @ terminal_weight(cfg) @ x)
