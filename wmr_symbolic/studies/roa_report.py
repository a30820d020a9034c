"""Reports of the region-of-attraction maps and of the Monte Carlo study (``wmr roa``).

:func:`write_roa_report` writes ``roa.md`` (area of each controller's map, counts per status)
and ``roa_maps.png`` (the maps side by side: status per grid point, the boundary of the ok
region and the singular set e_p1 + L = 0 of the initial state).  :func:`write_montecarlo_report`
writes ``montecarlo.md`` (success rates with Wilson intervals, overall and per input quartile;
rank sensitivities; worst cases with their inputs and run ids) and ``montecarlo_sensitivity.png``.
Both read only the sweep tables (:class:`~wmr_symbolic.engines.sweep.SweepResult`), so a
report can be rewritten without recomputing a run.  The numbers are computed by
:mod:`wmr_symbolic.studies.roa`.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from wmr_symbolic.core.artifacts import (
    commented_header,
    inputs_hash,
    new_figure,
    save_png,
    staged_output,
)
from wmr_symbolic.engines.sweep_report import (
    binned_success,
    rank_sensitivity,
    wilson_interval,
)

__all__ = ["STATUS_ORDER", "roa_grid", "singular_set", "write_roa_report",
           "write_montecarlo_report"]

#: Statuses in the order of the maps' legend (others are drawn as "other").
STATUS_ORDER = ("ok", "not_converged", "singular_kappa", "torque_bound", "non_finite_state",
                "other")
_COLORS = ("#2ca02c", "#f2c84b", "#d62728", "#9467bd", "#222222", "#aaaaaa")
_MC_METRICS = ("convergence_time", "cost_ratio_lqr", "final_error", "rms_error_after_convergence",
               "peak_torque", "observer_error_rms")


def roa_grid(res, controller: str):
    """Status codes of one controller's map, shape ``(n_heading, n_lateral)``.

    The grid is the sorted distinct ``heading_error0`` and ``lateral_offset0`` values of the
    table (the same for every controller).

    Returns
    -------
    (numpy.ndarray of int, list of float, list of float)
        Codes (index into :data:`STATUS_ORDER`), headings [rad], lateral offsets [m].
    """
    hs = sorted({r["heading_error0"] for r in res.rows})
    ls = sorted({r["lateral_offset0"] for r in res.rows})
    hi = {h: i for i, h in enumerate(hs)}
    li = {v: j for j, v in enumerate(ls)}
    codes = np.full((len(hs), len(ls)), STATUS_ORDER.index("other"), dtype=int)
    for r in res.rows:
        if r.get("controller") != controller:
            continue
        st = r.get("status")
        codes[hi[r["heading_error0"]], li[r["lateral_offset0"]]] = (
            STATUS_ORDER.index(st) if st in STATUS_ORDER else STATUS_ORDER.index("other"))
    return codes, hs, ls


def singular_set(settings, *, n: int = 241):
    """``e_p1 + L`` of the initial state on a fine (heading, lateral) grid (nominal model).

    Returns
    -------
    (H, Y, V) : numpy.ndarray, shape (n, n)
        Headings [rad], lateral offsets [m] and ``e_p1 + L`` [m]; its zero level is the
        singular set det κ = 0 (κ is singular where ``e_p1 = −L``).
    """
    import casadi as ca

    from wmr_symbolic.robot.model import build_model
    from wmr_symbolic.robot.scenarios import BUILTIN
    from wmr_symbolic.studies.robustness import relative_pose
    cfg = BUILTIN[settings.scenario]
    L = cfg.params.L
    hs = np.linspace(-math.pi, math.pi, n)
    ys = np.linspace(-settings.lateral_max, settings.lateral_max, n)
    H, Y = np.meshgrid(hs, ys, indexing="ij")
    poses = np.array([relative_pose(cfg.reference, L, h, y, settings.longitudinal)
                      for h, y in zip(H.ravel(), Y.ravel())])
    t = ca.SX.sym("t")
    ref0 = np.array(ca.Function("ref0", [t], [cfg.reference.expression(t)])(0.0)).ravel()
    xp = np.hstack([poses, np.zeros((poses.shape[0], 2))]).T
    e = np.array(build_model().error.map(xp.shape[1])(xp, ref0, cfg.params.vector()))
    return H, Y, (e[0] + L).reshape(H.shape)


def write_roa_report(res, out_dir, *, settings, command: str = "wmr roa") -> list:
    """Write ``roa.md`` and ``roa_maps.png`` (see the module docstring).

    Parameters
    ----------
    res : SweepResult
        Rows of the ROA sweep (:func:`wmr_symbolic.studies.roa.roa_spec`).
    out_dir : str or os.PathLike
    settings : ROASettings
    command : str

    Returns
    -------
    list of pathlib.Path
    """
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    from wmr_symbolic.studies.robustness import CONTROLLERS
    s = settings
    domain = 2 * math.pi * 2 * s.lateral_max
    n_pts = s.n_heading * s.n_lateral
    maps = {c: roa_grid(res, c) for c in s.controllers}
    H, Y, V = singular_set(s)
    digest = inputs_hash({"rows": list(res.rows), "settings": s.as_dict(), "report": "roa"})
    lines = [commented_header(command, digest, "md"), "# Region of attraction", "",
             f"Initial heading error θ0 − θ_T(0) over (−π, π] ({s.n_heading} points) and lateral "
             f"offset of the tracked point from the reference point over ±{s.lateral_max:g} m "
             f"({s.n_lateral} points), longitudinal offset {s.longitudinal:g} m, scenario "
             f"`{s.scenario}`, {s.t_final:g} s per run.  A point is `ok` when the run finished "
             "without numerical failure and |e_p| stayed below 0.02 m from its convergence time "
             "to the end.", "",
             "Area = fraction of the grid points with that status × the map's area "
             f"2π × {2 * s.lateral_max:g} = {domain:.4g} rad·m.  The dashed line in the maps "
             "is the singular set e_p1 + L = 0 of the initial state (det κ = 0), the solid line "
             "the boundary of the ok region.", "",
             "![maps](roa_maps.png)", "",
             "| controller | ok area [rad·m] | ok fraction | " + " | ".join(STATUS_ORDER[1:])
             + " | description |", "|---|---|---|" + "---|" * (len(STATUS_ORDER) - 1) + "---|"]
    for c, (codes, _, _) in maps.items():
        counts = [int(np.sum(codes == i)) for i in range(len(STATUS_ORDER))]
        frac = counts[0] / n_pts
        lines.append(f"| `{c}` | {frac * domain:.3f} | {100 * frac:.1f} % | "
                     + " | ".join(str(k) for k in counts[1:])
                     + f" | {CONTROLLERS[c].description} |")
    lines.append("")
    cmap = ListedColormap(_COLORS)
    hs, ls = maps[s.controllers[0]][1], maps[s.controllers[0]][2]
    dh, dl = hs[1] - hs[0], ls[1] - ls[0]
    extent = [hs[0] - dh / 2, hs[-1] + dh / 2, ls[0] - dl / 2, ls[-1] + dl / 2]
    n = len(maps)
    with staged_output(out_dir) as stage:
        fig = new_figure(figsize=(4.8 * n, 4.4))
        axs = fig.subplots(1, n, squeeze=False, sharey=True)
        for ax, (c, (codes, _, _)) in zip(axs[0], maps.items()):
            ax.imshow(codes.T, origin="lower", extent=extent, cmap=cmap, vmin=-0.5,
                      vmax=len(STATUS_ORDER) - 0.5, aspect="auto", interpolation="nearest")
            ok = (codes == 0).astype(float)
            if 0 < ok.sum() < ok.size:
                ax.contour(np.array(hs), np.array(ls), ok.T, levels=[0.5], colors="k",
                           linewidths=1.2)
            ax.contour(H, Y, V, levels=[0.0], colors="k", linestyles="--", linewidths=1.0)
            frac = ok.mean()
            ax.set_title(f"{c}: ok area {frac * domain:.2f} rad·m ({100 * frac:.0f} %)",
                         fontsize=10)
            ax.set_xlabel("heading error θ0 − θ_T(0) [rad]")
            ax.set_xlim(extent[0], extent[1])
            ax.set_ylim(extent[2], extent[3])
        axs[0][0].set_ylabel("lateral offset of the tracked point [m]")
        handles = [Patch(color=col, label=st) for st, col in zip(STATUS_ORDER, _COLORS)]
        fig.legend(handles=handles, loc="lower center", ncol=len(STATUS_ORDER), fontsize=8)
        fig.tight_layout(rect=(0, 0.07, 1, 1))
        save_png(fig, stage.path("roa_maps.png"), dpi=100)
        stage.write_text("roa.md", "\n".join(lines) + "\n")
    return [Path(out_dir) / "roa.md", Path(out_dir) / "roa_maps.png"]


def _ci(k, n):
    lo, hi = wilson_interval(k, n)
    return f"{100 * k / n:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"


def _num(v, fmt=".4g"):
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def write_montecarlo_report(res, out_dir, *, settings, inputs, command: str = "wmr roa") -> list:
    """Write ``montecarlo.md`` and ``montecarlo_sensitivity.png`` (see the module docstring).

    Parameters
    ----------
    res : SweepResult
        Rows of the Monte Carlo sweep (:func:`wmr_symbolic.studies.roa.montecarlo_spec`).
    out_dir : str or os.PathLike
    settings : ROASettings
    inputs : mapping
        The sampled inputs: sweep key -> (low, high, meaning)
        (:data:`wmr_symbolic.studies.roa.MC_INPUTS`).
    command : str

    Returns
    -------
    list of pathlib.Path
    """
    s = settings
    rows = list(res.rows)
    n = len(rows)
    MC_INPUTS = dict(inputs)
    inputs = list(MC_INPUTS)
    status: dict = {}
    for r in rows:
        status[r["status"]] = status.get(r["status"], 0) + 1
    digest = inputs_hash({"rows": rows, "settings": s.as_dict(), "inputs": MC_INPUTS,
                          "report": "montecarlo"})
    lines = [commented_header(command, digest, "md"), "# Monte Carlo study", "",
             f"{n} distinct samples of a scrambled Sobol design (`scipy.stats.qmc.Sobol`, seed "
             f"{s.seed}) over the inputs below, scenario `{s.mc_scenario}`, {s.mc_t_final:g} s "
             "per run, the paper's controller.  Success = status `ok` (finished, |e_p| < 0.02 m "
             "from the convergence time to the end).  Intervals are 95 % Wilson score "
             "intervals.", "", "| input | range | meaning |", "|---|---|---|"]
    lines += [f"| {k} | [{lo:g}, {hi:g}] | {why} |" for k, (lo, hi, why) in MC_INPUTS.items()]
    lines += ["", "## Success rate", "", "| status | runs | share [95 % CI] |", "|---|---|---|"]
    for st in sorted(status, key=lambda x: (x != "ok", x)):
        lines.append(f"| `{st}` | {status[st]} | {_ci(status[st], n)} |")
    lines += ["", "## Success rate per input quartile", "",
              "| input | Q1 | Q2 | Q3 | Q4 |", "|---|---|---|---|---|"]
    for k in inputs:
        bins = binned_success(rows, k, n_bins=4)
        cells = [f"[{b['low']:.3g}, {b['high']:.3g}]: {_ci(b['n_ok'], b['n'])}" for b in bins]
        lines.append(f"| {k} | " + " | ".join(cells) + " |")
    ok_rows = [r for r in rows if r["status"] == "ok"]
    sens = rank_sensitivity(ok_rows, inputs, _MC_METRICS)
    succ = rank_sensitivity([{**r, "success": 1.0 if r["status"] == "ok" else 0.0} for r in rows],
                            inputs, ["success"])["success"]
    cols = ["success"] + list(_MC_METRICS)
    lines += ["", "## Sensitivities", "",
              "Spearman rank correlation of each metric with each input (metrics: over the "
              f"{len(ok_rows)} successful runs; `success`: 1/0 over all {n} runs).  |ρ| near 1: "
              "the input decides the metric; near 0: no monotone influence.  The inputs are "
              "independent by design, so each ρ is that input's own effect.", "",
              "| input | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    R = np.full((len(inputs), len(cols)), np.nan)
    for i, k in enumerate(inputs):
        vals = [succ[k][0]] + [sens[m][k][0] for m in _MC_METRICS]
        R[i] = [np.nan if v is None else v for v in vals]
        lines.append(f"| {k} | " + " | ".join(_num(v, "+.3f") for v in vals) + " |")
    failed = sorted((r for r in rows if r["status"] != "ok"),
                    key=lambda r: (r.get("t_end") if r.get("t_end") is not None else math.inf,
                                   r["run_index"]))
    worst_ok = sorted((r for r in ok_rows if r.get("cost_ratio_lqr") is not None),
                      key=lambda r: (-r["cost_ratio_lqr"], r["run_index"]))
    head = "| run_id | status | t_end [s] | cost_ratio_lqr | " + " | ".join(inputs) + " |"
    sep = "|---|---|---|---|" + "---|" * len(inputs)

    def row_line(r):
        return (f"| `{r['run_id']}` | {r['status']} | {_num(r.get('t_end'))} | "
                f"{_num(r.get('cost_ratio_lqr'))} | "
                + " | ".join(_num(r.get(k)) for k in inputs) + " |")

    lines += ["", "## Worst cases", "",
              "Rerun one with its full trajectory and plots: `wmr roa --out <this folder> "
              "--rerun <run_id>` (or `wmr_symbolic.studies.robustness.rerun(folder / "
              "'montecarlo_runs', run_id)`).", "",
              f"### Failed runs ({len(failed)}; the 10 earliest failures)", ""]
    lines += ([head, sep] + [row_line(r) for r in failed[:10]]) if failed else ["No failed run."]
    lines += ["", "### Successful runs with the highest cost ratio to LQR (5)", "", head, sep]
    lines += [row_line(r) for r in worst_ok[:5]]
    lines += ["", "![sensitivities](montecarlo_sensitivity.png)", ""]
    with staged_output(out_dir) as stage:
        fig = new_figure(figsize=(1.1 * len(cols) + 2.5, 0.5 * len(inputs) + 1.8))
        ax = fig.subplots()
        im = ax.imshow(np.nan_to_num(R, nan=0.0), cmap="coolwarm", vmin=-1, vmax=1,
                       aspect="auto")
        for i in range(R.shape[0]):
            for j in range(R.shape[1]):
                ax.text(j, i, "–" if np.isnan(R[i, j]) else f"{R[i, j]:+.2f}", ha="center",
                        va="center", fontsize=7)
        ax.set_xticks(range(len(cols)), cols, rotation=30, ha="right", fontsize=8)
        ax.set_yticks(range(len(inputs)), inputs, fontsize=8)
        ax.set_title("Spearman rank correlation: metric vs input", fontsize=10)
        fig.colorbar(im, ax=ax, shrink=0.8)
        fig.tight_layout()
        save_png(fig, stage.path("montecarlo_sensitivity.png"), dpi=100)
        stage.write_text("montecarlo.md", "\n".join(lines) + "\n")
    return [Path(out_dir) / "montecarlo.md", Path(out_dir) / "montecarlo_sensitivity.png"]
