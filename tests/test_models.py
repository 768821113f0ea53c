"""Agent modules: shapes, packed-sequence padding invariance, goal fusion, no resets inside episodes."""
from __future__ import annotations

import torch

from embodied_aux.models import Agent, GoalFusion, StateEncoder


def _features(b: int = 3, t: int = 6, c: int = 8) -> torch.Tensor:
    return torch.randn(b, t, c, 7, 7, generator=torch.Generator().manual_seed(0))


def test_agent_shapes_and_zero_padding() -> None:
    agent = Agent(in_channels=8, hidden_size=16)
    lengths = torch.tensor([6, 3, 1])
    out = agent(_features(), lengths)
    assert out.obs.shape == (3, 6, 32, 7, 7)
    assert out.obs_flat.shape == (3, 6, 1568)
    assert out.beliefs.shape == (3, 6, 16)
    assert torch.all(out.beliefs[1, 3:] == 0) and torch.all(out.obs[2, 1:] == 0)
    assert torch.equal(out.belief_end[1], out.beliefs[1, 2])


def test_padded_steps_do_not_change_real_outputs() -> None:
    torch.manual_seed(0)
    agent = Agent(in_channels=8, hidden_size=16)
    feats = _features()
    lengths = torch.tensor([6, 3, 1])
    a = agent(feats, lengths)
    feats2 = feats.clone()
    feats2[1, 3:] = 1e3
    feats2[2, 1:] = -7.0
    b = agent(feats2, lengths)
    assert torch.allclose(a.beliefs, b.beliefs)
    assert torch.allclose(a.obs, b.obs)


def test_episode_alone_equals_episode_in_batch() -> None:
    """Packing: a short episode batched with a long one gives the same beliefs as run alone."""
    torch.manual_seed(0)
    agent = Agent(in_channels=8, hidden_size=16)
    feats = _features()
    lengths = torch.tensor([6, 3, 1])
    batched = agent(feats, lengths).beliefs[1, :3]
    alone = agent(feats[1:2, :3], torch.tensor([3])).beliefs[0]
    assert torch.allclose(batched, alone, atol=1e-6)


def test_belief_depends_on_the_whole_past() -> None:
    """No resets inside a sequence: changing the first frame changes the last belief."""
    torch.manual_seed(0)
    agent = Agent(in_channels=8, hidden_size=16)
    feats = _features(b=1)
    lengths = torch.tensor([6])
    a = agent(feats, lengths).belief_end
    feats[0, 0] += 1.0
    assert not torch.allclose(a, agent(feats, lengths).belief_end)


def test_goal_fusion_conditions_the_gru_and_gets_gradients() -> None:
    torch.manual_seed(0)
    agent = Agent(in_channels=8, goal_dim=4, hidden_size=16)
    goal = torch.randn(2, 5, 4, requires_grad=True)
    out = agent(_features(b=2, t=5), torch.tensor([5, 2]), goal_fn=lambda obs, mask: (goal, {"n": 1}))
    assert out.goal_info == {"n": 1} and out.fused_obs.shape == out.obs.shape
    out.beliefs.sum().backward()
    assert goal.grad is not None and goal.grad[1, 2:].abs().sum() == 0
    assert agent.goal_fusion is not None and agent.goal_fusion.net[0].weight.grad is not None


def test_goal_fusion_rejects_zero_goal_dim() -> None:
    try:
        GoalFusion(0)
    except ValueError as exc:
        assert "goal_dim" in str(exc)
    else:  # pragma: no cover
        raise AssertionError("GoalFusion(0) must raise")


def test_state_encoder_final_matches_last_real_output() -> None:
    enc = StateEncoder(input_size=5, hidden_size=3)
    x = torch.randn(2, 4, 5)
    lengths = torch.tensor([4, 2])
    out = enc(x, lengths)
    fin = enc.final(x, lengths)
    assert torch.allclose(fin[0], out[0, 3], atol=1e-6) and torch.allclose(fin[1], out[1, 1], atol=1e-6)


def test_padded_and_packed_modes_agree_in_values_and_gradients() -> None:
    torch.manual_seed(0)
    packed = StateEncoder(input_size=6, hidden_size=5, mode="packed")
    padded = StateEncoder(input_size=6, hidden_size=5, mode="padded")
    padded.load_state_dict(packed.state_dict())
    x = torch.randn(3, 7, 6)
    lengths = torch.tensor([7, 4, 1])
    a, b = packed(x, lengths), padded(x, lengths)
    assert torch.allclose(a, b, atol=1e-6)
    (a ** 2).sum().backward()
    (b ** 2).sum().backward()
    for p, q in zip(packed.parameters(), padded.parameters()):
        assert torch.allclose(p.grad, q.grad, atol=1e-5)


def test_residual_fusion_starts_as_identity_and_learns_the_goal() -> None:
    torch.manual_seed(0)
    fusion = GoalFusion(goal_dim=4, residual=True)
    obs, goal = torch.rand(3, 32, 7, 7), torch.randn(3, 4, requires_grad=True)
    out = fusion(obs, goal)
    assert torch.equal(out, obs)  # a new fusion in front of a frozen GRU passes O through unchanged
    out.sum().backward()
    assert fusion.net[2].weight.grad is not None and fusion.net[2].weight.grad.abs().sum() > 0
    plain = GoalFusion(goal_dim=4)
    assert not torch.allclose(plain(obs, goal), obs)


def test_prev_action_embedding_reads_only_past_actions() -> None:
    """B_t depends on a_0..a_{t-1}: step 0 reads the null token, a_t first reaches B_{t+1}."""
    torch.manual_seed(0)
    agent = Agent(in_channels=8, hidden_size=16, prev_action_embed=6)
    assert agent.state_encoder.input_size == 1568 + 6
    feats, lengths = _features(b=1), torch.tensor([6])
    actions = torch.tensor([[0, 1, 0, 3, 0, 7]])
    base = agent(feats, lengths, actions=actions).beliefs
    for t in range(6):
        changed = actions.clone()
        changed[0, t] = 5
        out = agent(feats, lengths, actions=changed).beliefs
        assert torch.equal(out[0, : t + 1], base[0, : t + 1]), t
        if t < 5:
            assert not torch.allclose(out[0, t + 1], base[0, t + 1]), t


def test_prev_action_embedding_ignores_padding_and_needs_actions() -> None:
    torch.manual_seed(0)
    agent = Agent(in_channels=8, hidden_size=16, prev_action_embed=6)
    feats, lengths = _features(), torch.tensor([6, 3, 1])
    actions = torch.tensor([[0, 1, 2, 3, 4, 7], [0, 0, 7, -1, -1, -1], [7, -1, -1, -1, -1, -1]])
    a = agent(feats, lengths, actions=actions)
    padded = actions.clone()
    padded[1, 3:], padded[2, 1:] = 4, 0  # valid actions where the episodes are padded
    b = agent(feats, lengths, actions=padded)
    assert torch.equal(a.beliefs, b.beliefs) and torch.all(a.beliefs[1, 3:] == 0)
    assert a.obs_flat.shape[-1] == 1568  # objectives see O without the embedding
    agent(feats, lengths, actions=actions).beliefs.sum().backward()
    assert agent.action_embedding is not None and agent.action_embedding.embedding.weight.grad is not None
    try:
        agent(feats, lengths)
    except ValueError as exc:
        assert "prev_action_embed" in str(exc)
    else:  # pragma: no cover
        raise AssertionError("an agent with a previous-action embedding must ask for actions")
