"""Statistics of paired runs: every controller on the same plant draw and initial state.

The paired Monte Carlo study of ``wmr roa`` runs each sample of its design with every
controller; this module turns such rows into the numbers of its report, with numpy and scipy
only (no run, no file):

* :func:`pair_rows` aligns the rows by sample (the ``sample`` column of the sweep table) and
  checks that the pairing is exact: every controller ran every sample, with the same sampled
  inputs;
* :func:`controller_summary` gives one controller's success with its Wilson interval
  (:func:`~wmr_symbolic.engines.sweep_report.wilson_interval`), the median cost ratio with a
  bootstrap interval, the median convergence time and the peak torque;
* :func:`paired_difference` gives the mean of the paired differences ``a - b`` with a seeded
  percentile bootstrap interval (resampling the samples, so a difference keeps its pair), their
  median, the counts of ``a < b`` and ``a > b``, and the two-sided Wilcoxon signed-rank p-value
  (:func:`signed_rank_test`);
* :func:`bootstrap_interval` (the mean or median of one sample) and :func:`ecdf` (the figure).

Every interval is two-sided at ``confidence`` (default 95 %); a bootstrap interval depends only
on the values, the number of resamples and the seed (``numpy.random.default_rng``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Integral, Real

import numpy as np
from scipy.special import ndtr

from wmr_symbolic.core.errors import ConfigError, ParameterError, WMRTypeError
from wmr_symbolic.engines.sweep_report import wilson_interval

__all__ = ["N_BOOT", "Interval", "PairedDifference", "bootstrap_interval", "signed_rank_test",
           "paired_difference", "ecdf", "pair_rows", "controller_summary", "success_values",
           "metric_values"]

#: Bootstrap resamples of every interval of the paired report.
N_BOOT = 2000

_STATISTICS = {"mean": np.mean, "median": np.median}


def _confidence(confidence) -> float:
    if isinstance(confidence, bool) or not isinstance(confidence, Real) or not 0 < confidence < 1:
        raise ParameterError(f"confidence: expected a number in (0, 1), found {confidence!r}")
    return float(confidence)


def _values(values, name: str) -> np.ndarray:
    a = np.asarray(values, dtype=float)
    if a.ndim != 1 or a.size < 1:
        raise ParameterError(f"{name}: expected a non-empty 1-D sequence of numbers, found shape "
                             f"{a.shape}")
    if not np.isfinite(a).all():
        raise ParameterError(f"{name}: expected finite values, found "
                             f"{a[~np.isfinite(a)][:3].tolist()}")
    return a


def _int(v, name: str, low: int) -> int:
    if isinstance(v, bool) or not isinstance(v, Integral) or v < low:
        raise ParameterError(f"{name}: expected an integer >= {low}, found {v!r}")
    return int(v)


@dataclass(frozen=True, kw_only=True)
class Interval:
    """An estimate with its two-sided interval.

    Attributes
    ----------
    estimate : float
        The statistic of the values.
    low, high : float
        Bounds of the interval (percentile bootstrap, or Wilson for a proportion).
    n : int
        Number of values.
    """

    estimate: float
    low: float
    high: float
    n: int

    def as_dict(self) -> dict:
        return {"estimate": self.estimate, "low": self.low, "high": self.high, "n": self.n}


def bootstrap_interval(values, *, statistic: str = "mean", n_boot: int = N_BOOT, seed: int = 0,
                       confidence: float = 0.95) -> Interval:
    """Percentile bootstrap interval of the mean or median of ``values``.

    Parameters
    ----------
    values : sequence of float, shape (n,)
        Finite values (n >= 1).
    statistic : {"mean", "median"}
    n_boot : int
        Resamples (>= 1), each ``n`` values drawn with replacement.
    seed : int
        Seed of ``numpy.random.default_rng`` (>= 0).
    confidence : float
        Two-sided level in (0, 1).

    Returns
    -------
    Interval
        The statistic of ``values`` and the ``(1 - confidence)/2`` and ``(1 + confidence)/2``
        quantiles of its resampled values.
    """
    a = _values(values, "values")
    if statistic not in _STATISTICS:
        raise ConfigError(f"statistic: expected one of {', '.join(_STATISTICS)}, found "
                          f"{statistic!r}")
    n_boot, seed, c = _int(n_boot, "n_boot", 1), _int(seed, "seed", 0), _confidence(confidence)
    f = _STATISTICS[statistic]
    idx = np.random.default_rng(seed).integers(0, a.size, size=(n_boot, a.size))
    boot = f(a[idx], axis=1)
    low, high = np.quantile(boot, [(1 - c) / 2, (1 + c) / 2])
    return Interval(estimate=float(f(a)), low=float(low), high=float(high), n=int(a.size))


def signed_rank_test(d) -> tuple[float, float, int]:
    """Wilcoxon signed-rank test of the paired differences ``d`` (two-sided, normal approximation).

    Zero differences are dropped (Wilcoxon's convention), tied magnitudes get their average
    rank and the variance its tie correction; no continuity correction.

    Parameters
    ----------
    d : sequence of float, shape (n,)

    Returns
    -------
    (w_plus, p_value, n_used)
        The sum of the ranks of the positive differences, the two-sided p-value
        ``2 Φ(−|z|)`` (1.0 when no difference is non-zero) and the number of non-zero
        differences.
    """
    a = _values(d, "d")
    a = a[a != 0]
    n = a.size
    if n == 0:
        return 0.0, 1.0, 0
    mag = np.abs(a)
    order = np.argsort(mag, kind="stable")
    ranks = np.empty(n)
    sorted_mag = mag[order]
    i = 0
    tie_term = 0.0
    while i < n:           # average ranks of tied magnitudes
        j = i
        while j + 1 < n and sorted_mag[j + 1] == sorted_mag[i]:
            j += 1
        ranks[order[i:j + 1]] = 0.5 * (i + j) + 1.0
        t = j - i + 1
        tie_term += t ** 3 - t
        i = j + 1
    w_plus = float(ranks[a > 0].sum())
    mean = n * (n + 1) / 4.0
    var = n * (n + 1) * (2 * n + 1) / 24.0 - tie_term / 48.0
    if var <= 0:
        return w_plus, 1.0, n
    z = (w_plus - mean) / math.sqrt(var)
    return w_plus, float(2.0 * ndtr(-abs(z))), n


@dataclass(frozen=True, kw_only=True)
class PairedDifference:
    """The paired differences ``a - b`` of two controllers over the samples both have.

    Attributes
    ----------
    mean : Interval
        Mean of ``a - b`` with its percentile bootstrap interval (the samples resampled).
    median : float
        Median of ``a - b``.
    n : int
        Pairs.
    a_lower, b_lower : int
        Pairs with ``a < b`` and with ``b < a``.
    w_plus, p_value : float
        Wilcoxon signed-rank statistic and two-sided p-value (:func:`signed_rank_test`).
    """

    mean: Interval
    median: float
    n: int
    a_lower: int
    b_lower: int
    w_plus: float
    p_value: float

    @property
    def significant(self) -> bool:
        """The interval of the mean difference excludes 0."""
        return self.mean.low > 0 or self.mean.high < 0

    def as_dict(self) -> dict:
        return {"mean": self.mean.as_dict(), "median": self.median, "n": self.n,
                "a_lower": self.a_lower, "b_lower": self.b_lower, "w_plus": self.w_plus,
                "p_value": self.p_value}


def paired_difference(a, b, *, n_boot: int = N_BOOT, seed: int = 0,
                      confidence: float = 0.95) -> PairedDifference:
    """Paired differences ``a - b`` (same length; entry ``i`` of both from the same sample).

    Returns
    -------
    PairedDifference
    """
    a, b = _values(a, "a"), _values(b, "b")
    if a.shape != b.shape:
        raise ParameterError(f"a, b: expected paired values of one length, found {a.size} and "
                             f"{b.size}")
    d = a - b
    w_plus, p, _ = signed_rank_test(d)
    return PairedDifference(mean=bootstrap_interval(d, statistic="mean", n_boot=n_boot, seed=seed,
                                                    confidence=confidence),
                            median=float(np.median(d)), n=int(d.size),
                            a_lower=int(np.sum(d < 0)), b_lower=int(np.sum(d > 0)),
                            w_plus=w_plus, p_value=p)


def ecdf(values) -> tuple[np.ndarray, np.ndarray]:
    """``(x, F)``: the sorted values and the empirical distribution function at them
    (``F[i] = (i + 1) / n``), for a step plot."""
    a = np.sort(_values(values, "values"))
    return a, np.arange(1, a.size + 1) / a.size


# ====================================================================== rows -> paired samples
def _controller_of(row):
    return row.get("controller")


def pair_rows(rows, *, controllers, inputs, group: str | None = None, arm_of=None) -> dict:
    """The rows of each controller (arm) aligned by sample, with the pairing checked.

    Parameters
    ----------
    rows : sequence of dict
        Sweep rows with the columns ``controller``, ``sample`` and ``inputs``.
    controllers : sequence of str
        The arms to align (each must have run every sample).
    inputs : sequence of str
        The sampled inputs; a sample's values must be the same for every arm.
    group : str, optional
        Only the rows whose ``scenario`` is ``group``.
    arm_of : callable, optional
        ``arm_of(row) -> str or None``: the arm of a row (default its ``controller``); rows of
        other arms are left out.

    Returns
    -------
    dict
        arm -> list of rows, entry ``i`` of every list from the same sample (sorted by
        sample index).

    Raises
    ------
    ConfigError
        An arm without rows, a sample missing for one arm or run twice, or a sample whose
        inputs differ between arms (the runs are not paired).
    """
    if isinstance(controllers, str) or not controllers:
        raise WMRTypeError(f"controllers: expected a non-empty sequence of names, found "
                           f"{controllers!r}")
    arm_of = _controller_of if arm_of is None else arm_of
    by: dict = {c: {} for c in controllers}
    for r in rows:
        c = arm_of(r)
        if c not in by or (group is not None and r.get("scenario") != group):
            continue
        s = r.get("sample")
        if s in by[c]:
            raise ConfigError(f"paired rows: expected one run of sample {s} per controller, found "
                              f"two for {c!r}")
        by[c][s] = r
    first = controllers[0]
    samples = sorted(by[first])
    if not samples:
        raise ConfigError(f"paired rows: expected runs of controller {first!r}"
                          + (f" in {group!r}" if group else "") + ", found none")
    for c in controllers[1:]:
        if sorted(by[c]) != samples:
            missing = sorted(set(samples) ^ set(by[c]))[:5]
            raise ConfigError(f"paired rows: expected controller {c!r} to run the samples of "
                              f"{first!r}, found a difference at samples {missing}")
        for s in samples:
            a, b = by[first][s], by[c][s]
            bad = [k for k in inputs if a.get(k) != b.get(k)]
            if bad:
                raise ConfigError(f"paired rows: expected sample {s} to have the same inputs for "
                                  f"{first!r} and {c!r}, found other {', '.join(bad)}")
    return {c: [by[c][s] for s in samples] for c in controllers}


def success_values(rows) -> np.ndarray:
    """1.0 where a row's ``status`` is ``ok``, else 0.0 (shape (n,))."""
    return np.array([1.0 if r.get("status") == "ok" else 0.0 for r in rows])


def metric_values(rows, key: str) -> np.ndarray:
    """A row metric as floats, NaN where the run has none (shape (n,))."""
    out = np.full(len(rows), np.nan)
    for i, r in enumerate(rows):
        v = r.get(key)
        if v is not None and not isinstance(v, bool):
            out[i] = float(v)
    return out


def _finite(a):
    return a[np.isfinite(a)]


def controller_summary(rows, *, cost_key: str = "cost_ratio_lqr", n_boot: int = N_BOOT,
                       seed: int = 0) -> dict:
    """One controller's numbers over its rows.

    Returns
    -------
    dict
        ``n``, ``n_ok`` and ``success`` (an :class:`Interval`: the ok share with its Wilson
        interval), ``cost`` (median of ``cost_key`` over the runs that have one, with a
        bootstrap interval; None when none has), ``n_cost``, ``convergence_time`` (median over
        the ok runs [s], None if none), ``peak_torque`` (median and max over all runs [N m]).
    """
    n = len(rows)
    if n < 1:
        raise ParameterError("rows: expected at least one run, found none")
    k = int(success_values(rows).sum())
    lo, hi = wilson_interval(k, n)
    cost = _finite(metric_values(rows, cost_key))
    tc = _finite(metric_values([r for r in rows if r.get("status") == "ok"], "convergence_time"))
    pk = _finite(metric_values(rows, "peak_torque"))
    return {"n": n, "n_ok": k, "success": Interval(estimate=k / n, low=lo, high=hi, n=n),
            "cost": (bootstrap_interval(cost, statistic="median", n_boot=n_boot, seed=seed)
                     if cost.size else None),
            "n_cost": int(cost.size),
            "convergence_time": float(np.median(tc)) if tc.size else None,
            "peak_torque": ({"median": float(np.median(pk)), "max": float(np.max(pk))}
                            if pk.size else None)}

