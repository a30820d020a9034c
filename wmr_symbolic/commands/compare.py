"""``wmr compare [--scenarios NAME ...] [--out DIR]``."""

from __future__ import annotations

import os
import sys

HELP = "compare ADP, frozen ADP, LQR and NMPC closed-loop costs with the optimal cost J*"


def add_arguments(parser):
    from wmr_symbolic.studies.compare_run import DEFAULT_SCENARIOS
    parser.add_argument("--scenarios", nargs="+", metavar="NAME", default=list(DEFAULT_SCENARIOS),
                        help=f"built-in scenarios (default: {' '.join(DEFAULT_SCENARIOS)})")
    parser.add_argument("--out", metavar="DIR", default="reports/compare",
                        help="output folder (default: reports/compare)")
    parser.add_argument("--workers", type=int, metavar="N", default=None,
                        help="worker processes (default: the number of CPUs; the result does "
                             "not depend on it)")
    from wmr_symbolic.core.cache import add_cache_arguments
    add_cache_arguments(parser, what="the derived model, the J* solutions, the NMPC closed "
                                     "loops, the horizon study and the compiled closed loops")


def run(args) -> int:
    from wmr_symbolic.core.artifacts import probe_writable
    from wmr_symbolic.core.errors import ParameterError
    from wmr_symbolic.core.progress import Progress
    from wmr_symbolic.studies.compare_run import check_scenarios, progress_steps, run_compare
    from wmr_symbolic.studies.compare_settings import CompareSettings
    from wmr_symbolic.studies.compare_report import write_compare
    names = check_scenarios(scenarios=args.scenarios, name="--scenarios")
    probe_writable(args.out)
    settings = CompareSettings()
    prog = Progress(progress_steps(scenarios=names, settings=settings), "wmr compare",
                    enabled=not args.quiet)
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise ParameterError(f"--workers: expected an integer >= 1, found {workers}")
    from wmr_symbolic.core.cache import build_cache_from_arguments, cache_from_arguments
    cache = cache_from_arguments(args)
    result = run_compare(scenarios=names, settings=settings, progress=prog, workers=workers,
                         cache=cache, build_cache=build_cache_from_arguments(args))
    # the header names the command and what determines the content, not where it was written
    cmd = "wmr compare --scenarios " + " ".join(args.scenarios)
    files = write_compare(out_dir=args.out, result=result, command=cmd, workers=workers)
    if not args.quiet:
        if cache is not None:
            reused, computed = result.cache_counts
            sys.stderr.write(f"wmr compare: {reused} results (J* solutions, NMPC runs, study) "
                             f"reused from {args.cache}, {computed} computed and stored there\n")
        sys.stderr.write(f"wmr compare: wrote {len(files)} files to {args.out}\n")
    return 0
