"""Statistics for comparing agents on shared episodes: paired tests and bootstrap intervals.

Two agents run on the same episodes (the same scenarios and random keys) form pairs: McNemar's
exact test asks whether one succeeds where the other fails more often than chance, and path
lengths are compared on the episodes *both* solve, so that an agent is not rewarded for failing
the long episodes. Host-side numpy and scipy.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import binomtest

__all__ = ["bootstrap_mean_ci", "mcnemar_exact", "mean_sd"]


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
