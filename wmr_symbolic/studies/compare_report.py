"""What ``wmr compare`` and ``wmr derive`` write about the comparison: Markdown, JSON and plots.

Nothing here solves anything: :func:`write_compare` turns the
:class:`~wmr_symbolic.studies.compare_result.CompareResult` of
:func:`wmr_symbolic.studies.compare_run.run_compare` into ``compare.md``, ``compare.json`` (the
deterministic part, in the report's key order), ``timing.json`` (the wall-clock timings, see
:func:`split_timing`) and the per-scenario plots.  It draws the figures of the plot arrays
itself and leaves the rest to :func:`render_compare`, which needs the report only: so
``compare.md`` and the report's figures can be rendered again from a written ``compare.json``
(the fast staleness test does).  :func:`benchmark_problem_markdown` describes the benchmark problem of
:mod:`wmr_symbolic.studies.benchmark_problem` for ``derivations/benchmark_problem.md``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from wmr_symbolic.core.checks import check_real
from wmr_symbolic.core.errors import ParameterError, WMRTypeError
from wmr_symbolic.robot.scenarios import BUILTIN, ScenarioConfig
from wmr_symbolic.studies.benchmark_problem import lqr_design
from wmr_symbolic.studies.compare_figures import (
    plot_costs,
    plot_hjb_residual,
    plot_horizon_study,
    plot_value_slices,
)
from wmr_symbolic.studies.compare_markdown import compare_markdown
from wmr_symbolic.studies.compare_result import CompareResult

__all__ = ["write_compare", "render_compare", "figure_files", "report_json_text",
           "split_timing", "benchmark_problem_markdown"]


# ---------------------------------------------------------------------------------------------
# the files
# ---------------------------------------------------------------------------------------------
def _render(jobs, workers: int) -> None:
    """Draw the figures ``jobs = [(plot function, path, kwargs)]``, in forked processes if
    ``workers > 1`` (each figure is independent; the files are the same either way)."""
    from wmr_symbolic.core.parallel import in_forked_processes
    in_forked_processes([(fn, (path,), kwargs, str(path)) for fn, path, kwargs in jobs],
                        workers=workers)


def figure_files(report: dict) -> dict:
    """The figures of each scenario of a comparison report, in the order ``compare.md`` shows
    them.

    Parameters
    ----------
    report : dict
        ``CompareResult.report`` (or the content of a written ``compare.json``).

    Returns
    -------
    dict of str to list of str
        Per scenario: ``<name>_costs.png``, ``<name>_value_slices.png`` (nominal plant with
        ``slice_points > 0``, where ``run_compare`` computes the slices),
        ``<name>_hjb_residual.png`` and ``<name>_horizon_study.png`` (the study scenario).
    """
    slices = bool(report["settings"]["slice_points"])
    out = {}
    for name, rep in report["scenarios"].items():
        files = [f"{name}_costs.png"]
        if slices and not rep["disturbed"]:
            files.append(f"{name}_value_slices.png")
        files.append(f"{name}_hjb_residual.png")
        if "horizon_study" in rep:
            files.append(f"{name}_horizon_study.png")
        out[name] = files
    return out


def report_json_text(report: dict) -> str:
    """The text of ``compare.json``: the deterministic part of ``report``
    (:func:`split_timing`), floats rounded to 10 significant digits, the keys in the report's
    own order (the order of the sections and table rows of ``compare.md``, so that the
    Markdown can be rendered again from the file: :func:`render_compare`)."""
    import json

    from wmr_symbolic.core.artifacts import round_floats
    clean, _ = split_timing(report)
    return json.dumps(round_floats(clean), indent=2, allow_nan=False) + "\n"


def _render_report(st, *, report: dict, command: str, roa: dict | None,
                   workers: int) -> list[str]:
    """The files of :func:`render_compare` into the stage ``st``."""
    from wmr_symbolic.core.artifacts import commented_header, inputs_hash, json_text
    inputs = {"settings": report["settings"], "scenarios": list(report["scenarios"])}
    if roa is not None:
        inputs["roa"] = sorted([list(k), v] for k, v in roa.items())
    header = commented_header(command, inputs_hash(inputs), "md")
    images = figure_files(report)
    jobs, files = [], []
    for name, rep in report["scenarios"].items():
        jobs.append((plot_costs, st.path(f"{name}_costs.png"), {"name": name, "rep": rep}))
        files.append(f"{name}_costs.png")
        if "horizon_study" in rep:
            jobs.append((plot_horizon_study, st.path(f"{name}_horizon_study.png"),
                         {"study": rep["horizon_study"]}))
            files.append(f"{name}_horizon_study.png")
    _render(jobs, workers)
    st.write_text("compare.md", compare_markdown(report=report, header=header, roa=roa,
                                                 images=images))
    st.write_text("compare.json", report_json_text(report))
    _, timing = split_timing(report)
    st.write_text("timing.json", json_text(timing))   # run-dependent, not committed
    return ["compare.md", "compare.json", "timing.json"] + files


def render_compare(*, out_dir, report: dict, command: str, workers: int = 1,
                   roa: dict | None = None) -> list[str]:
    """Write what a comparison report alone determines (all-or-nothing): ``compare.md``,
    ``compare.json``, ``timing.json`` and the figures drawn from the report (costs, horizon
    study); :func:`write_compare` adds the figures of the plot arrays (value slices, HJB
    residuals) and renders the rest through this function.

    Parameters
    ----------
    out_dir : str or os.PathLike
        Output folder.
    report : dict
        ``CompareResult.report``, or a written ``compare.json`` loaded in its key order (the
        Markdown of the two is the same up to the 10-digit rounding of the file).
    command : str
        Command line for the header.
    workers : int
        Processes that draw the figures (forked, POSIX).
    roa : dict, optional
        Region-of-attraction areas for the verdict
        (:func:`~wmr_symbolic.studies.roa_report.load_roa_areas`); they enter the inputs hash.

    Returns
    -------
    list of str
        Files written (relative to ``out_dir``).
    """
    if not isinstance(report, dict):
        raise WMRTypeError(f"report: expected a dict, found {type(report).__name__}")
    from wmr_symbolic.core.artifacts import staged_output
    workers = int(check_real(workers, "workers", positive=True, integer=True))
    with staged_output(out_dir) as st:
        return _render_report(st, report=report, command=command, roa=roa, workers=workers)


def write_compare(*, out_dir, result: CompareResult, command: str, workers: int = 1,
                  roa: dict | None = None) -> list[str]:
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
    roa : dict, optional
        Region-of-attraction areas for the verdict
        (:func:`~wmr_symbolic.studies.roa_report.load_roa_areas`); they enter the inputs hash.

    Returns
    -------
    list of str
        Files written (relative to ``out_dir``): the three text files, then per scenario its
        :func:`figure_files`.  The figures of the plot arrays are drawn here, everything else
        by :func:`render_compare`.

    Raises
    ------
    ParameterError
        If the arrays have no value-function slices for a scenario whose figures include
        them (or slices for one whose figures do not).
    """
    if not isinstance(result, CompareResult):
        raise WMRTypeError(f"result: expected CompareResult, found {type(result).__name__}")
    from wmr_symbolic.core.artifacts import staged_output
    workers = int(check_real(workers, "workers", positive=True, integer=True))
    report, arrays = result.report, result.arrays
    images = figure_files(report)
    jobs = []
    with staged_output(out_dir) as st:
        for name in report["scenarios"]:
            want = f"{name}_value_slices.png" in images[name]
            if want != bool(arrays[name]["slices"]):
                raise ParameterError(
                    f"arrays[{name!r}]['slices']: expected "
                    f"{'value-function slices' if want else 'none'} (figures {images[name]}), "
                    f"found {len(arrays[name]['slices'])} slices")
            if want:
                jobs.append((plot_value_slices, st.path(f"{name}_value_slices.png"),
                             {"slices": arrays[name]["slices"]}))
            jobs.append((plot_hjb_residual, st.path(f"{name}_hjb_residual.png"),
                         {"hjb": arrays[name]["hjb"]}))
        _render(jobs, workers)
        _render_report(st, report=report, command=command, roa=roa, workers=workers)
    return ["compare.md", "compare.json", "timing.json"] + [f for fs in images.values()
                                                             for f in fs]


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
