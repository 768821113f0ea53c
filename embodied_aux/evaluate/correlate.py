"""Does offline accuracy rank representations as closed-loop success does? Spearman's rank
correlation between two per-row metrics (acc3 and success of each probed representation), with a
95 % bootstrap CI over rows (``scipy.stats.bootstrap``, paired: a row is resampled whole;
percentile interval over the resamples that have a rank order)."""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Sequence

import numpy as np

__all__ = ["RankCorrelation", "rank_correlation"]


@dataclass(frozen=True)
class RankCorrelation:
    """Spearman's rho over ``rows`` rows with its 95 % CI (NaN where undefined: under 3 rows or a
    constant column)."""

    rho: float
    low: float
    high: float
    rows: int

    def to_dict(self) -> dict[str, float | int]:
        return {"rho": self.rho, "low": self.low, "high": self.high, "rows": self.rows}


def rank_correlation(x: Sequence[float], y: Sequence[float], seed: int = 0, n_resamples: int = 2000) -> RankCorrelation:
    """Spearman's rho between paired ``x`` and ``y`` with a percentile bootstrap CI over pairs.

    >>> r = rank_correlation([0.1, 0.2, 0.3, 0.4, 0.5, 0.6], [0.0, 0.1, 0.1, 0.3, 0.5, 0.4])
    >>> round(r.rho, 3), r.rows, r.low <= r.rho <= r.high
    (0.928, 6, True)
    """
    from scipy.stats import bootstrap, spearmanr

    a, b = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if a.shape != b.shape:
        raise ValueError(f"x and y must pair up, got {a.shape} and {b.shape}")
    nan = float("nan")
    if a.size < 3 or np.all(a == a[0]) or np.all(b == b[0]):
        return RankCorrelation(nan, nan, nan, int(a.size))
    rho = float(spearmanr(a, b).statistic)

    def stat(u: np.ndarray, v: np.ndarray) -> float:
        with warnings.catch_warnings():  # a resample with a constant column has no rho: NaN, dropped below
            warnings.simplefilter("ignore")
            return float(spearmanr(u, v).statistic)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # scipy warns when some resamples are NaN (a constant column)
        res = bootstrap((a, b), stat, paired=True, vectorized=False, n_resamples=n_resamples, method="percentile",
                        rng=np.random.default_rng(seed))
    # Resamples that drew a constant column have no rank order (NaN): percentiles of the others,
    # which scipy's own interval would turn into NaN whenever a single resample is degenerate.
    dist = np.asarray(res.bootstrap_distribution, dtype=np.float64)
    if not np.isfinite(dist).any():
        return RankCorrelation(rho, nan, nan, int(a.size))
    low, high = np.nanpercentile(dist, [2.5, 97.5])
    return RankCorrelation(rho, float(low), float(high), int(a.size))
