"""Speed figures of the closed loops and the sweeps (``wmr bench``; run-dependent, not committed).

:func:`bench_batch` times the batched closed loop in this process, :func:`bench_baseline` the
JIT-compiled closed loop against the numpy/scipy baseline, :func:`benchmark_scaling` the
throughput of any sweep run function on LocalClusters of different sizes, :func:`bench_sweep`
that of the WMR sweep, and :func:`bench_roa` the whole ``wmr roa`` study.  The runner is
:mod:`wmr_symbolic.studies.bench`.
"""

from __future__ import annotations

import os
import tempfile
import time
from dataclasses import replace
from numbers import Integral

import numpy as np

from wmr_symbolic.core.checks import check_real
from wmr_symbolic.core.errors import ConfigError, ParameterError
from wmr_symbolic.engines.sweep import _batches, _run_batch
from wmr_symbolic.engines.sweep_spec import RunItem
from wmr_symbolic.robot.baseline import simulate_baseline
from wmr_symbolic.robot.batch import BatchedClosedLoop
from wmr_symbolic.robot.scenarios import BUILTIN, ScenarioConfig
from wmr_symbolic.studies.roa import ROASettings, write_roa_reports
from wmr_symbolic.studies.robustness import run_closed_loop_batch, scenario_config

__all__ = ["bench_batch", "bench_baseline", "benchmark_scaling", "bench_sweep", "bench_roa"]


def bench_batch(*, n_runs: int = 64, t_final: float = 10.0, width: int = 2,
                scenario: str = "circle_disturbed", repeats: int = 3) -> dict:
    """Throughput of the batched loop in this process (one core), against the single loop.

    Builds the loop of the built-in ``scenario`` and compiles it (timed apart), then simulates
    ``n_runs`` distinct runs (mass error 0.8 ... 1.2, headings ±0.5 rad: all finish) of
    ``t_final`` seconds at the scenario's ``dt``, ``repeats`` times (the quickest counts).  In
    the same call, the single compiled loop (:class:`~wmr_symbolic.robot.closedloop.
    WMRClosedLoop`, JIT) runs one of those runs, ``repeats`` times: its trajectory alone (the
    compiled fold, no result object) and :meth:`~wmr_symbolic.robot.closedloop.WMRClosedLoop.
    simulate` (with the metrics, as the batch gives them).

    Returns
    -------
    dict
        ``runs_per_s`` (wall clock), ``runs_per_cpu_s`` (per core: CPU time of this process,
        insensitive to other load on the machine), ``compile_s``, ``n_runs``, ``t_final``,
        ``steps``, ``n_ok``; ``single_run_cpu_s`` and ``single_simulate_cpu_s`` (CPU seconds
        of one run of the single loop: trajectory, and with its result) and
        ``single_runs_per_cpu_s``; ``per_run_speedup``: single-loop trajectory time over the
        batch's CPU time per run (>= 1: a batched run costs no more than a run alone).
    """
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    if isinstance(n_runs, bool) or not isinstance(n_runs, Integral) or n_runs < 1:
        raise ParameterError(f"n_runs: expected an integer >= 1, found {n_runs!r}")
    if isinstance(repeats, bool) or not isinstance(repeats, Integral) or repeats < 1:
        raise ParameterError(f"repeats: expected an integer >= 1, found {repeats!r}")
    base = replace(BUILTIN[scenario], t_final=float(t_final))
    loop = BatchedClosedLoop(base, width=width)
    compile_s = loop.warm_up()
    u = np.linspace(0.0, 1.0, n_runs)
    cfgs = [replace(base, plant_scale=(("m_G", 0.8 + 0.4 * a),),
                    pose0=(base.pose0[0], base.pose0[1], base.pose0[2] - 0.5 + a)) for a in u]
    inputs = loop.inputs_for(cfgs)
    cpu = wall = float("inf")
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        res = loop.simulate(inputs=inputs, t_final=float(t_final))
        cpu, wall = min(cpu, time.process_time() - c0), min(wall, time.perf_counter() - w0)
    single = WMRClosedLoop(cfgs[n_runs // 2], jit=True)
    single.trajectory()   # warm: the fold of its chunk length is built once
    traj = sim = float("inf")
    for _ in range(repeats):
        c0 = time.process_time()
        single.trajectory()
        traj = min(traj, time.process_time() - c0)
        c0 = time.process_time()
        single.simulate()
        sim = min(sim, time.process_time() - c0)
    return {"runs_per_s": n_runs / wall, "runs_per_cpu_s": n_runs / cpu, "compile_s": compile_s,
            "n_runs": n_runs, "t_final": float(t_final), "steps": int(round(t_final / base.dt)),
            "n_ok": int(np.sum(res.status == "ok")), "single_run_cpu_s": traj,
            "single_simulate_cpu_s": sim, "single_runs_per_cpu_s": 1.0 / traj,
            "per_run_speedup": traj / (cpu / n_runs)}


def bench_baseline(config: ScenarioConfig, *, method: str = "RK45", rtol: float = 1e-8,
                   atol: float = 1e-10) -> dict:
    """Wall time of the CasADi JIT closed loop vs the numpy/scipy baseline, one run each.

    Parameters
    ----------
    config : ScenarioConfig
        Scenario (default controller options); its ``t_final`` is used as given (30 s for the
        built-in scenarios).
    method, rtol, atol
        Passed to :func:`~wmr_symbolic.robot.baseline.simulate_baseline`.

    Returns
    -------
    dict
        ``scenario``, ``t_final``, ``dt``; ``casadi_wall_time`` (the JIT RK4 loop,
        ``SimulationResult.metrics["wall_time"]``, build and compilation excluded),
        ``casadi_build_time`` (construction incl. JIT compilation), ``casadi_status``;
        ``baseline_wall_time`` (``solve_ivp`` only), ``baseline_build_time``, ``baseline_nfev``,
        ``baseline_status``; ``ratio`` = baseline / CasADi wall time; ``max_abs_diff`` (over all
        18 states) and ``max_abs_diff_blocks`` ({xp, W, eta, J}) at the common sample times;
        ``common_samples``.
    """
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    tb = time.perf_counter()
    loop = WMRClosedLoop(config, jit=True)
    _ = loop.fns.step   # built (and JIT-compiled) in the constructor
    casadi_build = time.perf_counter() - tb
    res = loop.simulate()
    base = simulate_baseline(config, method=method, rtol=rtol, atol=atol, t_eval=res.t)
    K = min(len(res.t), len(base["t"]))
    Zc = np.hstack([res.xp[:K], res.W[:K], res.eta[:K], res.J[:K, None]])
    diff = np.abs(Zc - base["z"][:K])
    blocks = {"xp": slice(0, 5), "W": slice(5, 15), "eta": slice(15, 17), "J": slice(17, 18)}
    cw, bw = float(res.metrics["wall_time"]), float(base["wall_time"])
    return dict(scenario=config.name, t_final=config.t_final, dt=config.dt,
                casadi_wall_time=cw, casadi_build_time=casadi_build, casadi_status=res.status,
                baseline_wall_time=bw, baseline_build_time=base["build_time"],
                baseline_nfev=base["nfev"], baseline_status=base["status"],
                baseline_method=method, ratio=bw / cw if cw > 0 else float("inf"),
                max_abs_diff=float(diff.max()) if K else None,
                max_abs_diff_blocks={k: float(diff[:, s].max()) for k, s in blocks.items()},
                common_samples=int(K))


def _warmup(run_fn, inputs, vectorized: bool = False) -> bool:
    """Run one run on a worker so imports and caches are warm before timing (result ignored)."""
    _run_batch(run_fn, [RunItem(index=0, run_id="warmup", sample=None, inputs=dict(inputs))],
               vectorized)
    return True


def benchmark_scaling(run_fn: Callable[[dict], dict], inputs_list: Sequence[dict], *,
                      workers: Sequence[int] = (1, 2), batch_size: int = 1,
                      vectorized: bool = False) -> dict:
    """Measure sweep throughput on LocalClusters of different sizes.

    For each worker count a LocalCluster (processes, one thread per worker) is started, every
    worker runs one warm-up run, then all ``inputs_list`` runs are timed (wall clock, from submit
    to the last result).

    Parameters
    ----------
    run_fn : callable
        Top-level ``run_fn(inputs) -> dict``.
    inputs_list : sequence of dict
        Inputs of the timed runs (non-empty).
    workers : sequence of int
        Worker counts to measure.
    batch_size : int
        Runs per task.
    vectorized : bool
        ``run_fn`` takes a batch (see :func:`run_sweep`).

    Returns
    -------
    dict
        ``workers``, ``runs_per_s`` (per worker count), ``speedup`` (relative to the first worker
        count), ``efficiency`` (speedup divided by the worker ratio, 1.0 = perfect scaling),
        ``n_runs``, ``n_failed`` (runs whose status was not ok, per worker count), ``n_cores``.
    """
    from distributed import Client, LocalCluster
    inputs_list = [dict(x) for x in inputs_list]
    if not inputs_list:
        raise ConfigError("inputs_list: expected at least one run, found none")
    ws = list(workers)
    if not ws or any(isinstance(w, bool) or not isinstance(w, Integral) or w < 1 for w in ws):
        raise ConfigError(f"workers: expected a non-empty list of integers >= 1, found {workers!r}")
    if isinstance(batch_size, bool) or not isinstance(batch_size, Integral) or batch_size < 1:
        raise ConfigError(f"batch_size: expected an integer >= 1, found {batch_size!r}")
    items = [RunItem(index=i, run_id=f"bench{i}", sample=None, inputs=x)
             for i, x in enumerate(inputs_list)]
    rates, failed = [], []
    for w in ws:
        with LocalCluster(n_workers=w, threads_per_worker=1, processes=True,
                          dashboard_address=":0") as cluster, Client(cluster) as client:
            client.wait_for_workers(w)
            client.run(_warmup, run_fn, inputs_list[0], vectorized)
            t0 = time.perf_counter()
            bs = _batches(items, batch_size)
            futs = client.map(_run_batch, [run_fn] * len(bs), bs, [vectorized] * len(bs),
                              pure=False)
            rows = [r for batch in client.gather(futs) for r in batch]
            dt = time.perf_counter() - t0
        rates.append(len(items) / dt if dt > 0 else float(len(items)))
        failed.append(sum(r["status"] != "ok" for r in rows))
    speedup = [r / rates[0] for r in rates]
    efficiency = [s / (w / ws[0]) for s, w in zip(speedup, ws)]
    return {"workers": ws, "runs_per_s": rates, "speedup": speedup, "efficiency": efficiency,
            "n_runs": len(items), "n_failed": failed, "n_cores": os.cpu_count()}


def _bench_inputs(n_runs: int, t_final: float, jit: bool) -> list[dict]:
    """Distinct configurations (like a real sweep: no cache hits)."""
    return [{"scenario": "circle_disturbed", "mass_scale": 0.8 + 0.4 * i / max(n_runs - 1, 1),
             "t_final": float(t_final), "jit": jit} for i in range(n_runs)]


def _closed_loop_per_config(inputs: dict) -> float:
    """Seconds of the pre-batch path for one run: build a WMRClosedLoop, simulate, metrics."""
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    cfg, jit = scenario_config(inputs)
    t0 = time.perf_counter()
    WMRClosedLoop(cfg, jit=jit).simulate()
    return time.perf_counter() - t0


def bench_sweep(*, n_runs: int = 256, t_final: float = 10.0, workers=(1, 2),
                batch_size: int = 64, before: bool = True) -> dict:
    """Sweep throughput: batched runs per core, 1 -> 2 worker scaling, and the per-config path.

    * ``per_core``: :func:`bench_batch` in this process (runs per
      CPU second = per core, and per wall second; compile time apart).
    * scaling: :func:`benchmark_scaling` of
      :func:`~wmr_symbolic.studies.robustness.run_closed_loop_batch` with ``n_runs`` distinct configurations
      (``circle_disturbed``, mass model error 0.8 ... 1.2, ``t_final`` seconds each, JIT) in
      batches of ``batch_size`` on LocalClusters of ``workers`` workers, after one warm-up run
      per worker (model build and compile excluded).
    * ``before`` (optional): seconds per run of the pre-batch path (one ``WMRClosedLoop`` built,
      compiled and simulated per configuration), JIT and VM, two distinct runs each.

    Returns
    -------
    dict
        ``workers``, ``runs_per_s``, ``speedup``, ``efficiency`` (speedup / worker ratio),
        ``n_runs``, ``n_failed``, ``n_cores``, ``t_final``, ``batch_size``, ``per_core`` and
        ``per_run_s`` (``jit``, ``vm``: the per-config path; empty without ``before``).
    """
    if isinstance(n_runs, bool) or not isinstance(n_runs, Integral) or n_runs < 1:
        raise ConfigError(f"n_runs: expected an integer >= 1, found {n_runs!r}")
    t_final = check_real(t_final, "t_final", positive=True)
    out = benchmark_scaling(run_closed_loop_batch, _bench_inputs(n_runs, t_final, True),
                            workers=workers, batch_size=batch_size, vectorized=True)
    out["t_final"] = t_final
    out["batch_size"] = batch_size
    out["per_core"] = bench_batch(n_runs=min(n_runs, 128), t_final=t_final)
    per_run = {}
    if before:
        for label, jit in (("jit", True), ("vm", False)):
            items = [dict(x, mass_scale=x["mass_scale"] + 0.01 * (1 + jit))
                     for x in _bench_inputs(2, t_final, jit)]
            per_run[label] = sum(_closed_loop_per_config(x) for x in items) / len(items)
    out["per_run_s"] = per_run
    return out


def bench_roa(*, workers: int = 2, settings: ROASettings | None = None) -> dict:
    """Wall time of the whole ``wmr roa`` study (the ``wmr all`` step) into a temporary folder.

    Includes starting a LocalCluster of ``workers`` workers, the model build and the compiles
    on every worker, both sweeps and the reports.

    Returns
    -------
    dict
        ``wall_s``, ``workers``, ``n_map_runs``, ``n_montecarlo_runs``, ``runs_per_s``.
    """
    settings = settings or ROASettings()
    with tempfile.TemporaryDirectory(prefix="wmr-bench-roa-") as tmp:
        t0 = time.perf_counter()
        roa, mc, *ablation = write_roa_reports(out_dir=tmp, settings=settings, workers=workers,
                                               quiet=True)
        wall = time.perf_counter() - t0
    n_abl = sum(a.counts["n_runs"] for a in ablation)
    n = roa.counts["n_runs"] + mc.counts["n_runs"] + n_abl
    return {"wall_s": wall, "workers": workers, "n_map_runs": roa.counts["n_runs"],
            "n_montecarlo_runs": mc.counts["n_runs"], "n_ablation_runs": n_abl,
            "runs_per_s": n / wall}
