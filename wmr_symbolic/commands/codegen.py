"""``wmr codegen [--out DIR]``."""

from __future__ import annotations

import sys

HELP = ("generate verified C99 code of the controller, observer, plant and closed-loop step "
        "(generated/: wmr.c, wmr.h, wmr.json, README.md, example/)")


def add_arguments(parser):
    parser.add_argument("--out", metavar="DIR", default="generated",
                        help="output folder (default: generated)")


def run(args) -> int:
    from wmr_symbolic.core.artifacts import probe_writable
    from wmr_symbolic.studies.c_folder import write_codegen
    probe_writable(args.out)

    def say(msg):
        if not args.quiet:
            sys.stderr.write(f"wmr codegen: {msg}\n")

    manifest = write_codegen(out_dir=args.out, progress=say)
    files = sorted(manifest["files"].values())
    say(f"wrote {', '.join(files)} to {args.out}")
    return 0
