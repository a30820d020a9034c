"""Summaries and reports of a sweep's result table.

:func:`summarize` computes the numbers: counts, success rates (overall, per value or bin of every
swept parameter) and metric statistics over the successful runs.  :func:`write_report` writes
``sweep.md`` and PNG plots from them.  Both take a
:class:`~wmr_symbolic.engines.sweep.SweepResult` (from :func:`~wmr_symbolic.engines.sweep.run_sweep`
or :func:`~wmr_symbolic.engines.sweep.load_runs`) or a plain list of row dicts.  Missing or
non-finite values are dropped and counted; they never reach a report.
"""

from __future__ import annotations

import math
import re
from numbers import Integral, Real
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from wmr_symbolic.core.artifacts import (
    canonical_json,
    commented_header,
    inputs_hash,
    new_figure,
    save_png,
    staged_output,
)
from wmr_symbolic.core.errors import WMRTypeError
from wmr_symbolic.engines.sweep import SweepResult
from wmr_symbolic.engines.sweep_spec import RESERVED_COLUMNS

__all__ = ["summarize", "write_report", "wilson_interval", "rank_sensitivity", "binned_success",
           "tick_labels_overlap"]

#: Two-sided 95 % standard normal quantile (Wilson intervals).
Z95 = 1.959963984540054


# ====================================================================== statistics
def wilson_interval(k: int, n: int, *, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``k / n``.

    Parameters
    ----------
    k : int
        Successes, ``0 <= k <= n``.
    n : int
        Trials, ``n >= 1``.
    z : float
        Standard normal quantile (default: 95 % two-sided).

    Returns
    -------
    (low, high) : tuple of float
        Bounds in [0, 1].  Unlike the normal approximation it stays inside [0, 1] and is
        not degenerate at ``k = 0`` or ``k = n``.
    """
    if isinstance(n, bool) or not isinstance(n, Integral) or n < 1:
        raise WMRTypeError(f"n: expected an integer >= 1, found {n!r}")
    if isinstance(k, bool) or not isinstance(k, Integral) or not 0 <= k <= n:
        raise WMRTypeError(f"k: expected an integer in [0, n = {n}], found {k!r}")
    p = k / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    low = 0.0 if k == 0 else max(0.0, centre - half)
    high = 1.0 if k == n else min(1.0, centre + half)
    return low, high


def rank_sensitivity(rows, inputs: Sequence[str], metrics: Sequence[str]) -> dict:
    """Spearman rank correlation of every metric with every input.

    Parameters
    ----------
    rows : sequence of dict
        Table rows; a pair (input, metric) uses the rows where both are finite numbers.
    inputs, metrics : sequence of str
        Column names.

    Returns
    -------
    dict
        ``{metric: {input: (rho, n)}}``; ``rho`` is None when fewer than 3 rows qualify or a
        column is constant.
    """
    from scipy.stats import spearmanr
    out = {}
    for m in metrics:
        out[m] = {}
        for k in inputs:
            pairs = [(r.get(k), r.get(m)) for r in rows]
            pairs = [(float(a), float(b)) for a, b in pairs
                     if isinstance(a, Real) and isinstance(b, Real)
                     and math.isfinite(a) and math.isfinite(b)]
            rho = None
            if len(pairs) >= 3:
                a, b = np.array(pairs).T
                if np.ptp(a) > 0 and np.ptp(b) > 0:
                    rho = float(spearmanr(a, b).statistic)
            out[m][k] = (rho, len(pairs))
    return out


def binned_success(rows, key: str, *, n_bins: int = 4, success_key: str = "status") -> list[dict]:
    """Success rate with a Wilson interval per quantile bin of a numeric input.

    Returns
    -------
    list of dict
        ``low``, ``high`` (bin edges), ``n``, ``n_ok``, ``rate``, ``ci`` per bin.
    """
    vals = np.array([float(r[key]) for r in rows])
    ok = np.array([r.get(success_key) == "ok" for r in rows])
    edges = np.quantile(vals, np.linspace(0, 1, n_bins + 1))
    out = []
    for b in range(n_bins):
        sel = (vals >= edges[b]) & ((vals < edges[b + 1]) if b < n_bins - 1 else
                                    (vals <= edges[b + 1]))
        n = int(sel.sum())
        if n:
            k = int(ok[sel].sum())
            out.append({"low": float(edges[b]), "high": float(edges[b + 1]), "n": n, "n_ok": k,
                        "rate": k / n, "ci": wilson_interval(k, n)})
    return out


# ====================================================================== summaries and reports
def _as_rows(table) -> tuple[list[dict], tuple, tuple]:
    """(rows, swept_keys, output_keys) of a SweepResult or a sequence of dicts."""
    if isinstance(table, SweepResult):
        return list(table.rows), table.swept_keys, table.output_keys
    if isinstance(table, (list, tuple)) and all(isinstance(r, Mapping) for r in table):
        rows = [dict(r) for r in table]
        keys = sorted({k for r in rows for k in r} - set(RESERVED_COLUMNS))
        return rows, (), tuple(keys)
    raise WMRTypeError(f"table: expected a SweepResult or a list of dicts, found {type(table).__name__}")


def _finite(values) -> tuple[np.ndarray, int, int]:
    """(finite float array, n_missing, n_non_finite) of numeric-or-None values."""
    arr, missing, nonfin = [], 0, 0
    for v in values:
        if v is None or isinstance(v, (bool, str)):
            missing += 1
        elif isinstance(v, Real):
            if math.isfinite(v):
                arr.append(float(v))
            else:
                nonfin += 1
        else:
            missing += 1
    return np.array(arr, dtype=float), missing, nonfin


def _metric_values(rows, key):
    """(finite values, n_missing, n_non_finite, rows kept) of one metric column.

    A value written empty because it was non-finite (listed in the row's ``non_finite`` column)
    counts as non-finite, not as missing.
    """
    vals, kept, missing, nonfin = [], [], 0, 0
    for r in rows:
        v = r.get(key)
        if isinstance(v, Real) and not isinstance(v, bool):
            if math.isfinite(v):
                vals.append(float(v))
                kept.append(r)
            else:
                nonfin += 1
        elif v is None and key in str(r.get("non_finite") or "").split(";"):
            nonfin += 1
        else:
            missing += 1
    return np.array(vals, dtype=float), missing, nonfin, kept


def _is_numeric_column(rows, key) -> bool:
    vals = [r.get(key) for r in rows if r.get(key) is not None]
    return bool(vals) and all(isinstance(v, Real) and not isinstance(v, bool) for v in vals)


def _groups(rows, key, ok, max_levels=12, n_bins=8) -> list[dict]:
    """Success rate per value (few distinct values) or per equal-width bin of ``key``."""
    vals = [r.get(key) for r in rows]
    distinct = {canonical_json(v): v for v in vals if v is not None}
    numeric = _is_numeric_column(rows, key)
    out = []
    if len(distinct) <= max_levels or not numeric:
        order = sorted(distinct.values(), key=lambda v: (type(v).__name__, v))
        for level in order:
            sel = [i for i, v in enumerate(vals) if v is not None and canonical_json(v) == canonical_json(level)]
            n_ok = sum(ok[i] for i in sel)
            out.append({"label": _fmt(level), "value": level, "n": len(sel), "n_ok": n_ok,
                        "success_rate": n_ok / len(sel)})
        return out
    x, _, _ = _finite(vals)
    lo, hi = float(x.min()), float(x.max())
    edges = np.linspace(lo, hi, n_bins + 1)
    for b in range(n_bins):
        a, c = edges[b], edges[b + 1]
        sel = [i for i, v in enumerate(vals) if isinstance(v, Real) and math.isfinite(v)
               and (a <= v < c or (b == n_bins - 1 and v == c))]
        if not sel:
            continue
        n_ok = sum(ok[i] for i in sel)
        out.append({"label": f"[{_fmt(a)}, {_fmt(c)}{']' if b == n_bins - 1 else ')'}",
                    "low": float(a), "high": float(c), "n": len(sel), "n_ok": n_ok,
                    "success_rate": n_ok / len(sel)})
    return out


def summarize(table, *, success_key: str = "status", metrics: Sequence[str] | None = None,
              swept_keys: Sequence[str] | None = None) -> dict:
    """Counts, success rates and metric statistics of a sweep table.

    Parameters
    ----------
    table : SweepResult or list of dict
        The rows.
    success_key : str
        Column whose value ``"ok"`` (or ``True``) marks a successful run.
    metrics : sequence of str, optional
        Numeric columns to describe (default: all numeric output columns).
    swept_keys : sequence of str, optional
        Parameters for the success-rate breakdown (default: the table's swept keys).

    Returns
    -------
    dict
        ``n_runs``, ``n_ok``, ``n_failed``, ``success_rate`` (None for an empty table),
        ``status_counts``, ``metrics`` (per column over successful runs: ``n``, ``n_missing``,
        ``n_non_finite``, and ``min``/``max``/``mean``/``median``/``p90`` when ``n > 0``) and
        ``by_parameter`` (per swept key: list of groups with ``label``, ``n``, ``n_ok``,
        ``success_rate``).  Every number is finite.
    """
    rows, default_swept, default_out = _as_rows(table)
    ok = [r.get(success_key) in ("ok", True) for r in rows]
    metrics = list(metrics) if metrics is not None else [
        k for k in default_out if _is_numeric_column(rows, k)]
    swept = list(swept_keys) if swept_keys is not None else list(default_swept)
    status: dict[str, int] = {}
    for r in rows:
        s = str(r.get(success_key))
        status[s] = status.get(s, 0) + 1
    ok_rows = [r for r, good in zip(rows, ok) if good]
    stats = {}
    for m in metrics:
        x, missing, nonfin, _ = _metric_values(ok_rows, m)
        st = {"n": int(x.size), "n_missing": missing, "n_non_finite": nonfin}
        if x.size:
            st.update(min=float(x.min()), max=float(x.max()), mean=float(x.mean()),
                      median=float(np.median(x)), p90=float(np.percentile(x, 90)))
        stats[m] = st
    n_ok = sum(ok)
    return {"n_runs": len(rows), "n_ok": n_ok, "n_failed": len(rows) - n_ok,
            "success_rate": (n_ok / len(rows)) if rows else None,
            "status_counts": dict(sorted(status.items())), "metrics": stats,
            "by_parameter": {k: _groups(rows, k, ok) for k in swept}}


def _fmt(v) -> str:
    """A value as a report shows it: numbers to 6 digits, "—" for a missing or non-finite one."""
    if v is None or isinstance(v, bool):
        return {None: "—", True: "true", False: "false"}[v]
    if isinstance(v, Real):
        x = float(v)
        return "—" if not math.isfinite(x) else str(int(v)) if isinstance(v, Integral) else f"{x:.6g}"
    return str(v)


def _md_cell(v) -> str:
    return _fmt(v).replace("|", "\\|").replace("\n", " ")


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def _label(name: str, units: Mapping) -> str:
    """Axis label of a column: ``name [unit]`` (``[-]`` for a quantity without a unit)."""
    return f"{name} [{units.get(name, '-')}]"


def tick_labels_overlap(ax, axis: str = "x") -> bool:
    """Whether two drawn tick labels of ``ax`` overlap (the figure is drawn to measure them)."""
    fig = ax.figure
    fig.draw_without_rendering()
    renderer = fig.canvas.get_renderer()
    labels = ax.get_xticklabels() if axis == "x" else ax.get_yticklabels()
    boxes = [t.get_window_extent(renderer) for t in labels if t.get_visible() and t.get_text()]
    return any(a.overlaps(b) for i, a in enumerate(boxes) for b in boxes[i + 1:])


def _bar_ticks(ax, labels):
    """Category tick labels that do not overlap: upright at 8 pt where they fit, else rotated
    by 45 degrees and, if they still collide, by 60 degrees at 6 pt."""
    fig = ax.figure
    for options in ({"fontsize": 8}, {"rotation": 45, "ha": "right", "fontsize": 8},
                    {"rotation": 60, "ha": "right", "fontsize": 6}):
        ax.set_xticks(range(len(labels)), labels, **options)
        fig.tight_layout()
        if not tick_labels_overlap(ax):
            return


def write_report(table, out_dir, *, metrics: Sequence[str] | None = None,
                 worst_key: str | None = None, higher_is_worse: bool = True, worst_n: int = 10,
                 success_key: str = "status", title: str | None = None,
                 command: str = "wmr sweep report", notes: Sequence[str] = (),
                 units: Mapping[str, str] | None = None, figures: list | None = None
                 ) -> list[Path]:
    """Write ``sweep.md`` and PNG plots of a sweep table.

    Plots: ``status.png`` (run count per status and success rate), ``hist_<metric>.png`` for
    every metric with finite values, ``success_vs_<param>.png`` (success rate vs each swept
    parameter: per value, or per bin for continuous parameters).  ``sweep.md`` lists the counts,
    metric statistics, the worst cases by ``worst_key`` and the first failed runs.  Missing or
    non-finite metric values are dropped and their number is stated.

    Parameters
    ----------
    table : SweepResult or list of dict
        The rows.
    out_dir : str or os.PathLike
        Output folder (may be the sweep folder).  Files appear only if all were produced.
    metrics : sequence of str, optional
        Numeric columns to plot (default: all numeric output columns).
    worst_key : str, optional
        Metric ranking the worst cases (default: the first metric).
    higher_is_worse : bool
        Ranking direction of ``worst_key``.
    worst_n : int
        Number of worst cases and failed runs listed.
    success_key : str
        Column marking success (value ``"ok"``).
    title : str, optional
        Report title.
    command : str
        Command named in the header.
    notes : sequence of str
        Paragraphs written under the title (e.g. what success means, which configuration ran).
    units : mapping, optional
        Column name -> unit for the axis labels (``name [unit]``; ``[-]`` where none is given).
    figures : list, optional
        When given, every figure drawn is appended to it as ``(file name, Figure)`` (for tests
        that inspect the figures).

    Returns
    -------
    list of pathlib.Path
        The files written.
    """
    rows, swept, _ = _as_rows(table)
    units = dict(units or {})
    notes = [str(n) for n in notes]
    summ = summarize(table, success_key=success_key, metrics=metrics)
    metric_names = list(summ["metrics"])
    if worst_key is None and metric_names:
        worst_key = metric_names[0]
    digest = inputs_hash({"rows": rows, "options": {
        "metrics": metric_names, "worst_key": worst_key, "higher_is_worse": higher_is_worse,
        "worst_n": worst_n, "success_key": success_key, "title": title, "notes": notes}})
    lines = [commented_header(command, digest, "md"), f"# {title or 'Sweep report'}", ""]
    for note in notes:
        lines += [note, ""]
    rate = summ["success_rate"]
    lines += [f"- runs: {summ['n_runs']}", f"- successful (`{success_key}` = ok): {summ['n_ok']}",
              f"- failed: {summ['n_failed']}",
              f"- success rate: {'—' if rate is None else f'{100 * rate:.1f} %'}", "",
              "| status | runs |", "|---|---|"]
    lines += [f"| {_md_cell(s)} | {n} |" for s, n in summ["status_counts"].items()]
    lines.append("")
    written: list[str] = []
    with staged_output(out_dir) as stage:
        # ---- status / success rate
        fig = new_figure(figsize=(6, 3.5))
        ax = fig.subplots()
        names = list(summ["status_counts"]) or ["(no runs)"]
        counts = list(summ["status_counts"].values()) or [0]
        ax.bar(range(len(names)), counts,
               color=["tab:green" if n == "ok" else "tab:red" for n in names])
        ax.set_xlabel(f"outcome ({success_key}) [-]")
        _bar_ticks(ax, names)
        ax.set_ylabel("runs [count]")
        ax.set_title("runs per outcome, success rate "
                     + ("—" if rate is None else f"{100 * rate:.1f} %"))
        fig.tight_layout()
        save_png(fig, stage.path("status.png"), dpi=100)
        if figures is not None:
            figures.append(("status.png", fig))
        written.append("status.png")
        lines += ["![runs per status](status.png)", "", "## Metrics (successful runs)", ""]
        if metric_names:
            lines += ["| metric | n | dropped (missing) | dropped (non-finite) | min | median | "
                      "mean | p90 | max |", "|---|---|---|---|---|---|---|---|---|"]
        else:
            lines.append("No numeric metric columns.")
        ok_rows = [r for r in rows if r.get(success_key) in ("ok", True)]
        for m in metric_names:
            st = summ["metrics"][m]
            lines.append(f"| {m} | {st['n']} | {st['n_missing']} | {st['n_non_finite']} | "
                         + " | ".join(_fmt(st.get(k)) for k in ("min", "median", "mean", "p90", "max"))
                         + " |")
        lines.append("")
        for m in metric_names:
            st = summ["metrics"][m]
            x, missing, nonfin, _ = _metric_values(ok_rows, m)
            if not x.size:
                lines.append(f"- `{m}`: no finite value among successful runs, no histogram.")
                continue
            fig = new_figure(figsize=(6, 3.5))
            ax = fig.subplots()
            ax.hist(x, bins=min(30, max(5, int(np.sqrt(x.size)))), color="tab:blue",
                    label=f"successful runs ({x.size})")
            ax.set_xlabel(_label(m, units))
            ax.set_ylabel("runs [count]")
            ax.legend(fontsize=8, loc="best")
            ax.set_title(f"{m}: {x.size} successful runs"
                         + (f" ({missing + nonfin} dropped: missing/non-finite)" if missing + nonfin else ""))
            fig.tight_layout()
            fname = f"hist_{_safe(m)}.png"
            save_png(fig, stage.path(fname), dpi=100)
            if figures is not None:
                figures.append((fname, fig))
            written.append(fname)
            lines.append(f"![{m}]({fname})")
            lines.append(f"<br>`{m}`: {x.size} values plotted, {missing} missing and {nonfin} "
                         f"non-finite dropped.")
            lines.append("")
        # ---- success rate vs parameters
        if summ["by_parameter"]:
            lines += ["", "## Success rate vs swept parameters", ""]
        for key, groups in summ["by_parameter"].items():
            if not groups:
                lines.append(f"- `{key}`: no values.")
                continue
            fig = new_figure(figsize=(6, 3.5))
            ax = fig.subplots()
            ax.bar(range(len(groups)), [100 * g["success_rate"] for g in groups], color="tab:green")
            ax.set_ylim(0, 105)
            ax.set_xlabel(_label(key, units))
            # bins drawn with 3 digits (the table below gives them in full)
            _bar_ticks(ax, [f"[{g['low']:.3g},\n{g['high']:.3g}" + g["label"][-1]
                            if "low" in g else g["label"] for g in groups])
            ax.set_ylabel("success rate [%]")
            ax.set_title(f"success rate vs {key}")
            fig.tight_layout()
            fname = f"success_vs_{_safe(key)}.png"
            save_png(fig, stage.path(fname), dpi=100)
            if figures is not None:
                figures.append((fname, fig))
            written.append(fname)
            lines += [f"![success vs {key}]({fname})", "", f"| {key} | runs | ok | success rate |",
                      "|---|---|---|---|"]
            lines += [f"| {_md_cell(g['label'])} | {g['n']} | {g['n_ok']} | "
                      f"{100 * g['success_rate']:.1f} % |" for g in groups]
            lines.append("")
        # ---- worst cases and failures
        show = ["run_index", "run_id", *swept]
        if worst_key is not None:
            ranked = [(v, r) for r in ok_rows for v in [r.get(worst_key)]
                      if isinstance(v, Real) and not isinstance(v, bool) and math.isfinite(v)]
            ranked.sort(key=lambda t: (-t[0] if higher_is_worse else t[0], t[1].get("run_index", 0)))
            lines += ["", f"## Worst {min(worst_n, len(ranked))} successful runs by `{worst_key}` "
                      f"({'highest' if higher_is_worse else 'lowest'} first)", ""]
            if ranked:
                lines += ["| " + " | ".join(show + [worst_key]) + " |",
                          "|" + "---|" * (len(show) + 1)]
                lines += ["| " + " | ".join(_md_cell(r.get(c)) for c in show) + f" | {_fmt(v)} |"
                          for v, r in ranked[:worst_n]]
            else:
                lines.append("No successful run with a finite value.")
        failed = [r for r in rows if r.get(success_key) not in ("ok", True)]
        lines += ["", f"## Failed runs (first {min(worst_n, len(failed))} of {len(failed)})", ""]
        if failed:
            lines += ["| " + " | ".join(show + ["status", "error"]) + " |",
                      "|" + "---|" * (len(show) + 2)]
            lines += ["| " + " | ".join(_md_cell(r.get(c)) for c in show + [success_key, "error"]) + " |"
                      for r in failed[:worst_n]]
        else:
            lines.append("None.")
        written.insert(0, "sweep.md")
        stage.write_text("sweep.md", "\n".join(lines) + "\n")
    return [Path(out_dir) / f for f in written]
