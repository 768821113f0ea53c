"""Artifacts: one JSON round trip per result type, schema versions enforced, pretrained agents with stated sizes."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from embodied_aux.artifacts import (
    AgentSpec,
    BaselineResult,
    BaselineScore,
    PretrainedAgent,
    ProbeResult,
    ProbeSummary,
)
from embodied_aux.errors import UserError


def _summary() -> ProbeSummary:
    results = [ProbeResult("objectnav", s, acc3=0.3 + 0.1 * s, acc1=0.6, loss=2.0 - s, frames=100,
                           metrics={"test": {"acc3": 0.3 + 0.1 * s}, "val": {"acc3": 0.2 + 0.2 * s}}) for s in (0, 1)]
    results.append(ProbeResult("leave_and_return", 0, acc3=0.5, acc1=0.7, loss=1.5, frames=50))
    return ProbeSummary(results, checkpoint="c.ckpt", data_root="d", max_frames=100, lr=1e-3, seeds=[0, 1], wall_time_s=2.0)


@pytest.mark.parametrize("artifact", [
    ProbeResult("objectnav", 3, acc3=0.25, acc1=0.5, loss=1.0, metrics={"test": {"acc3": 0.25}}),
    _summary(),
    BaselineResult(3, "test", {"split": "train", "task": "explore", "episodes": 4, "steps": 40},
                   {"objectnav": {"move_ahead": BaselineScore(0.1, 0.4, 30, 3), "modal|A": BaselineScore(0.2, 0.5, 30, 3)}}),
])
def test_json_round_trip(artifact, tmp_path: Path) -> None:
    path = artifact.to_json(tmp_path / "a.json")
    data = json.loads(path.read_text())
    assert data["schema"] == type(artifact).SCHEMA and data["schema_version"] == type(artifact).VERSION
    assert type(artifact).from_json(path) == artifact


def test_summary_best_is_max_of_accuracy_and_min_of_loss() -> None:
    s = _summary()
    assert s.tasks == ["objectnav", "leave_and_return"]
    assert s.best("objectnav", "acc3") == pytest.approx(0.4) and s.best("objectnav", "loss") == 1.0
    assert s.best("objectnav", "val_acc3") == pytest.approx(0.4) and s.mean("objectnav", "acc3") == pytest.approx(0.35)
    assert s.best("leave_and_return", "val_acc3") is None and s.frames == 250


def test_unknown_schema_version_is_one_line_error_naming_the_file(tmp_path: Path) -> None:
    path = _summary().to_json(tmp_path / "probe.json")
    data = json.loads(path.read_text())
    path.write_text(json.dumps({**data, "schema_version": 7}))
    with pytest.raises(UserError, match=r"probe\.json: probe_summary schema_version 7 is not supported") as exc:
        ProbeSummary.from_json(path)
    assert "\n" not in str(exc.value)


def test_wrong_schema_missing_file_and_unknown_field_are_user_errors(tmp_path: Path) -> None:
    path = ProbeResult("objectnav", 0).to_json(tmp_path / "result.json")
    with pytest.raises(UserError, match="result.json: not a probe_summary"):
        ProbeSummary.from_json(path)
    with pytest.raises(UserError, match="nope.json: not found"):
        ProbeResult.from_json(tmp_path / "nope.json")
    path.write_text(json.dumps({**json.loads(path.read_text()), "acc_3": 0.5}))  # a misspelt field is not guessed at
    with pytest.raises(UserError, match=r"malformed probe_result.*acc_3"):
        ProbeResult.from_json(path)


def _spec(goal_dim: int = 0, embed: int = 6) -> AgentSpec:
    return AgentSpec(in_channels=8, goal_dim=goal_dim, hidden_size=16, prev_action_embed=embed, backbone="precomputed",
                     backbone_args={"channels": 8})


def _beliefs(agent, goal_dim: int) -> torch.Tensor:
    torch.manual_seed(1)
    feats, lengths, actions = torch.randn(2, 5, 8, 7, 7), torch.tensor([5, 3]), torch.randint(0, 6, (2, 5))
    goal_fn = (lambda obs, mask: (torch.ones(*obs.shape[:2], goal_dim), {})) if goal_dim else None  # noqa: E731
    with torch.no_grad():
        return agent.eval()(feats, lengths, goal_fn=goal_fn, actions=actions).beliefs


@pytest.mark.parametrize(("goal_dim", "embed"), [(0, 6), (32, 0), (16, 6)])
def test_pretrained_agent_saves_and_loads_with_its_sizes(tmp_path: Path, goal_dim: int, embed: int) -> None:
    spec = _spec(goal_dim, embed)
    torch.manual_seed(0)
    pre = PretrainedAgent(spec, spec.build_agent(), spec.build_backbone(), {"loss_name": "imitation"})
    path = pre.save(tmp_path / "agent.ckpt")
    hp = torch.load(path, weights_only=True)["hyper_parameters"]
    assert AgentSpec.from_dict(hp["agent_spec"]) == spec and hp["loss_name"] == "imitation"
    loaded = PretrainedAgent.load(path)
    assert loaded.spec == spec and loaded.path == path
    assert (loaded.agent.goal_dim, loaded.agent.prev_action_embed, loaded.agent.hidden_size) == (goal_dim, embed, 16)
    assert torch.equal(_beliefs(pre.agent, goal_dim), _beliefs(loaded.agent, goal_dim))


def test_checkpoint_from_before_agent_spec_still_loads(tmp_path: Path) -> None:
    """Older checkpoints carry flat hyperparameters only; their sizes are read off the weights."""
    spec = _spec(goal_dim=32, embed=6)
    torch.manual_seed(0)
    agent = spec.build_agent()
    old_hp = {"loss_name": "hindsight_traj", "loss_args": {}, "backbone": "precomputed", "backbone_args": {"channels": 8},
              "in_channels": 8, "hidden_size": 16}  # no agent_spec, no prev_action_embed
    torch.save({"state_dict": {f"agent.{k}": v for k, v in agent.state_dict().items()}, "hyper_parameters": old_hp},
               tmp_path / "old.ckpt")
    loaded = PretrainedAgent.load(tmp_path / "old.ckpt")
    assert loaded.spec == spec
    assert torch.equal(_beliefs(agent, 32), _beliefs(loaded.agent, 32))


def test_spec_that_does_not_match_the_weights_is_a_user_error(tmp_path: Path) -> None:
    spec = _spec()
    pre = PretrainedAgent(spec, spec.build_agent(), spec.build_backbone(), {"loss_name": "imitation"})
    path = pre.save(tmp_path / "a.ckpt")
    ckpt = torch.load(path, weights_only=True)
    ckpt["hyper_parameters"]["agent_spec"]["hidden_size"] = 32
    torch.save(ckpt, path)
    with pytest.raises(UserError, match="a.ckpt: weights do not match its agent_spec"):
        PretrainedAgent.load(path)
    ckpt["hyper_parameters"]["agent_spec"]["schema_version"] = 9
    torch.save(ckpt, path)
    with pytest.raises(UserError, match="a.ckpt: agent_spec schema_version 9 is not supported"):
        PretrainedAgent.load(path)


def test_pretrain_module_states_its_sizes_and_shares_live_modules() -> None:
    from embodied_aux.pretrain import PretrainModule

    module = PretrainModule(loss_name="hindsight_traj", backbone="random_conv", backbone_args={"channels": 16}, hidden_size=32)
    spec = AgentSpec.from_dict(module.hparams["agent_spec"])
    assert (spec.in_channels, spec.goal_dim, spec.hidden_size, spec.prev_action_embed) == (16, module.loss.goal_dim, 32, 6)
    live = PretrainedAgent.from_module(module)
    assert live.agent is module.agent and live.backbone is module.backbone and live.path is None


def test_freeze_and_probe_hands_the_live_module_when_no_checkpoint_is_on_disk(tmp_path: Path) -> None:
    from types import SimpleNamespace

    from embodied_aux.pretrain import PretrainModule
    from embodied_aux.probe.callback import FreezeAndProbe

    module = PretrainModule(backbone="random_conv", backbone_args={"channels": 16}, hidden_size=32)
    no_ckpt = SimpleNamespace(checkpoint_callback=None)
    live = FreezeAndProbe.source(no_ckpt, module)  # type: ignore[arg-type]
    assert live.agent is module.agent and live.path is None and not list(tmp_path.iterdir())
    saved = PretrainedAgent.from_module(module).save(tmp_path / "best.ckpt")
    cb = SimpleNamespace(best_model_path=str(saved), last_model_path="")
    loaded = FreezeAndProbe.source(SimpleNamespace(checkpoint_callback=cb), module)  # type: ignore[arg-type]
    assert loaded.path == saved.resolve() and loaded.agent is not module.agent and loaded.spec == live.spec


#: name sets that live in one module each (`artifacts` for the probe's; `data.schema` for the format's)
_NAME_SETS = {
    "probe tasks": ({"objectnav", "leave_and_return"}, {"artifacts.py", "data/schema.py"}),
    "statistical baselines": ({"modal|A", "modal|T"}, {"artifacts.py"}),
}


def test_task_and_baseline_names_are_spelled_out_in_one_place() -> None:
    """No tuple, list, set or ``Literal[...]`` outside their home module spells a name set again."""
    import ast

    import embodied_aux

    root = Path(embodied_aux.__file__).parent
    found = []
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        for node in ast.walk(ast.parse(path.read_text(), filename=rel)):
            if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
                names = {e.value for e in node.elts if isinstance(e, ast.Constant) and isinstance(e.value, str)}
                for what, (members, homes) in _NAME_SETS.items():
                    if members <= names and rel not in homes:
                        found.append(f"{rel}:{node.lineno}: {what} {sorted(names)}")
    assert not found, "defined in embodied_aux.artifacts (or data.schema); import them:\n" + "\n".join(found)


def test_parsers_and_modules_accept_exactly_the_defined_tasks() -> None:
    from typing import get_args

    from embodied_aux.artifacts import PROBE_TASKS, STAT_BASELINES
    from embodied_aux.data.schema import TASKS
    from embodied_aux.evaluate.cli import evaluate_parser
    from embodied_aux.evaluate.episodes import EVAL_TASKS
    from embodied_aux.probe.net import ProbeTask
    from embodied_aux.study.chart import BASELINE_STYLES, TASK_TITLES

    assert set(PROBE_TASKS) <= set(TASKS)
    # evaluate's --tasks is a list checked by options.tasks_from against the choices its help names
    tasks_help = next(a.help for a in evaluate_parser()._actions if a.dest == "tasks")  # type: ignore[attr-defined]
    assert f"some of {', '.join(PROBE_TASKS)}," in tasks_help
    assert EVAL_TASKS == PROBE_TASKS and get_args(ProbeTask) == PROBE_TASKS
    assert tuple(TASK_TITLES) == PROBE_TASKS and tuple(BASELINE_STYLES) == STAT_BASELINES
