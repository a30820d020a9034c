"""Reports of the region-of-attraction maps and of the Monte Carlo study (``wmr roa``).

:func:`write_roa_report` writes ``roa.md`` (area of each map, counts per outcome), ``roa.json``
(the same numbers with each map's configuration and effective controller settings, read back by
:func:`load_roa_areas`) and ``roa_maps.png`` (the maps side by side: status per grid point, the boundary of the ok
region and the singular set e_p1 + L = 0 of the initial state).  :func:`write_montecarlo_report`
writes ``montecarlo.md`` (success rates with Wilson intervals, overall and per input quartile;
rank sensitivities; worst cases with their inputs and run ids) and ``montecarlo_sensitivity.png``.
Both read only the sweep tables (:class:`~wmr_symbolic.engines.sweep.SweepResult`), so a
report can be rewritten without recomputing a run.  The numbers are computed by
:mod:`wmr_symbolic.studies.roa`.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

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
from wmr_symbolic.engines.sweep_report import (
    binned_success,
    rank_sensitivity,
    wilson_interval,
)
from wmr_symbolic.robot.outcome import OUTCOME_TEXT

__all__ = ["STATUS_ORDER", "ROA_JSON_KEYS", "roa_grid", "singular_set", "write_roa_report",
           "write_montecarlo_report", "mc_groups", "load_roa_areas", "roa_maps", "map_config"]

#: Statuses in the order of the maps' legend (others are drawn as "other").
STATUS_ORDER = ("ok", "not_converged", "singular_kappa", "torque_bound", "non_finite_state",
                "solver_failed", "other")
_COLORS = ("#2ca02c", "#f2c84b", "#d62728", "#9467bd", "#222222", "#1f77b4", "#aaaaaa")
_MC_METRICS = ("convergence_time", "cost_ratio_lqr", "final_error", "rms_error_after_convergence",
               "peak_torque", "observer_error_rms")

#: The keys of ``roa.json`` (its ``_keys`` block).
ROA_JSON_KEYS = {
    "_keys": "this table",
    "_generated_by": "command that wrote this file",
    "_inputs_sha256": "hash of the inputs (the map runs' rows and the study settings)",
    "outcome": "what `ok` means (wmr_symbolic.robot.outcome.OUTCOME_TEXT)",
    "grid": "the map grid: heading_error0 [rad] and lateral_offset0 [m] as {n, low, high}, "
            "longitudinal_offset0 [m], t_final [s] of each run, area [rad m] of the map",
    "maps": "one entry per map: scenario (name), file (the --config file, null for a built-in "
            "scenario), controller (name), description, settings (the effective configuration "
            "of the map's runs, ScenarioConfig.to_dict(), before the grid sets the initial pose "
            "and horizon), area (ok area [rad m]), fraction (ok share of the grid points), "
            "counts (grid points per outcome), n_points",
}


def roa_grid(res, controller: str, *, scenario: str | None = None):
    """Outcome codes of one map, shape ``(n_heading, n_lateral)``.

    The grid is the sorted distinct ``heading_error0`` and ``lateral_offset0`` values of the
    table (the same for every map).

    Parameters
    ----------
    res : SweepResult
    controller : str
    scenario : str, optional
        The map's scenario (needed when the table holds several, ``wmr roa --config``).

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
        if scenario is not None and r.get("scenario") != scenario:
            continue
        st = r.get("status")
        codes[hi[r["heading_error0"]], li[r["lateral_offset0"]]] = (
            STATUS_ORDER.index(st) if st in STATUS_ORDER else STATUS_ORDER.index("other"))
    return codes, hs, ls


def singular_set(settings, *, n: int = 241, config=None):
    """``e_p1 + L`` of the initial state on a fine (heading, lateral) grid (nominal model).

    Parameters
    ----------
    settings : ROASettings
    n : int
        Points per axis.
    config : ScenarioConfig, optional
        The map's scenario (default: the built-in ``settings.scenario``).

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
    cfg = BUILTIN[settings.scenario] if config is None else config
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


def _lqr_robot(cfg):
    """What the LQR map of ``cfg`` depends on: its robot, reference, disturbance, Q, R,
    observer and bounds (the critic's settings, the name, the preset and the initial state
    reset, since the LQR policy replaces the critic and the map sets the initial pose)."""
    from wmr_symbolic.studies.robustness import CONTROLLERS
    lqr = CONTROLLERS["lqr"].configure(cfg)
    c0 = type(cfg.controller)()
    ctrl = replace(lqr.controller, alpha1=c0.alpha1, alpha2=c0.alpha2, stabilizing_switch=False)
    return replace(lqr, name="lqr", preset="paper", t_final=cfg.dt, pose0=(0.0, 0.0, 0.0),
                   W0=(0.0,) * len(cfg.W0), controller=ctrl)


def roa_maps(settings) -> list:
    """The maps of a study, as ``(scenario, controller)`` pairs.

    Without configurations: ``settings.scenario`` with every controller of
    ``settings.controllers``.  With configurations: each configuration with its own controller
    (``configured``), then ``lqr`` and ``nmpc`` on the first configuration of each distinct
    robot/reference (configurations that differ only in the critic's settings share one LQR
    and one NMPC map).
    """
    from wmr_symbolic.studies.robustness import CONFIGURED
    if not settings.configs:
        return [(settings.scenario, c) for c in settings.controllers]
    maps = [(u.name, CONFIGURED) for u in settings.configs]
    seen = []
    for u in settings.configs:
        key = _lqr_robot(u.config)
        if key not in seen:
            seen.append(key)
            maps += [(u.name, "lqr"), (u.name, "nmpc")]
    return maps


def map_config(settings, scenario: str, controller: str):
    """The effective configuration of one map: the scenario configured for the controller
    (the map's grid then sets the initial pose and the horizon)."""
    from wmr_symbolic.studies.robustness import configured_scenario
    return configured_scenario(scenario, controller, configs=settings.configs or None)


#: Heading ticks of the maps: multiples of π/2 [rad].
_PI_TICKS = ([-math.pi, -math.pi / 2, 0.0, math.pi / 2, math.pi], ["−π", "−π/2", "0", "π/2", "π"])


def _map_entries(res, settings):
    """Per map: (label, scenario, controller, file, codes, effective config)."""
    files = {u.name: u.file for u in settings.configs}
    out = []
    for scen, ctrl in roa_maps(settings):
        codes, hs, ls = roa_grid(res, ctrl, scenario=scen if settings.configs else None)
        label = f"{scen} · {ctrl}" if settings.configs else ctrl
        out.append({"label": label, "scenario": scen, "controller": ctrl,
                    "file": files.get(scen), "codes": codes, "hs": hs, "ls": ls,
                    "config": map_config(settings, scen, ctrl)})
    return out


def write_roa_report(res, out_dir, *, settings, command: str = "wmr roa",
                     figures: list | None = None) -> list:
    """Write ``roa.md``, ``roa.json`` and ``roa_maps.png`` (see the module docstring).

    Parameters
    ----------
    res : SweepResult
        Rows of the ROA sweep (:func:`wmr_symbolic.studies.roa.roa_spec`).
    out_dir : str or os.PathLike
    settings : ROASettings
    command : str
    figures : list, optional
        When given, the figure drawn is appended as ``(file name, Figure)`` (for tests).

    Returns
    -------
    list of pathlib.Path
    """
    from matplotlib.colors import ListedColormap
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from wmr_symbolic.studies.robustness import CONFIGURED, CONTROLLERS
    s = settings
    domain = 2 * math.pi * 2 * s.lateral_max
    n_pts = s.n_heading * s.n_lateral
    maps = _map_entries(res, s)
    digest = inputs_hash({"rows": list(res.rows), "settings": s.as_dict(), "report": "roa"})
    if s.configs:
        ran = ("User configurations (`--config`), each with its own controller exactly as "
               "configured (`configured`), and LQR (`lqr`) once per distinct robot/reference: "
               + ", ".join(f"`{u.name}` (`{u.file}`)" for u in s.configs)
               + ".  The effective settings of every map are in `roa.json` (`maps[].settings`).")
        where = "the configuration's own reference"
    else:
        ran = (f"Scenario `{s.scenario}` with the controllers "
               + ", ".join(f"`{c}`" for c in s.controllers)
               + "; their effective settings are in `roa.json` (`maps[].settings`).")
        where = f"scenario `{s.scenario}`"
    rules = sorted({m["config"].controller.actuator for m in maps})
    ran += (f"  Actuator rule of the maps: {', '.join(f'`{r}`' for r in rules)} (`saturate`: a "
            "torque beyond `torque_bound` is clipped, as the guarded C controller does; `stop`: "
            "the run stops with `torque_bound`).")
    lines = [commented_header(command, digest, "md"), "# Region of attraction", "", ran, "",
             f"Initial heading error θ0 − θ_T(0) over (−π, π] ({s.n_heading} points) and lateral "
             f"offset of the tracked point from the reference point over ±{s.lateral_max:g} m "
             f"({s.n_lateral} points), longitudinal offset {s.longitudinal:g} m, {where}, "
             f"{s.t_final:g} s per run.  Outcome: {OUTCOME_TEXT}.", "",
             "Area = fraction of the grid points with that outcome × the map's area "
             f"2π × {2 * s.lateral_max:g} = {domain:.4g} rad·m.  The dashed line in the maps "
             "is the singular set e_p1 + L = 0 of the initial state (det κ = 0), the solid line "
             "the boundary of the ok region.", "",
             "![maps](roa_maps.png)", "",
             "| controller | scenario | ok area [rad·m] | ok fraction | "
             + " | ".join(STATUS_ORDER[1:]) + " | description |",
             "|---|---|---|---|" + "---|" * (len(STATUS_ORDER) - 1) + "---|"]
    records = []
    for m in maps:
        counts = [int(np.sum(m["codes"] == i)) for i in range(len(STATUS_ORDER))]
        frac = counts[0] / n_pts
        c = m["controller"]
        desc = (f"{m['scenario']}'s own controller (`{m['file']}`)" if c == CONFIGURED
                else CONTROLLERS[c].description)
        lines.append(f"| `{c}` | `{m['scenario']}` | {frac * domain:.3f} | {100 * frac:.1f} % | "
                     + " | ".join(str(k) for k in counts[1:]) + f" | {desc} |")
        records.append({"scenario": m["scenario"], "file": m["file"], "controller": c,
                        "description": desc, "settings": m["config"].to_dict(),
                        "area": frac * domain, "fraction": frac, "n_points": n_pts,
                        "counts": dict(zip(STATUS_ORDER, counts))})
    lines.append("")
    hs, ls = maps[0]["hs"], maps[0]["ls"]
    doc = {"_keys": ROA_JSON_KEYS, "_generated_by": command, "_inputs_sha256": digest,
           "outcome": OUTCOME_TEXT,
           "grid": {"heading_error0": {"n": len(hs), "low": hs[0], "high": hs[-1]},
                    "lateral_offset0": {"n": len(ls), "low": ls[0], "high": ls[-1]},
                    "longitudinal_offset0": s.longitudinal, "t_final": s.t_final,
                    "area": domain},
           "maps": records}
    cmap = ListedColormap(_COLORS)
    dh, dl = hs[1] - hs[0], ls[1] - ls[0]
    extent = [hs[0] - dh / 2, hs[-1] + dh / 2, ls[0] - dl / 2, ls[-1] + dl / 2]
    n = len(maps)
    with staged_output(out_dir) as stage:
        fig = new_figure(figsize=(4.8 * n, 4.4))
        axs = fig.subplots(1, n, squeeze=False, sharey=True)
        for ax, m in zip(axs[0], maps):
            codes = m["codes"]
            ax.imshow(codes.T, origin="lower", extent=extent, cmap=cmap, vmin=-0.5,
                      vmax=len(STATUS_ORDER) - 0.5, aspect="auto", interpolation="nearest")
            ok = (codes == 0).astype(float)
            if 0 < ok.sum() < ok.size:
                ax.contour(np.array(hs), np.array(ls), ok.T, levels=[0.5], colors="k",
                           linewidths=1.2)
            H, Y, V = singular_set(s, config=m["config"])
            ax.contour(H, Y, V, levels=[0.0], colors="k", linestyles="--", linewidths=1.0)
            frac = ok.mean()
            ax.set_title(f"{m['label']}: ok area {frac * domain:.2f} rad·m ({100 * frac:.0f} %)",
                         fontsize=10)
            ax.set_xticks(*_PI_TICKS)
            ax.set_xlabel("heading error θ0 − θ_T(0) [rad]")
            ax.set_xlim(extent[0], extent[1])
            ax.set_ylim(extent[2], extent[3])
        axs[0][0].set_ylabel("lateral offset of the tracked point [m]")
        handles = [Patch(color=col, label=st) for st, col in zip(STATUS_ORDER, _COLORS)]
        handles += [Line2D([], [], color="k", lw=1.2, label="boundary of the ok region"),
                    Line2D([], [], color="k", lw=1.0, ls="--",
                           label="singular set e_p1 + L = 0 (det κ = 0)")]
        fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=8)
        fig.tight_layout(rect=(0, 0.13, 1, 1))
        save_png(fig, stage.path("roa_maps.png"), dpi=100)
        if figures is not None:
            figures.append(("roa_maps.png", fig))
        stage.write_text("roa.md", "\n".join(lines) + "\n")
        stage.write_text("roa.json", json_text(doc))
    return [Path(out_dir) / f for f in ("roa.md", "roa.json", "roa_maps.png")]


def load_roa_areas(path) -> dict:
    """The ok areas of a ``wmr roa`` report, by map.

    Parameters
    ----------
    path : str or os.PathLike
        ``roa.json``, or the folder holding it (the ``--out`` of ``wmr roa``).

    Returns
    -------
    dict
        ``{(scenario name, controller name): {"area": float [rad m], "fraction": float,
        "counts": {outcome: int}, "n_points": int, "file": str or None, "description": str}}``.

    Raises
    ------
    ConfigError
        The file is missing, is not JSON, or lacks the keys :data:`ROA_JSON_KEYS` describes.
    """
    p = Path(path)
    p = p / "roa.json" if p.is_dir() else p
    where = f"region-of-attraction report {str(p)!r}"
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{where}: expected roa.json written by `wmr roa`, found no file") \
            from None
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{where}: expected JSON, found error: {exc}") from None
    maps = doc.get("maps") if isinstance(doc, dict) else None
    if not isinstance(maps, list):
        raise ConfigError(f"{where}: expected a list 'maps' (keys of ROA_JSON_KEYS), found "
                          f"{type(maps).__name__}")
    out = {}
    for i, m in enumerate(maps):
        try:
            key = (str(m["scenario"]), str(m["controller"]))
            entry = {"area": float(m["area"]), "fraction": float(m["fraction"]),
                     "counts": {str(k): int(v) for k, v in dict(m["counts"]).items()},
                     "n_points": int(m["n_points"]), "file": m.get("file"),
                     "description": str(m["description"])}
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"{where}: maps[{i}]: expected scenario, controller, area, "
                              f"fraction, counts, n_points and description, found error "
                              f"{type(exc).__name__}: {exc}") from None
        if not all(math.isfinite(entry[k]) for k in ("area", "fraction")):
            raise ConfigError(f"{where}: maps[{i}]: expected a finite area and fraction, found "
                              f"{entry['area']!r}, {entry['fraction']!r}")
        if key in out:
            raise ConfigError(f"{where}: maps[{i}]: expected one map per (scenario, controller), "
                              f"found {key} twice")
        out[key] = entry
    return out


def _ci(k, n):
    lo, hi = wilson_interval(k, n)
    return f"{100 * k / n:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"


def _num(v, fmt=".4g"):
    """A table cell: "—" for a quantity the run did not reach (missing or non-finite)."""
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def _wrap(name: str, width: int = 12) -> str:
    """A column name broken at its underscores into lines of about ``width`` characters (so
    the tick labels stand upright without overlapping)."""
    out, line = [], ""
    for part in name.split("_"):
        piece = part if not line else f"{line}_{part}"
        if line and len(piece) > width:
            out.append(line + "_")
            line = part
        else:
            line = piece
    return "\n".join(out + [line])


def _mc_sections(rows, inputs, MC_INPUTS, level):
    """(lines, R, cols) of the Monte Carlo sections over ``rows`` (one scenario)."""
    n = len(rows)
    status: dict = {}
    for r in rows:
        status[r["status"]] = status.get(r["status"], 0) + 1
    h = "#" * level
    lines = ["", f"{h} Success rate", "", "| outcome | runs | share [95 % CI] |", "|---|---|---|"]
    for st in sorted(status, key=lambda x: (x != "ok", x)):
        lines.append(f"| `{st}` | {status[st]} | {_ci(status[st], n)} |")
    lines += ["", f"{h} Success rate per input quartile", "",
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
    lines += ["", f"{h} Sensitivities", "",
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
    head = "| run_id | outcome | t_end [s] | cost_ratio_lqr | " + " | ".join(inputs) + " |"
    sep = "|---|---|---|---|" + "---|" * len(inputs)

    def row_line(r):
        return (f"| `{r['run_id']}` | {r['status']} | {_num(r.get('t_end'))} | "
                f"{_num(r.get('cost_ratio_lqr'))} | "
                + " | ".join(_num(r.get(k)) for k in inputs) + " |")

    lines += ["", f"{h} Worst cases", "",
              "Rerun one with its full trajectory and plots: `wmr roa --out <this folder> "
              "--rerun <run_id>` (or `wmr_symbolic.studies.robustness.rerun(folder / "
              "'montecarlo_runs', run_id)`).  A run that stopped did not reach its horizon: "
              "its cost ratio shows \"—\".", "",
              f"{h}# Failed runs ({len(failed)}; the 10 earliest failures)", ""]
    lines += ([head, sep] + [row_line(r) for r in failed[:10]]) if failed else ["No failed run."]
    lines += ["", f"{h}# Successful runs with the highest cost ratio to LQR (5)", "", head, sep]
    lines += [row_line(r) for r in worst_ok[:5]]
    return lines, R, cols


def write_montecarlo_report(res, out_dir, *, settings, inputs, command: str = "wmr roa",
                            figures: list | None = None) -> list:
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
    figures : list, optional
        When given, the figure drawn is appended as ``(file name, Figure)`` (for tests).

    Returns
    -------
    list of pathlib.Path
    """
    s = settings
    rows = list(res.rows)
    MC_INPUTS = dict(inputs)
    inputs = list(MC_INPUTS)
    digest = inputs_hash({"rows": rows, "settings": s.as_dict(),
                          "inputs": {k: list(v) for k, v in MC_INPUTS.items()},
                          "report": "montecarlo"})
    groups = [g for g in mc_groups(rows, s) if g[1]]
    if not groups:
        raise ConfigError("montecarlo rows: expected runs of the study's controllers "
                          f"({', '.join(s.controllers)}), found none")
    if s.configs:
        ran = ("the user configurations " + ", ".join(f"`{u.name}` (`{u.file}`)"
                                                       for u in s.configs)
               + ", each with its own controller exactly as configured and with its robot's LQR "
               "(effective settings in `roa.json`, `maps[].settings`; the observer gain is "
               "an input of the design; the slip and τ_d factors scale the configuration's own "
               "amplitudes, so they do nothing where it has none)")
    else:
        ran = (f"scenario `{s.mc_scenario}` from its own initial pose, every sample with every "
               "controller (" + ", ".join(f"`{c}`" for c in s.controllers) + ")")
    n = len(groups[0][1])
    lines = [commented_header(command, digest, "md"), "# Monte Carlo study", "",
             f"{n} distinct samples of a scrambled Sobol design (`scipy.stats.qmc.Sobol`, seed "
             f"{s.seed}) over the inputs below, {ran}, {s.mc_t_final:g} s per run.  Success = "
             f"outcome `ok`: {OUTCOME_TEXT}.  Intervals are 95 % Wilson score intervals.  The "
             "controllers compared on the same samples, with intervals on their differences: "
             "`paired.md`.", "",
             "| input | range | meaning | why this range |", "|---|---|---|---|"]
    lines += [f"| {k} | [{lo:g}, {hi:g}] | {why} | {reason} |"
              for k, (lo, hi, why, reason) in MC_INPUTS.items()]
    panels = []
    for name, grows in groups:
        lines += ["", f"## `{name}`"]
        body, R, cols = _mc_sections(grows, inputs, MC_INPUTS, 3)
        lines += body
        panels.append((name, R, cols))
    lines += ["", "![sensitivities](montecarlo_sensitivity.png)", ""]
    with staged_output(out_dir) as stage:
        cols = panels[0][2]
        fig = new_figure(figsize=(1.1 * len(cols) + 2.5,
                                  (0.5 * len(inputs) + 1.8) * len(panels)))
        axs = fig.subplots(len(panels), 1, squeeze=False)[:, 0]
        for ax, (name, R, cols) in zip(axs, panels):
            im = ax.imshow(np.nan_to_num(R, nan=0.0), cmap="coolwarm", vmin=-1, vmax=1,
                           aspect="auto")
            for i in range(R.shape[0]):
                for j in range(R.shape[1]):
                    ax.text(j, i, "—" if np.isnan(R[i, j]) else f"{R[i, j]:+.2f}", ha="center",
                            va="center", fontsize=7)
            ax.set_xticks(range(len(cols)), [_wrap(c) for c in cols], fontsize=8)
            ax.set_yticks(range(len(inputs)), inputs, fontsize=8)
            ax.set_xlabel("metric of the run (success: 1/0) [-]", fontsize=8)
            ax.set_ylabel("sampled input [-]", fontsize=8)
            ax.set_title(f"Spearman rank correlation: metric vs input ({name})", fontsize=10)
            fig.colorbar(im, ax=ax, shrink=0.8, label="Spearman ρ [-]")
        fig.tight_layout()
        save_png(fig, stage.path("montecarlo_sensitivity.png"), dpi=100)
        if figures is not None:
            figures.append(("montecarlo_sensitivity.png", fig))
        stage.write_text("montecarlo.md", "\n".join(lines) + "\n")
    return [Path(out_dir) / "montecarlo.md", Path(out_dir) / "montecarlo_sensitivity.png"]


def mc_groups(rows, settings) -> list:
    """The Monte Carlo rows by arm: ``[(label, rows)]``, one per controller (with
    configurations: per configuration, its own controller and its LQR)."""
    from wmr_symbolic.studies.sweep_controllers import CONFIG_CONTROLLERS
    if settings.configs:
        return [(f"{u.name} · {c}", [r for r in rows if r.get("scenario") == u.name
                                     and r.get("controller") == c])
                for u in settings.configs for c in CONFIG_CONTROLLERS]
    return [(c, [r for r in rows if r.get("controller") == c]) for c in settings.controllers]
