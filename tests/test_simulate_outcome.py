"""``wmr simulate``: one cost (its ``running_cost`` is the compare's), one outcome (the shared
definition, "—" for what a stopped run did not reach), the L = 0 run (exit 1, finite part
written) and figures with a quantity and a unit on every axis and every line in a legend."""

import json
import re
from dataclasses import replace

import pytest

from wmr_symbolic.cli import main
from wmr_symbolic.core.artifacts import round_floats
from wmr_symbolic.robot.closedloop import WMRClosedLoop
from wmr_symbolic.robot.outcome import OUTCOME_TEXT
from wmr_symbolic.robot.results import METRIC_KEYS
from wmr_symbolic.robot.scenarios import BUILTIN, with_preset
from wmr_symbolic.studies.simulate import (
    FIGURES,
    TUNING,
    excitation,
    plot_excitation,
    run_config,
    summary_markdown,
    tuning_study,
)


def _cfg(name="line_nominal", t_final=1.0, **controller):
    cfg = BUILTIN[name]
    return replace(cfg, t_final=t_final, controller=replace(cfg.controller, **controller))


@pytest.fixture(scope="module")
def runs(build_cache):
    """A finished run that has not settled (1 s), and one stopped at the torque bound at t = 0
    (R = 0.001 I asks for 135 N m > 100 N m; the actuator's stop rule: the default saturating
    actuator runs on)."""
    return {"short": run_config(_cfg(), build_cache=build_cache),
            "stopped": run_config(_cfg(R_diag=(0.001, 0.001), actuator="stop"),
                                  build_cache=build_cache)}


# ------------------------------------------------------------------------------ one cost
def test_simulate_running_cost_is_the_compares_running_cost(build_cache):
    """A simulate run of the compare's scored configuration gives the compare's running cost
    (to the rounding of metrics.json); the compare's J adds the terminal cost; the configured
    run (compensate_nominal = false) is another number, so the names must differ."""
    from wmr_symbolic.studies.benchmark_problem import lqr_design
    from wmr_symbolic.studies.compare import _scored_config, closed_loop_cost
    cfg = replace(BUILTIN["circle_disturbed"], t_final=6.0)
    scored = _scored_config(cfg)
    design = lqr_design(scored)
    sim = run_config(scored, build_cache=build_cache)
    cmp = closed_loop_cost(loop=WMRClosedLoop(scored, build_cache=build_cache), design=design)
    assert "cost" not in sim.metrics
    assert round_floats(sim.metrics)["running_cost"] == round_floats(cmp.running_cost)
    xT = sim.x[-1]
    assert cmp.cost == pytest.approx(sim.metrics["running_cost"] + xT @ design.P @ xT,
                                     rel=1e-12)
    configured = run_config(cfg, build_cache=build_cache)
    assert not configured.config["controller"]["compensate_nominal"]
    assert abs(configured.metrics["running_cost"] - cmp.running_cost) > 1e-3
    doc = METRIC_KEYS["running_cost"]
    assert "x(T)'Px(T)" in doc and "compensate_nominal = true" in doc


# ------------------------------------------------------------------------------ one ok
def test_metrics_carry_the_shared_outcome(runs):
    short, stopped = runs["short"].metrics, runs["stopped"].metrics
    assert short["status"] == "ok" and short["final_error"] > 0.02
    assert short["outcome"] == "not_converged"
    assert stopped["status"] == stopped["outcome"] == "torque_bound"
    assert "outcome" in METRIC_KEYS and OUTCOME_TEXT in METRIC_KEYS["outcome"]


def test_summary_gives_the_outcome_and_dashes_for_a_stopped_run(runs):
    short, stopped = runs["short"], runs["stopped"]
    results = [stopped if "0.001" in label else short for label, _ in TUNING]
    rows = tuning_study(results=results)
    row = next(r for r in rows if r["label"] == "R = 0.001 I")
    assert row["outcome"] == "torque_bound" and row["t_end"] == 0.0
    for key in ("convergence_time", "final_error", "peak_torque", "running_cost"):
        assert row[key] is None, key
    conv = {"scenario": "s", "t_final": 1.0, "dt": 0.001, "max_abs_diff_pose": 0.0,
            "max_abs_diff_wheel_speeds": 0.0, "max_abs_diff_weights": 0.0,
            "max_abs_diff_observer": 0.0, "max_rel_diff_cost": 0.0}
    md = summary_markdown([short, stopped], rows, conv, command="test")
    assert "| outcome |" in md and "| status |" not in md
    assert f"| {short.name} | paper | not_converged | — |" in md
    assert f"| {stopped.name} | paper | torque_bound | — | — | — | — | — | — |" in md
    assert "| R = 0.001 I | torque_bound | — | — | — | — |" in md
    assert f"Outcome: {OUTCOME_TEXT}." in md
    assert stopped.metrics["failure"] in md        # the stopped-runs note says why
    assert "x(T)ᵀPx(T)" in md and "compensate_nominal = true" in md


def _write_toml(path, text):
    path.write_text(text)
    return str(path)


def test_wmr_simulate_prints_the_outcome(tmp_path, capsys):
    f = _write_toml(tmp_path / "short.toml", 'base = "line_nominal"\nt_final = 1.0\n')
    assert main(["simulate", "--config", f, "--out", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err
    assert "outcome not_converged" in err and "running cost" in err
    doc = json.loads((tmp_path / "out" / "line_nominal_custom" / "metrics.json").read_text())
    assert doc["metrics"]["outcome"] == "not_converged"
    assert "outcome" in doc["_keys"] and "running_cost" in doc["_keys"]


def test_literal_tracked_point_exits_1_with_the_finite_part(tmp_path, capsys):
    """L = 0 (WMRParams' literal tracked point): the run stops at singular_kappa; ``wmr
    simulate`` writes the figures and metrics of the valid samples and exits 1; the weight
    errors, which need an LQR design (none at L = 0), are null with the reason."""
    f = _write_toml(tmp_path / "l0.toml",
                    'base = "line_nominal"\nt_final = 10.0\n[params]\nL = 0.0\n')
    out = tmp_path / "out"
    assert main(["simulate", "--config", f, "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "outcome singular_kappa" in err and "stabilizable" not in err
    run = out / "line_nominal_custom"
    for name in FIGURES + ("excitation",):
        assert (run / f"{name}.png").stat().st_size > 0, name
    doc = json.loads((run / "metrics.json").read_text())
    m, e = doc["metrics"], doc["excitation"]
    assert m["status"] == m["outcome"] == "singular_kappa" and 0.0 < m["t_end"] < 10.0
    assert m["running_cost"] > 0.0 and m["convergence_time"] is None
    assert e["weight_error_final"] is None and e["weight_error_at_5s"] is None
    assert e["time_within_5pct"] is None and "L = 0 m" in e["no_lqr_design"]
    assert e["trajectory_min_eig_final"] > 0.0           # what needs no LQR is computed
    assert "no_lqr_design" in doc["_keys"]["excitation"]


# ------------------------------------------------------------------------------ figures
_UNIT = re.compile(r"^\S.*\S \[[^\]]+\]$")   # "quantity [unit]"


def _check_figure(fig, what):
    """Every axis with a quantity and a unit, every line in a legend, everything drawn inside
    the figure, no overlapping tick labels."""
    canvas = fig.canvas
    canvas.draw()
    renderer = canvas.get_renderer()
    box = fig.bbox
    legend_texts = set()
    for ax in fig.axes:
        if ax.get_legend() is not None:
            legend_texts |= {t.get_text() for t in ax.get_legend().get_texts()}
    for leg in fig.legends:
        legend_texts |= {t.get_text() for t in leg.get_texts()}
    for ax in fig.axes:
        where = f"{what}, axes {ax.get_ylabel()!r}"
        assert _UNIT.match(ax.get_ylabel()), where
        siblings = ax.get_shared_x_axes().get_siblings(ax)
        xlabels = [a.xaxis.label for a in siblings if a.get_xlabel()]
        assert xlabels and all(_UNIT.match(t.get_text()) for t in xlabels), where
        for text in xlabels + [ax.yaxis.label]:
            ext = text.get_window_extent(renderer)
            assert (ext.x0 >= box.x0 - 1 and ext.y0 >= box.y0 - 1 and ext.x1 <= box.x1 + 1
                    and ext.y1 <= box.y1 + 1), f"{where}: {text.get_text()!r} outside the figure"
        for line in ax.lines:
            label = line.get_label()
            assert not label.startswith("_") and label in legend_texts, (where, label)
        for axis in (ax.xaxis, ax.yaxis):
            ticks = [t.get_window_extent(renderer) for t in axis.get_ticklabels()
                     if t.get_visible() and t.get_text()]
            for a, b in zip(ticks, ticks[1:]):
                assert not a.overlaps(b), f"{where}: tick labels overlap"
    for ax in fig.axes:
        leg = ax.get_legend()
        if leg is not None:
            ext = leg.get_window_extent(renderer)
            assert ext.x1 <= box.x1 + 1 and ext.y0 >= box.y0 - 1, f"{what}: legend outside"


def test_simulate_figures_label_every_axis_and_line(build_cache):
    cfg = with_preset(replace(BUILTIN["circle_disturbed"], t_final=5.0), "learned")
    r = run_config(cfg, build_cache=build_cache)
    assert r.metrics["convergence_time"] is not None   # the convergence line is drawn
    for name in FIGURES:
        fig = getattr(r, f"plot_{name}")()
        _check_figure(fig.figure if hasattr(fig, "figure") and not hasattr(fig, "savefig")
                      else fig, name)
    pe = r.plot_position_errors()
    texts = {t.get_text() for t in pe.axes[1].get_legend().get_texts()}
    assert any("±0.02 m" in t for t in texts) and any("convergence" in t for t in texts)
    legend = r.plot_weights().axes[0].get_legend()
    assert [t.get_text() for t in legend.get_texts()] == [
        "x1^2", "x1*x2", "x1*x3", "x1*x4", "x2^2", "x2*x3", "x2*x4", "x3^2", "x3*x4", "x4^2"]
    summary, dg = excitation(r, cfg)
    assert summary["no_lqr_design"] is None
    _check_figure(plot_excitation(dg, title="excitation"), "excitation")


def test_excitation_figure_without_an_lqr_design_says_why(build_cache):
    cfg = replace(_cfg(t_final=2.0), params=BUILTIN["line_nominal"].params.replace(L=0.0))
    r = run_config(cfg, build_cache=build_cache)
    summary, dg = excitation(r, cfg)
    assert dg.weight_error is None and "not stabilizable" in summary["no_lqr_design"]
    fig = plot_excitation(dg, title="L = 0", no_reference=summary["no_lqr_design"])
    _check_figure(fig, "excitation at L = 0")
    shown = " ".join(t.get_text() for t in fig.axes[1].texts).replace("\n", " ")
    assert "no LQR design" in shown
    with pytest.raises(ValueError, match="no_reference"):
        plot_excitation(dg, title="L = 0")
