"""Probe network: no gradient into frozen modules, LeaveAndReturn goal from first-phase frames only."""
from __future__ import annotations

import torch

from embodied_aux.data.batch import TrajectoryBatch
from embodied_aux.data.schema import DONE
from embodied_aux.models.agent import Agent
from embodied_aux.probe.module import ProbeModule, batch_targets
from embodied_aux.probe.net import ProbeNet
from embodied_aux.probe.vocab import IGNORE

C, H = 8, 16


def frozen_net(task: str) -> ProbeNet:
    torch.manual_seed(0)
    net = ProbeNet(task, in_channels=C, hidden_size=H, num_object_types=4)  # type: ignore[arg-type]
    net.load_pretrained(Agent(C, hidden_size=H, prev_action_embed=6))
    net.freeze()
    return net


ACTS = torch.tensor([[0, 1, 0, 0, 3], [2, 0, 7, -1, -1]])


def test_no_gradient_reaches_frozen_modules() -> None:
    for task in ("objectnav", "leave_and_return"):
        net = frozen_net(task)
        net.train()
        assert not net.agent.compressor.training and not net.agent.state_encoder.training
        assert net.agent.action_embedding is not None and net.agent.action_embedding in net.frozen_modules()
        assert net.readout.training and net.agent.goal_fusion is not None and net.agent.goal_fusion.training
        lengths = torch.tensor([5, 3])
        logits, _ = net(torch.randn(2, 5, C, 7, 7), lengths, goal_object=torch.tensor([1, 3]), return_start=torch.tensor([2, 1]),
                         actions=ACTS)
        logits.logsumexp(-1).sum().backward()
        for m in net.frozen_modules():
            for name, p in m.named_parameters():
                assert not p.requires_grad and p.grad is None, name
        trained = [p for n, p in net.named_parameters() if p.requires_grad]
        assert trained and all(p.grad is not None for p in trained)
        # The new goal path receives gradient through the frozen GRU. The fusion is residual with a
        # zero-initialised last conv, so that gradient appears after the first update of that conv.
        torch.optim.SGD(trained, lr=0.1).step()
        net.zero_grad()
        logits, _ = net(torch.randn(2, 5, C, 7, 7), lengths, goal_object=torch.tensor([1, 3]), return_start=torch.tensor([2, 1]),
                         actions=ACTS)
        logits.logsumexp(-1).sum().backward()
        assert net.goal_encoder.parameters().__next__().grad.abs().sum() > 0


def test_leave_and_return_goal_sees_only_first_phase() -> None:
    """Changing return-phase frames or actions leaves G unchanged; first-phase ones change it."""
    net = frozen_net("leave_and_return").eval()
    feats = torch.randn(2, 6, C, 7, 7)
    lengths, rs = torch.tensor([6, 4]), torch.tensor([3, 2])
    mask = torch.arange(6)[None] < lengths[:, None]
    acts = torch.tensor([[0, 1, 0, 3, 0, 7], [2, 0, 0, 7, -1, -1]])
    changed = feats.clone()
    changed[0, 3:] = torch.randn(3, C, 7, 7) * 5  # return-phase frames of episode 0
    changed[1, 2:] = torch.randn(4, C, 7, 7) * 5  # return-phase frames (and padding) of episode 1
    changed_acts = acts.clone()
    changed_acts[0, 2:], changed_acts[1, 1:] = 5, 4  # a_{r-1} and later: only read from step r on

    def goal(f: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return net.goal(net.agent.compress(f, mask), lengths, None, rs, a)

    with torch.no_grad():
        goal_a = goal(feats, acts)
        assert torch.equal(goal_a, goal(changed, changed_acts))
        # ... while a first-phase frame or action does change it
        first = feats.clone()
        first[0, 1] += 3.0
        assert not torch.allclose(goal_a[0], goal(first, acts)[0])
        first_acts = acts.clone()
        first_acts[0, 0] = 5  # read at step 1 < r = 3
        assert not torch.allclose(goal_a[0], goal(feats, first_acts)[0])


def test_load_pretrained_copies_the_action_embedding_and_rejects_a_mismatch() -> None:
    pretrained = Agent(C, hidden_size=H, prev_action_embed=6)
    net = ProbeNet("objectnav", in_channels=C, hidden_size=H, num_object_types=4)
    net.load_pretrained(pretrained)
    assert net.agent.action_embedding is not None and pretrained.action_embedding is not None
    assert torch.equal(net.agent.action_embedding.embedding.weight, pretrained.action_embedding.embedding.weight)
    try:
        net.load_pretrained(Agent(C, hidden_size=H, prev_action_embed=0))
    except ValueError as exc:
        assert "prev_action_embed" in str(exc)
    else:  # pragma: no cover
        raise AssertionError("a checkpoint without the embedding must not load into a probe with one")


def test_probe_logits_never_see_the_actions_they_predict() -> None:
    """The k-step target at t is a_t..a_{t+2}: changing a_t.. must leave the logits up to t unchanged."""
    net = frozen_net("objectnav").eval()
    feats, lengths, goal = torch.randn(2, 5, C, 7, 7), torch.tensor([5, 3]), torch.tensor([1, 3])
    with torch.no_grad():
        base, _ = net(feats, lengths, goal_object=goal, actions=ACTS)
        changed = ACTS.clone()
        changed[0, 2:] = torch.tensor([5, 4, 2])
        after, _ = net(feats, lengths, goal_object=goal, actions=changed)
    assert torch.equal(base[0, :3], after[0, :3])  # steps 0..2 read a_0, a_1 only
    assert not torch.allclose(base[0, 3:], after[0, 3:])  # step 3 reads the changed a_2


def test_end_to_end_trains_everything() -> None:
    from embodied_aux.probe.run import probe_spec

    module = ProbeModule(task="objectnav", end_to_end=True, spec=probe_spec("precomputed", {"channels": C}, hidden_size=H),
                         num_object_types=2)
    assert all(p.requires_grad for p in module.net.parameters())
    assert not module.net.frozen


def test_batch_targets_score_only_return_phase() -> None:
    acts = torch.tensor([[0, 1, 3, DONE], [0, DONE, -1, -1]])
    batch = TrajectoryBatch(actions=acts, lengths=torch.tensor([4, 2]), mask=acts >= 0,
                            return_start=torch.tensor([2, 1]), tasks=["leave_and_return"] * 2)
    net = frozen_net("leave_and_return")
    t = batch_targets(batch, net)
    assert t[0, :2].tolist() == [IGNORE, IGNORE] and t[0, 2].item() == net.vocab.index((3, DONE))
    assert t[1].tolist() == [IGNORE, net.vocab.index((DONE,)), IGNORE, IGNORE]
