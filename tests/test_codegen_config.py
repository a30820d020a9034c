"""``wmr codegen --config``: the C export of a user's configuration, checked before it is written.

* ``wmr codegen --config examples/circle_disturbed.toml`` writes C of exactly that
  configuration (before: no ``--config``, and ``write_codegen`` refused a circle or a
  disturbance because of its example), and its example runs the configured circle with the
  disturbance, equal to the Python simulation;
* the command runs its own round-trip check: a mismatch exits 1 with one line and writes
  nothing (before: no check at all, although ``--help`` promised "verified" code);
* the guarded example starts the observer at eta0 = d_hat0 - rho(x0) and does not saturate
  at the start (before: the README's ``eta = {0, 0}``);
* ``--config`` once, and a help text that says what the command checks.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from wmr_symbolic.cli import main as cli_main
from wmr_symbolic.studies import c_check, c_export, c_folder

pytestmark = pytest.mark.xdist_group("codegen")

REPO = Path(__file__).resolve().parents[1]
TOML = REPO / "examples" / "circle_disturbed.toml"


@pytest.fixture(scope="module")
def config():
    from wmr_symbolic.robot.scenarios import load_config
    return load_config(config=str(TOML))


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """``wmr codegen --config examples/circle_disturbed.toml --out TMP`` through the CLI."""
    out = tmp_path_factory.mktemp("cfg") / "c"
    assert cli_main(["codegen", "--quiet", "--no-cache", "--config", str(TOML),
                     "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def simulation(config):
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    loop = WMRClosedLoop(config, jit=False)
    return loop, loop.simulate()


@pytest.fixture(scope="module")
def guarded_csv(written, tmp_path_factory):
    d = tmp_path_factory.mktemp("guarded")
    exe = c_folder.build_guarded_example(generated_dir=written, out_dir=d)
    return c_folder.run_example(exe, out_csv=d / "guarded.csv")


def test_example_file_is_a_circle_with_disturbance_and_own_gains(config):
    from wmr_symbolic.robot.scenarios import BUILTIN
    assert config.reference.kind == "circle" and config.disturbance.active
    assert config.controller.observer_gain != BUILTIN["circle_disturbed"].controller.observer_gain


def test_config_exports_exactly_the_configured_controller(written, config):
    m = json.loads((written / "wmr.json").read_text())
    p = m["parameters"]
    assert p["scenario"] == config.name
    # gains, observer, extrapolation (as JSON: tuples are lists)
    assert p["controller"] == json.loads(json.dumps(config.to_dict()["controller"]))
    assert p["controller"]["observer_gain"] == 30.0 and p["controller"]["alpha1"] == 0.3
    assert p["reference"]["kind"] == "circle" and p["disturbance"]["tau_d"] == [1.0, 0.8]
    assert "variants" not in p                                    # no built-in learned variant
    assert sorted(m["functions"]) == sorted(c_export.FUNCTION_NAMES)
    readme = (written / "README.md").read_text()
    assert f"scenario `{config.name}`" in readme and "circle of radius 2 m" in readme


def test_config_example_runs_the_configured_loop(written, simulation, tmp_path):
    """The C example follows the configured circle with its disturbance, as Python does."""
    loop, res = simulation
    exe = c_folder.build_example(generated_dir=written, out_dir=tmp_path)
    C = c_folder.run_example(exe, out_csv=tmp_path / "trajectory.csv")
    assert res.status == "ok"
    assert C.shape == (loop.config.steps + 1, 19)
    for name, cols in (("xp", slice(1, 6)), ("W", slice(6, 16)), ("eta", slice(16, 18))):
        assert np.abs(C[:, cols] - getattr(res, name)).max() <= 1e-9, name
    # the tracked point ends on the configured circle (centre (0, 2), radius 2)
    L = loop.config.params.L
    x, y, th = C[-1, 1], C[-1, 2], C[-1, 3]
    r = np.hypot(x + L * np.cos(th), y + L * np.sin(th) - 2.0)
    assert abs(r - 2.0) < 0.05


def test_guarded_example_starts_with_the_right_eta0_and_does_not_saturate(guarded_csv, written,
                                                                          tmp_path):
    status = guarded_csv[:, -1]
    assert len(status) == 30000 and set(np.unique(status)) <= {0.0, 1.0}
    assert int(np.count_nonzero(status == 1)) == 0
    # the same program started at eta = 0 (the README's old snippet) saturates at the start
    src = (written / "example" / "guarded.c").read_text()
    call = "initial_eta(meas, ref, eta) != 0"
    assert src.count(call) == 1
    work = tmp_path / "g"
    import shutil
    shutil.copytree(written, work)
    (work / "example" / "guarded.c").write_text(
        src.replace(call, call + " || (eta[0] = eta[1] = 0.0) != 0.0"))
    exe = c_folder.build_guarded_example(generated_dir=work, out_dir=tmp_path / "b")
    zero = c_folder.run_example(exe, out_csv=tmp_path / "zero.csv")
    assert int(np.count_nonzero(zero[:1000, -1] == 1)) > 0


def test_readme_explains_eta0(written):
    readme = (written / "README.md").read_text()
    assert "eta0 = d_hat0 - rho(x0)" in readme
    assert "eta[2] = {0, 0}" not in readme
    assert "`d_hat` output of\n`wmr_controller_step`" in readme


def test_forced_check_failure_exits_1_and_writes_nothing(tmp_path, monkeypatch, capsys):
    real = c_check.cverify.compare_external

    def wrong(so, functions, **kw):
        errors = real(so, functions, **kw)
        if "wmr_controller_step" in errors:
            errors["wmr_controller_step"] = {**errors["wmr_controller_step"],
                                             "max_rel_error": 1e-6, "worst_output": "tau"}
        return errors

    monkeypatch.setattr(c_check.cverify, "compare_external", wrong)
    absent = tmp_path / "absent"
    assert cli_main(["codegen", "--quiet", "--config", str(TOML), "--out", str(absent)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith("wmr codegen: check failed: wmr_controller_step output tau:")
    assert "1e-06" in err[0] and "nothing written" in err[0]
    assert not absent.exists()
    kept = tmp_path / "kept"
    kept.mkdir()
    (kept / "wmr.c").write_text("old")
    assert cli_main(["codegen", "--quiet", "--config", str(TOML), "--out", str(kept)]) == 1
    assert [p.name for p in kept.iterdir()] == ["wmr.c"]
    assert (kept / "wmr.c").read_text() == "old"


def test_help_says_what_is_checked_and_config_once(capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        cli_main(["codegen", "--help"])
    assert exc.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "--config FILE" in text and "--preset NAME" in text
    assert "compared with the in-memory CasADi functions on random inputs" in text
    assert "nothing written if the check fails" in text
    with pytest.raises(SystemExit) as exc:
        cli_main(["codegen", "--config", str(TOML), "--config", str(TOML),
                  "--out", str(tmp_path / "x")])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--config" in err[0] and not (tmp_path / "x").exists()


@pytest.mark.parametrize("scenario", ["line_nominal", "switch_disturbed"])
def test_example_signals_are_dense_and_equal_the_simulators(scenario):
    """A line's zero acceleration and a nominal run's zero slip are written, not skipped."""
    from wmr_symbolic.robot.closedloop import WMRClosedLoop
    from wmr_symbolic.robot.scenarios import BUILTIN
    loop = WMRClosedLoop(BUILTIN[scenario], jit=False)
    f = c_export.signals_function(loop)
    assert all(f.sparsity_out(i).is_dense() for i in range(f.n_out()))
    for t in (0.0, 7.3, 16.0):
        for a, b in zip(f(t), loop.fns.signals(t)):
            np.testing.assert_array_equal(np.array(a), np.array(ca_dense(b)))


def ca_dense(x):
    import casadi as ca
    return ca.densify(x)
