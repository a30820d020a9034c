"""Closed loop (issue 3): LQR reproduction, convergence against CVODES, failure statuses,
configuration errors, save/load."""

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
import scipy.linalg as sl

from wmr_symbolic.engines.basis import quadratic_basis
from wmr_symbolic.robot.closedloop import WMRClosedLoop
from wmr_symbolic.robot.results import SimulationResult
from wmr_symbolic.robot.scenarios import BUILTIN, load_scenario


def _cfg(name="line_nominal", t_final=3.0, **controller):
    cfg = BUILTIN[name]
    return replace(cfg, t_final=t_final, controller=replace(cfg.controller, **controller))


def _lqr(model, cfg):
    p = cfg.params.vector()
    lam = p[8]
    Z0 = np.array(model.Z([0, 0, 0, 0], p))
    A = np.block([[-lam * np.eye(2), np.eye(2)], [np.zeros((2, 2)), np.zeros((2, 2))]])
    B = np.vstack([np.zeros((2, 2)), Z0])
    P = sl.solve_continuous_are(A, B, cfg.controller.Q, cfg.controller.R)
    K = np.linalg.solve(cfg.controller.R, B.T @ P)
    return A, B, P, K


@pytest.mark.parametrize("scale", [1e-3, 5e-4])
def test_frozen_lqr_critic_reproduces_lqr_closed_loop(model, scale):
    """Exact compensation + critic frozen at the LQR weights = the LQR closed loop, up to the
    O(|x|²) nonlinearity: the relative deviation must shrink linearly with the initial error."""
    devs = []
    for s in (scale, scale / 2):
        cfg = _cfg(compensate_nominal=True, learning=False)
        A, B, P, K = _lqr(model, cfg)
        W = quadratic_basis(4).weights_from_matrix(P)
        L = cfg.params.L   # put the tracked point P = M + L e (not M) near the reference
        cfg = replace(cfg, W0=tuple(W), pose0=(-L - s, s, 0.0))
        r = WMRClosedLoop(cfg, jit=False).simulate()
        assert r.status == "ok"
        Acl = A - B @ K
        x_lin = np.array([sl.expm(Acl * t) @ r.x[0] for t in r.t[::100]])
        dev = np.abs(r.x[::100] - x_lin).max() / np.abs(x_lin).max()
        devs.append(dev)
        # the applied policy is −R⁻¹ g_u(x)ᵀ P x, which equals −Kx at x = 0
        np.testing.assert_allclose(r.u_r[0], -K @ r.x[0], rtol=5 * s / 1e-3 * 1e-2)
    assert devs[0] < 2e-2
    assert devs[1] < 0.7 * devs[0]   # O(x0) relative deviation: halves with x0


def test_fixed_step_matches_cvodes():
    loop = WMRClosedLoop(_cfg("circle_disturbed", t_final=2.0), jit=False)
    r = loop.simulate()
    ref = loop.simulate_cvodes(rtol=1e-11, atol=1e-11, samples=20)
    idx = np.linspace(0, loop.config.steps, 21).astype(int)
    Z = np.hstack([r.xp, r.W, r.eta, r.J[:, None]])[idx].T
    # RK4 at 1 kHz: global error ~ C h^4; 1e-7 leaves margin over the measured ~1e-9
    assert np.abs(Z - ref).max() < 1e-7


@pytest.mark.parametrize("preset", ["paper", "learned"])
def test_jit_matches_virtual_machine(preset):
    """The compiled step (an MX graph of four calls to the right-hand side) against the
    flattened SX step in the virtual machine; the learned preset's right-hand side is 8x the
    paper's."""
    from wmr_symbolic.robot.scenarios import with_preset
    cfg = with_preset(_cfg("circle_disturbed", t_final=1.0), preset)
    a = WMRClosedLoop(cfg, jit=False).simulate()
    b = WMRClosedLoop(cfg, jit=True).simulate()
    np.testing.assert_allclose(a.xp, b.xp, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(a.W, b.W, rtol=1e-12, atol=1e-12)


def test_literal_mode_stops_at_singular_kappa():
    cfg = _cfg(t_final=10.0)
    cfg = replace(cfg, params=cfg.params.replace(L=0.0))
    r = WMRClosedLoop(cfg, jit=False).simulate()
    assert r.status == "singular_kappa"
    assert "singular_kappa" in r.metrics["failure"] and "at t =" in r.metrics["failure"]
    assert np.all(np.isfinite(r.xp)) and np.all(np.isfinite(r.tau))
    assert abs(r.x[-1, 0]) < 0.02   # it stopped near e_p1 = 0, where det κ = 0 for L = 0


def test_torque_bound_status():
    # the initial torque is 13.5 N m; a bound of 14 N m is first exceeded when a torque
    # disturbance pushes the controller later in the run
    cfg = _cfg("line_disturbed", t_final=8.0, torque_bound=14.0)
    cfg = replace(cfg, disturbance=replace(cfg.disturbance, tau_d=(30.0, 30.0), onset=1.0))
    r = WMRClosedLoop(cfg, jit=False).simulate()
    assert r.status == "torque_bound"
    assert 1.0 < r.metrics["t_end"] < 8.0
    assert "exceeds torque_bound = 14 N m" in r.metrics["failure"]
    assert np.abs(r.tau[:-1]).max() <= 14.0


def test_non_finite_state_status_and_no_nan_in_outputs(tmp_path):
    cfg = _cfg(observer_gain=1e7, torque_bound=1e300)
    r = WMRClosedLoop(cfg, jit=False).simulate()
    assert r.status == "non_finite_state"
    for name in SimulationResult.ARRAYS:
        assert np.all(np.isfinite(getattr(r, name))), name
    npz, js = r.save(tmp_path / "run")
    text = js.read_text()
    assert "NaN" not in text and "Infinity" not in text
    back = SimulationResult.load(tmp_path / "run")
    assert back.status == "non_finite_state"
    np.testing.assert_array_equal(back.xp, r.xp)


def test_save_load_roundtrip(tmp_path):
    r = WMRClosedLoop(_cfg(t_final=0.5), jit=False).simulate()
    r.save(tmp_path / "r")
    back = SimulationResult.load(tmp_path / "r.npz")
    assert back.metrics == json.loads(json.dumps(r.metrics))
    for name in SimulationResult.ARRAYS:
        np.testing.assert_array_equal(getattr(back, name), getattr(r, name))


def test_observer_initial_estimate_is_requested_value():
    cfg = replace(_cfg(t_final=0.01), d_hat0=(0.3, -0.2))
    r = WMRClosedLoop(cfg, jit=False).simulate()
    np.testing.assert_allclose(r.d_hat[0], [0.3, -0.2], atol=1e-12)


def test_config_file_overrides(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('base = "circle_disturbed"\nt_final = 2.0\n[controller]\nalpha1 = 0.5\n'
                 '[initial]\npose = [0.1, 0.2, 0.3]\n[plant_scale]\nm_G = 1.2\n')
    cfg = load_scenario(f)
    assert cfg.reference.kind == "circle" and cfg.controller.alpha1 == 0.5
    assert cfg.pose0 == (0.1, 0.2, 0.3)
    assert cfg.plant_params.m_G == pytest.approx(36.0)


@pytest.mark.parametrize("content, fragment", [
    ("[controller]\nalpha3 = 1\n", "unknown key(s) 'alpha3'"),
    ("[controller]\nalpha1 = -1\n", "controller.alpha1: expected a value > 0"),
    ("base = 'moon'\n", "base: expected one of"),
    ("t_final = 1.0005\n", "t_final: expected an integer multiple of dt"),
    ("[initial]\npose = [1, 2]\n", "initial.pose: expected shape (3,), found (2,)"),
    ("[reference]\nkind = 'spiral'\n", "reference.kind: expected 'line', 'circle' or 'switch'"),
    ("[plant_scale]\nmass = 2\n", "unknown key(s) 'mass'"),
])
def test_bad_config_exits_2(tmp_path, content, fragment):
    f = tmp_path / "bad.toml"
    f.write_text(content)
    out = tmp_path / "out"
    res = subprocess.run([sys.executable, "-m", "wmr_symbolic", "simulate", "--config", str(f),
                          "--out", str(out)], capture_output=True, text=True)
    assert res.returncode == 2, res.stderr
    assert fragment in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr
    assert not out.exists()


def test_plot_envelope_keeps_the_extremes_of_every_bucket():
    """Plots draw the min/max envelope of each time bucket: every bucket's extremes, the first
    and last sample, in time order, and nothing else; short series are drawn whole."""
    from wmr_symbolic.robot.results import envelope_indices
    y = np.cumsum(np.random.default_rng(5).standard_normal(30001))
    k = envelope_indices(y, buckets=100)
    assert k[0] == 0 and k[-1] == len(y) - 1 and np.all(np.diff(k) > 0)
    size = -(-len(y) // 100)
    for b in range(100):
        seg = y[b * size:(b + 1) * size]
        assert b * size + int(seg.argmin()) in k and b * size + int(seg.argmax()) in k
    assert len(k) <= 2 * 100 + 2
    both = envelope_indices(y, -2 * y[::-1], buckets=100)   # every series' extremes
    assert set(k) <= set(both)
    np.testing.assert_array_equal(envelope_indices(np.arange(150.0), buckets=100), np.arange(150))
