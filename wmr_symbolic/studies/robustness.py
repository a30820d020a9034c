"""Robustness and tuning sweeps of the WMR closed loop on Dask (issue 6).

:func:`run_closed_loop` is the run function that :func:`wmr_symbolic.engines.sweep.run_sweep` calls once
per run (serially or on Dask workers): it maps the sweep keys of :data:`SWEEP_KEYS` onto a
:class:`~wmr_symbolic.robot.scenarios.ScenarioConfig`, simulates it with
:class:`~wmr_symbolic.robot.closedloop.WMRClosedLoop` and returns the status and scalar metrics of
:data:`OUTPUT_KEYS`.  :func:`write_sweep_reports` (what ``wmr sweep`` does) reads and checks a
TOML sweep specification (:func:`load_spec`, default: ``wmr_symbolic/data/sweep_default.toml``),
runs it and writes the sweep report (:func:`wmr_symbolic.engines.sweep_report.write_report`) and
the failure regions (:mod:`wmr_symbolic.studies.robustness_report`).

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
    ``jit``             compile the closed loop with CasADi's JIT (default ``false``, see below).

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

JIT or virtual machine
    Every sweep run has its own plant (model error, slip, disturbance and reference are
    constants baked into the CasADi step function), so a compiled loop is almost never reused:
    the JIT compile (~0.5 s) is paid per run.  Measured on the 2-core development machine with
    distinct configs (other jobs were sharing the machine, so the numbers are noisy): per run
    (build + simulate + metrics) JIT 0.43 s vs VM 0.25 s for 10 s runs, 0.92 s vs 0.76 s for
    20 s runs, and about equal (1.8 s each, heavily loaded machine) for 30 s runs — the compile
    eats what the JIT saves in the time loop, and both pay the same post-processing (metrics).
    Sweeps therefore default to ``jit = false`` (also: no C compiler needed on the workers, no
    compiler processes competing with them); set ``jit = true`` in ``[fixed]`` for horizons
    well beyond 30 s, where the JIT pays.  :func:`bench_sweep` measures both.

Caches
    Per worker process: the symbolic model (:func:`~wmr_symbolic.robot.model.build_model`, ~8 s
    once), the closed loops of the last few configurations (:func:`closed_loop`, keyed by the
    frozen config and the JIT flag) and the LQR reference (:func:`lqr_reference`).  Runs
    share no other state.
"""

from __future__ import annotations

import logging
import math
import shutil
import sys
import time
from dataclasses import replace
from functools import lru_cache
from numbers import Integral, Real
from pathlib import Path

import numpy as np

from wmr_symbolic.core.artifacts import probe_writable
from wmr_symbolic.core.checks import check_real
from wmr_symbolic.core.errors import ConfigError, WMRTypeError
from wmr_symbolic.engines.sweep import benchmark_scaling, run_sweep
from wmr_symbolic.engines.sweep_report import write_report
from wmr_symbolic.engines.sweep_spec import SweepSpec
from wmr_symbolic.studies.robustness_report import write_failure_regions

__all__ = ["SWEEP_KEYS", "OUTPUT_KEYS", "DEFAULT_SCENARIO", "REPORT_METRICS", "scenario_config",
           "closed_loop", "lqr_reference", "run_closed_loop", "bench_sweep", "default_spec_path",
           "load_spec", "write_sweep_reports"]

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
    "jit": (bool, "compile the closed loop with CasADi's JIT (default false)"),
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
                  "observer_gain", "t_final", "torque_bound")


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
    unknown = sorted(set(inputs) - set(SWEEP_KEYS))
    if unknown:
        raise ConfigError(f"sweep inputs: unknown key(s) {', '.join(map(repr, unknown))}; expected "
                          f"some of {', '.join(SWEEP_KEYS)}")
    name = inputs.get("scenario", DEFAULT_SCENARIO)
    if name not in BUILTIN:
        raise ConfigError(f"sweep key scenario: expected one of {', '.join(BUILTIN)}, "
                          f"found {name!r}")
    jit = inputs.get("jit", False)
    if not isinstance(jit, bool):
        raise WMRTypeError(f"sweep key jit: expected true or false, found {jit!r}")
    for key in _SCALE_KEYS:
        if key in inputs:
            _number(inputs, key, nonnegative=True)
    for key in _POSITIVE_KEYS:
        if key in inputs:
            _number(inputs, key, positive=True)
    cfg = BUILTIN[name]
    get = inputs.get

    dist = cfg.disturbance
    s_slip, s_tau = float(get("slip_scale", 1.0)), float(get("tau_d_scale", 1.0))
    dist = replace(dist, slip_long=tuple(s_slip * v for v in dist.slip_long),
                   slip_lat=s_slip * dist.slip_lat, tau_d=tuple(s_tau * v for v in dist.tau_d))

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
    pose0 = tuple(float(v) for v in np.asarray(cfg.pose0) + offset)
    changes = dict(disturbance=dist, controller=ctrl, params=params,
                   plant_scale=tuple(scale.items()), pose0=pose0)
    if "t_final" in inputs:
        changes["t_final"] = float(inputs["t_final"])
    return replace(cfg, **changes), jit


# ====================================================================== per-process caches
@lru_cache(maxsize=4)
def closed_loop(cfg, jit: bool = False):
    """The :class:`~wmr_symbolic.robot.closedloop.WMRClosedLoop` of ``cfg`` (cached per process).

    Parameters
    ----------
    cfg : ScenarioConfig
        A frozen (hashable) configuration.
    jit : bool
        JIT-compile the step function.

    Returns
    -------
    WMRClosedLoop
    """
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    return WMRClosedLoop(cfg, jit=jit)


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


def run_closed_loop(inputs: dict) -> dict:
    """Simulate one sweep run; the run function of ``wmr sweep``.

    Top-level and picklable, so Dask workers import it; the model and the closed loops are
    cached per worker process (see the module docstring).

    Parameters
    ----------
    inputs : dict
        Sweep keys of :data:`SWEEP_KEYS` (all optional).

    Returns
    -------
    dict
        ``status`` (``ok``, ``not_converged`` or the failure cause), ``error`` (message or
        None) and the outputs of :data:`OUTPUT_KEYS`.  A failing simulation is a returned row,
        not an exception.

    Raises
    ------
    ConfigError, ParameterError, WMRTypeError
        Bad inputs (the sweep engine turns them into rows with status ``error``).
    """
    cfg, jit = scenario_config(inputs)
    res = closed_loop(cfg, jit).simulate()
    m = res.metrics
    x0 = np.asarray(res.x[0], dtype=float)
    j_lqr = float(x0 @ lqr_reference(cfg) @ x0)
    cost = _finite_or_none(m.get("cost"))
    converged = m.get("convergence_time") is not None
    status, error = res.status, m.get("failure")
    if status == "ok" and not converged:
        status = "not_converged"
        error = (f"|e_p| = {m['final_error']:.3g} m at t = {m['t_end']:g} s: did not settle below "
                 f"0.02 m")
    out = {
        "status": status,
        "error": error,
        "sim_status": res.status,
        "converged": converged,
        "t_end": m.get("t_end"),
        "convergence_time": m.get("convergence_time"),
        "final_error": m.get("final_error"),
        "rms_error_after_convergence": m.get("rms_error_after_convergence"),
        "cost": cost,
        "peak_torque": m.get("peak_torque"),
        "observer_error_rms": m.get("observer_error_rms"),
        "j_lqr": j_lqr,
        "cost_ratio_lqr": (cost / j_lqr) if (cost is not None and j_lqr > 0) else None,
    }
    # no wall-clock time in the rows: the table is deterministic (throughput: `wmr bench`)
    return {k: _finite_or_none(v) for k, v in out.items()}


# ====================================================================== benchmark
def _bench_inputs(n_runs: int, t_final: float, jit: bool) -> list[dict]:
    """Distinct configurations (like a real sweep: no cache hits)."""
    return [{"scenario": "circle_disturbed", "mass_scale": 0.8 + 0.4 * i / max(n_runs - 1, 1),
             "t_final": float(t_final), "jit": jit} for i in range(n_runs)]


def bench_sweep(*, n_runs: int = 8, t_final: float = 10.0, workers=(1, 2)) -> dict:
    """Sweep throughput on LocalClusters of 1 and 2 workers, and JIT vs VM per run.

    Uses :func:`wmr_symbolic.engines.sweep.benchmark_scaling` with ``n_runs`` distinct configurations
    (``circle_disturbed``, mass model error from 0.8 to 1.2, ``t_final`` seconds each, VM), after
    one warm-up run per worker (model build excluded).  Then times two distinct runs serially in
    this process with ``jit`` true and false.

    Parameters
    ----------
    n_runs : int
        Timed runs per worker count.
    t_final : float
        Simulated seconds per run.
    workers : sequence of int
        Worker counts.

    Returns
    -------
    dict
        ``workers``, ``runs_per_s``, ``speedup``, ``efficiency`` (speedup / worker ratio),
        ``n_runs``, ``n_failed``, ``n_cores``, ``t_final``, and ``per_run_s`` with the serial
        ``jit`` and ``vm`` seconds per run (build + simulate + metrics).
    """
    if isinstance(n_runs, bool) or not isinstance(n_runs, Integral) or n_runs < 1:
        raise ConfigError(f"n_runs: expected an integer >= 1, found {n_runs!r}")
    t_final = check_real(t_final, "t_final", positive=True)
    out = benchmark_scaling(run_closed_loop, _bench_inputs(n_runs, t_final, False), workers=workers)
    out["t_final"] = t_final
    per_run = {}
    run_closed_loop(_bench_inputs(1, t_final, False)[0])   # model build outside the timing
    for label, jit in (("jit", True), ("vm", False)):
        items = [dict(x, mass_scale=x["mass_scale"] + 0.01 * (1 + jit))
                 for x in _bench_inputs(2, t_final, jit)]
        t0 = time.perf_counter()
        for x in items:
            run_closed_loop(x)
        per_run[label] = (time.perf_counter() - t0) / len(items)
    out["per_run_s"] = per_run
    return out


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
        except (ValueError, TypeError) as exc:
            raise ConfigError(f"sweep spec {str(path)!r}: run {item.index} "
                              f"({', '.join(f'{k} = {v!r}' for k, v in item.inputs.items())}): "
                              f"{exc}") from None
    return spec


def _check_scheduler(scheduler, workers):
    """Check the ``--scheduler`` / ``--workers`` pair of ``wmr sweep`` (ConfigError otherwise)."""
    if not scheduler:
        raise ConfigError("--scheduler: expected 'local', 'serial' or an address, found ''")
    if workers is not None:
        if workers < 1:
            raise ConfigError(f"--workers: expected an integer >= 1, found {workers}")
        if scheduler != "local":
            raise ConfigError(f"--workers: only valid with --scheduler local, found --scheduler "
                              f"{scheduler!r}")


def write_sweep_reports(*, out_dir, spec_path=None, scheduler: str = "local",
                        workers: int | None = None, quiet: bool = False):
    """Run (or resume) a WMR sweep and write its tables and reports into ``out_dir``; ``wmr sweep``.

    Checks everything before writing: the spec (:func:`load_spec`), the scheduler / worker
    pair and that ``out_dir`` is writable.  Then runs :func:`run_closed_loop` over the spec with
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

    Returns
    -------
    SweepResult
        The merged table.

    Raises
    ------
    ConfigError
        Bad spec, bad scheduler / worker pair or an unreachable scheduler (then the output
        folder is removed again if this call created it and it holds no finished runs).
    """
    spec = load_spec(spec_path)
    _check_scheduler(scheduler, workers)
    probe_writable(out_dir)
    out = Path(out_dir)
    existed = out.exists()
    if not quiet:
        where = {"local": f"a local Dask cluster ({workers or 'one worker per core'})",
                 "serial": "this process"}.get(scheduler, f"scheduler {scheduler}")
        sys.stderr.write(f"wmr sweep: {spec.n_runs} runs of sweep {spec.name!r} on {where}\n")
    # the nanny's "worker still alive after 4 s, killing" at cluster shutdown is benign
    logging.getLogger("distributed.nanny").setLevel(logging.ERROR)
    try:
        res = run_sweep(spec, run_closed_loop, out_dir=out, scheduler=scheduler,
                        n_workers=workers, progress=not quiet,
                        output_descriptions=OUTPUT_KEYS, command="wmr sweep")
    except ConfigError:
        # e.g. an unreachable scheduler: remove the folder this call created if it holds no runs
        if not existed and out.is_dir() and not list((out / "parts").glob("part-*.json")):
            shutil.rmtree(out, ignore_errors=True)
        raise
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
