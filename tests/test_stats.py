"""jaxbal.stats against scipy.stats: intervals, exact McNemar, geometric medians, bootstrap,
Pareto fronts."""

from __future__ import annotations

import math
import re

import jax
import numpy as np
import pytest
from scipy import stats as ss

from jaxbal import stats
from jaxbal.optimise import gains as og

COUNTS = [(40, 1074), (0, 50), (152, 4096), (50, 50), (1, 1), (3, 7), (3549, 4000), (2282, 4000)]


@pytest.mark.parametrize("k, n", COUNTS)
@pytest.mark.parametrize("level", [0.95, 0.99, 0.5])
def test_wilson_and_clopper_pearson_intervals_are_scipys(k, n, level):
    """Both intervals equal scipy's binomtest(k, n).proportion_ci (method wilson / exact)."""
    w = ss.binomtest(k, n).proportion_ci(level, method="wilson")
    e = ss.binomtest(k, n).proportion_ci(level, method="exact")
    assert stats.wilson_interval(k, n, level) == pytest.approx((w.low, w.high), abs=1e-12)
    assert stats.clopper_pearson_interval(k, n, level) == pytest.approx((e.low, e.high),
                                                                        abs=1e-10)


def test_clopper_pearson_covers_at_least_its_level():
    """The exact interval's coverage is >= 95 % at every true p (here: a grid of p, the exact
    binomial probability of the k whose interval holds p), while Wilson's dips below it."""
    n = 30
    ks = np.arange(n + 1)
    cp = [stats.clopper_pearson_interval(int(k), n) for k in ks]
    wi = [stats.wilson_interval(int(k), n) for k in ks]
    worst_cp, worst_w = 1.0, 1.0
    for p in np.linspace(0.01, 0.99, 197):
        pmf = ss.binom.pmf(ks, n, p)
        worst_cp = min(worst_cp, sum(w for w, (lo, hi) in zip(pmf, cp, strict=True) if lo <= p <= hi))
        worst_w = min(worst_w, sum(w for w, (lo, hi) in zip(pmf, wi, strict=True) if lo <= p <= hi))
    assert worst_cp >= 0.95 - 1e-12
    assert worst_w < 0.95


def test_interval_inputs_are_checked():
    for bad in ((5, 3), (-1, 3), (1, 0), (1.5, 3), (True, 3)):
        with pytest.raises(ValueError, match="k = |n = "):
            stats.wilson_interval(*bad)
        with pytest.raises(ValueError, match="k = |n = "):
            stats.clopper_pearson_interval(*bad)
    with pytest.raises(ValueError, match="level = 1.0"):
        stats.wilson_interval(3, 10, 1.0)


@pytest.mark.parametrize("b, c", [(40, 26), (0, 5), (7, 7), (1, 0), (12, 30), (600, 540)])
def test_exact_mcnemar_is_scipys_binomial_test(b, c):
    """The exact McNemar p is scipy's two-sided binomial test of b in b + c at 1/2 (40/26:
    0.109, where the uncorrected chi-square approximation gives 0.085)."""
    ref = ss.binomtest(b, b + c, 0.5).pvalue
    assert stats.mcnemar_exact_p(b, c) == pytest.approx(ref, rel=1e-10)
    assert og.mcnemar_exact_p(b, c) == stats.mcnemar_exact_p(b, c)   # the optimiser's name
    if (b, c) == (40, 26):
        assert stats.mcnemar_exact_p(b, c) == pytest.approx(0.109, abs=5e-4)
        chi2 = ss.chi2.sf((b - c) ** 2 / (b + c), 1)
        assert chi2 == pytest.approx(0.085, abs=5e-4) and chi2 < stats.mcnemar_exact_p(b, c)
    assert stats.mcnemar_exact_p(0, 0) == 1.0
    with pytest.raises(ValueError, match="b = -1"):
        stats.mcnemar_exact_p(-1, 3)


def test_mcnemar_counts_the_discordant_draws():
    rng = np.random.default_rng(3)
    a, r = rng.random(1000) < 0.72, rng.random(1000) < 0.70
    out = stats.mcnemar(a, r)
    assert (out.only_first, out.only_second) == (int((a & ~r).sum()), int((~a & r).sum()))
    assert out.p_value == pytest.approx(
        ss.binomtest(out.only_first, out.only_first + out.only_second).pvalue, rel=1e-12)
    assert stats.mcnemar(a, a) == (0, 0, 1.0)
    with pytest.raises(ValueError, match="same draws"):
        stats.mcnemar(a, r[:10])


def test_geometric_count_median_is_scipys_geometric_median():
    for p in (0.5, 0.2, 0.037, 0.0341, 0.005, 1e-4, 0.9999):
        n = stats.geometric_count_median(p)
        assert ss.geom.cdf(n, p) >= 0.5 > ss.geom.cdf(n - 1, p)
        assert n == ss.geom.median(p)
    assert stats.geometric_count_median(1.0) == 1
    assert stats.geometric_count_median(0.0) == math.inf
    # median 20 needs p at most 1 - 2^(-1/19) = 3.585 %: just above it the median is 19
    assert stats.geometric_count_median(0.0358) == 20
    assert stats.geometric_count_median(0.0359) == 19
    with pytest.raises(ValueError, match="probability"):
        stats.geometric_count_median(1.5)


def test_bootstrap_ratio_interval_agrees_with_scipys_percentile_bootstrap():
    """Same statistic (ratio of medians of two independent samples), scipy.stats.bootstrap's
    percentile method: the ends agree to the resampling noise (2 %)."""
    rng = np.random.default_rng(0)
    num, den = rng.geometric(0.05, 40).astype(float), rng.geometric(0.4, 40).astype(float)
    lo, hi = stats.bootstrap_median_ratio_interval(num, den, n_boot=40000, seed=1)
    ref = ss.bootstrap((num, den), lambda a, b, axis=-1: np.median(a, axis) / np.median(b, axis),
                       n_resamples=40000, method="percentile", random_state=2, vectorized=True)
    ci = ref.confidence_interval
    assert lo == pytest.approx(ci.low, rel=0.02) and hi == pytest.approx(ci.high, rel=0.02)
    point = np.median(num) / np.median(den)
    assert lo <= point <= hi
    # reproducible from its seed
    assert stats.bootstrap_median_ratio_interval(num, den, n_boot=40000, seed=1) == (lo, hi)
    with pytest.raises(ValueError, match="den 0 values"):
        stats.bootstrap_median_ratio_interval(num, [])


@pytest.mark.parametrize("n", [6, 7, 10, 22, 29, 64, 101])
def test_median_interval_is_scipys_quantile_test_interval(n):
    x = np.random.default_rng(n).normal(size=n)
    ref = ss.quantile_test(x, q=np.median(x), p=0.5).confidence_interval(0.95)
    assert stats.median_interval(x) == (ref.low, ref.high)
    ref = ss.quantile_test(x, q=np.median(x), p=0.5).confidence_interval(0.8)
    assert stats.median_interval(x, 0.8) == (ref.low, ref.high)


def test_median_interval_covers_at_least_its_level_and_refuses_bad_samples():
    """Over 4000 samples of 20 exponential draws the interval holds the true median (ln 2) at
    least 95 % of the time (exact coverage 95.9 %; binomial 99.9 % lower bound); a sample of 5
    cannot reach 95 %, and the whole line is returned."""
    rng = np.random.default_rng(0)
    hits = sum(lo <= math.log(2) <= hi for lo, hi in
               (stats.median_interval(rng.exponential(size=20)) for _ in range(4000)))
    assert hits >= ss.binom.ppf(0.001, 4000, 1 - 2 * ss.binom.cdf(5, 20, 0.5))
    assert stats.median_interval([1, 2, 3, 4, 5]) == (-math.inf, math.inf)
    for bad in ([], [1.0, float("nan")]):
        with pytest.raises(ValueError, match="finite"):
            stats.median_interval(bad)


def test_pareto_front_keeps_exactly_the_non_dominated_entries():
    """Against a brute-force check on random scores, and a hand-made case: an entry stays
    unless another is at least as good on both (higher success, shorter settling) and better
    on one; ties on both are kept."""
    succ = [0.70, 0.74, 0.80, 0.74, 0.60, 0.80]
    med = [1.00, 1.10, 1.50, 1.20, 1.00, 1.60]
    assert stats.pareto_front(succ, med) == [0, 1, 2]
    assert stats.pareto_front([0.5, 0.5], [1.0, 1.0]) == [0, 1]
    rng = np.random.default_rng(5)
    u, d = rng.integers(0, 6, 60) / 5, rng.integers(0, 6, 60) / 5
    brute = [i for i in range(60)
             if not any(u[j] >= u[i] and d[j] <= d[i] and (u[j] > u[i] or d[j] < d[i])
                        for j in range(60))]
    assert stats.pareto_front(u, d) == brute
    with pytest.raises(ValueError, match="one length"):
        stats.pareto_front([1.0, 2.0], [1.0])


def _settle_brute(ts, outside):
    """The definition read literally: the earliest sample time from which every later sample
    is inside the band."""
    for i in range(len(ts)):
        if not outside[i:].any():
            return ts[i]
    return np.inf


def test_settling_time_is_the_last_exit_from_the_band_batched_and_traced():
    rng = np.random.default_rng(3)
    ts = np.linspace(0.0, 2.0, 41)
    # runs that leave the band at random instants and sometimes end outside it
    outside = rng.random((200, 41)) < rng.uniform(0.0, 0.4, (200, 1))
    outside[::7] = False          # never outside: settles at ts[0]
    outside[3::11, -1] = True     # ends outside: never settles
    ref = np.array([_settle_brute(ts, o) for o in outside])
    got = stats.settling_time(ts, outside)
    assert isinstance(got, np.ndarray)
    np.testing.assert_array_equal(got, ref)
    assert np.isinf(ref).sum() >= 18 and (ref == 0.0).sum() >= 29
    # the same numbers from JAX arrays, under jit and vmap
    traced = jax.jit(jax.vmap(stats.settling_time, in_axes=(None, 0)))(ts, outside)
    np.testing.assert_array_equal(np.asarray(traced), ref)
    with pytest.raises(ValueError, match="samples"):
        stats.settling_time(ts[:-1], outside)


def test_step_settling_time_counts_nan_as_outside():
    from jaxbal.metrics import settling_time

    t = np.linspace(0.0, 1.0, 11)
    y = np.array([0.0, 0.5, 0.9, 1.1, 0.99, 1.0, np.nan, 1.0, 1.0, 1.0, 1.0])
    assert settling_time(t, y, 0.0, 1.0, band=0.02) == t[7]
    assert settling_time(t[:6], y[:6], 0.0, 1.0, band=0.02) == t[4]
    assert settling_time(t, np.r_[y[:10], 2.0], 0.0, 1.0) == np.inf


# the ways the docs quote a McNemar comparison: discordant counts b, c and the printed p
_QUOTED_P = (
    r"(\d+) / (\d+); p = ({num})",
    r"(\d+) / (\d+) \((?:exact McNemar )?p = ({num})\)",
    r"(\d+) vs (\d+)(?: discordant)?, (?:exact McNemar )?p = ({num})",
    r"(\d+) against (\d+) draws, exact McNemar p = ({num})",
    r"(\d+) draws recovered only by it, (\d+) only by the hand-tuned set; exact McNemar "
    r"p = ({num})",
)


def test_every_mcnemar_p_quoted_in_the_docs_is_the_exact_test():
    """Each p-value the docs quote with its discordant counts is the exact (binomial) McNemar
    p of those counts, to the digits printed (the chi-square approximation gave e.g. 0.39
    for 13 vs 9, where the exact test gives 0.52)."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    num = r"[0-9.]+(?:e[−-]\d+)?"
    found = []
    for f in sorted((root / "docs").glob("*.md")) + [root / "README.md"]:
        text = " ".join(f.read_text().split())
        for pat in _QUOTED_P:
            for m in re.finditer(pat.format(num=num), text):
                found.append((f.name, int(m.group(1)), int(m.group(2)), m.group(3)))
    assert len(found) >= 19, found       # every quote in docs/balancer3d, hardware and results
    for name, b, c, txt in found:
        printed = float(txt.replace("−", "-"))
        digits = len(txt.split("e")[0].replace("−", "").replace(".", "").lstrip("0"))
        half_unit = 0.5 * 10.0 ** (math.floor(math.log10(printed)) - digits + 1)
        exact = stats.mcnemar_exact_p(b, c)
        assert abs(exact - printed) <= half_unit * (1 + 1e-9), (name, b, c, txt, exact)
