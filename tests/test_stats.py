"""embodied_aux.stats: bootstrap CIs over episodes, paired differences, seeds combined."""
from __future__ import annotations

import numpy as np
import pytest

from embodied_aux.stats import accuracy_ci, difference_ci


def _episodes(rng: np.random.Generator, n: int, p: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """n episodes of 5..40 scored steps, each step correct with probability p (per episode if an array)."""
    scored = rng.integers(5, 41, size=n)
    return rng.binomial(scored, p), scored


def test_point_estimate_is_a_ratio_of_sums_not_a_mean_of_episode_accuracies() -> None:
    ci = accuracy_ci([1, 0], [1, 9])
    assert ci is not None and ci.value == pytest.approx(0.1)  # (1 + 0) / (1 + 9), not (1 + 0) / 2


def test_ci_contains_the_true_accuracy_in_most_draws() -> None:
    # coverage check: 40 independent test sets of 300 episodes from a known accuracy of 0.6, with
    # episode-level difficulty (so steps within an episode are correlated, as in the probe)
    rng = np.random.default_rng(1)
    hits, widths = 0, []
    for _ in range(40):
        p = np.clip(rng.normal(0.6, 0.15, size=300), 0, 1)
        c, s = _episodes(rng, 300, p)
        true = float((p * s).sum() / s.sum())  # the accuracy these episodes would have in expectation
        ci = accuracy_ci(c, s, n_resamples=500)
        assert ci is not None and ci.low < ci.value < ci.high
        hits += ci.contains(true)
        widths.append(ci.high - ci.low)
    assert hits >= 34  # 95 % nominal; binomial(40, 0.95) >= 34 with probability > 0.99
    assert 0.005 < np.median(widths) < 0.06


def test_episode_bootstrap_is_wider_than_a_step_bootstrap_when_steps_are_correlated() -> None:
    # every episode entirely right or entirely wrong: 200 episodes carry far less information than
    # their ~4,500 steps would if independent, and the interval must say so
    rng = np.random.default_rng(2)
    s = rng.integers(5, 41, size=200)
    c = s * rng.binomial(1, 0.5, size=200)
    ci = accuracy_ci(c, s)
    acc = c.sum() / s.sum()
    step_half_width = 1.96 * np.sqrt(acc * (1 - acc) / s.sum())
    assert ci is not None and ci.half_width > 3 * step_half_width


def test_paired_ci_excludes_zero_for_a_clearly_better_model_and_contains_it_for_identical_models() -> None:
    rng = np.random.default_rng(3)
    s = rng.integers(5, 41, size=200)
    p = np.clip(rng.normal(0.5, 0.2, size=200), 0, 1)  # shared episode difficulty
    worse = rng.binomial(s, p)
    better = worse + rng.binomial(s - worse, 0.06)  # ~ +0.03: a few more steps right, on the same hard and easy episodes
    d = difference_ci(better, s, worse, s)
    assert d is not None and d.resolved and d.low > 0 and d.value == pytest.approx((better.sum() - worse.sum()) / s.sum())
    same = difference_ci(worse, s, worse, s)
    assert same is not None and not same.resolved and same.to_list() == [0.0, 0.0]
    # pairing matters: the unpaired intervals of the two models overlap although the difference is resolved
    a, b = accuracy_ci(better, s), accuracy_ci(worse, s)
    assert a is not None and b is not None and a.low < b.high
    # and the swapped difference is the mirror image
    neg = difference_ci(worse, s, better, s)
    assert neg is not None and neg.high < 0 and neg.value == pytest.approx(-d.value)


def test_two_equally_good_but_different_models_are_unresolved() -> None:
    rng = np.random.default_rng(4)
    s = rng.integers(5, 41, size=150)
    a, b = rng.binomial(s, 0.5), rng.binomial(s, 0.5)
    d = difference_ci(a, s, b, s)
    assert d is not None and d.contains(0.0) and not d.resolved


def test_deterministic_with_the_seed_and_sensitive_to_it() -> None:
    rng = np.random.default_rng(5)
    c, s = _episodes(rng, 100, 0.4)
    assert accuracy_ci(c, s, seed=7) == accuracy_ci(c, s, seed=7)
    assert accuracy_ci(c, s, seed=7) != accuracy_ci(c, s, seed=8)
    c2 = np.minimum(s, c + 1)
    assert difference_ci(c2, s, c, s, seed=3) == difference_ci(c2, s, c, s, seed=3)


def test_seeds_are_resampled_jointly_and_combined() -> None:
    rng = np.random.default_rng(6)
    s = rng.integers(5, 41, size=120)
    seeds_c = np.stack([rng.binomial(s, 0.4), rng.binomial(s, 0.6)])
    seeds_s = np.stack([s, s])
    mean = accuracy_ci(seeds_c, seeds_s, combine="mean")
    best = accuracy_ci(seeds_c, seeds_s, combine="max")
    per_seed = [c.sum() / s.sum() for c in seeds_c]
    assert mean is not None and best is not None
    assert mean.value == pytest.approx(np.mean(per_seed)) and best.value == pytest.approx(max(per_seed))
    assert mean.contains(mean.value) and best.low > mean.high  # the best seed (0.6) sits well above the mean (0.5)
    # a single seed given as [1, E] equals the 1-D form
    assert accuracy_ci(seeds_c[:1], seeds_s[:1]) == accuracy_ci(seeds_c[0], s)
    # a difference between a two-seed model and a one-seed model on the same episodes
    d = difference_ci(seeds_c, seeds_s, seeds_c[0], s)
    assert d is not None and d.value == pytest.approx(np.mean(per_seed) - per_seed[0]) and d.resolved


def test_bad_counts_are_refused_and_nothing_scored_is_none() -> None:
    with pytest.raises(ValueError, match="correct <= scored"):
        accuracy_ci([3], [2])
    with pytest.raises(ValueError, match="same episodes"):
        difference_ci([1, 1], [1, 1], [1], [1])
    with pytest.raises(ValueError, match="combine"):
        accuracy_ci([1], [1], combine="median")  # type: ignore[arg-type]
    assert accuracy_ci([0, 0], [0, 0]) is None
    assert difference_ci([0, 0], [0, 0], [1, 1], [1, 1]) is None


def test_rank_correlation_of_hand_made_rows() -> None:
    """Spearman's rho across rows (acc3 vs closed-loop success) with its bootstrap CI over rows."""
    import scipy.stats

    from embodied_aux.stats import rank_correlation_ci

    up = rank_correlation_ci([0.40, 0.45, 0.50, 0.55, 0.60], [0.0, 0.1, 0.2, 0.3, 0.4])
    assert up is not None and up.to_list() == pytest.approx([1.0, 1.0]) and up.value == pytest.approx(1.0)
    down = rank_correlation_ci([0.4, 0.5, 0.6, 0.7], [0.3, 0.2, 0.1, 0.0])
    assert down is not None and down.value == pytest.approx(-1.0)
    # a known value: d = rank differences (0, 1, -1, 0, 0, 1, -1), rho = 1 - 6 * sum(d^2) / (n (n^2 - 1)) = 1 - 24 / 336
    x, y = [1, 2, 3, 4, 5, 6, 7], [1, 3, 2, 4, 5, 7, 6]
    rho = rank_correlation_ci(x, y)
    assert rho is not None and rho.value == pytest.approx(1 - 24 / 336) and rho.value == pytest.approx(scipy.stats.spearmanr(x, y).statistic)
    assert -1.0 <= rho.low < rho.value <= rho.high <= 1.0 and rho.low < 0.9  # seven rows cannot pin it down
    # ties take average ranks, as scipy's; the interval is seeded
    tx, ty = [0.50, 0.52, 0.55, 0.55, 0.60, 0.61, 0.70, 0.71], [0.0, 0.0, 0.1, 0.0, 0.2, 0.1, 0.3, 0.4]
    tied = rank_correlation_ci(tx, ty)
    assert tied is not None and tied.value == pytest.approx(scipy.stats.spearmanr(tx, ty).statistic)
    assert tied == rank_correlation_ci(tx, ty) and tied != rank_correlation_ci(tx, ty, seed=1)
    assert rank_correlation_ci([0.5, 0.6], [0.1, 0.2]) is None  # two rows: no ranking worth a number
    assert rank_correlation_ci([0.5, 0.6, 0.7], [0.0, 0.0, 0.0]) is None  # every row failed closed loop: no ranking
    with pytest.raises(ValueError, match="paired"):
        rank_correlation_ci([0.1, 0.2, 0.3], [0.1, 0.2])


def test_mean_ci_over_episodes_combines_seeds_on_the_same_episodes() -> None:
    from embodied_aux.stats import mean_ci

    assert mean_ci([0.0] * 20).to_list() == [0.0, 0.0]
    one = mean_ci([1, 0, 1, 1, 0, 1, 0, 1, 1, 1])
    assert one.value == pytest.approx(0.7) and 0.3 < one.low < 0.7 < one.high <= 1.0
    two = mean_ci([[1, 0, 1, 1, 0, 1, 0, 1, 1, 1], [1, 1, 1, 1, 0, 1, 0, 1, 1, 1]])
    assert two.value == pytest.approx(0.75)
    best = mean_ci([[1, 0, 1, 1, 0, 1, 0, 1, 1, 1], [1, 1, 1, 1, 0, 1, 0, 1, 1, 1]], combine="max")
    assert best.value == pytest.approx(0.8)
