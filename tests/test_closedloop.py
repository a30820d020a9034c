"""Closed loop: LQR reproduction, convergence against CVODES, failure statuses,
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
    cfg = _cfg("line_disturbed", t_final=8.0, torque_bound=14.0, actuator="stop")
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


def test_state_and_monitor_layout_cover_the_vectors_once():
    """The layout of z and of the monitor is defined once (wmr_symbolic.robot.plant): its
    blocks tile the vectors in order, and the loop's z0 and step follow it."""
    from wmr_symbolic.robot import plant
    lay = plant.state_layout(10)     # the quadratic basis of the paper's controller
    for blocks, n in ((lay.blocks, lay.nz), (plant.MONITOR_BLOCKS, plant.N_MONITOR)):
        stops = [0] + [b.stop for b in blocks.values()]
        assert [b.start for b in blocks.values()] == stops[:-1] and stops[-1] == n
    assert (lay.nz, plant.N_MONITOR, lay.J) == (18, 12, 17)
    cfg = replace(BUILTIN["line_disturbed"], d_hat0=(0.3, -0.2))
    loop = WMRClosedLoop(cfg, jit=False)
    assert loop.layout == lay
    z0 = loop.z0()
    assert z0.shape == (lay.nz,) and z0[lay.J] == 0.0
    np.testing.assert_array_equal(z0[lay.xp], np.r_[cfg.pose0, cfg.wheel_speeds0])
    np.testing.assert_array_equal(z0[lay.W], cfg.W0)
    z1, mon = (np.array(v).ravel() for v in loop.fns.step(z0, 0.0, cfg.dt))
    assert mon.size == plant.N_MONITOR
    np.testing.assert_allclose(mon[plant.MONITOR_BLOCKS["d_hat"]], cfg.d_hat0, rtol=1e-12)


def test_plant_side_is_the_model_plant_and_the_scored_cost():
    """measurement and plant_rates are the model's pose rate and equation of motion with the
    plant's parameters, and the cost rate x'Qx + u_r'R u_r (at a random point, numbers in)."""
    import casadi as ca

    from wmr_symbolic.robot.model import build_model
    from wmr_symbolic.robot.plant import cost_rate, measurement, plant_rates
    m = build_model()
    rng = np.random.default_rng(3)
    xp, tau, x, u_r = rng.standard_normal(5), rng.standard_normal(2), rng.standard_normal(4), \
        rng.standard_normal(2)
    sr, sa, td = rng.standard_normal(3) * 0.05, rng.standard_normal(3) * 0.1, rng.standard_normal(2)
    p = BUILTIN["line_nominal"].params.replace(m_G=33.0).vector()
    Q, R = np.diag([1.0, 2.0, 3.0, 4.0]), np.diag([0.1, 0.2])
    meas = np.array(ca.DM(measurement(ca.DM(xp), ca.DM(sr), ca.DM(p)))).ravel()
    np.testing.assert_array_equal(meas[0:3], xp[0:3])
    np.testing.assert_array_equal(meas[6:8], xp[3:5])
    np.testing.assert_allclose(meas[3:6], np.array(m.pose_rate(xp, sr, p)).ravel(), rtol=1e-15)
    xp_dot, J_dot = plant_rates(ca.DM(xp), ca.DM(tau), x=ca.DM(x), u_r=ca.DM(u_r),
                                signals=(ca.DM(sr), ca.DM(sa), ca.DM(td)), p_plant=ca.DM(p),
                                Q=Q, R=R)
    np.testing.assert_allclose(np.array(xp_dot).ravel(),
                               np.array(m.plant_rhs(xp, tau, td, sr, sa, p)).ravel(), rtol=1e-15)
    want = x @ Q @ x + u_r @ R @ u_r
    assert float(J_dot) == pytest.approx(want, rel=1e-14)
    assert float(cost_rate(ca.DM(x), ca.DM(u_r), Q=Q, R=R)) == float(J_dot)


def test_controller_settings_give_the_critic_settings_by_name():
    """ADPSettings is built from ControllerSettings by field name (no field-by-field copy): a
    change of every shared setting reaches the critic; the critic's own settings keep their
    defaults."""
    from dataclasses import fields

    from wmr_symbolic.engines.adp_settings import ADPSettings
    from wmr_symbolic.robot.scenarios import ControllerSettings, LEARNED_EXTRAPOLATION
    c = ControllerSettings(Q_diag=(1.0, 2.0, 3.0, 4.0), R_diag=(0.5, 0.25), alpha1=0.7,
                           alpha2=0.03, probe_amplitude=0.2, probe_frequencies=(1.0, 3.0),
                           probe_t_end=4.0, stabilizing_switch=True, weight_bound=9.0,
                           extrapolation=LEARNED_EXTRAPOLATION)
    a = c.adp_settings()
    assert isinstance(a, ADPSettings)
    np.testing.assert_array_equal(a.Q, c.Q)
    np.testing.assert_array_equal(a.R, c.R)
    shared = {f.name for f in fields(ADPSettings)} & {f.name for f in fields(ControllerSettings)}
    assert shared == {"alpha1", "alpha2", "probe_amplitude", "probe_frequencies", "probe_t_end",
                      "stabilizing_switch", "weight_bound", "extrapolation"}
    for name in shared:
        assert getattr(a, name) == getattr(c, name), name
    own = {f.name for f in fields(ADPSettings)} - shared - {"Q", "R"}
    assert own == {"divergence_bound"}
    assert a.divergence_bound == ADPSettings(Q=c.Q, R=c.R).divergence_bound


def test_unknown_keys_have_one_message_shape_with_a_near_miss():
    """Every unknown-key check of the parameters and scenarios names the key, the nearest known
    key and the known keys (wmr_symbolic.core.checks.check_keys)."""
    from wmr_symbolic.core.errors import ConfigError
    from wmr_symbolic.robot.params import WMRParams
    from wmr_symbolic.robot.scenarios import ScenarioConfig, scenario_from_mapping
    cases = [
        (lambda: WMRParams.from_mapping({"m_GG": 1.0}, source="p.toml"),
         "p.toml: unknown parameter key(s) 'm_GG'; did you mean 'm_G'?; expected some of "),
        (lambda: WMRParams().replace(lamb=2.0), "parameters: unknown key(s) 'lamb'; did you mean 'lam'?"),
        (lambda: ScenarioConfig(name="x", plant_scale=(("I_GG", 1.1),)),
         "plant_scale: unknown parameter key(s) 'I_GG'; did you mean 'I_G'?"),
        (lambda: scenario_from_mapping({"t_finale": 3.0}),
         "config: unknown key(s) 't_finale'; did you mean 't_final'?"),
        (lambda: scenario_from_mapping({"initial": {"poses": [0, 0, 0]}}),
         "config: [initial]: unknown key(s) 'poses'; did you mean 'pose'?"),
        (lambda: scenario_from_mapping({"disturbance": {"zzz": 1}}),
         "config: [disturbance]: unknown key(s) 'zzz'; expected some of onset, slip_frequency"),
    ]
    for make, fragment in cases:
        with pytest.raises(ConfigError) as err:
            make()
        assert fragment in str(err.value)
