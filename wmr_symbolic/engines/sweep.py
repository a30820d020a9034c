"""Running a parameter sweep on Dask: execution, resume, the merged result table, throughput.

What a sweep is (the TOML layout, run order and ``run_id``) is :mod:`.sweep_spec`; summaries
and the Markdown/PNG report of a result are :mod:`.sweep_report`.

Execution
    :func:`run_sweep` groups the runs of a :class:`~wmr_symbolic.engines.sweep_spec.SweepSpec`
    that are not finished yet into batches of ``batch_size`` and runs them serially or as Dask
    tasks.  A run that raises an :class:`Exception` or returns ``status != "ok"`` becomes a row
    with that status and an error message.  Every finished batch is written atomically to
    ``<out_dir>/parts/part-<hash>.json``; at the end all parts are merged into ``runs.csv``
    (ordered by run index) and ``runs.json`` (metadata).  Rerunning with the same spec and
    ``out_dir`` skips finished run ids.  Non-finite values never reach a file: in rows they
    become empty cells listed in the ``non_finite`` column.

Result table
    :class:`SweepResult` holds the merged rows that :func:`run_sweep` saves as ``runs.csv`` and
    ``runs.json``; :func:`load_runs` reads them back with the column types restored.  With the
    optional extras, :meth:`SweepResult.to_dataframe` / :func:`load_dataframe` give a pandas
    DataFrame, and ``runs.parquet`` (the same table, typed) is written too when pyarrow is
    installed.  CSV stays the reference format.

The throughput of a sweep on LocalClusters of different sizes is measured by
:func:`wmr_symbolic.studies.bench_loops.benchmark_scaling`.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import shutil
import sys
from contextlib import contextmanager
from dataclasses import dataclass, field
from numbers import Integral, Real
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from wmr_symbolic.core.artifacts import (
    header_text,
    inputs_hash,
    json_text,
    probe_writable,
    staged_output,
    writing,
)
from wmr_symbolic.core.errors import ConfigError, NumericalFailure, WMRTypeError
from wmr_symbolic.core.progress import Progress
from wmr_symbolic.engines.sweep_parts import (
    code_hash,
    finished_runs,
    run_fn_name_of,
    write_part,
    write_state,
)
from wmr_symbolic.engines.sweep_spec import RESERVED_COLUMNS, RunItem, SweepSpec

__all__ = ["SweepResult", "run_sweep", "shared_scheduler", "scheduler_client", "check_scheduler",
           "load_runs",
           "load_dataframe"]


# ====================================================================== running one batch
def _scalar(value):
    """Normalise one output value; returns (value, is_non_finite) or raises TypeError."""
    if isinstance(value, np.generic) or (isinstance(value, np.ndarray) and value.ndim == 0):
        value = value.item()
    if value is None or isinstance(value, (bool, str)):
        return value, False
    if isinstance(value, Integral):
        return int(value), False
    if isinstance(value, Real):
        x = float(value)
        return (x, False) if math.isfinite(x) else (None, True)
    raise TypeError(f"expected a scalar (number, bool, string or None), found {type(value).__name__}")


def _short(exc: BaseException, limit: int = 500) -> str:
    text = f"{type(exc).__name__}: {exc}"
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _blank_row(item: RunItem) -> dict:
    return {"run_index": item.index, "run_id": item.run_id, "sample": item.sample,
            "status": "ok", "error": None, "non_finite": None}


def _exception_row(item: RunItem, exc: Exception) -> dict:
    status = "numerical_failure" if isinstance(exc, NumericalFailure) else "error"
    return {**_blank_row(item), "status": status, "error": _short(exc)}


def _run_one(run_fn, item: RunItem) -> dict:
    """Run one item; every :class:`Exception` becomes a row (other BaseExceptions propagate)."""
    try:
        result = run_fn(dict(item.inputs))
    except Exception as exc:  # noqa: BLE001 - a failing run is a result, not a crash
        return _exception_row(item, exc)
    return _result_row(item, result)


def _result_row(item: RunItem, result) -> dict:
    """The row of one run from what the run function returned for it."""
    row = _blank_row(item)
    if not isinstance(result, Mapping):
        return {**row, "status": "error",
                "error": f"run_fn returned {type(result).__name__}; expected a dict"}
    result = dict(result)
    status = result.pop("status", "ok")
    message = result.pop("error", None)
    outputs, bad_cols = {}, []
    for key in sorted(result):
        if not isinstance(key, str) or key in RESERVED_COLUMNS or key in item.inputs:
            return {**row, "status": "error",
                    "error": f"run_fn output key {key!r} collides with an input or reserved column"}
        try:
            outputs[key], nonfin = _scalar(result[key])
        except TypeError as exc:
            return {**row, "status": "error", "error": f"run_fn output {key!r}: {exc}"}
        if nonfin:
            bad_cols.append(key)
    row["status"] = str(status)
    if row["status"] != "ok":
        row["error"] = str(message) if message is not None else f"run_fn returned status {status!r}"
    row["non_finite"] = ";".join(bad_cols) or None
    return {**row, **outputs}


def _run_vectorized(run_fn, items: list) -> list[dict]:
    """Run a batch with a vectorized run function: one call ``run_fn([inputs, ...])``.

    If the call raises or returns something other than one dict per run, every run of the batch
    is retried alone (``run_fn([inputs])``), so a bad run becomes its own error row.
    """
    try:
        results = run_fn([dict(it.inputs) for it in items])
        if not isinstance(results, (list, tuple)) or len(results) != len(items):
            raise TypeError(f"run_fn returned {type(results).__name__}"
                            + (f" of length {len(results)}" if isinstance(results, (list, tuple))
                               else "") + f"; expected a list of {len(items)} dicts")
    except Exception:  # noqa: BLE001 - isolate the failing run(s)
        if len(items) == 1:
            try:
                results = run_fn([dict(items[0].inputs)])
                if not isinstance(results, (list, tuple)) or len(results) != 1:
                    raise TypeError(f"run_fn returned {type(results).__name__}; expected a list "
                                    f"of 1 dict")
            except Exception as exc:  # noqa: BLE001
                return [_exception_row(items[0], exc)]
            return [_result_row(items[0], results[0])]
        return [row for it in items for row in _run_vectorized(run_fn, [it])]
    return [_result_row(it, r) for it, r in zip(items, results)]


def _run_batch(run_fn, items: list, vectorized: bool = False) -> list[dict]:
    """Dask task: run a batch of items (a top-level function, picklable)."""
    if vectorized:
        return _run_vectorized(run_fn, items)
    return [_run_one(run_fn, item) for item in items]


# ====================================================================== result table
@dataclass(frozen=True, kw_only=True)
class SweepResult:
    """The merged rows of a sweep.

    Attributes
    ----------
    rows : tuple of dict
        One dict per run, ordered by ``run_index``; missing values are ``None``.
    columns : tuple of str
        Column order of ``runs.csv``: reserved columns, inputs, outputs (sorted).
    swept_keys, input_keys, output_keys : tuple of str
        Column groups.
    counts : dict
        ``n_runs``, ``n_ok``, ``status`` (status -> count), ``n_executed`` (runs computed by this
        call), ``n_skipped`` (runs found finished in ``out_dir``), ``n_crashed``.
    out_dir : pathlib.Path or None
        Folder holding ``runs.csv`` and ``runs.json``.
    """

    rows: tuple
    columns: tuple
    swept_keys: tuple = ()
    input_keys: tuple = ()
    output_keys: tuple = ()
    counts: dict = field(default_factory=dict)
    out_dir: Path | None = None

    def column(self, name: str) -> list:
        """Values of one column (``None`` where missing)."""
        return [r.get(name) for r in self.rows]

    def to_dataframe(self):
        """The table as a ``pandas.DataFrame`` (pandas is an optional dependency).

        Column order as :attr:`columns`; numbers are ``float64`` (missing: NaN), integer and
        boolean columns use pandas' nullable ``Int64`` / ``boolean``, the rest ``string``.

        Raises
        ------
        ImportError
            pandas is not installed (the message names the extra to install).
        """
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("to_dataframe: pandas is not installed; install the optional "
                              "extra: pip install 'wmr_symbolic[analysis]'") from None
        data = {}
        for c in self.columns:
            vals = self.column(c)
            kind = _kind(vals)
            dtype = {"float": "float64", "int": "Int64", "bool": "boolean"}.get(kind, "string")
            if kind == "float":
                vals = [math.nan if v is None else float(v) for v in vals]
            data[c] = pd.Series(vals, dtype=dtype)
        return pd.DataFrame(data, columns=list(self.columns))


def _kind(values) -> str:
    vals = [v for v in values if v is not None]
    if not vals:
        return "float"
    if all(isinstance(v, bool) for v in vals):
        return "bool"
    if all(isinstance(v, Integral) and not isinstance(v, bool) for v in vals):
        return "int"
    if all(isinstance(v, Real) and not isinstance(v, bool) for v in vals):
        return "float"
    return "str"


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ""
    return str(value)


def _parse_cell(text: str, kind: str):
    if text == "":
        return None
    if kind == "bool":
        return text == "true"
    if kind == "int":
        return int(text)
    if kind == "float":
        return float(text)
    return text


def _csv_text(rows, columns) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_cell(r.get(c)) for c in columns])
    return buf.getvalue()


def _merge(spec: SweepSpec, items, done: dict, crashed: dict, *, out: Path, run_fn_name: str,
           output_descriptions: Mapping, command: str, counts_extra: dict) -> SweepResult:
    rows = []
    for item in items:
        old = done.get(item.run_id) or crashed.get(item.run_id)
        outputs = {k: v for k, v in old.items() if k not in RESERVED_COLUMNS}
        rows.append({"run_index": item.index, "run_id": item.run_id, "sample": item.sample,
                     "status": old.get("status"), "error": old.get("error"),
                     "non_finite": old.get("non_finite"), **item.inputs,
                     **{k: v for k, v in outputs.items() if k not in item.inputs}})
    output_keys = tuple(sorted({k for r in rows for k in r} - set(RESERVED_COLUMNS)
                               - set(spec.input_keys)))
    meta_cols = tuple(c for c in RESERVED_COLUMNS if c != "sample" or spec.random)
    columns = meta_cols + spec.input_keys + output_keys
    rows = [{c: r.get(c) for c in columns} for r in rows]
    status: dict[str, int] = {}
    for r in rows:
        status[r["status"]] = status.get(r["status"], 0) + 1
    counts = {"n_runs": len(rows), "n_ok": status.get("ok", 0),
              "status": dict(sorted(status.items())), **counts_extra}
    descriptions = {k: d for k, _, d in spec.key_info}
    kinds = {c: _kind(r.get(c) for r in rows) for c in columns}
    col_meta = []
    for c in columns:
        if c in RESERVED_COLUMNS:
            group, meaning = "reserved", RESERVED_COLUMNS[c]
        elif c in spec.input_keys:
            group = "swept" if c in spec.swept_keys else "fixed"
            meaning = descriptions.get(c) or "input (undocumented)"
        else:
            group, meaning = "output", output_descriptions.get(c, "output of run_fn (undocumented)")
        col_meta.append({"name": c, "group": group, "type": kinds[c], "meaning": meaning})
    persistent = {k: v for k, v in counts.items() if k not in ("n_executed", "n_skipped")}
    digest = inputs_hash({"spec": spec.to_dict(), "key_order": spec.input_keys,
                          "run_fn": run_fn_name})
    meta = {"header": header_text(command, digest), "command": command, "inputs_sha256": digest,
            "run_fn": run_fn_name, "spec": spec.to_dict(), "key_order": list(spec.input_keys),
            "columns": col_meta, "counts": persistent}
    table = _arrow_table(rows, columns, kinds)
    with staged_output(out) as stage:
        stage.write_text("runs.csv", _csv_text(rows, columns))
        stage.write_text("runs.json", json_text(meta))
        if table is not None:   # optional: only where pyarrow is installed
            import pyarrow.parquet as pq
            pq.write_table(table, str(stage.path("runs.parquet")))
    return SweepResult(rows=tuple(rows), columns=columns, swept_keys=spec.swept_keys,
                       input_keys=spec.input_keys, output_keys=output_keys, counts=counts,
                       out_dir=out)


def _arrow_table(rows, columns, kinds):
    """``runs.csv`` as a pyarrow Table (column types from ``kinds``), or None without pyarrow."""
    try:
        import pyarrow as pa
    except ImportError:
        return None
    types = {"float": pa.float64(), "int": pa.int64(), "bool": pa.bool_(), "str": pa.string()}
    arrays = {}
    for c in columns:
        vals = [r.get(c) for r in rows]
        if kinds[c] == "float":
            vals = [None if v is None else float(v) for v in vals]
        elif kinds[c] == "str":
            vals = [None if v is None else str(v) for v in vals]
        arrays[c] = pa.array(vals, type=types[kinds[c]])
    return pa.table(arrays)


def load_dataframe(out_dir):
    """``runs.csv`` of a finished sweep as a ``pandas.DataFrame`` (:meth:`SweepResult.to_dataframe`).

    Raises
    ------
    ImportError
        pandas is not installed.
    ConfigError
        The folder holds no finished sweep.
    """
    return load_runs(out_dir).to_dataframe()


def load_runs(out_dir) -> SweepResult:
    """Read ``runs.csv`` + ``runs.json`` of a finished sweep back, with column types restored.

    Parameters
    ----------
    out_dir : str or os.PathLike
        The sweep's output folder.

    Returns
    -------
    SweepResult
    """
    out = Path(out_dir)
    try:
        meta = json.loads((out / "runs.json").read_text(encoding="utf-8"))
        text = (out / "runs.csv").read_text(encoding="utf-8")
    except (OSError, ValueError) as exc:
        raise ConfigError(f"sweep output {str(out)!r}: expected runs.csv and runs.json, found "
                          f"error: {exc}") from None
    cols = meta["columns"]
    kinds = {c["name"]: c["type"] for c in cols}
    reader = csv.reader(io.StringIO(text))
    header = next(reader)
    # inputs are never missing: an empty cell of a string input is the empty string
    empty_str = {c["name"] for c in cols if c["group"] in ("swept", "fixed") and c["type"] == "str"}
    rows = tuple({h: ("" if v == "" and h in empty_str else _parse_cell(v, kinds.get(h, "str")))
                  for h, v in zip(header, line)} for line in reader)
    return SweepResult(rows=rows, columns=tuple(header),
                       swept_keys=tuple(c["name"] for c in cols if c["group"] == "swept"),
                       input_keys=tuple(c["name"] for c in cols if c["group"] in ("swept", "fixed")),
                       output_keys=tuple(c["name"] for c in cols if c["group"] == "output"),
                       counts=meta["counts"], out_dir=out)


# ====================================================================== run_sweep
def _batches(items, size):
    return [items[i:i + size] for i in range(0, len(items), size)]


def _worker_env(worker_env) -> dict:
    """``worker_env`` checked: a mapping of environment variable names to str values."""
    if worker_env is None:
        return {}
    if not isinstance(worker_env, Mapping) or not all(
            isinstance(k, str) and k and isinstance(v, str) for k, v in worker_env.items()):
        raise WMRTypeError(f"worker_env: expected a mapping of str to str, found {worker_env!r}")
    return dict(worker_env)


def check_scheduler(scheduler, workers) -> None:
    """Check a ``scheduler`` / ``workers`` pair (the ``--scheduler`` / ``--workers`` options of
    ``wmr sweep`` and ``wmr roa``) before anything is run or written.

    Raises
    ------
    ConfigError
        An empty scheduler, fewer than one worker, or workers without ``--scheduler local``.
    """
    if not isinstance(scheduler, str) or not scheduler:
        raise ConfigError(f"--scheduler: expected 'local', 'serial' or an address, found "
                          f"{scheduler!r}")
    if workers is not None:
        if workers < 1:
            raise ConfigError(f"--workers: expected an integer >= 1, found {workers}")
        if scheduler != "local":
            raise ConfigError(f"--workers: only valid with --scheduler local, found --scheduler "
                              f"{scheduler!r}")


#: How long :func:`run_sweep` tries to reach a scheduler given by its address.
CONNECT_TIMEOUT = "10s"


def _make_client(scheduler, n_workers, worker_env=None):
    """(client, cluster-or-None): connect to an address or start a LocalCluster."""
    from distributed import Client, LocalCluster
    if scheduler == "local":
        n = n_workers if n_workers is not None else (os.cpu_count() or 1)
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=":0", env=_worker_env(worker_env))
        return Client(cluster), cluster
    try:
        return Client(scheduler, timeout=CONNECT_TIMEOUT), None
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError(f"scheduler: expected a reachable Dask scheduler address, found "
                          f"{scheduler!r} ({exc})") from None


def _close_client(client, cluster) -> None:
    if client is not None:
        client.close()
    if cluster is not None:
        cluster.close()


@contextmanager
def scheduler_client(scheduler: str):
    """A Dask client of the scheduler at ``scheduler`` (an address, e.g. the one
    :func:`shared_scheduler` yields), closed at the end of the ``with`` block.

    Raises
    ------
    ConfigError
        No scheduler answers at the address (within :data:`CONNECT_TIMEOUT`).
    """
    client, cluster = _make_client(scheduler, None)
    try:
        yield client
    finally:
        _close_client(client, cluster)


@contextmanager
def shared_scheduler(scheduler="local", n_workers: int | None = None, *, worker_env=None):
    """A scheduler for several :func:`run_sweep` calls: one LocalCluster for all of them.

    ``"local"`` (or None) starts a LocalCluster (processes, one thread per worker) and yields
    its address, so that the workers and their per-process caches (compiled loops) are shared
    by the sweeps run inside the ``with`` block; ``"serial"`` and addresses are passed through.
    ``worker_env`` (a mapping of str to str) is added to the environment of the LocalCluster's
    worker processes (e.g. ``WMR_BUILD_CACHE``); it does not reach a running cluster's workers.

    Yields
    ------
    str
        ``"serial"`` or a scheduler address.
    """
    if scheduler not in (None, "local"):
        if n_workers is not None:
            raise ConfigError(f"n_workers: only valid with a LocalCluster (scheduler None or "
                              f"'local'), found scheduler {scheduler!r}")
        yield scheduler
        return
    from distributed import LocalCluster
    n = n_workers if n_workers is not None else (os.cpu_count() or 1)
    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                      dashboard_address=":0", env=_worker_env(worker_env)) as cluster:
        yield cluster.scheduler_address


def run_sweep(spec: SweepSpec, run_fn: Callable[[dict], dict], *, out_dir, scheduler=None,
              n_workers: int | None = None, quiet: bool = False,
              output_descriptions: Mapping[str, str] | None = None,
              command: str = "wmr sweep", vectorized: bool = False,
              worker_env: Mapping[str, str] | None = None) -> SweepResult:
    """Run (or resume) a sweep and merge its results into ``runs.csv`` and ``runs.json``.

    Parameters
    ----------
    spec : SweepSpec
        The sweep.
    run_fn : callable
        ``run_fn(inputs: dict) -> dict`` of scalar outputs; a top-level (picklable) function.
        An optional ``status`` key (default ``"ok"``) and ``error`` key give the run's status and
        message.  Exceptions become rows with status ``error`` / ``numerical_failure``.
    out_dir : str or os.PathLike
        Output folder; finished batches go to ``out_dir/parts``.  Reusing the folder resumes.
    scheduler : None, "local", "serial" or str
        ``None`` or ``"local"``: start a LocalCluster (processes, one thread per worker);
        ``"serial"``: run in this process; any other string: address of a running Dask scheduler
        (e.g. ``"tcp://10.0.0.1:8786"``).
    n_workers : int, optional
        Workers of the LocalCluster (default: number of cores).  Only with ``None``/``"local"``.
    quiet : bool
        No progress bar on stderr (the sweep draws its own: only it knows how many runs a
        resumed sweep has left).
    output_descriptions : mapping, optional
        Meaning of output columns, written to ``runs.json``.
    command : str
        Command named in the metadata header.
    vectorized : bool
        ``run_fn`` takes a list of input dicts (one batch of ``spec.batch_size`` runs) and
        returns a list with one output dict per run, e.g. to simulate a batch in one compiled
        call.  A batch whose call raises is retried run by run, so failures stay per run.
    worker_env : mapping of str to str, optional
        Added to the environment of the LocalCluster's worker processes (only with
        ``None``/``"local"``; e.g. ``{"WMR_BUILD_CACHE": folder}``).

    Returns
    -------
    SweepResult
        The merged table.  Runs whose task crashed (e.g. a killed worker) appear with status
        ``"crashed"`` but are not stored in ``parts``, so a rerun retries them.

    Raises
    ------
    ConfigError
        Bad arguments, an unreachable scheduler, or an output folder holding another run_fn.
    KeyboardInterrupt
        Propagated after the finished batches (in serial mode without ``vectorized`` also the
        finished runs of the current batch) have been saved.
    """
    if not isinstance(spec, SweepSpec):
        raise WMRTypeError(f"spec: expected a SweepSpec, found {type(spec).__name__}")
    if not callable(run_fn):
        raise WMRTypeError(f"run_fn: expected a callable, found {type(run_fn).__name__}")
    if scheduler is None:
        scheduler = "local"
    if not isinstance(scheduler, str) or not scheduler:
        raise ConfigError(f"scheduler: expected None, 'local', 'serial' or an address string, "
                          f"found {scheduler!r}")
    if n_workers is not None:
        if isinstance(n_workers, bool) or not isinstance(n_workers, Integral) or n_workers < 1:
            raise ConfigError(f"n_workers: expected an integer >= 1, found {n_workers!r}")
        if scheduler != "local":
            raise ConfigError(f"n_workers: only valid with a LocalCluster (scheduler None or "
                              f"'local'), found scheduler {scheduler!r}")
    _worker_env(worker_env)
    if not isinstance(vectorized, bool):
        raise WMRTypeError(f"vectorized: expected true or false, found {vectorized!r}")
    # nothing is written before the arguments, the folder and the scheduler are known good
    probe_writable(out_dir)
    out = Path(out_dir)
    parts_dir = out / "parts"
    name = run_fn_name_of(run_fn)
    code = code_hash(run_fn)
    resumable, done = finished_runs(out, name, code)
    items = spec.runs()
    pending = [it for it in items if it.run_id not in done]
    client = cluster = None
    if pending and scheduler != "serial":
        client, cluster = _make_client(scheduler, n_workers, worker_env)
    try:
        if not resumable:   # parts of other code: not mixed with new ones in one table
            if not quiet:
                sys.stderr.write(f"sweep: {out / 'parts'} holds runs of other code; computing "
                                 "every run again\n")
            with writing(parts_dir):
                shutil.rmtree(parts_dir)
        write_state(out, name, code)
    except BaseException:
        _close_client(client, cluster)
        raise
    n_skipped = len(items) - len(pending)
    batches = _batches(pending, spec.batch_size)
    crashed: dict[str, dict] = {}
    bar = Progress(len(pending), f"sweep {spec.name}"
                   + (f" ({n_skipped} already done)" if n_skipped else ""), enabled=not quiet)

    def store(rows):
        if rows:
            write_part(parts_dir, rows)
            done.update((r["run_id"], r) for r in rows)

    if pending and scheduler == "serial":
        for batch in batches:
            rows = []
            try:
                if vectorized:
                    rows = _run_vectorized(run_fn, batch)
                    bar.update(len(batch))
                    continue
                for item in batch:
                    rows.append(_run_one(run_fn, item))
                    bar.update(1)
            finally:   # keep finished runs of an interrupted batch
                store(rows)
    elif pending:
        from distributed import as_completed
        futures, finished = [], set()
        try:
            futures = [client.submit(_run_batch, run_fn, b, vectorized, pure=False)
                       for b in batches]
            batch_of = {f.key: b for f, b in zip(futures, batches)}
            for fut in as_completed(futures):
                batch = batch_of[fut.key]
                try:
                    rows = fut.result()
                except Exception as exc:  # noqa: BLE001 - the task died (e.g. KilledWorker)
                    msg = _short(exc)
                    for item in batch:
                        crashed[item.run_id] = {"status": "crashed", "error": msg}
                else:
                    store(rows)
                finished.add(fut.key)
                fut.release()   # drop the result from worker memory (no recompute if it dies)
                bar.update(len(batch))
        finally:
            unfinished = [f for f in futures if f.key not in finished]
            if unfinished:
                client.cancel(unfinished)
            _close_client(client, cluster)
    return _merge(spec, items, done, crashed, out=out, run_fn_name=name,
                  output_descriptions=dict(output_descriptions or {}), command=command,
                  counts_extra={"n_executed": len(pending) - len(crashed), "n_skipped": n_skipped,
                                "n_crashed": len(crashed)})
