"""Statistics for comparing agents on shared episodes: paired tests, intervals, many claims.

Two agents run on the same episodes (the same scenarios and random keys) form pairs: McNemar's
exact test asks whether one succeeds where the other fails more often than chance, and path
lengths are compared on the episodes *both* solve, so that an agent is not rewarded for failing
the long episodes.

A study repeats the whole pipeline over seeds and plays every seed's agents on the *same*
held-out episodes, so its per-episode results vary for two reasons: the seed (the split, the
demonstrations, the fit, the network) and the episode (the scenario drawn). Pooling the seeds'
pairs into one McNemar test counts each episode once per seed and ignores that episodes hard for
one seed are hard for all. :func:`seed_episode_difference` counts both: the standard error of a
mean difference from the spread between seeds and the spread between episodes (variance
components of a crossed design), and a t test with as many degrees of freedom as seeds minus
one. :func:`holm` adjusts the p-values of many claims together. Host-side numpy and scipy.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.stats import binomtest
from scipy.stats import t as student_t

__all__ = [
    "Difference",
    "bootstrap_mean_ci",
    "holm",
    "mcnemar_exact",
    "mean_sd",
    "seed_episode_difference",
    "wilson_interval",
]


def mcnemar_exact(a_only: int, b_only: int) -> float:
    """Two-sided exact McNemar p-value from the discordant pairs.

    Args:
      a_only: episodes where only agent ``a`` succeeded.
      b_only: episodes where only agent ``b`` succeeded.

    Returns:
      The probability, under "either agent is as likely to be the one that succeeds", of a split
      of the ``a_only + b_only`` discordant episodes at least this uneven; 1.0 when there are
      none.
    """
    n = int(a_only) + int(b_only)
    if n == 0:
        return 1.0
    return float(binomtest(int(a_only), n, 0.5, alternative="two-sided").pvalue)


def bootstrap_mean_ci(
    x: np.ndarray, seed: int = 0, resamples: int = 2000, level: float = 0.95
) -> list[float] | None:
    """Percentile bootstrap interval of the mean of ``x`` (e.g. paired differences).

    Args:
      x: ``(n,)`` values.
      seed: seeds the resampling (the same seed gives the same interval).
      resamples: bootstrap resamples.
      level: coverage of the interval.

    Returns:
      ``[low, high]``, or None when ``x`` is empty.
    """
    x = np.asarray(x, np.float64)
    if x.size == 0:
        return None
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(resamples, x.size))].mean(axis=1)
    tail = (1.0 - level) / 2.0
    low, high = np.quantile(means, [tail, 1.0 - tail])
    return [float(low), float(high)]


def mean_sd(x) -> dict[str, float | None]:
    """``{"mean", "sd"}`` of ``x`` (sample SD; 0 for one value; None for none)."""
    x = np.asarray(x, np.float64)
    if x.size == 0:
        return {"mean": None, "sd": None}
    return {"mean": float(x.mean()), "sd": float(x.std(ddof=1)) if x.size > 1 else 0.0}


class Difference(NamedTuple):
    """A mean paired difference over seeds and episodes, and its test.

    Attributes:
      mean: the mean of the differences over every (seed, episode) cell that counts.
      ci95: ``[low, high]``, the 95 % interval of the mean.
      p: two-sided p-value of "no difference".
      se: the mean's standard error.
      df: the t distribution's degrees of freedom.
    """

    mean: float
    ci95: list[float]
    p: float
    se: float
    df: float


def seed_episode_difference(
    diff: np.ndarray, valid: np.ndarray | None = None, level: float = 0.95
) -> Difference | None:
    """The mean of paired differences played by several seeds on the same episodes, tested
    against both sources of variance.

    The standard error adds the spread of the seeds' means (each seed is one pipeline: that
    spread holds the seed's effect and the episodes' noise within it) and the spread of the
    episodes' means over seeds (each episode is one draw of the scenarios: that spread holds the
    episode's effect). It counts the episode-by-seed noise twice, so it errs on the wide side.
    The test is a t test with ``seeds - 1`` degrees of freedom (``episodes - 1`` with one seed:
    then only the episodes vary, and the claim is about that one pipeline).

    Args:
      diff: ``(S, E)`` differences, seed by episode (e.g. 1 where only agent a succeeded, -1
        where only b did).
      valid: ``(S, E)`` bool, the cells that count (e.g. the episodes both agents solve, for a
        path length); every cell when None.
      level: the interval's coverage.

    Returns:
      A :class:`Difference`, or None with fewer than two valid episodes.
    """
    diff = np.asarray(diff, np.float64)
    valid = np.ones(diff.shape, bool) if valid is None else np.asarray(valid, bool)
    seeds = valid.any(axis=1)
    episodes = valid.any(axis=0)
    if episodes.sum() < 2:
        return None
    held = np.where(valid, diff, 0.0)
    mean = float(held.sum() / valid.sum())
    per_episode = held.sum(axis=0)[episodes] / valid.sum(axis=0)[episodes]
    variance = per_episode.var(ddof=1) / per_episode.size
    df = float(per_episode.size - 1)
    if seeds.sum() >= 2:
        per_seed = held.sum(axis=1)[seeds] / valid.sum(axis=1)[seeds]
        variance += per_seed.var(ddof=1) / per_seed.size
        df = float(per_seed.size - 1)
    se = float(np.sqrt(variance))
    if se == 0.0:
        return Difference(mean, [mean, mean], 1.0 if mean == 0.0 else 0.0, 0.0, df)
    q = float(student_t.ppf(0.5 + level / 2.0, df))
    p = float(2.0 * student_t.sf(abs(mean) / se, df))
    return Difference(mean, [mean - q * se, mean + q * se], p, se, df)


def holm(p_values) -> np.ndarray:
    """Holm's step-down adjustment of ``p_values`` (one family of tests): each adjusted p is
    compared with the level as it is, and the family's error rate stays at that level.

    Returns:
      ``(n,)`` adjusted p-values, in the order given, each at least its raw value, at most 1.
    """
    p = np.asarray(p_values, np.float64)
    order = np.argsort(p, kind="stable")
    n = p.size
    stepped = np.maximum.accumulate((n - np.arange(n)) * p[order])
    adjusted = np.empty(n)
    adjusted[order] = np.minimum(stepped, 1.0)
    return adjusted


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % by default)."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # At k = 0 and k = n the exact bounds are 0 and 1; avoid 0.9999999999999999.
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return (lo, hi)
