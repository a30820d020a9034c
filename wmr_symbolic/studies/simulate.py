"""Reports of closed-loop runs: per-scenario figures and metrics, the findings summary.

Deterministic files (figures, ``metrics.json``, ``summary.md``) carry no timing; wall-clock
figures go to ``timing.json`` beside them (not committed: they differ from run to run).
Floats in JSON are rounded to 10 significant digits, so last-bit differences between the JIT
and the virtual-machine evaluation do not change the files.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from wmr_symbolic.core.artifacts import (
    commented_header,
    inputs_hash,
    json_text,
    new_figure,
    save_png,
)
from wmr_symbolic.core.artifacts import round_floats as _round
from wmr_symbolic.core.errors import WMRInputError
from wmr_symbolic.core.progress import check_progress, report
from wmr_symbolic.robot.outcome import OUTCOME_TEXT
from wmr_symbolic.robot.results import (
    METRIC_KEYS,
    SimulationResult,
    envelope_indices,
    reached_metrics,
)
from wmr_symbolic.robot.scenarios import (
    BUILTIN,
    PRESETS,
    SMALL_BOX,
    ScenarioConfig,
    load_config,
    with_preset,
)

TIMING_KEYS = ("wall_time", "realtime_factor")
FIGURES = ("trajectory", "position_errors", "velocity_errors", "weights", "disturbance", "torques")


def deterministic_metrics(result: SimulationResult) -> dict:
    return _round({k: v for k, v in result.metrics.items() if k not in TIMING_KEYS})


#: Keys of the ``excitation`` block of ``metrics.json`` (why a run learns or not).
EXCITATION_KEYS = {
    "trajectory_min_eig_final": "lambda_min of int sigma sigma'/(1 + sigma'sigma)^2 dt along the "
                                "trajectory at t_final (sigma of law (18)); it stops growing "
                                "when the run stops exciting the critic",
    "extrapolation_min_eig_min": "min over time of lambda_min(sum_i omega_i omega_i'/rho_i^2) over "
                                 "the extrapolation states (rank condition); null without "
                                 "extrapolation",
    "weight_error_final": "|W(t_final) - W_LQR| / |W_LQR| (quadratic-basis LQR weights of system "
                          "(9) at omega_ref)",
    "weight_error_at_5s": "the same at t = 5 s",
    "time_within_5pct": "first time [s] after which the weight error stays below 5 %; null if "
                        "never",
    "no_lqr_design": "why the three weight-error quantities are null (no LQR design of the "
                     "scenario, e.g. at L = 0), or null when they are computed",
    "sample_period": "period [s] of the samples the diagnostics are computed on",
}


def lqr_reference(cfg: ScenarioConfig):
    """The LQR weights the critic of ``cfg`` is compared with, or why there are none.

    The LQR design of system (9) linearised at x = 0 (:func:`~wmr_symbolic.studies.
    benchmark_problem.lqr_design`) needs an input on every mode: ``g_u(0)`` has full rank
    exactly when det κ(x = 0) = −r² L/(2b) ≠ 0, i.e. for a tracked-point offset L ≠ 0.  At the
    paper's literal L = 0 no design exists ((A, B) is not stabilizable), and the quantities
    that compare with it are not computed (null in the reports, with this reason).

    Returns
    -------
    (numpy.ndarray or None, str or None)
        ``(W_LQR, None)`` (the LQR weights in the basis of ``cfg``'s critic, shape (N,): on
        the quadratic monomials, zero elsewhere), or ``(None, reason)``.
    """
    from wmr_symbolic.robot.model import build_model
    from wmr_symbolic.studies.benchmark_problem import lqr_design
    det0 = float(build_model().det_kappa(np.zeros(4), cfg.params.vector()))
    if det0 == 0.0:
        return None, (f"no LQR design to compare with: det κ(x = 0) = −r² L/(2b) = 0 at L = "
                      f"{cfg.params.L:g} m, so (A, B) of system (9) at x = 0 is not stabilizable")
    design = lqr_design(cfg)
    if cfg.controller.critic.quadratic:
        return design.weights, None
    from wmr_symbolic.robot.critic import basis_of
    return basis_of(cfg.controller.critic).weights_from_matrix(design.P), None


#: Quantities of :data:`EXCITATION_KEYS` that compare with the LQR weights (null without them).
NEEDS_LQR = ("weight_error_final", "weight_error_at_5s", "time_within_5pct")


def excitation(result: SimulationResult, cfg: ScenarioConfig, *, every: int = 10):
    """Excitation diagnostics of one closed-loop run, computed post hoc.

    Parameters
    ----------
    result : SimulationResult
        The run (finite part).
    cfg : ScenarioConfig
        Its scenario (the critic's model, the LQR weights of its benchmark problem).
    every : int
        Use every ``every``-th sample.

    Returns
    -------
    (dict, wmr_symbolic.engines.excitation.ExcitationDiagnostics)
        The summary of :data:`EXCITATION_KEYS` and the time series.  Without an LQR design
        (:func:`lqr_reference`) the :data:`NEEDS_LQR` quantities are None and the summary's
        ``no_lqr_design`` says why.
    """
    from wmr_symbolic.engines.excitation import excitation_diagnostics
    from wmr_symbolic.robot.control import controller_parts
    adp, _ = controller_parts(cfg)
    W_ref, no_lqr = lqr_reference(cfg)
    idx = np.arange(0, len(result.t), every)
    dg = excitation_diagnostics(adp, t=result.t[idx], x=result.x[idx], W=result.W[idx],
                                w=result.pose_rate[idx, 2:3], W_ref=W_ref)
    summary = {"trajectory_min_eig_final": float(dg.trajectory_min_eig[-1]),
               "extrapolation_min_eig_min": (None if dg.extrapolation_min_eig is None
                                             else float(dg.extrapolation_min_eig.min())),
               **dict.fromkeys(NEEDS_LQR), "no_lqr_design": no_lqr,
               "sample_period": float(cfg.dt * every)}
    err = dg.weight_error
    if err is not None:
        above = np.flatnonzero(err >= 0.05)
        if above.size == 0:
            t5 = float(dg.t[0])
        elif above[-1] + 1 < err.size:
            t5 = float(dg.t[above[-1] + 1])
        else:
            t5 = None
        i5 = int(np.searchsorted(dg.t, 5.0))
        summary.update(weight_error_final=float(err[-1]),
                       weight_error_at_5s=float(err[i5]) if i5 < err.size else None,
                       time_within_5pct=t5)
    return summary, dg


def plot_excitation(dg, *, title: str, no_reference: str | None = None):
    """λ_min of the information matrices and the weight error over time (one figure).

    Parameters
    ----------
    dg : wmr_symbolic.engines.excitation.ExcitationDiagnostics
        The diagnostics of one run.
    title : str
        Figure title.
    no_reference : str, optional
        Why ``dg`` has no weight error (no LQR design to compare with): written into the right
        panel instead of the curve.  Required exactly when ``dg.weight_error`` is None.

    Returns
    -------
    matplotlib.figure.Figure
        Left: λ_min of the trajectory information [σ̂²·s] (left axis) and, with extrapolation,
        of the extrapolation information [ω²] (right axis, another unit); right: the relative
        weight error against LQR [1].  Every line is in a legend.
    """
    if (dg.weight_error is None) != (no_reference is not None):
        raise WMRInputError("no_reference: expected a reason exactly when the diagnostics have "
                            f"no weight error, found {no_reference!r} with weight_error "
                            f"{'absent' if dg.weight_error is None else 'present'}")
    fig = new_figure(figsize=(10, 3.4), layout="constrained")
    axs = fig.subplots(1, 2)
    def positive(y):  # a log axis shows the samples where the eigenvalue is > 0
        keep = np.flatnonzero(y > 0)
        keep = keep[envelope_indices(y[keep])] if keep.size else keep
        return dg.t[keep], y[keep]

    twin = dg.extrapolation_min_eig is not None
    lines = axs[0].semilogy(*positive(dg.trajectory_min_eig), "C0",
                            label="λ_min along the trajectory" + (" (left axis)" if twin else ""))
    axs[0].set_ylabel("λ_min trajectory info [σ̂²·s]")
    if twin:
        right = axs[0].twinx()
        lines += right.semilogy(*positive(dg.extrapolation_min_eig), "C1",
                                label="λ_min over the extrapolation states (right axis)")
        right.set_ylabel("λ_min extrapolation info [ω²]")
    axs[0].legend(lines, [ln.get_label() for ln in lines], fontsize=8, loc="lower right")
    axs[0].set_xlabel("time t [s]")
    axs[1].set_xlabel("time t [s]")
    axs[1].set_ylabel("weight error [1]")
    if dg.weight_error is None:
        import textwrap
        axs[1].text(0.5, 0.5, textwrap.fill(no_reference, 60), ha="center", va="center",
                    fontsize=8, transform=axs[1].transAxes)
        axs[1].set_xticks([])
        axs[1].set_yticks([])
    else:
        axs[1].semilogy(*positive(dg.weight_error), "C0", label="|W − W_LQR| / |W_LQR|")
        axs[1].axhline(0.05, color="k", lw=0.8, ls="--", label="5 %")
        axs[1].legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.get_layout_engine().set(wspace=0.08)
    return fig


def write_scenario(stage, result: SimulationResult, *, prefix: str, command: str,
                   save_result: bool = True, cfg: ScenarioConfig | None = None) -> dict | None:
    """Figures, ``metrics.json`` (+ ``timing.json`` and the saved result) of one run.

    With ``cfg`` (the run's scenario) the excitation diagnostics are added: an
    ``excitation`` block in ``metrics.json``, ``excitation.png`` and (with the saved result)
    ``excitation.npz``.

    Returns
    -------
    dict or None
        The excitation summary (:data:`EXCITATION_KEYS`), None without ``cfg``.
    """
    digest = inputs_hash({"config": result.config, "command": command})
    for name in FIGURES:
        fig = getattr(result, f"plot_{name}")()
        fig = fig.figure if hasattr(fig, "figure") and not hasattr(fig, "savefig") else fig
        save_png(fig, stage.path(f"{prefix}{name}.png"), dpi=90)
    doc = {"_generated_by": command, "_inputs_sha256": digest,
           "_keys": {k: v for k, v in METRIC_KEYS.items() if k not in TIMING_KEYS},
           "name": result.name, "metrics": deterministic_metrics(result)}
    if cfg is not None:
        summary, dg = excitation(result, cfg)
        doc["_keys"] = {**doc["_keys"], "excitation": EXCITATION_KEYS}
        doc["excitation"] = _round(summary)
        fig = plot_excitation(dg, title=f"{result.name}: excitation and weight error",
                              no_reference=summary["no_lqr_design"])
        save_png(fig, stage.path(f"{prefix}excitation.png"), dpi=90)
        if save_result:
            np.savez(stage.path(f"{prefix}excitation.npz"), **dg.arrays())
    doc["config"] = _round(result.config)
    stage.write_text(f"{prefix}metrics.json", json_text(doc))
    stage.write_text(f"{prefix}timing.json", json_text(_round(
        {k: result.metrics[k] for k in TIMING_KEYS})))
    if save_result:
        result.save(stage.path(f"{prefix}result.npz"))
        stage.path(f"{prefix}result.json")
    return doc.get("excitation")


def small_box_config() -> ScenarioConfig:
    """line_nominal with the learned law over a small box about x = 0 (``SMALL_BOX``).

    Its critic converges to the LQR weights (within 5 % by t = 5 s with radius
    <= 0.02); ``wmr all`` reports it beside the presets as ``line_nominal_learned_small_box``.
    """
    cfg = with_preset(BUILTIN["line_nominal"], "learned")
    return replace(cfg, name="line_nominal_learned_small_box",
                   controller=replace(cfg.controller, extrapolation=SMALL_BOX))


def simulation_configs() -> list[ScenarioConfig]:
    """The runs of :func:`write_simulation_reports`, in the order of its reports: every
    built-in scenario with every controller preset (:data:`PRESETS`), then
    :func:`small_box_config`.  Run ``<name>`` is written to ``simulate/<name>/``."""
    cfgs = [with_preset(cfg0, preset) for cfg0 in BUILTIN.values() for preset in PRESETS]
    cfgs.append(small_box_config())
    return cfgs


@dataclass(frozen=True, kw_only=True)
class SavedRun:
    """What the summary of :func:`write_summary` reads of one run, as its ``metrics.json``
    holds it (a :class:`~wmr_symbolic.robot.results.SimulationResult` has the same
    attributes).

    Attributes
    ----------
    name : str
        The run (its folder ``simulate/<name>/``).
    config : dict
        Its scenario (``ScenarioConfig.to_dict()``, floats rounded to 10 digits).
    metrics : dict
        Its deterministic metrics (:data:`~wmr_symbolic.robot.results.METRIC_KEYS` without the
        timings, rounded to 10 digits).
    excitation : dict or None
        Its excitation summary (:data:`EXCITATION_KEYS`).
    """

    name: str
    config: dict
    metrics: dict
    excitation: dict | None

    @classmethod
    def load(cls, folder) -> "SavedRun":
        """The run written by :func:`write_scenario` into ``folder`` (its ``metrics.json``).

        Raises
        ------
        ConfigError
            If ``folder/metrics.json`` is missing or lacks a key the summary reads.
        """
        import json

        from wmr_symbolic.core.errors import ConfigError
        path = Path(folder) / "metrics.json"
        if not path.is_file():
            raise ConfigError(f"{str(path)!r}: expected the metrics.json of a run, found none")
        doc = json.loads(path.read_text(encoding="utf-8"))
        missing = [k for k in ("name", "config", "metrics") if k not in doc]
        if missing:
            raise ConfigError(f"{str(path)!r}: expected the keys name, config and metrics, "
                              f"found no {', '.join(missing)}")
        return cls(name=doc["name"], config=doc["config"], metrics=doc["metrics"],
                   excitation=doc.get("excitation"))


def run_config(cfg: ScenarioConfig, *, jit: bool = True, progress=None,
               build_cache=None) -> SimulationResult:
    """One closed-loop run (``build_cache``: keep and reuse the compiled step there)."""
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    return WMRClosedLoop(cfg, jit=jit, build_cache=build_cache).simulate(progress=progress)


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


def tuning_configs(*, base: str = "circle_disturbed") -> list[ScenarioConfig]:
    """The scenarios of the tuning study (:data:`TUNING` applied to ``base``)."""
    cfg0 = BUILTIN[base]
    return [replace(cfg0, controller=replace(cfg0.controller, **changes)) for _, changes in TUNING]


def run_configs(cfgs, *, jit: bool = True, workers: int = 1, progress=None) -> list:
    """:func:`run_config` for several scenarios, in forked worker processes if ``workers > 1``.

    The results are those of the serial runs, in the order given (every run is independent
    and deterministic).  ``progress`` (a :class:`~wmr_symbolic.core.progress.Reporter`) gets
    ``update(1, name)`` as each run finishes.
    """
    cfgs = list(cfgs)
    return _in_parallel([(run_config, (c,), {"jit": jit}, c.name) for c in cfgs],
                        workers=workers, progress=progress)


def _in_parallel(calls, *, workers: int, progress=None) -> list:
    """:func:`~wmr_symbolic.core.parallel.in_forked_processes` after deriving the model, which
    the forked workers then inherit instead of each deriving it."""
    from wmr_symbolic.core.parallel import in_forked_processes
    from wmr_symbolic.robot.model import build_model
    if workers > 1:
        build_model()
    return in_forked_processes(calls, workers=workers, progress=progress)


def _run_and_write(cfg: ScenarioConfig, *, root, prefix: str, command: str, jit: bool,
                   build_cache=None):
    """Run one scenario and write its files into the staging folder ``root`` (a worker task of
    :func:`write_simulation_reports`); returns the result, the excitation summary and the
    files written (for the parent's :class:`~wmr_symbolic.core.artifacts.Stage`)."""
    from wmr_symbolic.core.artifacts import Stage
    result = run_config(cfg, jit=jit, build_cache=build_cache)
    stage = Stage(Path(root))
    summary = write_scenario(stage, result, prefix=prefix, command=command, cfg=cfg,
                             save_result=False)
    return result, summary, stage.files


def tuning_study(*, base: str = "circle_disturbed", jit: bool = True, progress=None,
                 results=None) -> list[dict]:
    """Rows of the tuning study; ``results`` are the runs of :func:`tuning_configs` if done.

    Each row has the variant's ``label`` and ``changes``, its ``status``, ``outcome``,
    ``failure`` and ``t_end`` (:data:`~wmr_symbolic.robot.results.METRIC_KEYS`), and its
    ``convergence_time``, ``final_error``, ``peak_torque`` and ``running_cost``: None for a
    stopped run, which did not reach them (:func:`~wmr_symbolic.robot.results.reached_metrics`).
    """
    check_progress(progress)
    rows = []
    cfgs = tuning_configs(base=base)
    for i, ((label, changes), cfg) in enumerate(zip(TUNING, cfgs)):
        r = results[i] if results is not None else run_config(cfg, jit=jit)
        m = reached_metrics(r.metrics)
        rows.append(_round({"label": label, "changes": {k: list(v) if isinstance(v, tuple) else v
                                                        for k, v in changes.items()},
                            **{k: m[k] for k in ("status", "outcome", "failure", "t_end",
                                                 "convergence_time", "final_error",
                                                 "peak_torque", "running_cost")}}))
        report(progress, 1, label)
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


#: The cost the reports of ``wmr simulate`` give, and how it relates to ``wmr compare``'s J.
RUNNING_COST_TEXT = ("Running cost = ∫₀ᵀ xᵀQx + u_rᵀRu_r dt of the run as configured "
                     "(`running_cost` in `metrics.json`). `wmr compare` scores the same "
                     "scenario with J = running cost + x(T)ᵀPx(T) (LQR P) and runs it with "
                     "compensate_nominal = true, so its J is not this column; the tuning row "
                     "\"compensate d_nominal\" is the compare's configuration, and its running "
                     "cost is the compare's running cost.")


def _stopped_note(rows) -> str:
    """One line per stopped run (``(name, metrics)`` pairs): the failure that stopped it."""
    stopped = [(name, m) for name, m in rows if m["status"] != "ok"]
    if not stopped:
        return ""
    return ("\nStopped runs (their quantities after the stop are not reached: \"—\"): "
            + "; ".join(f"{name}: {m['failure']}" for name, m in stopped) + ".\n")


def summary_markdown(results: list[SimulationResult], tuning: list[dict], conv: dict, *,
                     command: str, excitation: dict | None = None) -> str:
    """``summary.md``: the runs with their outcome, the excitation diagnostics, the tuning
    study and the convergence check (a stopped run shows "—" for what it did not reach)."""
    digest = inputs_hash({"configs": [r.config for r in results], "tuning": [t["changes"] for t in tuning],
                          "command": command})
    o = [commented_header(command, digest, "md"), "# Closed-loop results: ADP + disturbance observer\n\n"]
    o.append("Default tuning: α1 = 0.25, α2 = 0.01 (the paper's), Q = diag(20, 20, 1, 1), "
             "R = diag(0.01, 0.01) (not given in the paper), λ = 1 s⁻¹, observer ρ(x) = 20 x2, "
             "tracked point L = a = 0.3 m, critic basis: the 10 quadratic monomials of x, "
             "W0 = (x1² + x2² + x3² + x4²) weights (uninformed start), 1 kHz RK4.\n\n")
    o.append("Presets: " + "; ".join(f"`{k}` = {v[0]}" for k, v in PRESETS.items()) + ".\n\n")
    o.append("| scenario | preset | outcome | convergence time [s] | final error [m] | RMS after "
             "conv. [m] | running cost | peak torque [N m] | observer RMS (last 10 s) [m/s²] |\n"
             "|---|---|---|---|---|---|---|---|---|\n")
    for r in results:
        m = reached_metrics(r.metrics)
        o.append(f"| {r.name} | {r.config.get('preset', 'paper')} | {m['outcome']} | "
                 f"{_fmt(m['convergence_time'], '.3f')} | "
                 f"{_fmt(m['final_error'], '.2e')} | {_fmt(m['rms_error_after_convergence'], '.2e')} | "
                 f"{_fmt(m['running_cost'], '.4g')} | {_fmt(m['peak_torque'], '.3g')} | "
                 f"{_fmt(m['observer_error_rms_last_10s'], '.2e')} |\n")
    o.append(f"\nOutcome: {OUTCOME_TEXT}.\n")
    o.append(_stopped_note((r.name, r.metrics) for r in results))
    o.append(f"\n{RUNNING_COST_TEXT}\n")
    if excitation:
        o.append("\n## Does the critic learn? (excitation diagnostics)\n\n"
                 "| scenario | weight error at 5 s | final weight error | within 5 % of LQR from "
                 "[s] | λ_min trajectory info (final) | λ_min extrapolation info (min) |\n"
                 "|---|---|---|---|---|---|\n")
        no_lqr = []
        for r in results:
            e = excitation.get(r.name)
            if e is None:
                continue
            if e.get("no_lqr_design"):
                no_lqr.append(f"{r.name}: {e['no_lqr_design']}")
            o.append(f"| {r.name} | {_fmt(e['weight_error_at_5s'], '.3g')} | "
                     f"{_fmt(e['weight_error_final'], '.3g')} | {_fmt(e['time_within_5pct'], '.3g')} | "
                     f"{_fmt(e['trajectory_min_eig_final'], '.2e')} | "
                     f"{_fmt(e['extrapolation_min_eig_min'], '.2e')} |\n")
        o.append("\nWeight error = |W - W_LQR| / |W_LQR| against the quadratic-basis LQR weights "
                 "of system (9); the information matrices are those of each run's `excitation` "
                 "block in `metrics.json` (`simulate/<scenario>/excitation.png`).\n")
        if no_lqr:
            o.append("\nWithout an LQR design the weight errors are \"—\": " + "; ".join(no_lqr)
                     + ".\n")
    o.append("\nConvergence time: first time after which |e_p| stays below 2 cm. Figures per "
             "scenario in `simulate/<scenario>/` (trajectory, position and velocity errors as in "
             "the paper's Figures 3–6, critic weights, d̂ vs d, torques).\n\n")
    o.append("## Tuning study (circle with slip and disturbance)\n\n| variant | outcome | "
             "convergence time [s] | final error [m] | peak torque [N m] | running cost |\n"
             "|---|---|---|---|---|---|\n")
    for t in tuning:
        o.append(f"| {t['label']} | {t['outcome']} | {_fmt(t['convergence_time'], '.3f')} | "
                 f"{_fmt(t['final_error'], '.2e')} | {_fmt(t['peak_torque'], '.3g')} | "
                 f"{_fmt(t['running_cost'], '.4g')} |\n")
    o.append(_stopped_note((t["label"], t) for t in tuning))
    o.append("\n## Is the fixed-step result converged?\n\n")
    o.append(f"RK4 at {1 / conv['dt']:.0f} Hz against CVODES (rtol = atol = 1e-10) on "
             f"{conv['scenario']}, 0–{conv['t_final']:g} s, 101 samples: max |Δpose| = "
             f"{conv['max_abs_diff_pose']:.2e}, max |Δwheel speed| = {conv['max_abs_diff_wheel_speeds']:.2e} rad/s, "
             f"max |ΔW| = {conv['max_abs_diff_weights']:.2e}, max |Δη| = {conv['max_abs_diff_observer']:.2e}, "
             f"max relative ΔJ = {conv['max_rel_diff_cost']:.2e}.\n")
    return "".join(o)


def write_summary(stage, *, runs, excitation: dict, tuning: list[dict], conv: dict,
                  command: str) -> None:
    """``metrics.json`` and ``summary.md`` of :func:`write_simulation_reports` into ``stage``.

    Parameters
    ----------
    stage : wmr_symbolic.core.artifacts.Stage
        Where the two files are written.
    runs : sequence of SimulationResult or SavedRun
        The runs of :func:`simulation_configs`, in its order (``name``, ``config``,
        ``metrics``); the files are the same from the results and from the ``SavedRun`` of
        their written ``metrics.json``, up to the 10-digit rounding of those files.
    excitation : dict of str to dict
        Each run's excitation summary, by name.
    tuning : list of dict
        The rows of :func:`tuning_study`.
    conv : dict
        :func:`convergence_check`.
    command : str
        Command line for the headers.
    """
    runs = list(runs)
    digest = inputs_hash({"configs": [r.config for r in runs], "command": command})
    stage.write_text("metrics.json", json_text({
        "_generated_by": command, "_inputs_sha256": digest,
        "_keys": {"scenarios": "metrics per built-in scenario and preset (keys as in "
                               "simulate/*/metrics.json; <name>_learned = the learned preset)",
                  "tuning": "tuning study on circle_disturbed (a stopped run: null for the "
                            "quantities it did not reach)",
                  "convergence_check": "RK4 1 kHz vs CVODES on circle_disturbed, 0-10 s"},
        "scenarios": {r.name: {**_round({k: v for k, v in r.metrics.items()
                                         if k not in TIMING_KEYS}),
                               "excitation": excitation[r.name]}
                      for r in runs},
        "tuning": tuning, "convergence_check": conv}))
    stage.write_text("summary.md", summary_markdown(runs, tuning, conv, command=command,
                                                    excitation=excitation))


def write_simulation_reports(*, out_dir, jit: bool = True, quiet: bool = False,
                             command: str = "wmr all", workers: int | None = None,
                             build_cache=None) -> list[SimulationResult]:
    """Every built-in scenario, the tuning study and the convergence check into ``out_dir``.

    Each scenario runs with every controller preset (:data:`PRESETS`): ``simulate/<scenario>/``
    (``paper``) and ``simulate/<scenario>_learned/``, and :func:`small_box_config` once;
    ``metrics.json`` (all runs) and ``summary.md``.  The runs go to ``workers`` forked processes (default: the number of
    CPUs), each of which also writes its scenario's figures; the files do not depend on it.
    The raw results (``result.npz``, about 9 MB a run) are not saved here: ``wmr simulate``
    saves them for one scenario.  ``build_cache`` (a
    :class:`~wmr_symbolic.core.cache.ResultCache`) keeps the compiled closed loops for the
    next run.
    """
    import os

    from wmr_symbolic.core.artifacts import staged_output
    from wmr_symbolic.core.progress import Progress
    from wmr_symbolic.robot.model import build_model
    build_model(cache=build_cache)  # loaded from the cache if it is there
    workers = (os.cpu_count() or 1) if workers is None else int(workers)
    cfgs = simulation_configs()
    tune = tuning_configs()
    bar = Progress(len(cfgs) + len(tune) + 1, "closed-loop runs", enabled=not quiet)
    with staged_output(out_dir) as stage:
        # each scenario is run and written (figures, diagnostics) by one worker
        calls = [(_run_and_write, (cfg,), {"root": str(stage.root), "jit": jit,
                                           "prefix": f"simulate/{cfg.name}/", "command": command,
                                           "build_cache": build_cache},
                  f"ran and wrote {cfg.name}") for cfg in cfgs]
        calls += [(run_config, (c,), {"jit": jit, "build_cache": build_cache}, f"ran {c.name}")
                  for c in tune]
        outs = _in_parallel(calls, workers=workers, progress=bar)
        results, excit = [], {}
        for cfg, (r, summary, files) in zip(cfgs, outs[:len(cfgs)]):
            results.append(r)
            excit[cfg.name] = summary
            stage.files.extend(f for f in files if f not in stage.files)
        tuning = tuning_study(results=outs[len(cfgs):])
        conv = convergence_check()
        bar.update(note="CVODES check")
        write_summary(stage, runs=results, excitation=excit, tuning=tuning, conv=conv,
                      command=command)
    return results
