"""The ``wmr`` command line.

Each subcommand lives in ``wmr_symbolic/commands/<name>.py`` and exposes ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``.  Errors in user input, numerical failures
and unwritable outputs end the command with exit code 2 and a single line on stderr.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from wmr_symbolic.core.errors import NumericalFailure

#: subcommand name -> module, in the order ``wmr --help`` lists them
COMMANDS = ("derive", "simulate", "compare", "codegen", "sweep", "roa", "bench", "all")


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose usage errors are one line and exit code 2."""

    def error(self, message):  # noqa: D401 - argparse API
        self.exit(2, f"{self.prog}: error: {message}\n")


def _available():
    mods = {}
    for name in COMMANDS:
        try:
            mods[name] = importlib.import_module(f"wmr_symbolic.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"wmr_symbolic.commands.{name}":
                raise
    return mods


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="wmr", description="Symbolic design and verification toolkit for "
                     "robust ADP control of a wheeled mobile robot.")
    from wmr_symbolic import __version__
    parser.add_argument("--version", action="version", version=f"wmr_symbolic {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name, mod in _available().items():
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
        p.add_argument("--quiet", action="store_true", help="no progress output on stderr")
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except (ValueError, TypeError, NumericalFailure, OSError) as exc:
        msg = " ".join(str(exc).split()) or type(exc).__name__
        sys.stderr.write(f"wmr {args.command}: error: {msg}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write(f"wmr {args.command}: interrupted\n")
        return 130


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
