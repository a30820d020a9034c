"""``wmr bench``: speed figures, each compared as a ratio measured in the same run.

Timings are run-dependent, so they go to ``reports/bench/`` (not committed) and never into
assertions of the test suite.
"""

from __future__ import annotations

import platform
import time

import casadi as ca
import numpy as np


def bench_closed_loop(*, scenario: str = "circle_disturbed", repeats: int = 5) -> dict:
    """30 s of closed loop at 1 kHz: one folded mapaccum call, JIT and virtual machine."""
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    from wmr_symbolic.robot.scenarios import BUILTIN
    cfg = BUILTIN[scenario]
    out = {"scenario": scenario, "simulated_seconds": cfg.t_final, "steps": cfg.steps}
    for label, jit in (("jit", True), ("vm", False)):
        t0 = time.perf_counter()
        loop = WMRClosedLoop(cfg, jit=jit)
        fold = loop.horizon
        z0 = loop.z0()
        tg = ca.DM(np.arange(cfg.steps) * cfg.dt).T
        fold(z0, tg, cfg.dt)
        build = time.perf_counter() - t0
        times = []
        for _ in range(repeats if jit else 2):
            t0 = time.perf_counter()
            zf, _ = fold(z0, tg, cfg.dt)
            times.append(time.perf_counter() - t0)
        best = min(times)
        out[label] = {"build_s": build, "wall_s": best, "realtime_factor": cfg.t_final / best}
    out["target_wall_s"] = 0.1
    out["meets_target"] = out["jit"]["wall_s"] <= 0.1
    return out


def bench_compare(*, scenario: str = "line_nominal", steps: int = 100) -> dict:
    """NMPC step times on the WMR benchmark problem, every mode in one run, and ``J*``.

    Each receding-horizon mode runs ``steps`` samples of the closed loop on the prediction
    model from the scenario's own initial state (same horizon and interval as ``wmr compare``):
    the real-time iteration (:class:`~wmr_symbolic.engines.rti.RealTimeNMPC`, HPIPM) with a
    compiled linearisation and in CasADi's virtual machine, and the converged NLP of every
    sample with each solver of :data:`~wmr_symbolic.engines.nmpc.AVAILABLE_SOLVERS` (IPOPT
    first).  Ratios are IPOPT's median step over the mode's, measured in this run.

    Parameters
    ----------
    scenario : str
        Built-in scenario.
    steps : int
        RHC samples timed per mode (the first, cold one is reported apart).

    Returns
    -------
    dict
        ``J_star_*`` (long horizon, IPOPT, warm started from the LQR closed loop, with the
        compiled interval; ``J_star_vm_*`` the same in CasADi's virtual machine) and per mode
        ``rhc_<mode>``: ``step_median_s``, ``step_p95_s``, ``first_s``, ``iterations_mean``,
        ``build_s``, ``closed_loop_cost`` (on the prediction model), ``speedup_vs_ipopt``
        (or ``error``).
    """
    from dataclasses import replace

    from wmr_symbolic.core.errors import ConfigError, NumericalFailure
    from wmr_symbolic.engines.nmpc import AVAILABLE_SOLVERS
    from wmr_symbolic.robot.scenarios import BUILTIN
    from wmr_symbolic.studies.benchmark_problem import (
        benchmark_model,
        lqr_design,
        lqr_guess,
        lqr_rollout_function,
        singularity_bound,
    )
    from wmr_symbolic.studies.compare import rhc_controller
    from wmr_symbolic.studies.compare_settings import CompareSettings
    from wmr_symbolic.studies.optimal_cost import OptimalCostSolver
    if scenario not in BUILTIN:
        raise ConfigError(f"scenario: expected one of {', '.join(BUILTIN)}, found {scenario!r}")
    cfg = BUILTIN[scenario]
    full = CompareSettings()
    st = full.problem
    bm = benchmark_model(cfg, eps=st.eps)
    design = lqr_design(cfg)
    s0 = np.array(bm.state_from_plant(np.r_[cfg.pose0, cfg.wheel_speeds0], 0.0)).ravel()
    sol = OptimalCostSolver(cfg=cfg, bm=bm, design=design, horizon=cfg.t_final,
                            interval=st.interval, substeps=st.substeps, tol=st.tol)
    oc = sol.solve(s0)
    vm = OptimalCostSolver(cfg=cfg, bm=bm, design=design, horizon=cfg.t_final,
                           interval=st.interval, substeps=st.substeps, tol=st.tol,
                           compile_interval=False)
    oc_vm = vm.solve(s0)
    out = {"J_star_horizon_s": cfg.t_final, "J_star_intervals": sol.settings.intervals,
           "J_star_build_time_s": sol.build_time, "J_star_solve_time_s": oc.solve_time,
           "J_star_iterations": oc.iterations, "J_star": oc.cost,
           "J_star_vm_build_time_s": vm.build_time, "J_star_vm_solve_time_s": oc_vm.solve_time,
           "J_star_vm": oc_vm.cost,
           "rhc_horizon_s": full.rhc.horizon, "rhc_sample_s": st.interval, "rhc_steps": steps}
    N = int(round(full.rhc.horizon / st.interval))
    rollout = lqr_rollout_function(bm, design, N=N, h=st.interval, substeps=st.substeps)
    modes = [(f"exact_{solver}",
              replace(full, rhc=replace(full.rhc, mode="exact", solver=solver)), True)
             for solver in AVAILABLE_SOLVERS]
    rti = replace(full, rhc=replace(full.rhc, mode="rti"))
    modes += [("rti_compiled", rti, True), ("rti_vm", rti, False)]
    for label, mst, compiled in modes:
        key = f"rhc_{label}"
        try:
            t0 = time.perf_counter()
            ctrl = rhc_controller(cfg=cfg, bm=bm, design=design, settings=mst, compile=compiled)
            build = time.perf_counter() - t0
            X, U = lqr_guess(rollout, s0, h=st.interval, lower=singularity_bound(cfg)[0])
            ctrl.initialize(x=X, u=U)
            s, J = s0.copy(), 0.0
            for _ in range(steps):
                u = ctrl.step(x=s, w=bm.w)
                xf, q = ctrl_interval(ctrl)(s, u, bm.w)
                s, J = np.array(xf).ravel(), J + float(q)
        except (NumericalFailure, RuntimeError, ValueError) as exc:
            out[key] = {"error": " ".join(str(exc).split())}
            continue
        times = np.array([h.solve_time for h in ctrl.history])
        out[key] = {"build_s": build, "first_s": float(times[0]),
                    "step_median_s": float(np.median(times[1:])),
                    "step_p95_s": float(np.percentile(times[1:], 95)),
                    "iterations_mean": float(np.mean([h.iterations for h in ctrl.history[1:]])),
                    "closed_loop_cost": J,
                    "failed_steps": int(sum(not h.success for h in ctrl.history))}
    ref = out.get("rhc_exact_ipopt", {}).get("step_median_s")
    for key, v in out.items():
        if key.startswith("rhc_") and isinstance(v, dict) and "step_median_s" in v and ref:
            v["speedup_vs_ipopt"] = ref / v["step_median_s"]
    return out


def ctrl_interval(ctrl):
    """The interval function ``(x, u, w) -> (x_next, q)`` of an RHC controller."""
    return ctrl.ocp.interval if hasattr(ctrl, "ocp") else ctrl.interval


def run_all(*, quiet: bool = False) -> dict:
    import sys

    from wmr_symbolic.robot.scenarios import BUILTIN
    from wmr_symbolic.studies.bench_loops import bench_baseline, bench_roa, bench_sweep
    from wmr_symbolic.studies.bench_c import bench_codegen, bench_codegen_options

    def say(msg):
        if not quiet:
            sys.stderr.write(f"wmr bench: {msg}\n")

    res = {"machine": {"python": platform.python_version(), "processor": platform.machine(),
                       "casadi": ca.__version__}}
    say("closed loop (JIT vs VM)")
    res["closed_loop"] = bench_closed_loop()
    say("closed loop baseline (numpy + scipy solve_ivp)")
    res["baseline"] = bench_baseline(BUILTIN["circle_disturbed"])
    say("NMPC (every mode, same problem, same run)")
    res["nmpc"] = bench_compare()
    say("NMPC closed loop: Python real-time iteration vs the compiled loop, runs per CPU second")
    from wmr_symbolic.studies.bench_nmpc import bench_nmpc
    res["nmpc_loop"] = bench_nmpc()
    say("C code")
    res["codegen"] = bench_codegen()
    say("C code options")
    res["codegen_options"] = bench_codegen_options()
    say("sweep: batched runs per core and scaling")
    res["sweep"] = bench_sweep()
    say("region-of-attraction maps + Monte Carlo (wmr roa)")
    res["roa"] = bench_roa()
    return res


def _flat(d, prefix=""):
    rows = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            rows += _flat(v, key + ".")
        elif isinstance(v, (list, tuple)) and len(v) > 8:
            continue
        else:
            rows.append((key, v))
    return rows


def _nmpc_table(nmpc: dict) -> str:
    """The NMPC modes side by side (same problem, same run)."""
    o = ["| mode | step median [ms] | step p95 [ms] | speed-up vs IPOPT | mean iterations | "
         "build [s] | closed-loop cost |\n|---|---|---|---|---|---|---|\n"]
    for key, v in nmpc.items():
        if not (key.startswith("rhc_") and isinstance(v, dict)):
            continue
        if "error" in v:
            o.append(f"| {key[4:]} | {v['error']} | | | | | |\n")
            continue
        o.append(f"| {key[4:]} | {1e3 * v['step_median_s']:.3g} | {1e3 * v['step_p95_s']:.3g} | "
                 f"{v.get('speedup_vs_ipopt', float('nan')):.3g} | {v['iterations_mean']:.3g} | "
                 f"{v['build_s']:.3g} | {v['closed_loop_cost']:.6g} |\n")
    if "J_star_vm_solve_time_s" in nmpc:
        o.append(f"\nJ* ({nmpc['J_star_intervals']} intervals, IPOPT, {nmpc['J_star_iterations']} "
                 f"iterations): compiled interval {nmpc['J_star_solve_time_s']:.3g} s per solve "
                 f"(built in {nmpc['J_star_build_time_s']:.3g} s, compilation included), virtual "
                 f"machine {nmpc['J_star_vm_solve_time_s']:.3g} s (built in "
                 f"{nmpc['J_star_vm_build_time_s']:.3g} s): "
                 f"{nmpc['J_star_vm_solve_time_s'] / nmpc['J_star_solve_time_s']:.3g}x; "
                 f"J* {nmpc['J_star']:.12g} and {nmpc['J_star_vm']:.12g}.\n")
    return "".join(o) + "\n"


def _codegen_options_table(co: dict) -> str:
    """The C controller step for each code-generation variant (same run)."""
    o = ["| variant | ns median | ns min | CasADi instructions | C statements |\n"
         "|---|---|---|---|---|\n"]
    for label, r in co["rows"].items():
        o.append(f"| {label} | {r['ns_median']:.4g} | {r['ns_min']:.4g} | {r['instructions']} | "
                 f"{r['c_statements']} |\n")
    return "".join(o) + f"\nSame results in every variant: {co['checksums_equal']}.\n\n"


def markdown(res: dict) -> str:
    o = ["# wmr bench\n\nRun-dependent timings (not committed). Ratios are measured in one run.\n\n"]
    if isinstance(res.get("nmpc"), dict):
        o.append("## NMPC modes on the WMR benchmark problem\n\n" + _nmpc_table(res["nmpc"]))
    if isinstance(res.get("codegen_options"), dict) and "rows" in res["codegen_options"]:
        o.append("## C controller step by code-generation variant\n\n"
                 + _codegen_options_table(res["codegen_options"]))
    for section, data in res.items():
        if section == "codegen_options" and isinstance(data, dict) and "rows" in data:
            continue   # the table above
        o.append(f"## {section}\n\n| quantity | value |\n|---|---|\n")
        for k, v in _flat(data) if isinstance(data, dict) else [(section, data)]:
            if isinstance(v, float):
                v = f"{v:.4g}"
            o.append(f"| {k} | {v} |\n")
        o.append("\n")
    return "".join(o)
