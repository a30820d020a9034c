"""``wmr roa [--config FILE ...] [--scheduler ADDRESS|local|serial] [--workers N] [--out DIR] [--rerun RUN_ID]``.

Region-of-attraction maps of every controller over the initial heading error and lateral offset,
and a Monte Carlo study over disturbances, model errors and the observer gain
(:func:`wmr_symbolic.studies.roa.write_roa_reports`), on Dask; writes ``roa.md`` / ``roa.json``
/ ``roa_maps.png``, ``montecarlo.md`` / ``montecarlo_sensitivity.png`` and the run tables
``roa_runs/``, ``montecarlo_runs/`` into the output folder.  ``--config FILE`` (repeatable) maps
the user's scenario files instead, each with its controller exactly as configured, plus LQR once
per distinct robot/reference.  Reusing ``--out`` skips finished runs.  ``--rerun RUN_ID`` instead
reruns one run of that folder (with the same ``--config`` files) with its full trajectory and
writes its plots into ``DIR/rerun/RUN_ID/``.
"""

from __future__ import annotations

HELP = ("region-of-attraction maps per controller (or per --config scenario) and a Monte Carlo "
        "study (Sobol, Wilson CIs)")


def add_arguments(parser):
    from wmr_symbolic.commands.sweep import add_config_argument, add_dask_arguments
    add_dask_arguments(parser)
    add_config_argument(parser, what="map and Monte Carlo study of this scenario (as wmr "
                                     "simulate --config takes it) with its own controller, "
                                     "instead of the built-in study")
    parser.add_argument("--out", metavar="DIR", default="reports/roa",
                        help="output folder (default reports/roa); reusing it resumes")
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
    from wmr_symbolic.core.cache import build_cache_from_arguments
    write_roa_reports(out_dir=args.out, settings=ROASettings(configs=users),
                      scheduler=args.scheduler, workers=args.workers, quiet=args.quiet,
                      build_cache=build_cache_from_arguments(args))
    return 0
