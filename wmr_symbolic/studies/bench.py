"""``wmr bench``: speed figures, each compared as a ratio measured in the same run.

Timings are run-dependent, so they go to ``reports/bench/`` (not committed) and never into
assertions of the test suite.
"""

from __future__ import annotations

import platform
import time
from dataclasses import replace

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


def run_all(*, quiet: bool = False) -> dict:
    import sys

    from wmr_symbolic.robot.baseline import bench_baseline
    from wmr_symbolic.robot.scenarios import BUILTIN
    from wmr_symbolic.studies.c_export import bench_codegen
    from wmr_symbolic.studies.compare import bench_compare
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
