"""Tests of the WMR sweep (wmr_symbolic.studies.robustness and .robustness_report, ``wmr sweep``)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import wmr_symbolic.studies.robustness as ws
from wmr_symbolic.core.errors import ConfigError, ParameterError
from wmr_symbolic.engines.sweep import run_sweep
from wmr_symbolic.engines.sweep_spec import SweepSpec
from wmr_symbolic.robot.scenarios import BUILTIN

#: 4 short runs: 2 scenarios x 2 heading offsets (the last heading makes the loop fail).
SMALL = {"sweep": {"name": "small", "seed": 3, "batch_size": 1},
         "grid": {"scenario": ["line_disturbed", "circle_nominal"], "pose_theta0": [0.0, 3.0]},
         "fixed": {"t_final": 5.0}}


def small_spec(**sweep):
    data = {**SMALL, "sweep": {**SMALL["sweep"], **sweep}}
    return SweepSpec.from_mapping(data, allowed=ws.SWEEP_KEYS)


def strip(rows):
    return [{k: v for k, v in r.items() if k != "wall_time"} for r in rows]


# ------------------------------------------------------------------ inputs -> scenario
def test_scenario_config_maps_every_key():
    base = BUILTIN["circle_disturbed"]
    cfg, jit = ws.scenario_config({
        "scenario": "circle_disturbed", "slip_scale": 2.0, "tau_d_scale": 0.5, "mass_scale": 1.2,
        "inertia_scale": 0.8, "pose_x0": 0.1, "pose_y0": -0.2, "pose_theta0": 0.3, "alpha1": 0.5,
        "alpha2": 0.02, "q_scale": 2.0, "r_scale": 3.0, "lam": 2.0, "observer_gain": 10.0,
        "t_final": 4.0, "torque_bound": 50.0, "jit": True})
    assert jit is True and cfg.t_final == 4.0
    d, d0 = cfg.disturbance, base.disturbance
    assert d.slip_long == tuple(2 * v for v in d0.slip_long) and d.slip_lat == 2 * d0.slip_lat
    assert d.tau_d == tuple(0.5 * v for v in d0.tau_d)
    assert dict(cfg.plant_scale) == {"m_G": 1.2, "m_w": 1.2, "I_G": 0.8, "I_w": 0.8, "I_D": 0.8}
    assert cfg.params == base.params.replace(lam=2.0)           # controller keeps nominal m, I
    assert np.allclose(cfg.pose0, np.add(base.pose0, (0.1, -0.2, 0.3)))
    c = cfg.controller
    assert (c.alpha1, c.alpha2, c.observer_gain, c.torque_bound) == (0.5, 0.02, 10.0, 50.0)
    assert c.Q_diag == tuple(2 * v for v in base.controller.Q_diag)
    assert c.R_diag == tuple(3 * v for v in base.controller.R_diag)
    assert ws.scenario_config({}) == (BUILTIN[ws.DEFAULT_SCENARIO], True)


@pytest.mark.parametrize("inputs, message", [
    ({"speed": 1.0}, "unknown key(s) 'speed'"),
    ({"scenario": "figure8"}, "expected one of"),
    ({"mass_scale": 0.0}, "mass_scale: expected a value > 0"),
    ({"slip_scale": -1.0}, "slip_scale: expected a value >= 0"),
    ({"t_final": 1.0005}, "integer multiple of dt"),
])
def test_scenario_config_rejects_bad_inputs(inputs, message):
    with pytest.raises((ConfigError, ParameterError)) as info:
        ws.scenario_config(inputs)
    assert message in str(info.value)


def test_lqr_reference_matches_the_stated_linearisation():
    cfg = BUILTIN["line_nominal"]
    from wmr_symbolic.robot.batch_inputs import _care     # moved there with lqr_reference
    A, B, P = _care(tuple(cfg.params.vector()), cfg.controller.Q_diag, cfg.controller.R_diag)
    lam = cfg.params.lam
    assert np.allclose(A, np.block([[-lam * np.eye(2), np.eye(2)], [np.zeros((2, 4))]]))
    from wmr_symbolic.robot.model import build_model
    Z0 = np.array(build_model().Z(np.zeros(4), cfg.params.vector()))
    assert np.allclose(B, np.vstack([np.zeros((2, 2)), Z0]))
    Q, R = cfg.controller.Q, cfg.controller.R
    res = A.T @ P + P @ A - P @ B @ np.linalg.solve(R, B.T @ P) + Q
    assert np.abs(res).max() < 1e-8 * np.abs(Q).max()


# ------------------------------------------------------------------ run function
def test_run_closed_loop_ok_and_failure_rows():
    ok = ws.run_closed_loop({"scenario": "line_nominal", "t_final": 10.0})
    assert ok["status"] == "ok" and ok["error"] is None and ok["converged"] is True
    assert 0 < ok["convergence_time"] < 10 and ok["j_lqr"] > 0
    assert ok["cost_ratio_lqr"] == pytest.approx(ok["cost"] / ok["j_lqr"])
    assert set(ws.OUTPUT_KEYS) | {"status", "error"} == set(ok)
    # a failing configuration is a row, not an exception
    # (the old stop rule: with the default saturating actuator the same run finishes)
    bad = ws.run_closed_loop({"scenario": "line_nominal", "t_final": 2.0, "torque_bound": 0.5,
                              "actuator": "stop"})
    assert bad["status"] == "torque_bound" and bad["sim_status"] == "torque_bound"
    assert "exceeds torque_bound" in bad["error"] and bad["t_end"] < 0.1
    short = ws.run_closed_loop({"scenario": "line_nominal", "t_final": 1.0})
    assert short["status"] == "not_converged" and short["sim_status"] == "ok"
    assert short["convergence_time"] is None and short["cost_ratio_lqr"] is not None


# ------------------------------------------------------------------ serial vs Dask, resume
@pytest.fixture(scope="module")
def cluster_address():
    """A running Dask cluster in its own processes, as a user's existing deployment would be
    (one worker: the test is about where the runs are computed, not about parallelism, and it
    runs inside a worker of pytest-xdist that shares the machine's cores)."""
    from distributed import LocalCluster
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=":0") as cluster:
        yield cluster.scheduler_address


def test_sweep_on_an_existing_cluster_equals_serial(tmp_path, cluster_address, build_cache):
    """`wmr sweep --scheduler tcp://...` against a running cluster: the same
    bytes as the serial run (the batched loop is deterministic and a run's row does not depend
    on its batch or worker)."""
    spec = tmp_path / "small.toml"
    spec.write_text('[sweep]\nname = "small"\nbatch_size = 2\n[grid]\n'
                    'scenario = ["circle_disturbed", "circle_nominal"]\n'
                    'pose_theta0 = [0.0, 3.0]\ncontroller = ["paper", "lqr"]\n'
                    '[fixed]\nt_final = 5.0\n')
    ser = ws.write_sweep_reports(out_dir=tmp_path / "s", spec_path=spec, scheduler="serial",
                                 quiet=True, build_cache=build_cache)
    par = ws.write_sweep_reports(out_dir=tmp_path / "d", spec_path=spec,
                                 scheduler=cluster_address, quiet=True,
                                 build_cache=build_cache)
    assert len(ser.rows) == 8 and ser.rows == par.rows
    for name in ("runs.csv", "runs.json", "sweep.md", "failure_regions.md"):
        assert (tmp_path / "s" / name).read_bytes() == (tmp_path / "d" / name).read_bytes(), name
    status = {(r["scenario"], r["pose_theta0"], r["controller"]): r["status"] for r in ser.rows}
    assert status[("circle_nominal", 3.0, "lqr")] not in ("ok", "not_converged")
    assert status[("circle_disturbed", 0.0, "paper")] in ("ok", "not_converged")


def test_rerun_by_run_id_reproduces_the_row(tmp_path):
    spec = small_spec()
    res = run_sweep(spec, ws.run_closed_loop_batch, out_dir=tmp_path, scheduler="serial",
                    quiet=True, vectorized=True)
    row = next(r for r in res.rows if r["status"] not in ("ok", "not_converged"))
    inputs, sim = ws.rerun(tmp_path, row["run_id"])
    assert inputs["pose_theta0"] == row["pose_theta0"] and sim.status == row["sim_status"]
    assert sim.metrics["t_end"] == pytest.approx(row["t_end"], abs=1e-9)
    with pytest.raises(ConfigError, match="run_id"):
        ws.rerun(tmp_path, "not-an-id")


def test_controller_and_relative_pose_keys():
    cfg, _ = ws.scenario_config({"scenario": "circle_nominal", "controller": "lqr",
                                 "heading_error0": 0.5, "lateral_offset0": -0.4})
    assert cfg.controller.learning is False                 # LQR: the critic is frozen
    L = cfg.params.L
    th = 0.5
    # tracked point P = M + L (cos th, sin th) sits 0.4 m right of the reference start (0, 0)
    assert cfg.pose0[2] == pytest.approx(th)
    assert cfg.pose0[0] + L * np.cos(th) == pytest.approx(0.0, abs=1e-12)
    assert cfg.pose0[1] + L * np.sin(th) == pytest.approx(-0.4)
    cfg2, _ = ws.scenario_config({"slip_frequency": 2.0, "tau_d_frequency": 3.0})
    assert (cfg2.disturbance.slip_frequency, cfg2.disturbance.tau_d_frequency) == (2.0, 3.0)
    with pytest.raises(ConfigError, match="controller: expected one of paper, learned, designed, lqr, nmpc"):
        ws.scenario_config({"controller": "pid"})


def test_resume_after_interrupt_loses_and_repeats_nothing(tmp_path, monkeypatch):
    spec = small_spec()
    calls, stop = [], {"after": 2}
    real = ws.scenario_config

    def counting(inputs, **kw):
        if stop["after"] is not None and len(calls) == stop["after"]:
            raise KeyboardInterrupt("simulated Ctrl-C in the 3rd run")
        calls.append(json.dumps(inputs, sort_keys=True))
        return real(inputs, **kw)

    monkeypatch.setattr(ws, "scenario_config", counting)
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, ws.run_closed_loop, out_dir=out, scheduler="serial", quiet=True)
    assert len(calls) == 2 and not (out / "runs.csv").exists()
    stop["after"] = None
    res = run_sweep(spec, ws.run_closed_loop, out_dir=out, scheduler="serial", quiet=True)
    assert res.counts["n_skipped"] == 2 and res.counts["n_executed"] == 2
    everything = sorted(json.dumps(r.inputs, sort_keys=True) for r in spec.runs())
    assert sorted(calls) == everything                          # each run exactly once
    monkeypatch.setattr(ws, "scenario_config", real)
    ref = run_sweep(spec, ws.run_closed_loop, out_dir=tmp_path / "ref", scheduler="serial",
                    quiet=True)
    assert strip(res.rows) == strip(ref.rows)


# ------------------------------------------------------------------ CLI
def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "wmr_symbolic", "sweep", *args],
                          capture_output=True, text=True, cwd=cwd, timeout=600)


@pytest.mark.parametrize("body", [
    '[sweep]\nname = "bad"\n[grid]\nspeed = [1.0, 2.0]\n',                      # unknown key
    '[sweep]\nname = "bad"\n[grid]\nscenario = ["line_nominal", "figure8"]\n',  # unknown scenario
    '[sweep\nname = "bad"\n',                                                  # not TOML
])
def test_bad_spec_cli_exit_2_one_line_no_output(tmp_path, body):
    spec = tmp_path / "bad.toml"
    spec.write_text(body)
    proc = _cli("--spec", str(spec), "--out", str(tmp_path / "out"), cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert proc.stderr.startswith("wmr sweep: error:")
    assert not (tmp_path / "out").exists() and proc.stdout == ""


@pytest.mark.parametrize("command", ["sweep", "roa"])
def test_unreachable_scheduler_exits_2_and_writes_nothing(tmp_path, capsys, monkeypatch,
                                                         command):
    """`wmr sweep|roa --scheduler tcp://127.0.0.1:1`: the scheduler is reached before any table
    (``parts/state.json``) is written."""
    from wmr_symbolic.cli import main
    from wmr_symbolic.engines import sweep
    monkeypatch.setattr(sweep, "CONNECT_TIMEOUT", "1s")  # nothing listens there: no need to wait
    out = tmp_path / command
    assert main([command, "--quiet", "--no-cache", "--scheduler", "tcp://127.0.0.1:1",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "reachable Dask scheduler" in err and len(err.splitlines()) == 1, err
    assert not out.exists()


def test_cli_workers_without_local_cluster_is_rejected(tmp_path):
    proc = _cli("--scheduler", "serial", "--workers", "2", "--out", str(tmp_path / "out"),
                cwd=tmp_path)
    assert proc.returncode == 2 and "--workers: only valid" in proc.stderr
    assert not (tmp_path / "out").exists()


def test_default_spec_is_small_and_valid():
    spec = ws.load_spec(None)
    assert 50 <= spec.n_runs <= 100
    assert {"scenario", "slip_scale", "mass_scale", "pose_theta0"} <= set(spec.swept_keys)
    # no sample is reused across grid points (96 distinct poses and alpha1 values)
    runs = spec.runs()
    assert spec.per_point and spec.sampling == "sobol"
    assert len({(r.inputs["pose_theta0"], r.inputs["alpha1"]) for r in runs}) == spec.n_runs


def test_cli_serial_small_sweep_writes_report(tmp_path):
    spec = tmp_path / "small.toml"
    spec.write_text('[sweep]\nname = "cli"\n[grid]\nscenario = ["line_nominal"]\n'
                    'pose_theta0 = [0.0, 3.0]\n[fixed]\nt_final = 3.0\n')
    out = tmp_path / "out"
    proc = _cli("--spec", str(spec), "--scheduler", "serial", "--quiet", "--out", str(out),
                cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    names = {p.name for p in out.iterdir()}
    assert {"runs.csv", "runs.json", "sweep.md", "status.png", "failure_regions.md",
            "failure_map.png", "success_vs_pose_theta0.png"} <= names
    md = (out / "sweep.md").read_text()
    assert "cost_ratio_lqr" in md and "nan" not in md.lower()
