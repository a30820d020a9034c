"""Tests of the generic sweep engine (wmr_symbolic.engines.sweep, .sweep_spec, .sweep_report) with
the toy run function."""

from __future__ import annotations

import json
import math
import sys
from collections import Counter
from pathlib import Path

import cloudpickle
import numpy as np
import pytest
import sweep_toy
from sweep_toy import TOY_KEYS, inputs_digest, toy_run, toy_run_batch

# tests/ is not a package that Dask workers can import: ship the toy run function by value
cloudpickle.register_pickle_by_value(sweep_toy)

from wmr_symbolic.core.errors import ConfigError, WMRTypeError
from wmr_symbolic.engines.sweep import load_runs, run_sweep
from wmr_symbolic.engines.sweep_report import (
    binned_success,
    rank_sensitivity,
    summarize,
    wilson_interval,
    write_report,
)
from wmr_symbolic.engines.sweep_spec import SweepSpec


def make_spec(calls_dir="", *, batch_size=2, samples=3, seed=5, modes=("ok",)):
    data = {"sweep": {"name": "toy", "seed": seed, "batch_size": batch_size},
            "grid": {"x": [-1.0, 0.5, 2], "mode": list(modes)},
            "random": {"samples": samples, "y": {"dist": "uniform", "low": 0.0, "high": 1.0},
                       "n": {"dist": "choice", "values": [1, 2, 3]}},
            "fixed": {"calls_dir": str(calls_dir), "flag": True}}
    return SweepSpec.from_mapping(data, allowed=TOY_KEYS)


def calls(calls_dir) -> Counter:
    return Counter(p.name.split(".")[0] for p in Path(calls_dir).glob("*.call"))


@pytest.fixture(scope="module")
def cluster_address():
    """A running Dask cluster of two worker processes: the tests that use it check that results
    do not depend on which worker ran a batch or in which order the batches came back, which
    one worker could not show.  Their runs are toy functions, so the two workers cost the
    pytest-xdist worker beside them little."""
    from distributed import LocalCluster
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=":0") as cluster:
        yield cluster.scheduler_address


# ------------------------------------------------------------------ specification
def test_spec_from_toml_counts_order_and_ids(tmp_path):
    path = tmp_path / "spec.toml"
    path.write_text('[sweep]\nname = "t"\nseed = 1\n\n[grid]\nx = [1, 2]\nmode = ["ok", "nan", "raise"]\n'
                    '\n[random]\nsamples = 4\ny = {dist = "uniform", low = -1, high = 1}\n'
                    '\n[fixed]\nflag = false\n')
    spec = SweepSpec.from_toml(path, allowed=TOY_KEYS)
    runs = spec.runs()
    assert spec.n_runs == len(runs) == 24
    assert [r.index for r in runs] == list(range(24))
    assert runs[0].inputs == {"x": 1.0, "mode": "ok", "y": runs[0].inputs["y"], "flag": False}
    assert [r.inputs["mode"] for r in runs[:12:4]] == ["ok", "nan", "raise"]
    assert [r.sample for r in runs[:5]] == [0, 1, 2, 3, 0]
    assert len({r.run_id for r in runs}) == 24
    assert [r.run_id for r in SweepSpec.from_toml(path, allowed=TOY_KEYS).runs()] == \
        [r.run_id for r in runs]
    assert spec.swept_keys == ("x", "mode", "y")


def test_cases_are_an_outer_axis_of_whole_combinations(tmp_path):
    """`[[cases]]`: combinations taken whole (not crossed), the slowest axis (the maps of
    `wmr roa --config` are such pairs)."""
    path = tmp_path / "spec.toml"
    path.write_text('[sweep]\nname = "c"\n[grid]\ny = [0.1, 0.2]\n[fixed]\nflag = true\n'
                    '[[cases]]\nx = 1.0\nmode = "ok"\n[[cases]]\nx = 2.0\nmode = "nan"\n')
    spec = SweepSpec.from_toml(path, allowed=TOY_KEYS)
    assert spec.n_runs == 4 and spec.swept_keys == ("x", "mode", "y")
    assert [(r.inputs["x"], r.inputs["mode"], r.inputs["y"]) for r in spec.runs()] == [
        (1.0, "ok", 0.1), (1.0, "ok", 0.2), (2.0, "nan", 0.1), (2.0, "nan", 0.2)]
    again = SweepSpec.from_mapping(json.loads(json.dumps(spec.to_dict())), allowed=TOY_KEYS)
    assert [r.run_id for r in again.runs()] == [r.run_id for r in spec.runs()]
    assert "cases" not in make_spec().to_dict()            # specs without cases are unchanged
    with pytest.raises(ConfigError, match="every case to set the same"):
        SweepSpec.from_mapping({"sweep": {"name": "c"}, "cases": [{"x": 1.0}, {"mode": "ok"}]},
                               allowed=TOY_KEYS)
    with pytest.raises(ConfigError, match="more than one of"):
        SweepSpec.from_mapping({"sweep": {"name": "c"}, "grid": {"x": [1.0]},
                                "cases": [{"x": 2.0}]}, allowed=TOY_KEYS)
    with pytest.raises(ConfigError, match="distinct cases"):
        SweepSpec.from_mapping({"sweep": {"name": "c"}, "cases": [{"x": 2.0}, {"x": 2.0}]},
                               allowed=TOY_KEYS)


def test_with_values_replaces_one_key():
    spec = make_spec()
    new, old = spec.with_values("mode", ["ok", "nan"], allowed=TOY_KEYS, source="t")
    assert old == ["ok"] and new.grid[0] == ("mode", ("ok", "nan")) and new.n_runs == 18
    one, _ = spec.with_values("x", [3.0], allowed=TOY_KEYS, source="t")
    assert dict(one.fixed)["x"] == 3.0 and one.n_runs == 3


def test_run_fn_identity_keeps_other_bound_arguments_out(tmp_path):
    """A run function carrying `sweep_identity` (what its bound arguments change) is its own
    run function: a folder made with another identity is not resumed into."""
    import functools
    fn = functools.partial(toy_run)
    fn.sweep_identity = "configs=aaaa"
    run_sweep(make_spec(), fn, out_dir=tmp_path, scheduler="serial", quiet=True)
    assert json.loads((tmp_path / "runs.json").read_text())["run_fn"].endswith("[configs=aaaa]")
    other = functools.partial(toy_run)
    other.sweep_identity = "configs=bbbb"
    with pytest.raises(ConfigError, match="holds results of run_fn"):
        run_sweep(make_spec(), other, out_dir=tmp_path, scheduler="serial", quiet=True)


def test_random_samples_reproducible_and_independent():
    a, b = make_spec(samples=10), make_spec(samples=10)
    assert [r.inputs for r in a.runs()] == [r.inputs for r in b.runs()]
    # the s-th sample does not depend on the number of samples or on other random keys
    small = make_spec(samples=4)
    assert [small.random_sample(s) for s in range(4)] == [a.random_sample(s) for s in range(4)]
    only_y = SweepSpec.from_mapping({"sweep": {"name": "t", "seed": 5}, "random": {
        "samples": 4, "y": {"dist": "uniform", "low": 0.0, "high": 1.0}}}, allowed=TOY_KEYS)
    assert [only_y.random_sample(s)["y"] for s in range(4)] == \
        [a.random_sample(s)["y"] for s in range(4)]
    assert make_spec(seed=6).random_sample(0) != a.random_sample(0)
    ys = [a.random_sample(s)["y"] for s in range(10)]
    assert all(0.0 <= y < 1.0 for y in ys) and len(set(ys)) == 10
    assert {a.random_sample(s)["n"] for s in range(10)} <= {1, 2, 3}


def test_duplicate_inputs_get_distinct_ids():
    spec = SweepSpec.from_mapping({"sweep": {"name": "t"}, "random": {
        "samples": 20, "n": {"dist": "choice", "values": [1, 2]}}}, allowed=TOY_KEYS)
    assert len({r.run_id for r in spec.runs()}) == 20


BAD_SPECS = [
    ({"sweep": {"name": "t"}, "grid": {"speed": [1.0]}}, "[grid]: unknown key(s) 'speed'"),
    ({"sweep": {"name": "t"}, "fixed": {"x": 1.0, "wheel": 2}}, "[fixed]: unknown key(s) 'wheel'"),
    ({"sweep": {"name": "t"}, "grid": {"x": []}}, "[grid] x: expected a non-empty list"),
    ({"sweep": {"name": "t"}, "grid": {}}, "nothing to sweep"),
    ({"sweep": {"name": "t"}, "grid": {"x": 1.0}}, "[grid] x: expected a list"),
    ({"sweep": {"name": "t"}, "grid": {"x": [1.0, "a"]}}, "[grid] x: expected a number, found str"),
    ({"sweep": {"name": "t"}, "grid": {"n": [1.5]}}, "[grid] n: expected an integer"),
    ({"sweep": {"name": "t"}, "grid": {"x": [1.0, 1]}}, "distinct values"),
    ({"sweep": {"name": "t"}, "random": {"samples": 2, "x": {"dist": "normal"}}},
     "dist: expected one of 'uniform', 'choice', found 'normal'"),
    ({"sweep": {"name": "t"}, "random": {"samples": 2, "x": {"dist": "uniform", "low": 1, "high": 0}}},
     "expected finite low < high"),
    ({"sweep": {"name": "t"}, "random": {"samples": 2, "x": {"dist": "uniform", "low": 0}}},
     "missing 'high'"),
    ({"sweep": {"name": "t"}, "random": {"samples": 2, "n": {"dist": "uniform", "low": 0, "high": 1}}},
     "needs a float key"),
    ({"sweep": {"name": "t"}, "random": {"samples": 2, "mode": {"dist": "choice", "values": []}}},
     "non-empty list"),
    ({"sweep": {"name": "t"}, "random": {"x": {"dist": "uniform", "low": 0, "high": 1}}},
     "samples: expected an integer >= 1, found none"),
    ({"sweep": {"name": "t"}, "random": {"samples": 0, "x": {"dist": "uniform", "low": 0, "high": 1}}},
     "samples: expected an integer >= 1, found 0"),
    ({"sweep": {"name": "t"}, "grid": {"x": [1.0]}, "fixed": {"x": 2.0}}, "more than one of"),
    ({"sweep": {"name": "t", "batch_size": 0}, "grid": {"x": [1.0]}}, "batch_size: expected an integer >= 1"),
    ({"sweep": {"name": "t", "workers": 3}, "grid": {"x": [1.0]}}, "[sweep]: unknown key(s) 'workers'"),
    ({"sweep": {}, "grid": {"x": [1.0]}}, "name"),
    ({"sweep": {"name": "t"}, "grid": {"x": [1.0]}, "options": {}}, "unknown section(s) 'options'"),
]


@pytest.mark.parametrize("data, message", BAD_SPECS)
def test_bad_spec_gives_clear_config_error(data, message):
    with pytest.raises(ConfigError) as info:
        SweepSpec.from_mapping(data, allowed=TOY_KEYS)
    assert message in str(info.value)


def test_bad_toml_file(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[sweep\nname = 't'\n")
    with pytest.raises(ConfigError, match="expected valid TOML"):
        SweepSpec.from_toml(path, allowed=TOY_KEYS)
    with pytest.raises(ConfigError, match="expected an existing file"):
        SweepSpec.from_toml(tmp_path / "missing.toml", allowed=TOY_KEYS)


def test_bad_run_sweep_arguments(tmp_path):
    spec = make_spec()
    with pytest.raises(ConfigError, match="scheduler"):
        run_sweep(spec, toy_run, out_dir=tmp_path, scheduler=3)
    with pytest.raises(ConfigError, match="n_workers: only valid"):
        run_sweep(spec, toy_run, out_dir=tmp_path, scheduler="serial", n_workers=2)
    with pytest.raises(ConfigError, match="n_workers: expected an integer"):
        run_sweep(spec, toy_run, out_dir=tmp_path, n_workers=0)


# ------------------------------------------------------------------ running
def test_failing_runs_become_rows(tmp_path):
    modes = ("ok", "raise", "numerical", "status", "nonfinite", "bad_output")
    res = run_sweep(make_spec(modes=modes, samples=2), toy_run, out_dir=tmp_path,
                    scheduler="serial", quiet=True)
    by_mode = {}
    for r in res.rows:
        by_mode.setdefault(r["mode"], set()).add(r["status"])
    assert by_mode == {"ok": {"ok"}, "raise": {"error"}, "numerical": {"numerical_failure"},
                       "status": {"diverged"}, "nonfinite": {"ok"}, "bad_output": {"error"}}
    err = {r["mode"]: r["error"] for r in res.rows}
    assert err["raise"].startswith("ValueError: toy failure")
    assert "non_finite_state" in err["numerical"] and err["status"] == "toy run diverged"
    assert "expected a scalar" in err["bad_output"] and err["ok"] is None
    nan_rows = [r for r in res.rows if r["mode"] == "nonfinite"]
    assert all(r["cost"] is None and r["non_finite"] == "cost;t_conv" for r in nan_rows)
    text = (tmp_path / "runs.csv").read_text()
    assert "nan" not in text.lower() and "inf" not in text.lower()
    meta = json.loads((tmp_path / "runs.json").read_text())
    assert meta["counts"]["n_runs"] == 36 and meta["counts"]["n_ok"] == 12
    assert meta["counts"]["status"] == {"diverged": 6, "error": 12, "numerical_failure": 6, "ok": 12}
    assert meta["header"][1].startswith("inputs-sha256: ")
    cols = {c["name"]: c for c in meta["columns"]}
    assert cols["x"]["meaning"] == "first toy coordinate" and cols["cost"]["group"] == "output"
    assert list(cols)[:6] == ["run_index", "run_id", "sample", "status", "error", "non_finite"]
    back = load_runs(tmp_path)
    assert back.rows == res.rows and back.columns == res.columns


def test_serial_and_dask_rows_identical(tmp_path, cluster_address):
    c1, c2 = tmp_path / "c1", tmp_path / "c2"
    c1.mkdir()
    c2.mkdir()
    modes = ("ok", "raise", "nonfinite")
    ser = run_sweep(make_spec(c1, modes=modes), toy_run, out_dir=tmp_path / "s",
                    scheduler="serial", quiet=True)
    par = run_sweep(make_spec(c2, modes=modes), toy_run, out_dir=tmp_path / "d",
                    scheduler=cluster_address, quiet=True)
    strip = [{k: v for k, v in r.items() if k not in ("run_id", "calls_dir")} for r in ser.rows]
    assert strip == [{k: v for k, v in r.items() if k not in ("run_id", "calls_dir")} for r in par.rows]
    # same spec in the same process -> byte-identical files
    par2 = run_sweep(make_spec(c1, modes=modes), toy_run, out_dir=tmp_path / "d2",
                     scheduler=cluster_address, quiet=True)
    assert par2.rows == ser.rows
    assert (tmp_path / "d2" / "runs.csv").read_bytes() == (tmp_path / "s" / "runs.csv").read_bytes()
    assert (tmp_path / "d2" / "runs.json").read_bytes() == (tmp_path / "s" / "runs.json").read_bytes()
    assert set(calls(c2).values()) == {1} and sum(calls(c2).values()) == 18   # 'raise' writes none


def test_batch_size_does_not_change_rows(tmp_path):
    a = run_sweep(make_spec(batch_size=1), toy_run, out_dir=tmp_path / "a", scheduler="serial",
                  quiet=True)
    b = run_sweep(make_spec(batch_size=4), toy_run, out_dir=tmp_path / "b", scheduler="serial",
                  quiet=True)
    assert a.rows == b.rows
    assert len(list((tmp_path / "a" / "parts").glob("part-*.json"))) == 9
    assert len(list((tmp_path / "b" / "parts").glob("part-*.json"))) == 3


def test_resume_after_interrupt_loses_and_repeats_nothing(tmp_path):
    cdir = tmp_path / "calls"
    cdir.mkdir()
    spec = make_spec(cdir, batch_size=3)        # 9 runs, 3 batches
    out = tmp_path / "out"
    (cdir / "STOP_AFTER").write_text("4")       # Ctrl-C in the 5th run (inside batch 2)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, toy_run, out_dir=out, scheduler="serial", quiet=True)
    assert sum(calls(cdir).values()) == 4 and not (out / "runs.csv").exists()
    (cdir / "STOP_AFTER").unlink()
    res = run_sweep(spec, toy_run, out_dir=out, scheduler="serial", quiet=True)
    assert res.counts["n_skipped"] == 4 and res.counts["n_executed"] == 5
    count = calls(cdir)
    assert sorted(count) == sorted(inputs_digest(r.inputs) for r in spec.runs())
    assert set(count.values()) == {1}
    ref = run_sweep(make_spec(batch_size=3), toy_run, out_dir=tmp_path / "ref",
                    scheduler="serial", quiet=True)
    strip = lambda rows: [{k: v for k, v in r.items() if k not in ("run_id", "calls_dir")} for r in rows]
    assert strip(res.rows) == strip(ref.rows)
    # a complete rerun executes nothing and rewrites identical files
    before = (out / "runs.csv").read_bytes()
    again = run_sweep(spec, toy_run, out_dir=out, scheduler="serial", quiet=True)
    assert again.counts["n_executed"] == 0 and (out / "runs.csv").read_bytes() == before


def test_parts_of_other_code_are_computed_again_not_resumed(tmp_path, capsys):
    """A folder whose parts were computed by another version of the run function's code is
    not resumed into (the table would mix two versions): every run is computed again."""
    cdir = tmp_path / "calls"
    cdir.mkdir()
    spec = make_spec(cdir, batch_size=3)
    out = tmp_path / "out"
    first = run_sweep(spec, toy_run, out_dir=out, scheduler="serial", quiet=True)
    state = out / "parts" / "state.json"
    recorded = json.loads(state.read_text())
    assert recorded["code"] and len(recorded["code"]) == 64
    same = run_sweep(spec, toy_run, out_dir=out, scheduler="serial", quiet=True)
    assert same.counts["n_executed"] == 0                   # same code: resumed
    state.write_text(json.dumps({**recorded, "code": "0" * 64}))   # as if written by other code
    again = run_sweep(spec, toy_run, out_dir=out, scheduler="serial")
    assert again.counts["n_executed"] == len(spec.runs()) and again.counts["n_skipped"] == 0
    assert "holds runs of other code" in capsys.readouterr().err
    assert json.loads(state.read_text())["code"] == recorded["code"]
    assert again.rows == first.rows
    assert set(calls(cdir).values()) == {2}                 # each run once per computation


def test_resume_after_lost_part_on_dask(tmp_path, cluster_address):
    cdir = tmp_path / "calls"
    cdir.mkdir()
    spec = make_spec(cdir, batch_size=2)
    out = tmp_path / "out"
    first = run_sweep(spec, toy_run, out_dir=out, scheduler=cluster_address, quiet=True)
    before = (out / "runs.csv").read_bytes()
    part = sorted((out / "parts").glob("part-*.json"))[0]
    lost = {r["run_id"] for r in json.loads(part.read_text())["rows"]}
    part.unlink()
    (out / "runs.csv").unlink()
    (out / "runs.json").unlink()
    (out / "parts" / ".part-junk.tmp").write_text("{")          # leftover of a killed writer
    res = run_sweep(spec, toy_run, out_dir=out, scheduler=cluster_address, quiet=True)
    assert res.counts["n_executed"] == len(lost) and res.rows == first.rows
    assert (out / "runs.csv").read_bytes() == before
    by_id = {inputs_digest(r.inputs): r.run_id for r in spec.runs()}
    assert {by_id[d]: n for d, n in calls(cdir).items()} == \
        {r.run_id: (2 if r.run_id in lost else 1) for r in spec.runs()}
    assert not list((out / "parts").glob("*.tmp"))


def test_other_run_fn_in_same_folder_is_rejected(tmp_path):
    run_sweep(make_spec(), toy_run, out_dir=tmp_path, scheduler="serial", quiet=True)
    with pytest.raises(ConfigError, match="holds results of run_fn"):
        run_sweep(make_spec(), summarize, out_dir=tmp_path, scheduler="serial", quiet=True)


# ------------------------------------------------------------------ reports
def test_summarize_and_report(tmp_path):
    modes = ("ok", "raise", "nonfinite", "status")
    res = run_sweep(make_spec(modes=modes, samples=4), toy_run, out_dir=tmp_path,
                    scheduler="serial", quiet=True)
    s = summarize(res)
    assert (s["n_runs"], s["n_ok"], s["n_failed"]) == (48, 24, 24)
    assert s["success_rate"] == 0.5
    assert s["metrics"]["cost"]["n"] == 12 and s["metrics"]["cost"]["n_non_finite"] == 12
    assert [g["success_rate"] for g in s["by_parameter"]["mode"]] == [1.0, 1.0, 0.0, 0.0]
    assert set(s["by_parameter"]) == {"x", "mode", "y", "n"}
    files = write_report(res, tmp_path, worst_key="cost", title="toy sweep")
    names = {f.name for f in files}
    assert {"sweep.md", "status.png", "hist_cost.png", "hist_t_conv.png", "success_vs_x.png",
            "success_vs_mode.png", "success_vs_y.png"} <= names
    assert all(f.exists() and f.stat().st_size > 0 for f in files)
    md = (tmp_path / "sweep.md").read_text()
    assert md.startswith("<!-- Generated by")
    assert "nan" not in md.lower() and "inf" not in md.lower() and "None" not in md
    assert "12 non-finite dropped" in md and "success rate: 50.0 %" in md
    # a plain list of dicts works too, with explicit NaN values dropped and counted
    rows = [{"status": "ok", "m": 1.0}, {"status": "ok", "m": math.nan}, {"status": "bad", "m": 2.0}]
    s2 = summarize(rows, metrics=["m"])
    assert s2["metrics"]["m"]["n"] == 1 and s2["metrics"]["m"]["n_non_finite"] == 1
    write_report(rows, tmp_path / "list")
    assert "NaN" not in (tmp_path / "list" / "sweep.md").read_text()


def test_summarize_empty_table():
    s = summarize([])
    assert s["n_runs"] == 0 and s["success_rate"] is None


@pytest.mark.slow
def test_benchmark_scaling_smoke():
    from wmr_symbolic.studies.bench_loops import benchmark_scaling
    out = benchmark_scaling(toy_run, [{"x": float(i)} for i in range(8)], workers=(1, 2))
    assert out["workers"] == [1, 2] and out["n_runs"] == 8 and out["n_failed"] == [0, 0]
    assert all(math.isfinite(r) and r > 0 for r in out["runs_per_s"])
    assert out["efficiency"][0] == 1.0 and len(out["efficiency"]) == 2


# ------------------------------------------------------------------ sampling designs
def _design_spec(sampling="sobol", per_point=True, seed=5, samples=4):
    data = {"sweep": {"name": "qmc", "seed": seed, "sampling": sampling, "per_point": per_point},
            "grid": {"x": [-1.0, 0.5, 2.0]},
            "random": {"samples": samples, "y": {"dist": "uniform", "low": 2.0, "high": 3.0},
                       "n": {"dist": "choice", "values": [1, 2, 3]}}}
    return SweepSpec.from_mapping(data, allowed=TOY_KEYS)


@pytest.mark.parametrize("sampling", ["random", "sobol", "halton", "lhs"])
def test_per_point_samples_are_distinct_seeded_and_in_range(sampling):
    spec = _design_spec(sampling)
    runs = spec.runs()
    assert spec.n_runs == 12 and spec.n_points == 12
    ys = [r.inputs["y"] for r in runs]
    assert len(set(ys)) == 12 and all(2.0 <= y < 3.0 for y in ys)     # no reuse across points
    assert [r.sample for r in runs] == list(range(12))
    assert {r.inputs["n"] for r in runs} <= {1, 2, 3}
    assert [r.inputs for r in _design_spec(sampling).runs()] == [r.inputs for r in runs]
    assert [r.inputs for r in _design_spec(sampling, seed=6).runs()] != [r.inputs for r in runs]
    crossed = _design_spec(sampling, per_point=False)
    assert len({r.inputs["y"] for r in crossed.runs()}) == 4          # the old, crossed design
    assert spec.to_dict()["sweep"].get("per_point") is True


def test_sobol_design_is_low_discrepancy():
    """The scrambled Sobol points fill [0, 1)^2 more evenly than pseudo-random ones (centred L2
    discrepancy of 256 points: Sobol about 10x lower; the factor 2 leaves margin both ways)."""
    from scipy.stats import qmc
    data = {"sweep": {"name": "d", "seed": 1, "sampling": "sobol"},
            "random": {"samples": 256, "x": {"dist": "uniform", "low": 0.0, "high": 1.0},
                       "y": {"dist": "uniform", "low": 0.0, "high": 1.0}}}
    pts = lambda spec: np.array([[r.inputs["x"], r.inputs["y"]] for r in spec.runs()])
    sob = SweepSpec.from_mapping(data, allowed=TOY_KEYS)
    rnd = SweepSpec.from_mapping({**data, "sweep": {"name": "d", "seed": 1}}, allowed=TOY_KEYS)
    assert 2 * qmc.discrepancy(pts(sob)) < qmc.discrepancy(pts(rnd))


def test_bad_sampling_is_a_config_error():
    with pytest.raises(ConfigError, match="sampling: expected one of 'random', 'sobol'"):
        _design_spec("grid")
    with pytest.raises(ConfigError, match="per_point: expected true or false"):
        _design_spec(per_point="yes")
    with pytest.raises(ConfigError, match="sample: expected an integer >= 0 below 12"):
        _design_spec().random_sample(12)


# ------------------------------------------------------------------ vectorized run functions
def test_vectorized_run_fn_gives_the_same_rows_and_isolates_failures(tmp_path):
    modes = ("ok", "raise", "nonfinite", "status")
    ref = run_sweep(make_spec(modes=modes, batch_size=4), toy_run, out_dir=tmp_path / "a",
                    scheduler="serial", quiet=True)
    vec = run_sweep(make_spec(modes=modes, batch_size=4), toy_run_batch, out_dir=tmp_path / "b",
                    scheduler="serial", quiet=True, vectorized=True)
    # a batch holding a 'raise' run is retried run by run: only that run is an error row
    assert vec.rows == ref.rows
    assert (tmp_path / "a" / "runs.csv").read_bytes() == (tmp_path / "b" / "runs.csv").read_bytes()
    with pytest.raises(WMRTypeError, match="vectorized"):
        run_sweep(make_spec(), toy_run_batch, out_dir=tmp_path / "c", scheduler="serial",
                  vectorized="yes")


def test_vectorized_serial_and_dask_identical(tmp_path, cluster_address):
    spec = make_spec(batch_size=4, modes=("ok", "raise"))
    ser = run_sweep(spec, toy_run_batch, out_dir=tmp_path / "s", scheduler="serial",
                    quiet=True, vectorized=True)
    par = run_sweep(spec, toy_run_batch, out_dir=tmp_path / "d", scheduler=cluster_address,
                    quiet=True, vectorized=True)
    assert par.rows == ser.rows
    assert (tmp_path / "s" / "runs.csv").read_bytes() == (tmp_path / "d" / "runs.csv").read_bytes()


_KILL_SCRIPT = """
import sys, cloudpickle, sweep_toy
from sweep_toy import TOY_KEYS, toy_run_batch
from wmr_symbolic.engines.sweep import run_sweep
from wmr_symbolic.engines.sweep_spec import SweepSpec
data = {"sweep": {"name": "kill", "batch_size": 2},
        "grid": {"x": [float(i) for i in range(12)], "mode": ["slow"]},
        "fixed": {"calls_dir": sys.argv[2]}}
spec = SweepSpec.from_mapping(data, allowed=TOY_KEYS)
run_sweep(spec, toy_run_batch, out_dir=sys.argv[1], scheduler="serial", quiet=True,
          vectorized=True)
"""


def test_resume_after_kill_of_a_vectorized_sweep(tmp_path):
    """SIGKILL (no cleanup at all) in the middle of a sweep: the rerun keeps every finished batch,
    runs each remaining run once, and writes the same table as an uninterrupted sweep."""
    import os
    import signal
    import subprocess
    import sys
    import time
    cdir, out = tmp_path / "calls", tmp_path / "out"
    cdir.mkdir()
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parent)
           + os.pathsep + os.environ.get("PYTHONPATH", "")}
    cmd = [sys.executable, "-c", _KILL_SCRIPT, str(out), str(cdir)]
    proc = subprocess.Popen(cmd, env=env)
    deadline = time.monotonic() + 60
    while len(list((out / "parts").glob("part-*.json"))) < 2 and time.monotonic() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    kept = len(list((out / "parts").glob("part-*.json")))
    assert 2 <= kept < 6 and not (out / "runs.csv").exists()
    subprocess.run(cmd, env=env, check=True, timeout=120)
    res = load_runs(out)
    assert [r["x"] for r in res.rows] == [float(i) for i in range(12)]
    assert all(r["status"] == "ok" for r in res.rows)
    done_before = 2 * kept
    count = calls(cdir)
    # every run ran; only the batch running at the kill can have run twice (its marker files
    # were written but its part was not): at most one batch of 2 runs repeated
    assert len(count) == 12 and sum(count.values()) <= 12 + 2 and done_before <= 12
    ref_out = tmp_path / "ref"
    subprocess.run([sys.executable, "-c", _KILL_SCRIPT, str(ref_out), str(tmp_path)], env=env,
                   check=True, timeout=120)
    strip = lambda rows: [{k: v for k, v in r.items() if k not in ("run_id", "calls_dir")}
                          for r in rows]
    assert strip(res.rows) == strip(load_runs(ref_out).rows)


# ------------------------------------------------------------------ statistics, DataFrame
def test_wilson_interval_known_values():
    z = 1.959963984540054
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(z * z / (10 + z * z), rel=1e-12)
    lo, hi = wilson_interval(10, 10)
    assert hi == 1.0 and lo == pytest.approx(10 / (10 + z * z), rel=1e-12)
    lo, hi = wilson_interval(50, 100)
    assert (lo + hi) / 2 == pytest.approx(0.5) and lo == pytest.approx(0.40383, abs=1e-5)
    with pytest.raises(WMRTypeError, match="k: expected an integer in"):
        wilson_interval(11, 10)


def test_rank_sensitivity_and_binned_success():
    rows = [{"a": float(i), "b": float((7 * i) % 11), "m": float(i) ** 3,
             "status": "ok" if i < 15 else "bad"} for i in range(20)]
    s = rank_sensitivity(rows, ["a", "b"], ["m"])
    assert s["m"]["a"] == (pytest.approx(1.0), 20) and abs(s["m"]["b"][0]) < 0.5
    bins = binned_success(rows, "a", n_bins=4)
    assert [b["n"] for b in bins] == [5, 5, 5, 5] and [b["n_ok"] for b in bins] == [5, 5, 5, 0]
    assert bins[3]["ci"][0] == 0.0


def test_dataframe_needs_pandas(tmp_path, monkeypatch):
    res = run_sweep(make_spec(), toy_run, out_dir=tmp_path, scheduler="serial", quiet=True)
    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(ImportError, match="optional extra"):
        res.to_dataframe()


def test_dataframe_and_parquet(tmp_path):
    pd = pytest.importorskip("pandas")
    res = run_sweep(make_spec(modes=("ok", "nonfinite")), toy_run, out_dir=tmp_path,
                    scheduler="serial", quiet=True)
    df = res.to_dataframe()
    assert list(df.columns) == list(res.columns) and len(df) == len(res.rows)
    assert df["cost"].isna().sum() == sum(r["cost"] is None for r in res.rows)
    assert str(df["n"].dtype) == "Int64" and str(df["flag"].dtype) == "boolean"
    if (tmp_path / "runs.parquet").exists():
        back = pd.read_parquet(tmp_path / "runs.parquet")
        assert list(back.columns) == list(res.columns) and len(back) == len(res.rows)


def test_worker_env_reaches_the_local_workers_and_is_checked(tmp_path):
    """``worker_env`` is added to the LocalCluster workers' environment (``wmr sweep --cache``
    gives them ``WMR_BUILD_CACHE`` this way); a bad one fails before anything is written."""
    import os

    from distributed import Client

    from wmr_symbolic.engines.sweep import shared_scheduler
    with shared_scheduler("local", 1, worker_env={"WMR_TEST_WORKER_ENV": "seen"}) as address:
        with Client(address) as client:
            seen = client.run(lambda: os.environ.get("WMR_TEST_WORKER_ENV"))
    assert list(seen.values()) == ["seen"]
    assert "WMR_TEST_WORKER_ENV" not in os.environ
    spec = SweepSpec.from_mapping({"sweep": {"name": "env"}, "grid": {"x": [1.0]}},
                                  allowed=TOY_KEYS)
    for bad in ({"A": 1}, ["A"], {"": "x"}):
        with pytest.raises(WMRTypeError, match="worker_env: expected a mapping of str to str"):
            run_sweep(spec, toy_run, out_dir=tmp_path / "out", scheduler="serial",
                      worker_env=bad)
    assert not (tmp_path / "out").exists()


def test_sweep_run_function_binds_the_build_cache_for_the_workers(tmp_path):
    """The workers get the build cache with the run function (pickled as its folder), not
    through their environment; the tables name the function either way."""
    import pickle

    from wmr_symbolic.core.cache import BuildCache, ResultCache
    from wmr_symbolic.engines.sweep_parts import run_fn_name_of as _fn_name
    from wmr_symbolic.studies.robustness import run_closed_loop_batch, sweep_run_function
    assert sweep_run_function(None) is run_closed_loop_batch
    fn = sweep_run_function(ResultCache(tmp_path / "c"))
    assert fn.func is run_closed_loop_batch
    assert fn.keywords["build_cache"] == BuildCache(tmp_path / "c")
    back = pickle.loads(pickle.dumps(fn))
    assert back.keywords["build_cache"].folder == tmp_path / "c"
    assert _fn_name(fn) == _fn_name(run_closed_loop_batch)
    with pytest.raises(WMRTypeError, match="build_cache: expected a BuildCache"):
        sweep_run_function(str(tmp_path))
