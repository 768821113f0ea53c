"""`AuxLoss`: the one contract every pretraining objective honours."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from embodied_aux.data.batch import TrajectoryBatch
from embodied_aux.data.schema import NUM_ACTIONS
from embodied_aux.models.agent import Agent, AgentOutput


@dataclass(frozen=True)
class AgentDims:
    """Sizes of the agent an objective is attached to; its heads are built from these.

    Attributes:
        feature_channels: C of the backbone features V [C, 7, 7].
        obs_dim: size of O flattened (32 * 7 * 7 = 1568).
        obs_channels: channels of O (32).
        belief_dim: GRU hidden size (512).
        num_actions: size of the action space (8).
    """

    feature_channels: int
    obs_dim: int = 1568
    obs_channels: int = 32
    belief_dim: int = 512
    num_actions: int = NUM_ACTIONS


class AuxLoss(nn.Module):
    """Base class of pretraining objectives (published under entry-point group ``embodied_aux.losses``).

    Life cycle, driven by the pretraining module:

    1. ``__init__(**hyperparameters)``: keyword-only, typed, plain data (they go into the CLI, YAML
       and checkpoints). Validate here and raise ``ValueError`` quoting the bad value.
    2. :meth:`build` once, with the agent's sizes: create heads here (they are trained with the agent).
    3. Per training step, with a ``torch.Generator`` seeded from the step: if ``goal_dim > 0``,
       :meth:`goal` supplies a per-step goal fused into O before the GRU; then :meth:`forward`
       returns ``{"loss": scalar, **metrics}``. Every other scalar in the dict is logged.
    4. After every optimizer step, :meth:`after_optimizer_step` with the agent (default: nothing).
       For state the optimizer does not train, e.g. an EMA target network (``pbl``). It runs on
       every DDP rank after the same step, so a deterministic update keeps ranks in sync; keep
       such state in frozen parameters or buffers so checkpoints save and restore it.

    Rules: never let pairs or windows cross an episode's end or padding (``out.mask``,
    ``out.lengths``); draw every random choice from ``generator``; keep the loss finite for
    episodes of length 1. ``embodied_aux.losses.testing`` checks all of this.

    Class attributes:
        goal_dim: size of the goal the objective supplies (0: none).
        action_metric: name of the metric that is single-step action accuracy (the study's
            Table 1), or None.
    """

    goal_dim: ClassVar[int] = 0
    action_metric: ClassVar[str | None] = None

    def __init__(self) -> None:
        super().__init__()
        self.dims: AgentDims | None = None

    def build(self, dims: AgentDims) -> None:
        """Create the objective's heads for an agent of these sizes. Subclasses call super()."""
        self.dims = dims

    def goal(self, obs: Tensor, mask: Tensor, batch: TrajectoryBatch, generator: torch.Generator) -> tuple[Tensor, dict[str, Any]]:
        """Goal embedding per step, [B, T, goal_dim], from O [B, T, 32, 7, 7], plus any sampling
        state the objective needs again in :meth:`forward` (it arrives as ``out.goal_info``)."""
        raise NotImplementedError(f"{type(self).__name__} has goal_dim={self.goal_dim} but no goal()")

    def forward(self, out: AgentOutput, batch: TrajectoryBatch, generator: torch.Generator) -> dict[str, Tensor]:  # noqa: D401
        """Return ``{"loss": scalar tensor, **metrics}``."""
        raise NotImplementedError

    def after_optimizer_step(self, agent: Agent) -> None:
        """Called by the trainer after each optimizer step (not on accumulation-only batches)."""

    def extra_repr(self) -> str:
        return f"goal_dim={self.goal_dim}"


def _bound(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else repr(x)


def check_range(name: str, value: Any, low: float | None = None, high: float | None = None, *,
                low_open: bool = False, high_open: bool = False, why: str = "") -> Any:
    """``value`` when it is a number within the bounds; else a one-line ``ValueError`` quoting it.

    The one check every objective's keyword-only hyper-parameters go through, so that each says
    what it expected in the same words. ``low``/``high``: the bounds (None: unbounded), inclusive
    unless ``low_open``/``high_open``; ``why``: said after the bounds. NaN and booleans fail.

    >>> check_range("horizon", 4, 1)
    4
    >>> check_range("subsample_rate", 0.0, 0, 1, low_open=True)
    Traceback (most recent call last):
    ...
    ValueError: subsample_rate must be in (0, 1], got 0.0
    """
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    if ok and low is not None:
        ok = value > low if low_open else value >= low
    if ok and high is not None:
        ok = value < high if high_open else value <= high
    if ok and value != value:  # NaN compares false to everything, unbounded included
        ok = False
    if not ok:
        if high is None:
            bounds = f"{'>' if low_open else '>='} {_bound(low)}" if low is not None else "a number"
        elif low is None:
            bounds = f"{'<' if high_open else '<='} {_bound(high)}"
        else:
            bounds = f"in {'(' if low_open else '['}{_bound(low)}, {_bound(high)}{')' if high_open else ']'}"
        raise ValueError(f"{name} must be {bounds}{f' ({why})' if why else ''}, got {value!r}")
    return value


def masked_mean(values: Tensor, mask: Tensor) -> Tensor:
    """Mean of ``values`` over True entries of ``mask``; 0 (with gradient) when none are set.

    The masked-out entries are selected away, not multiplied by 0: a NaN or inf at a padded step
    (``0 * nan`` is NaN) never reaches the loss or its gradient, as torchrl's ``_reduce_loss``.

    >>> import torch
    >>> masked_mean(torch.tensor([1.0, 3.0, float("nan")]), torch.tensor([True, True, False]))
    tensor(2.)
    """
    mask = mask.to(torch.bool)
    kept = torch.where(mask, values, torch.zeros((), dtype=values.dtype, device=values.device))
    return kept.sum() / mask.to(values.dtype).sum().clamp(min=1.0)


def action_cross_entropy(logits: Tensor, target: Tensor, mask: Tensor, *, label_smoothing: float = 0.0) -> tuple[Tensor, Tensor]:
    """Masked mean cross-entropy and (detached) accuracy of action logits [..., A] for targets [...].

    The readout loss most action-predicting objectives share; ``target`` must hold valid indices
    everywhere (clamp ``PAD_ACTION`` first: masked-out entries are ignored, not skipped).

    >>> import torch
    >>> logits = torch.tensor([[[4.0, 0.0], [0.0, 4.0], [4.0, 0.0]]])
    >>> loss, acc = action_cross_entropy(logits, torch.tensor([[0, 0, 1]]), torch.tensor([[True, True, False]]))
    >>> round(float(acc), 2), bool(loss > 0)
    (0.5, True)
    """
    ce = F.cross_entropy(logits.reshape(-1, logits.shape[-1]), target.reshape(-1), reduction="none",
                         label_smoothing=label_smoothing).view_as(target)
    correct = (logits.argmax(-1) == target).to(ce.dtype)
    return masked_mean(ce, mask), masked_mean(correct, mask).detach()


def run_objective(loss: AuxLoss, agent: Any, features: Tensor, batch: TrajectoryBatch,
                  generator: torch.Generator) -> tuple[AgentOutput, dict[str, Tensor]]:
    """One pretraining step on backbone features V: the objective's goal (if any), the agent, the
    objective. `~embodied_aux.pretrain.PretrainModule` and the plugin test kit both run this."""
    goal_fn = None
    if loss.goal_dim:
        goal_fn = lambda obs, mask: loss.goal(obs, mask, batch, generator)  # noqa: E731
    out = agent(features, batch.lengths, batch.mask, goal_fn, actions=batch.actions)
    return out, loss(out, batch, generator)
