"""The newcomer's examples in examples/ run as a user runs them, and print what they promise."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def run_example(name: str, *args, cwd=None) -> str:
    proc = subprocess.run([sys.executable, str(EXAMPLES / name), *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"{name} failed:\n{proc.stderr[-3000:]}"
    return proc.stdout


def number_after(label: str, text: str) -> float:
    m = re.search(re.escape(label) + r"\s*([-+0-9.eE]+)", text)
    assert m, f"{label!r} not in output:\n{text}"
    return float(m.group(1))


def test_every_example_is_tested():
    tested = {"derive_model.py", "simulate_scenario.py", "adp_other_system.py",
              "compare_adp_lqr.py", "call_generated_c.py", "adp_exact_value.py"}
    assert {p.name for p in EXAMPLES.glob("*.py")} == tested


def test_derive_model_prints_M_and_kappa():
    out = run_example("derive_model.py")
    assert "det kappa, symbolic: -r**2*(L + e_p1)/(2*b)" in out
    block = out.split("M with Table 1 [kg m^2]:")[1].split("kappa")[0]
    M = np.array([float(v) for v in re.findall(r"-?\d+\.\d+", block)]).reshape(2, 2)
    np.testing.assert_allclose(M, [[0.47455, -0.01455], [-0.01455, 0.47455]], rtol=1e-12)
    # on the singular set the second row of kappa vanishes
    sing = out.split("the singular set")[1]
    rows = [[float(v) for v in re.findall(r"-?\d+\.?\d*(?:e[-+]\d+)?", line)]
            for line in sing.splitlines()[1:3]]
    assert rows[1] == [0.0, 0.0] and rows[0] == [-0.075, -0.075]


def test_simulate_scenario_writes_a_figure_and_a_loadable_result(tmp_path):
    out = run_example("simulate_scenario.py", tmp_path)
    assert "status ok" in out and "status ok; figure" in out
    assert number_after("2 cm convergence at", out) < 5.0
    assert number_after("final error", out) < 2e-3
    for name in ("position_errors.png", "run.npz", "run.json"):
        assert (tmp_path / name).stat().st_size > 0
    assert "10001 samples" in out


def test_adp_on_another_system_reaches_the_known_value_function():
    out = run_example("adp_other_system.py")
    assert number_after("relative weight error:", out) < 1e-3
    assert number_after("max |HJB residual| at W*:", out) < 1e-12


def test_adp_exact_value_learned_only_with_extrapolation():
    out = run_example("adp_exact_value.py")
    paper, learned = out.split("== ")[1:3]
    # within 0.1 % of the exact weights within 10 s of simulated time; the
    # paper's law on the same run must stay far from it (else the comparison shows nothing)
    assert number_after("relative weight error at 10 s:", learned) < 1e-3
    assert number_after("stays within 0.1 % from t =", learned) <= 10.0
    assert number_after("relative weight error at 10 s:", paper) > 1e-2
    assert "stays within 0.1 % from t = never" in paper
    # the rank condition over the extrapolation states holds all along the run
    assert number_after("smallest over the run:", learned) > 0.0


def test_compare_adp_with_lqr():
    out = run_example("compare_adp_lqr.py")
    j_lqr = number_after("J_LQR =", out)
    j_adp = number_after("J_ADP =", out)
    j_star = number_after("J* =", out)
    # J* is the optimum of the same problem: no closed loop is below it beyond its
    # discretisation gap (0.2 % on this scenario), and LQR is within 1 % of it there
    assert 0.998 * j_star <= j_lqr <= 1.01 * j_star
    assert j_adp >= 0.998 * j_star
    assert number_after("ratio ADP / J* =", out) == pytest.approx(j_adp / j_star, rel=1e-3)


def test_call_generated_c_matches_python(tmp_path):
    out = run_example("call_generated_c.py", tmp_path)
    assert (tmp_path / "policy_demo").is_file()
    assert number_after("largest difference C vs Python:", out) <= 1e-12
