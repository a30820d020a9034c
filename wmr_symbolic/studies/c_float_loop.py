"""The sampled closed loop of an embedded controller, in float and in double.

On a microcontroller the controller is ``<prefix>controller_update`` (or the guarded entry
point around it): once per sample it reads the measurement, returns the saturated torque and
advances its own state ``W``, ``eta`` by one Euler step of length ``dt``; the torque is held
over the sample.  :func:`sampled_step` is one such sample as a CasADi step ``(z, t, dt) ->
(z_next, monitor)`` with the simulation state and monitor of
:class:`~wmr_symbolic.robot.closedloop.WMRClosedLoop`:

* the measurement and the reference, disturbance and slip at the sample time ``t``;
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

:func:`sampled_table` runs it with the float functions of a single-precision folder
(:func:`wmr_symbolic.studies.c_float_host.load_float_controllers`) and with the double functions
of the same configuration, so that the two runs differ only in the precision of the
controller; each row also gives the double sampled run against the simulator's double run
(the zero-order hold and the once-per-sample Euler update of ``W``, ``eta``).
"""

from __future__ import annotations

from wmr_symbolic.core.errors import WMRInputError
from wmr_symbolic.studies.c_float_host import (
    LOOP_TARGETS,
    exported_cases,
    float_library,
    precision_row,
)

__all__ = ["SAMPLED_TARGETS", "sampled_step", "sampled_run", "sampled_table", "sampled_row"]

#: Targets of the sampled loop in float against the sampled loop in double: those of every
#: float closed loop (:data:`~wmr_symbolic.studies.c_float_host.LOOP_TARGETS`).
SAMPLED_TARGETS = LOOP_TARGETS


def sampled_step(loop, *, update, step):
    """One sample of the embedded controller driving the double plant.

    Parameters
    ----------
    loop : wmr_symbolic.robot.closedloop.WMRClosedLoop
        The scenario (signals, true and nominal parameters, cost weights, guard's torque bound).
    update : casadi.Function
        ``(meas, ref, W, eta, t, dt, tau_bound) -> (tau, W_next, eta_next, tau_raw,
        det_kappa)`` (``<prefix>controller_update``, double or the float build through the
        double API).
    step : casadi.Function
        ``(meas, ref, W, eta, t) -> (tau, W_dot, eta_dot, u_r, d_hat, x)`` of the same
        precision (``<prefix>controller_step``), for the monitor and the cost.

    With a multi-rate critic (``loop.multirate``) the step has a fourth input ``update`` (the
    critic's flags, :func:`wmr_symbolic.robot.closedloop.update_flags`) and W is first advanced
    by the loop's (double) ``critic_step`` of length ``critic_interval · dt`` where it is
    nonzero, as the C application does before the sample's controller update.

    Returns
    -------
    casadi.Function
        ``closed_loop_sampled_step(z (nz), t, dt) -> (z_next (nz), monitor (12))`` (MX), ``nz``
        of ``loop.layout`` (the size of the critic's basis + 8).
    """
    import casadi as ca

    from wmr_symbolic.robot.plant import cost_rate, join_state, measurement, monitor
    from wmr_symbolic.studies.c_guard import guard_settings
    if update.n_in() != 7 or update.n_out() != 5:
        raise WMRInputError(f"update: expected (meas, ref, W, eta, t, dt, tau_bound) -> (tau, "
                            f"W_next, eta_next, tau_raw, det_kappa), found {update.n_in()} "
                            f"inputs, {update.n_out()} outputs")
    if step.n_in() != 5 or step.n_out() != 6:
        raise WMRInputError(f"step: expected (meas, ref, W, eta, t) -> (tau, W_dot, eta_dot, "
                            f"u_r, d_hat, x), found {step.n_in()} inputs, {step.n_out()} "
                            f"outputs")
    cfg, m = loop.config, loop.model
    p_true = ca.DM(cfg.plant_params.vector())
    p_nom = ca.DM(cfg.params.vector())
    bound = guard_settings(cfg).tau_bound
    lay = loop.layout
    z, t, dt = ca.MX.sym("z", lay.nz), ca.MX.sym("t"), ca.MX.sym("dt")
    xp, W, eta = z[lay.xp], z[lay.W], z[lay.eta]
    sig = [loop.fns.signals(t + c * dt) for c in (0.0, 0.5, 1.0)]
    ref, sr, sa, td = sig[0]
    meas = measurement(xp, sr, p_true)
    flag = ca.MX.sym("update")
    if loop.multirate:
        W = ca.if_else(flag != 0, loop.critic_step(meas, ref, W, eta, loop.critic_interval * dt),
                       W)
    tau, W_next, eta_next, tau_raw, _ = update(meas, ref, W, eta, t, dt, bound)
    _, _, _, u_r, d_hat, x = step(meas, ref, W, eta, t)

    def rate(x_s, s):
        _, sr_s, sa_s, td_s = sig[s]
        return m.plant_rhs(x_s, tau, td_s, sr_s, sa_s, p_true)

    k1 = rate(xp, 0)
    k2 = rate(xp + dt / 2 * k1, 1)
    k3 = rate(xp + dt / 2 * k2, 1)
    k4 = rate(xp + dt * k3, 2)
    xp_next = xp + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    J_next = z[lay.J] + dt * cost_rate(x, u_r, Q=cfg.controller.Q, R=cfg.controller.R)
    mon = monitor(tau=tau_raw, u_r=u_r, x=x, d_hat=d_hat, det_kappa=m.det_kappa(x, p_nom),
                  omega=meas[5])
    ins, names = ([z, t, dt, flag], ["z", "t", "dt", "update"]) if loop.multirate else (
        [z, t, dt], ["z", "t", "dt"])
    return ca.Function("closed_loop_sampled_step", ins,
                       [join_state(xp_next, W_next, eta_next, J_next), mon],
                       names, ["z_next", "monitor"])


def sampled_run(loop, *, update, step, method: str):
    """The scenario of ``loop`` run by :func:`sampled_step` (``loop.z0()`` at t = 0, the
    scenario's steps); a :class:`~wmr_symbolic.robot.results.SimulationResult` whose method is
    ``method``."""
    import copy

    from wmr_symbolic.robot.closedloop import StepFunctions
    from wmr_symbolic.robot.results import SimulationResult
    other = copy.copy(loop)
    other.__dict__.pop("horizon", None)
    other.fns = StepFunctions(rhs=loop.fns.rhs, signals=loop.fns.signals,
                              step=sampled_step(loop, update=update, step=step))
    Z, MON, _ = other.trajectory()
    return SimulationResult.from_run(loop=other, Z=Z, MON=MON, wall_time=0.0, method=method)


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


def sampled_row(case, *, float_functions, simulator=None, build_cache=None) -> dict:
    """One row of :func:`sampled_table`.

    Parameters
    ----------
    case : (str, str, ScenarioConfig, ScenarioConfig)
        ``(label, prefix, exported, cfg)`` of
        :func:`~wmr_symbolic.studies.c_float_host.exported_cases`.
    float_functions : dict of str to casadi.Function
        The float library (:func:`~wmr_symbolic.studies.c_float_host.float_library`).
    simulator : dict, optional
        The metrics of the simulator's double run of ``cfg``
        (``WMRClosedLoop(cfg, build_cache=build_cache).simulate().metrics``), when the caller
        has them (the run is deterministic: the same numbers); default: run here.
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
    from wmr_symbolic.studies.c_export import controller_update_function
    label, prefix, exported, cfg = case
    fl = float_functions
    loop = WMRClosedLoop(cfg, jit=False)
    upd = controller_update_function(loop, name=prefix + "controller_update")
    double = sampled_run(loop, update=upd, step=loop.controller,
                         method="sampled, double controller_update")
    single = sampled_run(loop, update=fl[prefix + "controller_update"],
                         step=fl[prefix + "controller_step"],
                         method="sampled, float controller_update")
    sim = (WMRClosedLoop(cfg, build_cache=build_cache).simulate().metrics if simulator is None
           else simulator)
    md = double.metrics
    return {**precision_row(label=label, preset=exported.preset, double=md,
                            single=single.metrics, targets=SAMPLED_TARGETS),
            "simulator_status": sim["status"], "simulator_cost": sim["running_cost"],
            "hold_cost_rel": _rel(md["running_cost"], sim["running_cost"]),
            "hold_final_error_diff": abs(md["final_error"] - sim["final_error"])}
