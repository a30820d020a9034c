"""``wmr derive [--params FILE] [--out DIR]``."""

from __future__ import annotations

import sys

HELP = "derive the model symbolically and write derivations/ (Markdown + model.json)"


def add_arguments(parser):
    parser.add_argument("--params", metavar="FILE", help="TOML file with robot parameters "
                        "(keys as in WMRParams; defaults: Table 1, lam = 1, L = a)")
    parser.add_argument("--out", metavar="DIR", default="derivations", help="output folder "
                        "(default: derivations)")
    from wmr_symbolic.core.cache import add_cache_arguments
    add_cache_arguments(parser, what="the derived documents")


def run(args) -> int:
    from wmr_symbolic.core.artifacts import probe_writable
    from wmr_symbolic.core.cache import cache_from_arguments
    from wmr_symbolic.studies.derive import load_params, write_derivations
    params = load_params(args.params)
    probe_writable(args.out)
    cache = cache_from_arguments(args)
    if not args.quiet:
        sys.stderr.write("wmr derive: deriving the model (sympy; reused from the cache when the "
                         "parameters and the code are unchanged) ...\n")
    files = write_derivations(out_dir=args.out, params=params, cache=cache)
    if not args.quiet:
        sys.stderr.write(f"wmr derive: wrote {', '.join(files)} to {args.out}\n")
    return 0
