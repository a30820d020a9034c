"""Subcommands of the ``wmr`` CLI, one module each (see :mod:`wmr_symbolic.cli`)."""
