"""``wmr derive [--params FILE] [--out DIR]``."""

from __future__ import annotations

import sys

HELP = "derive the model symbolically and write derivations/ (Markdown + model.json)"


def add_arguments(parser):
    parser.add_argument("--params", metavar="FILE", help="TOML file with robot parameters "
                        "(keys as in WMRParams; defaults: Table 1, lam = 1, L = a)")
    parser.add_argument("--out", metavar="DIR", default="derivations", help="output folder "
                        "(default: derivations)")


def run(args) -> int:
    from wmr_symbolic.core.artifacts import probe_writable
    from wmr_symbolic.studies.derive import load_params, write_derivations
    params = load_params(args.params)
    probe_writable(args.out)
    if not args.quiet:
        sys.stderr.write("wmr derive: deriving the model (sympy, ~10 s) ...\n")
    files = write_derivations(out_dir=args.out, params=params)
    if not args.quiet:
        sys.stderr.write(f"wmr derive: wrote {', '.join(files)} to {args.out}\n")
    return 0
