"""The result cache: a reused J* is the computed one bit for bit, and only the same problem hits."""

import json
from dataclasses import replace

import numpy as np
import pytest

from wmr_symbolic.core.cache import CacheError, ResultCache
from wmr_symbolic.core.errors import WMRTypeError
from wmr_symbolic.robot.scenarios import BUILTIN
from wmr_symbolic.studies.benchmark_problem import (
    CompareSettings,
    OptimalCostSolver,
    benchmark_model,
    lqr_design,
)


def test_result_cache_round_trip_and_counts(tmp_path):
    c = ResultCache(tmp_path / "c")
    inputs = {"a": [0.1, 1 / 3], "b": "x"}
    assert c.get("thing", inputs) is None and (c.hits, c.misses) == (0, 1)
    c.put("thing", inputs, {"v": [1e-300, 2.0 / 7.0]})
    assert c.get("thing", inputs) == {"v": [1e-300, 2.0 / 7.0]}
    assert (c.hits, c.misses) == (1, 1)
    assert c.get("thing", {"a": [0.1, 1 / 3 + 1e-16], "b": "x"}) is None  # the last bit counts
    assert c.get("other", inputs) is None
    assert not list((tmp_path / "c" / "thing").glob(".tmp_*"))  # no temporary left behind


def test_result_cache_rejects_bad_entries_and_input(tmp_path):
    (tmp_path / "file").write_text("")
    with pytest.raises(CacheError, match="expected a folder"):
        ResultCache(tmp_path / "file")
    c = ResultCache(tmp_path / "c")
    inputs = {"a": 1}
    path = c.put("thing", inputs, 1.0)
    path.write_text("{not json")
    with pytest.raises(CacheError, match="delete it to recompute"):
        c.get("thing", inputs)
    entry = {"schema": 1, "kind": "thing", "inputs": {"a": 2}, "value": 1.0}
    path.write_text(json.dumps(entry))
    with pytest.raises(CacheError, match="other inputs"):
        c.get("thing", inputs)
    with pytest.raises(WMRTypeError, match="finite"):
        c.put("thing", {"a": float("nan")}, 1.0)
    with pytest.raises(WMRTypeError, match="kind"):
        c.get("../x", inputs)
    with pytest.raises(WMRTypeError, match="store"):
        cfg = BUILTIN["line_nominal"]
        OptimalCostSolver(cfg=cfg, bm=benchmark_model(cfg), design=lqr_design(cfg), horizon=1.0,
                          interval=0.1, store=str(tmp_path))


def _solver(cfg, store, **kw):
    return OptimalCostSolver(cfg=cfg, bm=benchmark_model(cfg), design=lqr_design(cfg),
                             horizon=2.0, interval=0.1, store=store, **kw)


def test_reused_j_star_is_the_computed_one_and_other_problems_miss(tmp_path):
    cfg = BUILTIN["line_nominal"]
    store = ResultCache(tmp_path)
    s0 = np.array(benchmark_model(cfg).state_from_plant(np.r_[cfg.pose0, cfg.wheel_speeds0],
                                                         0.0)).ravel()
    fresh = _solver(cfg, store).solve(s0)
    assert (store.hits, store.misses) == (0, 1)
    again = _solver(cfg, store).solve(s0)  # a new solver (new process, same folder): reused
    assert (store.hits, store.misses) == (1, 1)
    for k in ("cost", "running_cost", "terminal_cost", "regularization", "status", "iterations"):
        assert getattr(again, k) == getattr(fresh, k), k
    for k in ("t", "x", "u"):
        assert np.array_equal(getattr(again.result, k), getattr(fresh.result, k)), k
    assert again.result.success and not again.result.x.flags.writeable
    # what determines the solution changes the key: tolerance, weights, model, initial state
    _solver(cfg, store, tol=1e-6).solve(s0)
    q = replace(cfg, controller=replace(cfg.controller, Q_diag=(2.0, 1.0, 1.0, 1.0)))
    _solver(q, store).solve(s0)
    m = replace(cfg, params=cfg.params.replace(m_G=cfg.params.m_G * 1.01))
    _solver(m, store).solve(s0)
    _solver(cfg, store).solve(s0 + np.r_[1e-12, 0, 0, 0, 0, 0])
    assert (store.hits, store.misses) == (1, 5)


def test_compare_with_a_cache_reports_the_same_and_reuses_every_j_star(tmp_path):
    """The loop a user reruns: the second run takes every J* from the cache, same report."""
    from wmr_symbolic.studies.compare import compare_scenario
    cfg = replace(BUILTIN["line_nominal"], t_final=3.0)
    st = CompareSettings(extra_poses=(), slice_points=2, hjb_samples=10, study_scenario=None)
    store = ResultCache(tmp_path)
    first, arr1 = compare_scenario(cfg=cfg, settings=st, with_rhc=False, store=store)
    computed = store.misses
    assert computed == 3 + 2 * 2 and store.hits == 0  # J*, J*(2T), J*(h/2), two 2-point slices
    second, arr2 = compare_scenario(cfg=cfg, settings=st, with_rhc=False, store=store)
    assert store.hits == computed and store.misses == computed
    assert json.dumps(first, sort_keys=True) == json.dumps(second, sort_keys=True)
    none, _ = compare_scenario(cfg=cfg, settings=st, with_rhc=False)
    strip = ("solve_time_s", "build_time_s")

    def clean(rep):
        text = json.dumps(rep, sort_keys=True)
        d = json.loads(text)
        for e in d["initial_states"]:
            for v in e["J_star_check"].values():
                if isinstance(v, dict):
                    for k in strip:
                        v.pop(k, None)
        return d
    assert clean(none) == clean(first)  # without a cache: the same numbers
    for idx in arr1["slices"]:
        assert np.array_equal(arr1["slices"][idx]["J_star"], arr2["slices"][idx]["J_star"])
