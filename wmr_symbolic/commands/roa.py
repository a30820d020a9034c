"""``wmr roa [--config FILE ...] [--scheduler ADDRESS|local|serial] [--workers N] [--out DIR] [--mc-samples N] [--ablation-samples N] [--rerun RUN_ID]``.

Region-of-attraction maps of every controller over the initial heading error and lateral offset,
a paired Monte Carlo study over disturbances, model errors and the observer gain (every sample
with every controller) and an ablation of the observer and the nominal compensation
(:func:`wmr_symbolic.studies.roa.write_roa_reports`), on Dask; writes ``roa.md`` / ``roa.json``
/ ``roa_maps.png``, ``montecarlo.md`` / ``montecarlo_sensitivity.png``, ``paired.md`` /
``paired.json`` / ``paired_cost_ecdf.png`` and the run tables (``roa_runs/``,
``montecarlo_runs/``, ``ablation_scenario_runs/``, ``ablation_runs/``) into the output folder.
``--mc-samples N`` and ``--ablation-samples N`` set the sizes of the two designs.
``--config FILE`` (repeatable) runs the same study on the user's scenario files instead, each
with its controller exactly as configured, beside its robot's LQR and NMPC (one map per file
plus LQR and NMPC once per distinct robot/reference; the paired runs and the ablation per
file).  Reusing ``--out`` skips finished runs.  ``--rerun RUN_ID`` instead reruns one run of
that folder (with the same ``--config`` files; not an NMPC run) with its full trajectory and
writes its plots into ``DIR/rerun/RUN_ID/``.
"""

from __future__ import annotations

HELP = ("region-of-attraction maps per controller (or per --config scenario), a paired Monte "
        "Carlo study of every controller (Sobol, Wilson and bootstrap CIs) and an ablation")


def add_arguments(parser):
    from wmr_symbolic.commands.sweep import add_config_argument, add_dask_arguments
    add_dask_arguments(parser)
    add_config_argument(parser, what="map and Monte Carlo study of this scenario (as wmr "
                                     "simulate --config takes it) with its own controller, "
                                     "instead of the built-in study")
    parser.add_argument("--out", metavar="DIR", default="reports/roa",
                        help="output folder (default reports/roa); reusing it resumes")
    parser.add_argument("--mc-samples", metavar="N", type=int, default=None,
                        help="samples of the paired Monte Carlo study, each run with every "
                             "controller (default: ROASettings.mc_samples)")
    parser.add_argument("--ablation-samples", metavar="N", type=int, default=None,
                        help="samples of the ablation on the Monte Carlo design (default: "
                             "ROASettings.ablation_samples)")
    parser.add_argument("--rerun", metavar="RUN_ID", default=None,
                        help="rerun one run of --out (its run_id in the tables) and write its "
                             "trajectory plots into DIR/rerun/RUN_ID/")


def run(args) -> int:
    from wmr_symbolic.studies.roa import ROASettings, rerun_report, write_roa_reports
    from wmr_symbolic.studies.robustness import load_user_scenarios
    users = load_user_scenarios(args.config) if args.config else ()
    if args.rerun is not None:
        rerun_report(out_dir=args.out, run_id=args.rerun, quiet=args.quiet, configs=users)
        return 0
    from wmr_symbolic.core.cache import build_cache_from_arguments, cache_from_arguments
    sizes = {k: v for k, v in (("mc_samples", args.mc_samples),
                               ("ablation_samples", args.ablation_samples)) if v is not None}
    write_roa_reports(out_dir=args.out, settings=ROASettings(configs=users, **sizes),
                      scheduler=args.scheduler, workers=args.workers, quiet=args.quiet,
                      # the --cache result cache (its build cache the same as before) also
                      # keeps the J* solves of the paired report
                      build_cache=cache_from_arguments(args) or build_cache_from_arguments(args))
    return 0
