"""The sampled closed loop of an embedded controller, in float and in double.

On a microcontroller the controller is ``<prefix>controller_update`` (or the guarded entry
point around it): once per sample it reads the measurement, returns the saturated torque and
advances its own state ``W``, ``eta`` by one Euler step of length ``dt``; the torque is held
over the sample.  :func:`sampled_generic_step` is one such sample as a CasADi step ``(z, t,
dt, p_plant, signals) -> (z_next, monitor)`` with the simulation state and monitor of
:class:`~wmr_symbolic.robot.closedloop.WMRClosedLoop` (the plant parameters and the signals
inputs, so that one compiled step serves every scenario of a preset;
:func:`sampled_step` is the uncompiled step of one scenario):

* the measurement and the reference, disturbance and slip at the sample time ``t``; with a
  multi-rate critic, W first advanced by the same precision's ``<prefix>critic_step`` at the
  critic's samples;
* ``(tau, W_next, eta_next, tau_raw, det_kappa) = update(meas, ref, W, eta, t, dt,
  tau_bound)`` with ``tau_bound`` the guard's (:func:`~wmr_symbolic.studies.c_guard.
  guard_settings`); ``W`` and ``eta`` of the next sample are those outputs (a float
  controller's state, widened to double, is carried exactly);
* the double plant over ``[t, t + dt]``: one classical RK4 step of ``plant_rhs`` with the torque
  held and the signals at ``t``, ``t + dt/2``, ``t + dt`` (as ``generated/example/guarded.c``);
* the running cost over the sample ``dt · cost_rate(x, u_r)`` of the sample (rectangle rule;
  the held quantities), and the monitor of the sample (``tau_raw``, so that a run stops with
  status ``torque_bound`` as in the simulator; ``u_r``, ``x``, ``d_hat`` of the same
  precision's ``<prefix>controller_step`` at the sample).

:func:`sampled_table` runs it, compiled, with the float functions of a single-precision folder
(:func:`wmr_symbolic.studies.c_float_steps.float_library`) and with the double functions
of the same configuration, so that the two runs differ only in the precision of the
controller; each row also gives the double sampled run against the simulator's double run
(the zero-order hold and the once-per-sample Euler update of ``W``, ``eta``).
"""

from __future__ import annotations

from wmr_symbolic.core.errors import WMRInputError
from wmr_symbolic.studies.c_float_host import (
    LOOP_TARGETS,
    exported_cases,
    precision_row,
)
from wmr_symbolic.studies.c_float_steps import float_library, sampled_generic_step

__all__ = ["SAMPLED_TARGETS", "sampled_step", "sampled_table", "sampled_row"]

#: Targets of the sampled loop in float against the sampled loop in double: those of every
#: float closed loop (:data:`~wmr_symbolic.studies.c_float_host.LOOP_TARGETS`).
SAMPLED_TARGETS = LOOP_TARGETS


def sampled_step(loop, *, update, step, critic_step=None):
    """:func:`sampled_generic_step` for the scenario of ``loop``, uncompiled:
    ``closed_loop_step(z, t, dt[, update]) -> (z_next, monitor)`` (MX)."""
    from wmr_symbolic.studies.c_float_host import scenario_step
    return scenario_step(loop, sampled_generic_step(loop, update=update, step=step,
                                                    critic_step=critic_step))


def _rel(a: float, b: float) -> float:
    return abs(a - b) / abs(b)


def sampled_table(folder, *, manifest, configs, scenarios=None, build_cache=None) -> list:
    """The sampled loop with the float controller against the same loop in double.

    Parameters
    ----------
    folder : path-like
        The single-precision folder (:func:`wmr_symbolic.studies.c_float.write_codegen_single`).
    manifest : dict
        Its manifest.
    configs : dict of str to ScenarioConfig
        ``{prefix: exported configuration}`` as for
        :func:`wmr_symbolic.studies.c_float.closed_loop_table`.
    scenarios : sequence of str or ScenarioConfig, optional
        Built-in scenarios by name, or configurations (default all built-in scenarios).
    build_cache : optional
        For the simulator's double run.

    Returns
    -------
    list of dict
        One row per (scenario, preset) (:func:`sampled_row`).
    """
    fl = float_library(folder, manifest=manifest, configs=configs, build_cache=build_cache)
    return [sampled_row(case, float_functions=fl, build_cache=build_cache)
            for case in exported_cases(configs=configs, scenarios=scenarios)]


def sampled_row(case, *, float_functions, simulator=None, loop=None,
                build_cache=None) -> dict:
    """One row of :func:`sampled_table`.

    Parameters
    ----------
    case : (str, str, ScenarioConfig, ScenarioConfig)
        ``(label, prefix, exported, cfg)`` of
        :func:`~wmr_symbolic.studies.c_float_host.exported_cases`.
    float_functions : dict of str to casadi.Function
        The float library (:func:`~wmr_symbolic.studies.c_float_steps.float_library`).
    simulator : dict, optional
        The metrics of the simulator's double run of ``cfg``
        (``WMRClosedLoop(cfg, build_cache=build_cache).simulate().metrics``), when the caller
        has them (the run is deterministic: the same numbers); default: run here.
    loop : wmr_symbolic.robot.closedloop.WMRClosedLoop, optional
        A closed loop of ``cfg`` (its scenario, layout and signals), when the caller has one;
        default: built here.
    build_cache : optional
        For the simulator's double run.

    Returns
    -------
    dict
        ``scenario``, ``preset``, ``status`` and ``outcome`` (double, float), ``cost`` (double,
        float) and ``cost_rel``, ``final_error`` [m] (double, float) and ``final_error_diff``,
        ``met`` (:data:`SAMPLED_TARGETS`), and the double sampled run against the simulator's
        double run (``WMRClosedLoop.simulate``): ``simulator_status``, ``simulator_cost``,
        ``hold_cost_rel`` and ``hold_final_error_diff`` [m].
    """
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    from wmr_symbolic.studies.c_float_host import run_step
    label, prefix, exported, cfg = case
    fl = float_functions
    loop = WMRClosedLoop(cfg, jit=False) if loop is None else loop
    double = run_step(loop, fl[prefix + "double_sampled_step"],
                      method="sampled, double controller_update")
    single = run_step(loop, fl[prefix + "float_sampled_step"],
                      method="sampled, float controller_update")
    sim = (WMRClosedLoop(cfg, build_cache=build_cache).simulate().metrics if simulator is None
           else simulator)
    md = double.metrics
    return {**precision_row(label=label, preset=exported.preset, double=md,
                            single=single.metrics, targets=SAMPLED_TARGETS),
            "simulator_status": sim["status"], "simulator_cost": sim["running_cost"],
            "hold_cost_rel": _rel(md["running_cost"], sim["running_cost"]),
            "hold_final_error_diff": abs(md["final_error"] - sim["final_error"])}
