"""The loops a sweep needs are found before it runs (``wmr roa`` builds them side by side)."""

from wmr_symbolic.studies.roa import loop_representatives
from wmr_symbolic.studies.robustness import controller_name, loop_key, scenario_config


def _loop_of(inputs):
    """The loop ``run_closed_loop_batch`` runs ``inputs`` with, from every key of the run."""
    cfg, jit = scenario_config(inputs)
    return loop_key(cfg, controller_name(inputs), jit)


def test_one_representative_per_loop_and_every_loop_covered():
    runs = []
    for scen in ("line_disturbed", "switch_disturbed"):
        for ctrl in ("paper", "lqr", "nmpc"):
            for observer in (True, False):
                for comp in (True, False):
                    for i, mass in enumerate((0.8, 1.2)):
                        runs.append({"scenario": scen, "controller": ctrl, "observer": observer,
                                     "compensate_nominal": comp, "mass_scale": mass,
                                     "observer_gain": 5.0 + i, "heading_error0": 0.1 * i,
                                     "t_final": 2.0})
    runs.append({**runs[0], "t_final": 3.0})            # another horizon: the same batched loop
    runs.append({**runs[-1], "controller": "nmpc"})     # ... but another NMPC loop
    reps = loop_representatives(runs)
    keys = [_loop_of(r) for r in reps]
    assert len(set(keys)) == len(keys)                  # no loop is built twice
    assert set(keys) == {_loop_of(r) for r in runs}     # every loop is built
    # the observer switch, the compensation of d_nominal, the run inputs and the phases of the
    # reference (a line and a switch) share a batched loop; the controller does not (paper,
    # lqr); the NMPC has one per reference and horizon (the compensation is a run input of it)
    assert sum(k[0] != "nmpc" for k in keys) == 2
    assert sum(k[0] == "nmpc" for k in keys) == 2 + 1
    # the NMPC's key is its own compile key (the horizon in it), the batched loop's the batch's
    from wmr_symbolic.robot.batch import compile_key
    from wmr_symbolic.studies.bench_nmpc import nmpc_compile_key
    cfg, _ = scenario_config(runs[-1])
    assert _loop_of(runs[-1])[1] == nmpc_compile_key(cfg)
    assert _loop_of(runs[0])[1] == compile_key(scenario_config(runs[0])[0])
    assert reps[0] == runs[0]


def test_roa_builds_the_loops_of_the_runs_still_to_do_on_the_workers(tmp_path, build_cache,
                                                                     capsys):
    """``wmr roa``'s build step on a LocalCluster: one run per loop of the runs to do (here
    the maps of two controllers: two loops), and nothing for a table whose runs are all done
    (a resumed study); the sweep's own rows are not affected."""
    from wmr_symbolic.engines.sweep import run_sweep, shared_scheduler
    from wmr_symbolic.studies import roa
    from wmr_symbolic.studies.robustness import sweep_run_function
    settings = roa.ROASettings(n_heading=2, n_lateral=2, t_final=1.0, controllers=("paper", "lqr"))
    specs = (roa.roa_spec(settings),)
    run_fn = sweep_run_function(build_cache)
    with shared_scheduler("local", 1) as sched:
        roa._build_loops(specs, tmp_path, run_fn, sched, settings, False, "wmr roa", build_cache)
        assert capsys.readouterr().err == "wmr roa: building 2 compiled loops on the workers\n"
        res = run_sweep(specs[0], run_fn, out_dir=tmp_path / "roa_runs", scheduler=sched,
                        quiet=True, vectorized=True)
        roa._build_loops(specs, tmp_path, run_fn, sched, settings, False, "wmr roa", build_cache)
        assert capsys.readouterr().err == ""
    alone = run_fn([r.inputs for r in specs[0].runs()])
    assert [r["status"] for r in res.rows] == [r["status"] for r in alone]
    assert [r["cost"] for r in res.rows] == [r["cost"] for r in alone]
