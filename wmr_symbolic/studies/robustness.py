"""Robustness and tuning sweeps of the WMR closed loop on Dask.

:func:`run_closed_loop_batch` is the vectorized run function that
:func:`wmr_symbolic.engines.sweep.run_sweep` calls once per batch of runs (serially or on Dask
workers): it maps the sweep keys of :data:`SWEEP_KEYS` of every run onto a
:class:`~wmr_symbolic.robot.scenarios.ScenarioConfig` and a controller of :data:`CONTROLLERS`,
groups the runs that share a compiled loop and simulates each group with one
:class:`~wmr_symbolic.robot.batch.BatchedClosedLoop` call (compiled once per worker process and
compile key, then reused by every batch), and returns the status and scalar metrics of
:data:`OUTPUT_KEYS` per run.  :func:`run_closed_loop` is the same for one run.
:func:`write_sweep_reports` (``wmr sweep``) reads and checks a TOML sweep specification
(:func:`load_spec`, default ``data/sweep_default.toml``), runs it and writes the sweep report
(:func:`~wmr_symbolic.engines.sweep_report.write_report`) and the failure regions
(:mod:`wmr_symbolic.studies.robustness_report`).

Sweep keys (every key optional; the default is the scenario's own value)
    ``scenario``        built-in scenario name (:data:`~wmr_symbolic.robot.scenarios.BUILTIN`),
                        default ``circle_disturbed``;
    ``slip_scale``      factor (>= 0) on the scenario's slip amplitudes (``slip_long``,
                        ``slip_lat``); nominal scenarios have none, so it has no effect there;
    ``tau_d_scale``     factor (>= 0) on the scenario's torque-disturbance amplitudes;
    ``mass_scale``      model error: the plant's m_G and m_w are the nominal ones times this
                        factor (the controller keeps the nominal values), e.g. 0.8 / 1.2 = ±20 %;
    ``inertia_scale``   the same for I_G, I_w, I_D;
    ``pose_x0``, ``pose_y0``, ``pose_theta0``
                        offsets [m, m, rad] added to the scenario's initial pose (x_M, y_M, θ);
    ``alpha1``, ``alpha2``, ``observer_gain``
                        controller settings (replace the scenario's values);
    ``q_scale``, ``r_scale``
                        factors (> 0) on the diagonals of Q and R;
    ``lam``             λ [1/s] of x2 = ė_p + λ e_p (a design constant in ``params``: it changes
                        the controller's error state; the plant's physics does not use it);
    ``t_final``         simulated time [s] (an integer multiple of the scenario's dt);
    ``torque_bound``    |τ_i| [N m] above which a run stops with status ``torque_bound``;
    ``slip_frequency``, ``tau_d_frequency``
                        angular frequencies [rad/s] of the slip and of τ_d (replace the
                        scenario's values);
    ``controller``      one of :data:`CONTROLLERS` (default ``paper``);
    ``heading_error0``, ``lateral_offset0``, ``longitudinal_offset0``
                        initial pose relative to the reference at t = 0 (used when any is
                        given; the others default to 0): heading θ0 − θ_T(0) [rad], and the
                        offset [m] of the tracked point P = M + L(cos θ, sin θ) from the
                        reference point, to the left of / along the reference direction;
                        ``pose_*0`` offsets are added on top;
    ``jit``             compile the closed loop with CasADi's JIT (default ``true``).

Status
    ``ok`` when the simulation finished without a numerical failure *and* converged
    (|e_p| < 0.02 m from ``convergence_time`` to the end); ``not_converged`` when it finished
    but |e_p| did not settle below 0.02 m by ``t_final``; otherwise the closed loop's failure
    cause (``torque_bound``, ``singular_kappa``, ``non_finite_state``), with its message in
    ``error``.  Metrics are returned for failed runs too (over the valid part of the run) but
    the sweep reports describe successful runs only.

Reference cost ``j_lqr`` and ``cost_ratio_lqr``
    ``j_lqr = x0ᵀ P x0`` where ``P`` solves the CARE of the error model (9) linearised at x = 0,
    ω = 0 with the nominal parameters: ``A = [[-λI, I], [0, 0]]``, ``B = [0; Z(0)]`` (``Z`` from
    :func:`~wmr_symbolic.robot.model.build_model`; ``A`` and ``B`` are computed by CasADi AD of
    ``f`` and ``g_u``), and ``x0`` the run's initial error state.  It is the *LQR-predicted
    optimal infinite-horizon cost of the linearised, disturbance-free problem*, not a
    simulation; ``cost_ratio_lqr = cost / j_lqr`` compares the ADP's accumulated finite-horizon
    cost (with disturbances, model error and the nonlinearity) to it.  Ratios near 1 mean the
    learned policy is close to LQR-optimal; it is empty when ``j_lqr`` is 0 (x0 = 0).

Compile once
    What a run varies (initial pose, plant parameters, disturbance amplitudes and frequencies,
    α1, α2, the observer gain, the stopping thresholds) is an input of the batched loop, so
    one compiled function serves every run with the same compile-time settings (reference,
    ``dt``, Q, R, λ and L of the controller, controller kind; see
    :mod:`wmr_symbolic.robot.batch`).  ``q_scale``, ``r_scale``, ``lam`` and ``scenario``
    values with another reference are compile-time: each distinct value costs one compile
    per worker.  ``jit = false`` uses CasADi's virtual machine (no C compiler needed on the
    workers, slower per run).

Caches
    Per worker process: the symbolic model (:func:`~wmr_symbolic.robot.model.build_model`,
    built once), the batched loops (:func:`batched_loop`, keyed by compile key, controller and JIT
    flag), the per-configuration loops used to rerun one run with its full trajectory
    (:func:`closed_loop`, :func:`rerun`) and the LQR reference (:func:`lqr_reference`).  Runs
    share no other state, and a run's row does not depend on the other runs of its batch.
"""

from __future__ import annotations

import logging
import math
import sys
from dataclasses import dataclass, replace
from functools import lru_cache
from numbers import Integral, Real
from pathlib import Path
from typing import Callable

import numpy as np

from wmr_symbolic.core.artifacts import probe_writable
from wmr_symbolic.core.checks import check_keys, check_real
from wmr_symbolic.core.errors import ConfigError, WMRInputError, WMRTypeError
from wmr_symbolic.core.process import logger_level
from wmr_symbolic.engines.sweep import check_scheduler, run_sweep
from wmr_symbolic.engines.sweep_report import write_report
from wmr_symbolic.engines.sweep_spec import SweepSpec
from wmr_symbolic.studies.robustness_report import write_failure_regions

__all__ = ["SWEEP_KEYS", "OUTPUT_KEYS", "DEFAULT_SCENARIO", "REPORT_METRICS", "CONTROLLERS",
           "Controller", "scenario_config", "controller_name", "closed_loop", "batched_loop",
           "lqr_reference", "run_closed_loop", "run_closed_loop_batch", "rerun",
           "default_spec_path", "load_spec", "write_sweep_reports",
           "sweep_run_function"]

#: Scenario used when a run does not name one.
DEFAULT_SCENARIO = "circle_disturbed"

#: Allowed sweep keys: name -> (type, description) (the ``allowed`` mapping of SweepSpec).
SWEEP_KEYS: dict = {
    "scenario": (str, "built-in scenario name (default circle_disturbed)"),
    "slip_scale": (float, "factor >= 0 on the scenario's slip amplitudes (slip_long, slip_lat)"),
    "tau_d_scale": (float, "factor >= 0 on the scenario's torque-disturbance amplitudes"),
    "mass_scale": (float, "plant m_G, m_w = nominal x factor (model error; controller nominal)"),
    "inertia_scale": (float, "plant I_G, I_w, I_D = nominal x factor (model error)"),
    "pose_x0": (float, "offset added to the scenario's initial x_M [m]"),
    "pose_y0": (float, "offset added to the scenario's initial y_M [m]"),
    "pose_theta0": (float, "offset added to the scenario's initial heading theta [rad]"),
    "alpha1": (float, "ADP learning rate alpha1 of (18)"),
    "alpha2": (float, "ADP stabilizing gain alpha2 of (18)"),
    "q_scale": (float, "factor > 0 on the diagonal of Q"),
    "r_scale": (float, "factor > 0 on the diagonal of R"),
    "lam": (float, "lambda [1/s] of x2 = de_p/dt + lambda e_p"),
    "observer_gain": (float, "observer gain k (rho(x) = k x2) [1/s]"),
    "t_final": (float, "simulated time [s], an integer multiple of dt"),
    "torque_bound": (float, "|tau_i| [N m] above which a run stops with status torque_bound"),
    "slip_frequency": (float, "angular frequency of the slip [rad/s] (replaces the scenario's)"),
    "tau_d_frequency": (float, "angular frequency of tau_d [rad/s] (replaces the scenario's)"),
    "controller": (str, "controller: one of CONTROLLERS (default paper)"),
    "heading_error0": (float, "initial heading theta0 - theta_T(0) [rad] (pose from the reference)"),
    "lateral_offset0": (float, "initial offset of the tracked point left of the reference [m]"),
    "longitudinal_offset0": (float, "initial offset of the tracked point along the reference [m]"),
    "jit": (bool, "compile the closed loop with CasADi's JIT (default true)"),
}

#: Output columns of :func:`run_closed_loop` and their meaning.
OUTPUT_KEYS: dict = {
    "sim_status": "status of the simulation itself: ok or the failure cause (torque_bound, "
                  "singular_kappa, non_finite_state); 'status' adds not_converged",
    "converged": "whether |e_p| stayed below 0.02 m from convergence_time to t_end",
    "t_end": "last valid simulated time [s]",
    "convergence_time": "first time after which |e_p| stays below 0.02 m [s]; empty if never",
    "final_error": "|e_p| at the last valid sample [m]",
    "rms_error_after_convergence": "RMS of |e_p| after convergence_time [m]; empty if never",
    "cost": "accumulated J = integral of x'Qx + u_r'R u_r over the run",
    "peak_torque": "max |tau_i| over the run [N m]",
    "observer_error_rms": "RMS of |d_hat - d| over the run",
    "j_lqr": "x0' P x0: LQR-predicted optimal cost of the problem linearised at x = 0, omega = 0 "
             "(nominal parameters, no disturbance; not a simulation)",
    "cost_ratio_lqr": "cost / j_lqr (empty if j_lqr = 0)",
}

#: Metrics described in the sweep report (in this order); the worst cases are ranked by cost ratio.
REPORT_METRICS = ("convergence_time", "cost_ratio_lqr", "cost", "final_error",
                  "rms_error_after_convergence", "peak_torque", "observer_error_rms", "j_lqr")

_SCALE_KEYS = ("slip_scale", "tau_d_scale")
_POSITIVE_KEYS = ("mass_scale", "inertia_scale", "q_scale", "r_scale", "lam", "alpha1",
                  "observer_gain", "t_final", "torque_bound", "slip_frequency", "tau_d_frequency")
_RELATIVE_POSE_KEYS = ("heading_error0", "lateral_offset0", "longitudinal_offset0")


# ====================================================================== controllers
def _frozen_critic(cfg):
    return replace(cfg, controller=replace(cfg.controller, learning=False))


def _learned_preset(cfg):
    from wmr_symbolic.robot.scenarios import PRESETS
    return replace(cfg, controller=replace(cfg.controller, **PRESETS["learned"][1]))


def _lqr_policy(cfg):
    from wmr_symbolic.studies.benchmark_problem import lqr_design
    return lqr_design(cfg).policy


@dataclass(frozen=True, kw_only=True)
class Controller:
    """A controller the sweeps and region-of-attraction maps can compare.

    Attributes
    ----------
    description : str
        One line for the reports.
    configure : callable
        ``configure(cfg) -> cfg``: the scenario's settings for this controller (e.g. a
        frozen critic, another preset of ADP settings).
    policy : callable
        ``policy(cfg) -> casadi.Function or None``: a fixed law replacing the critic's policy
        (19), as ``WMRClosedLoop(policy=...)``; None keeps the critic.
    """

    description: str
    configure: Callable = lambda cfg: cfg
    policy: Callable = lambda cfg: None


#: Controllers by name (the ``controller`` sweep key, and one map each in ``wmr roa``); all use
#: the scenario's observer (22) and compensation (21).  One more controller is one more entry,
#: e.g. a preset of ``wmr_symbolic.robot.scenarios.PRESETS``:
#: ``"learned": Controller(description=..., configure=lambda c: replace(c, controller=replace(
#: c.controller, **PRESETS["learned"][1])))`` (checked against WMRClosedLoop: the batched loop
#: handles the extrapolation term, see :mod:`wmr_symbolic.robot.batch`).
CONTROLLERS: dict[str, Controller] = {
    "paper": Controller(description="the paper's online ADP, update law (18), policy (19)"),
    "learned": Controller(description="the learned preset: law (18) + Bellman-error "
                                      "extrapolation with a Gauss-Newton gain",
                          configure=_learned_preset),
    "lqr": Controller(description="LQR of (9) linearised at x = 0, omega = omega_ref (critic "
                                  "frozen)", configure=_frozen_critic, policy=_lqr_policy),
}


def default_spec_path():
    """Path of the packaged default sweep specification ``data/sweep_default.toml``."""
    from importlib.resources import files
    return files("wmr_symbolic").joinpath("data", "sweep_default.toml")


# ====================================================================== inputs -> config
def _number(inputs, key, **rules):
    return check_real(inputs[key], f"sweep key {key}", **rules)


def scenario_config(inputs: dict):
    """The scenario of one sweep run (see the module docstring for the keys).

    Parameters
    ----------
    inputs : dict
        Sweep keys of :data:`SWEEP_KEYS` (all optional).

    Returns
    -------
    (ScenarioConfig, bool)
        The configuration and the JIT flag.

    Raises
    ------
    ConfigError, ParameterError, WMRTypeError
        Unknown key, unknown scenario or a bad value (the message names the key).
    """
    from wmr_symbolic.robot.scenarios import BUILTIN
    if not isinstance(inputs, dict):
        raise WMRTypeError(f"inputs: expected a dict of sweep keys, found {type(inputs).__name__}")
    check_keys(inputs, SWEEP_KEYS, "sweep inputs")
    name = inputs.get("scenario", DEFAULT_SCENARIO)
    if name not in BUILTIN:
        raise ConfigError(f"sweep key scenario: expected one of {', '.join(BUILTIN)}, "
                          f"found {name!r}")
    ctrl_name = controller_name(inputs)
    jit = inputs.get("jit", True)
    if not isinstance(jit, bool):
        raise WMRTypeError(f"sweep key jit: expected true or false, found {jit!r}")
    for key in _SCALE_KEYS:
        if key in inputs:
            _number(inputs, key, nonnegative=True)
    for key in _POSITIVE_KEYS:
        if key in inputs:
            _number(inputs, key, positive=True)
    for key in _RELATIVE_POSE_KEYS:
        if key in inputs:
            _number(inputs, key)
    cfg = CONTROLLERS[ctrl_name].configure(BUILTIN[name])
    get = inputs.get

    dist = cfg.disturbance
    s_slip, s_tau = float(get("slip_scale", 1.0)), float(get("tau_d_scale", 1.0))
    dist = replace(dist, slip_long=tuple(s_slip * v for v in dist.slip_long),
                   slip_lat=s_slip * dist.slip_lat, tau_d=tuple(s_tau * v for v in dist.tau_d))
    for key in ("slip_frequency", "tau_d_frequency"):
        if key in inputs:
            dist = replace(dist, **{key: float(inputs[key])})

    ctrl = cfg.controller
    q, r = float(get("q_scale", 1.0)), float(get("r_scale", 1.0))
    ctrl_changes = {"Q_diag": tuple(q * v for v in ctrl.Q_diag),
                    "R_diag": tuple(r * v for v in ctrl.R_diag)}
    for key in ("alpha1", "alpha2", "observer_gain", "torque_bound"):
        if key in inputs:
            ctrl_changes[key] = float(_number(inputs, key))
    ctrl = replace(ctrl, **ctrl_changes)

    params = cfg.params if "lam" not in inputs else cfg.params.replace(lam=float(inputs["lam"]))
    scale = dict(cfg.plant_scale)
    for key, names in (("mass_scale", ("m_G", "m_w")), ("inertia_scale", ("I_G", "I_w", "I_D"))):
        if key in inputs:
            for n in names:
                scale[n] = scale.get(n, 1.0) * float(inputs[key])
    offset = np.array([float(_number(inputs, k)) if k in inputs else 0.0
                       for k in ("pose_x0", "pose_y0", "pose_theta0")])
    start = cfg.pose0
    if any(k in inputs for k in _RELATIVE_POSE_KEYS):
        start = relative_pose(cfg.reference, params.L, *(float(get(k, 0.0))
                                                          for k in _RELATIVE_POSE_KEYS))
    pose0 = tuple(float(v) for v in np.asarray(start) + offset)
    changes = dict(disturbance=dist, controller=ctrl, params=params,
                   plant_scale=tuple(scale.items()), pose0=pose0)
    if "t_final" in inputs:
        changes["t_final"] = float(inputs["t_final"])
    return replace(cfg, **changes), jit


def controller_name(inputs: dict) -> str:
    """The ``controller`` sweep key of ``inputs`` (default ``paper``), checked."""
    name = inputs.get("controller", "paper")
    if name not in CONTROLLERS:
        raise ConfigError(f"sweep key controller: expected one of {', '.join(CONTROLLERS)}, "
                          f"found {name!r}")
    return name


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


# ====================================================================== per-process caches
@lru_cache(maxsize=4)
def closed_loop(cfg, jit: bool = False, controller: str = "paper"):
    """The :class:`~wmr_symbolic.robot.closedloop.WMRClosedLoop` of ``cfg`` (cached per process).

    Parameters
    ----------
    cfg : ScenarioConfig
        A frozen (hashable) configuration.
    jit : bool
        JIT-compile the step function.
    controller : str
        Name in :data:`CONTROLLERS` (``cfg`` already configured for it).

    Returns
    -------
    WMRClosedLoop
    """
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    return WMRClosedLoop(cfg, jit=jit, policy=CONTROLLERS[controller].policy(cfg))


@lru_cache(maxsize=8)
def batched_loop(key, controller: str = "paper", jit: bool = True, build_cache=None):
    """The :class:`~wmr_symbolic.robot.batch.BatchedClosedLoop` of a compile key (cached).

    Parameters
    ----------
    key : ScenarioConfig
        :func:`~wmr_symbolic.robot.batch.compile_key` of the runs' configuration (already
        configured for ``controller``).
    controller : str
        Name in :data:`CONTROLLERS` (its fixed policy, if any, is compile-time).
    jit : bool
        JIT-compile the fold.
    build_cache : wmr_symbolic.core.cache.BuildCache, optional
        Where the compiled fold is kept (hashable: a build cache is equal to one of the same
        folder).

    Returns
    -------
    BatchedClosedLoop
    """
    from wmr_symbolic.robot.batch import BatchedClosedLoop
    return BatchedClosedLoop(key, policy=CONTROLLERS[controller].policy(key), jit=jit,
                             build_cache=build_cache)


@lru_cache(maxsize=32)
def _care(params_vector: tuple, Q_diag: tuple, R_diag: tuple) -> tuple:
    import casadi as ca

    from wmr_symbolic.engines.lqr import lqr
    from wmr_symbolic.robot.model import build_model
    m = build_model()
    p = ca.DM(list(params_vector))
    x = ca.SX.sym("x", 4)
    A = np.array(ca.Function("A0", [x], [ca.jacobian(m.f(x, 0.0, p), x)])(np.zeros(4)))
    B = np.array(m.g_u(np.zeros(4), p))
    res = lqr(A, B, np.diag(Q_diag), np.diag(R_diag))
    P = np.array(res.P)
    P.setflags(write=False)
    return A, B, P


def lqr_reference(cfg) -> np.ndarray:
    """CARE solution ``P`` of the error model linearised at x = 0, ω = 0 (cached per process).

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
    return _care(tuple(cfg.params.vector()), cfg.controller.Q_diag, cfg.controller.R_diag)[2]


# ====================================================================== run function
def _finite_or_none(v):
    if v is None or isinstance(v, bool):
        return v
    if isinstance(v, (Integral, Real)):
        x = float(v)
        return x if math.isfinite(x) else None
    return v


def run_closed_loop_batch(inputs_list: list, *, build_cache=None) -> list:
    """Simulate a batch of sweep runs; the (vectorized) run function of ``wmr sweep``.

    Top-level and picklable, so Dask workers import it.  Runs are grouped by compile key,
    controller, JIT flag and horizon; each group is one
    :meth:`~wmr_symbolic.robot.batch.BatchedClosedLoop.simulate` call (no Python call per run).

    Parameters
    ----------
    inputs_list : list of dict
        Sweep keys of :data:`SWEEP_KEYS` per run (all optional).
    build_cache : wmr_symbolic.core.cache.BuildCache or ResultCache, optional
        Where the compiled loops are kept (bound by :func:`sweep_run_function`).

    Returns
    -------
    list of dict
        Per run: ``status`` (``ok``, ``not_converged`` or the failure cause), ``error``
        (message or None) and the outputs of :data:`OUTPUT_KEYS`.  A failing simulation is a
        returned row, not an exception.

    Raises
    ------
    ConfigError, ParameterError, WMRTypeError
        Bad inputs of any run (the sweep engine then retries run by run, so only the bad runs
        become rows with status ``error``).
    """
    from wmr_symbolic.core.cache import as_build_cache
    from wmr_symbolic.robot.batch import compile_key
    build_cache = as_build_cache(build_cache, "build_cache")
    if not isinstance(inputs_list, (list, tuple)):
        raise WMRTypeError(f"inputs_list: expected a list of dicts, found "
                           f"{type(inputs_list).__name__}")
    setups = []
    for inputs in inputs_list:
        cfg, jit = scenario_config(inputs)
        setups.append((cfg, jit, controller_name(inputs)))
    groups: dict = {}
    for i, (cfg, jit, ctrl) in enumerate(setups):
        groups.setdefault((compile_key(cfg), ctrl, jit, cfg.t_final), []).append(i)
    rows: list = [None] * len(setups)
    for (key, ctrl, jit, t_final), idx in groups.items():
        cfgs = [setups[i][0] for i in idx]
        res = batched_loop(key, ctrl, jit, build_cache).simulate(configs=cfgs, t_final=t_final)
        status = res.sweep_status()
        P = lqr_reference(cfgs[0])           # Q, R and the nominal parameters are compile-time
        for j, i in enumerate(idx):
            m = {k: float(v[j]) for k, v in res.metrics.items()}
            x0 = res.x0[j]
            j_lqr = float(x0 @ P @ x0)
            cost = _finite_or_none(m["cost"])
            out = {
                "status": str(status[j]),
                "error": res.failure_message(j),
                "sim_status": str(res.status[j]),
                "converged": bool(math.isfinite(m["convergence_time"])),
                "t_end": m["t_end"],
                "convergence_time": m["convergence_time"],
                "final_error": m["final_error"],
                "rms_error_after_convergence": m["rms_error_after_convergence"],
                "cost": cost,
                "peak_torque": m["peak_torque"],
                "observer_error_rms": m["observer_error_rms"],
                "j_lqr": j_lqr,
                "cost_ratio_lqr": (cost / j_lqr) if (cost is not None and j_lqr > 0) else None,
            }
            # no wall-clock time in the rows: the table is deterministic (throughput: `wmr bench`)
            rows[i] = {k: _finite_or_none(v) for k, v in out.items()}
    return rows


def run_closed_loop(inputs: dict) -> dict:
    """Simulate one sweep run (``inputs`` as for :func:`scenario_config`).

    Returns
    -------
    dict
        The row of the run: :func:`run_closed_loop_batch` of ``[inputs]``.

    Raises
    ------
    ConfigError, ParameterError, WMRTypeError
        As :func:`scenario_config`.
    """
    return run_closed_loop_batch([inputs])[0]


def rerun(out_dir, run_id: str):
    """Rerun one run of a finished sweep by its ``run_id``, with its full trajectory.

    Parameters
    ----------
    out_dir : str or os.PathLike
        The sweep's output folder (``runs.csv`` / ``runs.json``).
    run_id : str
        The run's id (column ``run_id``; the worst-case tables list them).

    Returns
    -------
    (dict, SimulationResult)
        The run's inputs and its simulation by
        :class:`~wmr_symbolic.robot.closedloop.WMRClosedLoop` (plots, save; its metrics equal
        the row's to rounding, see ``tests/test_batch.py``).

    Raises
    ------
    ConfigError
        No finished sweep in ``out_dir`` or no run with that id.
    """
    from wmr_symbolic.engines.sweep import load_runs
    res = load_runs(out_dir)
    for row in res.rows:
        if row.get("run_id") == run_id:
            inputs = {k: row[k] for k in res.input_keys if row.get(k) is not None}
            cfg, jit = scenario_config(inputs)
            return inputs, closed_loop(cfg, jit, controller_name(inputs)).simulate()
    raise ConfigError(f"run_id: expected the id of a run in {str(out_dir)!r}, found {run_id!r}")


# ====================================================================== the sweep study
def load_spec(path=None) -> SweepSpec:
    """Read a WMR sweep spec and check, before anything runs, that every run builds a scenario.

    Parameters
    ----------
    path : str or os.PathLike or None
        The TOML file with the keys :data:`SWEEP_KEYS`; None for the packaged default
        (:func:`default_spec_path`).

    Returns
    -------
    SweepSpec
        As read by :meth:`SweepSpec.from_toml`, each run's inputs checked by
        :func:`scenario_config`.

    Raises
    ------
    ConfigError
        Unreadable or malformed spec, unknown key, or a run whose inputs do not build a scenario
        (the message names the run and its inputs).
    """
    path = str(default_spec_path()) if path is None else path
    spec = SweepSpec.from_toml(path, allowed=SWEEP_KEYS)
    for item in spec.runs():
        try:
            scenario_config(item.inputs)
        except (WMRInputError, WMRTypeError) as exc:
            raise ConfigError(f"sweep spec {str(path)!r}: run {item.index} "
                              f"({', '.join(f'{k} = {v!r}' for k, v in item.inputs.items())}): "
                              f"{exc}") from None
    return spec


def sweep_run_function(build_cache=None):
    """The run function of the sweeps: :func:`run_closed_loop_batch`, with ``build_cache`` bound
    when one is given (a ``functools.partial``, named as the function in the tables; the build
    cache reaches the Dask workers pickled as its folder, so they keep their compiled loops and
    load the derived model there).

    Raises
    ------
    WMRTypeError
        ``build_cache`` is not a BuildCache, a ResultCache or None.
    """
    import functools

    from wmr_symbolic.core.cache import as_build_cache
    if build_cache is None:
        return run_closed_loop_batch
    return functools.partial(run_closed_loop_batch,
                             build_cache=as_build_cache(build_cache, "build_cache"))


def write_sweep_reports(*, out_dir, spec_path=None, scheduler: str = "local",
                        workers: int | None = None, quiet: bool = False, build_cache=None):
    """Run (or resume) a WMR sweep and write its tables and reports into ``out_dir``; ``wmr sweep``.

    Checks everything before writing: the spec (:func:`load_spec`), the scheduler / worker
    pair and that ``out_dir`` is writable.  Then runs :func:`run_closed_loop_batch` over the spec with
    :func:`~wmr_symbolic.engines.sweep.run_sweep` (``runs.csv``, ``runs.json``, ``parts/``;
    reusing ``out_dir`` skips finished runs) and writes ``sweep.md`` with its PNG plots
    (metrics :data:`REPORT_METRICS`, worst cases by ``cost_ratio_lqr``) and
    ``failure_regions.md`` / ``failure_map.png``
    (:func:`~wmr_symbolic.studies.robustness_report.write_failure_regions`).  Progress and a
    final summary line go to stderr unless ``quiet``.

    Parameters
    ----------
    out_dir : str or os.PathLike
        Output folder.
    spec_path : str or os.PathLike, optional
        TOML sweep specification (default: the packaged one).
    scheduler : str
        ``"local"`` (start a LocalCluster), ``"serial"`` (this process) or the address of a
        running Dask scheduler, e.g. ``"tcp://host:8786"``.
    workers : int, optional
        Workers of the LocalCluster (default: number of cores); only with ``"local"``.
    quiet : bool
        No progress output on stderr.
    build_cache : wmr_symbolic.core.cache.BuildCache or ResultCache, optional
        The runs (in this process or the workers) keep their compiled loops and load the
        derived model there (:func:`sweep_run_function`); the tables do not depend on it.

    Returns
    -------
    SweepResult
        The merged table.

    Raises
    ------
    ConfigError
        Bad spec, bad scheduler / worker pair or an unreachable scheduler (found before
        anything is written).
    """
    spec = load_spec(spec_path)
    check_scheduler(scheduler, workers)
    probe_writable(out_dir)
    out = Path(out_dir)
    if not quiet:
        where = {"local": f"a local Dask cluster ({workers or 'one worker per core'})",
                 "serial": "this process"}.get(scheduler, f"scheduler {scheduler}")
        sys.stderr.write(f"wmr sweep: {spec.n_runs} runs of sweep {spec.name!r} on {where}\n")
    # the nanny's "worker still alive after 4 s, killing" at cluster shutdown is benign
    with logger_level("distributed.nanny", logging.ERROR):
        res = run_sweep(spec, sweep_run_function(build_cache), out_dir=out,
                        scheduler=scheduler, n_workers=workers, quiet=quiet,
                        output_descriptions=OUTPUT_KEYS, command="wmr sweep", vectorized=True)
    metrics = [m for m in REPORT_METRICS if m in res.output_keys]
    files = write_report(res, out, metrics=metrics, worst_key="cost_ratio_lqr",
                         title=f"Sweep {spec.name}: robustness of the ADP + observer closed loop",
                         command="wmr sweep")
    files += write_failure_regions(res, out)
    c = res.counts
    if not quiet:
        rate = 100.0 * c["n_ok"] / c["n_runs"] if c["n_runs"] else math.nan
        sys.stderr.write(f"wmr sweep: {c['n_ok']}/{c['n_runs']} runs ok ({rate:.1f} %), "
                         f"{c['n_executed']} executed, {c['n_skipped']} resumed, "
                         f"status {c['status']}; wrote {out}/sweep.md and {len(files)} files\n")
    return res
