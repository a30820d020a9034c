"""A minimal progress reporter for long runs (stderr only, never in generated files)."""

from __future__ import annotations

import sys
import time


class Progress:
    """Report progress of ``total`` steps on stderr.

    On a terminal a single line is redrawn; otherwise a line is printed at every 10 %.
    ``enabled=False`` silences it (``--quiet`` on the CLI).
    """

    def __init__(self, total: int, label: str, *, enabled: bool = True, stream=None):
        self.total = max(int(total), 1)
        self.label = label
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr
        self.count = 0
        self._t0 = time.perf_counter()
        self._last_decile = -1
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def update(self, n: int = 1, note: str = "") -> None:
        self.count = min(self.count + n, self.total)
        if not self.enabled:
            return
        frac = self.count / self.total
        elapsed = time.perf_counter() - self._t0
        if self._tty:
            bar = "#" * int(30 * frac)
            self.stream.write(f"\r{self.label} [{bar:<30}] {self.count}/{self.total} "
                              f"{elapsed:6.1f}s {note}\x1b[K")
            if self.count == self.total:
                self.stream.write("\n")
            self.stream.flush()
        else:
            decile = int(10 * frac)
            if decile != self._last_decile:
                self._last_decile = decile
                self.stream.write(f"{self.label}: {self.count}/{self.total} ({100 * frac:.0f}%) "
                                  f"{elapsed:.1f}s {note}\n")
                self.stream.flush()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False
