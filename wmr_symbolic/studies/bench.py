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


def bench_compare(*, scenario: str = "line_nominal", steps: int = 20) -> dict:
    """Timings for ``wmr bench``: long-horizon ``J*`` and warm-started RHC steps.

    Parameters
    ----------
    scenario : str
        Built-in scenario.
    steps : int
        RHC steps timed per solver (on the prediction model itself).

    Returns
    -------
    dict
        ``J_star_horizon_s``, ``J_star_intervals``, ``J_star_build_time_s``,
        ``J_star_solve_time_s`` (target <= 1 s), ``J_star``, and per solver
        ``rhc_<solver>_step_time_median_s`` (target <= 20 ms for ipopt), ``..._max_s``,
        ``..._iterations_mean``, ``..._build_time_s`` or ``rhc_<solver>_error``.
    """
    from wmr_symbolic.core.errors import ConfigError, NumericalFailure
    from wmr_symbolic.engines.nmpc import AVAILABLE_SOLVERS, NMPCSettings
    from wmr_symbolic.engines.rhc import RecedingHorizonNMPC
    from wmr_symbolic.robot.scenarios import BUILTIN
    from wmr_symbolic.studies.benchmark_problem import (
        CompareSettings,
        OptimalCostSolver,
        benchmark_model,
        lqr_design,
    )
    if scenario not in BUILTIN:
        raise ConfigError(f"scenario: expected one of {', '.join(BUILTIN)}, found {scenario!r}")
    cfg = BUILTIN[scenario]
    st = CompareSettings()
    bm = benchmark_model(cfg, eps=st.eps)
    design = lqr_design(cfg)
    s0 = np.array(bm.state_from_plant(np.r_[cfg.pose0, cfg.wheel_speeds0], 0.0)).ravel()
    sol = OptimalCostSolver(cfg=cfg, bm=bm, design=design, horizon=cfg.t_final,
                            interval=st.interval, substeps=st.substeps, tol=st.tol)
    oc = sol.solve(s0)
    out = {"J_star_horizon_s": cfg.t_final, "J_star_intervals": sol.settings.intervals,
           "J_star_build_time_s": sol.build_time, "J_star_solve_time_s": oc.solve_time,
           "J_star": oc.cost, "rhc_horizon_s": st.rhc_horizon, "rhc_sample_s": st.interval}
    P_aug = np.zeros((6, 6))
    P_aug[:4, :4] = design.P
    N = int(round(st.rhc_horizon / st.interval))
    for solver in AVAILABLE_SOLVERS:
        key = f"rhc_{solver}"
        try:
            t0 = time.perf_counter()
            ctrl = RecedingHorizonNMPC(F=bm.F, Q=bm.Q_aug, R=cfg.controller.R, P_terminal=P_aug,
                                       settings=NMPCSettings(horizon=N * st.interval, intervals=N,
                                                             substeps=st.substeps, solver=solver,
                                                             tol=st.tol, sqp_convexify=(
                                                                 "regularize" if solver == "sqpmethod"
                                                                 else None)))
            out[f"{key}_build_time_s"] = time.perf_counter() - t0
            s = s0.copy()
            for _ in range(steps):
                u = ctrl.step(x=s)
                s = np.array(ctrl.ocp.interval(s, u, np.zeros(0))[0]).ravel()
        except (NumericalFailure, RuntimeError, ValueError) as exc:
            out[f"{key}_error"] = " ".join(str(exc).split())
            continue
        times = np.array([h.solve_time for h in ctrl.history])
        out[f"{key}_first_s"] = float(times[0])
        out[f"{key}_step_time_median_s"] = float(np.median(times[1:]))
        out[f"{key}_step_time_max_s"] = float(times[1:].max())
        out[f"{key}_iterations_mean"] = float(np.mean([h.iterations for h in ctrl.history[1:]]))
    return out


def run_all(*, quiet: bool = False) -> dict:
    import sys

    from wmr_symbolic.robot.baseline import bench_baseline
    from wmr_symbolic.robot.scenarios import BUILTIN
    from wmr_symbolic.studies.c_folder import bench_codegen
    from wmr_symbolic.studies.robustness import bench_sweep

    def say(msg):
        if not quiet:
            sys.stderr.write(f"wmr bench: {msg}\n")

    res = {"machine": {"python": platform.python_version(), "processor": platform.machine(),
                       "casadi": ca.__version__}}
    say("closed loop (JIT vs VM)")
    res["closed_loop"] = bench_closed_loop()
    say("closed loop baseline (numpy + scipy solve_ivp)")
    res["baseline"] = bench_baseline(BUILTIN["circle_disturbed"])
    say("NMPC")
    res["nmpc"] = bench_compare()
    say("C code")
    res["codegen"] = bench_codegen()
    say("sweep scaling")
    res["sweep"] = bench_sweep()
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


def markdown(res: dict) -> str:
    o = ["# wmr bench\n\nRun-dependent timings (not committed). Ratios are measured in one run.\n\n"]
    for section, data in res.items():
        o.append(f"## {section}\n\n| quantity | value |\n|---|---|\n")
        for k, v in _flat(data) if isinstance(data, dict) else [(section, data)]:
            if isinstance(v, float):
                v = f"{v:.4g}"
            o.append(f"| {k} | {v} |\n")
        o.append("\n")
    return "".join(o)
