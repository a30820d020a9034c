"""``wmr codegen [--config FILE] [--preset NAME] [--precision double|single] [--cortex-m4f]
[--workers N] [--out DIR] [--cache DIR | --no-cache]``."""

from __future__ import annotations

import argparse
import sys

HELP = ("generate C99 code of the controller, observer, plant and closed-loop step, checked "
        "before writing: compiled with -std=c99 -pedantic -Wall -Wextra -Werror and compared "
        "with the in-memory CasADi functions on random inputs (exit 1 and nothing written if "
        "the check fails) (generated/: wmr.c, wmr.h, wmr.json, wmr_guard.c, wmr_guard.h, "
        "README.md, example/)")


class _Once(argparse.Action):
    """An option that may be given once (a second one is a usage error, not a silent override)."""

    def __call__(self, parser, namespace, values, option_string=None):
        if getattr(namespace, self.dest, None) is not None:
            parser.error(f"{option_string}: expected one file, found a second one {values!r}")
        setattr(namespace, self.dest, values)


def add_arguments(parser):
    from wmr_symbolic.core.cache import add_cache_arguments
    from wmr_symbolic.studies.simulate import PRESETS
    parser.add_argument("--config", metavar="FILE", action=_Once, default=None,
                        help="TOML scenario file, as wmr simulate --config takes: the exported "
                        "controller, plant and examples are exactly that configuration (its "
                        "gains, extrapolation, observer, parameters, reference and "
                        "disturbance), with no further variant (default: line_nominal's paper "
                        "controller and its learned preset as the variant wmr_learned_)")
    parser.add_argument("--preset", metavar="NAME", default=None,
                        help="controller preset: " + "; ".join(f"{k}: {v[0]}" for k, v in
                                                           PRESETS.items())
                        + " (default: the config file's 'preset', else paper); exports that "
                        "one configuration")
    parser.add_argument("--precision", choices=("double", "single"), default="double",
                        help="double (default): the folder above; single: float C for FPUs "
                        "without double precision (Cortex-M4F): wmr.c, wmr.h, wmr.json, "
                        "wmr_guard.c, wmr_guard.h with float math functions and literals and "
                        "32-bit casadi_int, example/control_loop.c and a README.md with the "
                        "float-against-double errors and the closed loop in float (wmr all "
                        "writes it to generated/float)")
    parser.add_argument("--cortex-m4f", action="store_true",
                        help="with --precision single: also cross-compile for a Cortex-M4F "
                        "(arm-none-eabi-gcc) and run on qemu-system-arm, and write the code "
                        "size, stack and instructions per call into the README (without it the "
                        "README says how to measure them; needs the Debian packages "
                        "gcc-arm-none-eabi, libnewlib-arm-none-eabi, qemu-system-arm)")
    parser.add_argument("--workers", type=int, metavar="N", default=None,
                        help="with --precision single: processes for the README's checks "
                        "(the float-against-double errors, the Cortex-M4F report and the "
                        "closed loops of every scenario and preset; default: the number of "
                        "CPUs; the files do not depend on it)")
    parser.add_argument("--out", metavar="DIR", default="generated",
                        help="output folder (default: generated)")
    add_cache_arguments(parser, what="the rewritten controller graphs")


def run(args) -> int:
    from wmr_symbolic.core.artifacts import probe_writable
    from wmr_symbolic.core.cache import build_cache_from_arguments
    from wmr_symbolic.core.progress import Progress
    from wmr_symbolic.studies.simulate import load_config
    from wmr_symbolic.studies.c_check import CodegenCheckFailure
    from wmr_symbolic.studies.c_folder import write_codegen
    if args.cortex_m4f and args.precision != "single":
        sys.stderr.write("wmr codegen: --cortex-m4f: expected --precision single, found "
                         f"--precision {args.precision}\n")
        return 2
    if args.workers is not None and args.precision != "single":
        sys.stderr.write("wmr codegen: --workers: expected --precision single, found "
                         f"--precision {args.precision}\n")
        return 2
    if args.workers is not None and args.workers < 1:
        sys.stderr.write(f"wmr codegen: --workers: expected an integer >= 1, found "
                         f"{args.workers}\n")
        return 2
    if args.cortex_m4f:
        from wmr_symbolic.studies.c_target import missing_tools
        if missing_tools():
            sys.stderr.write(f"wmr codegen: --cortex-m4f: expected {', '.join(missing_tools())} "
                             f"on PATH (Debian packages gcc-arm-none-eabi, "
                             f"libnewlib-arm-none-eabi, qemu-system-arm), found them missing; "
                             f"nothing written\n")
            return 2
    configured = args.config is not None or args.preset is not None
    cfg = load_config(config=args.config, preset=args.preset) if configured else None
    probe_writable(args.out)
    cache = build_cache_from_arguments(args)  # the rewritten graphs are build products

    say = Progress(None, "wmr codegen", enabled=not args.quiet)   # one line per message
    if args.precision == "single":
        import os

        from wmr_symbolic.studies.c_float import write_codegen_single
        workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
        manifest = write_codegen_single(out_dir=args.out, config=cfg, progress=say, cache=cache,
                                        variants={} if configured else None,
                                        cortex_m4f=args.cortex_m4f, workers=workers)
        say.update(0, f"wrote {', '.join(sorted(manifest['files'].values()))}, "
                      f"example/control_loop.c, README.md (single precision) to {args.out}")
        return 0
    try:
        # a configuration is exported exactly as configured, without the learned variant
        manifest = write_codegen(out_dir=args.out, config=cfg, progress=say, cache=cache,
                                 variants={} if configured else None)
    except CodegenCheckFailure as exc:
        sys.stderr.write(f"wmr codegen: check failed: {exc.function}"
                         + ("" if exc.output is None else f" output {exc.output}")
                         + f": {exc.detail}; nothing written to {args.out}\n")
        return 1
    files = sorted(manifest["files"].values())
    checked = manifest["check"]["settings"]
    say.update(0, f"checked {len(manifest['check']['functions'])} functions on "
                  f"{checked['n_samples']} random inputs each (relative error <= "
                  f"{checked['rtol']:g}); wrote {', '.join(files)} to {args.out}")
    return 0
