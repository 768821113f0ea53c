"""Anchor sampling (`embodied_aux.losses.anchors`): which anchors are kept, how they are weighted, and
why the weighted estimate is the full loss in expectation."""
from __future__ import annotations

import itertools
import math

import pytest
import torch

from embodied_aux.losses import PluginError, anchor_mean, check_anchor_fraction, create_loss, sample_anchors
from embodied_aux.losses.testing import paired_bias_z

ROLLOUT_OBJECTIVES = ("cpca", "cpca_softmax", "pbl", "hindsight_traj")


def _candidates(counts: list[int], t: int) -> torch.Tensor:
    return torch.arange(t)[None, :] < torch.tensor(counts)[:, None]


@pytest.mark.parametrize("fraction", [0.1, 0.25, 0.3, 0.5, 0.999])
def test_each_episode_keeps_ceil_fraction_of_its_candidates_and_weights_them_by_one_over_pi(fraction: float) -> None:
    counts = [0, 1, 2, 7, 10, 33]
    cand = _candidates(counts, 33)
    cand[5, 3] = False  # candidates need not be a prefix
    s = sample_anchors(cand, fraction, torch.Generator().manual_seed(0))
    assert bool((s.keep <= cand).all())
    for b in range(len(counts)):
        q = int(cand[b].sum())
        m = min(q, max(1, math.ceil(round(fraction * q, 9)))) if q else 0
        assert int(s.keep[b].sum()) == m
        if m:
            assert torch.equal(s.weight[b][s.keep[b]], torch.full((m,), q / m, dtype=torch.float64))
        assert bool((s.weight[b][~s.keep[b]] == 0).all())


def test_every_subset_of_an_episode_is_equally_likely() -> None:
    """Uniform without replacement: each of the C(5, 2) subsets of a 5-step episode about 1/10 of the time."""
    cand = _candidates([5], 5)
    seen: dict[tuple[int, ...], int] = {}
    draws = 4000
    for seed in range(draws):
        keep = sample_anchors(cand, 0.4, torch.Generator().manual_seed(seed)).keep[0]
        key = tuple(keep.nonzero().squeeze(1).tolist())
        seen[key] = seen.get(key, 0) + 1
    assert set(seen) == set(itertools.combinations(range(5), 2))
    expected, sd = draws / 10, (draws * 0.1 * 0.9) ** 0.5
    assert all(abs(n - expected) < 4 * sd for n in seen.values()), seen


def test_the_weighted_estimate_averages_to_the_full_mean_over_every_subset_exactly() -> None:
    """E[anchor_mean] = full mean, computed exactly: the average over all equally likely subsets.

    Two episodes (4 and 3 candidates, keeping 2 and 1): 6 x 3 joint subsets; the unweighted mean of
    the kept terms (what ignoring the inclusion probabilities gives) is biased on the same terms."""
    values = torch.tensor([[1.0, 5.0, 2.0, 8.0], [30.0, 20.0, 10.0, 0.0]], dtype=torch.float64)
    cand = _candidates([4, 3], 4)
    full = float(values[cand].mean())
    estimates, unweighted = [], []
    for first in itertools.combinations(range(4), 2):
        for second in itertools.combinations(range(3), 1):
            keep = torch.zeros_like(cand)
            keep[0, list(first)] = True
            keep[1, list(second)] = True
            weight = torch.where(keep, torch.tensor([[2.0], [3.0]], dtype=torch.float64), 0.0)
            estimates.append(float(anchor_mean(values[keep], weight[keep], cand.sum())))
            unweighted.append(float(values[keep].mean()))
    assert sum(estimates) / len(estimates) == pytest.approx(full, rel=1e-12)
    assert abs(sum(unweighted) / len(unweighted) - full) > 1.0  # 9.33 against 10.86


def test_fraction_one_keeps_everything_and_draws_nothing() -> None:
    cand = _candidates([3, 1, 0], 3)
    gen = torch.Generator().manual_seed(5)
    state = gen.get_state()
    s = sample_anchors(cand, 1.0, gen)
    assert torch.equal(s.keep, cand) and torch.equal(s.weight, cand.double())
    assert torch.equal(gen.get_state(), state)


def test_the_draw_is_the_seed_s() -> None:
    """The same seed keeps the same anchors (a step is reproducible); other seeds keep others."""
    cand = _candidates([6, 4], 8)
    a = sample_anchors(cand, 0.5, torch.Generator().manual_seed(3)).keep
    assert torch.equal(a, sample_anchors(cand, 0.5, torch.Generator().manual_seed(3)).keep)
    assert any(not torch.equal(a, sample_anchors(cand, 0.5, torch.Generator().manual_seed(s)).keep) for s in range(4, 10))


@pytest.mark.parametrize("bad", [0, 0.0, -0.25, 1.0001, 2, float("nan"), float("inf"), True, "0.5"])
def test_bad_fractions_are_one_line_errors_naming_the_option(bad: object) -> None:
    with pytest.raises(ValueError, match=r"^anchor_fraction must be in \(0, 1\]") as info:
        check_anchor_fraction(bad)  # type: ignore[arg-type]
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("name", ROLLOUT_OBJECTIVES)
@pytest.mark.parametrize("bad", [0.0, 1.5, -1.0])
def test_every_rollout_objective_refuses_a_bad_fraction_by_name(name: str, bad: float) -> None:
    with pytest.raises(PluginError, match=rf"loss '{name}' .*anchor_fraction must be in \(0, 1\].*got {bad!r}") as info:
        create_loss(name, anchor_fraction=bad)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("name", ROLLOUT_OBJECTIVES)
def test_the_fraction_arrives_from_the_command_line_as_a_float(name: str) -> None:
    """``--loss_args.anchor_fraction=0.25`` reaches the objective as the number (jsonargparse converts it)."""
    assert create_loss(name, anchor_fraction="0.25").anchor_fraction == 0.25
    assert create_loss(name).anchor_fraction == 1.0


def test_the_bias_statistic_is_about_one_without_bias_and_grows_with_it() -> None:
    gen = torch.Generator().manual_seed(1)
    noise = torch.randn(300, 20, generator=gen, dtype=torch.float64) * torch.linspace(0.1, 3.0, 20, dtype=torch.float64)
    assert 0.3 < paired_bias_z(noise) < 3.0
    assert paired_bias_z(noise + 0.6) > 20.0  # about 1 + 300 * 20 * 0.36 / 66
    assert paired_bias_z(torch.zeros(10, 3, dtype=torch.float64)) == 0.0
    assert paired_bias_z(torch.ones(10, 3, dtype=torch.float64)) == float("inf")
