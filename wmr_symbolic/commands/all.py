"""``wmr all``: the main job — derivations, every scenario, comparison, C code, default sweep,
region-of-attraction maps and the Monte Carlo study."""

from __future__ import annotations

import argparse
import importlib
import sys

HELP = ("run everything: derive, simulate all scenarios, compare, codegen, default sweep, "
        "region-of-attraction maps and Monte Carlo study")

#: (step, subcommand, arguments): each step is the named subcommand with these arguments
STEPS = (
    ("derive", "derive", ["--out", "derivations"]),
    ("simulate", None, None),
    ("compare", "compare", ["--out", "reports/compare"]),
    ("codegen", "codegen", ["--out", "generated"]),
    ("sweep", "sweep", ["--out", "reports/sweep"]),
    ("roa", "roa", ["--out", "reports/roa"]),
)


def add_arguments(parser):
    parser.add_argument("--reports", metavar="DIR", default="reports",
                        help="folder of the closed-loop reports (default reports)")


def _sub_args(command, argv, quiet):
    mod = importlib.import_module(f"wmr_symbolic.commands.{command}")
    p = argparse.ArgumentParser(prog=f"wmr {command}")
    p.add_argument("--quiet", action="store_true")
    mod.add_arguments(p)
    return mod, p.parse_args(argv + (["--quiet"] if quiet else []))


def run(args) -> int:
    from wmr_symbolic.core.artifacts import probe_writable
    from wmr_symbolic.studies.simulate import write_simulation_reports
    for d in ("derivations", args.reports, "generated"):
        probe_writable(d)
    for step, command, argv in STEPS:
        if not args.quiet:
            sys.stderr.write(f"wmr all: step {step}\n")
        if command is None:
            write_simulation_reports(out_dir=args.reports, quiet=args.quiet)
            continue
        mod, sub = _sub_args(command, argv, args.quiet)
        rc = mod.run(sub)
        if rc:
            sys.stderr.write(f"wmr all: step {step} failed with exit code {rc}\n")
            return rc
    if not args.quiet:
        sys.stderr.write("wmr all: done\n")
    return 0
