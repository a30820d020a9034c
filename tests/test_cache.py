"""The result cache: a reused J* is the computed one bit for bit, and only the same problem hits."""

import json
from dataclasses import replace

import numpy as np
import pytest

from wmr_symbolic.core.cache import BuildCache, CacheError, CorruptEntryWarning, ResultCache
from wmr_symbolic.core.errors import WMRTypeError
from wmr_symbolic.robot.scenarios import BUILTIN
from wmr_symbolic.studies.benchmark_problem import benchmark_model, lqr_design
from wmr_symbolic.studies.compare_settings import (
    CompareSettings,
    ProblemSettings,
    StudyGrid,
)
from wmr_symbolic.studies.optimal_cost import OptimalCostSolver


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
    with pytest.warns(CorruptEntryWarning, match="truncated or malformed"):
        assert c.get("thing", inputs) is None            # a miss, computed again
    entry = json.loads(json.dumps({"schema": 2, "kind": "thing", "inputs": {"a": 2},
                                   "value": 1.0}))
    path.write_text(json.dumps(entry))
    with pytest.warns(CorruptEntryWarning, match="other inputs"):
        assert c.get("thing", inputs) is None
    assert c.misses == 2 and c.hits == 0
    with pytest.raises(WMRTypeError, match="finite"):
        c.put("thing", {"a": float("nan")}, 1.0)
    with pytest.raises(WMRTypeError, match="kind"):
        c.get("../x", inputs)
    with pytest.raises(WMRTypeError, match="store"):
        cfg = BUILTIN["line_nominal"]
        OptimalCostSolver(cfg=cfg, bm=benchmark_model(cfg), design=lqr_design(cfg), horizon=1.0,
                          interval=0.1, store=str(tmp_path))


def _solver(cfg, store, **kw):
    # 20 intervals: the virtual machine solves them faster than the interval compiles
    kw.setdefault("compile_interval", False)
    return OptimalCostSolver(cfg=cfg, bm=benchmark_model(cfg), design=lqr_design(cfg),
                             horizon=2.0, interval=0.1, store=store, **kw)


def test_reused_j_star_is_the_computed_one_and_other_problems_miss(tmp_path, build_cache):
    cfg = BUILTIN["line_nominal"]
    store = ResultCache(tmp_path, build=build_cache)  # results here, libraries shared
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


def test_compare_with_a_cache_reports_the_same_and_reuses_every_j_star(tmp_path, build_cache):
    """The loop a user reruns: the second run takes every J* from the cache, same report."""
    from wmr_symbolic.studies.compare_scenario import compare_scenario
    cfg = replace(BUILTIN["line_nominal"], t_final=3.0)
    st = CompareSettings(grid=StudyGrid(extra_poses=(), slice_points=2, hjb_samples=10,
                                        study_scenario=None),
                         problem=ProblemSettings(compile_j_star=False))
    store = ResultCache(tmp_path, build=build_cache)  # results here, libraries shared
    res1 = compare_scenario(cfg=cfg, settings=st, with_rhc=False, store=store)
    first, arr1 = res1.to_json(), res1.arrays()
    computed = store.misses
    # J*, J*(2T), J*(h/2), J*(h/4), two 2-point slices
    assert computed == 4 + 2 * 2 and store.hits == 0
    res2 = compare_scenario(cfg=cfg, settings=st, with_rhc=False, store=store)
    second, arr2 = res2.to_json(), res2.arrays()
    assert store.hits == computed and store.misses == computed
    assert json.dumps(first, sort_keys=True) == json.dumps(second, sort_keys=True)
    none = compare_scenario(cfg=cfg, settings=st, with_rhc=False).to_json()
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


def test_horizon_study_is_reused_and_keyed_by_what_it_depends_on(tmp_path, build_cache):
    """Reused study = computed study; a critic gain does not change the key, the observer does."""
    from wmr_symbolic.studies.compare_study import _study_inputs, horizon_study
    cfg = BUILTIN["line_nominal"]
    st = CompareSettings(grid=StudyGrid(study_horizons=(0.4,), study_samples=(0.2,),
                                        study_t_final=2.0),
                         problem=ProblemSettings(compile_j_star=False))
    bm, design = benchmark_model(cfg), lqr_design(cfg)
    store = ResultCache(tmp_path, build=build_cache)  # results here, libraries shared
    first = horizon_study(cfg=cfg, bm=bm, design=design, settings=st, store=store).to_json()
    hits = store.hits
    second = horizon_study(cfg=cfg, bm=bm, design=design, settings=st, store=store).to_json()
    assert store.hits == hits + 1
    assert json.dumps(first, sort_keys=True) == json.dumps(second, sort_keys=True)
    assert first["rows"] and first["rows"][0]["status"] == "ok"
    fresh = horizon_study(cfg=cfg, bm=bm, design=design, settings=st).to_json()
    assert json.dumps(fresh, sort_keys=True) == json.dumps(first, sort_keys=True)
    key = ResultCache.key(_study_inputs(cfg, bm, design, st))
    critic = replace(cfg, controller=replace(cfg.controller, alpha1=2 * cfg.controller.alpha1))
    assert ResultCache.key(_study_inputs(critic, bm, design, st)) == key
    obs = replace(cfg, controller=replace(cfg.controller,
                                          observer_gain=2 * cfg.controller.observer_gain))
    assert ResultCache.key(_study_inputs(obs, bm, design, st)) != key
    tighter = replace(st, problem=replace(st.problem, tol=1e-6))
    assert ResultCache.key(_study_inputs(cfg, bm, design, tighter)) != key


def test_receding_horizon_run_is_reused_and_keyed_by_what_it_depends_on(tmp_path, build_cache):
    """The NMPC closed loop of compare: reused = computed; a critic gain does not change its
    key (it is not run again after one), the observer gain and the horizon do."""
    from wmr_symbolic.studies.compare import rhc_closed_loop
    from wmr_symbolic.studies.compare_study import cached_rhc_run
    cfg = replace(BUILTIN["line_nominal"], t_final=2.0)
    st = CompareSettings()
    bm, design = benchmark_model(cfg), lqr_design(cfg)
    store = ResultCache(tmp_path, build=build_cache)  # results here, libraries shared

    def run(c, settings=st):
        return cached_rhc_run(cfg=c, bm=bm, design=design, settings=settings, pose0=c.pose0,
                        cache={}, store=store)
    first = run(cfg)
    assert first.status == "ok" and (store.hits, store.misses) == (0, 1)
    from wmr_symbolic.robot.scenarios import with_preset
    critic = with_preset(cfg, "learned")  # another update law and another gain
    critic = replace(critic, controller=replace(critic.controller,
                                                alpha1=2 * critic.controller.alpha1))
    again = run(critic)
    assert (store.hits, store.misses) == (1, 1)
    assert json.dumps(again.to_json()) == json.dumps(first.to_json())
    assert isinstance(again.x, np.ndarray) and again.x.shape == first.x.shape
    fresh = rhc_closed_loop(cfg=cfg, bm=bm, design=design, settings=st, pose0=cfg.pose0)
    assert fresh.cost == first.cost and np.array_equal(fresh.x, first.x)
    assert np.array_equal(fresh.u_r, first.u_r) and fresh.statuses == first.statuses
    obs = replace(cfg, controller=replace(cfg.controller,
                                          observer_gain=2 * cfg.controller.observer_gain))
    run(obs)
    run(cfg, replace(st, rhc=replace(st.rhc, horizon=1.0)))
    assert (store.hits, store.misses) == (1, 3)


def test_model_round_trips_through_the_cache_entry(model, rng):
    """A loaded model has the same functions (same serialisation, hence the same graphs built on
    them) and the same expressions as the derived one."""
    import casadi as ca

    from wmr_symbolic.robot.model import _model_from_json, _model_to_json
    value = json.loads(json.dumps(_model_to_json(model)))  # through JSON text, as stored
    back = _model_from_json(value)
    assert list(back.functions) == list(model.functions)
    for k, f in model.functions.items():
        assert back.functions[k].serialize() == f.serialize(), k
    assert set(back.sym) == set(model.sym) and set(back.expr) == set(model.expr)
    syms = list(model.sym)
    for k in model.expr:
        f0 = ca.Function("a", [model.sym[s] for s in syms], [model.expr[k]])
        f1 = ca.Function("b", [back.sym[s] for s in syms], [back.expr[k]])
        args = [rng.uniform(0.5, 1.5, f0.sparsity_in(i).shape) for i in range(f0.n_in())]
        assert np.array_equal(np.array(f0(*args)), np.array(f1(*args))), k
    assert not back.has_derivation                  # derived on first access, as built
    assert back.derivation.M == model.derivation.M and back.has_derivation


@pytest.mark.parametrize("command", [["compare", "--scenarios", "line_nominal"], ["codegen"],
                                     ["sweep"], ["roa"], ["derive"]])
def test_cli_cache_folder_that_is_a_file_exits_2(tmp_path, command):
    import subprocess
    import sys
    (tmp_path / "f").write_text("")
    proc = subprocess.run([sys.executable, "-m", "wmr_symbolic", *command, "--cache",
                           str(tmp_path / "f"), "--out", str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "cache folder" in lines[0], proc.stderr
    assert not (tmp_path / "out").exists()


class _FakeComparison:
    """Stands in for a ScenarioComparison: its report is ``rep``, no arrays."""

    def __init__(self, rep):
        self.rep = rep

    def to_json(self):
        return self.rep

    def arrays(self):
        return {}


def _fake_group(names, settings, with_rhc, progress=None, store=None, entries=None):
    """Stands in for ``compare_run._run_group`` in a forked worker: the first scenario of a
    problem stores a value, its twin reports whether it found it."""
    import time
    name = names[0]
    key = {"problem": name.split("_")[0]}
    found = store.get("J_star", key) if store is not None else None
    if name.endswith("_nominal"):
        time.sleep(0.5 if name == "line_nominal" else 0.0)  # a free worker, a busy nominal
        store.put("J_star", key, {"by": name, "finished": time.time()})
    rep = {"notes": [], "found": found, "started": time.time()}
    from wmr_symbolic.studies.compare_run import TaskOutput, TaskResult
    return TaskResult(outputs=(TaskOutput("scenario", name, _FakeComparison(rep)),))


@pytest.mark.parametrize("with_cache", [False, True])
def test_parallel_compare_runs_a_twin_after_its_nominal_and_shares_its_results(
        tmp_path, monkeypatch, with_cache):
    """workers > 1: each scenario is a task; the disturbed twin starts after its nominal has
    finished and finds what it stored, in the given cache or in a temporary one."""
    from wmr_symbolic.studies import compare_run as compare
    monkeypatch.setattr(compare, "_run_group", _fake_group)
    st = CompareSettings(grid=StudyGrid(slice_points=0, study_scenario=None))
    names = ["line_nominal", "circle_nominal", "line_disturbed", "circle_disturbed"]
    cache = ResultCache(tmp_path / "c") if with_cache else None
    res = compare.run_compare(scenarios=names, settings=st, with_rhc=False, workers=2,
                              cache=cache)
    reps = res.report["scenarios"]
    assert list(reps) == names
    for problem in ("line", "circle"):
        nominal, twin = reps[f"{problem}_nominal"], reps[f"{problem}_disturbed"]
        assert nominal["found"] is None
        assert twin["found"]["by"] == f"{problem}_nominal"
        assert twin["started"] >= twin["found"]["finished"]
    assert bool(list(tmp_path.glob("c/J_star/*.json"))) == with_cache


# ------------------------------------------------------------------ WMR_BUILD_CACHE
def test_lock_that_cannot_be_written_is_a_cache_error(tmp_path):
    """The folder or the lock file of a build product cannot be written: a CacheError that
    names the folder (an unwritable lock file once escaped as a bare OSError)."""
    from wmr_symbolic.core.cache import exclusive_lock
    (tmp_path / ".busy.lock").mkdir()            # the lock file's name is taken by a folder
    with pytest.raises(CacheError, match=r"cache folder '.*': cannot write a library \(Is a "
                                         r"directory\)"):
        with exclusive_lock(tmp_path / ".busy.lock", what="a library"):
            pass
    (tmp_path / "file").write_text("")
    with pytest.raises(CacheError, match=r"cache folder '.*file': cannot write the model"):
        with exclusive_lock(tmp_path / "file" / "model" / ".derive.lock", what="the model",
                            folder=tmp_path / "file"):
            pass
    with exclusive_lock(tmp_path / "new" / ".ok.lock", what="a library"):
        assert (tmp_path / "new" / ".ok.lock").is_file()


def test_build_cache_variable_unset_empty_folder_or_file(tmp_path):
    """The entry point's reading of ``$WMR_BUILD_CACHE`` (of a mapping: the library itself
    never reads the environment)."""
    from wmr_symbolic.core.cache import BUILD_CACHE_ENV, build_cache_from_environment
    assert build_cache_from_environment({}) is None
    assert build_cache_from_environment({BUILD_CACHE_ENV: ""}) is None
    assert build_cache_from_environment({BUILD_CACHE_ENV: str(tmp_path / "b")}).folder == \
        tmp_path / "b"
    (tmp_path / "f").write_text("")
    with pytest.raises(CacheError, match="WMR_BUILD_CACHE: expected a folder, found the file"):
        build_cache_from_environment({BUILD_CACHE_ENV: str(tmp_path / "f")})


def test_result_cache_carries_its_build_cache_and_the_arguments_choose_it(tmp_path):
    import argparse
    import pickle

    from wmr_symbolic.core.cache import (
        as_build_cache,
        build_cache_from_arguments,
        cache_from_arguments,
    )
    given = ResultCache(tmp_path / "given")
    assert given.build == BuildCache(tmp_path / "given")     # by default its own folder
    shared = BuildCache(tmp_path / "shared")
    both = ResultCache(tmp_path / "given", build=shared)
    assert as_build_cache(both) is shared and as_build_cache(shared) is shared
    back = pickle.loads(pickle.dumps(both))
    assert back.folder == tmp_path / "given" and back.build == shared
    assert pickle.loads(pickle.dumps(shared)) == shared
    assert as_build_cache(None) is as_build_cache(None)      # one per process, its memo
    assert as_build_cache(None).folder is None and as_build_cache(None) != BuildCache()
    with pytest.raises(WMRTypeError, match="store: expected a BuildCache, a ResultCache or "
                                           "None, found str"):
        as_build_cache("folder", "store")
    with pytest.raises(WMRTypeError, match="build: expected a BuildCache"):
        ResultCache(tmp_path, build=str(tmp_path))

    def args(**kw):
        return argparse.Namespace(**{"cache": str(tmp_path / "c"), "no_cache": False, **kw})
    assert cache_from_arguments(args()).build == BuildCache(tmp_path / "c")
    assert cache_from_arguments(args(build_cache=shared)).build is shared
    assert cache_from_arguments(args(no_cache=True, build_cache=shared)) is None
    assert build_cache_from_arguments(args()) == BuildCache(tmp_path / "c")
    assert build_cache_from_arguments(args(build_cache=shared)) is shared
    assert build_cache_from_arguments(args(no_cache=True, build_cache=shared)) is shared
    assert build_cache_from_arguments(args(no_cache=True)) is None
    assert build_cache_from_arguments(argparse.Namespace()) is None


def test_truncated_and_wrong_hash_json_entries_are_recomputed_with_one_warning(tmp_path):
    """A JSON entry cut short (as a crash mid-write on another file system would leave it) or
    edited (its value no longer has the hash it records) is a miss with one warning naming the
    file; the value is computed again, and stored anew it is found again."""
    import warnings
    c = ResultCache(tmp_path / "c")
    inputs = {"a": [0.1, 1 / 3]}
    value = {"v": [2.0 / 7.0, 1e-300]}
    path = c.put("thing", inputs, value)
    good = path.read_text()
    for broken, why in ((good[: len(good) // 2], "truncated or malformed"),
                        (good.replace(repr(2.0 / 7.0), repr(3.0 / 7.0)), "content hash")):
        assert broken != good
        tmp = path.with_suffix(".new")
        tmp.write_text(broken)
        tmp.replace(path)
        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always")
            assert c.get("thing", inputs) is None
        assert len(seen) == 1 and issubclass(seen[0].category, CorruptEntryWarning)
        text = str(seen[0].message)
        assert why in text and str(path) in text and "\n" not in text
        c.put("thing", inputs, value)                 # recomputed, replaced atomically
        assert c.get("thing", inputs) == value and path.read_text() == good
    old = json.loads(good)
    old["schema"] = 1                                 # an older layout: a quiet miss
    path.write_text(json.dumps(old))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert c.get("thing", inputs) is None
    assert not list(path.parent.glob(".tmp_*"))


_COMPILE_ONE = """
import sys, casadi as ca
from wmr_symbolic.core.cache import BuildCache
from wmr_symbolic.engines.build import compile_function
x = ca.SX.sym("x")
f = ca.Function("wmr_test_lock", [x], [ca.sin(x) * 3.0], ["x"], ["y"])
cache = BuildCache(sys.argv[2]) if len(sys.argv) > 2 else None
g = compile_function(f, flags=("-O0",), compiler=sys.argv[1], build_cache=cache)
print(float(g(0.5)))
"""


def test_build_cache_shares_one_compilation_between_processes(tmp_path):
    """Two processes that ask at once for the same library of one build cache folder: one
    compiles, the other waits for it and loads it (the lock); a third process later only
    loads it."""
    import subprocess
    import sys
    log = tmp_path / "compiles.log"
    cc = tmp_path / "cc_logged"
    cc.write_text('#!/bin/sh\ncase "$1" in --version) exec cc --version;; esac\n'
                  f'echo compile >> "{log}"\nsleep 1\nexec cc "$@"\n')
    cc.chmod(0o755)
    folder = str(tmp_path / "build")
    script = tmp_path / "one.py"
    script.write_text(_COMPILE_ONE)
    procs = [subprocess.Popen([sys.executable, str(script), str(cc), folder], text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE) for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[1][-1000:] for o in outs]
    assert {o[0].strip() for o in outs} == {repr(float(3.0 * np.sin(0.5)))}
    assert log.read_text().count("compile") == 1
    assert len(list((tmp_path / "build" / "lib").glob("wmr_test_lock_*.so"))) == 1
    third = subprocess.run([sys.executable, str(script), str(cc), folder], text=True,
                           capture_output=True, timeout=300)
    assert third.returncode == 0, third.stderr[-1000:]
    assert log.read_text().count("compile") == 1
    # without a build cache folder the same process compiles again (the library is not found)
    fourth = subprocess.run([sys.executable, str(script), str(cc)], text=True,
                            capture_output=True, timeout=300)
    assert fourth.returncode == 0, fourth.stderr[-1000:]
    assert log.read_text().count("compile") == 2


def test_rewritten_graph_is_stored_and_reused_with_the_same_c(tmp_path):
    import casadi as ca

    from wmr_symbolic.engines import sxrewrite
    from wmr_symbolic.studies.c_export import rewritten

    def c_text(f):
        gen = ca.CodeGenerator("x.c", {"with_header": False})
        gen.add(f)
        return gen.dump()

    x = ca.SX.sym("x", 2)
    f = ca.Function("toy", [x], [0.15 * x[0] + 0.5 * x[0] + 0.25 * x[1] * x[0]], ["x"], ["y"])
    cache = ResultCache(tmp_path / "c")
    first = rewritten(f, cache=cache)
    assert (cache.build.hits, cache.build.misses) == (0, 1)       # in its build cache
    again = rewritten(f, cache=cache)
    assert (cache.build.hits, cache.build.misses) == (1, 1)
    assert c_text(again) == c_text(first) == c_text(sxrewrite.fewer_operations(f))
    assert first.n_instructions() < f.n_instructions()            # the rewrite did something
    g = ca.Function("toy", [x], [0.15 * x[0] + 0.5 * x[1]], ["x"], ["y"])
    rewritten(g, cache=cache)
    assert cache.build.misses == 2                                   # another graph misses


_BUILD_ONE_MODEL = """
import sys
import wmr_symbolic.robot.model as M
from wmr_symbolic.core.cache import BuildCache
derive = M._derive_model
def logged():
    with open(sys.argv[1], "a") as fh:
        fh.write("derive\\n")
    return derive()
M._derive_model = logged
print(len(M.build_model(cache=BuildCache(sys.argv[2])).functions))
"""


def test_processes_that_start_together_derive_the_model_once(tmp_path):
    """With one build cache folder, two processes that build the model at once: one derives
    it, the other waits for the entry and loads it (the lock of ``build_model``)."""
    import subprocess
    import sys
    log = tmp_path / "derive.log"
    script = tmp_path / "one.py"
    script.write_text(_BUILD_ONE_MODEL)
    procs = [subprocess.Popen([sys.executable, str(script), str(log), str(tmp_path / "build")],
                              text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE) for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[1][-1000:] for o in outs]
    assert outs[0][0] == outs[1][0] and int(outs[0][0]) > 10   # the same functions in both
    assert log.read_text().count("derive") == 1
