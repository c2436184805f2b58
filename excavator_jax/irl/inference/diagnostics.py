"""Convergence diagnostics of MCMC draws: rank-normalised split R-hat and bulk ESS.

They follow Vehtari, Gelman, Simpson, Carpenter and Bürkner (2021), "Rank-normalization,
folding, and localization": split chains, rank-normalise, and use Geyer's initial monotone
sequence for the autocorrelation sum. Host-side numpy; inputs are ``(chains, draws)``.
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtri
from scipy.stats import rankdata

__all__ = ["ess_bulk", "rhat", "summarize"]


def _split_chains(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, np.float64)
    half = x.shape[1] // 2
    return np.concatenate([x[:, :half], x[:, x.shape[1] - half :]], axis=0)


def _rank_normalise(x: np.ndarray) -> np.ndarray:
    ranks = rankdata(x, method="average").reshape(x.shape)
    return ndtri((ranks - 0.375) / (x.size + 0.25))


def _basic_rhat(x: np.ndarray) -> float:
    n = x.shape[1]
    within = np.mean(np.var(x, axis=1, ddof=1))
    between = n * np.var(np.mean(x, axis=1), ddof=1)
    if within <= 0:
        return float("nan")
    var_plus = (n - 1) / n * within + between / n
    return float(np.sqrt(var_plus / within))


def rhat(x: np.ndarray) -> float:
    """Rank-normalised split R-hat of one scalar quantity.

    The maximum of the bulk R-hat (rank-normalised draws) and the tail R-hat (rank-normalised
    draws folded about the median), as recommended by Vehtari et al. (2021).

    Args:
      x: ``(chains, draws)`` draws, ``draws >= 4``.

    Returns:
      R-hat; about 1 for converged chains, ``nan`` when the draws are constant.
    """
    split = _split_chains(x)
    if np.ptp(split) == 0:
        return float("nan")
    bulk = _basic_rhat(_rank_normalise(split))
    folded = np.abs(split - np.median(split))
    tail = _basic_rhat(_rank_normalise(folded))
    return float(max(bulk, tail))


def _autocovariance(x: np.ndarray) -> np.ndarray:
    """Biased autocovariance of each row of ``x`` ``(chains, n)`` via FFT."""
    n = x.shape[1]
    centred = x - x.mean(axis=1, keepdims=True)
    size = 2 ** int(np.ceil(np.log2(2 * n)))
    f = np.fft.rfft(centred, n=size, axis=1)
    return np.fft.irfft(f * np.conj(f), n=size, axis=1)[:, :n] / n


def _ess(x: np.ndarray) -> float:
    """ESS of ``(chains, n)`` draws with Geyer's initial monotone sequence (Stan's estimator)."""
    chains, n = x.shape
    if n < 4:
        return float("nan")
    acov = _autocovariance(x)
    chain_var = acov[:, 0] * n / (n - 1)
    mean_var = chain_var.mean()
    var_plus = mean_var * (n - 1) / n
    if chains > 1:
        var_plus += np.var(x.mean(axis=1), ddof=1)
    if var_plus <= 0:
        return float("nan")
    rho = 1.0 - (mean_var - acov.mean(axis=0)) / var_plus  # (n,)
    rho[0] = 1.0
    # Geyer's initial positive sequence, as Stan's reference manual states it: keep the pairs
    # (rho_t, rho_t+1) from t = 0 while their sum is positive (and t < n - 3); a pair that turns
    # negative is dropped, but its first (even) lag is kept when it is positive.
    kept = np.zeros(n)
    kept[:2] = rho[:2]
    t, even, odd = 1, rho[0], rho[1]
    while t < n - 3 and even + odd > 0:
        even, odd = rho[t + 1], rho[t + 2]
        if even + odd >= 0:
            kept[t + 1], kept[t + 2] = even, odd
        t += 2
    last = t - 2
    if even > 0:
        kept[last + 1] = even
    # Geyer's initial monotone sequence: no pair sum larger than the one before it.
    for t in range(1, last - 1, 2):
        if kept[t + 1] + kept[t + 2] > kept[t - 1] + kept[t]:
            kept[t + 1] = kept[t + 2] = (kept[t - 1] + kept[t]) / 2.0
    tau = -1.0 + 2.0 * kept[: last + 1].sum() + kept[last + 1]
    total = chains * n
    return float(total / max(tau, 1.0 / np.log10(total)))


def ess_bulk(x: np.ndarray) -> float:
    """Bulk effective sample size of one scalar quantity.

    Args:
      x: ``(chains, draws)`` draws.

    Returns:
      The ESS of the rank-normalised split chains (Vehtari et al. 2021); ``nan`` for constant draws.
    """
    split = _split_chains(x)
    if np.ptp(split) == 0:
        return float("nan")
    return _ess(_rank_normalise(split))


def _scalar_components(samples: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``{"r[0]": (chains, draws), ...}`` for every scalar of every parameter."""
    out = {}
    for name, value in samples.items():
        value = np.asarray(value)
        if value.ndim == 2:
            out[name] = value
        else:
            for i in range(value.shape[2]):
                out[f"{name}[{i}]"] = value[:, :, i]
    return out


def summarize(samples: dict[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
    """Posterior mean and 5 % / 95 % quantiles of each parameter.

    Args:
      samples: ``{name: (chains, draws, ...)}``.

    Returns:
      ``{name: {"mean", "q05", "q95", "rhat", "ess_bulk"}}``, each of the parameter's trailing
      shape (``rhat`` / ``ess_bulk`` per scalar component).
    """
    out = {}
    for name, value in samples.items():
        value = np.asarray(value, np.float64)
        flat = value.reshape((-1,) + value.shape[2:])
        comps = value.reshape(value.shape[:2] + (-1,))
        out[name] = {
            "mean": flat.mean(axis=0),
            "q05": np.quantile(flat, 0.05, axis=0),
            "q95": np.quantile(flat, 0.95, axis=0),
            "rhat": np.array([rhat(comps[..., i]) for i in range(comps.shape[-1])]).reshape(
                value.shape[2:]
            ),
            "ess_bulk": np.array([ess_bulk(comps[..., i]) for i in range(comps.shape[-1])]).reshape(
                value.shape[2:]
            ),
        }
    return out
