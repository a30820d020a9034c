"""The ``wmr`` command line.

Each subcommand lives in ``wmr_symbolic/commands/<name>.py`` and exposes ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``.  The toolkit's own errors
(:class:`~wmr_symbolic.core.errors.WMRError`: bad input, an unwritable output folder, a
numerical failure, a failing compiler) end the command with exit code 2 and a single line on
stderr.  Any other exception is a bug: its traceback is shown and the exit code is 1.

:func:`main` is the ``wmr`` entry point and the one place that sets the numerical kernels of
the process (:func:`~wmr_symbolic.core.process.pin_kernels`, before NumPy loads).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import traceback

from wmr_symbolic.core.cache import build_cache_from_environment
from wmr_symbolic.core.errors import WMRError
from wmr_symbolic.core.process import pin_kernels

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
    """Run ``wmr`` with ``argv`` (default ``sys.argv[1:]``); returns the exit code.

    0 on success; 2 for a usage error or one of the toolkit's own errors
    (:class:`~wmr_symbolic.core.errors.WMRError`), reported on one line; 1 for any other
    exception (a bug), with its traceback; 130 when interrupted.
    """
    pin_kernels()  # before the subcommands import NumPy (a no-op once it is loaded)
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        # the one place that reads $WMR_BUILD_CACHE; the commands pass the object down
        args.build_cache = build_cache_from_environment(os.environ)
        return int(args._run(args) or 0)
    except WMRError as exc:
        msg = " ".join(str(exc).split()) or type(exc).__name__
        sys.stderr.write(f"wmr {args.command}: error: {msg}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write(f"wmr {args.command}: interrupted\n")
        return 130
    except Exception:  # noqa: BLE001 - not an error of the input: a bug, shown in full
        traceback.print_exc(file=sys.stderr)
        sys.stderr.write(f"wmr {args.command}: internal error (a bug of wmr_symbolic, not of "
                         f"the input); the traceback is above\n")
        return 1


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
