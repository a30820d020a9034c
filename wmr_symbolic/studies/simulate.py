"""Reports of closed-loop runs: per-scenario figures and metrics, the findings summary.

Deterministic files (figures, ``metrics.json``, ``summary.md``) carry no timing; wall-clock
figures go to ``timing.json`` beside them (not committed: they differ from run to run).
Floats in JSON are rounded to 10 significant digits, so last-bit differences between the JIT
and the virtual-machine evaluation do not change the files.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from wmr_symbolic.core.artifacts import commented_header, inputs_hash, json_text
from wmr_symbolic.core.artifacts import round_floats as _round
from wmr_symbolic.core.errors import ConfigError
from wmr_symbolic.core.tomlio import load_toml
from wmr_symbolic.robot.results import METRIC_KEYS, SimulationResult
from wmr_symbolic.robot.scenarios import BUILTIN, ScenarioConfig, scenario_from_mapping

TIMING_KEYS = ("wall_time", "realtime_factor")
FIGURES = ("trajectory", "position_errors", "velocity_errors", "weights", "disturbance", "torques")


def deterministic_metrics(result: SimulationResult) -> dict:
    return _round({k: v for k, v in result.metrics.items() if k not in TIMING_KEYS})


def write_scenario(stage, result: SimulationResult, *, prefix: str, command: str,
                   save_result: bool = True) -> None:
    """Figures, ``metrics.json`` (+ ``timing.json`` and the saved result) of one run."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    digest = inputs_hash({"config": result.config, "command": command})
    for name in FIGURES:
        fig = getattr(result, f"plot_{name}")()
        fig = fig.figure if hasattr(fig, "figure") and not hasattr(fig, "savefig") else fig
        fig.savefig(stage.path(f"{prefix}{name}.png"), dpi=90, metadata={"Software": None})
        plt.close(fig)
    stage.write_text(f"{prefix}metrics.json", json_text({
        "_generated_by": command, "_inputs_sha256": digest,
        "_keys": {k: v for k, v in METRIC_KEYS.items() if k not in TIMING_KEYS},
        "name": result.name, "metrics": deterministic_metrics(result), "config": _round(result.config)}))
    stage.write_text(f"{prefix}timing.json", json_text(_round(
        {k: result.metrics[k] for k in TIMING_KEYS})))
    if save_result:
        result.save(stage.path(f"{prefix}result.npz"))
        stage.path(f"{prefix}result.json")


def load_config(*, config=None, scenario=None) -> ScenarioConfig:
    """The scenario of a ``wmr simulate`` run: a built-in one, or a TOML file based on one.

    Parameters
    ----------
    config : str or os.PathLike, optional
        TOML scenario file (keys in :mod:`wmr_symbolic.robot.scenarios`); its ``base`` key, or
        else ``scenario``, names the built-in scenario it starts from.
    scenario : str, optional
        Built-in scenario name (default ``line_nominal``).

    Raises
    ------
    ConfigError
        For an unknown scenario name or a bad file.
    """
    if config:
        data = load_toml(config, "config file")
        if scenario and "base" not in data:
            data = {**data, "base": scenario}
        return scenario_from_mapping(data, source=f"config file {config!r}")
    name = scenario or "line_nominal"
    if name not in BUILTIN:
        raise ConfigError(f"--scenario: expected one of {', '.join(BUILTIN)}, found {name!r}")
    return BUILTIN[name]


def run_config(cfg: ScenarioConfig, *, jit: bool = True, progress=None) -> SimulationResult:
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    return WMRClosedLoop(cfg, jit=jit).simulate(progress=progress)


#: Tuning study on circle_disturbed: (label, controller changes).
TUNING = (
    ("paper alpha, R = I", {"R_diag": (1.0, 1.0)}),
    ("paper alpha, R = 0.1 I", {"R_diag": (0.1, 0.1)}),
    ("default (paper alpha, R = 0.01 I)", {}),
    ("R = 0.001 I", {"R_diag": (0.001, 0.001)}),
    ("alpha1 = 2.5", {"alpha1": 2.5}),
    ("alpha2 = 0 (no stabilizing term)", {"alpha2": 0.0}),
    ("critic frozen at W0", {"learning": False}),
    ("observer gain 5", {"observer_gain": 5.0}),
    ("compensate d_nominal (beyond the paper)", {"compensate_nominal": True}),
)


def tuning_study(*, base: str = "circle_disturbed", jit: bool = True, progress=None) -> list[dict]:
    rows = []
    cfg0 = BUILTIN[base]
    for label, changes in TUNING:
        cfg = replace(cfg0, controller=replace(cfg0.controller, **changes))
        r = run_config(cfg, jit=jit)
        m = r.metrics
        rows.append(_round({"label": label, "changes": {k: list(v) if isinstance(v, tuple) else v
                                                        for k, v in changes.items()},
                            "status": m["status"], "convergence_time": m["convergence_time"],
                            "final_error": m["final_error"], "peak_torque": m["peak_torque"],
                            "cost": m["cost"]}))
        if progress:
            progress()
    return rows


def convergence_check(*, name: str = "circle_disturbed", t_final: float = 10.0) -> dict:
    """Fixed-step RK4 at 1 kHz against adaptive CVODES (rtol = atol = 1e-10) on [0, t_final]."""
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    cfg = replace(BUILTIN[name], t_final=t_final)
    loop = WMRClosedLoop(cfg, jit=True)
    r = loop.simulate()
    samples = 100
    ref = loop.simulate_cvodes(rtol=1e-10, atol=1e-10, samples=samples)
    idx = np.linspace(0, cfg.steps, samples + 1).astype(int)
    Z = np.hstack([r.xp, r.W, r.eta, r.J[:, None]])[idx].T
    diff = np.abs(Z - ref)
    return _round({"scenario": name, "t_final": t_final, "dt": cfg.dt,
                   "max_abs_diff_pose": float(diff[0:3].max()),
                   "max_abs_diff_wheel_speeds": float(diff[3:5].max()),
                   "max_abs_diff_weights": float(diff[5:15].max()),
                   "max_abs_diff_observer": float(diff[15:17].max()),
                   "max_rel_diff_cost": float(diff[17].max() / max(abs(ref[17]).max(), 1e-300))})


def _fmt(v, spec=".3g"):
    return "—" if v is None else format(v, spec)


def summary_markdown(results: list[SimulationResult], tuning: list[dict], conv: dict, *,
                     command: str) -> str:
    digest = inputs_hash({"configs": [r.config for r in results], "tuning": [t["changes"] for t in tuning],
                          "command": command})
    o = [commented_header(command, digest, "md"), "# Closed-loop results: ADP + disturbance observer\n\n"]
    o.append("Default tuning: α1 = 0.25, α2 = 0.01 (the paper's), Q = diag(20, 20, 1, 1), "
             "R = diag(0.01, 0.01) (not given in the paper), λ = 1 s⁻¹, observer ρ(x) = 20 x2, "
             "tracked point L = a = 0.3 m, critic basis: the 10 quadratic monomials of x, "
             "W0 = (x1² + x2² + x3² + x4²) weights (uninformed start), 1 kHz RK4.\n\n")
    o.append("| scenario | status | convergence time [s] | final error [m] | RMS after conv. [m] "
             "| cost J | peak torque [N m] | observer RMS (last 10 s) |\n|---|---|---|---|---|---|---|---|\n")
    for r in results:
        m = r.metrics
        o.append(f"| {r.name} | {m['status']} | {_fmt(m['convergence_time'], '.3f')} | "
                 f"{_fmt(m['final_error'], '.2e')} | {_fmt(m['rms_error_after_convergence'], '.2e')} | "
                 f"{_fmt(m['cost'], '.4g')} | {_fmt(m['peak_torque'], '.3g')} | "
                 f"{_fmt(m['observer_error_rms_last_10s'], '.2e')} |\n")
    o.append("\nConvergence time: first time after which |e_p| stays below 2 cm. Figures per "
             "scenario in `simulate/<scenario>/` (trajectory, position and velocity errors as in "
             "the paper's Figures 3–6, critic weights, d̂ vs d, torques).\n\n")
    o.append("## Tuning study (circle with slip and disturbance)\n\n| variant | status | "
             "convergence time [s] | final error [m] | peak torque [N m] | cost J |\n|---|---|---|---|---|---|\n")
    for t in tuning:
        o.append(f"| {t['label']} | {t['status']} | {_fmt(t['convergence_time'], '.3f')} | "
                 f"{_fmt(t['final_error'], '.2e')} | {_fmt(t['peak_torque'], '.3g')} | "
                 f"{_fmt(t['cost'], '.4g')} |\n")
    o.append("\n## Is the fixed-step result converged?\n\n")
    o.append(f"RK4 at {1 / conv['dt']:.0f} Hz against CVODES (rtol = atol = 1e-10) on "
             f"{conv['scenario']}, 0–{conv['t_final']:g} s, 101 samples: max |Δpose| = "
             f"{conv['max_abs_diff_pose']:.2e}, max |Δwheel speed| = {conv['max_abs_diff_wheel_speeds']:.2e} rad/s, "
             f"max |ΔW| = {conv['max_abs_diff_weights']:.2e}, max |Δη| = {conv['max_abs_diff_observer']:.2e}, "
             f"max relative ΔJ = {conv['max_rel_diff_cost']:.2e}.\n")
    return "".join(o)


def write_simulation_reports(*, out_dir, jit: bool = True, quiet: bool = False,
                             command: str = "wmr all") -> list[SimulationResult]:
    """Every built-in scenario, the tuning study and the convergence check into ``out_dir``.

    Writes ``simulate/<scenario>/...``, ``metrics.json`` (all scenarios) and ``summary.md``.
    """
    from wmr_symbolic.core.artifacts import staged_output
    from wmr_symbolic.core.progress import Progress
    bar = Progress(len(BUILTIN) + len(TUNING) + 1, "closed-loop runs", enabled=not quiet)
    with staged_output(out_dir) as stage:
        results = []
        for name, cfg in BUILTIN.items():
            r = run_config(cfg, jit=jit)
            results.append(r)
            write_scenario(stage, r, prefix=f"simulate/{name}/", command=command)
            bar.update(note=name)
        tuning = tuning_study(jit=jit, progress=lambda: bar.update(note="tuning"))
        conv = convergence_check()
        bar.update(note="CVODES check")
        digest = inputs_hash({"configs": [r.config for r in results], "command": command})
        stage.write_text("metrics.json", json_text({
            "_generated_by": command, "_inputs_sha256": digest,
            "_keys": {"scenarios": "metrics per built-in scenario (keys as in simulate/*/metrics.json)",
                      "tuning": "tuning study on circle_disturbed",
                      "convergence_check": "RK4 1 kHz vs CVODES on circle_disturbed, 0-10 s"},
            "scenarios": {r.name: deterministic_metrics(r) for r in results},
            "tuning": tuning, "convergence_check": conv}))
        stage.write_text("summary.md", summary_markdown(results, tuning, conv, command=command))
    return results
