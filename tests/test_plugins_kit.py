"""The contract kit has teeth: deliberately broken objectives fail the check aimed at their bug."""
from __future__ import annotations

from typing import Any

import pytest
import torch
from torch import Tensor, nn
from torch.nn import functional as F

from embodied_aux.losses import AgentDims, AuxLoss, masked_mean
from embodied_aux.losses.testing import check_loss, contract_checks


class _Readout(AuxLoss):
    """A readout of B_t predicting a_t (the correct baseline the broken ones start from)."""

    def build(self, dims: AgentDims) -> None:
        super().build(dims)
        self.head = nn.Linear(dims.belief_dim, dims.num_actions)

    def ce(self, out: Any, batch: Any) -> Tensor:
        return F.cross_entropy(self.head(out.beliefs).flatten(0, 1), batch.actions.clamp(min=0).flatten(), reduction="none").view_as(batch.actions)

    def forward(self, out: Any, batch: Any, generator: torch.Generator) -> dict[str, Tensor]:
        return {"loss": masked_mean(self.ce(out, batch), out.mask)}


class UsesPadding(_Readout):
    """Averages over padded steps too."""

    def forward(self, out: Any, batch: Any, generator: torch.Generator) -> dict[str, Tensor]:
        return {"loss": self.ce(out, batch).mean()}


class GlobalRNG(_Readout):
    """Subsamples with the global RNG instead of the step's generator."""

    def forward(self, out: Any, batch: Any, generator: torch.Generator) -> dict[str, Tensor]:
        keep = torch.rand(out.mask.shape) < 0.5
        return {"loss": masked_mean(self.ce(out, batch), out.mask & keep)}


class UnusedHead(_Readout):
    """Builds a head it never uses."""

    def build(self, dims: AgentDims) -> None:
        super().build(dims)
        self.forgotten = nn.Linear(4, 4)


class NaNOnShort(_Readout):
    """Means over pairs (t, t+1) with .mean(), which is NaN when there are none."""

    def forward(self, out: Any, batch: Any, generator: torch.Generator) -> dict[str, Tensor]:
        valid = out.mask[:, 1:] & out.mask[:, :-1]
        return {"loss": self.ce(out, batch)[:, :-1][valid].mean()}


class PositionalArg(_Readout):
    """Takes a positional, untyped hyperparameter."""

    def __init__(self, scale=1.0) -> None:  # noqa: ANN001
        super().__init__()
        self.scale = scale


class BadMetric(_Readout):
    """Returns a vector metric."""

    def forward(self, out: Any, batch: Any, generator: torch.Generator) -> dict[str, Tensor]:
        return {"loss": masked_mean(self.ce(out, batch), out.mask), "per_step": out.mask.float().mean(0)}


@pytest.mark.parametrize("check", contract_checks())
def test_the_correct_baseline_passes_everything(check: str) -> None:
    check_loss(_Readout, check)


@pytest.mark.parametrize(
    ("cls", "check", "message"),
    [
        (UsesPadding, "test_padding_invariance", "padded steps change"),
        (GlobalRNG, "test_determinism", "same generator seed"),
        (UnusedHead, "test_gradients", "forgotten"),
        (NaNOnShort, "test_short_episodes_finite", "not finite"),
        (PositionalArg, "test_signature", "keyword-only"),
        (BadMetric, "test_output_dict", "per_step"),
    ],
)
def test_broken_objectives_fail_their_check(cls: type[AuxLoss], check: str, message: str) -> None:
    with pytest.raises(AssertionError, match=message):
        check_loss(cls, check)
