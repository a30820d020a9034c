"""The NMPC in the sweeps: sweep runs of the compiled real-time iteration, as rows.

:func:`nmpc_rows` takes the run descriptions of the batched ADP/LQR runs -- the configurations
that :func:`~wmr_symbolic.studies.robustness.scenario_config` makes of the sweep keys, whose run
inputs (:func:`~wmr_symbolic.robot.batch_inputs.run_inputs`) are pose, wheel speeds,
``d_hat(0)``, plant parameters, disturbance, observer gain and torque bound -- and runs each
with the receding-horizon NMPC of the comparison (real-time iteration,
``CompareSettings().rhc``: 10 Hz, 2 s horizon, LQR tail) as one compiled closed loop per
scenario (:func:`~wmr_symbolic.studies.bench_nmpc.compiled_rhc_loop`: the run inputs are inputs
of it, so a Monte Carlo design compiles one loop per scenario, cached per worker process by
:func:`nmpc_loop`).  It returns the rows of
:func:`~wmr_symbolic.studies.robustness.run_closed_loop_batch`: the same keys
(:data:`~wmr_symbolic.studies.robustness.OUTPUT_KEYS`, and ``saturation_time``), the same
``status`` (:func:`~wmr_symbolic.robot.outcome.run_outcome`) and ``sim_status`` values where
the causes are shared (``ok``, ``non_finite_state``, ``torque_bound`` with the ``"stop"``
actuator) and the NMPC's own ``solver_failed`` (the RTI sample failed: its QP data or step were
not finite, its step reached the artificial bound, or a bound of the OCP became active, which
the compiled Riccati step does not handle; see :mod:`wmr_symbolic.engines.rti_compiled`).

The NMPC's settings of a scenario (:func:`nmpc_configure`): the prediction model is system
(9), the plant with its nominal part ``d_nominal`` compensated, so the NMPC runs with
``compensate_nominal = true`` (as ``wmr compare`` scores it) unless the run sets the sweep key
``compensate_nominal`` (the ablation).  Its critic settings are not used.

How the rows differ from the batched loop's (same meaning, other sampling)
    ``convergence_time``, ``final_error`` and ``rms_error_after_convergence`` are of |e_p| at
    the NMPC's samples (every ``interval``, 0.1 s), as ``wmr compare`` reports the NMPC, not at
    every ``dt``; ``peak_torque`` and ``saturation_time`` are over every RK4 step of the plant,
    as the batched loop's; ``observer_error_rms`` is empty (the loop does not evaluate the true
    disturbance); ``cost`` is the running cost (no terminal cost, as the sweeps' ``cost``) and
    ``terminal_cost`` x(T)ᵀPx(T) at its last sample (as ``rhc_closed_loop`` scores it).

Adding the NMPC as a controller of the sweeps (one entry each, for whoever owns those modules)
    In :mod:`wmr_symbolic.studies.sweep_controllers`: ``CONTROLLERS["nmpc"] =
    Controller(description=NMPC_DESCRIPTION, configure=nmpc_configure)`` (imported lazily, as
    ``_lqr_policy`` imports its design; the sweep keys, ``compensate_nominal`` too, are then
    applied after it by ``scenario_config``).  In
    :func:`~wmr_symbolic.studies.robustness.run_closed_loop_batch`: for the group of a
    ``controller`` ``"nmpc"``, ``nmpc_rows(cfgs, compile=jit, build_cache=build_cache)``
    instead of the batched loop (its rows have the same keys).  This module does not import
    ``robustness``, so that it can import this one.
"""

from __future__ import annotations

import math
from dataclasses import replace
from functools import lru_cache

import numpy as np

from wmr_symbolic.core.errors import WMRTypeError
from wmr_symbolic.robot.batch_inputs import lqr_reference, terminal_cost
from wmr_symbolic.robot.outcome import CONVERGENCE_RADIUS
from wmr_symbolic.robot.scenarios import ScenarioConfig
from wmr_symbolic.studies.bench_nmpc import CompiledRHC, compiled_rhc_loop, nmpc_compile_key
from wmr_symbolic.studies.compare_settings import CompareSettings

__all__ = ["NMPC", "NMPC_DESCRIPTION", "NMPC_WIDTH", "NMPC_OUTPUT_KEYS", "nmpc_configure",
           "nmpc_loop", "nmpc_row", "nmpc_rows", "nmpc_trajectory_of"]

#: The ``controller`` sweep key of the NMPC.
NMPC = "nmpc"
#: One line for the reports.
NMPC_DESCRIPTION = ("NMPC, real-time iteration (one Gauss-Newton QP per 0.1 s sample, 2 s "
                    "horizon, LQR tail) on the nominal model (9), observer (22) and "
                    "compensation (21) as the ADP")
#: Runs per call of the compiled loop (a last call is padded; the columns are independent).
NMPC_WIDTH = 4

#: The output columns of a row beyond :data:`~wmr_symbolic.studies.robustness.OUTPUT_KEYS`.
NMPC_OUTPUT_KEYS: dict = {
    "saturation_time": "time with max |tau_i| at the torque bound [s] (RK4 steps that start "
                       "saturated, over the run's valid part)",
}


def nmpc_configure(cfg: ScenarioConfig) -> ScenarioConfig:
    """The scenario ``cfg`` as the NMPC runs it: ``compensate_nominal = true`` (its prediction
    model is system (9)); every other setting as given."""
    if not isinstance(cfg, ScenarioConfig):
        raise WMRTypeError(f"cfg: expected ScenarioConfig, found {type(cfg).__name__}")
    return replace(cfg, controller=replace(cfg.controller, compensate_nominal=True))


@lru_cache(maxsize=32)   # every loop of a wmr roa study stays built in each worker
def nmpc_loop(key: ScenarioConfig, compile: bool, build_cache, settings: CompareSettings
              ) -> CompiledRHC:
    """The compiled NMPC loop of an :func:`~wmr_symbolic.studies.bench_nmpc.nmpc_compile_key`
    (cached per process; :data:`NMPC_WIDTH` runs per call).

    Parameters
    ----------
    key : ScenarioConfig
        ``nmpc_compile_key`` of the runs' configurations (as the NMPC runs them,
        :func:`nmpc_configure`).
    compile : bool
        Compile the loop to C (the ``jit`` sweep key).
    build_cache : BuildCache, optional
        Where the compiled loop is kept (hashable).
    settings : CompareSettings
        The receding horizon (``settings.rhc``, mode ``"rti"``) and its interval.
    """
    from wmr_symbolic.studies.benchmark_problem import benchmark_model, lqr_design
    return compiled_rhc_loop(cfg=key, bm=benchmark_model(key), design=lqr_design(key),
                             settings=settings, width=NMPC_WIDTH, scored=False,
                             build_cache=build_cache, compile=compile)


def _finite_or_none(v):
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def nmpc_row(run, *, cfg: ScenarioConfig) -> dict:
    """The sweep row of one :class:`~wmr_symbolic.robot.nmpc_loop.NMPCRun` of ``cfg``.

    Keys: ``status``, ``error`` and those of
    :data:`~wmr_symbolic.studies.robustness.OUTPUT_KEYS` and :data:`NMPC_OUTPUT_KEYS` (see the
    module docstring for what differs from the batched loop's rows).
    """
    err = np.hypot(run.x[:, 0], run.x[:, 1])
    tc = run.convergence_time
    rms = None
    if tc is not None:
        after = err[run.t >= tc - 1e-9 * max(1.0, tc)]
        rms = float(np.sqrt(np.mean(after ** 2)))
    finished = run.status == "ok"
    cost = run.running_cost if finished else None
    P = lqr_reference(cfg)
    x0 = run.x[0]
    j_lqr = float(x0 @ P @ x0)
    if not finished:
        error = f"{run.status}: {run.failure}"
    elif tc is None:
        error = (f"|e_p| = {run.final_error:.3g} m at t = {run.t_end:g} s: did not settle "
                 f"below {CONVERGENCE_RADIUS:g} m")
    else:
        error = None
    row = {
        "status": run.outcome,
        "error": error,
        "sim_status": run.status,
        "converged": tc is not None,
        "t_end": run.t_end,
        "convergence_time": tc,
        "final_error": run.final_error,
        "rms_error_after_convergence": rms,
        "cost": cost,
        "terminal_cost": terminal_cost(cfg, run.x[-1]) if cost is not None else None,
        "peak_torque": run.peak_torque,
        "observer_error_rms": None,
        "j_lqr": j_lqr,
        "cost_ratio_lqr": (cost / j_lqr) if (cost is not None and j_lqr > 0) else None,
        "saturation_time": run.saturation_time,
    }
    return {k: (v if isinstance(v, (bool, str)) or v is None else _finite_or_none(v))
            for k, v in row.items()}


def nmpc_rows(configs, *, compile: bool = True, build_cache=None,
              settings: CompareSettings | None = None) -> list:
    """Run sweep runs with the NMPC: one row per configuration, the rows of
    ``run_closed_loop_batch``.

    Runs are grouped by :func:`~wmr_symbolic.studies.bench_nmpc.nmpc_compile_key`; each group
    is one :meth:`~wmr_symbolic.studies.bench_nmpc.CompiledRHC.run_configs` call of the loop of
    :func:`nmpc_loop` (compiled once per worker process and key, :data:`NMPC_WIDTH` runs per
    call).  A run's row does not depend on the other runs of its batch.

    Parameters
    ----------
    configs : sequence of ScenarioConfig
        One per run, as the NMPC runs it (:func:`nmpc_configure` applied, then the sweep keys:
        ``scenario_config`` of a ``controller = "nmpc"`` run).
    compile : bool
        Compile the loops to C (the ``jit`` sweep key); False: CasADi's virtual machine.
    build_cache : BuildCache or ResultCache, optional
        Where the compiled loops are kept.
    settings : CompareSettings, optional
        The receding horizon (default ``CompareSettings()``, the comparison's NMPC).

    Returns
    -------
    list of dict
        :func:`nmpc_row` of each run; a failing run is a row, not an exception.

    Raises
    ------
    WMRTypeError
        An entry is not a ScenarioConfig, or bad ``settings``/``compile``.
    ParameterError
        A run length that is not a multiple of the NMPC's interval.
    """
    from wmr_symbolic.core.cache import as_build_cache
    build_cache = as_build_cache(build_cache, "build_cache")
    configs = list(configs)
    for i, c in enumerate(configs):
        if not isinstance(c, ScenarioConfig):
            raise WMRTypeError(f"configs[{i}]: expected ScenarioConfig, found "
                               f"{type(c).__name__}")
    if not isinstance(compile, bool):
        raise WMRTypeError(f"compile: expected a bool, found {compile!r}")
    settings = CompareSettings() if settings is None else settings
    if not isinstance(settings, CompareSettings):
        raise WMRTypeError(f"settings: expected CompareSettings, found {type(settings).__name__}")
    groups: dict = {}
    for i, c in enumerate(configs):
        groups.setdefault(nmpc_compile_key(c), []).append(i)
    rows: list = [None] * len(configs)
    for key, idx in groups.items():
        cfgs = [configs[i] for i in idx]
        runs = nmpc_loop(key, compile, build_cache, settings).run_configs(cfgs)
        for i, c, run in zip(idx, cfgs, runs):
            rows[i] = nmpc_row(run, cfg=c)
    return rows


def nmpc_trajectory_of(cfg: ScenarioConfig, *, compile: bool = True, build_cache=None,
                       settings: CompareSettings | None = None):
    """The trajectory of one sweep run of the NMPC (``wmr roa --rerun`` of an NMPC row).

    The run again with the loop its row came from (:func:`nmpc_loop`, same compile key, same
    inputs: the same run), then its applied controls held over the same sampled plant at every
    RK4 step (:func:`~wmr_symbolic.robot.nmpc_loop.nmpc_trajectory`).

    Parameters
    ----------
    cfg : ScenarioConfig
        As for :func:`nmpc_rows`.
    compile, build_cache, settings
        As for :func:`nmpc_rows`.

    Returns
    -------
    SimulationResult
    """
    from wmr_symbolic.core.cache import as_build_cache
    from wmr_symbolic.robot.nmpc_loop import nmpc_trajectory
    if not isinstance(cfg, ScenarioConfig):
        raise WMRTypeError(f"cfg: expected ScenarioConfig, found {type(cfg).__name__}")
    settings = CompareSettings() if settings is None else settings
    rhc = nmpc_loop(nmpc_compile_key(cfg), compile, as_build_cache(build_cache, "build_cache"),
                    settings)
    (run,) = rhc.run_configs([cfg])
    return nmpc_trajectory(plant=rhc.plant, run=run, cfg=cfg, sample=rhc.loop.sample)
