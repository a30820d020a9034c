"""The text of ``compare.md``: a verdict first, then the pose set, then one section per problem.

Everything here reads the report of :func:`wmr_symbolic.studies.compare_run.run_compare`
(``CompareResult.report``, the content of ``compare.json``) and the region-of-attraction areas
of ``wmr roa`` (:func:`wmr_symbolic.studies.roa_report.load_roa_areas`, optional); nothing is
computed that is not in them.

Layout
------
1. **Verdict**: one row per scenario and controller with the ratio to ``J*`` from the scenario's
   own pose and over the verified pose set (mean, max), the outcome, the region-of-attraction
   area where ``wmr roa`` mapped it and the work per control sample; then one sentence per
   controller.
2. **Pose set**: the extra initial poses, which ones were verified on which scenario and why the
   others were left out (said once, not per section).
3. **Sections**: one per scenario on the nominal plant, with its disturbed twin (same benchmark
   problem, same controllers, slip and disturbance on) folded in as differences.
"""

from __future__ import annotations

import numpy as np

from wmr_symbolic.robot.outcome import OUTCOME_TEXT

__all__ = ["controller_rows", "compare_markdown", "twins"]



def _design_region(settings: dict) -> str:
    """Where the designed critic's fitting points lie, from its recorded settings: the
    region (a box of centre c and half sides r, or a ball), points per weight and seed, then
    each further region, and the weighting of the regression's rows."""
    def one(s):
        c = ", ".join(f"{v:g}" for v in s["centre"])
        r = s["radius"]
        if s["region"] == "box":
            side = (f"|x − ({c})|∞ ≤ {r:g}" if not isinstance(r, list) else
                    f"the box ({c}) ± ({', '.join(f'{v:g}' for v in r)})")
        else:
            side = f"the ball |x − ({c})| ≤ {r:g}"
        return f"{side} ({s['points_per_weight']:g} per weight, seed {s['seed']})"
    parts = [one(settings)] + [one(a) for a in settings.get("also_regions", [])]
    rows = settings.get("row_weights", "none")
    return (" and ".join(parts)
            + (", each row scaled by 1/r (relative HJB residual)" if rows == "relative" else ""))

def _fmt(v, spec=".4g"):
    return "—" if v is None else format(v, spec)


def controller_rows(rep: dict) -> list[tuple]:
    """The controllers of one scenario report, in the order of the tables.

    Returns
    -------
    list of (label, cost key, status key, what)
        ``label`` names the controller in the tables (the preset for a built-in scenario, the
        configured run's name for a user's one), ``cost key`` its key in ``costs``/``ratios``,
        ``status key`` its key in ``statuses``, ``what`` one phrase for the sentence.
    """
    rows = []
    for preset, c in rep["controllers"].items():
        tag = "" if preset == "paper" else f"_{preset}"
        label = preset if c["source"] == "built-in" else c["name"]
        what = (f"the `{preset}` preset" if c["source"] == "built-in"
                else f"`{c['name']}` as configured in {c['source']}, preset `{preset}`")
        rows.append((f"ADP {label}", f"J_ADP{tag}", f"ADP{tag}", f"{what}, learning on"))
        rows.append((f"ADP {label} frozen", f"J_ADP{tag}_frozen", f"ADP{tag}_frozen",
                     f"{what}, critic frozen at its final weights"))
    if "J_designed" in rep["initial_states"][0]["costs"]:
        n = rep.get("designed_critic", {}).get("n_weights", "")
        rows.append(("designed critic", "J_designed", "designed",
                     f"the critic designed offline by least-squares policy iteration ({n} "
                     "weights, degrees 2–4), frozen"))
    rows.append(("LQR", "J_LQR", "LQR", "the LQR of system (9) at x = 0"))
    rows.append(("NMPC", "J_NMPC", "NMPC", "the real-time NMPC"))
    return rows


def twins(scenarios: dict) -> dict:
    """``{disturbed name: nominal name}`` for the disturbed twins of the report: a disturbed
    scenario with the same benchmark problem (``problem``), the same initial poses and the same
    controllers as a nominal one of the report."""
    out = {}
    for name, rep in scenarios.items():
        if not rep["disturbed"]:
            continue
        for other, o in scenarios.items():
            if (not o["disturbed"] and o["problem"] == rep["problem"]
                    and [e["pose0"] for e in o["initial_states"]]
                    == [e["pose0"] for e in rep["initial_states"]]
                    and [r[0] for r in controller_rows(o)] == [r[0] for r in controller_rows(rep)]):
                out[name] = other
                break
    return out


def _ref(rep: dict) -> str:
    """How the tables name the optimum a scenario's ratios divide by."""
    return {"J_star_0": "J*₀", "J_star": "J*(h)"}[rep["initial_states"][0].get(
        "ratio_reference", "J_star")]


def _roa_keys(rep: dict, skey: str) -> list:
    """The keys ``(scenario, controller)`` of ``wmr roa``'s maps
    (:func:`~wmr_symbolic.studies.roa_report.load_roa_areas`) that map the controller of
    status key ``skey`` of a scenario report: a built-in scenario's preset or ``lqr``; a
    configuration's own map (``configured``, the learning run only) or its robot's ``lqr``."""
    ctrls = rep["controllers"]
    if skey == "LQR":
        names = [rep["scenario"]] + [c["name"] for c in ctrls.values()]
        return [(n, "lqr") for n in names]
    for preset, c in ctrls.items():
        if skey == "ADP" + ("" if preset == "paper" else f"_{preset}"):
            if c["source"] == "built-in":
                return [(rep["scenario"], preset)]
            return [(c["name"], "configured")]
    return []


def _pose_ratios(rep: dict, key: str) -> list:
    return [e["ratios"][key] for e in rep["initial_states"]]


def _run_poses(rep: dict, key: str, skey: str) -> tuple:
    """``(ratios of the finished runs, number of runs, number stopped)`` over the poses where
    the controller ran (every pose scored; a report without the NMPC has none for it)."""
    ran = [e for e in rep["initial_states"] if e["statuses"].get(skey) is not None]
    done = [e["ratios"][key] for e in ran if e["ratios"][key] is not None]
    return done, len(ran), len(ran) - len(done)


def _work(skey: str, rep: dict) -> str:
    """Work per control sample of a controller (its status key), from the report
    (deterministic: operation counts, not times)."""
    ops = rep.get("operations", {})
    if skey == "NMPC":
        rhc = rep["initial_states"][0].get("rhc")
        if rhc is None:
            return "—"
        stages = int(round(rhc["horizon_s"] / rhc["sample_s"]))
        return f"1 QP of {stages} stages / {rhc['sample_s'] * 1e3:g} ms"
    n = ops.get(skey)
    return "—" if n is None else f"{n} ops / {rep['dt_s'] * 1e3:g} ms"


def _verdict(scenarios: dict, roa: dict | None) -> list[str]:
    tw = twins(scenarios)
    refs = sorted({_ref(r) for r in scenarios.values()})
    md = ["\n## Verdict\n",
          f"Cost / {' or '.join(refs)} of each controller: from the scenario's own initial pose, "
          "and the mean and "
          "the maximum over every pose scored (the own pose and the verified extra poses, see "
          "\"Pose set\"); \"—\" where a run stopped (its outcome says why).  J*₀ is the "
          "optimum of a controller that acts continuously (as the ADP and LQR loops at 1 kHz "
          "nearly do): the limit h → 0 of J*(h), the optimum over inputs held for h, by "
          "Richardson extrapolation from h, h/2 and h/4; the row `J*(h)` is what holding the "
          "inputs for h = 0.1 s costs, the NMPC's sampling.  A disturbed twin "
          "(slip and τ_d on, same problem) is the value after the arrow: there J* is the "
          "nominal optimum and no lower bound.  ROA area: the region of attraction "
          "`wmr roa` mapped for that scenario and controller (a folder given with `--roa`).  "
          "Work per sample: CasADi operations of the controller's update per control sample "
          "(ADP, LQR) or the NMPC's real-time iteration; the measured times are in `timing.json` "
          "and `wmr bench`.  Every controller, the NMPC included, runs from every pose.\n",
          "| scenario | controller | own pose | mean | max | outcome (own) | ROA area [rad·m] "
          "| work per sample |",
          "|---|---|---|---|---|---|---|---|"]
    for name, rep in scenarios.items():
        if name in tw:
            continue
        twin = next((d for d, n in tw.items() if n == name), None)
        rows = controller_rows(rep)
        if rep["initial_states"][0].get("ratio_reference") == "J_star_0":
            rows = [("J*(h)", "J_star", "J_star", "the optimum over inputs held for h")] + rows
        for label, key, skey, _ in rows:
            r = _pose_ratios(rep, key)
            ok, n_ran, n_stopped = _run_poses(rep, key, skey)
            own = _fmt(r[0], ".4f")
            status = rep["initial_states"][0]["statuses"].get(skey) or "—"
            if skey == "J_star":
                status = "solved" if status in ("Solve_Succeeded", "Solved_To_Acceptable_Level") \
                    else status
            if twin is not None and skey != "J_star":
                t = scenarios[twin]
                own += f" → {_fmt(_pose_ratios(t, key)[0], '.4f')}"
                status += f" → {t['initial_states'][0]['statuses'].get(skey) or '—'}"
            area = None
            if roa is not None:
                area = next((roa[k] for k in _roa_keys(rep, skey) if k in roa), None)
            scen = name + (f" (→ {twin})" if twin else "")
            if 0 < n_ran < len(r):   # a report where it did not run from every pose
                mean = mx = f"ran from {n_ran} of {len(r)} poses"
            else:
                mean = _fmt(float(np.mean(ok)), ".4f") if ok and not n_stopped else "—"
                mx = _fmt(max(ok) if ok else None, ".4f") + (
                    f" ({n_stopped} stopped)" if n_stopped else "")
            work = "—" if skey == "J_star" else _work(skey, rep)
            md.append(f"| {scen} | {label} | {own} | {mean} | {mx} | {status} | "
                      f"{_fmt(area and area['area'], '.3f')} | {work} |")
    md.append("")
    md += _sentences(scenarios, tw)
    return md


def _sentences(scenarios: dict, tw: dict) -> list[str]:
    """One sentence per controller: its range of ratios on the nominal plant, and how it ranks
    against the LQR, which any model-based design can have for free."""
    by_label: dict = {}
    for name, rep in scenarios.items():
        if rep["disturbed"]:
            continue
        for label, key, skey, what in controller_rows(rep):
            d = by_label.setdefault(label, {"what": what, "ratios": [], "lqr": [], "scen": [],
                                            "ref": _ref(rep)})
            for e in rep["initial_states"]:
                if e["ratios"][key] is not None and e["ratios"]["J_LQR"] is not None:
                    d["ratios"].append(e["ratios"][key])
                    d["lqr"].append(e["ratios"]["J_LQR"])
            d["scen"].append(name)
            d["stopped"] = d.get("stopped", 0) + _run_poses(rep, key, skey)[2]
    md = []
    for label, d in by_label.items():
        if not d["ratios"]:
            md.append(f"- **{label}** ({d['what']}): no run finished on the nominal plant.")
            continue
        r, lq = np.array(d["ratios"]), np.array(d["lqr"])
        lo, hi = f"{r.min():.4f}", f"{r.max():.4f}"
        span = lo if lo == hi else f"{lo}–{hi}"
        n_s = len(d["scen"])
        s = (f"- **{label}** ({d['what']}): {span} × {d['ref']} (mean {r.mean():.4f}) over "
             f"{r.size} "
             f"pose{'s' if r.size > 1 else ''} of {n_s} nominal scenario{'s' if n_s > 1 else ''}")
        if label != "LQR":
            better = int(np.sum(r < lq))
            s += (f"; below the LQR's cost at {better} of {r.size}" if better
                  else "; never below the LQR's cost")
        if d["stopped"]:
            s += f"; {d['stopped']} run(s) stopped"
        md.append(s + ".")
    return md


def _pose_set(scenarios: dict) -> list[str]:
    poses: dict = {}
    for name, rep in scenarios.items():
        for chk in rep.get("pose_checks", ()):
            poses.setdefault(tuple(chk["pose"]), {})[name] = chk
    if not poses:
        return []
    tw = twins(scenarios)   # a disturbed twin has its nominal scenario's J*, hence its checks
    names = [n for n in scenarios if n not in tw]
    md = ["\n## Pose set\n",
          "Besides its own pose every scenario is scored from these extra initial poses "
          "(x_M [m], y_M [m], θ [rad]).  A pose is scored only where its J* is verified: solved, "
          "unchanged by doubling the horizon and by halving the interval h "
          "(`wmr_symbolic.studies.pose_set`); ✓ = verified, with |J*(h) − J*(h/2)| / J*(h/2), "
          "the discretisation gap by which a closed loop may lie below J* from that pose; "
          "otherwise the reason it was left out."
          + (" A disturbed twin shares the checks of its nominal scenario." if tw else "")
          + "\n",
          "| pose | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    reasons: dict = {}
    for pose, by in poses.items():
        cells = []
        for n in names:
            chk = by.get(n)
            if chk is None:
                cells.append("—")
            elif chk["verified"]:
                cells.append(f"✓ {100 * chk['refinement_relative_change']:.2f} %")
            else:
                cells.append(chk["status"])
                reasons.setdefault((pose, chk["status"]), []).append((n, chk["reason"]))
        md.append(f"| {tuple(round(v, 3) for v in pose)} | " + " | ".join(cells) + " |")
    for (pose, status), where in reasons.items():
        md.append(f"\n- {tuple(round(v, 3) for v in pose)}, {status} "
                  f"({', '.join(n for n, _ in where)}): {where[0][1]}")
    return md


def _pose_table(rep: dict, rows) -> list[str]:
    labels = [r[0] for r in rows]
    limit = rep["initial_states"][0].get("ratio_reference") == "J_star_0"
    md = ["| pose0 | J*(h) | " + ("J*₀ | " if limit else "") + " | ".join(labels) + " | x0'Px0 | "
          + " | ".join(f"W'Φ(x0) {p}" for p in rep["controllers"]) + " |",
          "|---|---|" + ("---|" if limit else "")
          + "---|" * (len(labels) + 1 + len(rep["controllers"]))]
    for e in rep["initial_states"]:
        c, r = e["costs"], e["ratios"]

        def cell(k, c=c, r=r):
            return f"{_fmt(c[k])} ({_fmt(r[k], '.3f')})" if c[k] is not None else "—"
        first = (f"{cell('J_star')} | {c['J_star_0']:.4g}" if limit else f"{c['J_star']:.4g}")
        md.append(f"| {tuple(round(v, 2) for v in e['pose0'])} | {first} | "
                  + " | ".join(cell(k) for _, k, _, _ in rows) + f" | {cell('J_LQR_quadratic')} | "
                  + " | ".join(f"{e['critic_value'][p]:.4g}" for p in rep["controllers"]) + " |")
    return md


def _twin_table(rep: dict, twin: dict, name: str, rows) -> list[str]:
    md = [f"\n### With slip and disturbance: {name}\n",
          "The same controllers and poses with slip and τ_d on (observer and compensation as "
          "above): cost / J* and, in brackets, the change from the nominal run.\n",
          "| pose0 | " + " | ".join(r[0] for r in rows) + " |",
          "|---|" + "---|" * len(rows)]
    for e, en in zip(twin["initial_states"], rep["initial_states"]):
        cells = []
        for _, k, _, _ in rows:
            v, vn = e["ratios"][k], en["ratios"][k]
            cells.append("—" if v is None else (
                f"{v:.4f}" + ("" if vn is None else f" ({v - vn:+.1e})")))
        md.append(f"| {tuple(round(v, 2) for v in e['pose0'])} | " + " | ".join(cells) + " |")
    bad = {k: s for k, s in twin["initial_states"][0]["statuses"].items()
           if k != "J_star" and s not in (None, "ok")}
    if bad:
        md.append("\nOutcomes other than `ok` (own pose): "
                  + ", ".join(f"{k} {s}" for k, s in bad.items()) + ".")
    return md


def _section(name: str, rep: dict, twin: tuple | None) -> list[str]:
    """Markdown lines of one scenario section (the image line excepted)."""
    rows = controller_rows(rep)
    md = [f"\n## {name}\n",
          f"T = {rep['horizon_s']:g} s, h = {rep['interval_s']:g} s, "
          f"omega_ref = {rep['lqr']['omega_ref']:.4g} rad/s; Riccati residual "
          f"(relative) {rep['lqr']['riccati_residual_relative']:.2e}; source: {rep['source']}.\n",
          "Controllers: " + "; ".join(
              f"`{c['name']}` = " + (c["description"] if c["source"] == "built-in" else (
                  f"preset `{c['preset']}` ({c['description']}) with the settings of "
                  f"{c['source']}"))
              for c in rep["controllers"].values())
          + (".\n" if all(c["source"] == "built-in" for c in rep["controllers"].values())
             else "; the effective settings are under `controllers` in compare.json.\n"),
          f"Each cell is the cost and, in brackets, cost / {_ref(rep)}.  x0'Px0 is the LQR value "
          "function's estimate of the cost from the pose, W'Φ(x0) each critic's (its final "
          "weights from the own pose): how well each value function predicts J*.\n"]
    md += _pose_table(rep, rows)
    own = rep["initial_states"][0]
    chk = own["J_star_check"]
    md.append(f"\nJ* check (own x0): J*(T) = {chk['J_star']['cost']:.6g} "
              f"({chk['J_star']['iterations']} iterations); "
              f"J*(2T) = {_fmt(chk['J_star_2T'] and chk['J_star_2T']['cost'], '.6g')}, relative "
              f"change {_fmt(chk['doubling_relative_change'], '.2e')}; J*(h/2) = "
              f"{_fmt(chk['J_star_half_h'] and chk['J_star_half_h']['cost'], '.6g')}, "
              f"discretisation gap J*(h) - J*(h/2) = {_fmt(chk['discretization_gap'], '.3e')}, "
              f"extrapolated J*(h -> 0) = {_fmt(chk['J_star_extrapolated'], '.6g')}"
              + ("" if chk.get("J_star_quarter_h") is None else (
                  f"; J*(h/4) = {chk['J_star_quarter_h']['cost']:.6g}, J*₀ = "
                  f"{chk['J_star_limit']:.6g} ± {chk['J_star_limit_error']:.1e} (observed order "
                  f"{_fmt(chk['observed_order'], '.2f')})")) + ".\n")
    if "rhc" in own:
        rh = own["rhc"]
        md.append(f"NMPC ({rh.get('mode', 'exact')}, {rh['solver']}, horizon "
                  f"{rh['horizon_s']:g} s, sample "
                  f"{rh['sample_s']:g} s): status {rh['status']}, {rh['steps']} solves, "
                  f"{rh['failed_solves']} failed, mean iterations "
                  f"{rh['iterations_mean']:.2f} (solve times: timing.json, `wmr bench`).\n")
    dc = rep.get("designed_critic")
    if dc:
        ho = dc["hjb_held_out"]
        md.append(f"Designed critic (`wmr_symbolic.studies.designed_critic`): {dc['n_weights']} "
                  f"weights (monomials of degrees {', '.join(map(str, dc['degrees']))}), "
                  f"least-squares policy iteration from the LQR weights at "
                  f"{dc['points']['count']} points of {_design_region(dc['settings'])}, "
                  f"ω = {dc['omega_ref']:.4g} rad/s: {dc['status']} in "
                  f"{len(dc['iterations'])} iterations, condition number "
                  f"{dc['condition_number']:.3g}, regression residual {dc['residual']:.2g}; HJB "
                  f"residual relative to r on {ho['count']} held-out states median "
                  f"{ho['median_rel']:.2g}, p95 {ho['p95_rel']:.2g}.\n")
    h = rep["hjb_residual"]
    md.append("HJB residual on sampled states (relative to x'Qx + u_r'Ru_r): " + "; ".join(
        f"{'LQR weights' if k == 'lqr' else k} median "
        f"{v['relative']['median']:.3g}, p95 {v['relative']['p95']:.3g}" for k, v in h.items())
        + ".\n")
    W_lqr = np.asarray(rep["weights"]["lqr"])
    md.append("Final critic weights (own pose) against the LQR's x'Px in the same quadratic "
              "basis; x1..x4 are the four components of the error state x = (e_p, ė_p + λe_p), "
              "i.e. the paper's x1 = (x1, x2) and x2 = (x3, x4).\n")
    md.append("| weight | " + " | ".join(rep["weights"]["labels"]) + " | error vs LQR |")
    md.append("|---|" + "---|" * (len(rep["weights"]["labels"]) + 1))
    by_preset = rep["weights"].get("labels_by_preset", {})
    for k in list(rep["controllers"]) + ["lqr"]:
        W = np.asarray(rep["weights"][k])
        n_all = W.size
        if k in by_preset and by_preset[k] != rep["weights"]["labels"]:
            # a richer basis: its weights on the quadratic monomials (the rest is not in x'Px)
            W = W[[by_preset[k].index(lb) for lb in rep["weights"]["labels"]]]
        err = np.linalg.norm(W - W_lqr) / np.linalg.norm(W_lqr)
        name = "LQR" if k == "lqr" else k if W.size == n_all else f"{k} (quadratic part of {n_all})"
        md.append(f"| {name} | " + " | ".join(f"{w:.3g}" for w in W) + f" | {err:.2%} |")
    if "horizon_study" in rep:
        md += _study_markdown(rep["horizon_study"])
    for n in rep["notes"]:
        md.append(f"\n- {n}")
    if twin is not None:
        md += _twin_table(rep, twin[1], twin[0], rows)
        for n in twin[1]["notes"]:
            md.append(f"\n- {twin[0]}: {n}")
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


def _intro(header: str) -> list[str]:
    return [header, "# Controller comparison on the benchmark problem\n",
            "All costs are `int_0^T (x'Qx + u_r'R u_r) dt + x(T)' P x(T)` over the scenario's "
            "`T = t_final`, with the scenario's Q, R, lambda, the same initial plant state and the "
            "LQR `P` as tail estimate; every closed loop runs with `compensate_nominal = true` "
            "(the ADP runs keep every other setting of their configuration; `wmr simulate` "
            "reports the `running_cost` of a run as configured, without the terminal term).  "
            "`J*` is the optimum of the same functional over piecewise-constant `u_r` (interval "
            "h, IPOPT, multiple shooting, e_p1 + L >= kappa_margin as a state bound) for system "
            "(9) closed by (theta, t) — see `wmr_symbolic.studies.compare_scenario`.  On the "
            "nominal plant no closed loop can be below `J*` except by the discretisation gap "
            "(estimated per section).  NMPC = receding horizon at 1/h Hz (real-time iteration: "
            "one Gauss-Newton QP per sample, HPIPM), zero-order hold over the plant (RK4 at the "
            "scenario dt) with the same observer and compensation.  Outcomes: "
            + OUTCOME_TEXT + ".\n"]


def compare_markdown(*, report: dict, header: str, roa: dict | None = None,
                     images: dict | None = None) -> str:
    """The text of ``compare.md``.

    Parameters
    ----------
    report : dict
        ``CompareResult.report``.
    header : str
        The generated-file header (command and inputs hash).
    roa : dict, optional
        ``{(scenario, controller): {"area": ...}}``
        (:func:`~wmr_symbolic.studies.roa_report.load_roa_areas`).
    images : dict of str to list of str, optional
        The figure files of each scenario, shown at the end of its section.

    Returns
    -------
    str
    """
    scenarios = report["scenarios"]
    tw = twins(scenarios)
    md = _intro(header) + _verdict(scenarios, roa) + _pose_set(scenarios)
    images = images or {}
    for name, rep in scenarios.items():
        if name in tw:
            continue
        twin = next(((d, scenarios[d]) for d, n in tw.items() if n == name), None)
        md += _section(name, rep, twin)
        files = list(images.get(name, ())) + (list(images.get(twin[0], ())) if twin else [])
        if files:
            md.append("\n" + " ".join(f"![{f}]({f})" for f in files) + "\n")
    return "\n".join(md) + "\n"
