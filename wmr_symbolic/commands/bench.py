"""``wmr bench [--out DIR]``: speed figures (closed loop, baseline, NMPC, C code, sweep)."""

from __future__ import annotations

import sys

HELP = "measure speed figures and write them to reports/bench/ (run-dependent, not committed)"


def add_arguments(parser):
    parser.add_argument("--out", metavar="DIR", default="reports/bench",
                        help="output folder (default reports/bench)")


def run(args) -> int:
    from wmr_symbolic.core.artifacts import json_text, probe_writable, staged_output
    from wmr_symbolic.studies.bench import markdown, run_all
    probe_writable(args.out)
    res = run_all(quiet=args.quiet)
    with staged_output(args.out) as stage:
        stage.write_text("bench.json", json_text(_clean(res)))
        stage.write_text("bench.md", markdown(res))
    if not args.quiet:
        sys.stderr.write(f"wmr bench: wrote {args.out}/bench.md\n")
    return 0


def _clean(obj):
    """JSON-safe copy: numpy scalars to float, non-finite values to None."""
    import math
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if hasattr(obj, "item") and not isinstance(obj, (str, bytes)):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
