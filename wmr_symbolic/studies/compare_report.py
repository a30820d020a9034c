"""What ``wmr compare`` and ``wmr derive`` write about the comparison: Markdown, JSON and plots.

Nothing here solves anything: :func:`write_compare` turns the
:class:`~wmr_symbolic.studies.compare_result.CompareResult` of
:func:`wmr_symbolic.studies.compare_run.run_compare` into ``compare.md``, ``compare.json`` (the
deterministic part), ``timing.json`` (the wall-clock timings, see :func:`split_timing`) and the
per-scenario plots; :func:`benchmark_problem_markdown` describes the benchmark problem of
:mod:`wmr_symbolic.studies.benchmark_problem` for ``derivations/benchmark_problem.md``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from wmr_symbolic.core.artifacts import new_figure
from wmr_symbolic.core.checks import check_real
from wmr_symbolic.core.errors import WMRTypeError
from wmr_symbolic.robot.scenarios import BUILTIN, ScenarioConfig
from wmr_symbolic.studies.benchmark_problem import lqr_design
from wmr_symbolic.studies.compare_result import CompareResult

__all__ = ["write_compare", "split_timing", "benchmark_problem_markdown"]

#: Controllers of the bar plot, in this order.
_PLOT_KEYS = ("J_ADP", "J_ADP_frozen", "J_ADP_learned", "J_ADP_learned_frozen", "J_LQR",
              "J_NMPC")


def _fmt(v, spec=".4g"):
    return "—" if v is None else format(v, spec)


# ---------------------------------------------------------------------------------------------
# Markdown
# ---------------------------------------------------------------------------------------------
def _intro_markdown(header: str) -> list[str]:
    """The header comment, the title and the paragraph that defines every cost."""
    return [header, "# Controller comparison on the benchmark problem\n",
            "All costs are `int_0^T (x'Qx + u_r'R u_r) dt + x(T)' P x(T)` over the scenario's "
            "`T = t_final`, with the scenario's Q, R, lambda, the same initial plant state and the "
            "LQR `P` as tail estimate; every closed loop runs with `compensate_nominal = true` (the "
            "ADP runs keep the scenario's other settings).  `J*` is the optimum of the same "
            "functional over piecewise-constant `u_r` (interval h, IPOPT, multiple shooting, "
            "e_p1 + L >= kappa_margin as a state bound) for system (9) closed by (theta, t) — see "
            "`wmr_symbolic.studies.compare_scenario`.  On the nominal plant no closed loop can be "
            "below `J*` except by the discretisation gap (estimated below).  "
            "Ratios are cost / J*.  NMPC = receding horizon at 1/h Hz (real-time iteration: one "
            "Gauss-Newton QP per sample, HPIPM), zero-order hold over the plant (RK4 at the "
            "scenario dt) with the same observer and compensation.  `learned` = the critic "
            "preset with Bellman-error extrapolation.\n"]


def _scenario_markdown(name: str, rep: dict) -> list[str]:
    """Markdown lines of one scenario report (the image line excepted)."""
    md = [f"\n## {name}\n",
          f"T = {rep['horizon_s']:g} s, h = {rep['interval_s']:g} s, "
          f"omega_ref = {rep['lqr']['omega_ref']:.4g} rad/s; Riccati residual "
          f"(relative) {rep['lqr']['riccati_residual_relative']:.2e}.\n",
          "Presets: " + "; ".join(f"`{k}` = {v}" for k, v in rep["presets"].items()) + ".\n",
          "| pose0 | J* | J_ADP | J_ADP-frozen | J_ADP learned | J_ADP-frozen learned | J_LQR "
          "| J_NMPC | x0'Px0 | W'Phi(x0) paper | W'Phi(x0) learned |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]
    for e in rep["initial_states"]:
        c, r = e["costs"], e["ratios"]

        def cell(k, c=c, r=r):
            return f"{_fmt(c[k])} ({_fmt(r[k], '.3f')})" if c[k] is not None else "—"

        md.append(f"| {tuple(round(v, 2) for v in e['pose0'])} | {c['J_star']:.4g} | "
                  f"{cell('J_ADP')} | {cell('J_ADP_frozen')} | {cell('J_ADP_learned')} | "
                  f"{cell('J_ADP_learned_frozen')} | {cell('J_LQR')} | "
                  f"{cell('J_NMPC')} | {cell('J_LQR_quadratic')} | "
                  f"{e['critic_value']['paper']:.4g} | {e['critic_value']['learned']:.4g} |")
    own = rep["initial_states"][0]
    chk = own["J_star_check"]
    md.append(f"\nJ* check (own x0): J*(T) = {chk['J_star']['cost']:.6g} "
              f"({chk['J_star']['iterations']} iterations); "
              f"J*(2T) = {_fmt(chk['J_star_2T'] and chk['J_star_2T']['cost'], '.6g')}, relative "
              f"change {_fmt(chk['doubling_relative_change'], '.2e')}; J*(h/2) = "
              f"{_fmt(chk['J_star_half_h'] and chk['J_star_half_h']['cost'], '.6g')}, "
              f"discretisation gap J*(h) - J*(h/2) = {_fmt(chk['discretization_gap'], '.3e')}, "
              f"extrapolated J*(h -> 0) = {_fmt(chk['J_star_extrapolated'], '.6g')}.\n")
    if "rhc" in own:
        rh = own["rhc"]
        md.append(f"RHC ({rh.get('mode', 'exact')}, {rh['solver']}, horizon "
                  f"{rh['horizon_s']:g} s, sample "
                  f"{rh['sample_s']:g} s): status {rh['status']}, {rh['steps']} solves, "
                  f"{rh['failed_solves']} failed, mean iterations "
                  f"{rh['iterations_mean']:.2f} (solve times: timing.json, `wmr bench`).\n")
    h = rep["hjb_residual"]
    md.append("HJB residual on sampled states (relative to x'Qx + u_r'Ru_r): " + "; ".join(
        f"{'LQR weights' if k == 'lqr' else k + ' preset'} median "
        f"{v['relative']['median']:.3g}, p95 {v['relative']['p95']:.3g}" for k, v in h.items())
        + ".\n")
    W_lqr = np.asarray(rep["weights"]["lqr"])
    md.append("| weight | " + " | ".join(rep["weights"]["labels"]) + " | error vs LQR |")
    md.append("|---|" + "---|" * (len(rep["weights"]["labels"]) + 1))
    for k in list(rep["presets"]) + ["lqr"]:
        W = np.asarray(rep["weights"][k])
        err = np.linalg.norm(W - W_lqr) / np.linalg.norm(W_lqr)
        md.append(f"| {'LQR' if k == 'lqr' else k} | " + " | ".join(f"{w:.3g}" for w in W)
                  + f" | {err:.2%} |")
    if "horizon_study" in rep:
        md += _study_markdown(rep["horizon_study"])
    for n in rep["notes"]:
        md.append(f"\n- {n}")
    return md


def _study_markdown(st: dict) -> list[str]:
    """Table of the horizon and sample-time study: J_NMPC / J* by H (rows) and h (columns)."""
    samples = sorted({r["sample_s"] for r in st["rows"]})
    horizons = sorted({r["horizon_s"] for r in st["rows"]})
    cell = {(r["horizon_s"], r["sample_s"]): r for r in st["rows"]}
    md = [f"\nHorizon and sample-time study ({st['mode']} NMPC, own x0, T = "
          f"{st['t_final_s']:g} s): J_NMPC / J*, J* = {st['J_star']:.6g} at the comparison's "
          "interval.  The last row is J*(h) / J*: the optimum when controls are held for h, so "
          "the rest of a column's ratio is what the shorter horizon costs.\n",
          "| H [s] | " + " | ".join(f"h = {h:g} s" for h in samples) + " |",
          "|---|" + "---|" * len(samples)]
    for H in horizons:
        vals = []
        for h in samples:
            r = cell.get((H, h))
            vals.append("—" if r is None else (r["status"] if r["ratio"] is None
                                               else f"{r['ratio']:.4f}"))
        md.append(f"| {H:g} | " + " | ".join(vals) + " |")
    md.append("| J*(h) / J* | " + " | ".join(
        f"{st['J_star_by_sample'][f'{h:g}'] / st['J_star']:.4f}" for h in samples) + " |")
    return md


# ---------------------------------------------------------------------------------------------
# plots
# ---------------------------------------------------------------------------------------------
def _save(fig, path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def _plot_costs(path, *, name: str, own: dict) -> None:
    """Bar plot of cost / J* of each controller from the scenario's own initial state."""
    fig = new_figure(figsize=(6, 3))
    ax = fig.subplots()
    keys = list(_PLOT_KEYS)
    vals = [own["ratios"][k] if own["ratios"][k] is not None else 0.0 for k in keys]
    ax.bar(keys, vals)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_ylabel("cost / J*")
    ax.set_title(f"{name}: own x0")
    _save(fig, path)


def _plot_value_slices(path, *, slices: dict) -> None:
    """J*, the ADP critic and x'Px along each slice ``x[i] = a`` (one panel per slice)."""
    fig = new_figure(figsize=(9, 3))
    axs = fig.subplots(1, len(slices))
    for axx, (idx, d) in zip(np.atleast_1d(axs), slices.items()):
        ok = np.isfinite(d["J_star"])   # a failed J* solve is a gap, not a point
        axx.plot(d["a"][ok], d["J_star"][ok], "o-", label="J* (NMPC)")
        for k, mark in zip([k for k in d if k.startswith("ADP")], ("s--", "^-.")):
            axx.plot(d["a"], d[k], mark, label=f"{k} critic")
        axx.plot(d["a"], d["LQR"], ":", label="x'Px (LQR)")
        axx.set_xlabel(f"x[{idx}] (other x = 0, theta = heading, t = 0)")
        axx.legend(fontsize=7)
    _save(fig, path)


def _plot_horizon_study(path, *, study: dict) -> None:
    """J_NMPC / J* against the horizon, one line per sample time."""
    fig = new_figure(figsize=(6, 3))
    ax = fig.subplots()
    for h in sorted({r["sample_s"] for r in study["rows"]}):
        rows = [r for r in study["rows"] if r["sample_s"] == h and r["ratio"] is not None]
        ax.plot([r["horizon_s"] for r in rows], [r["ratio"] for r in rows], "o-",
                label=f"h = {h:g} s")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xscale("log")
    ax.set_xlabel("horizon H [s]")
    ax.set_ylabel("J_NMPC / J*")
    ax.legend(fontsize=8)
    _save(fig, path)


def _plot_hjb_residual(path, *, hjb: dict) -> None:
    """Histograms of the relative HJB residuals (clipped to [-5, 5]) per weight set."""
    fig = new_figure(figsize=(6, 3))
    ax = fig.subplots()
    for lab, r in hjb.items():
        ax.hist(np.clip(r, -5, 5), bins=40, alpha=0.6, label=lab)
    ax.set_xlabel("HJB residual / (x'Qx + u'Ru), clipped to [-5, 5]")
    ax.legend()
    _save(fig, path)


# ---------------------------------------------------------------------------------------------
# the files
# ---------------------------------------------------------------------------------------------
def _render(jobs, workers: int) -> None:
    """Draw the figures ``jobs = [(plot function, path, kwargs)]``, in forked processes if
    ``workers > 1`` (each figure is independent; the files are the same either way)."""
    from wmr_symbolic.core.parallel import in_forked_processes
    in_forked_processes([(fn, (path,), kwargs, str(path)) for fn, path, kwargs in jobs],
                        workers=workers)


def write_compare(*, out_dir, result: CompareResult, command: str, workers: int = 1) -> list[str]:
    """Write ``compare.md``, ``compare.json``, ``timing.json`` and the plots (all-or-nothing).

    Parameters
    ----------
    out_dir : str or os.PathLike
        Output folder (replaced only if everything was written).
    result : CompareResult
        From :func:`wmr_symbolic.studies.compare_run.run_compare` (or :meth:`CompareResult.load`).
    command : str
        Command line for the header.
    workers : int
        Processes that draw the figures (forked, POSIX).

    Returns
    -------
    list of str
        Files written (relative to ``out_dir``): the three text files, then per scenario
        ``<name>_costs.png``, ``<name>_value_slices.png`` (nominal plant with slices only),
        ``<name>_hjb_residual.png`` and ``<name>_horizon_study.png`` (study scenario only).
    """
    if not isinstance(result, CompareResult):
        raise WMRTypeError(f"result: expected CompareResult, found {type(result).__name__}")
    from wmr_symbolic.core.artifacts import (
        commented_header,
        inputs_hash,
        json_text,
        round_floats,
        staged_output,
    )
    workers = int(check_real(workers, "workers", positive=True, integer=True))
    report, arrays = result.report, result.arrays
    digest = inputs_hash({"settings": report["settings"], "scenarios": list(report["scenarios"])})
    md = _intro_markdown(commented_header(command, digest, "md"))
    files, jobs = [], []
    with staged_output(out_dir) as st:
        for name, rep in report["scenarios"].items():
            md += _scenario_markdown(name, rep)
            jobs.append((_plot_costs, st.path(f"{name}_costs.png"),
                         {"name": name, "own": rep["initial_states"][0]}))
            files.append(f"{name}_costs.png")
            if arrays[name]["slices"]:
                jobs.append((_plot_value_slices, st.path(f"{name}_value_slices.png"),
                             {"slices": arrays[name]["slices"]}))
                files.append(f"{name}_value_slices.png")
            jobs.append((_plot_hjb_residual, st.path(f"{name}_hjb_residual.png"),
                         {"hjb": arrays[name]["hjb"]}))
            files.append(f"{name}_hjb_residual.png")
            if "horizon_study" in rep:
                jobs.append((_plot_horizon_study, st.path(f"{name}_horizon_study.png"),
                             {"study": rep["horizon_study"]}))
                files.append(f"{name}_horizon_study.png")
            md.append("\n" + " ".join(f"![{f}]({f})" for f in files if f.startswith(name)) + "\n")
        _render(jobs, workers)
        st.write_text("compare.md", "\n".join(md) + "\n")
        clean, timing = split_timing(report)
        st.write_text("compare.json", json_text(round_floats(clean)))
        st.write_text("timing.json", json_text(timing))   # run-dependent, not committed
    return ["compare.md", "compare.json", "timing.json"] + files


def _is_timing_key(key: str) -> bool:
    return "time" in key and key.endswith("_s")


def split_timing(obj):
    """Split a report into its deterministic part and its wall-clock timings (``*time*_s`` keys)."""
    if isinstance(obj, dict):
        clean, timing = {}, {}
        for k, v in obj.items():
            if _is_timing_key(str(k)):
                timing[k] = v
                continue
            c, t = split_timing(v)
            clean[k] = c
            if t not in (None, {}, []):
                timing[k] = t
        return clean, timing
    if isinstance(obj, list):
        pairs = [split_timing(v) for v in obj]
        ts = [t for _, t in pairs]
        return [c for c, _ in pairs], (ts if any(t not in (None, {}, []) for t in ts) else None)
    return obj, None


# ---------------------------------------------------------------------------------------------
# derivations/benchmark_problem.md
# ---------------------------------------------------------------------------------------------
def benchmark_problem_markdown(params, *, cfg: ScenarioConfig | None = None) -> str:
    """Markdown description of the benchmark problem (for ``derivations/benchmark_problem.md``).

    Parameters
    ----------
    params : wmr_symbolic.robot.params.WMRParams
        Nominal parameters (lambda, L).
    cfg : ScenarioConfig, optional
        Scenario for Q, R, the reference and the LQR numbers (default ``line_nominal`` with
        ``params``).

    Returns
    -------
    str
        Markdown without the artifacts header (the caller adds it).
    """
    cfg = replace(cfg or BUILTIN["line_nominal"], params=params)
    lines = ["# The benchmark problem", "",
             "Minimise (10) `J = int_0^T x'Qx + u_r'R u_r dt + x(T)'P x(T)` for system (9), "
             "`xdot = f(x, omega) + g_u(x) u_r`: the nominal plant (no slip, tau_d = 0) with the "
             "model-known disturbance part compensated exactly, `tau = u_r - Z(x)^-1 d_nominal(xp, ref)`.",
             "", "Closed prediction model: `s = (x, theta, t)`, "
             "`sdot = (f(x, omega) + g_u(x) u_r, omega, 1)`, `omega = yaw_rate(xp(s))` with `xp(s)` "
             "the exact inverse of `(xp, t) -> (error_state(xp, ref(t)), theta, t)` (two 2x2 linear "
             "solves).  The error state alone is not closed because f depends on omega and omega "
             "on the wheel speeds, which follow from x only with theta and ref(t).", "",
             f"lambda = {params.lam:g} 1/s, L = {params.L:g} m, Q = diag{cfg.controller.Q_diag}, "
             f"R = diag{cfg.controller.R_diag}.", ""]
    for name in ("line_nominal", "circle_nominal"):
        c = replace(BUILTIN[name], params=params)
        d = lqr_design(c)
        lines += [f"## LQR at x = 0, omega_ref = {d.omega_ref:.4g} rad/s ({name})", "",
                  "K = " + np.array2string(d.K, precision=4, suppress_small=True).replace("\n", " "),
                  "", "P = " + np.array2string(d.P, precision=4, suppress_small=True).replace("\n", " "),
                  "", f"Riccati residual (relative) = {d.riccati_residual_relative:.2e}", ""]
    return "\n".join(lines) + "\n"
