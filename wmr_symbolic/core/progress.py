"""Progress reporting (stderr only, never in generated files).

What ``progress`` means
-----------------------
A ``progress`` argument anywhere in the package is a *reporter* or ``None``.  A reporter is any
object with the method ``update(n=1, note="")`` (the :class:`Reporter` protocol): the code that
does the work calls it with the number of steps it has just finished (``0`` for a message that
finishes none) and a short note saying what was done.  ``None`` is silence.  Whoever creates
the reporter knows the total and how to show it: :class:`Progress` draws a bar on stderr (or a
line per message when it has no total); :class:`Prefixed` puts a name before each note;
:class:`QueueReporter` sends the updates of a worker process to its parent, where
:func:`forward` passes them on.
"""

from __future__ import annotations

import queue as queue_mod
import sys
import time
from typing import Protocol, runtime_checkable

from wmr_symbolic.core.errors import WMRTypeError

__all__ = ["Reporter", "Progress", "Prefixed", "QueueReporter", "report", "check_progress",
           "forward"]


@runtime_checkable
class Reporter(Protocol):
    """What a ``progress`` argument is: ``update(n, note)`` after ``n`` steps (0: a message)."""

    def update(self, n: int = 1, note: str = "") -> None:
        """``n`` more steps are done; ``note`` says what."""


def check_progress(progress, name: str = "progress"):
    """``progress`` itself if it is None or a :class:`Reporter`.

    Raises
    ------
    WMRTypeError
        Anything else (e.g. a bool or a bare function).
    """
    if progress is not None and not isinstance(progress, Reporter):
        raise WMRTypeError(f"{name}: expected a reporter with update(n, note) or None, found "
                           f"{type(progress).__name__}")
    return progress


def report(progress, n: int = 1, note: str = "") -> None:
    """``progress.update(n, note)`` unless ``progress`` is None."""
    if progress is not None:
        progress.update(n, note)


class Progress:
    """The stderr reporter of the commands.

    With a ``total``, on a terminal a single line is redrawn; otherwise a line is printed at
    every 10 %.  Without one (``total=None``) every update prints ``label: note`` on a line
    of its own (status messages).  ``enabled=False`` silences it (``--quiet`` on the CLI).

    Parameters
    ----------
    total : int or None
        Steps of the whole run.
    label : str
        Printed before each line.
    enabled : bool
    stream : file-like, optional
        Default ``sys.stderr``.
    """

    def __init__(self, total: int | None, label: str, *, enabled: bool = True, stream=None):
        self.total = None if total is None else max(int(total), 1)
        self.label = label
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr
        self.count = 0
        self._t0 = time.perf_counter()
        self._last_decile = -1
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def update(self, n: int = 1, note: str = "") -> None:
        """``n`` more steps are done (see the module docstring)."""
        if self.total is None:
            self.count += n
            if self.enabled:
                self.stream.write(f"{self.label}: {note}\n")
                self.stream.flush()
            return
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


class Prefixed:
    """A reporter that passes each update to ``progress`` with ``"<prefix>: "`` before the note.

    Parameters
    ----------
    progress : Reporter or None
        Where the updates go (None: nowhere).
    prefix : str
    """

    def __init__(self, progress, prefix: str):
        self.progress = check_progress(progress)
        self.prefix = prefix

    def update(self, n: int = 1, note: str = "") -> None:
        """Pass ``(n, "<prefix>: <note>")`` on."""
        report(self.progress, n, f"{self.prefix}: {note}")


class QueueReporter:
    """A reporter for a worker process: puts ``(n, note)`` on ``queue``.

    Give it to a task as an argument (a ``multiprocessing.Manager().Queue()`` can be pickled
    with it); the parent passes the updates on with :func:`forward`.
    """

    def __init__(self, queue):
        self.queue = queue

    def update(self, n: int = 1, note: str = "") -> None:
        """Put ``(n, note)`` on the queue."""
        self.queue.put((n, note))


def forward(queue, progress, *, timeout: float | None = None) -> None:
    """Pass the updates waiting on ``queue`` (from :class:`QueueReporter`) to ``progress``.

    Parameters
    ----------
    queue : queue-like
    progress : Reporter or None
    timeout : float, optional
        Wait up to this long [s] for a first update; None: take only what is there.
    """
    block = timeout is not None
    while True:
        try:
            n, note = queue.get(timeout=timeout) if block else queue.get_nowait()
        except queue_mod.Empty:
            return
        block = False
        report(progress, n, note)
