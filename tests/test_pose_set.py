"""The poses the comparison scores: J* verified pose by pose, and the default pose set.

Module: wmr_symbolic.studies.pose_set (and EXTRA_POSES of .compare_settings).
Surprise covered: the default extra pose (0.4, -0.3, 0.3) started beyond kappa's singular set,
so every section of compare.md said it was infeasible; (0.3, 0.3, 0) and (-0.2, 0.6, 0.8)
gave numbers (J* 55.7 with J*(2T) 169, and IPOPT's iteration limit) from the wrong side of it.
"""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import pytest

from wmr_symbolic.core.errors import NumericalFailure
from wmr_symbolic.robot.scenarios import load_config
from wmr_symbolic.studies import pose_set
from wmr_symbolic.studies.benchmark_problem import benchmark_model, lqr_design
from wmr_symbolic.studies.compare_settings import (
    EXTRA_POSES,
    CompareSettings,
    StudyGrid,
)
from wmr_symbolic.studies.optimal_cost import OptimalCostCheck
from wmr_symbolic.studies.pose_set import (
    DOUBLING_TOLERANCE,
    REFINEMENT_TOLERANCE,
    PoseCheck,
    candidate_poses,
    check_pose,
    select_poses,
)

SETTINGS = CompareSettings()


@pytest.fixture(scope="module")
def line():
    cfg = load_config(scenario="line_nominal")
    return cfg, benchmark_model(cfg, eps=SETTINGS.problem.eps), lqr_design(cfg)


def _check(problem, pose, settings=SETTINGS, **kw):
    cfg, bm, design = problem
    return check_pose(cfg=cfg, pose=pose, settings=settings, bm=bm, design=design, **kw)


@pytest.mark.parametrize("pose", [(0.3, 0.3, 0.0), (-0.2, 0.6, 0.8), (0.4, -0.3, 0.3)])
def test_poses_beyond_the_singular_set_are_rejected_without_a_solve(line, pose, monkeypatch):
    """(0.3, 0.3, 0) (J* 55.7, J*(2T) 169 when solved regardless), (-0.2, 0.6, 0.8) (IPOPT's
    iteration limit) and the old default (0.4, -0.3, 0.3) all start with e_p1 + L < 0: the
    check finds that before any solve."""
    def no_solve(**kw):
        raise AssertionError("check_pose solved J* from beyond the singular set")

    monkeypatch.setattr(pose_set, "optimal_cost", no_solve)
    c = _check(line, pose)
    assert c.status == "beyond_singular_set" and not c.verified
    assert c.s0[0] + line[0].params.L < line[0].controller.kappa_margin
    assert c.j_star is None and c.j_star_doubled is None and c.j_star_half_h is None
    assert "singular set" in c.reason


def test_own_pose_is_verified_with_the_numbers_of_the_comparison(line):
    """The built-in scenarios' own pose: J*(T) = 4.59591, J*(2T) agrees to rounding, J*(h/2)
    is 0.17 % lower (compare.md's J* check)."""
    c = _check(line, (-0.5, -0.5, 0.0))
    assert c.verified and c.status == "verified", c.reason
    assert c.j_star == pytest.approx(4.59591, rel=1e-5)
    assert c.doubling_change < 1e-12
    assert c.refinement_change == pytest.approx(7.814e-3 / 4.58809, rel=1e-3)
    assert c.optimal.j_star.cost == c.j_star
    js = c.to_json()
    assert js["status"] == "verified" and js["pose"] == [-0.5, -0.5, 0.0]
    assert js["doubling_tolerance"] == DOUBLING_TOLERANCE


def test_check_reuses_the_solver_cache(line):
    """A second check of the same pose with the same solver cache solves nothing."""
    cache: dict = {}
    first = _check(line, (-0.45, 0.0, 0.0), solver_cache=cache)
    second = _check(line, (-0.45, 0.0, 0.0), solver_cache=cache)
    assert second.optimal.j_star is first.optimal.j_star
    assert second.optimal.j_star_doubled is first.optimal.j_star_doubled
    assert second.optimal.j_star_half_h is first.optimal.j_star_half_h


def test_a_short_horizon_fails_the_doubling_check(line):
    """A real rejection by the doubling: with T = 0.5 s the state from a default pose has not
    reached the LQR region, so J*(2T) differs from J*(T) by more than the tolerance (1.5e-2);
    with the scenario's T = 30 s it agrees to rounding."""
    cfg, bm, design = line
    pose = (-0.15, 0.3, 0.4)
    c = check_pose(cfg=replace(cfg, t_final=0.5), pose=pose, settings=SETTINGS, bm=bm,
                   design=design)
    assert c.status == "doubling_changed" and not c.verified, c.reason
    assert c.doubling_change > 10 * DOUBLING_TOLERANCE
    assert c.j_star_half_h is not None and "J*(2T)" in c.reason
    full = _check(line, pose)
    assert full.verified and full.doubling_change < 1e-12, full.reason


def _fake_optimal_cost(*, j, j2, jh, fail_at=None):
    """A stand-in for optimal_cost with the given J*(T), J*(2T), J*(h/2)."""
    def fake(*, settings, check_doubling, **kw):
        stage = "h/2" if settings.gap_check else ("2T" if check_doubling else "T")
        if stage == fail_at:
            raise NumericalFailure("solver_failed", "ipopt returned status "
                                   "'Maximum_Iterations_Exceeded' after 500 iterations")
        oc = SimpleNamespace
        return OptimalCostCheck(
            j_star=oc(cost=j), j_star_doubled=oc(cost=j2) if check_doubling else None,
            doubling_relative_change=abs(j2 - j) / abs(j2) if check_doubling else None,
            j_star_half_h=oc(cost=jh) if settings.gap_check else None)
    return fake


@pytest.mark.parametrize("j2, jh, status", [
    (1.0 + 0.5 * DOUBLING_TOLERANCE, 1.0, "verified"),
    (1.0 + 2.0 * DOUBLING_TOLERANCE, 1.0, "doubling_changed"),
    (1.0, 1.0 - 0.5 * REFINEMENT_TOLERANCE, "verified"),
    (1.0, 1.0 - 2.0 * REFINEMENT_TOLERANCE, "refinement_changed"),
])
def test_tolerances_decide_in_both_directions(line, monkeypatch, j2, jh, status):
    """Just inside a tolerance is accepted, just outside rejected, for both checks."""
    monkeypatch.setattr(pose_set, "optimal_cost", _fake_optimal_cost(j=1.0, j2=j2, jh=jh))
    c = _check(line, (-0.5, -0.5, 0.0))
    assert c.status == status and c.verified == (status == "verified")
    assert (c.j_star, c.j_star_doubled, c.j_star_half_h) == (1.0, j2, jh)


@pytest.mark.parametrize("fail_at, known", [("T", {}), ("2T", {"j_star": 1.0}),
                                             ("h/2", {"j_star": 1.0, "j_star_doubled": 1.0})])
def test_a_failed_solve_is_reported_with_what_was_solved(line, monkeypatch, fail_at, known):
    monkeypatch.setattr(pose_set, "optimal_cost",
                        _fake_optimal_cost(j=1.0, j2=1.0, jh=1.0, fail_at=fail_at))
    c = _check(line, (-0.5, -0.5, 0.0))
    assert c.status == "solver_failed" and not c.verified
    assert f"J*({fail_at})" in c.reason and "Maximum_Iterations_Exceeded" in c.reason
    for k in ("j_star", "j_star_doubled", "j_star_half_h"):
        assert getattr(c, k) == known.get(k)


def test_default_pose_set_is_the_rule_and_has_at_least_8_poses():
    assert len(EXTRA_POSES) >= 8
    assert EXTRA_POSES == candidate_poses()
    assert StudyGrid().extra_poses == EXTRA_POSES
    assert len(set(EXTRA_POSES)) == len(EXTRA_POSES)
    assert (-0.5, -0.5, 0.0) not in EXTRA_POSES  # the own pose is scored anyway


def test_pose_check_is_a_frozen_documented_dataclass():
    import dataclasses
    assert PoseCheck.__dataclass_params__.frozen
    for f in dataclasses.fields(PoseCheck):
        assert f.name in PoseCheck.__doc__
    assert set(pose_set.POSE_STATUSES) >= {"verified", "beyond_singular_set", "solver_failed",
                                           "doubling_changed", "refinement_changed"}


def test_every_default_pose_is_verified_on_every_built_in_scenario():
    """Every pose of EXTRA_POSES passed check_pose on every built-in scenario of the committed
    reports/compare/compare.json (the comparison checks each pose it scores; the staleness test
    of tests/test_reports.py regenerates that file, so this reads what today's code finds)."""
    import json
    from pathlib import Path
    path = Path(__file__).resolve().parents[1] / "reports" / "compare" / "compare.json"
    rep = json.loads(path.read_text())
    assert tuple(tuple(p) for p in rep["settings"]["extra_poses"]) == EXTRA_POSES
    for name in ("line_nominal", "circle_nominal", "switch_nominal"):
        checks = rep["scenarios"][name]["pose_checks"]
        assert [tuple(c["pose"]) for c in checks] == list(EXTRA_POSES), name
        bad = [c["reason"] for c in checks if not c["verified"]]
        assert not bad, (name, bad)
        # and every verified pose was scored
        scored = [tuple(e["pose0"]) for e in rep["scenarios"][name]["initial_states"][1:]]
        assert scored == list(EXTRA_POSES), name


def test_select_poses_keeps_the_verified_candidates_only():
    sel = select_poses(settings=SETTINGS, candidates=((-0.5, -0.5, 0.0), (0.3, 0.3, 0.0)),
                       scenarios=("line_nominal",))
    assert sel.poses == ((-0.5, -0.5, 0.0),)
    assert [c.status for c in sel.checks["line_nominal"]] == ["verified", "beyond_singular_set"]
