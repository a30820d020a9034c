"""Independent calls in forked worker processes, with their results in the order given."""

from __future__ import annotations

__all__ = ["in_forked_processes"]


def in_forked_processes(calls, *, workers: int, progress=None) -> list:
    """``[fn(*args, **kwargs) for fn, args, kwargs, label in calls]``, in forked processes if
    ``workers > 1`` and there is more than one call (POSIX).

    The workers are forked, so they inherit what the caller has built (e.g. the derived
    model); the results are those of the serial calls, in the order given.  A worker's
    exception is raised here.

    Parameters
    ----------
    calls : iterable of (callable, tuple, dict, str)
        Function, positional and keyword arguments, and a label.
    workers : int
        Processes at most (one per call if there are fewer calls).
    progress : callable, optional
        ``progress(label)`` after each call, in the order given.

    Returns
    -------
    list
    """
    calls = list(calls)
    if workers <= 1 or len(calls) <= 1:
        out = []
        for fn, args, kwargs, label in calls:
            out.append(fn(*args, **kwargs))
            if progress:
                progress(label)
        return out
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor
    with ProcessPoolExecutor(max_workers=min(workers, len(calls)),
                             mp_context=mp.get_context("fork")) as pool:
        futures = [pool.submit(fn, *args, **kwargs) for fn, args, kwargs, _ in calls]
        out = []
        for (_, _, _, label), f in zip(calls, futures):
            out.append(f.result())
            if progress:
                progress(label)
    return out
