"""``wmr codegen [--out DIR] [--cache DIR | --no-cache]``."""

from __future__ import annotations

HELP = ("generate verified C99 code of the controller, observer, plant and closed-loop step "
        "(generated/: wmr.c, wmr.h, wmr.json, README.md, example/)")


def add_arguments(parser):
    from wmr_symbolic.core.cache import add_cache_arguments
    parser.add_argument("--out", metavar="DIR", default="generated",
                        help="output folder (default: generated)")
    add_cache_arguments(parser, what="the rewritten controller graphs")


def run(args) -> int:
    from wmr_symbolic.core.artifacts import probe_writable
    from wmr_symbolic.core.cache import build_cache_from_arguments
    from wmr_symbolic.studies.c_folder import write_codegen
    probe_writable(args.out)
    cache = build_cache_from_arguments(args)  # the rewritten graphs are build products

    from wmr_symbolic.core.progress import Progress
    say = Progress(None, "wmr codegen", enabled=not args.quiet)   # one line per message
    manifest = write_codegen(out_dir=args.out, progress=say, cache=cache)
    files = sorted(manifest["files"].values())
    say.update(0, f"wrote {', '.join(files)} to {args.out}")
    return 0
