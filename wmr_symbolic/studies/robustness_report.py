"""The failure-regions report of a WMR sweep: where in parameter space the closed loop fails.

:func:`write_failure_regions` writes ``failure_regions.md`` (swept parameters ranked by their
influence on success, parameter ranges per status, per random sample how often it fails) and
``failure_map.png`` (runs by status over the most decisive parameter pairs) for a
:class:`~wmr_symbolic.engines.sweep.SweepResult` of
:func:`~wmr_symbolic.studies.robustness.run_closed_loop`.  The generic sweep report
(``sweep.md``) is :func:`wmr_symbolic.engines.sweep_report.write_report`.
"""

from __future__ import annotations

import itertools
from pathlib import Path

from wmr_symbolic.core.artifacts import (
    commented_header,
    inputs_hash,
    new_figure,
    save_png,
    staged_output,
)
from wmr_symbolic.engines.sweep_report import summarize
from wmr_symbolic.robot.outcome import OUTCOME_TEXT

__all__ = ["write_failure_regions"]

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
