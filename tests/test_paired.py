"""Statistics of the paired study (wmr_symbolic.studies.paired) and the ablation's observer switch."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from wmr_symbolic.core.errors import ConfigError, ParameterError
from wmr_symbolic.studies import paired


def _rows(statuses, costs=None):
    return [{"status": s, "cost_ratio_lqr": None if costs is None else costs[i],
             "peak_torque": 1.0, "convergence_time": 1.0} for i, s in enumerate(statuses)]


@pytest.mark.parametrize("k, n, low, high", [
    # Newcombe (1998), Stat. Med. 17, 857-872, Table I, method 3 (Wilson score, no correction)
    (81, 263, 0.2553, 0.3662),
    (15, 148, 0.0624, 0.1605),
    (0, 20, 0.0, 0.1611),
])
def test_success_interval_is_the_textbook_wilson_interval(k, n, low, high):
    m = paired.controller_summary(_rows(["ok"] * k + ["not_converged"] * (n - k)))
    assert (m["n"], m["n_ok"]) == (n, k)
    assert m["success"].estimate == pytest.approx(k / n)
    assert m["success"].low == pytest.approx(low, abs=5e-5)
    assert m["success"].high == pytest.approx(high, abs=5e-5)
    ci = stats.binomtest(k, n).proportion_ci(method="wilson")
    assert (m["success"].low, m["success"].high) == pytest.approx((ci.low, ci.high), abs=1e-12)


def test_bootstrap_interval_covers_a_known_mean_difference():
    rng = np.random.default_rng(1)
    base = rng.normal(2.0, 1.0, 400)
    a = base + 0.5 + rng.normal(0.0, 0.3, 400)     # true paired mean difference 0.5
    d = paired.paired_difference(a, base, seed=3)
    assert d.mean.low < 0.5 < d.mean.high
    assert d.mean.low > 0.4 and d.mean.high < 0.6     # se 0.015: the interval is narrow
    # P(a - b < 0) = P(N(0.5, 0.3) < 0) = 4.8 %: about 381 of 400 pairs have a > b
    assert d.significant and 360 < d.b_lower < 400 and d.p_value < 1e-10
    # the same seed gives the same interval; no difference gives an interval holding 0
    assert paired.paired_difference(a, base, seed=3).mean == d.mean
    null = paired.paired_difference(base + rng.normal(0.0, 0.3, 400), base, seed=3)
    assert null.mean.low < 0 < null.mean.high and not null.significant


def test_bootstrap_coverage_is_near_its_level():
    """Over 200 data sets of 60 values the 95 % interval of the mean covers the true mean in
    about 95 % of them (binomial spread of 200 trials: 0.90-0.99)."""
    rng = np.random.default_rng(7)
    hits = 0
    for i in range(200):
        x = rng.exponential(1.0, 60)       # skewed: true mean 1
        iv = paired.bootstrap_interval(x, n_boot=400, seed=i)
        hits += iv.low < 1.0 < iv.high
    assert 0.88 <= hits / 200 <= 0.99


def test_median_interval_and_its_checks():
    iv = paired.bootstrap_interval([1.0, 2.0, 3.0, 4.0, 100.0], statistic="median", seed=0)
    assert iv.estimate == 3.0 and iv.low >= 1.0 and iv.high <= 100.0 and iv.n == 5
    with pytest.raises(ConfigError, match="statistic"):
        paired.bootstrap_interval([1.0], statistic="mode")
    with pytest.raises(ParameterError, match="finite"):
        paired.bootstrap_interval([1.0, float("nan")])
    with pytest.raises(ParameterError, match="confidence"):
        paired.bootstrap_interval([1.0, 2.0], confidence=1.0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_signed_rank_test_equals_scipy(seed):
    rng = np.random.default_rng(seed)
    d = np.round(rng.normal(0.3, 1.0, 60), 1)      # rounding makes ties and zeros
    assert (d == 0).any() and len(np.unique(np.abs(d))) < len(d)
    w_plus, p, n = paired.signed_rank_test(d)
    ref = stats.wilcoxon(d, zero_method="wilcox", correction=False, method="approx")
    nz = d[d != 0]
    assert n == nz.size
    assert min(w_plus, n * (n + 1) / 2 - w_plus) == pytest.approx(ref.statistic, rel=1e-12)
    assert p == pytest.approx(ref.pvalue, rel=1e-10)
    assert paired.signed_rank_test(np.zeros(5)) == (0.0, 1.0, 0)


def test_pairing_is_checked():
    rows = [{"controller": c, "sample": s, "slip_scale": float(s), "status": "ok"}
            for c in ("paper", "lqr") for s in range(3)]
    al = paired.pair_rows(rows, controllers=("paper", "lqr"), inputs=["slip_scale"])
    assert [r["sample"] for r in al["lqr"]] == [0, 1, 2]
    bad = [dict(r) for r in rows]
    bad[4]["slip_scale"] = 9.0
    with pytest.raises(ConfigError, match="same inputs"):
        paired.pair_rows(bad, controllers=("paper", "lqr"), inputs=["slip_scale"])
    with pytest.raises(ConfigError, match="run the samples"):
        paired.pair_rows(rows[:5], controllers=("paper", "lqr"), inputs=["slip_scale"])
    with pytest.raises(ConfigError, match="found none"):
        paired.pair_rows(rows, controllers=("learned", "lqr"), inputs=["slip_scale"])


def test_cost_median_skips_stopped_runs():
    m = paired.controller_summary(_rows(["ok", "ok", "non_finite_state"], [1.0, 3.0, None]))
    assert m["n_cost"] == 2 and m["cost"].estimate == 2.0 and m["n_ok"] == 2
    assert paired.controller_summary(_rows(["torque_bound"]))["cost"] is None


def test_observer_off_leaves_no_estimate(build_cache):
    """``observer = false`` (OBSERVER_OFF_GAIN = 0, the observer switched off): the observer
    state eta, and with it d_hat = eta + 0 rho1(x), stays exactly at 0 over a disturbed run,
    where the observer on estimates a disturbance of order 1 N m; a negative gain is refused."""
    from wmr_symbolic.robot.batch import compile_key
    from wmr_symbolic.studies.robustness import (
        OBSERVER_OFF_GAIN,
        batched_loop,
        scenario_config,
    )
    eta = {}
    for on in (True, False):
        cfg, jit = scenario_config({"scenario": "circle_disturbed", "t_final": 4.0,
                                    "observer": on, "tau_d_scale": 3.0})
        assert (cfg.controller.observer_gain == OBSERVER_OFF_GAIN) is (not on)
        loop = batched_loop(compile_key(cfg), "paper", jit, build_cache)
        res = loop.simulate(configs=[cfg], t_final=4.0)
        assert res.status[0] == "ok"
        eta[on] = float(np.abs(res.z_final[0][loop.layout.eta]).max())
    assert OBSERVER_OFF_GAIN == 0.0 and eta[False] == 0.0
    assert eta[True] > 0.1
    from wmr_symbolic.robot.scenarios import ControllerSettings
    with pytest.raises(ParameterError, match=r"controller.observer_gain: expected a value >= 0"):
        ControllerSettings(observer_gain=-1.0)
