"""Specification of a parameter sweep: its TOML layout, the runs it expands to and their identity.

A sweep is described by a TOML specification::

    [sweep]
    name = "robustness"        # required, used in labels and metadata
    seed = 7                   # optional (default 0), seeds the [random] samples
    batch_size = 4             # optional (default 1), runs per Dask task and per part file
    sampling = "sobol"         # optional: "random" (default), "sobol", "halton" or "lhs"
    per_point = true           # optional (default false): new samples at every grid point

    [grid]                     # cartesian product, first key slowest, last key fastest
    L = [0.0, 0.3]
    lam = [0.5, 1.0, 2.0]

    [random]                   # `samples` draws, crossed with every grid point
    samples = 20
    m_G = {dist = "uniform", low = 25.0, high = 35.0}
    mode = {dist = "choice", values = ["adp", "lqr"]}

    [fixed]                    # constants passed to every run
    t_end = 10.0

    [[cases]]                  # optional: an outermost axis of named combinations (not crossed
    mode = "adp"               # among themselves); every case sets the same keys
    L = 0.3
    [[cases]]
    mode = "lqr"
    L = 0.0

Keys are validated against an ``allowed`` mapping given by the caller (name -> type, or
name -> (type, description)); unknown keys are rejected by name with
:class:`~wmr_symbolic.core.errors.ConfigError`.  ``samples`` is a reserved name inside ``[random]``,
and the names of :data:`RESERVED_COLUMNS` are reserved for the columns the engine adds to every row.

Run order and identity
    Run ``index = g * samples + s`` for grid point ``g`` (``itertools.product`` order, the
    ``[[cases]]`` as the slowest axis when given) and random sample ``s``.  By default the same ``samples`` draws are crossed with every grid point;
    with ``per_point = true`` grid point ``g`` gets its own draws, points
    ``j = g * samples + s`` of one design of ``n_grid * samples`` points (so no two runs share a
    draw; the ``sample`` column is then ``j``).

    ``sampling = "random"``: the value of random key ``k`` at point ``j`` is drawn from its own
    stream ``SeedSequence(seed, spawn_key=(j, crc32(k)))``, so it depends only on
    ``(seed, j, k)`` and the key's distribution: not on batching, worker count, ``samples`` or
    the other keys.  ``"sobol"`` (scrambled), ``"halton"`` (scrambled) and ``"lhs"`` (Latin
    hypercube) use :mod:`scipy.stats.qmc`, seeded with ``seed``: one low-discrepancy design over
    all random keys (one dimension per key, in spec order; a ``choice`` key takes value
    ``floor(u * len(values))``), so a point depends on the seed, the random keys and the number
    of points.  Sobol designs are balanced for a power-of-2 number of points.

    Every run has a ``run_id``: the first 16 hex digits of the SHA-256 of its canonical inputs
    (plus a repeat counter when two runs have identical inputs).  Resume is by ``run_id``.

Here live :class:`SweepSpec` (parsing and validation, :meth:`SweepSpec.runs`),
:class:`Distribution` and :class:`RunItem`.  Running a spec is :mod:`.sweep`
(:func:`~wmr_symbolic.engines.sweep.run_sweep`); summaries and reports are :mod:`.sweep_report`.
"""

from __future__ import annotations

import hashlib
import itertools
import math
import zlib
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Mapping

import numpy as np

from wmr_symbolic.core.artifacts import canonical_json
from wmr_symbolic.core.checks import check_keys
from wmr_symbolic.core.errors import ConfigError, WMRTypeError
from wmr_symbolic.core.tomlio import load_toml

__all__ = ["Distribution", "RunItem", "SweepSpec", "RESERVED_COLUMNS", "SAMPLINGS"]

#: Columns the engine adds to every row (in this order), with their meaning (documented in
#: ``runs.json``); they cannot be input keys or output columns.
RESERVED_COLUMNS: dict[str, str] = {
    "run_index": "position of the run in the sweep (grid point * samples + random sample)",
    "run_id": "16 hex digits of the SHA-256 of the run's canonical inputs (identity for resume)",
    "sample": "index of the random sample; with per_point, of the point (grid point * samples + "
              "sample); empty when the spec has no [random] table",
    "status": "'ok', the status returned by run_fn, 'error' (run_fn raised), "
              "'numerical_failure' (run_fn raised NumericalFailure) or 'crashed' (the task died)",
    "error": "error message for a run whose status is not 'ok' (empty otherwise)",
    "non_finite": "';'-separated output columns whose value was NaN/inf and was written empty",
}
_DISTS = ("uniform", "choice")
#: Sampling designs of the [random] keys (``[sweep] sampling``).
SAMPLINGS = ("random", "sobol", "halton", "lhs")
_TYPES = {float: "float", int: "int", bool: "bool", str: "str"}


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

    def from_unit(self, u: float):
        """The value at quantile ``u`` in [0, 1) (for low-discrepancy designs)."""
        if self.kind == "uniform":
            return float(self.low + u * (self.high - self.low))
        return self.values[min(int(u * len(self.values)), len(self.values) - 1)]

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
    sampling : str
        Design of the random samples, one of :data:`SAMPLINGS`.
    per_point : bool
        Draw new samples for every grid point instead of crossing one set with the grid.
    fixed : tuple of (str, value)
        Constant inputs.
    cases : tuple of tuple of (str, value)
        The ``[[cases]]`` axis: combinations of input values, each setting the same keys, taken
        as a whole (the slowest axis; empty: none).
    key_info : tuple of (str, str, str)
        ``(name, type, description)`` of every key used, for documentation.
    """

    name: str
    seed: int = 0
    batch_size: int = 1
    grid: tuple = ()
    random: tuple = ()
    samples: int = 1
    sampling: str = "random"
    per_point: bool = False
    fixed: tuple = ()
    cases: tuple = ()
    key_info: tuple = ()

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.strip():
            raise ConfigError(f"[sweep] name: expected a non-empty string, found {self.name!r}")
        for label, value, low in (("seed", self.seed, 0), ("batch_size", self.batch_size, 1),
                                  ("samples", self.samples, 1)):
            if isinstance(value, bool) or not isinstance(value, Integral) or value < low:
                raise ConfigError(f"{label}: expected an integer >= {low}, found {value!r}")
        if self.sampling not in SAMPLINGS:
            raise ConfigError(f"[sweep] sampling: expected one of {', '.join(map(repr, SAMPLINGS))}, "
                              f"found {self.sampling!r}")
        if not isinstance(self.per_point, bool):
            raise ConfigError(f"[sweep] per_point: expected true or false, found {self.per_point!r}")
        if not self.grid and not self.random and not self.cases:
            raise ConfigError(f"sweep {self.name!r}: expected at least one [grid], [random] or "
                              f"[[cases]] key, found none (nothing to sweep)")
        case_keys = [tuple(k for k, _ in c) for c in self.cases]
        if any(k != case_keys[0] for k in case_keys) or (case_keys and not case_keys[0]):
            raise ConfigError(f"sweep {self.name!r}: [[cases]]: expected every case to set the "
                              f"same non-empty keys, found {[list(k) for k in case_keys]}")
        if len(set(map(canonical_json, self.cases))) != len(self.cases):
            raise ConfigError(f"sweep {self.name!r}: [[cases]]: expected distinct cases, found "
                              f"duplicates")
        if not self.random and self.samples != 1:
            raise ConfigError(f"sweep {self.name!r}: samples = {self.samples} given without any "
                              f"[random] key")
        for key, values in self.grid:
            if not values:
                raise ConfigError(f"[grid] {key}: expected a non-empty list of values, found []")
        names = ([k for k, _ in self.grid] + [k for k, _ in self.random]
                 + [k for k, _ in self.fixed] + list(case_keys[0] if case_keys else ()))
        dup = sorted({k for k in names if names.count(k) > 1})
        if dup:
            raise ConfigError(f"sweep {self.name!r}: key(s) {', '.join(map(repr, dup))} appear in "
                              f"more than one of [grid], [random], [fixed], [[cases]]")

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
            Tables ``sweep``, ``grid``, ``random``, ``fixed`` and the list of tables ``cases``.
        allowed : mapping
            Allowed input keys, see :meth:`from_toml`.
        source : str
            Name of the source used in error messages.

        Returns
        -------
        SweepSpec
        """
        types = _parse_allowed(allowed)
        check_keys(data, ("sweep", "grid", "random", "fixed", "cases"), source, what="section")
        sweep = _table(data, "sweep", source)
        check_keys(sweep, ("name", "seed", "batch_size", "sampling", "per_point"),
                   f"{source}: [sweep]")
        if "name" not in sweep:
            raise ConfigError(f"{source}: [sweep] name: expected a string, found no name")

        def check_key(section, key):
            check_keys({key: None}, types, f"{source}: [{section}]")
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

        cases = []
        raw_cases = data.get("cases", [])
        if not isinstance(raw_cases, list) or not all(isinstance(c, Mapping) for c in raw_cases):
            raise ConfigError(f"{source}: [[cases]]: expected a list of tables, found "
                              f"{type(raw_cases).__name__} {raw_cases!r}")
        for i, case in enumerate(raw_cases):
            cases.append(tuple((key, _coerce(value, check_key("cases", key),
                                             f"{source}: [[cases]] {i} {key}"))
                               for key, value in case.items()))

        used = ([k for k, _ in cases[0]] if cases else []) + [k for k, _ in grid] \
            + [k for k, _ in random] + [k for k, _ in fixed]
        key_info = tuple((k, _TYPES[types[k][0]], types[k][1]) for k in used)
        kwargs = {k: sweep[k] for k in ("seed", "batch_size", "sampling", "per_point")
                  if k in sweep}
        try:
            return cls(name=sweep["name"], grid=tuple(grid), random=tuple(random),
                       samples=1 if samples is None else samples, fixed=tuple(fixed),
                       cases=tuple(cases), key_info=key_info, **kwargs)
        except ConfigError as exc:
            raise ConfigError(f"{source}: {exc}") from None

    # ------------------------------------------------------------------ views
    @property
    def case_keys(self) -> tuple[str, ...]:
        """The keys every ``[[cases]]`` entry sets (empty without cases)."""
        return tuple(k for k, _ in self.cases[0]) if self.cases else ()

    @property
    def swept_keys(self) -> tuple[str, ...]:
        """Case keys, grid keys, then random keys (in spec order)."""
        return self.case_keys + tuple(k for k, _ in self.grid) + tuple(k for k, _ in self.random)

    @property
    def input_keys(self) -> tuple[str, ...]:
        """All input keys: grid, random, fixed."""
        return self.swept_keys + tuple(k for k, _ in self.fixed)

    @property
    def n_grid(self) -> int:
        """Number of grid points, the cases times the ``[grid]`` points (1 without either)."""
        return max(len(self.cases), 1) * math.prod(len(v) for _, v in self.grid)

    @property
    def n_runs(self) -> int:
        """Number of runs (grid points x samples)."""
        return self.n_grid * self.samples

    def to_dict(self) -> dict:
        """The specification as JSON-compatible nested dicts (the TOML layout)."""
        out = {"sweep": {"name": self.name, "seed": self.seed, "batch_size": self.batch_size}}
        if self.sampling != "random":
            out["sweep"]["sampling"] = self.sampling
        if self.per_point:
            out["sweep"]["per_point"] = True
        if self.grid:
            out["grid"] = {k: list(v) for k, v in self.grid}
        if self.random:
            out["random"] = {"samples": self.samples, **{k: d.as_dict() for k, d in self.random}}
        if self.fixed:
            out["fixed"] = dict(self.fixed)
        if self.cases:
            out["cases"] = [dict(c) for c in self.cases]
        return out

    def with_values(self, key: str, values, *, allowed: Mapping, source: str) -> tuple:
        """This spec with the values of input ``key`` replaced.

        Parameters
        ----------
        key : str
            An allowed input key (it must not be one of the ``[[cases]]`` keys).
        values : sequence
            New values: a ``[fixed]`` key for one value, else the first (slowest) ``[grid]``
            axis.
        allowed : mapping
            Allowed input keys, as for :meth:`from_toml`.
        source : str
            Name used in error messages.

        Returns
        -------
        (SweepSpec, list)
            The new spec and the values it replaced (empty when the spec did not set ``key``).

        Raises
        ------
        ConfigError
            ``key`` is a case key, or a new value is bad.
        """
        if key in self.case_keys:
            raise ConfigError(f"{source}: [[cases]] {key}: expected no {key} in the cases (its "
                              f"values are replaced), found one")
        values = list(values)
        if not values:
            raise ConfigError(f"{source}: {key}: expected one or more values, found none")
        data = self.to_dict()
        replaced = []
        for section in ("grid", "random", "fixed"):
            old = data.get(section, {}).pop(key, None)
            if old is None:
                continue
            replaced = (old if isinstance(old, list) else
                        list(old.get("values", [])) if isinstance(old, dict) else [old])
            if section == "random" and set(data["random"]) == {"samples"}:
                data.pop("random")
        if len(values) == 1:
            data["fixed"] = {key: values[0], **data.get("fixed", {})}
        else:
            data["grid"] = {key: values, **data.get("grid", {})}
        return type(self).from_mapping(data, allowed=allowed, source=source), replaced

    @property
    def n_points(self) -> int:
        """Number of distinct random points: ``samples``, or ``n_grid * samples`` per point."""
        return self.samples * (self.n_grid if self.per_point else 1)

    def random_sample(self, s: int) -> dict:
        """Values of the random keys at point ``s`` (``sampling = "random"``: depends only on
        seed, s and each key; otherwise point ``s`` of the seeded design of :attr:`n_points`)."""
        if isinstance(s, bool) or not isinstance(s, Integral) or s < 0 or (
                self.sampling != "random" and s >= self.n_points):
            limit = "" if self.sampling == "random" else f" below {self.n_points}"
            raise ConfigError(f"sample: expected an integer >= 0{limit}, found {s!r}")
        if self.sampling != "random":
            return self._design()[int(s)]
        out = {}
        for key, dist in self.random:
            seq = np.random.SeedSequence(self.seed, spawn_key=(int(s), zlib.crc32(key.encode())))
            out[key] = dist.draw(np.random.default_rng(seq))
        return out

    def _design(self) -> list[dict]:
        """All points of the low-discrepancy design (scipy.stats.qmc), cached on the spec."""
        cached = self.__dict__.get("_design_cache")
        if cached is not None:
            return cached
        import warnings

        from scipy.stats import qmc
        d, n = len(self.random), self.n_points
        rng = np.random.default_rng(np.random.SeedSequence(self.seed))
        if self.sampling == "sobol":
            engine = qmc.Sobol(d, scramble=True, seed=rng)
        elif self.sampling == "halton":
            engine = qmc.Halton(d, scramble=True, seed=rng)
        else:
            engine = qmc.LatinHypercube(d, seed=rng)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)   # Sobol balance warning (n not 2^m)
            u = engine.random(n)
        pts = [{key: dist.from_unit(float(u[j, i])) for i, (key, dist) in enumerate(self.random)}
               for j in range(n)]
        object.__setattr__(self, "_design_cache", pts)
        return pts

    def runs(self) -> list[RunItem]:
        """All runs in index order, each with its ``run_id`` and inputs."""
        grid_keys = [k for k, _ in self.grid]
        if self.random and not self.per_point:
            shared = [self.random_sample(s) for s in range(self.samples)]
        fixed = dict(self.fixed)
        seen: dict[str, int] = {}
        items = []
        cases = [dict(c) for c in self.cases] or [{}]
        points = ({**case, **dict(zip(grid_keys, point))} for case in cases
                  for point in itertools.product(*(v for _, v in self.grid)))
        for g, point in enumerate(points):
            for s in range(self.samples):
                j = g * self.samples + s if self.per_point else s
                rnd = ({} if not self.random else
                       self.random_sample(j) if self.per_point else shared[s])
                inputs = {**point, **rnd, **fixed}
                run_id = _run_id(inputs, seen)
                items.append(RunItem(index=len(items), run_id=run_id,
                                     sample=j if self.random else None, inputs=inputs))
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
        if name in RESERVED_COLUMNS or name == "samples":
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
    check_keys(dist, expected, f"{where}: dist {kind!r}")
    missing = sorted(expected - set(dist))
    if missing:
        raise ConfigError(f"{where}: dist {kind!r} expects keys {', '.join(sorted(expected))}; "
                          f"missing {', '.join(map(repr, missing))}")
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
