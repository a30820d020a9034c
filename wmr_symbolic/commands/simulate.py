"""``wmr simulate --scenario NAME [--config FILE] [--out DIR]``.

Exit code 0 when the run reached its final time (outcome ``ok`` or ``not_converged``), 1 when
it stopped at a numerical failure (its finite part written), 2 for bad input (nothing written).
"""

from __future__ import annotations

import sys

HELP = "run one closed-loop scenario (ADP + observer) and write its figures and metrics"


def add_arguments(parser):
    from wmr_symbolic.studies.simulate import BUILTIN, PRESETS
    parser.add_argument("--scenario", metavar="NAME", help="built-in scenario: " + ", ".join(BUILTIN)
                        + " (default line_nominal; with --config: the base unless the file sets 'base')")
    parser.add_argument("--config", metavar="FILE", help="TOML scenario file (see "
                        "wmr_symbolic/robot/scenarios.py for the keys)")
    parser.add_argument("--preset", metavar="NAME", default=None,
                        help="controller preset: " + "; ".join(f"{k}: {v[0]}" for k, v in
                                                           PRESETS.items())
                        + " (default: the config file's 'preset', else paper)")
    parser.add_argument("--out", metavar="DIR", default="reports/simulate",
                        help="output folder; files go to DIR/<scenario name>/ (default reports/simulate)")
    parser.add_argument("--no-jit", action="store_true", help="use CasADi's virtual machine "
                        "instead of compiling the step with the C compiler")


def run(args) -> int:
    from wmr_symbolic.core.artifacts import probe_writable, staged_output
    from wmr_symbolic.core.progress import Progress
    from wmr_symbolic.studies.simulate import load_config, run_config, write_scenario
    cfg = load_config(config=args.config, scenario=args.scenario, preset=args.preset)
    probe_writable(args.out)
    if not args.quiet:
        sys.stderr.write(f"wmr simulate: building {cfg.name} (model derivation and JIT compilation)\n")
    bar = Progress(cfg.steps, f"simulate {cfg.name}", enabled=not args.quiet)
    result = run_config(cfg, jit=not args.no_jit,
                        progress=bar,
                        build_cache=getattr(args, "build_cache", None))  # $WMR_BUILD_CACHE
    with staged_output(args.out) as stage:
        write_scenario(stage, result, prefix=f"{cfg.name}/", command="wmr simulate", cfg=cfg)
    m = result.metrics
    if not args.quiet:
        if result.status == "ok":
            tc = m["convergence_time"]
            reached = ("did not settle" if tc is None else f"convergence time {tc:g} s")
            reached += (f", final error {m['final_error']:.3g} m, running cost "
                        f"{m['running_cost']:.6g}")
        else:
            reached = f"stopped at t = {m['t_end']:g} s (the files hold its finite part)"
        sys.stderr.write(f"wmr simulate: {cfg.name}: outcome {m['outcome']}, {reached}, "
                         f"{m['realtime_factor']:.0f}x real time -> {args.out}/{cfg.name}/\n")
    if result.status != "ok":
        sys.stderr.write(f"wmr simulate: run stopped: {m['failure']}\n")
        return 1
    return 0
