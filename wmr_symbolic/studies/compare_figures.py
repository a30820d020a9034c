"""The figures of ``compare.md`` (:func:`~wmr_symbolic.studies.compare_report.write_compare`).

Each function draws one PNG from the JSON-like report data of one scenario; nothing here
computes a number that is not in ``compare.json``.
"""

from __future__ import annotations

import numpy as np

from wmr_symbolic.core.artifacts import new_figure

__all__ = ["plot_costs", "plot_value_slices", "plot_horizon_study", "plot_hjb_residual"]

#: Unit of each error-state component x1..x4 (the paper's numbering): x = (e_p, x2) with
#: e_p [m] and x2 = de_p/dt + lambda e_p [m/s].
_X_UNITS = ("m", "m", "m/s", "m/s")


def _save(fig, path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def plot_costs(path, *, name: str, rep: dict) -> None:
    """Horizontal bars of cost / J* of each controller of a scenario report, from its own initial
    state; a run that stopped has no bar but its outcome in words."""
    from wmr_symbolic.studies.compare_markdown import _ref, controller_rows
    rows = controller_rows(rep)
    own = rep["initial_states"][0]
    ref = _ref(rep)
    fig = new_figure(figsize=(6, 3))
    ax = fig.subplots()
    labels = [r[0] for r in rows]
    y = np.arange(len(rows))[::-1]
    vals = [own["ratios"][r[1]] for r in rows]
    done = [v is not None for v in vals]
    ax.barh(y[done], [v for v in vals if v is not None], color="C0", label=f"J / {ref}")
    for yi, v, r in zip(y, vals, rows):
        if v is None:
            ax.text(1.0, yi, f"  {own['statuses'].get(r[2]) or 'not run'}", va="center",
                    fontsize=8, color="C3")
    ax.axvline(1.0, color="k", lw=0.8, label=f"{ref} (optimum)")
    if ref == "J*₀":
        ax.axvline(own["ratios"]["J_star"], color="k", lw=0.8, ls="--",
                   label="J*(h) (inputs held for h)")
    ax.set_yticks(y, labels, fontsize=8)
    ax.set_xlabel(f"cost / {ref} [–]")
    finite = [v for v in vals if v is not None]
    if finite:
        ax.set_xlim(min(0.95, min(finite) - 0.02), max(finite) * 1.05 + 0.02)
    ax.set_title(f"{name}: closed-loop cost from the own pose", fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    _save(fig, path)


def plot_value_slices(path, *, slices: dict) -> None:
    """J*, each ADP critic and x'Px along each slice ``x_i = a`` (one panel per slice)."""
    fig = new_figure(figsize=(9, 3))
    axs = fig.subplots(1, len(slices))
    for axx, (idx, d) in zip(np.atleast_1d(axs), slices.items()):
        ok = np.isfinite(d["J_star"])   # a failed J* solve is a gap, not a point
        axx.plot(d["a"][ok], d["J_star"][ok], "o-", label="J* (optimal cost)")
        for k, mark in zip([k for k in d if k.startswith("ADP")], ("s--", "^-.", "v--", "d-.")):
            axx.plot(d["a"], d[k], mark, label=f"W'Φ(x), {k.removeprefix('ADP ')} critic")
        axx.plot(d["a"], d["LQR"], ":", label="x'Px (LQR)")
        i = int(idx)
        axx.set_xlabel(f"x{i + 1} [{_X_UNITS[i]}] (other x = 0, θ = heading, t = 0)",
                       fontsize=8)
        axx.set_ylabel("cost from x [–]", fontsize=8)
        axx.legend(fontsize=6)
    _save(fig, path)


def plot_horizon_study(path, *, study: dict) -> None:
    """J_NMPC / J* against the horizon, one line per sample time."""
    fig = new_figure(figsize=(6, 3))
    ax = fig.subplots()
    for h in sorted({r["sample_s"] for r in study["rows"]}):
        rows = [r for r in study["rows"] if r["sample_s"] == h and r["ratio"] is not None]
        ax.plot([r["horizon_s"] for r in rows], [r["ratio"] for r in rows], "o-",
                label=f"sample h = {h:g} s")
    ax.axhline(1.0, color="k", lw=0.8, label="J* (optimum)")
    ax.set_xscale("log")
    ax.set_xlabel("horizon H [s]")
    ax.set_ylabel("J_NMPC / J* [–]")
    ax.legend(fontsize=8)
    _save(fig, path)


def plot_hjb_residual(path, *, hjb: dict) -> None:
    """Histograms of the relative HJB residuals (clipped to [-5, 5]) per weight set."""
    fig = new_figure(figsize=(6, 3))
    ax = fig.subplots()
    for lab, r in hjb.items():
        ax.hist(np.clip(r, -5, 5), bins=40, alpha=0.6,
                label="LQR weights" if lab == "lqr" else f"{lab} critic")
    ax.set_xlabel("HJB residual / (x'Qx + u'Ru) [–], clipped to [-5, 5]")
    ax.set_ylabel("sampled states [count]")
    ax.legend(fontsize=8)
    _save(fig, path)
