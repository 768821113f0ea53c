"""embodied_aux.stats, definitions 7 and 8: the two-level bootstrap (seeds, then houses with their
episodes), its coverage on studies with a known answer, bootstrap p-values and Holm."""
from __future__ import annotations

import time

import numpy as np
import pytest

from embodied_aux.errors import UserError
from embodied_aux.stats import (Difference, accuracy_ci, hierarchical_accuracy_ci, hierarchical_difference_ci, holm,
                                house_of)

MU = 0.5  #: the population accuracy every simulated study estimates


def _study(rng: np.random.Generator, houses: int = 50, per_house: int = 8, seeds: int = 5, sd_house: float = 0.10,
           sd_seed: float = 0.04) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One simulated study: a house's steps succeed with MU + its offset (sd ``sd_house``), a seed
    adds its own offset (sd ``sd_seed``) everywhere; episodes of 10..30 scored steps, the same
    episodes for every seed. Episode lengths do not depend on the house, so the ratio of sums
    estimates MU. Returns correct [S, E], scored [S, E], house [E]."""
    house = np.repeat(np.arange(houses), per_house)
    p = np.clip(MU + rng.normal(0, sd_house, houses)[house][None] + rng.normal(0, sd_seed, seeds)[:, None], 0, 1)
    scored = np.broadcast_to(rng.integers(10, 31, size=house.size), p.shape)
    return rng.binomial(scored, p), scored, house


def test_two_level_interval_covers_the_population_mean_and_the_episode_bootstrap_does_not() -> None:
    """300 simulated studies (5 seeds x 50 houses x 8 episodes, house and seed effects): the 95 %
    two-level CI holds MU in about 90 % of them (the seed level sees (S - 1) / S of the seed
    variance, so a little under nominal). Dropping a level undercovers: resampling houses with the
    seeds held fixed misses the seed effects, and resampling episodes with the seeds held fixed
    (definitions 1-3, what the report used before) misses the houses as well."""
    rng = np.random.default_rng(1)
    hits = np.zeros(3)
    n = 300
    for _ in range(n):
        c, s, house = _study(rng)
        fixed = c.mean(axis=0)  # seeds held fixed: their mean counts (same scored steps), one "seed"
        hits += [hierarchical_accuracy_ci(c, s, house, n_resamples=400).contains(MU),  # type: ignore[union-attr]
                 hierarchical_accuracy_ci(fixed, s[0], house, n_resamples=400).contains(MU),  # type: ignore[union-attr]
                 hierarchical_accuracy_ci(fixed, s[0], np.arange(house.size), n_resamples=400).contains(MU)]  # type: ignore[union-attr]
    two_level, houses_only, episodes_only = hits / n
    assert two_level >= 0.88
    assert houses_only <= two_level - 0.07
    assert episodes_only <= two_level - 0.35


def test_each_episode_its_own_house_with_one_seed_is_the_episode_bootstrap() -> None:
    """The episode-only comparator of the coverage test is definition 1-3's `accuracy_ci`."""
    rng = np.random.default_rng(9)
    c, s, house = _study(rng)
    old = accuracy_ci(c, s)
    new = hierarchical_accuracy_ci(c.mean(axis=0), s[0], np.arange(house.size))
    assert old is not None and new is not None and new.value == pytest.approx(old.value)
    assert new.low == pytest.approx(old.low, abs=0.002) and new.high == pytest.approx(old.high, abs=0.002)


def test_shapes_one_seed_and_determinism() -> None:
    rng = np.random.default_rng(2)
    c, s, house = _study(rng, seeds=3)
    ci = hierarchical_accuracy_ci(c, s, house)
    assert ci is not None and ci.value == pytest.approx(np.mean(c.sum(axis=1) / s.sum(axis=1)))
    assert ci.low < ci.value < ci.high
    # a 1-D input is one seed, as [1, E]; its seed level is degenerate (no seed variation to show)
    assert hierarchical_accuracy_ci(c[0], s[0], house) == hierarchical_accuracy_ci(c[:1], s[:1], house)
    # seeded: the same data give the same interval; another resampler seed another one
    assert hierarchical_accuracy_ci(c, s, house, seed=3) == hierarchical_accuracy_ci(c, s, house, seed=3)
    assert hierarchical_accuracy_ci(c, s, house, seed=3) != hierarchical_accuracy_ci(c, s, house, seed=4)
    # house labels of any kind: the simulator's strings give the interval the integers do
    names = [f"h{h:06d}" for h in house]
    assert hierarchical_accuracy_ci(c, s, names) == ci
    assert hierarchical_accuracy_ci(np.zeros_like(c), np.zeros_like(s), house) is None  # nothing scored


def test_variation_between_houses_widens_the_interval_over_the_episode_one() -> None:
    """Every episode of a house is all right or all wrong, and houses differ: 40 houses carry far less
    information than their 400 episodes would if independent."""
    rng = np.random.default_rng(3)
    house = np.repeat(np.arange(40), 10)
    s = rng.integers(10, 31, size=house.size)
    c = s * rng.binomial(1, 0.5, size=40)[house]
    by_house = hierarchical_accuracy_ci(c, s, house)
    by_episode = hierarchical_accuracy_ci(c, s, np.arange(house.size))
    assert by_house is not None and by_episode is not None and by_house.value == by_episode.value
    assert by_house.half_width > 2.5 * by_episode.half_width


def test_seeds_are_a_resampling_level() -> None:
    """Three seeds far apart on the same episodes: the interval spans them (seeds held fixed it would not)."""
    rng = np.random.default_rng(4)
    house = np.repeat(np.arange(50), 10)
    s = np.broadcast_to(rng.integers(10, 31, size=house.size), (3, house.size))
    c = rng.binomial(s, np.array([0.40, 0.50, 0.60])[:, None])
    ci = hierarchical_accuracy_ci(c, s, house)
    fixed = hierarchical_accuracy_ci(c.mean(axis=0), s[0], house)
    assert ci is not None and fixed is not None
    assert ci.low < 0.45 < 0.55 < ci.high and fixed.half_width < 0.02 < ci.half_width


def test_paired_difference_shares_houses_and_draws_seeds_per_row() -> None:
    rng = np.random.default_rng(5)
    house = np.repeat(np.arange(50), 10)
    s = np.broadcast_to(rng.integers(10, 31, size=house.size), (2, house.size))
    p = np.clip(0.5 + rng.normal(0, 0.2, 50)[house], 0, 1)  # large house effects, shared by both rows
    worse = rng.binomial(s, p)
    better = np.minimum(s, worse + rng.binomial(s - worse, 0.08))
    d = hierarchical_difference_ci(better, s, worse, s, house)
    a, b = hierarchical_accuracy_ci(better, s, house), hierarchical_accuracy_ci(worse, s, house)
    assert isinstance(d, Difference) and a is not None and b is not None
    assert d.value == pytest.approx(a.value - b.value) and d.low > 0 and d.resolved
    assert a.low < b.high  # unpaired, the house effects would hide it
    assert d.p_value() < 0.01 and d.p_value(threshold=d.value) == pytest.approx(1.0, abs=0.1)
    # a row against itself: houses shared, but its seeds are drawn independently on each side, so the
    # seed difference shows (0 at the point, not a [0, 0] interval); a one-seed row against itself is [0, 0]
    same = hierarchical_difference_ci(worse, s, worse, s, house)
    assert same is not None and same.value == 0 and same.low < 0 < same.high and same.p_value() == 1.0
    one = hierarchical_difference_ci(worse[0], s[0], worse[0], s[0], house)
    assert one is not None and one.to_list() == [0.0, 0.0] and not one.resolved
    assert hierarchical_difference_ci(better, s, worse, s, house) == d  # deterministic


def test_strata_keep_each_pooled_row_in_every_resample() -> None:
    """A side pooling two rows (a group mean) of two seeds each, one row far above the other: drawn
    within their rows, every resample averages both rows; drawn across them, some resamples hold
    one row only, and the interval is wider."""
    rng = np.random.default_rng(6)
    house = np.repeat(np.arange(40), 10)
    s = np.broadcast_to(rng.integers(10, 31, size=house.size), (4, house.size))
    c = rng.binomial(s, np.array([0.3, 0.3, 0.7, 0.7])[:, None])
    within = hierarchical_accuracy_ci(c, s, house, strata=["x", "x", "y", "y"])
    across = hierarchical_accuracy_ci(c, s, house)
    assert within is not None and across is not None and within.value == across.value
    assert within.half_width < across.half_width / 3


def test_mismatched_inputs_are_refused() -> None:
    c = np.ones((2, 4))
    with pytest.raises(ValueError, match="houses must name the house of each of the 4 episodes"):
        hierarchical_accuracy_ci(c, c, ["h1", "h2", "h3"])
    with pytest.raises(ValueError, match="same episodes"):
        hierarchical_difference_ci(c, c, c[:, :3], c[:, :3], ["h1"] * 4)
    with pytest.raises(ValueError, match="strata must give the row of each of the 2 seeds"):
        hierarchical_accuracy_ci(c, c, ["h1"] * 4, strata=[0])
    with pytest.raises(ValueError, match="correct <= scored"):
        hierarchical_accuracy_ci([3], [2], ["h1"])


def test_house_of_reads_the_simulators_keys_and_refuses_others() -> None:
    assert house_of("test-000001.tar/h000286-e0003-leave_and_return") == "h000286"
    assert house_of("h000012-e0000-objectnav") == "h000012"
    assert house_of("C:\\data\\test-000001.tar\\h000007-e0001-objectnav") == "h000007"
    for bad in ("test-000000.tar/ep_00001", "test-000000.tar/ep0004", "h12"):
        with pytest.raises(UserError, match="names no house") as err:
            house_of(bad)
        assert "\n" not in str(err.value)


def test_holm_step_down() -> None:
    assert holm([]) == []
    assert holm([0.01, 0.04, 0.03, 0.5]) == pytest.approx([0.04, 0.09, 0.09, 0.5])
    # monotone in the raw p, never below it, capped at 1
    p = [0.2, 0.001, 0.3, 0.02, 0.02]
    adj = holm(p)
    assert all(a >= q for a, q in zip(adj, p)) and max(adj) <= 1.0
    assert [adj[i] for i in np.argsort(p, kind="stable")] == sorted(adj)
    # a single comparison is not adjusted; m equal p-values are each multiplied by m
    assert holm([0.03]) == [0.03] and holm([0.01] * 3) == pytest.approx([0.03] * 3)
    with pytest.raises(ValueError, match="holm"):
        holm([0.1, 1.5])


def test_p_value_matches_the_interval() -> None:
    """The interval excludes the threshold about when p < 0.05 (definition 8)."""
    rng = np.random.default_rng(7)
    house = np.repeat(np.arange(30), 10)
    s = np.broadcast_to(rng.integers(10, 31, size=house.size), (2, house.size))
    base = rng.binomial(s, 0.5)
    for gain in (0.0, 0.01, 0.02, 0.04, 0.08):
        better = np.minimum(s, base + rng.binomial(s - base, gain))
        d = hierarchical_difference_ci(better, s, base, s, house)
        assert d is not None and 0.0 <= d.p_value() <= 1.0
        if d.p_value() < 0.04:
            assert d.resolved
        if d.p_value() > 0.06:
            assert not d.resolved


def test_fast_enough_for_a_report() -> None:
    """2000 resamples of 1000 episodes x 3 seeds, a difference of two such rows: well under a second."""
    rng = np.random.default_rng(8)
    c, s, house = _study(rng, houses=100, per_house=10, seeds=3)
    t0 = time.perf_counter()
    d = hierarchical_difference_ci(c, s, c[::-1], s, house)
    took = time.perf_counter() - t0
    assert d is not None and d.draws.shape == (2000,) and took < 0.5
