"""Reports of the robustness sweeps: where the closed loop fails, and which controller wins.

:func:`write_failure_regions` writes ``failure_regions.md`` (swept parameters ranked by their
influence on success, parameter ranges per status, per random sample how often it fails) and
``failure_map.png`` (runs by status over the most decisive parameter pairs) for a
:class:`~wmr_symbolic.engines.sweep.SweepResult` of
:func:`~wmr_symbolic.studies.robustness.run_closed_loop`.  The generic sweep report
(``sweep.md``) is :func:`wmr_symbolic.engines.sweep_report.write_report`.

:func:`write_paired_report` writes the paired comparison of ``wmr roa``: ``paired.md`` (the pose
and the uncertainty ranges with their reasons, per controller success with Wilson intervals,
median cost ratio, convergence time and peak torque, the paired differences between
controllers with bootstrap intervals and Wilcoxon p-values, the ablation tables),
``paired.json`` (the same numbers) and ``paired_cost_ecdf.png`` (the cost distributions per
controller on one axis), from the rows of the paired Monte Carlo and ablation sweeps
(:mod:`wmr_symbolic.studies.roa`), the statistics of :mod:`wmr_symbolic.studies.paired` and the
nominal optima ``J*₀`` of the runs' initial states (:mod:`wmr_symbolic.studies.mc_optimum`):
the cost columns, the paired cost differences and the figure use ``cost_ratio_jstar`` (the
run's cost over ``J*₀``), with the rows' ``cost_ratio_lqr`` (over ``x0ᵀPx0``) beside it.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import math

import numpy as np

from wmr_symbolic.core.artifacts import (
    commented_header,
    inputs_hash,
    json_text,
    new_figure,
    save_png,
    staged_output,
)
from wmr_symbolic.core.errors import ConfigError
from wmr_symbolic.engines.sweep_report import summarize
from wmr_symbolic.robot.outcome import OUTCOME_TEXT

__all__ = ["write_failure_regions", "write_paired_report", "paired_groups", "PAIRED_JSON_KEYS"]

#: Tie-break order of swept keys with the same success-rate spread (the keys single-factor runs
#: showed to decide failure first), then by name.
_PRIORITY = ("pose_theta0", "pose_x0", "pose_y0", "slip_scale", "tau_d_scale", "observer_gain",
             "torque_bound", "t_final")


def _numeric_swept(rows, keys):
    out = []
    for k in keys:
        vals = [r.get(k) for r in rows]
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals) \
                and len(set(vals)) > 1:
            out.append(k)
    return out


def write_failure_regions(res, out_dir, *, units=None, figures: list | None = None) -> list:
    """Write ``failure_regions.md`` and ``failure_map.png`` for a sweep result.

    ``failure_regions.md`` ranks the swept parameters by the spread of the success rate over
    their values (or bins) and gives, per failure status, the range of every swept parameter
    among the runs with that status.  ``failure_map.png`` scatters the runs (ok / each failure
    status) over the pairs of the three numeric parameters with the largest spread (ties: the
    initial pose first, then disturbance size and observer gain, which single-factor runs showed
    to decide failure).

    Parameters
    ----------
    res : SweepResult
        Merged rows of :func:`~wmr_symbolic.studies.robustness.run_closed_loop` runs (their
        ``status`` and swept-key columns are used).
    out_dir : str or os.PathLike
        Output folder (usually the sweep folder).
    units : mapping, optional
        Column name -> unit of the axis labels (``[-]`` where none is given).
    figures : list, optional
        When given, the figure drawn is appended as ``(file name, Figure)`` (for tests).

    Returns
    -------
    list of pathlib.Path
        The files written (``failure_map.png`` only when a numeric parameter varies).
    """
    rows = list(res.rows)
    units = dict(units or {})
    summ = summarize(res, metrics=[])
    spread = []
    for key, groups in summ["by_parameter"].items():
        rates = [g["success_rate"] for g in groups]
        if rates:
            worst = min(groups, key=lambda g: g["success_rate"])
            spread.append((max(rates) - min(rates), key, worst))
    # ties (common: random keys share their samples) go to the keys that single-factor runs
    # showed to decide failure (initial pose, then disturbance size), then by name
    spread.sort(key=lambda t: (-round(t[0], 9), _PRIORITY.index(t[1]) if t[1] in _PRIORITY
                               else len(_PRIORITY), t[1]))
    digest = inputs_hash({"rows": rows, "report": "failure_regions"})
    lines = [commented_header("wmr sweep", digest, "md"), "# Failure regions", "",
             f"Outcome (the `status` column): {OUTCOME_TEXT}.", "",
             "## Swept parameters by influence on success", "",
             "| parameter | success-rate spread | worst value/bin | its success rate |",
             "|---|---|---|---|"]
    lines += [f"| {k} | {100 * s:.1f} % | {w['label']} | {100 * w['success_rate']:.1f} % |"
              for s, k, w in spread]
    failed_status = sorted({r["status"] for r in rows if r["status"] != "ok"})
    swept = list(res.swept_keys)
    lines += ["", "## Parameter ranges per status", ""]
    if not failed_status:
        lines.append("No failed run.")
    for st in ["ok"] + failed_status:
        sel = [r for r in rows if r["status"] == st]
        if not sel:
            continue
        lines += [f"### `{st}`: {len(sel)} runs", "", "| parameter | range or values |",
                  "|---|---|"]
        for k in swept:
            vals = [r.get(k) for r in sel]
            if all(isinstance(v, float) for v in vals) and len(set(vals)) > 3:
                lines.append(f"| {k} | [{min(vals):.4g}, {max(vals):.4g}] |")
            else:
                uniq = sorted({v for v in vals}, key=lambda v: (type(v).__name__, v))
                shown = ", ".join(f"{v:.4g}" if isinstance(v, float) else str(v) for v in uniq)
                lines.append(f"| {k} | {shown} |")
        lines.append("")
    has_samples = bool(rows) and rows[0].get("sample") is not None
    n_samples = len({r.get("sample") for r in rows})
    crossed = has_samples and len(rows) > n_samples   # per_point sweeps never repeat a sample
    rnd_keys = [k for k in swept if crossed
                and len({(r["sample"], r.get(k)) for r in rows}) == n_samples]
    if rnd_keys:
        # every random sample is crossed with every grid point: per sample, how often it fails
        lines += ["## Per random sample (crossed with every grid point)", "",
                  "A sample that fails at every grid point fails because of its own values, "
                  "not because of the grid parameters.", "",
                  "| sample | " + " | ".join(rnd_keys) + " | runs | ok | statuses |",
                  "|" + "---|" * (len(rnd_keys) + 4)]
        for s_idx in sorted({r["sample"] for r in rows}):
            sel = [r for r in rows if r["sample"] == s_idx]
            counts = {}
            for r in sel:
                counts[r["status"]] = counts.get(r["status"], 0) + 1
            vals = " | ".join(f"{sel[0][k]:.4g}" if isinstance(sel[0][k], float) else str(sel[0][k])
                              for k in rnd_keys)
            lines.append(f"| {s_idx} | {vals} | {len(sel)} | {counts.get('ok', 0)} | "
                         + ", ".join(f"{k}: {v}" for k, v in sorted(counts.items())) + " |")
        lines.append("")
    numeric = _numeric_swept(rows, [k for _, k, _ in spread])[:3]
    pairs = list(itertools.combinations(numeric, 2)) or ([(numeric[0], None)] if numeric else [])
    written = ["failure_regions.md"]
    with staged_output(out_dir) as stage:
        if pairs:
            fig = new_figure(figsize=(4.6 * len(pairs), 4.2))
            axs = fig.subplots(1, len(pairs), squeeze=False)
            statuses = ["ok"] + failed_status
            markers = dict(zip(statuses, ["o", "x", "s", "^", "v", "D", "P"] * 2))
            colors = dict(zip(statuses, ["tab:green", "tab:red", "tab:orange", "tab:purple",
                                         "tab:brown", "tab:pink", "tab:gray"] * 2))
            for ax, (kx, ky) in zip(axs[0], pairs):
                for st in statuses:
                    sel = [r for r in rows if r["status"] == st]
                    xs = [r[kx] for r in sel]
                    ys = [r[ky] for r in sel] if ky else [0.0] * len(sel)
                    ax.scatter(xs, ys, marker=markers[st], color=colors[st], s=28, alpha=0.7,
                               label=f"{st} ({len(sel)})")
                ax.set_xlabel(f"{kx} [{units.get(kx, '-')}]")
                ax.set_ylabel(f"{ky} [{units.get(ky, '-')}]" if ky else "(no second parameter)")
                ax.grid(alpha=0.3)
            # one legend for every marker kind, below the panels (not over the points)
            handles, labels = axs[0][0].get_legend_handles_labels()
            fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 6),
                       fontsize=8, title="outcome (runs)", title_fontsize=8)
            fig.suptitle("runs by outcome over the most decisive parameters")
            fig.tight_layout(rect=(0, 0.12, 1, 1))
            save_png(fig, stage.path("failure_map.png"), dpi=100)
            if figures is not None:
                figures.append(("failure_map.png", fig))
            written.append("failure_map.png")
            lines += ["## Failure map", "", "![failure map](failure_map.png)", ""]
        stage.write_text("failure_regions.md", "\n".join(lines) + "\n")
    return [Path(out_dir) / f for f in written]


# ====================================================================== paired study
#: The keys of ``paired.json`` (its ``_keys`` block).
PAIRED_JSON_KEYS = {
    "_keys": "this table",
    "_generated_by": "command that wrote this file",
    "_inputs_sha256": "hash of the inputs (the rows of the three sweeps and the study settings)",
    "pose": "per group: the initial state every sample starts from (pose0 [m, m, rad], "
            "wheel_speeds0 [rad/s], d_hat0 [N m]), the reference cost x0'Px0 of its runs "
            "(j_lqr) and J*_0 of that state over the Monte Carlo horizon (j_star_0: an entry "
            "of optima)",
    "optima": "the nominal optima the cost ratios divide by, one per (scenario, horizon): "
              "scenario, horizon [s], pose0, wheel_speeds0, s0 (x, theta, t), j_lqr, interval "
              "h [s], j_star (J*(h)), j_star_0 (J*_0, the limit h -> 0: Richardson from h, h/2, "
              "h/4, as wmr compare's J_star_0), error (its error estimate, cost units), "
              "terminal_cost (x(T)'Px(T) of the h/4 optimum), failure (why there is no J*_0, "
              "or null)",
    "cost_ratio_jstar": "what cost_ratio_jstar is (wmr_symbolic.studies.mc_optimum.JSTAR_TEXT)",
    "inputs": "the sampled inputs: low, high, meaning, reason for the range",
    "statistics": "how the intervals are computed",
    "groups": "per scenario: controllers (per controller: n, n_ok, success {estimate, low, "
              "high, n} with the Wilson interval, cost (median cost_ratio_jstar with its bootstrap "
              "interval over the n_cost finished runs), cost_lqr (the same of cost_ratio_lqr), "
              "convergence_time (median over the ok runs [s]), peak_torque {median, max} "
              "[N m]) and differences (per pair a, b: success and cost_ratio_jstar as {mean "
              "{estimate, low, high, n}, median, n, a_lower, b_lower, w_plus, p_value} of the "
              "paired differences a - b)",
    "ablation": "montecarlo: per group, controller and variant the summary and the paired "
                "differences to the variant `full`; scenarios: per run scenario, controller, "
                "variant, outcome, cost_ratio_jstar (to the J*_0 of the scenario's own state "
                "over its own horizon), cost_ratio_lqr",
    "nmpc": "how the NMPC's runs differ from the other controllers'",
}

_NMPC_NOTE = ("The NMPC (`nmpc`: real-time iteration, one Gauss–Newton QP per 0.1 s sample, "
              "2 s horizon, LQR tail; `wmr_symbolic.studies.sweep_nmpc`) runs on the same "
              "plant draws with d_nominal compensated, its prediction model being system (9), as "
              "`wmr compare` scores it (the ablation's variants set the compensation for every "
              "controller); its convergence time and errors are taken at its 0.1 s samples and "
              "it has no observer error.")


def paired_groups(settings) -> list:
    """``[(scenario, group filter, controllers)]`` of the paired tables."""
    from wmr_symbolic.studies.sweep_controllers import CONFIG_CONTROLLERS
    if settings.configs:
        return [(u.name, u.name, tuple(CONFIG_CONTROLLERS)) for u in settings.configs]
    return [(settings.mc_scenario, None, tuple(settings.controllers))]


def _num(v, fmt=".4g"):
    """A table cell: "—" for a quantity the run did not reach (missing or non-finite)."""
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def _iv(iv, scale=1.0, fmt=".3f"):
    if iv is None:
        return "—"
    return (f"{format(scale * iv.estimate, fmt)} [{format(scale * iv.low, fmt)}, "
            f"{format(scale * iv.high, fmt)}]")


#: The cost ratio of the paired tables, the differences and the figure (mc_optimum).
_COST = "cost_ratio_jstar"


def _summary(rows, seed):
    """:func:`~wmr_symbolic.studies.paired.controller_summary` of ``cost_ratio_jstar``, with
    the median ``cost_ratio_lqr`` and its interval as ``cost_lqr``."""
    from wmr_symbolic.studies.paired import controller_summary
    out = controller_summary(rows, cost_key=_COST, seed=seed)
    out["cost_lqr"] = controller_summary(rows, cost_key="cost_ratio_lqr", seed=seed)["cost"]
    return out


def _optimum_text(o):
    if o.j_star_0 is None:
        return f"no J*₀ ({o.failure}): no `cost_ratio_jstar`"
    return (f"J*₀ = {o.j_star_0:.6g} ± {o.error:.2g} over {o.horizon:g} s (J*(h = "
            f"{o.interval:g} s) = {o.j_star:.6g}; the optimum's terminal cost x(T)ᵀPx(T) = "
            f"{o.terminal_cost:.2g})")


def _summary_json(sm):
    return {k: (v.as_dict() if hasattr(v, "as_dict") else v) for k, v in sm.items()}


def _differences(aligned, arms, base=None, *, seed):
    """Paired differences of success and ``cost_ratio_jstar``, per pair of arms (all pairs, or
    each arm against ``base``)."""
    from wmr_symbolic.studies.paired import metric_values, paired_difference, success_values
    pairs = ([(a, base) for a in arms if a != base] if base is not None else
             [(a, b) for i, a in enumerate(arms) for b in arms[i + 1:]])
    out = []
    for a, b in pairs:
        ra, rb = aligned[a], aligned[b]
        ca, cb = metric_values(ra, _COST), metric_values(rb, _COST)
        both = np.isfinite(ca) & np.isfinite(cb)
        out.append({"a": a, "b": b,
                    "success": paired_difference(success_values(ra), success_values(rb),
                                                 seed=seed),
                    _COST: (paired_difference(ca[both], cb[both], seed=seed)
                            if both.any() else None)})
    return out


def _verdict(d, a, b, what_lower):
    if d is None:
        return "no pair to compare"
    if not d.significant:
        return "no difference resolved (the interval holds 0)"
    return f"`{a}` {what_lower[0]}" if d.mean.high < 0 else f"`{b}` {what_lower[0]}"


def _diff_json(d):
    return {"a": d["a"], "b": d["b"], "success": d["success"].as_dict(),
            _COST: None if d[_COST] is None else d[_COST].as_dict()}


def _pose_of(settings, scenario):
    from wmr_symbolic.robot.scenarios import BUILTIN
    cfg = ({u.name: u.config for u in settings.configs}[scenario] if settings.configs
           else BUILTIN[scenario])
    return {"pose0": list(cfg.pose0), "wheel_speeds0": list(cfg.wheel_speeds0),
            "d_hat0": list(cfg.d_hat0)}


def write_paired_report(mc, abl_scen, abl_mc, out_dir, *, settings, inputs, variants,
                        command: str = "wmr roa", figures: list | None = None,
                        store=None) -> list:
    """Write ``paired.md``, ``paired.json`` and ``paired_cost_ecdf.png``.

    Parameters
    ----------
    mc : SweepResult
        The paired Monte Carlo rows (:func:`wmr_symbolic.studies.roa.montecarlo_spec`).
    abl_scen, abl_mc : SweepResult
        The ablation rows on the scenarios and on the design
        (:func:`wmr_symbolic.studies.roa.ablation_specs`).
    out_dir : str or os.PathLike
    settings : ROASettings
    inputs : mapping
        Sweep key -> (low, high, meaning, reason) (:data:`wmr_symbolic.studies.roa.MC_INPUTS`).
    variants : mapping
        Variant -> (observer, compensate_nominal)
        (:data:`~wmr_symbolic.studies.roa.ABLATION_VARIANTS`).
    command : str
    figures : list, optional
        When given, the figure drawn is appended as ``(file name, Figure)`` (for tests).
    store : wmr_symbolic.core.cache.ResultCache, optional
        Where the ``J*`` solves of the nominal optima
        (:func:`~wmr_symbolic.studies.mc_optimum.paired_optima`) are looked up and kept (the
        report is the same either way).

    Returns
    -------
    list of pathlib.Path

    Raises
    ------
    ConfigError
        The runs are not paired (:func:`~wmr_symbolic.studies.paired.pair_rows`), or a row
        did not start from its optimum's initial state or run its horizon
        (:func:`~wmr_symbolic.studies.mc_optimum.with_jstar_ratio`).
    """
    from wmr_symbolic.robot.scenarios import BUILTIN
    from wmr_symbolic.studies.mc_optimum import JSTAR_TEXT, paired_optima, with_jstar_ratio
    from wmr_symbolic.studies.paired import N_BOOT, ecdf, metric_values, pair_rows
    from wmr_symbolic.studies.sweep_controllers import OBSERVER_OFF_GAIN
    s, keys = settings, list(inputs)
    rows, arows, srows = list(mc.rows), list(abl_mc.rows), list(abl_scen.rows)
    digest = inputs_hash({"rows": rows, "ablation": arows, "scenarios": srows,
                          "settings": s.as_dict(),
                          "inputs": {k: list(v) for k, v in inputs.items()},
                          "report": "paired"})
    optima = paired_optima(s, store=store)
    own_t = ({u.name: u.config.t_final for u in s.configs} if s.configs
             else {k: BUILTIN[k].t_final for k in s.ablation_scenarios})

    def ratios(rs, scen, T):
        """The rows of scenario ``scen`` with their cost_ratio_jstar (others unchanged)."""
        mine = [r for r in rs if r.get("scenario") == scen]
        done = iter(with_jstar_ratio(mine, optima[(scen, float(T))]))
        return [next(done) if r.get("scenario") == scen else r for r in rs]

    for scen, _, _ in paired_groups(s):
        rows = ratios(rows, scen, s.mc_t_final)
        arows = ratios(arows, scen, s.mc_t_final)
    for scen in sorted({r.get("scenario") for r in srows}):
        if scen not in own_t:
            raise ConfigError(f"ablation scenario rows: expected the scenarios "
                              f"{', '.join(own_t)}, found {scen!r}")
        srows = ratios(srows, scen, own_t[scen])
    variant_of = {v: k for k, v in variants.items()}

    def vname(r):
        return variant_of.get((r.get("observer"), r.get("compensate_nominal")))

    stats = (f"Success: the ok share with its 95 % Wilson score interval.  Costs: {JSTAR_TEXT}.  "
             f"Beside it `cost_ratio_lqr` = the running cost alone over {s.mc_t_final:g} s "
             "divided by x0ᵀPx0, the LQR-predicted optimal cost of the nominal problem "
             "linearised at x = 0, ω = 0 (every sample of a group starts from the same state, "
             "so the two ratios differ by one factor and the run's terminal term).  Medians "
             f"and mean paired differences carry 95 % percentile bootstrap intervals ({N_BOOT} "
             f"resamples of the samples, seed {s.seed}); p is the two-sided Wilcoxon "
             "signed-rank test of the paired differences (zeros dropped, normal approximation "
             "with tie correction).  A difference a − b < 0 means a is lower (cheaper, or less "
             "often ok); an interval that holds 0 resolves no difference.")
    n_samples = len({r.get("sample") for r in rows})
    lines = [commented_header(command, digest, "md"),
             "# Which controller wins under uncertainty? Paired runs and an ablation", "",
             f"{n_samples} samples of the Monte Carlo design (`montecarlo.md`: scrambled Sobol, "
             f"seed {s.seed}), each run with every controller on the same plant draw, "
             "disturbance, observer gain and initial state.  Outcome: "
             f"{OUTCOME_TEXT}.", "", stats, "", _NMPC_NOTE, "",
             "## Pose set and uncertainty ranges", ""]
    doc_groups, panels, poses = [], [], {}
    for scen, grp, arms in paired_groups(s):
        pose = _pose_of(s, scen)
        grows = [r for r in rows if grp is None or r.get("scenario") == grp]
        jl = sorted({r["j_lqr"] for r in grows if r.get("j_lqr") is not None})
        opt = optima[(scen, float(s.mc_t_final))]
        pose["j_lqr"] = jl
        pose["j_star_0"] = opt.j_star_0
        poses[scen] = pose
        lines.append(f"- `{scen}`: every sample starts from the scenario's own pose (x_M, y_M, θ) "
                     f"= ({', '.join(f'{v:g}' for v in pose['pose0'])}) m, m, rad, wheel speeds "
                     f"({', '.join(f'{v:g}' for v in pose['wheel_speeds0'])}) rad/s, d̂(0) = "
                     f"({', '.join(f'{v:g}' for v in pose['d_hat0'])}) N m: the pose the "
                     "comparison scores first; how the outcome depends on the pose is what the "
                     "maps (`roa.md`) measure.  x0ᵀPx0 = "
                     + ", ".join(f"{v:.6g}" for v in jl) + "; " + _optimum_text(opt) + ".")
    lines += ["", "| input | range | meaning | why this range |", "|---|---|---|---|"]
    lines += [f"| {k} | [{lo:g}, {hi:g}] | {why} | {reason} |"
              for k, (lo, hi, why, reason) in inputs.items()]
    for scen, grp, arms in paired_groups(s):
        aligned = pair_rows(rows, controllers=arms, inputs=keys, group=grp)
        summ = {c: _summary(aligned[c], s.seed) for c in arms}
        diffs = _differences(aligned, arms, seed=s.seed)
        lines += ["", f"## Per controller: `{scen}`", "",
                  "| controller | success [95 % CI] | median cost / J*₀ [95 % CI] | median cost "
                  "/ x0ᵀPx0 [95 % CI] | finished runs | median convergence time [s] | peak "
                  "torque median / max [N m] |",
                  "|---|---|---|---|---|---|---|"]
        for c in arms:
            m = summ[c]
            pk = m["peak_torque"]
            lines.append(f"| `{c}` | {m['n_ok']}/{m['n']}: {_iv(m['success'], 100, '.1f')} % | "
                         f"{_iv(m['cost'])} | {_iv(m['cost_lqr'])} | {m['n_cost']} | "
                         f"{_num(m['convergence_time'])} | "
                         + (f"{pk['median']:.4g} / {pk['max']:.4g}" if pk else "—") + " |")
        lines += ["", f"### Paired differences a − b: `{scen}`", "",
                  "| a | b | success a − b [pp, 95 % CI] | ok only a / only b | p | cost / J*₀ "
                  "a − b: mean [95 % CI] | median | a cheaper / b cheaper (pairs) | p | "
                  "verdict on cost |", "|---|---|---|---|---|---|---|---|---|---|"]
        for d in diffs:
            sd, cd = d["success"], d[_COST]
            lines.append(
                f"| `{d['a']}` | `{d['b']}` | {_iv(sd.mean, 100, '+.1f')} | {sd.b_lower} / "
                f"{sd.a_lower} | {sd.p_value:.3g} | "
                + (f"{_iv(cd.mean, 1, '+.4f')} | {cd.median:+.4f} | {cd.a_lower} / {cd.b_lower} "
                   f"({cd.n}) | {cd.p_value:.3g} | " if cd else "— | — | — | — | ")
                + _verdict(cd, d["a"], d["b"], ("cheaper",)) + " |")
        panels.append((scen, {c: metric_values(aligned[c], _COST) for c in arms}))
        doc_groups.append({"scenario": scen, "controllers": {c: _summary_json(summ[c])
                                                             for c in arms},
                           "differences": [_diff_json(d) for d in diffs]})
    lines += ["", "![cost ECDF](paired_cost_ecdf.png)", "",
              "The figure: `cost_ratio_jstar` (cost / J*₀) of the finished runs.", "",
              "## Ablation: what each part buys", "",
              "Variants: " + "; ".join(
                  f"`{k}` = observer {'on' if o else 'off'}, d_nominal "
                  f"{'compensated' if c else 'not compensated'}" for k, (o, c) in variants.items())
              + f".  Observer off: the observer gain set to {OBSERVER_OFF_GAIN:g} 1/s "
              "(`controller.observer_gain = 0`: η̇ = 0, so the estimate d̂ stays at d̂(0) = 0), "
              "so the compensation is u_d = −Z⁻¹ d_nominal or nothing.  Paired differences are to the "
              "variant `full` of the same controller on the same samples.", ""]
    abl_doc = {"montecarlo": [], "scenarios": []}
    for scen, grp, arms in paired_groups(s):
        n_abl = len({r.get("sample") for r in arows if grp is None or r.get("scenario") == grp})
        lines += [f"### Monte Carlo design: `{scen}` (the first {n_abl} samples)", "",
                  "| controller | variant | success [95 % CI] | median cost / J*₀ [95 % CI] | "
                  "success − full [pp, 95 % CI] | cost / J*₀ − full: mean [95 % CI] (pairs) |",
                  "|---|---|---|---|---|---|"]
        for c in arms:
            crows = [r for r in arows if r.get("controller") == c]
            aligned = pair_rows(crows, controllers=tuple(variants), inputs=keys, group=grp,
                                arm_of=vname)
            diffs = {d["a"]: d for d in _differences(aligned, tuple(variants), base="full",
                                                     seed=s.seed)}
            for v in variants:
                m = _summary(aligned[v], s.seed)
                d = diffs.get(v)
                cd = None if d is None else d[_COST]
                lines.append(f"| `{c}` | `{v}` | {m['n_ok']}/{m['n']}: "
                             f"{_iv(m['success'], 100, '.1f')} % | {_iv(m['cost'])} | "
                             + ("—" if d is None else _iv(d["success"].mean, 100, "+.1f"))
                             + " | " + ("—" if cd is None else f"{_iv(cd.mean, 1, '+.4f')} "
                                                                f"({cd.n})") + " |")
                abl_doc["montecarlo"].append({"scenario": scen, "controller": c, "variant": v,
                                              "summary": _summary_json(m),
                                              "vs_full": None if d is None else _diff_json(d)})
        lines.append("")
    lines += [("### The configurations" if s.configs else "### Disturbed scenarios")
              + " from their own pose, over their own horizon", "",
              "; ".join(f"`{sc}`: " + _optimum_text(optima[(sc, float(T))])
                        for sc, T in own_t.items()
                        if any(r.get("scenario") == sc for r in srows)) + ".", "",
              "| scenario | controller | " + " | ".join(f"`{v}`" for v in variants) + " |",
              "|---|---|" + "---|" * len(variants)]
    cells: dict = {}
    for r in srows:
        cells[(r.get("scenario"), r.get("controller"), vname(r))] = r
    order = []
    for r in srows:
        if (r.get("scenario"), r.get("controller")) not in order:
            order.append((r.get("scenario"), r.get("controller")))
    for sc, c in order:
        out = []
        for v in variants:
            r = cells.get((sc, c, v))
            out.append("—" if r is None else f"{r['status']}, {_num(r.get(_COST))} "
                                             f"({_num(r.get('cost_ratio_lqr'))})")
            if r is not None:
                abl_doc["scenarios"].append({"scenario": sc, "controller": c, "variant": v,
                                             "outcome": r["status"], _COST: r.get(_COST),
                                             "cost_ratio_lqr": r.get("cost_ratio_lqr")})
        lines.append(f"| `{sc}` | `{c}` | " + " | ".join(out) + " |")
    lines += ["", "Each cell: outcome, cost / J*₀ of the scenario's own state over its own "
              "horizon (in brackets: cost / x0ᵀPx0; \"—\": the run stopped).", ""]
    doc = {"_keys": PAIRED_JSON_KEYS, "_generated_by": command, "_inputs_sha256": digest,
           "pose": poses, "optima": [o.as_dict() for o in optima.values()],
           "cost_ratio_jstar": JSTAR_TEXT,
           "inputs": {k: {"low": v[0], "high": v[1], "meaning": v[2],
                          "reason": v[3]} for k, v in inputs.items()},
           "statistics": stats, "groups": doc_groups, "ablation": abl_doc, "nmpc": _NMPC_NOTE}
    with staged_output(out_dir) as stage:
        fig = new_figure(figsize=(7.0, 4.2 * len(panels)))
        axs = fig.subplots(len(panels), 1, squeeze=False)[:, 0]
        for ax, (scen, vals) in zip(axs, panels):
            for c, v in vals.items():
                fin = v[np.isfinite(v)]
                if fin.size:
                    x, F = ecdf(fin)
                    ax.step(x, F, where="post", label=f"{c} ({fin.size} of {v.size} finished)")
            ax.set_xlabel("cost ratio to J*₀ of the initial state [-]")
            ax.set_ylabel("share of the samples [-]")
            ax.set_title(f"Cost per controller on the same samples ({scen})", fontsize=10)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8, loc="lower right")
        fig.tight_layout()
        save_png(fig, stage.path("paired_cost_ecdf.png"), dpi=100)
        if figures is not None:
            figures.append(("paired_cost_ecdf.png", fig))
        stage.write_text("paired.md", "\n".join(lines) + "\n")
        stage.write_text("paired.json", json_text(doc))
    return [Path(out_dir) / f for f in ("paired.md", "paired.json", "paired_cost_ecdf.png")]
