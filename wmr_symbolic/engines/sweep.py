"""A generic, resumable parameter-sweep engine on Dask.

A sweep is described by a TOML specification::

    [sweep]
    name = "robustness"        # required, used in labels and metadata
    seed = 7                   # optional (default 0), seeds the [random] samples
    batch_size = 4             # optional (default 1), runs per Dask task and per part file

    [grid]                     # cartesian product, first key slowest, last key fastest
    L = [0.0, 0.3]
    lam = [0.5, 1.0, 2.0]

    [random]                   # `samples` draws, crossed with every grid point
    samples = 20
    m_G = {dist = "uniform", low = 25.0, high = 35.0}
    mode = {dist = "choice", values = ["adp", "lqr"]}

    [fixed]                    # constants passed to every run
    t_end = 10.0

Keys are validated against an ``allowed`` mapping given by the caller (name -> type, or
name -> (type, description)); unknown keys are rejected by name with
:class:`~wmr_symbolic.core.errors.ConfigError`.  ``samples`` is a reserved name inside ``[random]``.

Run order and identity
    Run ``index = g * samples + s`` for grid point ``g`` (``itertools.product`` order) and random
    sample ``s``.  The value of random key ``k`` in sample ``s`` is drawn from its own stream
    ``SeedSequence(seed, spawn_key=(s, crc32(k)))``, so it depends only on ``(seed, s, k)`` and
    the key's distribution: not on batching, worker count, ``samples`` or the other keys.  Every
    run has a ``run_id``: the first 16 hex digits of the SHA-256 of its canonical inputs (plus a
    repeat counter when two runs have identical inputs).  Resume is by ``run_id``.

Execution
    :func:`run_sweep` groups the runs that are not finished yet into batches of ``batch_size``
    and runs them serially or as Dask tasks.  A run that raises an :class:`Exception` or returns
    ``status != "ok"`` becomes a row with that status and an error message.  Every finished batch
    is written atomically to ``<out_dir>/parts/part-<hash>.json``; at the end all parts are merged
    into ``runs.csv`` (ordered by run index) and ``runs.json`` (metadata).  Rerunning with the same
    spec and ``out_dir`` skips finished run ids.

Reports
    :func:`summarize` computes counts and statistics, :func:`write_report` writes ``sweep.md`` and
    PNG plots.  Non-finite values never reach a file: in rows they become empty cells listed in
    the ``non_finite`` column, in reports they are dropped and counted.
"""

from __future__ import annotations

import csv
import hashlib
import io
import itertools
import json
import math
import os
import re
import tempfile
import time
import zlib
from dataclasses import dataclass, field
from numbers import Integral, Real
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from wmr_symbolic.core.artifacts import (
    canonical_json,
    check_writable,
    commented_header,
    header_text,
    inputs_hash,
    json_text,
    staged_output,
)
from wmr_symbolic.core.errors import ConfigError, NumericalFailure, WMRTypeError
from wmr_symbolic.core.progress import Progress
from wmr_symbolic.core.tomlio import load_toml

__all__ = ["Distribution", "SweepSpec", "SweepResult", "run_sweep", "load_runs", "summarize",
           "write_report", "benchmark_scaling", "RESERVED_COLUMNS"]

#: Columns the engine adds to every row, with their meaning (documented in ``runs.json``).
RESERVED_COLUMNS: dict[str, str] = {
    "run_index": "position of the run in the sweep (grid point * samples + random sample)",
    "run_id": "16 hex digits of the SHA-256 of the run's canonical inputs (identity for resume)",
    "sample": "index of the random sample (empty when the spec has no [random] table)",
    "status": "'ok', the status returned by run_fn, 'error' (run_fn raised), "
              "'numerical_failure' (run_fn raised NumericalFailure) or 'crashed' (the task died)",
    "error": "error message for a run whose status is not 'ok' (empty otherwise)",
    "non_finite": "';'-separated output columns whose value was NaN/inf and was written empty",
}
_ROW_META = ("run_index", "run_id", "sample", "status", "error", "non_finite")
_DISTS = ("uniform", "choice")
_TYPES = {float: "float", int: "int", bool: "bool", str: "str"}
_SCALAR_KINDS = ("bool", "int", "float", "str")


# ====================================================================== specification
@dataclass(frozen=True, kw_only=True)
class Distribution:
    """Distribution of one ``[random]`` key.

    Attributes
    ----------
    kind : str
        ``"uniform"`` (floats in ``[low, high)``) or ``"choice"`` (uniform over ``values``).
    low, high : float or None
        Bounds of ``uniform`` (``low < high``, both finite).
    values : tuple or None
        Candidates of ``choice`` (non-empty).
    """

    kind: str
    low: float | None = None
    high: float | None = None
    values: tuple | None = None

    def __post_init__(self):
        if self.kind not in _DISTS:
            raise ConfigError(f"distribution: expected dist one of {', '.join(map(repr, _DISTS))}, "
                              f"found {self.kind!r}")
        if self.kind == "uniform":
            if self.low is None or self.high is None or not (
                    math.isfinite(self.low) and math.isfinite(self.high) and self.low < self.high):
                raise ConfigError(f"uniform distribution: expected finite low < high, found "
                                  f"low = {self.low!r}, high = {self.high!r}")
        elif not self.values:
            raise ConfigError("choice distribution: expected a non-empty list of values, found none")

    def draw(self, rng: np.random.Generator):
        """Draw one value with ``rng``."""
        if self.kind == "uniform":
            return float(rng.uniform(self.low, self.high))
        return self.values[int(rng.integers(len(self.values)))]

    def as_dict(self) -> dict:
        if self.kind == "uniform":
            return {"dist": "uniform", "low": self.low, "high": self.high}
        return {"dist": "choice", "values": list(self.values)}


@dataclass(frozen=True, kw_only=True)
class RunItem:
    """One run of a sweep: its index, identity, random-sample index and inputs."""

    index: int
    run_id: str
    sample: int | None
    inputs: dict


@dataclass(frozen=True, kw_only=True)
class SweepSpec:
    """A validated sweep specification (see the module docstring for the TOML layout).

    Build it with :meth:`from_toml` or :meth:`from_mapping`, which check keys against the
    caller's allowed set; the constructor checks the structure.

    Attributes
    ----------
    name : str
        Name of the sweep.
    seed : int
        Seed (>= 0) of the random samples.
    batch_size : int
        Runs per Dask task and per part file (>= 1).
    grid : tuple of (str, tuple)
        Grid keys and their values, in spec order.
    random : tuple of (str, Distribution)
        Random keys and their distributions, in spec order.
    samples : int
        Number of random samples (1 when there is no ``[random]`` table).
    fixed : tuple of (str, value)
        Constant inputs.
    key_info : tuple of (str, str, str)
        ``(name, type, description)`` of every key used, for documentation.
    """

    name: str
    seed: int = 0
    batch_size: int = 1
    grid: tuple = ()
    random: tuple = ()
    samples: int = 1
    fixed: tuple = ()
    key_info: tuple = ()

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.strip():
            raise ConfigError(f"[sweep] name: expected a non-empty string, found {self.name!r}")
        for label, value, low in (("seed", self.seed, 0), ("batch_size", self.batch_size, 1),
                                  ("samples", self.samples, 1)):
            if isinstance(value, bool) or not isinstance(value, Integral) or value < low:
                raise ConfigError(f"{label}: expected an integer >= {low}, found {value!r}")
        if not self.grid and not self.random:
            raise ConfigError(f"sweep {self.name!r}: expected at least one [grid] or [random] key, "
                              f"found none (nothing to sweep)")
        if not self.random and self.samples != 1:
            raise ConfigError(f"sweep {self.name!r}: samples = {self.samples} given without any "
                              f"[random] key")
        for key, values in self.grid:
            if not values:
                raise ConfigError(f"[grid] {key}: expected a non-empty list of values, found []")
        names = [k for k, _ in self.grid] + [k for k, _ in self.random] + [k for k, _ in self.fixed]
        dup = sorted({k for k in names if names.count(k) > 1})
        if dup:
            raise ConfigError(f"sweep {self.name!r}: key(s) {', '.join(map(repr, dup))} appear in "
                              f"more than one of [grid], [random], [fixed]")

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_toml(cls, path, *, allowed: Mapping) -> "SweepSpec":
        """Read and validate a TOML sweep specification.

        Parameters
        ----------
        path : str or os.PathLike
            The TOML file.
        allowed : mapping
            Allowed input keys: name -> type (``float``, ``int``, ``bool``, ``str``) or
            name -> ``(type, description)``.

        Returns
        -------
        SweepSpec

        Raises
        ------
        ConfigError
            Unreadable file, unknown section or key, or a bad value.
        """
        data = load_toml(path, "sweep spec")
        return cls.from_mapping(data, allowed=allowed, source=f"sweep spec {str(path)!r}")

    @classmethod
    def from_mapping(cls, data, *, allowed: Mapping, source: str = "sweep spec") -> "SweepSpec":
        """Validate a parsed specification (the TOML document as nested dicts).

        Parameters
        ----------
        data : dict
            Tables ``sweep``, ``grid``, ``random``, ``fixed``.
        allowed : mapping
            Allowed input keys, see :meth:`from_toml`.
        source : str
            Name of the source used in error messages.

        Returns
        -------
        SweepSpec
        """
        types = _parse_allowed(allowed)
        if not isinstance(data, Mapping):
            raise ConfigError(f"{source}: expected a table, found {type(data).__name__}")
        unknown = sorted(set(data) - {"sweep", "grid", "random", "fixed"})
        if unknown:
            raise ConfigError(f"{source}: unknown section(s) {', '.join(map(repr, unknown))}; "
                              f"expected some of 'sweep', 'grid', 'random', 'fixed'")
        sweep = _table(data, "sweep", source)
        bad = sorted(set(sweep) - {"name", "seed", "batch_size"})
        if bad:
            raise ConfigError(f"{source}: [sweep] unknown key(s) {', '.join(map(repr, bad))}; "
                              f"expected some of 'name', 'seed', 'batch_size'")
        if "name" not in sweep:
            raise ConfigError(f"{source}: [sweep] name: expected a string, found no name")

        def check_key(section, key):
            if key not in types:
                raise ConfigError(f"{source}: [{section}] unknown key {key!r}; expected some of "
                                  f"{', '.join(sorted(types))}")
            return types[key][0]

        grid = []
        for key, values in _table(data, "grid", source).items():
            typ = check_key("grid", key)
            where = f"{source}: [grid] {key}"
            if not isinstance(values, list):
                raise ConfigError(f"{where}: expected a list of values, found "
                                  f"{type(values).__name__} {values!r}")
            if not values:
                raise ConfigError(f"{where}: expected a non-empty list of values, found []")
            vals = tuple(_coerce(v, typ, where) for v in values)
            if len(set(map(canonical_json, vals))) != len(vals):
                raise ConfigError(f"{where}: expected distinct values, found duplicates in {values!r}")
            grid.append((key, vals))

        rnd_table = dict(_table(data, "random", source))
        samples = rnd_table.pop("samples", None)
        random = []
        for key, dist in rnd_table.items():
            typ = check_key("random", key)
            random.append((key, _parse_dist(dist, typ, f"{source}: [random] {key}")))
        if random and samples is None:
            raise ConfigError(f"{source}: [random] samples: expected an integer >= 1, found none")
        if samples is not None and not random:
            raise ConfigError(f"{source}: [random] samples given without any random key")
        if samples is not None and (isinstance(samples, bool) or not isinstance(samples, int)
                                    or samples < 1):
            raise ConfigError(f"{source}: [random] samples: expected an integer >= 1, found {samples!r}")

        fixed = []
        for key, value in _table(data, "fixed", source).items():
            typ = check_key("fixed", key)
            fixed.append((key, _coerce(value, typ, f"{source}: [fixed] {key}")))

        used = [k for k, _ in grid] + [k for k, _ in random] + [k for k, _ in fixed]
        key_info = tuple((k, _TYPES[types[k][0]], types[k][1]) for k in used)
        kwargs = {k: sweep[k] for k in ("seed", "batch_size") if k in sweep}
        try:
            return cls(name=sweep["name"], grid=tuple(grid), random=tuple(random),
                       samples=1 if samples is None else samples, fixed=tuple(fixed),
                       key_info=key_info, **kwargs)
        except ConfigError as exc:
            raise ConfigError(f"{source}: {exc}") from None

    # ------------------------------------------------------------------ views
    @property
    def swept_keys(self) -> tuple[str, ...]:
        """Grid keys, then random keys (in spec order)."""
        return tuple(k for k, _ in self.grid) + tuple(k for k, _ in self.random)

    @property
    def input_keys(self) -> tuple[str, ...]:
        """All input keys: grid, random, fixed."""
        return self.swept_keys + tuple(k for k, _ in self.fixed)

    @property
    def n_runs(self) -> int:
        """Number of runs (grid points x samples)."""
        return math.prod(len(v) for _, v in self.grid) * self.samples

    def to_dict(self) -> dict:
        """The specification as JSON-compatible nested dicts (the TOML layout)."""
        out = {"sweep": {"name": self.name, "seed": self.seed, "batch_size": self.batch_size}}
        if self.grid:
            out["grid"] = {k: list(v) for k, v in self.grid}
        if self.random:
            out["random"] = {"samples": self.samples, **{k: d.as_dict() for k, d in self.random}}
        if self.fixed:
            out["fixed"] = dict(self.fixed)
        return out

    def random_sample(self, s: int) -> dict:
        """Values of the random keys in sample ``s`` (depends only on seed, s and each key)."""
        out = {}
        for key, dist in self.random:
            seq = np.random.SeedSequence(self.seed, spawn_key=(int(s), zlib.crc32(key.encode())))
            out[key] = dist.draw(np.random.default_rng(seq))
        return out

    def runs(self) -> list[RunItem]:
        """All runs in index order, each with its ``run_id`` and inputs."""
        grid_keys = [k for k, _ in self.grid]
        samples = [self.random_sample(s) for s in range(self.samples)] if self.random else [{}]
        fixed = dict(self.fixed)
        seen: dict[str, int] = {}
        items = []
        for point in itertools.product(*(v for _, v in self.grid)):
            for s, rnd in enumerate(samples):
                inputs = {**dict(zip(grid_keys, point)), **rnd, **fixed}
                run_id = _run_id(inputs, seen)
                items.append(RunItem(index=len(items), run_id=run_id,
                                     sample=s if self.random else None, inputs=inputs))
        return items


def _parse_allowed(allowed) -> dict:
    if not isinstance(allowed, Mapping) or not allowed:
        raise WMRTypeError(f"allowed: expected a non-empty mapping name -> type or (type, description), "
                           f"found {type(allowed).__name__}")
    out = {}
    for name, entry in allowed.items():
        typ, desc = (entry if isinstance(entry, tuple) else (entry, ""))
        if typ not in _TYPES:
            raise WMRTypeError(f"allowed[{name!r}]: expected type float, int, bool or str, found {typ!r}")
        if name in _ROW_META or name == "samples":
            raise WMRTypeError(f"allowed[{name!r}]: the name is reserved by the sweep engine")
        out[name] = (typ, str(desc))
    return out


def _table(data, name, source) -> dict:
    value = data.get(name, {})
    if not isinstance(value, Mapping):
        raise ConfigError(f"{source}: [{name}]: expected a table, found {type(value).__name__} {value!r}")
    return dict(value)


def _coerce(value, typ, where):
    """Check a spec value against the key's type; ints are accepted (and converted) for floats."""
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, Real):
            raise ConfigError(f"{where}: expected a number, found {type(value).__name__} {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{where}: expected a finite number, found {value!r}")
        return float(value)
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, Integral):
            raise ConfigError(f"{where}: expected an integer, found {type(value).__name__} {value!r}")
        return int(value)
    if not isinstance(value, typ):
        raise ConfigError(f"{where}: expected a {_TYPES[typ]}, found {type(value).__name__} {value!r}")
    return value


def _parse_dist(dist, typ, where) -> Distribution:
    if not isinstance(dist, Mapping):
        raise ConfigError(f"{where}: expected a table like {{dist = \"uniform\", low = .., high = ..}}, "
                          f"found {type(dist).__name__} {dist!r}")
    kind = dist.get("dist")
    if kind not in _DISTS:
        raise ConfigError(f"{where}: dist: expected one of {', '.join(map(repr, _DISTS))}, found {kind!r}")
    expected = {"uniform": {"dist", "low", "high"}, "choice": {"dist", "values"}}[kind]
    extra, missing = sorted(set(dist) - expected), sorted(expected - set(dist))
    if extra or missing:
        raise ConfigError(f"{where}: dist {kind!r} expects keys {', '.join(sorted(expected))}; "
                          + (f"unknown {', '.join(map(repr, extra))}" if extra else "")
                          + ("; " if extra and missing else "")
                          + (f"missing {', '.join(map(repr, missing))}" if missing else ""))
    try:
        if kind == "uniform":
            if typ is not float:
                raise ConfigError(f"{where}: dist 'uniform' needs a float key, found a {_TYPES[typ]} key")
            return Distribution(kind="uniform", low=_coerce(dist["low"], float, where + " low"),
                                high=_coerce(dist["high"], float, where + " high"))
        values = dist["values"]
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{where}: values: expected a non-empty list, found {values!r}")
        return Distribution(kind="choice", values=tuple(_coerce(v, typ, where) for v in values))
    except ConfigError as exc:
        msg = str(exc)
        raise ConfigError(msg if msg.startswith(where) else f"{where}: {msg}") from None


def _run_id(inputs: dict, seen: dict) -> str:
    base = hashlib.sha256(canonical_json({"inputs": inputs}).encode()).hexdigest()[:16]
    k = seen.get(base, 0)
    seen[base] = k + 1
    if k == 0:
        return base
    return hashlib.sha256(canonical_json({"inputs": inputs, "repeat": k}).encode()).hexdigest()[:16]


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


def _run_one(run_fn, item: RunItem) -> dict:
    """Run one item; every :class:`Exception` becomes a row (other BaseExceptions propagate)."""
    row = {"run_index": item.index, "run_id": item.run_id, "sample": item.sample,
           "status": "ok", "error": None, "non_finite": None}
    try:
        result = run_fn(dict(item.inputs))
    except NumericalFailure as exc:
        return {**row, "status": "numerical_failure", "error": _short(exc)}
    except Exception as exc:  # noqa: BLE001 - a failing run is a result, not a crash
        return {**row, "status": "error", "error": _short(exc)}
    if not isinstance(result, Mapping):
        return {**row, "status": "error",
                "error": f"run_fn returned {type(result).__name__}; expected a dict"}
    result = dict(result)
    status = result.pop("status", "ok")
    message = result.pop("error", None)
    outputs, bad_cols = {}, []
    for key in sorted(result):
        if not isinstance(key, str) or key in _ROW_META or key in item.inputs:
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


def _run_batch(run_fn, items: list) -> list[dict]:
    """Dask task: run a batch of items (a top-level function, picklable)."""
    return [_run_one(run_fn, item) for item in items]


def _warmup(run_fn, inputs) -> bool:
    """Run one run on a worker so imports and caches are warm before timing (result ignored)."""
    _run_one(run_fn, RunItem(index=0, run_id="warmup", sample=None, inputs=dict(inputs)))
    return True


# ====================================================================== part files
def _write_part(parts_dir: Path, rows: list[dict]) -> Path:
    """Atomically write one part file (temp file + os.replace); the name hashes its run ids."""
    digest = hashlib.sha256(";".join(r["run_id"] for r in rows).encode()).hexdigest()[:16]
    dest = parts_dir / f"part-{digest}.json"
    fd, tmp = tempfile.mkstemp(prefix=".part-", suffix=".tmp", dir=parts_dir)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(json.dumps({"rows": rows}, sort_keys=True, allow_nan=False))
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, dest)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return dest


def _read_parts(parts_dir: Path) -> dict[str, dict]:
    """Rows of all part files by run id (first part in name order wins; unreadable parts skipped)."""
    rows: dict[str, dict] = {}
    if not parts_dir.is_dir():
        return rows
    for p in sorted(parts_dir.glob(".part-*.tmp")):   # leftovers of a killed writer
        p.unlink(missing_ok=True)
    for p in sorted(parts_dir.glob("part-*.json")):
        try:
            data = json.loads(p.read_text(encoding="utf-8"))
            part_rows = data["rows"]
        except (OSError, ValueError, KeyError, TypeError):
            continue   # its runs are simply redone
        for r in part_rows:
            if isinstance(r, dict) and isinstance(r.get("run_id"), str):
                rows.setdefault(r["run_id"], r)
    return rows


def _check_state(out: Path, run_fn_name: str) -> None:
    state = out / "parts" / "state.json"
    if state.exists():
        try:
            old = json.loads(state.read_text(encoding="utf-8")).get("run_fn")
        except (OSError, ValueError, AttributeError):
            old = None
        if old is not None and old != run_fn_name:
            raise ConfigError(f"output folder {str(out)!r}: holds results of run_fn {old!r}, found "
                              f"run_fn {run_fn_name!r}; use a fresh folder or delete it")
    else:
        state.write_text(json_text({"run_fn": run_fn_name}), encoding="utf-8")


def _fn_name(fn) -> str:
    return f"{getattr(fn, '__module__', '?')}.{getattr(fn, '__qualname__', repr(fn))}"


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
        outputs = {k: v for k, v in old.items() if k not in _ROW_META}
        rows.append({"run_index": item.index, "run_id": item.run_id, "sample": item.sample,
                     "status": old.get("status"), "error": old.get("error"),
                     "non_finite": old.get("non_finite"), **item.inputs,
                     **{k: v for k, v in outputs.items() if k not in item.inputs}})
    output_keys = tuple(sorted({k for r in rows for k in r} - set(_ROW_META) - set(spec.input_keys)))
    meta_cols = tuple(c for c in _ROW_META if c != "sample" or spec.random)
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
    with staged_output(out) as stage:
        stage.write_text("runs.csv", _csv_text(rows, columns))
        stage.write_text("runs.json", json_text(meta))
    return SweepResult(rows=tuple(rows), columns=columns, swept_keys=spec.swept_keys,
                       input_keys=spec.input_keys, output_keys=output_keys, counts=counts,
                       out_dir=out)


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


def _make_client(scheduler, n_workers):
    """(client, cluster-or-None): connect to an address or start a LocalCluster."""
    from distributed import Client, LocalCluster
    if scheduler == "local":
        n = n_workers if n_workers is not None else (os.cpu_count() or 1)
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=":0")
        return Client(cluster), cluster
    try:
        return Client(scheduler, timeout="10s"), None
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError(f"scheduler: expected a reachable Dask scheduler address, found "
                          f"{scheduler!r} ({exc})") from None


def run_sweep(spec: SweepSpec, run_fn: Callable[[dict], dict], *, out_dir, scheduler=None,
              n_workers: int | None = None, progress: bool = True,
              output_descriptions: Mapping[str, str] | None = None,
              command: str = "wmr sweep") -> SweepResult:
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
    progress : bool
        Report progress on stderr.
    output_descriptions : mapping, optional
        Meaning of output columns, written to ``runs.json``.
    command : str
        Command named in the metadata header.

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
        Propagated after the finished batches (in serial mode also the finished runs of the
        current batch) have been saved.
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
    out = check_writable(out_dir)
    parts_dir = out / "parts"
    parts_dir.mkdir(exist_ok=True)
    name = _fn_name(run_fn)
    _check_state(out, name)

    items = spec.runs()
    done = _read_parts(parts_dir)
    pending = [it for it in items if it.run_id not in done]
    n_skipped = len(items) - len(pending)
    batches = _batches(pending, spec.batch_size)
    crashed: dict[str, dict] = {}
    bar = Progress(len(pending), f"sweep {spec.name}"
                   + (f" ({n_skipped} already done)" if n_skipped else ""), enabled=progress)

    def store(rows):
        if rows:
            _write_part(parts_dir, rows)
            done.update((r["run_id"], r) for r in rows)

    if pending and scheduler == "serial":
        for batch in batches:
            rows = []
            try:
                for item in batch:
                    rows.append(_run_one(run_fn, item))
                    bar.update(1)
            finally:   # keep finished runs of an interrupted batch
                store(rows)
    elif pending:
        from distributed import as_completed
        client, cluster = _make_client(scheduler, n_workers)
        futures, finished = [], set()
        try:
            futures = [client.submit(_run_batch, run_fn, b, pure=False) for b in batches]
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
            client.close()
            if cluster is not None:
                cluster.close()
    return _merge(spec, items, done, crashed, out=out, run_fn_name=name,
                  output_descriptions=dict(output_descriptions or {}), command=command,
                  counts_extra={"n_executed": len(pending) - len(crashed), "n_skipped": n_skipped,
                                "n_crashed": len(crashed)})


# ====================================================================== summaries and reports
def _as_rows(table) -> tuple[list[dict], tuple, tuple]:
    """(rows, swept_keys, output_keys) of a SweepResult or a sequence of dicts."""
    if isinstance(table, SweepResult):
        return list(table.rows), table.swept_keys, table.output_keys
    if isinstance(table, (list, tuple)) and all(isinstance(r, Mapping) for r in table):
        rows = [dict(r) for r in table]
        keys = sorted({k for r in rows for k in r} - set(_ROW_META))
        return rows, (), tuple(keys)
    raise WMRTypeError(f"table: expected a SweepResult or a list of dicts, found {type(table).__name__}")


def _finite(values) -> tuple[np.ndarray, int, int]:
    """(finite float array, n_missing, n_non_finite) of numeric-or-None values."""
    arr, missing, nonfin = [], 0, 0
    for v in values:
        if v is None or isinstance(v, (bool, str)):
            missing += 1
        elif isinstance(v, Real):
            if math.isfinite(v):
                arr.append(float(v))
            else:
                nonfin += 1
        else:
            missing += 1
    return np.array(arr, dtype=float), missing, nonfin


def _metric_values(rows, key):
    """(finite values, n_missing, n_non_finite, rows kept) of one metric column.

    A value written empty because it was non-finite (listed in the row's ``non_finite`` column)
    counts as non-finite, not as missing.
    """
    vals, kept, missing, nonfin = [], [], 0, 0
    for r in rows:
        v = r.get(key)
        if isinstance(v, Real) and not isinstance(v, bool):
            if math.isfinite(v):
                vals.append(float(v))
                kept.append(r)
            else:
                nonfin += 1
        elif v is None and key in str(r.get("non_finite") or "").split(";"):
            nonfin += 1
        else:
            missing += 1
    return np.array(vals, dtype=float), missing, nonfin, kept


def _is_numeric_column(rows, key) -> bool:
    vals = [r.get(key) for r in rows if r.get(key) is not None]
    return bool(vals) and all(isinstance(v, Real) and not isinstance(v, bool) for v in vals)


def _groups(rows, key, ok, max_levels=12, n_bins=8) -> list[dict]:
    """Success rate per value (few distinct values) or per equal-width bin of ``key``."""
    vals = [r.get(key) for r in rows]
    distinct = {canonical_json(v): v for v in vals if v is not None}
    numeric = _is_numeric_column(rows, key)
    out = []
    if len(distinct) <= max_levels or not numeric:
        order = sorted(distinct.values(), key=lambda v: (type(v).__name__, v))
        for level in order:
            sel = [i for i, v in enumerate(vals) if v is not None and canonical_json(v) == canonical_json(level)]
            n_ok = sum(ok[i] for i in sel)
            out.append({"label": _fmt(level), "value": level, "n": len(sel), "n_ok": n_ok,
                        "success_rate": n_ok / len(sel)})
        return out
    x, _, _ = _finite(vals)
    lo, hi = float(x.min()), float(x.max())
    edges = np.linspace(lo, hi, n_bins + 1)
    for b in range(n_bins):
        a, c = edges[b], edges[b + 1]
        sel = [i for i, v in enumerate(vals) if isinstance(v, Real) and math.isfinite(v)
               and (a <= v < c or (b == n_bins - 1 and v == c))]
        if not sel:
            continue
        n_ok = sum(ok[i] for i in sel)
        out.append({"label": f"[{_fmt(a)}, {_fmt(c)}{']' if b == n_bins - 1 else ')'}",
                    "low": float(a), "high": float(c), "n": len(sel), "n_ok": n_ok,
                    "success_rate": n_ok / len(sel)})
    return out


def summarize(table, *, success_key: str = "status", metrics: Sequence[str] | None = None,
              swept_keys: Sequence[str] | None = None) -> dict:
    """Counts, success rates and metric statistics of a sweep table.

    Parameters
    ----------
    table : SweepResult or list of dict
        The rows.
    success_key : str
        Column whose value ``"ok"`` (or ``True``) marks a successful run.
    metrics : sequence of str, optional
        Numeric columns to describe (default: all numeric output columns).
    swept_keys : sequence of str, optional
        Parameters for the success-rate breakdown (default: the table's swept keys).

    Returns
    -------
    dict
        ``n_runs``, ``n_ok``, ``n_failed``, ``success_rate`` (None for an empty table),
        ``status_counts``, ``metrics`` (per column over successful runs: ``n``, ``n_missing``,
        ``n_non_finite``, and ``min``/``max``/``mean``/``median``/``p90`` when ``n > 0``) and
        ``by_parameter`` (per swept key: list of groups with ``label``, ``n``, ``n_ok``,
        ``success_rate``).  Every number is finite.
    """
    rows, default_swept, default_out = _as_rows(table)
    ok = [r.get(success_key) in ("ok", True) for r in rows]
    metrics = list(metrics) if metrics is not None else [
        k for k in default_out if _is_numeric_column(rows, k)]
    swept = list(swept_keys) if swept_keys is not None else list(default_swept)
    status: dict[str, int] = {}
    for r in rows:
        s = str(r.get(success_key))
        status[s] = status.get(s, 0) + 1
    ok_rows = [r for r, good in zip(rows, ok) if good]
    stats = {}
    for m in metrics:
        x, missing, nonfin, _ = _metric_values(ok_rows, m)
        st = {"n": int(x.size), "n_missing": missing, "n_non_finite": nonfin}
        if x.size:
            st.update(min=float(x.min()), max=float(x.max()), mean=float(x.mean()),
                      median=float(np.median(x)), p90=float(np.percentile(x, 90)))
        stats[m] = st
    n_ok = sum(ok)
    return {"n_runs": len(rows), "n_ok": n_ok, "n_failed": len(rows) - n_ok,
            "success_rate": (n_ok / len(rows)) if rows else None,
            "status_counts": dict(sorted(status.items())), "metrics": stats,
            "by_parameter": {k: _groups(rows, k, ok) for k in swept}}


def _fmt(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, Real):
        x = float(v)
        if not math.isfinite(x):
            return "–"
        return str(int(v)) if isinstance(v, Integral) else f"{x:.6g}"
    return str(v)


def _md_cell(v) -> str:
    return _fmt(v).replace("|", "\\|").replace("\n", " ")


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def write_report(table, out_dir, *, metrics: Sequence[str] | None = None,
                 worst_key: str | None = None, higher_is_worse: bool = True, worst_n: int = 10,
                 success_key: str = "status", title: str | None = None,
                 command: str = "wmr sweep report") -> list[Path]:
    """Write ``sweep.md`` and PNG plots of a sweep table.

    Plots: ``status.png`` (run count per status and success rate), ``hist_<metric>.png`` for
    every metric with finite values, ``success_vs_<param>.png`` (success rate vs each swept
    parameter: per value, or per bin for continuous parameters).  ``sweep.md`` lists the counts,
    metric statistics, the worst cases by ``worst_key`` and the first failed runs.  Missing or
    non-finite metric values are dropped and their number is stated.

    Parameters
    ----------
    table : SweepResult or list of dict
        The rows.
    out_dir : str or os.PathLike
        Output folder (may be the sweep folder).  Files appear only if all were produced.
    metrics : sequence of str, optional
        Numeric columns to plot (default: all numeric output columns).
    worst_key : str, optional
        Metric ranking the worst cases (default: the first metric).
    higher_is_worse : bool
        Ranking direction of ``worst_key``.
    worst_n : int
        Number of worst cases and failed runs listed.
    success_key : str
        Column marking success (value ``"ok"``).
    title : str, optional
        Report title.
    command : str
        Command named in the header.

    Returns
    -------
    list of pathlib.Path
        The files written.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows, swept, _ = _as_rows(table)
    summ = summarize(table, success_key=success_key, metrics=metrics)
    metric_names = list(summ["metrics"])
    if worst_key is None and metric_names:
        worst_key = metric_names[0]
    digest = inputs_hash({"rows": rows, "options": {
        "metrics": metric_names, "worst_key": worst_key, "higher_is_worse": higher_is_worse,
        "worst_n": worst_n, "success_key": success_key, "title": title}})
    png_meta = {"Software": None}
    lines = [commented_header(command, digest, "md"), f"# {title or 'Sweep report'}", ""]
    rate = summ["success_rate"]
    lines += [f"- runs: {summ['n_runs']}", f"- successful (`{success_key}` = ok): {summ['n_ok']}",
              f"- failed: {summ['n_failed']}",
              f"- success rate: {'–' if rate is None else f'{100 * rate:.1f} %'}", "",
              "| status | runs |", "|---|---|"]
    lines += [f"| {_md_cell(s)} | {n} |" for s, n in summ["status_counts"].items()]
    lines.append("")
    written: list[str] = []
    with staged_output(out_dir) as stage:
        # ---- status / success rate
        fig, ax = plt.subplots(figsize=(6, 3.5))
        names = list(summ["status_counts"]) or ["(no runs)"]
        counts = list(summ["status_counts"].values()) or [0]
        ax.bar(range(len(names)), counts,
               color=["tab:green" if n == "ok" else "tab:red" for n in names])
        ax.set_xticks(range(len(names)), names, rotation=20)
        ax.set_ylabel("runs")
        ax.set_title("runs per status, success rate "
                     + ("–" if rate is None else f"{100 * rate:.1f} %"))
        fig.tight_layout()
        fig.savefig(stage.path("status.png"), dpi=100, metadata=png_meta)
        plt.close(fig)
        written.append("status.png")
        lines += ["![runs per status](status.png)", "", "## Metrics (successful runs)", ""]
        if metric_names:
            lines += ["| metric | n | dropped (missing) | dropped (non-finite) | min | median | "
                      "mean | p90 | max |", "|---|---|---|---|---|---|---|---|---|"]
        else:
            lines.append("No numeric metric columns.")
        ok_rows = [r for r in rows if r.get(success_key) in ("ok", True)]
        for m in metric_names:
            st = summ["metrics"][m]
            lines.append(f"| {m} | {st['n']} | {st['n_missing']} | {st['n_non_finite']} | "
                         + " | ".join(_fmt(st.get(k)) for k in ("min", "median", "mean", "p90", "max"))
                         + " |")
        lines.append("")
        for m in metric_names:
            st = summ["metrics"][m]
            x, missing, nonfin, _ = _metric_values(ok_rows, m)
            if not x.size:
                lines.append(f"- `{m}`: no finite value among successful runs, no histogram.")
                continue
            fig, ax = plt.subplots(figsize=(6, 3.5))
            ax.hist(x, bins=min(30, max(5, int(np.sqrt(x.size)))), color="tab:blue")
            ax.set_xlabel(m)
            ax.set_ylabel("runs")
            ax.set_title(f"{m}: {x.size} successful runs"
                         + (f" ({missing + nonfin} dropped: missing/non-finite)" if missing + nonfin else ""))
            fig.tight_layout()
            fname = f"hist_{_safe(m)}.png"
            fig.savefig(stage.path(fname), dpi=100, metadata=png_meta)
            plt.close(fig)
            written.append(fname)
            lines.append(f"![{m}]({fname})")
            lines.append(f"<br>`{m}`: {x.size} values plotted, {missing} missing and {nonfin} "
                         f"non-finite dropped.")
            lines.append("")
        # ---- success rate vs parameters
        if summ["by_parameter"]:
            lines += ["", "## Success rate vs swept parameters", ""]
        for key, groups in summ["by_parameter"].items():
            if not groups:
                lines.append(f"- `{key}`: no values.")
                continue
            fig, ax = plt.subplots(figsize=(6, 3.5))
            ax.bar(range(len(groups)), [100 * g["success_rate"] for g in groups], color="tab:green")
            ax.set_xticks(range(len(groups)), [g["label"] for g in groups], rotation=30, ha="right")
            ax.set_ylim(0, 105)
            ax.set_xlabel(key)
            ax.set_ylabel("success rate [%]")
            ax.set_title(f"success rate vs {key}")
            fig.tight_layout()
            fname = f"success_vs_{_safe(key)}.png"
            fig.savefig(stage.path(fname), dpi=100, metadata=png_meta)
            plt.close(fig)
            written.append(fname)
            lines += [f"![success vs {key}]({fname})", "", f"| {key} | runs | ok | success rate |",
                      "|---|---|---|---|"]
            lines += [f"| {_md_cell(g['label'])} | {g['n']} | {g['n_ok']} | "
                      f"{100 * g['success_rate']:.1f} % |" for g in groups]
            lines.append("")
        # ---- worst cases and failures
        show = ["run_index", "run_id", *swept]
        if worst_key is not None:
            ranked = [(v, r) for r in ok_rows for v in [r.get(worst_key)]
                      if isinstance(v, Real) and not isinstance(v, bool) and math.isfinite(v)]
            ranked.sort(key=lambda t: (-t[0] if higher_is_worse else t[0], t[1].get("run_index", 0)))
            lines += ["", f"## Worst {min(worst_n, len(ranked))} successful runs by `{worst_key}` "
                      f"({'highest' if higher_is_worse else 'lowest'} first)", ""]
            if ranked:
                lines += ["| " + " | ".join(show + [worst_key]) + " |",
                          "|" + "---|" * (len(show) + 1)]
                lines += ["| " + " | ".join(_md_cell(r.get(c)) for c in show) + f" | {_fmt(v)} |"
                          for v, r in ranked[:worst_n]]
            else:
                lines.append("No successful run with a finite value.")
        failed = [r for r in rows if r.get(success_key) not in ("ok", True)]
        lines += ["", f"## Failed runs (first {min(worst_n, len(failed))} of {len(failed)})", ""]
        if failed:
            lines += ["| " + " | ".join(show + ["status", "error"]) + " |",
                      "|" + "---|" * (len(show) + 2)]
            lines += ["| " + " | ".join(_md_cell(r.get(c)) for c in show + [success_key, "error"]) + " |"
                      for r in failed[:worst_n]]
        else:
            lines.append("None.")
        written.insert(0, "sweep.md")
        stage.write_text("sweep.md", "\n".join(lines) + "\n")
    return [Path(out_dir) / f for f in written]


# ====================================================================== scaling benchmark
def benchmark_scaling(run_fn: Callable[[dict], dict], inputs_list: Sequence[dict], *,
                      workers: Sequence[int] = (1, 2), batch_size: int = 1) -> dict:
    """Measure sweep throughput on LocalClusters of different sizes.

    For each worker count a LocalCluster (processes, one thread per worker) is started, every
    worker runs one warm-up run, then all ``inputs_list`` runs are timed (wall clock, from submit
    to the last result).

    Parameters
    ----------
    run_fn : callable
        Top-level ``run_fn(inputs) -> dict``.
    inputs_list : sequence of dict
        Inputs of the timed runs (non-empty).
    workers : sequence of int
        Worker counts to measure.
    batch_size : int
        Runs per task.

    Returns
    -------
    dict
        ``workers``, ``runs_per_s`` (per worker count), ``speedup`` (relative to the first worker
        count), ``efficiency`` (speedup divided by the worker ratio, 1.0 = perfect scaling),
        ``n_runs``, ``n_failed`` (runs whose status was not ok, per worker count), ``n_cores``.
    """
    from distributed import Client, LocalCluster
    inputs_list = [dict(x) for x in inputs_list]
    if not inputs_list:
        raise ConfigError("inputs_list: expected at least one run, found none")
    ws = list(workers)
    if not ws or any(isinstance(w, bool) or not isinstance(w, Integral) or w < 1 for w in ws):
        raise ConfigError(f"workers: expected a non-empty list of integers >= 1, found {workers!r}")
    if isinstance(batch_size, bool) or not isinstance(batch_size, Integral) or batch_size < 1:
        raise ConfigError(f"batch_size: expected an integer >= 1, found {batch_size!r}")
    items = [RunItem(index=i, run_id=f"bench{i}", sample=None, inputs=x)
             for i, x in enumerate(inputs_list)]
    rates, failed = [], []
    for w in ws:
        with LocalCluster(n_workers=w, threads_per_worker=1, processes=True,
                          dashboard_address=":0") as cluster, Client(cluster) as client:
            client.wait_for_workers(w)
            client.run(_warmup, run_fn, inputs_list[0])
            t0 = time.perf_counter()
            futs = client.map(_run_batch, [run_fn] * len(_batches(items, batch_size)),
                              _batches(items, batch_size), pure=False)
            rows = [r for batch in client.gather(futs) for r in batch]
            dt = time.perf_counter() - t0
        rates.append(len(items) / dt if dt > 0 else float(len(items)))
        failed.append(sum(r["status"] != "ok" for r in rows))
    speedup = [r / rates[0] for r in rates]
    efficiency = [s / (w / ws[0]) for s, w in zip(speedup, ws)]
    return {"workers": ws, "runs_per_s": rates, "speedup": speedup, "efficiency": efficiency,
            "n_runs": len(items), "n_failed": failed, "n_cores": os.cpu_count()}
