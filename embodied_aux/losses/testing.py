"""Contract tests every pretraining objective runs in its own test suite (ours and third parties').

Subclass :class:`AuxLossContract` in a pytest module (the subclass's name must start with ``Test``)
and point it at your class; pytest then runs every check below on your objective::

    from embodied_aux.losses.testing import AuxLossContract
    from my_plugin import MyLoss

    class TestMyLoss(AuxLossContract):
        loss_cls = MyLoss
        loss_kwargs = {"horizon": 2}   # optional: constructor arguments for the checks

The checks run a small real :class:`~embodied_aux.models.Agent` (8 feature channels, 32 GRU units,
O still 1568-d as in the design) on generated batches of mixed episode lengths (including length 1)
whose features come from a frozen random convolution, so each check takes well under a second:

* ``test_signature``: constructor arguments are keyword-only, typed plain data, with defaults.
* ``test_output_dict``: a finite scalar ``loss`` that carries gradient, scalar finite metrics, and
  ``action_metric`` (if set) among them.
* ``test_gradients``: gradients reach the compressor, the GRU, the goal fusion (goal objectives)
  and every parameter of the objective; the frozen backbone gets none.
* ``test_padding_invariance``: changing features and actions at padded steps (even to valid
  actions) changes neither the loss nor any gradient.
* ``test_determinism``: the same generator seed gives the same loss and metrics.
* ``test_state_dict_round_trip``: a fresh instance loaded from a ``weights_only`` checkpoint gives
  the same loss.
* ``test_optimisation_lowers_loss``: a few Adam steps on a fixed tiny batch lower the loss.
* ``test_short_episodes_finite``: a batch of length-1 and length-2 episodes gives a finite loss.
* ``test_goal_shape``: a goal-supplying objective returns a finite goal of shape [B, T, goal_dim].

An objective with an ``anchor_fraction`` argument (a rollout from a sample of each episode's steps,
`embodied_aux.losses.sample_anchors`) also calls :func:`assert_anchor_sampling_unbiased` in its
tests: over many generator seeds the sampled loss and gradients average to the full ones.

The module imports only torch and embodied-aux (no pytest), so the helpers
(:func:`make_batch`, :func:`make_agent`, :func:`run_loss`, :class:`FrozenBackbone`) can be used in
scripts and notebooks as well.

>>> from embodied_aux.losses.testing import make_batch
>>> batch = make_batch(lengths=(3, 1))
>>> batch.actions.shape, batch.mask.tolist()
(torch.Size([2, 3]), [[True, True, True], [True, False, False]])
"""
from __future__ import annotations

import contextlib
import inspect
import io
import typing
from dataclasses import dataclass, replace
from typing import Any, ClassVar, Iterator, Literal, Sequence

import torch
from torch import Tensor, nn

from embodied_aux.data.batch import PAD_ACTION, TrajectoryBatch
from embodied_aux.data.schema import DONE, NUM_ACTIONS
from embodied_aux.losses.base import AgentDims, AuxLoss, run_objective
from embodied_aux.models.action_embedding import PREV_ACTION_EMBED
from embodied_aux.models.agent import Agent, AgentOutput

__all__ = [
    "AuxLossContract",
    "AnchorCheck",
    "assert_anchor_sampling_unbiased",
    "DEFAULT_LENGTHS",
    "FrozenBackbone",
    "assert_trains_under_bf16_autocast",
    "build_loss",
    "check_loss",
    "contract_checks",
    "make_agent",
    "make_batch",
    "run_loss",
    "single_thread",
]

#: Episode lengths of the kit's batches: mixed, including 1, long enough for pair/window objectives.
DEFAULT_LENGTHS: tuple[int, ...] = (12, 1, 5, 9)
FRAME_SIZE = 14  # tiny frames; the frozen backbone's stride-2 conv turns them into 7x7 maps
PLAIN_TYPES = (int, float, bool, str)


class FrozenBackbone(nn.Module):
    """A seeded random conv turning uint8 frames [B, T, 14, 14, 3] into features [B, T, C, 7, 7].

    It stands in for the real frozen backbone: no parameter requires grad, and the kit checks that
    no objective changes that.
    """

    def __init__(self, channels: int = 8, seed: int = 0) -> None:
        super().__init__()
        gen = torch.Generator().manual_seed(seed)
        self.conv = nn.Conv2d(3, channels, kernel_size=2, stride=2)
        with torch.no_grad():
            self.conv.weight.copy_(torch.randn(self.conv.weight.shape, generator=gen) * 0.5)
            self.conv.bias.copy_(torch.randn(self.conv.bias.shape, generator=gen) * 0.1)
        self.requires_grad_(False)
        self.eval()

    @torch.no_grad()
    def forward(self, frames: Tensor) -> Tensor:
        b, t = frames.shape[:2]
        x = frames.flatten(0, 1).permute(0, 3, 1, 2).float() / 255.0
        return torch.relu(self.conv(x)).unflatten(0, (b, t))


def make_batch(lengths: Sequence[int] = DEFAULT_LENGTHS, *, seed: int = 0, num_actions: int = NUM_ACTIONS) -> TrajectoryBatch:
    """A padded batch of random episodes with uint8 frames; each episode's last action is ``done``."""
    gen = torch.Generator().manual_seed(seed)
    lengths_t = torch.tensor(list(lengths), dtype=torch.long)
    if (lengths_t < 1).any():
        raise ValueError(f"episode lengths must be >= 1, got {list(lengths)}")
    b, t = len(lengths), int(lengths_t.max())
    mask = torch.arange(t)[None, :] < lengths_t[:, None]
    frames = torch.randint(0, 256, (b, t, FRAME_SIZE, FRAME_SIZE, 3), generator=gen, dtype=torch.uint8)
    frames = frames * mask[:, :, None, None, None].to(torch.uint8)
    actions = torch.randint(0, min(num_actions, DONE), (b, t), generator=gen)
    actions[torch.arange(b), lengths_t - 1] = DONE
    actions = actions.masked_fill(~mask, PAD_ACTION)
    return TrajectoryBatch(
        actions=actions,
        lengths=lengths_t,
        mask=mask,
        frames=frames,
        goal_object=torch.full((b,), -1, dtype=torch.long),
        return_start=torch.full((b,), -1, dtype=torch.long),
        tasks=["explore"] * b,
        keys=[f"kit/{i:03d}" for i in range(b)],
        meta=[{"task": "explore"} for _ in range(b)],
    )


def perturb_padding(batch: TrajectoryBatch, *, seed: int = 123) -> TrajectoryBatch:
    """The same batch with random frames and random *valid* actions at every padded step."""
    gen = torch.Generator().manual_seed(seed)
    pad = ~batch.mask
    assert batch.frames is not None
    noise = torch.randint(0, 256, batch.frames.shape, generator=gen, dtype=torch.uint8)
    frames = torch.where(pad[:, :, None, None, None], noise, batch.frames)
    actions = torch.where(pad, torch.randint(0, NUM_ACTIONS, batch.actions.shape, generator=gen), batch.actions)
    return replace(batch, frames=frames, actions=actions)


def make_agent(goal_dim: int = 0, *, channels: int = 8, hidden_size: int = 32, seed: int = 0,
               prev_action_embed: int = PREV_ACTION_EMBED) -> Agent:
    """A small real agent (O stays 32x7x7 = 1568-d, as the design fixes it), with the previous-action
    embedding the pretraining module gives it by default."""
    torch.manual_seed(seed)
    return Agent(in_channels=channels, goal_dim=goal_dim, hidden_size=hidden_size, prev_action_embed=prev_action_embed)


def build_loss(loss: AuxLoss, agent: Agent, *, seed: int = 0) -> AuxLoss:
    """Call ``loss.build`` with the agent's sizes under a fixed seed (so heads are reproducible)."""
    torch.manual_seed(seed)
    loss.build(AgentDims(feature_channels=agent.in_channels, obs_dim=agent.obs_dim, belief_dim=agent.hidden_size))
    return loss


def run_loss(
    loss: AuxLoss,
    agent: Agent,
    batch: TrajectoryBatch,
    *,
    backbone: nn.Module | None = None,
    seed: int = 0,
) -> tuple[dict[str, Tensor], AgentOutput]:
    """One step exactly as the pretraining module runs it: backbone, goal, agent, objective."""
    generator = torch.Generator().manual_seed(seed)
    if batch.features is not None:
        features = batch.features
    else:
        backbone = backbone if backbone is not None else FrozenBackbone(agent.in_channels)
        assert batch.frames is not None
        features = backbone(batch.frames)
    out, result = run_objective(loss, agent, features, batch, generator)
    return result, out


@contextlib.contextmanager
def single_thread() -> Iterator[None]:
    """Run torch on one intra-op thread inside the block (restored after).

    The kit's tensors are tiny: a second thread only adds synchronisation, and on a shared CI
    machine an oversubscribed thread pool makes the checks several times slower.
    """
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def assert_trains_under_bf16_autocast(loss: AuxLoss, agent: Agent, batch: TrajectoryBatch, *, atol: float = 5e-2) -> None:
    """``--trainer.precision=bf16-mixed`` on CPU: one step of ``loss`` (built on ``agent``) under
    bfloat16 autocast runs, its loss is within ``atol`` of the float32 step's, and every gradient it
    produces is finite (an objective's float32 islands, e.g. a recurrence, must accept bf16 inputs)."""
    with single_thread():
        full, _ = run_loss(loss, agent, batch)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            mixed, _ = run_loss(loss, agent, batch)
        mixed["loss"].backward()
    torch.testing.assert_close(mixed["loss"].detach().float(), full["loss"].detach().float(), atol=atol, rtol=0)
    grads = [p.grad for p in [*loss.parameters(), *agent.parameters()] if p.grad is not None]
    assert grads and all(bool(torch.isfinite(g).all()) for g in grads), "no gradient, or a non-finite one"


def _is_plain_annotation(annotation: Any) -> bool:
    if annotation in PLAIN_TYPES:
        return True
    origin = typing.get_origin(annotation)
    if origin is Literal:
        return all(isinstance(v, PLAIN_TYPES) for v in typing.get_args(annotation))
    return False


def _grads(modules: dict[str, nn.Module]) -> dict[str, Tensor | None]:
    return {f"{m}.{n}": p.grad for m, mod in modules.items() for n, p in mod.named_parameters() if p.requires_grad}


class AuxLossContract:
    """Base class of a plugin's contract tests; subclass it as ``TestSomething`` in a test module.

    Class attributes to set:
        loss_cls: the objective's class (or override :meth:`make_loss`).
        loss_kwargs: constructor arguments used by every check (default: none).
        lengths: episode lengths of the generated batch (mixed, with a length-1 episode).
        optimisation_steps / learning_rate: the "a few steps lower the loss" check.
        atol: tolerance of the padding-invariance and round-trip comparisons.
    """

    loss_cls: ClassVar[type[AuxLoss] | None] = None
    loss_kwargs: ClassVar[dict[str, Any]] = {}
    lengths: ClassVar[tuple[int, ...]] = DEFAULT_LENGTHS
    channels: ClassVar[int] = 8
    hidden_size: ClassVar[int] = 32
    optimisation_steps: ClassVar[int] = 15
    learning_rate: ClassVar[float] = 3e-3
    atol: ClassVar[float] = 1e-5

    # -- hooks -----------------------------------------------------------------------------------
    def setup_method(self, method: Any = None) -> None:
        """pytest calls this before each check: one torch thread for the tiny tensors (see single_thread)."""
        self._threads = torch.get_num_threads()
        torch.set_num_threads(1)

    def teardown_method(self, method: Any = None) -> None:
        torch.set_num_threads(getattr(self, "_threads", torch.get_num_threads()))

    def make_loss(self) -> AuxLoss:
        """A fresh, unbuilt instance of the objective under test."""
        if self.loss_cls is None:
            raise TypeError(f"{type(self).__name__}: set loss_cls or override make_loss()")
        return self.loss_cls(**self.loss_kwargs)

    def make_setup(self, *, seed: int = 0) -> tuple[AuxLoss, Agent, TrajectoryBatch]:
        loss = self.make_loss()
        agent = make_agent(loss.goal_dim, channels=self.channels, hidden_size=self.hidden_size, seed=seed)
        build_loss(loss, agent, seed=seed + 1)
        return loss, agent, make_batch(self.lengths)

    def _cls(self) -> type[AuxLoss]:
        return type(self.make_loss())

    # -- checks ----------------------------------------------------------------------------------
    def test_signature(self) -> None:
        cls = self._cls()
        assert issubclass(cls, AuxLoss), f"{cls!r} is not an AuxLoss subclass"
        doc = inspect.getdoc(cls) or ""
        assert doc.strip(), f"{cls.__name__} needs a docstring whose first line is its one-line summary"
        hints = typing.get_type_hints(cls.__init__)
        for name, param in inspect.signature(cls.__init__).parameters.items():
            if name == "self":
                continue
            assert param.kind is inspect.Parameter.KEYWORD_ONLY, f"{cls.__name__}: argument {name!r} must be keyword-only"
            assert param.default is not inspect.Parameter.empty, f"{cls.__name__}: argument {name!r} needs a default"
            assert name in hints and _is_plain_annotation(hints[name]), (
                f"{cls.__name__}: argument {name!r} must be annotated int, float, bool, str or a Literal of them "
                f"(got {hints.get(name)!r}): it goes into YAML and checkpoints"
            )
        assert isinstance(cls.goal_dim, int) and cls.goal_dim >= 0, f"{cls.__name__}.goal_dim must be an int >= 0"

    def test_output_dict(self) -> None:
        loss, agent, batch = self.make_setup()
        result, _ = run_loss(loss, agent, batch)
        assert isinstance(result, dict) and "loss" in result, f"forward must return a dict with 'loss', got {result!r}"
        value = result["loss"]
        assert isinstance(value, Tensor) and value.dim() == 0, f"'loss' must be a scalar tensor, got {value!r}"
        assert torch.isfinite(value), f"'loss' is not finite: {value}"
        assert value.requires_grad, "'loss' carries no gradient"
        for key, metric in result.items():
            assert isinstance(key, str) and key, f"metric names must be non-empty strings, got {key!r}"
            assert isinstance(metric, Tensor) and metric.numel() == 1, f"metric {key!r} must be a scalar tensor, got {metric!r}"
            assert torch.isfinite(metric).all(), f"metric {key!r} is not finite: {metric}"
        if loss.action_metric is not None:
            assert loss.action_metric in result, f"action_metric {loss.action_metric!r} is not among the metrics {sorted(result)}"
            assert 0.0 <= float(result[loss.action_metric].detach()) <= 1.0

    def test_gradients(self) -> None:
        loss, agent, batch = self.make_setup()
        backbone = FrozenBackbone(self.channels)
        result, _ = run_loss(loss, agent, batch, backbone=backbone)
        result["loss"].backward()
        for part in ("compressor", "state_encoder") + (("goal_fusion",) if loss.goal_dim else ()):
            grads = [p.grad for p in getattr(agent, part).parameters()]
            assert all(g is not None for g in grads), f"no gradient reaches the agent's {part}"
            assert any(float(g.abs().sum()) > 0 for g in grads if g is not None), f"the agent's {part} gets an all-zero gradient"
        params = dict(loss.named_parameters())
        for name, p in params.items():
            if p.requires_grad:
                assert p.grad is not None, f"parameter {name!r} of the objective gets no gradient (unused head?)"
                assert torch.isfinite(p.grad).all(), f"parameter {name!r} of the objective has a non-finite gradient"
        if params:
            assert any(p.grad is not None and float(p.grad.abs().sum()) > 0 for p in params.values()), "the objective's heads get no gradient"
        assert all(p.grad is None for p in backbone.parameters()), "the frozen backbone received a gradient"
        assert not any(p.requires_grad for p in backbone.parameters()), "the objective unfroze the backbone"

    def test_padding_invariance(self) -> None:
        loss, agent, batch = self.make_setup()
        result, _ = run_loss(loss, agent, batch)
        result["loss"].backward()
        modules = {"agent": agent, "loss": loss}
        grads = {k: (None if g is None else g.clone()) for k, g in _grads(modules).items()}
        agent.zero_grad(set_to_none=True)
        loss.zero_grad(set_to_none=True)
        result2, _ = run_loss(loss, agent, perturb_padding(batch))
        result2["loss"].backward()
        torch.testing.assert_close(result2["loss"], result["loss"], atol=self.atol, rtol=1e-4, msg="padded steps change the loss")
        for key, g in _grads(modules).items():
            if grads[key] is None:
                assert g is None, f"padded steps change whether {key} gets a gradient"
            else:
                assert g is not None
                torch.testing.assert_close(g, grads[key], atol=self.atol, rtol=1e-4, msg=f"padded steps change the gradient of {key}")

    def test_determinism(self) -> None:
        loss, agent, batch = self.make_setup()
        first, _ = run_loss(loss, agent, batch, seed=7)
        second, _ = run_loss(loss, agent, batch, seed=7)
        assert first.keys() == second.keys()
        for key in first:
            assert torch.equal(first[key], second[key]), f"{key!r} differs between two runs with the same generator seed"

    def test_state_dict_round_trip(self) -> None:
        loss, agent, batch = self.make_setup()
        state = loss.state_dict()
        buffer = io.BytesIO()
        torch.save(state, buffer)
        buffer.seek(0)
        restored_state = torch.load(buffer, weights_only=True)
        fresh = self.make_loss()
        agent_dims_seed = 99  # different initialisation, so only load_state_dict can make them equal
        build_loss(fresh, agent, seed=agent_dims_seed)
        fresh.load_state_dict(restored_state)
        with torch.no_grad():
            a, _ = run_loss(loss, agent, batch, seed=3)
            b, _ = run_loss(fresh, agent, batch, seed=3)
        torch.testing.assert_close(b["loss"], a["loss"], atol=self.atol, rtol=1e-5, msg="state-dict round trip changes the loss")

    def test_optimisation_lowers_loss(self) -> None:
        loss, agent, batch = self.make_setup()
        backbone = FrozenBackbone(self.channels)
        params = [p for p in list(agent.parameters()) + list(loss.parameters()) if p.requires_grad]
        opt = torch.optim.Adam(params, lr=self.learning_rate)
        values = []
        for _ in range(self.optimisation_steps):
            opt.zero_grad(set_to_none=True)
            result, _ = run_loss(loss, agent, batch, backbone=backbone, seed=5)  # fixed sampling: a fixed objective
            result["loss"].backward()
            opt.step()
            values.append(float(result["loss"].detach()))
        with torch.no_grad():
            final = float(run_loss(loss, agent, batch, backbone=backbone, seed=5)[0]["loss"])
        assert final < values[0], f"{self.optimisation_steps} Adam steps did not lower the loss: {values[0]:.5f} -> {final:.5f}"

    def test_short_episodes_finite(self) -> None:
        loss, agent, _ = self.make_setup()
        for lengths in ((1,), (1, 1, 2), (2, 1)):
            result, _ = run_loss(loss, agent, make_batch(lengths))
            for key, value in result.items():
                assert torch.isfinite(value).all(), f"{key!r} is not finite on episodes of lengths {lengths}: {value}"

    def test_goal_shape(self) -> None:
        loss, agent, batch = self.make_setup()
        if not loss.goal_dim:
            return  # not a goal-supplying objective: nothing to check
        result, out = run_loss(loss, agent, batch)
        assert out.goal is not None
        expected = (batch.batch_size, batch.max_len, loss.goal_dim)
        assert tuple(out.goal.shape) == expected, f"goal has shape {tuple(out.goal.shape)}, expected {expected}"
        assert torch.isfinite(out.goal).all(), "goal is not finite"


@dataclass(frozen=True)
class AnchorCheck:
    """What :func:`assert_anchor_sampling_unbiased` measured (paired differences sampled - full over seeds).

    Attributes:
        full_loss: the full loss, averaged over the seeds.
        mean_diff / diff_se: mean of the paired loss differences and its standard error.
        gradient_z: per module group, ||mean gradient difference||^2 / (trace of its covariance / seeds):
            about 1 for an unbiased estimator, growing with the number of seeds for a biased one.
        gradient_rel: per group, ||mean gradient difference|| / ||mean full gradient||.
    """

    full_loss: float
    mean_diff: float
    diff_se: float
    gradient_z: dict[str, float]
    gradient_rel: dict[str, float]


def _flat_grads(loss: Tensor, groups: dict[str, list[nn.Parameter]]) -> dict[str, Tensor]:
    params = [p for ps in groups.values() for p in ps]
    grads = torch.autograd.grad(loss, params, allow_unused=True)
    out: dict[str, Tensor] = {}
    i = 0
    for name, ps in groups.items():
        out[name] = torch.cat([(torch.zeros_like(p) if g is None else g).flatten().double() for p, g in zip(ps, grads[i : i + len(ps)])])
        i += len(ps)
    return out


def paired_bias_z(diffs: Tensor) -> float:
    """||mean(diffs)||^2 / (trace(cov(diffs)) / S) for S paired differences [S, D].

    If the differences have mean 0 its expectation is about 1, whatever D; a bias b adds about
    S ||b||^2 / trace(cov), so with enough seeds a biased estimator cannot hide. Differences that
    never vary give 0 when their mean is 0 and infinity otherwise.

    >>> import torch
    >>> noise = torch.randn(400, 50, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    >>> paired_bias_z(noise) < 2, paired_bias_z(noise + 0.5) > 50
    (True, True)
    """
    s = diffs.shape[0]
    mean = diffs.mean(0)
    trace = float(diffs.var(0, unbiased=True).sum())
    sq = float(mean.square().sum())
    if trace == 0.0:
        return 0.0 if sq == 0.0 else float("inf")
    return sq / (trace / s)


def assert_anchor_sampling_unbiased(loss_cls: type[AuxLoss], loss_kwargs: dict[str, Any] | None = None, *, fraction: float = 0.3,
                                    seeds: int = 60, lengths: Sequence[int] = (12, 1, 5, 9, 17), exact_value: bool = False,
                                    z_max: float = 6.0, channels: int = 8, hidden_size: int = 32) -> AnchorCheck:
    """Check an objective's ``anchor_fraction`` against its full computation, in expectation.

    The full objective and the sampled one (``anchor_fraction=fraction``, same weights) run on
    the same batch with the same generator seed, for ``seeds`` seeds; then

    * ``anchor_fraction=1.0`` gives exactly the default objective's loss and gradients;
    * the sampled loss differs from the full one for some seed (the option does something), and
      the mean paired difference is within 4 standard errors of 0 (``exact_value``: the sampled
      loss equals the full one at every seed, for estimators that sample only the gradient);
    * per module group (the agent's compressor, its GRU, its goal fusion when the objective
      supplies a goal, and the objective's own parameters) the mean paired gradient difference
      is consistent with 0: `paired_bias_z` below ``z_max``.

    Returns the measured statistics (`AnchorCheck`).
    """
    kwargs = dict(loss_kwargs or {})
    with single_thread():
        probe = loss_cls(**kwargs)
        agent = make_agent(probe.goal_dim, channels=channels, hidden_size=hidden_size)
        batch = make_batch(lengths)
        batch = replace(batch, features=FrozenBackbone(channels)(batch.frames))
        full = build_loss(loss_cls(**kwargs), agent, seed=1)
        sampled = build_loss(loss_cls(**kwargs, anchor_fraction=fraction), agent, seed=1)
        one = build_loss(loss_cls(**kwargs, anchor_fraction=1.0), agent, seed=1)
        sampled.load_state_dict(full.state_dict())
        one.load_state_dict(full.state_dict())
        groups = {"compressor": list(agent.compressor.parameters()), "state_encoder": list(agent.state_encoder.parameters())}
        if probe.goal_dim:
            groups["goal_fusion"] = list(agent.goal_fusion.parameters())

        def step(loss: AuxLoss, seed: int) -> tuple[float, dict[str, Tensor]]:
            result, _ = run_loss(loss, agent, batch, seed=seed)
            own = {"objective": [p for p in loss.parameters() if p.requires_grad]}
            return float(result["loss"].detach()), _flat_grads(result["loss"], {**groups, **own})

        for seed in range(3):
            a, ga = step(full, seed)
            b, gb = step(one, seed)
            assert a == b, f"{loss_cls.__name__}: anchor_fraction=1.0 changes the loss at seed {seed}: {a!r} != {b!r}"
            for name in ga:
                assert torch.equal(ga[name], gb[name]), f"{loss_cls.__name__}: anchor_fraction=1.0 changes the gradient of {name}"
        losses, diffs, grad_diffs, full_grads = [], [], {}, {}
        for seed in range(seeds):
            a, ga = step(full, seed)
            b, gb = step(sampled, seed)
            losses.append(a)
            diffs.append(b - a)
            for name in ga:
                grad_diffs.setdefault(name, []).append(gb[name] - ga[name])
                full_grads.setdefault(name, []).append(ga[name])
    d = torch.tensor(diffs, dtype=torch.float64)
    mean_diff, se = float(d.mean()), float(d.std(unbiased=True)) / seeds**0.5
    z = {}
    for group, v in grad_diffs.items():
        stacked, scale = torch.stack(v), float(torch.stack(full_grads[group]).abs().max())
        # a gradient the sampling leaves exact differs by float rounding only: nothing to test there
        z[group] = 0.0 if float(stacked.abs().max()) <= 1e-6 * max(scale, 1e-30) else paired_bias_z(stacked)
    rel = {name: float(torch.stack(v).mean(0).norm() / torch.stack(full_grads[name]).mean(0).norm().clamp(min=1e-30))
           for name, v in grad_diffs.items()}
    check = AnchorCheck(full_loss=sum(losses) / len(losses), mean_diff=mean_diff, diff_se=se, gradient_z=z, gradient_rel=rel)
    name = loss_cls.__name__
    if exact_value:
        worst = float(d.abs().max())
        assert worst <= 1e-5 * max(1.0, abs(check.full_loss)), f"{name}: the sampled loss differs from the full one by up to {worst:.3g}"
    else:
        assert se > 0, f"{name}: anchor_fraction={fraction} never changed the loss: nothing is sampled"
        assert abs(mean_diff) <= 4 * se, (f"{name}: the sampled loss is biased: mean paired difference {mean_diff:.4g} "
                                          f"(standard error {se:.3g}) over {seeds} seeds, full loss {check.full_loss:.4g}")
    for group, value in z.items():
        assert value < z_max, (f"{name}: the sampled gradient of {group} is biased: z = {value:.2f} (about 1 when unbiased; "
                               f"relative difference of the means {rel[group]:.3g}) over {seeds} seeds")
    return check


def contract_checks() -> list[str]:
    """Names of the contract's checks (for parametrising over objectives and checks)."""
    return sorted(n for n in dir(AuxLossContract) if n.startswith("test_"))


def check_loss(loss_cls: type[AuxLoss], check: str, **loss_kwargs: Any) -> None:
    """Run one contract check on ``loss_cls`` outside a subclass (e.g. over a registry)."""
    contract = type(f"Contract[{loss_cls.__name__}]", (AuxLossContract,), {"loss_cls": loss_cls, "loss_kwargs": loss_kwargs})()
    with single_thread():
        getattr(contract, check)()
