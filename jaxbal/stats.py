"""Statistics of jaxbal's batch experiments: intervals, paired tests, medians, fronts.

The robustness sweeps, the swivel-gain comparisons and the launch race report shares of
successes over a few hundred to a few thousand draws and compare two controllers on the same
draws. The functions here are the ones those reports use, in plain Python and NumPy (SciPy is
not needed at run time; the tests check every function against ``scipy.stats``):

* :func:`wilson_interval`: the Wilson score interval of a binomial proportion (Wilson 1927),
  ``(p + z^2/2n ± z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)``;
* :func:`clopper_pearson_interval`: the exact (Clopper–Pearson 1934) interval, the ``p`` at
  which ``P(X >= k) = alpha/2`` and ``P(X <= k) = alpha/2`` for ``X ~ Binomial(n, p)``;
* :func:`mcnemar_exact_p` and :func:`mcnemar`: McNemar's test of paired successes in its exact
  (binomial) form, ``min(1, 2 P(X <= min(b, c)))`` for ``X ~ Binomial(b + c, 1/2)`` with ``b``
  and ``c`` the discordant counts (McNemar 1947). The chi-square approximation understates p at
  the counts of these comparisons (40/26 discordant: 0.085 against 0.109 exact), so it is not
  offered;
* :func:`geometric_count_median`: the median number of independent draws up to the first
  success, the smallest ``n`` with ``1 - (1 - p)^n >= 1/2``;
* :func:`bootstrap_median_ratio_interval`: a percentile-bootstrap interval of
  ``median(a) / median(b)`` for two independent samples;
* :func:`median_interval`: the distribution-free interval of a median from two order
  statistics, ``[x_(l), x_(n+1-l)]`` with the largest ``l`` for which
  ``P(X <= l - 1) <= alpha/2``, ``X ~ Binomial(n, 1/2)`` (coverage at least ``level`` for
  any continuous distribution);
* :func:`pareto_front`: the non-dominated entries when one score is maximised and another
  minimised (success rate against settling time);
* :func:`settling_time`: the instant after which a signal stays inside its band, from the
  samples outside it (the step metrics, the robustness sweeps and the swivel-gain sweeps all
  use it; NumPy in, NumPy out, and traceable with JAX arrays).
"""

from __future__ import annotations

import math
from statistics import NormalDist
from typing import NamedTuple

import numpy as np

__all__ = ["McNemar", "bootstrap_median_ratio_interval", "clopper_pearson_interval",
           "geometric_count_median", "mcnemar", "mcnemar_exact_p", "median_interval",
           "pareto_front",
           "settling_time", "wilson_interval"]


def _counts(k, n) -> tuple[int, int]:
    for name, v in (("k", k), ("n", n)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise ValueError(f"{name} = {v!r}: a count must be an integer")
    k, n = int(k), int(n)
    if n < 1 or not 0 <= k <= n:
        raise ValueError(f"k = {k}, n = {n}: need 0 <= k <= n and n >= 1")
    return k, n


def _level(level) -> float:
    level = float(level)
    if not 0.0 < level < 1.0:
        raise ValueError(f"level = {level}: a confidence level lies strictly between 0 and 1")
    return level


def wilson_interval(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of the proportion ``k / n`` at confidence ``level``."""
    k, n = _counts(k, n)
    z = NormalDist().inv_cdf(0.5 + _level(level) / 2)
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    w = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, c - w), min(1.0, c + w)


def _binom_cdf(k: int, n: int, p: float) -> float:
    """``P(X <= k)`` for ``X ~ Binomial(n, p)``, summed in log space (no overflow for large n)."""
    if p <= 0.0:
        return 1.0
    if p >= 1.0:
        return 1.0 if k >= n else 0.0
    lp, lq = math.log(p), math.log1p(-p)
    terms = [math.lgamma(n + 1) - math.lgamma(i + 1) - math.lgamma(n - i + 1) + i * lp
             + (n - i) * lq for i in range(k + 1)]
    m = max(terms)
    return min(1.0, math.exp(m) * math.fsum(math.exp(t - m) for t in terms))


def _bisect(f, lo: float = 0.0, hi: float = 1.0, iters: int = 200) -> float:
    """The root of the increasing function ``f`` on [lo, hi] (to double precision)."""
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        if f(mid) < 0.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def clopper_pearson_interval(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper–Pearson) interval of the proportion ``k / n`` at confidence ``level``:
    its coverage is at least ``level`` for every true proportion."""
    k, n = _counts(k, n)
    a = (1.0 - _level(level)) / 2
    # lower end: P(X >= k | p) = a, increasing in p; upper end: P(X <= k | p) = a, decreasing
    lo = 0.0 if k == 0 else _bisect(lambda p: (1.0 - _binom_cdf(k - 1, n, p)) - a)
    hi = 1.0 if k == n else _bisect(lambda p: a - _binom_cdf(k, n, p))
    return lo, hi


def mcnemar_exact_p(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value for ``b`` and ``c`` discordant pairs: the probability,
    under ``Binomial(b + c, 1/2)``, of a split at least as uneven as the one seen,
    ``min(1, 2 P(X <= min(b, c)))``; 1 when ``b + c = 0``."""
    for name, v in (("b", b), ("c", c)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise ValueError(f"{name} = {v!r}: a discordant count must be a non-negative integer")
    n, k = int(b) + int(c), min(int(b), int(c))
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(k + 1))
    return min(1.0, 2 * tail / 2 ** n)   # integer division, correctly rounded for any n


class McNemar(NamedTuple):
    """McNemar's exact test of paired successes (:func:`mcnemar`)."""

    only_first: int    # draws only the first recovers
    only_second: int   # draws only the second recovers
    p_value: float     # two-sided exact p (:func:`mcnemar_exact_p`)


def mcnemar(first, second) -> McNemar:
    """McNemar's exact test of two boolean success arrays over the same draws."""
    a, b = np.asarray(first), np.asarray(second)
    if a.shape != b.shape:
        raise ValueError(f"first {a.shape} and second {b.shape}: paired outcomes need the same "
                         "draws")
    a, b = a.astype(bool), b.astype(bool)
    n10, n01 = int(np.sum(a & ~b)), int(np.sum(~a & b))
    return McNemar(n10, n01, mcnemar_exact_p(n10, n01))


def geometric_count_median(p: float) -> float:
    """Median of the number of draws up to and including the first success, each succeeding
    with probability ``p``: the smallest ``n`` with ``1 - (1 - p)^n >= 1/2`` (inf for p = 0)."""
    p = float(p)
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"p = {p} is not a probability")
    if p == 0.0:
        return math.inf
    if p == 1.0:
        return 1
    n = max(1, math.ceil(math.log(0.5) / math.log1p(-p)))
    # guard the rounding of the logarithms at the boundary
    while n > 1 and 1.0 - (1.0 - p) ** (n - 1) >= 0.5:
        n -= 1
    while 1.0 - (1.0 - p) ** n < 0.5:
        n += 1
    return n


def bootstrap_median_ratio_interval(num, den, *, n_boot: int = 20000, seed: int = 0,
                                    level: float = 0.95) -> tuple[float, float]:
    """Percentile-bootstrap interval of ``median(num) / median(den)``, the two samples
    resampled independently (``n_boot`` resamples from ``numpy.random.default_rng(seed)``)."""
    a, b = np.asarray(num, float).ravel(), np.asarray(den, float).ravel()
    level = _level(level)
    if a.size == 0 or b.size == 0:
        raise ValueError(f"num has {a.size} and den {b.size} values: both need at least one")
    if int(n_boot) != n_boot or n_boot < 1:
        raise ValueError(f"n_boot = {n_boot}: need a positive integer")
    rng = np.random.default_rng(seed)
    bm = np.median(rng.choice(b, (int(n_boot), b.size)), axis=1)
    am = np.median(rng.choice(a, (int(n_boot), a.size)), axis=1)
    lo, hi = np.percentile(am / bm, [50 * (1 - level), 50 * (1 + level)])
    return float(lo), float(hi)


def median_interval(x, level: float = 0.95) -> tuple[float, float]:
    """Distribution-free interval of the median of the sample ``x``: the order statistics
    ``x_(l)`` and ``x_(n+1-l)`` (1-based) with the largest ``l`` whose coverage
    ``1 - 2 P(X <= l - 1)``, ``X ~ Binomial(n, 1/2)``, is at least ``level``. For samples too
    small to reach ``level`` (n <= 5 at 0.95) the whole range ``(-inf, inf)`` is returned."""
    a = np.sort(np.asarray(x, float).ravel())
    n = a.size
    if n == 0 or not np.all(np.isfinite(a)):
        raise ValueError(f"median_interval needs a non-empty sample of finite values, got {n} "
                         f"values ({int(np.sum(~np.isfinite(a)))} not finite)")
    alpha = 1.0 - _level(level)
    lo = 0
    while lo + 1 <= n // 2 and 2 * _binom_cdf(lo, n, 0.5) <= alpha:
        lo += 1     # l = lo is admissible: P(X <= l - 1) <= alpha / 2
    if lo == 0:
        return -math.inf, math.inf
    return float(a[lo - 1]), float(a[n - lo])


def pareto_front(maximise, minimise) -> list[int]:
    """Indices of the entries no other entry dominates: none has ``maximise >=`` and
    ``minimise <=`` with one of them strict (ties on both are kept), in their given order."""
    up, down = np.asarray(maximise, float), np.asarray(minimise, float)
    if up.shape != down.shape or up.ndim != 1:
        raise ValueError(f"maximise {up.shape} and minimise {down.shape}: need two 1-D arrays "
                         "of one length")
    ge, le = up[None, :] >= up[:, None], down[None, :] <= down[:, None]
    strict = (up[None, :] > up[:, None]) | (down[None, :] < down[:, None])
    dominated = np.any(ge & le & strict, axis=1)   # row i: some j dominates i
    return [int(i) for i in np.flatnonzero(~dominated)]


def settling_time(ts, outside):
    """First sample time after which a signal stays inside its band.

    ``outside`` (..., N) marks the samples outside the band (a NaN sample should count as
    outside), taken at times ``ts`` (N,). Returns the time of the sample after the last one
    outside, ``ts[0]`` if none is outside, and ``inf`` if the last sample is outside (the
    signal never settles within the record). Leading axes of ``outside`` are batch axes. With
    NumPy inputs the result is NumPy; with JAX arrays (or under ``jit``/``vmap``) it is
    computed with ``jax.numpy``.
    """
    import jax
    import jax.numpy as jnp

    xp = jnp if isinstance(ts, jax.Array) or isinstance(outside, jax.Array) else np  # tracers too
    ts, outside = xp.asarray(ts), xp.asarray(outside).astype(bool)
    n = ts.shape[-1]
    if outside.shape[-1:] != (n,):
        raise ValueError(f"outside has {outside.shape[-1:]} samples on its last axis, ts has {n}")
    last = xp.max(xp.where(outside, xp.arange(n), -1), axis=-1)
    t = xp.where(last < 0, ts[0], ts[xp.minimum(last + 1, n - 1)])
    return xp.where(outside[..., -1], xp.inf, t)
