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
    :data:`SWEEP_KEYS` lists them with their meaning (the scenario, disturbance and model-error
    factors, the initial pose, absolute or relative to the reference, gains, Q/R factors, λ,
    horizon, torque bound and ``actuator``, the ``controller`` of :data:`CONTROLLERS`, ``jit``,
    and for the ablation ``observer`` (false: no estimate d̂, :data:`OBSERVER_OFF_GAIN`) and
    ``compensate_nominal``).  The runs of ``controller = "nmpc"`` are the compiled
    receding-horizon loop of :func:`wmr_symbolic.studies.sweep_nmpc.nmpc_rows` (rows of the
    same keys); the others are batched ADP/LQR loops.

User configurations (``wmr sweep --config``, ``wmr roa --config``)
    :func:`load_user_scenarios` loads scenario TOML files as ``wmr simulate --config`` does;
    bound to the run function (``sweep_run_function(configs=...)``), the ``scenario`` key names
    one of them instead of a built-in scenario, and the controller is the configuration's own,
    exactly as configured (``controller = "configured"``, the default there: every gain, the
    extrapolation, the observer), or ``"lqr"`` (LQR designed for the configuration's robot and
    reference).  The run function's name in the tables carries a hash of the configurations,
    so a folder made with other configurations is never resumed into.

Outcome
    The ``status`` of a row is :func:`wmr_symbolic.robot.outcome.run_outcome` of the closed
    loop's status and convergence time, the one definition of ``ok`` of every report
    (:data:`~wmr_symbolic.robot.outcome.OUTCOME_TEXT`); a stopped run's failure message is in
    ``error``.  A stopped run did not reach the end of its horizon, so its ``cost`` and
    ``cost_ratio_lqr`` are empty; the other metrics are over its valid part.

Reference cost ``j_lqr`` and ``cost_ratio_lqr``
    ``j_lqr = x0ᵀ P x0``, the LQR-predicted optimal cost of the problem linearised at x = 0,
    ω = 0 (:func:`~wmr_symbolic.robot.batch_inputs.lqr_reference`: no disturbance, nominal
    parameters; not a simulation); ``cost_ratio_lqr = cost / j_lqr`` compares the run's
    finite-horizon cost (with disturbances, model error and the nonlinearity) to it.

Compile once, caches
    What a run varies is an input of the batched loop (:mod:`wmr_symbolic.robot.batch`), so
    one compiled function serves every run with the same compile-time settings; ``q_scale``,
    ``r_scale``, ``lam`` and scenarios with another reference or controller cost one compile
    per worker (``jit = false``: CasADi's virtual machine, no C compiler on the workers).  Per
    worker process the model, the batched loops (:func:`batched_loop`), the loops of
    :func:`rerun` (:func:`closed_loop`) and the LQR reference are cached; a run's row does not
    depend on the other runs of its batch.
"""

from __future__ import annotations

import logging
import math
import sys
from dataclasses import replace
from functools import lru_cache
from numbers import Integral, Real
from pathlib import Path

import numpy as np

from wmr_symbolic.core.artifacts import inputs_hash, json_text, probe_writable, staged_output
from wmr_symbolic.core.checks import check_keys, check_real
from wmr_symbolic.core.errors import ConfigError, WMRInputError, WMRTypeError
from wmr_symbolic.core.process import logger_level
from wmr_symbolic.engines.sweep import check_scheduler, run_sweep
from wmr_symbolic.engines.sweep_report import write_report
from wmr_symbolic.engines.sweep_spec import SweepSpec
from wmr_symbolic.robot.batch_inputs import (  # noqa: F401 - part of this module's API
    UserScenario,
    configs_digest,
    load_user_scenarios,
    lqr_reference,
    relative_pose,
    terminal_cost,
)
from wmr_symbolic.robot.outcome import CONVERGENCE_RADIUS, OUTCOME_TEXT
from wmr_symbolic.studies.robustness_report import write_failure_regions
from wmr_symbolic.studies.sweep_controllers import (  # noqa: F401 - part of this module's API
    CONFIG_CONTROLLERS,
    CONFIGURED,
    CONTROLLERS,
    NMPC,
    OBSERVER_OFF_GAIN,
    Controller,
    controller_of,
)

__all__ = ["SWEEP_KEYS", "OUTPUT_KEYS", "DEFAULT_SCENARIO", "REPORT_METRICS", "CONTROLLERS",
           "Controller", "scenario_config", "controller_name", "closed_loop", "batched_loop",
           "lqr_reference", "run_closed_loop", "run_closed_loop_batch", "loop_key",
           "rerun",
           "default_spec_path", "load_spec", "write_sweep_reports",
           "sweep_run_function", "CONFIGURED", "UserScenario", "load_user_scenarios",
           "configs_digest", "REPORT_UNITS", "configured_scenario", "with_configs",
           "relative_pose", "OBSERVER_OFF_GAIN"]

#: Scenario used when a run does not name one.
DEFAULT_SCENARIO = "circle_disturbed"

#: Allowed sweep keys: name -> (type, description) (the ``allowed`` mapping of SweepSpec).
SWEEP_KEYS: dict = {
    "scenario": (str, "built-in scenario name (default circle_disturbed), or the name of a "
                      "user configuration (--config)"),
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
    "torque_bound": (float, "the actuator's bound on |tau_i| [N m] (see actuator)"),
    "actuator": (str, "what a torque beyond torque_bound does: 'saturate' (clipped, as the C "
                      "guard) or 'stop' (the run stops with status torque_bound); default the "
                      "scenario's"),
    "slip_frequency": (float, "angular frequency of the slip [rad/s] (replaces the scenario's)"),
    "tau_d_frequency": (float, "angular frequency of tau_d [rad/s] (replaces the scenario's)"),
    "controller": (str, "controller: one of CONTROLLERS (default paper); for a user "
                        "configuration 'configured' (its own, the default), 'lqr' or 'nmpc'"),
    "heading_error0": (float, "initial heading theta0 - theta_T(0) [rad] (pose from the reference)"),
    "lateral_offset0": (float, "initial offset of the tracked point left of the reference [m]"),
    "longitudinal_offset0": (float, "initial offset of the tracked point along the reference [m]"),
    "jit": (bool, "compile the closed loop with CasADi's JIT (default true)"),
    "observer": (bool, "false: no disturbance estimate (d_hat = 0 to 1e-9 N m, the observer gain, "
                       "also a sampled one, replaced by OBSERVER_OFF_GAIN); default true"),
    "compensate_nominal": (bool, "compensate d_nominal as well as d_hat (controller."
                                 "compensate_nominal; default the scenario's)"),
}

#: Output columns of :func:`run_closed_loop` and their meaning.
OUTPUT_KEYS: dict = {
    "sim_status": "status of the simulation itself: ok or the failure cause (torque_bound, "
                  "singular_kappa, non_finite_state); 'status' is its outcome "
                  "(wmr_symbolic.robot.outcome.run_outcome: adds not_converged)",
    "converged": f"whether |e_p| stayed below {CONVERGENCE_RADIUS:g} m from convergence_time to "
                 "t_end",
    "t_end": "last valid simulated time [s]",
    "convergence_time": f"first time after which |e_p| stays below {CONVERGENCE_RADIUS:g} m [s]; "
                        "empty if never",
    "final_error": "|e_p| at the last valid sample [m]",
    "rms_error_after_convergence": "RMS of |e_p| after convergence_time [m]; empty if never",
    "cost": "accumulated J = integral of x'Qx + u_r'R u_r over the run's horizon (the sweep's "
            "cost, without terminal cost); empty for a run that stopped before its horizon",
    "terminal_cost": "x(T)'P x(T) with the controller's error state x at the run's last valid "
                     "sample and P the terminal weight of J*'s problem (batch_inputs."
                     "terminal_cost); cost + terminal_cost is the functional of J* and of wmr "
                     "compare's J; empty for a run that stopped before its horizon",
    "peak_torque": "max |tau_i| over the run [N m]",
    "saturation_time": "time with a torque clipped at torque_bound (actuator saturate) [s]",
    "observer_error_rms": "RMS of |d_hat - d| over the run",
    "j_lqr": "x0' P x0: LQR-predicted optimal cost of the problem linearised at x = 0, omega = 0 "
             "(nominal parameters, no disturbance; not a simulation)",
    "cost_ratio_lqr": "cost / j_lqr (empty if j_lqr = 0 or the run stopped)",
}

#: Units of the report's axes (columns not listed are dimensionless, ``[-]``).
REPORT_UNITS: dict = {
    "convergence_time": "s", "final_error": "m", "rms_error_after_convergence": "m",
    "peak_torque": "N m", "saturation_time": "s", "observer_error_rms": "N m", "t_end": "s",
    "pose_x0": "m", "pose_y0": "m", "pose_theta0": "rad", "lam": "1/s", "observer_gain": "1/s",
    "t_final": "s", "torque_bound": "N m", "slip_frequency": "rad/s",
    "tau_d_frequency": "rad/s", "heading_error0": "rad", "lateral_offset0": "m",
    "longitudinal_offset0": "m",
}

#: Metrics described in the sweep report (in this order); the worst cases are ranked by cost ratio.
REPORT_METRICS = ("convergence_time", "cost_ratio_lqr", "cost", "final_error",
                  "rms_error_after_convergence", "peak_torque", "observer_error_rms", "j_lqr")

_SCALE_KEYS = ("slip_scale", "tau_d_scale")
_POSITIVE_KEYS = ("mass_scale", "inertia_scale", "q_scale", "r_scale", "lam", "alpha1",
                  "observer_gain", "t_final", "torque_bound", "slip_frequency", "tau_d_frequency")
_RELATIVE_POSE_KEYS = ("heading_error0", "lateral_offset0", "longitudinal_offset0")


def _config_table(configs) -> dict:
    """name -> ScenarioConfig of bound configurations (UserScenario or ScenarioConfig)."""
    return {c.name: (c.config if isinstance(c, UserScenario) else c) for c in configs or ()}


def default_spec_path():
    """Path of the packaged default sweep specification ``data/sweep_default.toml``."""
    from importlib.resources import files
    return files("wmr_symbolic").joinpath("data", "sweep_default.toml")


# ====================================================================== inputs -> config
def _number(inputs, key, **rules):
    return check_real(inputs[key], f"sweep key {key}", **rules)


def scenario_config(inputs: dict, *, configs=None):
    """The scenario of one sweep run (see the module docstring for the keys).

    Parameters
    ----------
    inputs : dict
        Sweep keys of :data:`SWEEP_KEYS` (all optional).
    configs : sequence of UserScenario or ScenarioConfig, optional
        User configurations: ``scenario`` then names one of them (and no built-in one).

    Returns
    -------
    (ScenarioConfig, bool)
        The configuration and the JIT flag.

    Raises
    ------
    ConfigError, ParameterError, WMRTypeError
        Unknown key, unknown scenario or a bad value (the message names the key).
    """
    if not isinstance(inputs, dict):
        raise WMRTypeError(f"inputs: expected a dict of sweep keys, found {type(inputs).__name__}")
    check_keys(inputs, SWEEP_KEYS, "sweep inputs")
    cfg = configured_scenario(inputs.get("scenario", DEFAULT_SCENARIO),
                              controller_name(inputs, configs=configs), configs=configs)
    for key in ("jit", "observer", "compensate_nominal"):
        if key in inputs and not isinstance(inputs[key], bool):
            raise WMRTypeError(f"sweep key {key}: expected true or false, found {inputs[key]!r}")
    jit = inputs.get("jit", True)
    for key in _SCALE_KEYS:
        if key in inputs:
            _number(inputs, key, nonnegative=True)
    for key in _POSITIVE_KEYS:
        if key in inputs:
            _number(inputs, key, positive=True)
    for key in _RELATIVE_POSE_KEYS:
        if key in inputs:
            _number(inputs, key)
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
    if not inputs.get("observer", True):
        ctrl_changes["observer_gain"] = OBSERVER_OFF_GAIN
    if "compensate_nominal" in inputs:
        ctrl_changes["compensate_nominal"] = inputs["compensate_nominal"]
    if "actuator" in inputs:        # checked by ControllerSettings (the one list of actuators)
        ctrl_changes["actuator"] = inputs["actuator"]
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


def configured_scenario(scenario: str, controller: str, *, configs=None):
    """The scenario ``scenario`` (built-in, or one of ``configs``) set up for ``controller``.

    Raises
    ------
    ConfigError
        An unknown scenario name (with ``configs``, only their names are known).
    """
    from wmr_symbolic.robot.scenarios import BUILTIN
    table = _config_table(configs) if configs else BUILTIN
    if scenario not in table:
        what = "the configurations" if configs else "the built-in scenarios"
        raise ConfigError(f"sweep key scenario: expected one of {what} {', '.join(table)}, "
                          f"found {scenario!r}")
    return controller_of(controller).configure(table[scenario])


def controller_name(inputs: dict, *, configs=None) -> str:
    """The ``controller`` sweep key of ``inputs``, checked: one of :data:`CONTROLLERS`
    (default ``paper``), or with user ``configs`` ``configured`` (the default) or ``lqr``."""
    allowed = CONFIG_CONTROLLERS if configs else CONTROLLERS
    name = inputs.get("controller", CONFIGURED if configs else "paper")
    if name not in allowed:
        why = (" (a user configuration runs its own controller, 'configured', 'lqr' or 'nmpc')"
               if configs else "")
        raise ConfigError(f"sweep key controller: expected one of {', '.join(allowed)}{why}, "
                          f"found {name!r}")
    return name


def loop_key(cfg, controller: str, jit: bool) -> tuple:
    """``(controller, key, jit)``: the compiled loop a run of ``cfg`` needs, by which (and the
    horizon) :func:`run_closed_loop_batch` groups its runs.  ``key`` is the batched loop's
    :func:`~wmr_symbolic.robot.batch.compile_key` (any horizon), or for the NMPC
    :func:`~wmr_symbolic.studies.bench_nmpc.nmpc_compile_key` (the horizon in it)."""
    from wmr_symbolic.robot.batch import compile_key
    if controller == NMPC:
        from wmr_symbolic.studies.bench_nmpc import nmpc_compile_key
        return (controller, nmpc_compile_key(cfg), jit)
    return (controller, compile_key(cfg), jit)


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
        Name in :data:`CONTROLLERS` or ``configured`` (``cfg`` already configured for it).

    Returns
    -------
    WMRClosedLoop
    """
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    return WMRClosedLoop(cfg, jit=jit, policy=controller_of(controller).policy(cfg))


@lru_cache(maxsize=32)   # every loop of a wmr roa study stays built in each worker
def batched_loop(key, controller: str = "paper", jit: bool = True, build_cache=None):
    """The :class:`~wmr_symbolic.robot.batch.BatchedClosedLoop` of a compile key (cached).

    Parameters
    ----------
    key : ScenarioConfig
        :func:`~wmr_symbolic.robot.batch.compile_key` of the runs' configuration (already
        configured for ``controller``).
    controller : str
        Name in :data:`CONTROLLERS` or ``configured`` (its fixed policy, if any, is
        compile-time).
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
    return BatchedClosedLoop(key, policy=controller_of(controller).policy(key), jit=jit,
                             build_cache=build_cache)


# ====================================================================== run function
def _finite_or_none(v):
    if v is None or isinstance(v, bool):
        return v
    if isinstance(v, (Integral, Real)):
        x = float(v)
        return x if math.isfinite(x) else None
    return v


def run_closed_loop_batch(inputs_list: list, *, build_cache=None, configs=None) -> list:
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
    configs : sequence of UserScenario, optional
        User configurations the ``scenario`` key names (bound by :func:`sweep_run_function`).

    Returns
    -------
    list of dict
        Per run: ``status`` (its :func:`~wmr_symbolic.robot.outcome.run_outcome`), ``error``
        (message or None) and the outputs of :data:`OUTPUT_KEYS`.  A failing simulation is a
        returned row, not an exception.

    Raises
    ------
    ConfigError, ParameterError, WMRTypeError
        Bad inputs of any run (the sweep engine then retries run by run, so only the bad runs
        become rows with status ``error``).
    """
    from wmr_symbolic.core.cache import as_build_cache
    build_cache = as_build_cache(build_cache, "build_cache")
    if not isinstance(inputs_list, (list, tuple)):
        raise WMRTypeError(f"inputs_list: expected a list of dicts, found "
                           f"{type(inputs_list).__name__}")
    setups = []
    for inputs in inputs_list:
        cfg, jit = scenario_config(inputs, configs=configs)
        setups.append((cfg, jit, controller_name(inputs, configs=configs)))
    groups: dict = {}
    for i, (cfg, jit, ctrl) in enumerate(setups):
        groups.setdefault((*loop_key(cfg, ctrl, jit), cfg.t_final), []).append(i)
    rows: list = [None] * len(setups)
    for (ctrl, key, jit, t_final), idx in groups.items():
        cfgs = [setups[i][0] for i in idx]
        if ctrl == NMPC:        # the compiled receding-horizon loop, rows of the same keys
            from wmr_symbolic.studies.sweep_nmpc import nmpc_rows
            for i, row in zip(idx, nmpc_rows(cfgs, compile=jit, build_cache=build_cache)):
                rows[i] = row
            continue
        res = batched_loop(key, ctrl, jit, build_cache).simulate(configs=cfgs, t_final=t_final)
        status = res.sweep_status()
        P = lqr_reference(cfgs[0])           # Q, R and the nominal parameters are compile-time
        for j, i in enumerate(idx):
            m = {k: float(v[j]) for k, v in res.metrics.items()}
            x0 = res.x0[j]
            j_lqr = float(x0 @ P @ x0)
            # a stopped run did not reach its horizon: its cost is not the run's cost
            cost = _finite_or_none(m["running_cost"]) if str(res.status[j]) == "ok" else None
            term = terminal_cost(cfgs[j], res.x_final[j]) if cost is not None else None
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
                "terminal_cost": term,
                "peak_torque": m["peak_torque"],
                "saturation_time": m["saturation_time"],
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


def rerun(out_dir, run_id: str, *, configs=None):
    """Rerun one run of a finished sweep by its ``run_id``, with its full trajectory.

    Parameters
    ----------
    out_dir : str or os.PathLike
        The sweep's output folder (``runs.csv`` / ``runs.json``).
    run_id : str
        The run's id (column ``run_id``; the worst-case tables list them).
    configs : sequence of UserScenario, optional
        The configurations the sweep ran on (the same files: checked by their hash).

    Returns
    -------
    (dict, SimulationResult)
        The run's inputs and its simulation by
        :class:`~wmr_symbolic.robot.closedloop.WMRClosedLoop` (plots, save; its metrics equal
        the row's to rounding, see ``tests/test_batch.py``); of an NMPC run, the compiled
        NMPC loop of its row again and its trajectory at every RK4 step
        (:func:`~wmr_symbolic.studies.sweep_nmpc.nmpc_trajectory_of`; ``tests/test_roa.py``
        says which metrics equal the row's).

    Raises
    ------
    ConfigError
        No finished sweep in ``out_dir``, no run with that id, or configurations other than
        the sweep's.
    """
    import json

    from wmr_symbolic.engines.sweep import load_runs
    res = load_runs(out_dir)
    made_with = json.loads((Path(out_dir) / "runs.json").read_text(encoding="utf-8"))["run_fn"]
    given = f"[configs={configs_digest(configs)}]" if configs else None
    with_configs = made_with.endswith("]")
    if (given is None and with_configs) or (given is not None and not made_with.endswith(given)):
        raise ConfigError(f"configurations: expected those of the sweep in {str(out_dir)!r} "
                          f"(run function {made_with!r}), found "
                          + (f"other ones ({given})" if configs else "none (pass --config)"))
    for row in res.rows:
        if row.get("run_id") == run_id:
            inputs = {k: row[k] for k in res.input_keys if row.get(k) is not None}
            cfg, jit = scenario_config(inputs, configs=configs)
            ctrl = controller_name(inputs, configs=configs)
            if ctrl == NMPC:      # the compiled loop of the row, then its trajectory
                from wmr_symbolic.studies.sweep_nmpc import nmpc_trajectory_of
                return inputs, nmpc_trajectory_of(cfg, compile=jit)
            return inputs, closed_loop(cfg, jit, ctrl).simulate()
    raise ConfigError(f"run_id: expected the id of a run in {str(out_dir)!r}, found {run_id!r}")


# ====================================================================== the sweep study
def load_spec(path=None, *, configs=None) -> SweepSpec:
    """Read a WMR sweep spec and check, before anything runs, that every run builds a scenario.

    Parameters
    ----------
    path : str or os.PathLike or None
        The TOML file with the keys :data:`SWEEP_KEYS`; None for the packaged default
        (:func:`default_spec_path`).
    configs : sequence of UserScenario, optional
        User configurations: they replace the spec's ``scenario`` values (a grid over their
        names, the slowest axis; a fixed key for one), see :func:`with_configs`.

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
    if configs:
        spec = with_configs(spec, configs)[0]
    for item in spec.runs():
        try:
            scenario_config(item.inputs, configs=configs)
        except (WMRInputError, WMRTypeError) as exc:
            raise ConfigError(f"sweep spec {str(path)!r}: run {item.index} "
                              f"({', '.join(f'{k} = {v!r}' for k, v in item.inputs.items())}): "
                              f"{exc}") from None
    return spec


def with_configs(spec: SweepSpec, configs) -> tuple:
    """``(spec, replaced)``: ``spec`` with its ``scenario`` values replaced by the names of
    ``configs`` (:meth:`SweepSpec.with_values`) and the values it replaced."""
    return spec.with_values("scenario", [c.name for c in configs], allowed=SWEEP_KEYS,
                            source=f"sweep spec {spec.name!r} with --config")


def sweep_run_function(build_cache=None, *, configs=None):
    """The run function of the sweeps: :func:`run_closed_loop_batch`, with ``build_cache`` and
    ``configs`` bound when given (a ``functools.partial``, named as the function in the tables,
    followed by ``[configs=<hash>]`` with configurations; the build cache reaches the Dask
    workers pickled as its folder, so they keep their compiled loops and load the derived model
    there).

    Raises
    ------
    WMRTypeError
        ``build_cache`` is not a BuildCache, a ResultCache or None, or ``configs`` is not a
        sequence of UserScenario.
    """
    import functools

    from wmr_symbolic.core.cache import as_build_cache
    if configs is not None and (not isinstance(configs, (list, tuple)) or not all(
            isinstance(c, UserScenario) for c in configs)):
        raise WMRTypeError(f"configs: expected a sequence of UserScenario, found {configs!r}")
    if build_cache is None and not configs:
        return run_closed_loop_batch
    bound = {} if build_cache is None else {
        "build_cache": as_build_cache(build_cache, "build_cache")}
    if configs:
        bound["configs"] = tuple(configs)
    fn = functools.partial(run_closed_loop_batch, **bound)
    if configs:
        fn.sweep_identity = f"configs={configs_digest(configs)}"
    return fn


def _configs_note(configs, replaced) -> str:
    shown = ", ".join(f"`{c.name}` (`{c.file}`)" for c in configs)
    was = (f" instead of the spec's scenario values {', '.join(map(str, replaced))}" if replaced
           else " instead of the default scenario")
    return (f"Base scenarios: the user configurations {shown}{was}.  Each runs with its own "
            "controller exactly as configured (`configured`: every gain, the extrapolation, the "
            "observer) unless the spec sets `controller = \"lqr\"`; the sweep keys change only "
            "what they name.  The effective settings of each configuration are in "
            "`configs.json`.")


def write_sweep_reports(*, out_dir, spec_path=None, scheduler: str = "local",
                        workers: int | None = None, quiet: bool = False, build_cache=None,
                        configs=None):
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
    configs : sequence of str or os.PathLike, optional
        Scenario TOML files (``wmr sweep --config``): the sweep's base scenarios
        (:func:`load_spec`); their effective settings go to ``configs.json``.

    Returns
    -------
    SweepResult
        The merged table.

    Raises
    ------
    ConfigError
        Bad spec or configuration, bad scheduler / worker pair or an unreachable scheduler
        (found before anything is written).
    """
    users = load_user_scenarios(configs) if configs is not None else ()
    spec = load_spec(spec_path, configs=users)
    replaced = []
    if users:
        path = str(default_spec_path()) if spec_path is None else spec_path
        replaced = with_configs(SweepSpec.from_toml(path, allowed=SWEEP_KEYS), users)[1]
    check_scheduler(scheduler, workers)
    probe_writable(out_dir)
    out = Path(out_dir)
    if not quiet:
        where = {"local": f"a local Dask cluster ({workers or 'one worker per core'})",
                 "serial": "this process"}.get(scheduler, f"scheduler {scheduler}")
        sys.stderr.write(f"wmr sweep: {spec.n_runs} runs of sweep {spec.name!r} on {where}\n")
    # the nanny's "worker still alive after 4 s, killing" at cluster shutdown is benign
    with logger_level("distributed.nanny", logging.ERROR):
        res = run_sweep(spec, sweep_run_function(build_cache, configs=users or None), out_dir=out,
                        scheduler=scheduler, n_workers=workers, quiet=quiet,
                        output_descriptions=OUTPUT_KEYS, command="wmr sweep", vectorized=True)
    metrics = [m for m in REPORT_METRICS if m in res.output_keys]
    notes = [f"Outcome: {OUTCOME_TEXT}."] + ([_configs_note(users, replaced)] if users else [])
    files = write_report(res, out, metrics=metrics, worst_key="cost_ratio_lqr",
                         title=f"Sweep {spec.name}: robustness of the ADP + observer closed loop",
                         command="wmr sweep", notes=notes, units=REPORT_UNITS)
    files += write_failure_regions(res, out, units=REPORT_UNITS)
    if users:
        with staged_output(out) as stage:
            records = [u.record() for u in users]
            stage.write_text("configs.json", json_text({
                "_generated_by": "wmr sweep", "_inputs_sha256": inputs_hash(records),
                "_keys": {"configs": "per --config file: name, file, sha256 (of the effective "
                                     "settings), settings (ScenarioConfig.to_dict())"},
                "configs": records}))
        files.append(out / "configs.json")
    c = res.counts
    if not quiet:
        rate = 100.0 * c["n_ok"] / c["n_runs"] if c["n_runs"] else math.nan
        sys.stderr.write(f"wmr sweep: {c['n_ok']}/{c['n_runs']} runs ok ({rate:.1f} %), "
                         f"{c['n_executed']} executed, {c['n_skipped']} resumed, "
                         f"status {c['status']}; wrote {out}/sweep.md and {len(files)} files\n")
    return res
