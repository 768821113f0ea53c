"""Interval estimates of accuracies: a bootstrap over what varies (rliable, Agarwal et al. 2021;
Saravanan et al. 2020 for the hierarchical bootstrap).

Steps of one episode are not independent (one house, one goal, one expert), so the unit resampled
is never the step. An accuracy over a test split is a ratio of sums,
``sum(correct) / sum(scored)`` over episodes, and every statistic here is computed that way on each
resample (a mean of per-episode accuracies would weight a 5-step episode like a 60-step one, which
the point estimate does not).

Definitions this module fixes. 1-4 resample test *episodes* as if independent, with the seeds held
fixed: they describe one run's test-set error (the CIs in ``result.json`` and ``results.csv``).
7-8 are what the study report compares and decides on.

1. **One model, one seed**: `accuracy_ci` resamples the E episodes with replacement and takes the
   ratio of sums; the 95 % interval is the percentile interval of `N_RESAMPLES` resamples.
2. **Paired comparison**: `difference_ci` resamples the *same* episode indices for both models
   (they were scored on the same test episodes), so the episode-to-episode variation they share
   cancels; the statistic is ``acc(a) - acc(b)``. A difference is *resolved* when its interval
   excludes 0 (`Interval.resolved`).
3. **Seeds held fixed**: the seeds of one model are probed on the same test episodes, so a resample
   draws the episodes once for all seeds and combines the seeds' accuracies on it: ``"mean"`` (the
   expected accuracy of a probe) or ``"max"`` (the reference study's "best of the seeds", used
   where a table reports that value). Such an interval covers test-set sampling only; seed-to-seed
   variation enters through the combined statistic, not as a resampling level.
4. **Per-episode values** (closed-loop success, SPL, steps: `mean_ci`): the mean over episodes,
   each episode one value; seeds as in 3 (the same episodes drawn for every seed).
5. **Rank correlation across rows** (`rank_correlation_ci`: does acc3 rank representations as
   closed-loop success does?): Spearman's rho between two per-row values, with rows resampled
   whole (a row keeps its pair of values). The rows are the study's representations, not a
   sample of independent episodes, so the interval says how much the ranking rests on a few rows;
   resamples in which a column is constant have no ranking and are left out of its percentiles.
6. The percentile method (not BCa): it stays defined when every resample gives the same value (two
   identical models: the difference is 0 in every resample and its interval is [0, 0]).
7. **Two levels: seeds, then houses** (`hierarchical_accuracy_ci`, `hierarchical_difference_ci`).
   Test episodes come ~10 per house, and episodes of one house share its layout, so they are not
   independent; seeds of one row differ by more than an episode-level half-width. A resample
   draws the row's S seeds with replacement and H houses with replacement, each drawn house
   bringing all its episodes (`house_of` reads the house off an episode key), and takes the mean
   over the drawn seeds of each seed's ratio-of-sums accuracy on the drawn houses. In a paired
   difference the houses drawn are shared by both rows (they were scored on the same episodes),
   the seeds are drawn independently per row (two objectives' seeds are not paired). A row that
   pools several rows (a group mean) draws each row's seeds within that row (``strata``). With
   one seed the seed level is degenerate: the interval covers houses and episodes, and cannot
   show seed-to-seed variation. A baseline has no seeds: houses only. With S seeds the seed level
   sees (S - 1) / S of the seed variance, so few seeds still understate it somewhat.
8. **Bootstrap p-values and the family-wise error** (`Difference.p_value`, `holm`): the
   p-value-equivalent of a difference against a threshold t is the smallest alpha at which its
   two-sided percentile interval excludes t, ``2 * min(P(d <= t), P(d >= t))`` over the
   resamples (capped at 1; 0 means no resample fell on the other side, i.e. p < 1 / N). A study's
   comparisons are one family: `holm` adjusts their p-values (Holm-Bonferroni step-down), and a
   comparison is resolved only when its adjusted p is below 1 - `CONFIDENCE`.
9. **Figures of per-episode sums** (`hierarchical_statistic_ci`, `hierarchical_statistic_difference_ci`:
   the decoding probes' R², balanced accuracy, IoU and mean errors, `embodied_aux.decode`): as 7, with
   each episode contributing a vector of sums instead of (correct, scored), and the figure computed
   from a seed's summed vector on every resample. R² is ``1 - sum(squared error) / sum(squared
   deviation from the train mean)``, so it too is a ratio of sums, not a mean of per-episode R².

Everything is seeded (`SEED`), so a report is reproducible to the digit.

>>> ci = accuracy_ci([3, 5, 0, 4], [4, 5, 2, 8])
>>> round(ci.value, 4), ci.low <= ci.value <= ci.high
(0.6316, True)
"""
from __future__ import annotations

import re
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable, Literal, Sequence

import numpy as np
from scipy import stats as _scipy_stats

from embodied_aux.errors import UserError

CONFIDENCE = 0.95  #: confidence level of every interval
N_RESAMPLES = 2000  #: bootstrap resamples (measured: endpoints of a +-0.025 CI at E = 200 vary by ~0.003 over 20 resampler seeds)
SEED = 0  #: seed of the resampler: the same data always give the same interval

Combine = Literal["mean", "max"]

__all__ = ["CONFIDENCE", "N_RESAMPLES", "SEED", "Difference", "Interval", "accuracy_ci", "difference_ci",
           "hierarchical_accuracy_ci", "hierarchical_difference_ci", "hierarchical_statistic_ci",
           "hierarchical_statistic_difference_ci", "holm", "house_of", "mean_ci", "rank_correlation_ci"]


@dataclass(frozen=True)
class Interval:
    """A point estimate with its bootstrap confidence interval ``[low, high]``."""

    value: float
    low: float
    high: float

    @property
    def half_width(self) -> float:
        return (self.high - self.low) / 2

    def contains(self, x: float) -> bool:
        return self.low <= x <= self.high

    @property
    def resolved(self) -> bool:
        """For a difference: the interval excludes 0, so the sign of the difference is resolved."""
        return not self.contains(0.0)

    def to_list(self) -> list[float]:
        """``[low, high]`` (how result files store an interval beside its value)."""
        return [self.low, self.high]

    def __format__(self, spec: str) -> str:
        spec = spec or ".3f"
        return f"{self.value:{spec}} [{self.low:{spec}}, {self.high:{spec}}]"


@dataclass(frozen=True)
class Difference(Interval):
    """A difference with its interval and its bootstrap distribution (definition 8), for p-values.

    ``draws`` (the statistic on every resample) is left out of equality and repr: two differences
    are equal when their value and interval are.
    """

    draws: np.ndarray = field(repr=False, compare=False)

    def p_value(self, threshold: float = 0.0) -> float:
        """Smallest alpha at which the two-sided percentile interval excludes ``threshold``:
        ``2 * min(P(d <= t), P(d >= t))`` over the resamples, capped at 1 (definition 8).

        >>> d = Difference(0.1, 0.05, 0.15, np.array([0.0, 0.1, 0.1, 0.2]))
        >>> d.p_value(), d.p_value(0.2), d.p_value(-0.1)
        (0.5, 0.5, 0.0)
        """
        below = float(np.mean(self.draws <= threshold))
        above = float(np.mean(self.draws >= threshold))
        return min(1.0, 2.0 * min(below, above))


def _as_counts(correct: Any, scored: Any, what: str) -> tuple[np.ndarray, np.ndarray]:
    """float [S, E] arrays of (correct, scored) counts; a 1-D input is one seed."""
    c = np.asarray(correct, dtype=np.float64)
    s = np.asarray(scored, dtype=np.float64)
    if c.ndim == 1:
        c, s = c[None], s[None]
    if c.ndim != 2 or c.shape != s.shape:
        raise ValueError(f"{what}: correct and scored must be [episodes] or [seeds, episodes] of one shape, got {c.shape} and {s.shape}")
    if c.shape[1] == 0:
        raise ValueError(f"{what}: no episodes")
    if (c < 0).any() or (c > s).any():
        raise ValueError(f"{what}: counts must satisfy 0 <= correct <= scored per episode")
    return c, s


def _combined(combine: Combine) -> Callable[..., np.ndarray]:
    if combine not in ("mean", "max"):
        raise ValueError(f"combine must be 'mean' or 'max', got {combine!r}")
    reduce = np.mean if combine == "mean" else np.max

    def accuracy(samples: Sequence[np.ndarray], axis: int) -> np.ndarray:
        # samples alternate correct, scored per seed; axis is the episode axis of every one
        with np.errstate(invalid="ignore", divide="ignore"):
            accs = [samples[i].sum(axis=axis) / samples[i + 1].sum(axis=axis) for i in range(0, len(samples), 2)]
        return reduce(np.stack(accs), axis=0)

    return accuracy


def _bootstrap(samples: list[np.ndarray], statistic: Callable[..., np.ndarray], confidence: float, n_resamples: int,
               seed: int, drop_undefined: bool = False) -> tuple[float, float] | None:
    # paired=True: scipy draws one set of episode indices per resample and applies it to every
    # sample, which is what makes seeds (and the two sides of a difference) share their episodes.
    with warnings.catch_warnings():
        # a resample without a single scored step has no accuracy (NaN); scipy warns and returns NaN
        # endpoints, which we report as "no interval" (too few episodes hold such steps)
        warnings.simplefilter("ignore", _scipy_stats.DegenerateDataWarning)
        warnings.simplefilter("ignore", RuntimeWarning)  # NaN statistics of degenerate resamples
        res = _scipy_stats.bootstrap(samples, lambda *xs, axis=-1: statistic(xs, axis), paired=True, vectorized=True,
                                     n_resamples=n_resamples, confidence_level=confidence, method="percentile",
                                     rng=np.random.default_rng(seed))
    if drop_undefined:  # percentiles of the resamples where the statistic is defined (definition 5)
        dist = np.asarray(res.bootstrap_distribution, dtype=np.float64)
        dist = dist[np.isfinite(dist)]
        if dist.size == 0:
            return None
        alpha = (1 - confidence) / 2
        low, high = np.percentile(dist, [100 * alpha, 100 * (1 - alpha)])
        return float(low), float(high)
    low, high = float(res.confidence_interval.low), float(res.confidence_interval.high)
    return None if np.isnan(low) or np.isnan(high) else (low, high)


def accuracy_ci(correct: Any, scored: Any, *, combine: Combine = "mean", confidence: float = CONFIDENCE,
                n_resamples: int = N_RESAMPLES, seed: int = SEED) -> Interval | None:
    """Accuracy ``sum(correct) / sum(scored)`` and its bootstrap CI over episodes.

    Args:
        correct, scored: per-episode counts, ``[E]`` for one seed or ``[S, E]`` for S seeds scored on
            the same E episodes (same order); seeds are combined by ``combine`` (module docstring, 3).
        combine: ``"mean"`` or ``"max"`` over seeds.
        confidence, n_resamples, seed: the bootstrap's.

    Returns:
        the `Interval`, or None when no step is scored at all (an accuracy of nothing) or when some
        resample holds none (so few episodes have such steps that the interval is undefined).

    >>> accuracy_ci([1, 1], [1, 1])
    Interval(value=1.0, low=1.0, high=1.0)
    >>> print(accuracy_ci([], []))
    Traceback (most recent call last):
    ...
    ValueError: accuracy: no episodes
    """
    c, s = _as_counts(correct, scored, "accuracy")
    if (s.sum(axis=1) == 0).any():
        return None
    stat = _combined(combine)
    samples = [x for pair in zip(c, s) for x in pair]
    value = float(stat(samples, axis=-1))
    bounds = _bootstrap(samples, stat, confidence, n_resamples, seed)
    return None if bounds is None else Interval(value, *bounds)


def difference_ci(a_correct: Any, a_scored: Any, b_correct: Any, b_scored: Any, *, combine: Combine = "mean",
                  confidence: float = CONFIDENCE, n_resamples: int = N_RESAMPLES, seed: int = SEED) -> Interval | None:
    """Paired bootstrap CI of ``acc(a) - acc(b)`` on the same episodes (module docstring, 2 and 3).

    ``a`` and ``b`` are per-episode counts as in `accuracy_ci` (each may have its own number of
    seeds) over the same E episodes in the same order; each side's seeds are combined by
    ``combine`` on every resample before the difference is taken.

    >>> d = difference_ci([3, 3, 3, 3], [3, 3, 3, 3], [2, 2, 2, 3], [3, 3, 3, 3])
    >>> round(d.value, 4), d.resolved
    (0.25, True)
    """
    ac, as_ = _as_counts(a_correct, a_scored, "difference: a")
    bc, bs = _as_counts(b_correct, b_scored, "difference: b")
    if ac.shape[1] != bc.shape[1]:
        raise ValueError(f"difference: a and b must be scored on the same episodes, got {ac.shape[1]} and {bc.shape[1]}")
    if (as_.sum(axis=1) == 0).any() or (bs.sum(axis=1) == 0).any():
        return None
    stat = _combined(combine)
    na = 2 * ac.shape[0]
    samples = [x for pair in zip(ac, as_) for x in pair] + [x for pair in zip(bc, bs) for x in pair]

    def diff(xs: Sequence[np.ndarray], axis: int) -> np.ndarray:
        return stat(xs[:na], axis) - stat(xs[na:], axis)

    value = float(diff(samples, -1))
    bounds = _bootstrap(samples, diff, confidence, n_resamples, seed)
    return None if bounds is None else Interval(value, *bounds)


def mean_ci(values: Any, *, combine: Combine = "mean", confidence: float = CONFIDENCE, n_resamples: int = N_RESAMPLES,
            seed: int = SEED) -> Interval:
    """Mean over episodes of a per-episode value and its bootstrap CI over episodes (definition 4).

    Args:
        values: ``[E]`` for one seed, or ``[S, E]`` for S seeds run on the same E episodes (same
            order), combined by ``combine`` on every resample (definition 3).
        combine, confidence, n_resamples, seed: as in `accuracy_ci`.

    Constant values (every episode failed) give a zero-width interval without resampling.

    >>> mean_ci([1.0, 1.0])
    Interval(value=1.0, low=1.0, high=1.0)
    >>> ci = mean_ci([0, 1] * 50)
    >>> ci.value, ci.low < 0.5 < ci.high
    (0.5, True)
    """
    x = np.asarray(values, dtype=np.float64)
    if x.ndim == 1:
        x = x[None]
    if x.ndim != 2 or x.shape[1] == 0:
        raise ValueError(f"mean: values must be [episodes] or [seeds, episodes] with episodes, got shape {x.shape}")
    reduce = {"mean": np.mean, "max": np.max}.get(combine)
    if reduce is None:
        raise ValueError(f"combine must be 'mean' or 'max', got {combine!r}")

    def stat(samples: Sequence[np.ndarray], axis: int) -> np.ndarray:
        return reduce(np.stack([s.mean(axis=axis) for s in samples]), axis=0)

    value = float(stat(list(x), -1))
    if x.shape[1] == 1 or np.all(x == x[:, :1]):  # nothing varies over episodes: no sampling error to show
        return Interval(value, value, value)
    bounds = _bootstrap(list(x), stat, confidence, n_resamples, seed)
    return Interval(value, *bounds) if bounds is not None else Interval(value, float("nan"), float("nan"))


def _spearman(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    """Spearman's rho along ``axis`` (average ranks for ties, as `scipy.stats.spearmanr`); NaN where
    a column is constant (no ranking)."""
    rx = _scipy_stats.rankdata(x, axis=axis)
    ry = _scipy_stats.rankdata(y, axis=axis)
    rx = rx - rx.mean(axis=axis, keepdims=True)
    ry = ry - ry.mean(axis=axis, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (rx * ry).sum(axis=axis) / np.sqrt((rx * rx).sum(axis=axis) * (ry * ry).sum(axis=axis))


def rank_correlation_ci(x: Any, y: Any, *, confidence: float = CONFIDENCE, n_resamples: int = N_RESAMPLES,
                        seed: int = SEED) -> Interval | None:
    """Spearman's rank correlation between paired per-row values and its bootstrap CI over rows
    (definition 5): does ranking rows by ``x`` (acc3) rank them as ``y`` (closed-loop success) does?

    Returns:
        the `Interval` of rho, or None when it is undefined: fewer than 3 rows, or a column that is
        constant (every row failed closed loop, say), so there is no ranking to compare.

    >>> r = rank_correlation_ci([0.1, 0.2, 0.3, 0.4, 0.5, 0.6], [0.0, 0.1, 0.1, 0.3, 0.5, 0.4])
    >>> round(r.value, 3), r.low <= r.value <= r.high
    (0.928, True)
    >>> print(rank_correlation_ci([0.4, 0.5, 0.6], [0.0, 0.0, 0.0]))
    None
    """
    a, b = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if a.ndim != 1 or a.shape != b.shape:
        raise ValueError(f"rank correlation: x and y must be paired per-row values, got shapes {a.shape} and {b.shape}")
    if a.size < 3 or np.all(a == a[0]) or np.all(b == b[0]):
        return None
    value = float(_spearman(a, b))
    bounds = _bootstrap([a, b], lambda xs, axis: _spearman(xs[0], xs[1], axis), confidence, n_resamples, seed,
                        drop_undefined=True)
    return Interval(value, *bounds) if bounds is not None else Interval(value, float("nan"), float("nan"))


_HOUSE = re.compile(r"^(h\d+)-")


def house_of(key: str) -> str:
    """The house of a test episode from its key, ``<shard>/hNNNNNN-eNNNN-<task>`` (the simulator's
    sample keys, `embodied_aux.sim.dataset`): the unit the two-level bootstrap resamples.

    >>> house_of("test-000001.tar/h000286-e0003-leave_and_return")
    'h000286'
    >>> house_of("test-000000.tar/ep_00001")
    Traceback (most recent call last):
    ...
    embodied_aux.errors.UserError: episode key 'test-000000.tar/ep_00001' names no house (expected '<shard>/hNNNNNN-eNNNN-<task>')
    """
    name = str(key).replace("\\", "/").rsplit("/", 1)[-1]
    m = _HOUSE.match(name)
    if m is None:
        raise UserError(f"episode key {key!r} names no house (expected '<shard>/hNNNNNN-eNNNN-<task>')")
    return m.group(1)


def _house_index(houses: Any, n_episodes: int, what: str) -> tuple[np.ndarray, int]:
    """int [E] index of each episode's house in 0..H-1, and H."""
    h = np.asarray(houses)
    if h.shape != (n_episodes,):
        raise ValueError(f"{what}: houses must name the house of each of the {n_episodes} episodes, got shape {h.shape}")
    _, index = np.unique(h, return_inverse=True)
    index = index.reshape(-1)
    return index, int(index.max()) + 1


def _strata(strata: Any, n_seeds: int, what: str) -> np.ndarray:
    """int [S] stratum of each seed (the row it belongs to in a pooled side); all one without."""
    if strata is None:
        return np.zeros(n_seeds, dtype=np.int64)
    g = np.asarray(strata)
    if g.shape != (n_seeds,):
        raise ValueError(f"{what}: strata must give the row of each of the {n_seeds} seeds, got shape {g.shape}")
    return np.unique(g, return_inverse=True)[1].reshape(-1)


def _house_draws(rng: np.random.Generator, n_houses: int, n_resamples: int) -> np.ndarray:
    """float [B, H]: how often each house is drawn when H houses are drawn with replacement."""
    draws = rng.integers(0, n_houses, size=(n_resamples, n_houses))
    flat = (draws + n_houses * np.arange(n_resamples)[:, None]).ravel()
    return np.bincount(flat, minlength=n_resamples * n_houses).reshape(n_resamples, n_houses).astype(np.float64)


def _seed_weights(rng: np.random.Generator, strata: np.ndarray, n_resamples: int) -> np.ndarray:
    """float [B, S]: weight of each seed in the mean over the drawn seeds, each stratum's seeds
    drawn with replacement within it (so each stratum keeps its number of seeds)."""
    n_seeds = strata.size
    counts = np.zeros((n_resamples, n_seeds))
    for g in range(int(strata.max()) + 1):
        members = np.flatnonzero(strata == g)
        picks = members[rng.integers(0, members.size, size=(n_resamples, members.size))]
        flat = (picks + n_seeds * np.arange(n_resamples)[:, None]).ravel()
        counts += np.bincount(flat, minlength=n_resamples * n_seeds).reshape(n_resamples, n_seeds)
    return counts / n_seeds


def _per_house(x: np.ndarray, index: np.ndarray, n_houses: int) -> np.ndarray:
    """[S, E] per-episode counts summed per house: [S, H]."""
    out = np.zeros((x.shape[0], n_houses))
    np.add.at(out, (slice(None), index), x)
    return out


def _two_level(c: np.ndarray, s: np.ndarray, index: np.ndarray, n_houses: int, houses_w: np.ndarray,
               seeds_w: np.ndarray) -> np.ndarray:
    """[B] the mean over drawn seeds of each seed's ratio-of-sums accuracy on the drawn houses."""
    correct = houses_w @ _per_house(c, index, n_houses).T  # [B, S]
    scored = houses_w @ _per_house(s, index, n_houses).T
    with np.errstate(invalid="ignore", divide="ignore"):
        acc = correct / scored  # NaN: a resample whose drawn houses hold no scored step of a seed
    acc = np.where(seeds_w > 0, acc, 0.0)  # a seed not drawn does not count, even where undefined
    return (acc * seeds_w).sum(axis=1)


def _percentiles(draws: np.ndarray, confidence: float) -> tuple[float, float] | None:
    if not np.isfinite(draws).all():
        return None
    alpha = (1 - confidence) / 2
    low, high = np.percentile(draws, [100 * alpha, 100 * (1 - alpha)])
    return float(low), float(high)


def _point(c: np.ndarray, s: np.ndarray) -> float:
    return float(np.mean(c.sum(axis=1) / s.sum(axis=1)))


def hierarchical_accuracy_ci(correct: Any, scored: Any, houses: Sequence[Any], *, strata: Sequence[Any] | None = None,
                             confidence: float = CONFIDENCE, n_resamples: int = N_RESAMPLES,
                             seed: int = SEED) -> Interval | None:
    """Mean over seeds of the accuracy ``sum(correct) / sum(scored)``, with its two-level bootstrap
    CI: seeds, then houses with all their episodes (definition 7).

    Args:
        correct, scored: per-episode counts, ``[E]`` for one seed or ``[S, E]`` for S seeds scored on
            the same E episodes (same order).
        houses: the house of each episode (``[E]``, any labels; `house_of` reads them off keys).
        strata: the row of each seed when the S seeds pool several rows (each row's seeds are drawn
            within it); None: one row.
        confidence, n_resamples, seed: the bootstrap's.

    Returns:
        the `Interval`, or None when no step is scored, or some resample's houses hold none.

    >>> ci = hierarchical_accuracy_ci([[3, 5, 0, 4], [4, 5, 1, 4]], [[4, 5, 2, 8]] * 2, ["h1", "h1", "h2", "h3"])
    >>> round(ci.value, 4), ci.low <= ci.value <= ci.high
    (0.6842, True)
    """
    c, s = _as_counts(correct, scored, "accuracy")
    index, n_houses = _house_index(houses, c.shape[1], "accuracy")
    groups = _strata(strata, c.shape[0], "accuracy")
    if (s.sum(axis=1) == 0).any():
        return None
    rng = np.random.default_rng(seed)
    houses_w = _house_draws(rng, n_houses, n_resamples)
    draws = _two_level(c, s, index, n_houses, houses_w, _seed_weights(rng, groups, n_resamples))
    bounds = _percentiles(draws, confidence)
    return None if bounds is None else Interval(_point(c, s), *bounds)


def hierarchical_difference_ci(a_correct: Any, a_scored: Any, b_correct: Any, b_scored: Any, houses: Sequence[Any], *,
                               a_strata: Sequence[Any] | None = None, b_strata: Sequence[Any] | None = None,
                               confidence: float = CONFIDENCE, n_resamples: int = N_RESAMPLES,
                               seed: int = SEED) -> Difference | None:
    """Two-level bootstrap CI of ``acc(a) - acc(b)`` on the same episodes (definition 7): the houses
    drawn are shared by both sides, each side's seeds are drawn independently (within its
    ``*_strata``); each side is the mean over its drawn seeds.

    Returns:
        the `Difference` (interval and resamples, for `Difference.p_value`), or None as in
        `hierarchical_accuracy_ci`.

    >>> h = ["h1", "h1", "h2", "h2"]
    >>> d = hierarchical_difference_ci([3, 3, 3, 3], [3, 3, 3, 3], [2, 2, 2, 3], [3, 3, 3, 3], h)
    >>> round(d.value, 4), d.resolved, d.p_value()
    (0.25, True, 0.0)
    """
    ac, as_ = _as_counts(a_correct, a_scored, "difference: a")
    bc, bs = _as_counts(b_correct, b_scored, "difference: b")
    if ac.shape[1] != bc.shape[1]:
        raise ValueError(f"difference: a and b must be scored on the same episodes, got {ac.shape[1]} and {bc.shape[1]}")
    index, n_houses = _house_index(houses, ac.shape[1], "difference")
    ga, gb = _strata(a_strata, ac.shape[0], "difference: a"), _strata(b_strata, bc.shape[0], "difference: b")
    if (as_.sum(axis=1) == 0).any() or (bs.sum(axis=1) == 0).any():
        return None
    rng = np.random.default_rng(seed)
    houses_w = _house_draws(rng, n_houses, n_resamples)
    draws = (_two_level(ac, as_, index, n_houses, houses_w, _seed_weights(rng, ga, n_resamples))
             - _two_level(bc, bs, index, n_houses, houses_w, _seed_weights(rng, gb, n_resamples)))
    bounds = _percentiles(draws, confidence)
    return None if bounds is None else Difference(_point(ac, as_) - _point(bc, bs), *bounds, draws)


def holm(p_values: Sequence[float]) -> list[float]:
    """Holm-Bonferroni adjusted p-values, in the order given (definition 8): the i-th smallest of
    m is multiplied by m - i + 1, made non-decreasing, capped at 1. A comparison survives at level
    alpha when its adjusted p is below alpha; the family-wise error rate is then at most alpha.

    >>> holm([0.01, 0.04, 0.03, 0.5])
    [0.04, 0.09, 0.09, 0.5]
    """
    p = np.asarray(p_values, dtype=np.float64)
    if p.ndim != 1 or ((p < 0) | (p > 1) | np.isnan(p)).any():
        raise ValueError(f"holm: p-values must be a list of numbers in [0, 1], got {list(p_values)}")
    m = p.size
    order = np.argsort(p, kind="stable")
    adjusted = np.minimum(1.0, np.maximum.accumulate((m - np.arange(m)) * p[order]))
    out = np.empty(m)
    out[order] = adjusted
    return [float(x) for x in out]


# ---------------------------------------------------------------------------------------------- statistics of sums

#: ``statistic(sums [..., K]) -> [...]``: a figure computed from per-episode sums (definition 9)
SumStatistic = Callable[[np.ndarray], np.ndarray]


def _as_sums(stats: Any, what: str) -> np.ndarray:
    """float [S, E, K] per-episode sums; ``[E, K]`` is one seed."""
    x = np.asarray(stats, dtype=np.float64)
    if x.ndim == 2:
        x = x[None]
    if x.ndim != 3 or x.shape[1] == 0:
        raise ValueError(f"{what}: stats must be [episodes, K] or [seeds, episodes, K] with episodes, got shape {x.shape}")
    return x


def _resampled_statistic(x: np.ndarray, index: np.ndarray, n_houses: int, houses_w: np.ndarray, seeds_w: np.ndarray,
                         statistic: SumStatistic) -> np.ndarray:
    """[B]: the mean over drawn seeds of each seed's statistic of its sums over the drawn houses."""
    per_house = np.zeros((x.shape[0], n_houses, x.shape[2]))
    np.add.at(per_house, (slice(None), index), x)
    sums = np.einsum("bh,shk->bsk", houses_w, per_house)  # [B, S, K]
    with np.errstate(invalid="ignore", divide="ignore"):
        values = np.asarray(statistic(sums), dtype=np.float64)  # [B, S]
    values = np.where(seeds_w > 0, values, 0.0)
    return (values * seeds_w).sum(axis=1)


def _statistic_point(x: np.ndarray, statistic: SumStatistic) -> float:
    with np.errstate(invalid="ignore", divide="ignore"):
        return float(np.mean(np.asarray(statistic(x.sum(axis=1)), dtype=np.float64)))


def hierarchical_statistic_ci(stats: Any, houses: Sequence[Any], statistic: SumStatistic, *, strata: Sequence[Any] | None = None,
                              confidence: float = CONFIDENCE, n_resamples: int = N_RESAMPLES, seed: int = SEED) -> Interval | None:
    """A figure computed from per-episode sums (R², balanced accuracy, IoU, a mean error), mean over
    seeds, with the two-level bootstrap CI of definition 7: seeds, then houses with all their episodes.

    Definition 9 generalises definition 7's ratio of sums: each episode contributes a vector of K
    sums (squared errors and squared deviations, correct and counted steps per class, cells in the
    intersection and the union, ...), a resample adds them up over its drawn houses per seed, and
    ``statistic`` turns the sums of a seed into its figure. ``statistic=lambda s: s[..., 0] / s[..., 1]``
    is `hierarchical_accuracy_ci` (the same resamples, to the digit).

    Args:
        stats: ``[E, K]`` for one seed or ``[S, E, K]`` for S seeds on the same E episodes (same order).
        houses: the house of each episode.
        statistic: sums ``[..., K]`` -> figure ``[...]``; NaN where undefined.
        strata, confidence, n_resamples, seed: as in `hierarchical_accuracy_ci`.

    Returns:
        the `Interval`, or None when the figure is undefined on the data or on some resample.

    >>> ratio = lambda s: s[..., 0] / s[..., 1]
    >>> c, n, h = [[3, 5, 0, 4], [4, 5, 1, 4]], [[4, 5, 2, 8]] * 2, ["h1", "h1", "h2", "h3"]
    >>> hierarchical_statistic_ci(np.stack([c, n], axis=-1), h, ratio) == hierarchical_accuracy_ci(c, n, h)
    True
    """
    x = _as_sums(stats, "statistic")
    index, n_houses = _house_index(houses, x.shape[1], "statistic")
    groups = _strata(strata, x.shape[0], "statistic")
    point = _statistic_point(x, statistic)
    if not np.isfinite(point):
        return None
    rng = np.random.default_rng(seed)
    houses_w = _house_draws(rng, n_houses, n_resamples)
    draws = _resampled_statistic(x, index, n_houses, houses_w, _seed_weights(rng, groups, n_resamples), statistic)
    bounds = _percentiles(draws, confidence)
    return None if bounds is None else Interval(point, *bounds)


def hierarchical_statistic_difference_ci(a: Any, b: Any, houses: Sequence[Any], statistic: SumStatistic, *,
                                         a_strata: Sequence[Any] | None = None, b_strata: Sequence[Any] | None = None,
                                         confidence: float = CONFIDENCE, n_resamples: int = N_RESAMPLES,
                                         seed: int = SEED) -> Difference | None:
    """Paired two-level CI of ``statistic(a) - statistic(b)`` on the same episodes (definitions 7 and
    9): the houses drawn are shared, each side's seeds are drawn independently.

    >>> ratio = lambda s: s[..., 0] / s[..., 1]
    >>> h = ["h1", "h1", "h2", "h2"]
    >>> d = hierarchical_statistic_difference_ci([[3, 3]] * 4, [[2, 3], [2, 3], [2, 3], [3, 3]], h, ratio)
    >>> round(d.value, 4), d.resolved
    (0.25, True)
    """
    xa, xb = _as_sums(a, "difference: a"), _as_sums(b, "difference: b")
    if xa.shape[1] != xb.shape[1]:
        raise ValueError(f"difference: a and b must be scored on the same episodes, got {xa.shape[1]} and {xb.shape[1]}")
    index, n_houses = _house_index(houses, xa.shape[1], "difference")
    ga, gb = _strata(a_strata, xa.shape[0], "difference: a"), _strata(b_strata, xb.shape[0], "difference: b")
    point = _statistic_point(xa, statistic) - _statistic_point(xb, statistic)
    if not np.isfinite(point):
        return None
    rng = np.random.default_rng(seed)
    houses_w = _house_draws(rng, n_houses, n_resamples)
    draws = (_resampled_statistic(xa, index, n_houses, houses_w, _seed_weights(rng, ga, n_resamples), statistic)
             - _resampled_statistic(xb, index, n_houses, houses_w, _seed_weights(rng, gb, n_resamples), statistic))
    bounds = _percentiles(draws, confidence)
    return None if bounds is None else Difference(point, *bounds, draws)
