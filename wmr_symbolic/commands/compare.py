"""``wmr compare [--scenarios NAME ...] [--out DIR]``."""

from __future__ import annotations

import sys

HELP = "compare ADP, frozen ADP, LQR and NMPC closed-loop costs with the optimal cost J*"


def add_arguments(parser):
    from wmr_symbolic.studies.compare import DEFAULT_SCENARIOS
    parser.add_argument("--scenarios", nargs="+", metavar="NAME", default=list(DEFAULT_SCENARIOS),
                        help=f"built-in scenarios (default: {' '.join(DEFAULT_SCENARIOS)})")
    parser.add_argument("--out", metavar="DIR", default="reports/compare",
                        help="output folder (default: reports/compare)")


def run(args) -> int:
    from wmr_symbolic.core.artifacts import probe_writable
    from wmr_symbolic.core.errors import ConfigError
    from wmr_symbolic.core.progress import Progress
    from wmr_symbolic.robot.scenarios import BUILTIN
    from wmr_symbolic.studies.compare import (
        CompareSettings,
        _progress_steps,
        run_compare,
        write_compare,
    )
    bad = [n for n in args.scenarios if n not in BUILTIN]
    if bad:
        raise ConfigError(f"--scenarios: expected names among {', '.join(BUILTIN)}, found "
                          f"{', '.join(map(repr, bad))}")
    probe_writable(args.out)
    settings = CompareSettings()
    total = 0
    for n in args.scenarios:
        cfg = BUILTIN[n]
        dist = cfg.disturbance.active or bool(cfg.plant_scale)
        npos = 1 + len([p for p in settings.extra_poses if tuple(p) != tuple(cfg.pose0)])
        total += _progress_steps(settings, npos, True, dist)
    prog = Progress(total, "wmr compare", enabled=not args.quiet)
    report, arrays = run_compare(scenarios=args.scenarios, settings=settings, progress=prog)
    # the header names the command and what determines the content, not where it was written
    cmd = "wmr compare --scenarios " + " ".join(args.scenarios)
    files = write_compare(out_dir=args.out, report=report, arrays=arrays, command=cmd)
    if not args.quiet:
        sys.stderr.write(f"wmr compare: wrote {len(files)} files to {args.out}\n")
    return 0
