"""The shared helpers of `embodied_aux.losses.base`: `masked_mean` and `check_range`."""
from __future__ import annotations

import math

import pytest
import torch

from embodied_aux.losses import check_range, masked_mean


@pytest.mark.parametrize("poison", [float("nan"), float("inf"), float("-inf")])
def test_masked_mean_ignores_nan_and_inf_in_padding_in_value_and_gradient(poison: float) -> None:
    mask = torch.tensor([[True, True, False], [True, False, False]])
    clean = torch.tensor([[1.0, 2.0, 0.0], [4.0, 0.0, 0.0]], requires_grad=True)
    dirty = torch.tensor([[1.0, 2.0, poison], [4.0, poison, 7.0]], requires_grad=True)
    a, b = masked_mean(clean, mask), masked_mean(dirty, mask)
    assert torch.equal(a, b) and math.isclose(a.detach().item(), 7.0 / 3.0, rel_tol=1e-6)
    (ga,), (gb,) = torch.autograd.grad(a, [clean]), torch.autograd.grad(b, [dirty])
    assert torch.equal(ga, gb)
    assert torch.equal(ga, mask.float() / 3.0)


def test_masked_mean_of_an_empty_mask_is_zero_with_a_gradient() -> None:
    x = torch.tensor([float("nan"), 1.0], requires_grad=True)
    y = masked_mean(x, torch.tensor([False, False]))
    assert y.detach().item() == 0.0
    (g,) = torch.autograd.grad(y, [x])
    assert torch.equal(g, torch.zeros(2))


def test_masked_mean_equals_the_multiply_form_where_no_padding_is_poisoned() -> None:
    """Select, not multiply, changes no number where nothing is NaN (every objective's loss as before)."""
    gen = torch.Generator().manual_seed(0)
    values = torch.randn(7, 11, generator=gen)
    mask = torch.rand(7, 11, generator=gen) > 0.3
    old = (values * mask.float()).sum() / mask.float().sum().clamp(min=1.0)
    assert torch.equal(masked_mean(values, mask), old)


@pytest.mark.parametrize("args, kwargs, message", [
    (("horizon", 0, 1), {}, "horizon must be >= 1, got 0"),
    (("subsample_rate", 0.0, 0, 1), {"low_open": True}, "subsample_rate must be in (0, 1], got 0.0"),
    (("label_smoothing", 1.0, 0, 1), {"high_open": True}, "label_smoothing must be in [0, 1), got 1.0"),
    (("reverse_weight", -0.5, 0), {}, "reverse_weight must be >= 0, got -0.5"),
    (("weight", 0, 0), {"low_open": True}, "weight must be > 0, got 0"),
    (("min_length", 1, 2), {"why": "a distance needs two frames"}, "min_length must be >= 2 (a distance needs two frames), got 1"),
    (("ema_decay", float("nan"), 0, 1), {"high_open": True}, "ema_decay must be in [0, 1), got nan"),
    (("hidden", True, 1), {}, "hidden must be >= 1, got True"),
    (("hidden", "8", 1), {}, "hidden must be >= 1, got '8'"),
])
def test_check_range_says_what_it_expected_and_quotes_the_value(args: tuple, kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError) as exc:
        check_range(*args, **kwargs)
    assert str(exc.value) == message


def test_check_range_returns_a_value_within_its_bounds() -> None:
    assert check_range("horizon", 1, 1) == 1
    assert check_range("subsample_rate", 1.0, 0, 1, low_open=True) == 1.0
    assert check_range("label_smoothing", 0.0, 0, 1, high_open=True) == 0.0


def test_every_builtin_plugin_reports_a_bad_hyper_parameter_through_check_range(monkeypatch: pytest.MonkeyPatch) -> None:
    """The plugins' own checks are the shared helper's (one wording): a bad value is refused with it."""
    from embodied_aux.losses import get_loss_class

    bad = {"imitation": {"label_smoothing": 1.0}, "inv_dyn": {"subsample_rate": 0.0}, "fwd_dyn": {"action_embed_dim": 0},
           "simple_fwd_dyn": {"action_embed_dim": 0}, "simple_inv_dyn": {"label_smoothing": -0.1},
           "temp_dist": {"min_length": 1}, "simple_temp_dist": {"hidden": 0}, "cpca": {"horizon": 0},
           "cpca_softmax": {"embed_dim": 0}, "hindsight_obs": {"max_distance": 0}, "hindsight_traj": {"max_length": 0}}
    calls: list[str] = []
    import embodied_aux.losses.base as base

    real = base.check_range

    def spy(name: str, *a: object, **k: object) -> object:
        calls.append(name)
        return real(name, *a, **k)

    for loss, kwargs in bad.items():
        cls = get_loss_class(loss)
        module = __import__(cls.__module__, fromlist=["check_range"])
        monkeypatch.setattr(module, "check_range", spy)
        (name,) = kwargs
        with pytest.raises(ValueError, match=f"^{name} must be"):
            cls(**kwargs)
        assert name in calls, loss
