"""``python -m wmr_symbolic`` is the same as the ``wmr`` console script."""

from wmr_symbolic.cli import main

raise SystemExit(main())
