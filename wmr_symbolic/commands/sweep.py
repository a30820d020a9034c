"""``wmr sweep [--spec FILE] [--config FILE ...] [--scheduler ADDRESS|local|serial] [--workers N] [--out DIR]``.

Runs (or resumes) a robustness / tuning sweep of the WMR closed loop
(:func:`wmr_symbolic.studies.robustness.write_sweep_reports`) on Dask and writes, into the output
folder, ``runs.csv`` / ``runs.json`` (one row per run), ``sweep.md`` with PNG plots (success rate,
distributions of convergence time and cost ratio, worst cases, success rate vs every swept
parameter) and ``failure_regions.md`` / ``failure_map.png`` (parameter ranges of the failed
runs, scatter plots of the most decisive parameter pairs).  Rerunning with the same ``--out``
skips finished runs.  A bad specification fails before anything is written.  ``--scheduler
tcp://host:port`` sends the batches to an existing Dask cluster (workers need wmr_symbolic and a C
compiler); the tables do not depend on where they were computed.  ``--config FILE``
(repeatable) makes the user's scenario files the sweep's base scenarios instead of the spec's
built-in ones, each with its controller exactly as configured (``configs.json`` records them).
"""

from __future__ import annotations

HELP = "robustness/tuning sweep of the closed loop on Dask (default: the packaged small sweep)"


def add_dask_arguments(parser):
    """``--cache``/``--no-cache``, ``--scheduler`` and ``--workers`` of ``wmr sweep`` and ``wmr roa``."""
    from wmr_symbolic.core.cache import add_cache_arguments
    add_cache_arguments(parser, what="the workers' compiled closed loops and the derived model")
    parser.add_argument("--scheduler", metavar="ADDRESS", default="local",
                        help="'local' (start a LocalCluster, default), 'serial' (this process) "
                             "or the address of a running Dask scheduler, e.g. tcp://host:8786")
    parser.add_argument("--workers", metavar="N", type=int, default=None,
                        help="workers of the LocalCluster (default: number of cores)")


def add_config_argument(parser, *, what: str):
    """``--config FILE`` (repeatable) of ``wmr sweep`` and ``wmr roa``."""
    parser.add_argument("--config", metavar="FILE", action="append", default=None,
                        help=f"scenario TOML file (repeatable): {what}")


def add_arguments(parser):
    add_dask_arguments(parser)
    add_config_argument(parser, what="a base scenario of the sweep (as wmr simulate --config "
                                     "takes it; its controller exactly as configured), instead "
                                     "of the spec's scenario values")
    parser.add_argument("--spec", metavar="FILE", default=None,
                        help="TOML sweep specification (default: the packaged "
                             "wmr_symbolic/data/sweep_default.toml)")
    parser.add_argument("--out", metavar="DIR", default="reports/sweep",
                        help="output folder (default reports/sweep); reusing it resumes")


def run(args) -> int:
    from wmr_symbolic.core.cache import build_cache_from_arguments
    from wmr_symbolic.studies.robustness import write_sweep_reports
    write_sweep_reports(out_dir=args.out, spec_path=args.spec, scheduler=args.scheduler,
                        workers=args.workers, quiet=args.quiet,
                        build_cache=build_cache_from_arguments(args), configs=args.config)
    return 0
