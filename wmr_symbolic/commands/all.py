"""``wmr all``: the main job — derivations, every scenario, comparison, C code, default sweep,
region-of-attraction maps and the Monte Carlo study."""

from __future__ import annotations

import argparse
import importlib
import sys
import time

HELP = ("run everything: derive, simulate all scenarios, compare, codegen, default sweep, "
        "region-of-attraction maps and Monte Carlo study")

#: (step, subcommand, arguments): each step is the named subcommand with these arguments
STEPS = (
    ("derive", "derive", ["--out", "derivations"]),
    ("simulate", None, None),
    ("codegen", "codegen", ["--out", "generated"]),
    # the Cortex-M4F table needs arm-none-eabi-gcc and qemu-system-arm: without them the step
    # writes the float C without it and says so (_argv)
    ("codegen-float", "codegen", ["--precision", "single", "--cortex-m4f",
                                  "--out", "generated/float"]),
    ("sweep", "sweep", ["--out", "reports/sweep"]),
    ("roa", "roa", ["--out", "reports/roa"]),
    # after roa: its verdict table shows the region-of-attraction areas roa mapped
    ("compare", "compare", ["--out", "reports/compare", "--roa", "reports/roa"]),
)

#: the subcommands that get ``wmr all``'s ``--cache DIR`` / ``--no-cache``
CACHED = ("derive", "compare", "codegen", "sweep", "roa")


def add_arguments(parser):
    from wmr_symbolic.core.cache import add_cache_arguments
    parser.add_argument("--reports", metavar="DIR", default="reports",
                        help="folder of the closed-loop reports (default reports)")
    add_cache_arguments(parser, what="the derived model and documents, the compiled closed "
                                     "loops (also "
                                     "those of the sweep workers), the rewritten controller "
                                     "graphs of wmr codegen and the "
                                     "results of wmr compare that do not depend on the "
                                     "controllers' gains")


def _sub_args(command, argv, quiet):
    mod = importlib.import_module(f"wmr_symbolic.commands.{command}")
    p = argparse.ArgumentParser(prog=f"wmr {command}")
    p.add_argument("--quiet", action="store_true")
    mod.add_arguments(p)
    return mod, p.parse_args(argv + (["--quiet"] if quiet else []))


def _argv(step: str, argv: list) -> list:
    """The arguments of a step on this machine: the float C's Cortex-M4F table (sizes, stack,
    emulated instruction counts) only where the cross toolchain and the emulator are installed;
    without them the step says so on stderr (quiet or not) and writes the float C without it."""
    if step != "codegen-float" or "--cortex-m4f" not in argv:
        return argv
    from wmr_symbolic.studies.c_target import missing_tools
    missing = missing_tools()
    if not missing:
        return argv
    sys.stderr.write(f"wmr all: {', '.join(missing)} not found: generated/float/README.md is "
                     "written without the Cortex-M4F table (install gcc-arm-none-eabi, "
                     "libnewlib-arm-none-eabi and qemu-system-arm for it)\n")
    return [a for a in argv if a != "--cortex-m4f"]


def run(args) -> int:
    from wmr_symbolic.core.artifacts import probe_writable
    from wmr_symbolic.studies.simulate import write_simulation_reports
    for d in ("derivations", args.reports, "generated"):
        probe_writable(d)
    cache_args = ["--no-cache"] if args.no_cache else ["--cache", args.cache]
    from wmr_symbolic.core.cache import build_cache_from_arguments
    build_cache = build_cache_from_arguments(args)  # the simulate step loads the model first
    start = time.perf_counter()
    for step, command, argv in STEPS:
        t0 = time.perf_counter()
        if not args.quiet:
            sys.stderr.write(f"wmr all: step {step}\n")
        if command is None:
            write_simulation_reports(out_dir=args.reports, quiet=args.quiet,
                                     build_cache=build_cache)
        else:
            argv = _argv(step, argv)
            mod, sub = _sub_args(command, argv + (cache_args if command in CACHED else []),
                                 args.quiet)
            sub.build_cache = getattr(args, "build_cache", None)  # $WMR_BUILD_CACHE, read once
            rc = mod.run(sub)
            if rc:
                sys.stderr.write(f"wmr all: step {step} failed with exit code {rc}\n")
                return rc
        if not args.quiet:
            sys.stderr.write(f"wmr all: step {step} took {time.perf_counter() - t0:.1f} s\n")
    if not args.quiet:
        sys.stderr.write(f"wmr all: done in {time.perf_counter() - start:.1f} s\n")
    return 0
