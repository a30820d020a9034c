"""Forked worker processes (POSIX): a pool whose tasks report progress, and independent calls.

The workers are forked, so they inherit what the caller has built (e.g. the derived model).
Nothing here keeps state at module level: a task that reports progress gets the pool's
:attr:`ForkedPool.reporter` as an argument.
"""

from __future__ import annotations

from wmr_symbolic.core.progress import QueueReporter, check_progress, forward, report

__all__ = ["ForkedPool", "in_forked_processes"]


class ForkedPool:
    """A pool of forked processes whose tasks report progress to the parent.

    Use as a context manager::

        with ForkedPool(workers=2, progress=bar) as pool:
            future = pool.submit(task, args, pool.reporter)
            while not future.done():
                pool.forward(timeout=0.2)      # the workers' updates, to ``bar``

    Parameters
    ----------
    workers : int
        Processes at most.
    progress : wmr_symbolic.core.progress.Reporter, optional
        Where :meth:`forward` passes the updates of the tasks.
    """

    def __init__(self, *, workers: int, progress=None):
        self.workers = int(workers)
        self.progress = check_progress(progress)
        self._pool = self._manager = self._queue = None

    def __enter__(self):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor
        self._ctx = mp.get_context("fork")
        self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=self._ctx)
        return self

    @property
    def reporter(self) -> QueueReporter:
        """A picklable reporter to give a task (its updates reach :meth:`forward`)."""
        if self._queue is None:
            self._manager = self._ctx.Manager()
            self._queue = self._manager.Queue()
        return QueueReporter(self._queue)

    def submit(self, fn, /, *args, **kwargs):
        """``fn(*args, **kwargs)`` in a worker; returns its ``concurrent.futures.Future``."""
        return self._pool.submit(fn, *args, **kwargs)

    def forward(self, *, timeout: float | None = None) -> None:
        """Pass the tasks' waiting updates to ``progress`` (wait up to ``timeout`` [s] for one;
        without a :attr:`reporter` given out, just wait)."""
        if self._queue is not None:
            forward(self._queue, self.progress, timeout=timeout)
        elif timeout is not None:
            import time
            time.sleep(timeout)

    def __exit__(self, *exc):
        try:
            self._pool.shutdown(wait=True)
            self.forward()   # what the workers said last
        finally:
            if self._manager is not None:
                self._manager.shutdown()
        return False


def in_forked_processes(calls, *, workers: int, progress=None) -> list:
    """``[fn(*args, **kwargs) for fn, args, kwargs, label in calls]``, in forked processes if
    ``workers > 1`` and there is more than one call (POSIX).

    The results are those of the serial calls, in the order given.  A worker's exception is
    raised here.

    Parameters
    ----------
    calls : iterable of (callable, tuple, dict, str)
        Function, positional and keyword arguments, and a label.
    workers : int
        Processes at most (one per call if there are fewer calls).
    progress : wmr_symbolic.core.progress.Reporter, optional
        ``progress.update(1, label)`` after each call, in the order given.

    Returns
    -------
    list
    """
    check_progress(progress)
    calls = list(calls)
    if workers <= 1 or len(calls) <= 1:
        out = []
        for fn, args, kwargs, label in calls:
            out.append(fn(*args, **kwargs))
            report(progress, 1, label)
        return out
    with ForkedPool(workers=min(workers, len(calls))) as pool:
        futures = [pool.submit(fn, *args, **kwargs) for fn, args, kwargs, _ in calls]
        out = []
        for (_, _, _, label), f in zip(calls, futures):
            out.append(f.result())
            report(progress, 1, label)
    return out
