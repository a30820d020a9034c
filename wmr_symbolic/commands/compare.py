"""``wmr compare [--scenarios NAME ...] [--config FILE ...] [--roa DIR] [--out DIR]``."""

from __future__ import annotations

import os
import sys

HELP = ("compare ADP, frozen ADP, LQR and NMPC closed-loop costs with the optimal cost J*, on "
        "built-in scenarios or your own configurations")


def add_arguments(parser):
    from wmr_symbolic.studies.compare_run import DEFAULT_SCENARIOS
    parser.add_argument("--scenarios", nargs="+", metavar="NAME", default=None,
                        help=f"built-in scenarios, each compared with every controller preset "
                             f"(default: {' '.join(DEFAULT_SCENARIOS)}; none with --config)")
    parser.add_argument("--config", metavar="FILE", action="append", default=[],
                        help="a scenario TOML file (keys: wmr_symbolic/robot/scenarios.py), "
                             "compared with exactly its configured controller; repeat it for "
                             "several scenarios in one report")
    parser.add_argument("--roa", metavar="DIR", default=None,
                        help="a folder written by `wmr roa` (its roa.json): the verdict table "
                             "shows the region-of-attraction areas it mapped")
    parser.add_argument("--out", metavar="DIR", default="reports/compare",
                        help="output folder (default: reports/compare)")
    parser.add_argument("--workers", type=int, metavar="N", default=None,
                        help="worker processes (default: the number of CPUs; the result does "
                             "not depend on it)")
    from wmr_symbolic.core.cache import add_cache_arguments
    add_cache_arguments(parser, what="the derived model, the J* solutions, the NMPC closed "
                                     "loops, the horizon study and the compiled closed loops")


def command_line(args) -> str:
    """The command line of the report headers: what determines the content, not where it was
    written (no --out, --workers, --cache)."""
    parts = ["wmr compare"]
    if args.scenarios is not None or not args.config:
        from wmr_symbolic.studies.compare_run import DEFAULT_SCENARIOS
        parts += ["--scenarios", *(args.scenarios or DEFAULT_SCENARIOS)]
    for c in args.config:
        parts += ["--config", c]
    if args.roa is not None:
        parts += ["--roa", args.roa]
    return " ".join(parts)


def run(args) -> int:
    from wmr_symbolic.core.artifacts import probe_writable
    from wmr_symbolic.core.errors import ParameterError
    from wmr_symbolic.core.progress import Progress
    from wmr_symbolic.studies.compare_report import write_compare
    from wmr_symbolic.studies.compare_run import compare_entries, progress_steps, run_compare
    from wmr_symbolic.studies.compare_settings import CompareSettings
    from wmr_symbolic.studies.roa_report import load_roa_areas
    scenarios = args.scenarios if args.scenarios is not None else (
        () if args.config else None)
    from wmr_symbolic.studies.compare_run import DEFAULT_SCENARIOS
    entries = compare_entries(scenarios=DEFAULT_SCENARIOS if scenarios is None else scenarios,
                              configs=args.config)
    roa = load_roa_areas(os.path.join(args.roa, "roa.json")) if args.roa is not None else None
    probe_writable(args.out)
    settings = CompareSettings()
    prog = Progress(progress_steps(configs=entries, settings=settings), "wmr compare",
                    enabled=not args.quiet)
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise ParameterError(f"--workers: expected an integer >= 1, found {workers}")
    from wmr_symbolic.core.cache import build_cache_from_arguments, cache_from_arguments
    cache = cache_from_arguments(args)
    result = run_compare(configs=entries, settings=settings, progress=prog, workers=workers,
                         cache=cache, build_cache=build_cache_from_arguments(args))
    files = write_compare(out_dir=args.out, result=result, command=command_line(args),
                          workers=workers, roa=roa)
    if not args.quiet:
        if cache is not None:
            reused, computed = result.cache_counts
            sys.stderr.write(f"wmr compare: {reused} results (J* solutions, NMPC runs, study) "
                             f"reused from {args.cache}, {computed} computed and stored there\n")
        sys.stderr.write(f"wmr compare: wrote {len(files)} files to {args.out}\n")
    return 0
