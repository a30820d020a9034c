"""The steps of the float closed loops and the one library that runs them.

The closed loops of the single-precision folder (:mod:`wmr_symbolic.studies.c_float`,
:mod:`wmr_symbolic.studies.c_float_loop`) are built from two steps, both with the plant
parameters and the signals as inputs so that one build serves every scenario of a preset:
:func:`rk4_generic_step`, the simulator's RK4 step around a controller (the float
``controller_step`` in place of the loop's own), and :func:`sampled_generic_step`, one sample of
the exported ``controller_update`` held over the RK4 step of the plant.  :func:`library_source`
writes them, with the double-API wrappers of the float functions
(:func:`~wmr_symbolic.studies.c_float_host.double_wrapper_source`), into one translation unit;
:func:`float_library` compiles and loads it.
"""

from __future__ import annotations

from pathlib import Path

from wmr_symbolic.core.errors import WMRInputError
from wmr_symbolic.studies.c_float_host import (
    SIGNALS_NNZ,
    double_wrapper_source,
    load_library,
    stage_signals,
)

__all__ = ["float_library", "library_source", "rk4_generic_step", "sampled_generic_step"]


def float_library(folder, *, manifest, configs, build_cache=None) -> dict:
    """The library of both closed-loop tables, compiled once (:func:`library_source`,
    :func:`load_library`): ``controller_update``, ``controller_step`` and (multi-rate)
    ``critic_step`` of every exported prefix through the double API, and its
    :data:`LOOP_STEPS`."""
    return load_library(library_source(folder, manifest=manifest, configs=configs,
                                       build_cache=build_cache), build_cache=build_cache)


def _wrapped(manifest, configs) -> list:
    """The float functions the loop steps call: ``controller_update``, ``controller_step`` and
    (a multi-rate critic) ``critic_step`` of every prefix."""
    return [p + s for p in configs for s in ("controller_update", "controller_step",
                                             "critic_step")
            if p + s in manifest["functions"]]


def library_source(folder, *, manifest, configs, build_cache=None) -> dict:
    """C text of the library of :func:`float_library`, and the names it exports.

    One translation unit: the folder's ``wmr.c`` with the double wrappers
    (:func:`double_wrapper_source`) of ``controller_update``, ``controller_step`` and
    ``critic_step`` (multi-rate critics) of every prefix, then (its macros undefined) CasADi's
    C of the :data:`LOOP_STEPS` of every prefix, whose float functions are calls of those
    wrappers (CasADi's C of an external function calls it by name; the graphs are built on a
    stub library of the same names, :func:`double_wrapper_source` with ``stub=True``).

    Parameters
    ----------
    folder, manifest
        The single-precision folder and its manifest.
    configs : dict of str to ScenarioConfig
        ``{prefix: exported configuration}``.
    build_cache : optional
        For the stub library.

    Returns
    -------
    dict
        ``{"source": str, "names": tuple of str}`` (picklable: a worker loads the library with
        :func:`load_library`).
    """
    import re

    from wmr_symbolic.engines import build
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    from wmr_symbolic.studies.c_export import controller_update_function
    if manifest.get("precision") != "single":
        raise WMRInputError(f"manifest: expected a single-precision manifest, found precision "
                            f"{manifest.get('precision')!r}")
    missing = [p + s for p in configs for s in ("controller_update", "controller_step")
               if p + s not in manifest["functions"]]
    if missing:
        raise WMRInputError(f"configs: expected prefixes of the manifest's functions, found "
                            f"{missing} missing")
    names = _wrapped(manifest, configs)
    entries = {n: manifest["functions"][n] for n in names}
    stub = build.load_source(double_wrapper_source("", functions=entries, stub=True),
                             names=[n + "_double" for n in names], name="wmr_float_stub",
                             flags=("-O0",), build_cache=build_cache)
    steps = []
    for p, cfg in configs.items():
        loop = WMRClosedLoop(cfg, jit=False)
        critic = stub.get(p + "critic_step_double")
        if loop.multirate != (critic is not None):
            raise WMRInputError(f"manifest: expected {p}critic_step exactly when the critic "
                                f"of {p} is multi-rate ({loop.multirate}), found "
                                f"{'it' if critic is not None else 'none'}")
        steps += [
            rk4_generic_step(loop, controller=stub[p + "controller_step_double"],
                             critic_step=critic, name=p + "float_rk4_step"),
            sampled_generic_step(loop, update=stub[p + "controller_update_double"],
                                 step=stub[p + "controller_step_double"], critic_step=critic,
                                 name=p + "float_sampled_step"),
            sampled_generic_step(loop, update=controller_update_function(
                loop, name=p + "controller_update"), step=loop.controller,
                critic_step=loop.critic_step, name=p + "double_sampled_step")]
    text = (Path(folder) / manifest["files"]["c"]).read_text(encoding="utf-8")
    wrappers = double_wrapper_source(text, functions=entries)
    macros = sorted(set(re.findall(r"^[ \t]*#[ \t]*define[ \t]+(\w+)", wrappers, re.M)))
    src = "\n".join([wrappers, "/* the loop steps in double (CasADi's C), calling the "
                     "wrappers above */", *[f"#undef {m}" for m in macros],
                     build.c_source(steps, name="wmr_float_loops")])
    return {"source": src, "names": tuple([n + "_double" for n in names]
                                          + [s.name() for s in steps])}


def rk4_generic_step(loop, *, controller, critic_step=None, name: str = "float_rk4_step"):
    """The simulator's RK4 step around ``controller`` (a function with the signature of
    ``loop.controller``) in place of the loop's own controller, for every scenario of the
    loop's preset: the plant parameters and the signals are inputs.

    The same measurement, plant rates, cost rate, monitor and RK4 step
    (:func:`~wmr_symbolic.engines.integrate.rk4_step`, the signals at ``t``, ``t + dt/2``,
    ``t + dt``) as ``WMRClosedLoop``.  With a multi-rate critic (``loop.multirate``) the step
    has the input ``update`` (the critic's flag of the sample) and, where it is nonzero, first
    advances W by ``critic_step(meas, ref, W, eta, critic_interval · dt)`` from the measurement
    at ``t`` (``<prefix>critic_step``: the float build's in the float loop), as the simulator's
    multi-rate step does with its own.

    Parameters
    ----------
    loop : wmr_symbolic.robot.closedloop.WMRClosedLoop
        A scenario of the preset (its controller settings, nominal parameters, cost weights).
    controller : casadi.Function
        ``(meas, ref, W, eta, t) -> (tau, W_dot, eta_dot, u_r, d_hat, x)``.
    critic_step : casadi.Function, optional
        ``(meas, ref, W, eta, h) -> W_next``; required exactly when ``loop.multirate``.
    name : str
        The function's name.

    Returns
    -------
    casadi.Function
        ``name(z (nz), t, dt, p_plant (10), signals (42)[, update]) -> (z_next (nz),
        monitor (12))`` (MX; :func:`~wmr_symbolic.studies.c_float_host.scenario_step` makes
        it a scenario's step).
    """
    import casadi as ca

    from wmr_symbolic.engines.integrate import rk4_step
    from wmr_symbolic.robot.plant import join_state, measurement, monitor, plant_rates
    if loop.multirate != (critic_step is not None):
        raise WMRInputError(f"critic_step: expected a critic step exactly for a multi-rate "
                            f"critic (multi-rate: {loop.multirate}), found "
                            f"{'one' if critic_step is not None else 'none'}")
    cfg, m = loop.config, loop.model
    lay = loop.layout
    NZ, XP, WEIGHTS, ETA = lay.nz, lay.xp, lay.W, lay.eta
    n_p = len(cfg.plant_params.vector())
    p_nom = ca.DM(cfg.params.vector())
    z, t, p = ca.MX.sym("z", NZ), ca.MX.sym("t"), ca.MX.sym("p_plant", n_p)
    ref, sr, sa, td = (ca.MX.sym("ref", 6), ca.MX.sym("slip_rate", 3),
                       ca.MX.sym("slip_acc", 3), ca.MX.sym("tau_d", 2))
    meas = measurement(z[XP], sr, p)
    tau, W_dot, eta_dot, u_r, d_hat, x = controller(meas, ref, z[WEIGHTS], z[ETA], t)
    xp_dot, J_dot = plant_rates(z[XP], tau, x=x, u_r=u_r, signals=(sr, sa, td), p_plant=p,
                                Q=cfg.controller.Q, R=cfg.controller.R)
    mon = monitor(tau=tau, u_r=u_r, x=x, d_hat=d_hat, det_kappa=m.det_kappa(x, p_nom),
                  omega=meas[5])
    rhs = ca.Function("closed_loop_rhs", [z, t, p, ref, sr, sa, td],
                      [join_state(xp_dot, W_dot, eta_dot, J_dot), mon],
                      ["z", "t", "p_plant", "ref", "slip_rate", "slip_acc", "tau_d"],
                      ["z_dot", "monitor"])
    zs, ts, dt, ps = ca.MX.sym("z", NZ), ca.MX.sym("t"), ca.MX.sym("dt"), ca.MX.sym("p_plant",
                                                                                   n_p)
    sig = ca.MX.sym("signals", SIGNALS_NNZ)
    stages = stage_signals(sig)
    ins, names = [zs, ts, dt, ps, sig], ["z", "t", "dt", "p_plant", "signals"]
    z1 = zs
    if critic_step is not None:
        flag = ca.MX.sym("update")
        ref0, sr0 = stages[0][0], stages[0][1]
        W1 = critic_step(measurement(zs[XP], sr0, ps), ref0, zs[WEIGHTS], zs[ETA],
                         loop.critic_interval * dt)
        z1 = ca.if_else(flag != 0, join_state(zs[XP], W1, zs[ETA], zs[lay.J]), zs)
        ins, names = ins + [flag], names + ["update"]
    z_next, (mon0,) = rk4_step(rhs, z1, dt, t=ts, args=(ps,), stage_args=stages)
    return ca.Function(name, ins, [z_next, mon0], names, ["z_next", "monitor"])


def sampled_generic_step(loop, *, update, step, critic_step=None,
                         name: str = "sampled_step"):
    """One sample of the embedded controller driving the double plant, for every scenario of
    the loop's preset (the plant parameters and the signals are inputs).

    Parameters
    ----------
    loop : wmr_symbolic.robot.closedloop.WMRClosedLoop
        A scenario of the preset (nominal parameters, cost weights, guard's torque bound).
    update : casadi.Function
        ``(meas, ref, W, eta, t, dt, tau_bound) -> (tau, W_next, eta_next, tau_raw,
        det_kappa)`` (``<prefix>controller_update``, double or the float build through the
        double API).
    step : casadi.Function
        ``(meas, ref, W, eta, t) -> (tau, W_dot, eta_dot, u_r, d_hat, x)`` of the same
        precision (``<prefix>controller_step``), for the monitor and the cost.
    critic_step : casadi.Function, optional
        ``(meas, ref, W, eta, h) -> W_next`` of the same precision (``<prefix>critic_step``),
        required exactly with a multi-rate critic (``loop.multirate``): the step then has a
        last input ``update`` (the critic's flag, :func:`wmr_symbolic.robot.closedloop.
        update_flags`) and W is first advanced by ``critic_step`` of length ``critic_interval
        · dt`` where it is nonzero, as the C application does before the sample's controller
        update.
    name : str
        The function's name.

    Returns
    -------
    casadi.Function
        ``name(z (nz), t, dt, p_plant (10), signals (42)[, update]) -> (z_next (nz),
        monitor (12))`` (MX; the signals at ``t``, ``t + dt/2``, ``t + dt``;
        :func:`~wmr_symbolic.studies.c_float_host.scenario_step` makes it a scenario's step),
        ``nz`` of ``loop.layout`` (the size of the critic's basis + 8).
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
    if loop.multirate != (critic_step is not None):
        raise WMRInputError(f"critic_step: expected a critic step exactly for a multi-rate "
                            f"critic (multi-rate: {loop.multirate}), found "
                            f"{'one' if critic_step is not None else 'none'}")
    cfg, m = loop.config, loop.model
    p_nom = ca.DM(cfg.params.vector())
    bound = guard_settings(cfg).tau_bound
    lay = loop.layout
    z, t, dt = ca.MX.sym("z", lay.nz), ca.MX.sym("t"), ca.MX.sym("dt")
    p_true = ca.MX.sym("p_plant", len(cfg.plant_params.vector()))
    signals = ca.MX.sym("signals", SIGNALS_NNZ)
    sig = stage_signals(signals)
    xp, W, eta = z[lay.xp], z[lay.W], z[lay.eta]
    ref, sr, sa, td = sig[0]
    meas = measurement(xp, sr, p_true)
    flag = ca.MX.sym("update")
    if critic_step is not None:
        W = ca.if_else(flag != 0, critic_step(meas, ref, W, eta, loop.critic_interval * dt), W)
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
    ins, names = [z, t, dt, p_true, signals], ["z", "t", "dt", "p_plant", "signals"]
    if critic_step is not None:
        ins, names = ins + [flag], names + ["update"]
    return ca.Function(name, ins, [join_state(xp_next, W_next, eta_next, J_next), mon],
                       names, ["z_next", "monitor"])
