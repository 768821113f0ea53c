"""Closed-loop evaluation: episodes rebuilt as in the shards, expert/turning policies on a hand-built
house, the max_steps cut-off, the probe stepped one frame at a time equals the probe over whole
episodes, reproducible rollouts from a checkpoint, evaluate.json round trip, one-line option errors."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from embodied_aux.data.schema import DONE, Action
from embodied_aux.evaluate.episodes import EvalEpisode, HouseWorld, dataset_settings, eval_episode, house_world, split_episodes
from embodied_aux.evaluate.policies import ExpertPolicy, MoveAheadPolicy, Policy, ProbePolicy, RandomPolicy
from embodied_aux.evaluate.result import EvalResult
from embodied_aux.evaluate.rollout import rollout_batch

# Lightning 2.6's CombinedLoader uses torch's deprecated pytree LeafSpec (torch 2.13): not ours to fix.
pytestmark = pytest.mark.filterwarnings("ignore:.*treespec, LeafSpec:FutureWarning")


# -- a hand-built house ----------------------------------------------------------------------------
def hand_built_house():
    """One 6 m x 4 m room (walls round the border) with a bed against the far wall and a box."""
    from embodied_aux.sim.world import OBJECT_TYPES, House, PlacedObject, Room, object_type_names

    nx, nz = 25, 17  # cells of 0.25 m, walls included
    wall = np.zeros((nx, nz), dtype=bool)
    wall[0, :] = wall[-1, :] = wall[:, 0] = wall[:, -1] = True
    room_of_cell = np.full((nx, nz), -1, dtype=np.int16)
    room_of_cell[1:-1, 1:-1] = 0
    room = Room(index=0, type=0, rect=(0, 0, nx - 1, nz - 1), centre=(nx * 0.25 / 2, nz * 0.25 / 2), floor_colour=(150, 105, 70),
                floor_pattern=0, wall_colour=(210, 190, 150), wall_pattern=0, ceiling_colour=(235, 235, 230))
    bed = object_type_names().index("bed")
    box = object_type_names().index("cardboard_box")
    objects = [PlacedObject(bed, x=5.2, z=2.0, w=1.0, d=1.4, height=OBJECT_TYPES[bed].height, room=0),
               PlacedObject(box, x=0.8, z=3.3, w=0.5, d=0.5, height=OBJECT_TYPES[box].height, room=0)]
    return House(seed=0, index=0, wall=wall, room_of_cell=room_of_cell, door=np.zeros_like(wall), rooms=[room], objects=objects)


@pytest.fixture(scope="module")
def hand_world() -> HouseWorld:
    return house_world(hand_built_house(), resolution=32)


@pytest.fixture(scope="module")
def hand_episodes(hand_world: HouseWorld) -> list[EvalEpisode]:
    eps = []
    for e in range(3):
        for task in ("objectnav", "leave_and_return"):
            ep = hand_world.tasks.episode(task, np.random.default_rng([7, e]))
            eps.append(eval_episode(hand_world, ep, key=f"hand-{task}-{e}", episode=e))
    return eps


class TurnOnly(Policy):
    """Only ever turns right (never moves, never stops)."""

    name = "turn_only"

    def act(self, idx: np.ndarray, states: np.ndarray, frames: np.ndarray | None) -> np.ndarray:
        return np.full(len(idx), int(Action.ROTATE_RIGHT), dtype=np.int64)


class TurnThenDone(Policy):
    """Turns right three times, then says done where it started."""

    name = "turn_then_done"

    def begin(self, episodes, worlds) -> None:  # type: ignore[no-untyped-def]
        super().begin(episodes, worlds)
        self.t = np.zeros(len(episodes), dtype=np.int64)

    def act(self, idx: np.ndarray, states: np.ndarray, frames: np.ndarray | None) -> np.ndarray:
        self.t[idx] += 1
        return np.where(self.t[idx] > 3, DONE, int(Action.ROTATE_RIGHT)).astype(np.int64)


def test_expert_scores_success_and_spl_one_on_a_hand_built_house(hand_world: HouseWorld, hand_episodes: list[EvalEpisode]) -> None:
    outcomes, _ = rollout_batch(hand_episodes, {0: hand_world}, ExpertPolicy(), max_steps=500)
    assert all(ep.expert_cost > 0 for ep in hand_episodes)
    assert [o.success for o in outcomes] == [True] * len(hand_episodes)
    assert [o.spl for o in outcomes] == [1.0] * len(hand_episodes)
    for o, ep in zip(outcomes, hand_episodes):
        assert o.path_cost == ep.expert_cost and o.ended == "done" and o.collisions == 0
        r = ep.return_start or 0
        assert o.steps == len(ep.expert_actions) - r  # it replays the recorded (return) phase, done included


@pytest.mark.parametrize("policy", [TurnOnly(), TurnThenDone()])
def test_a_policy_that_only_turns_scores_zero(policy: Policy, hand_world: HouseWorld, hand_episodes: list[EvalEpisode]) -> None:
    outcomes, _ = rollout_batch(hand_episodes, {0: hand_world}, policy, max_steps=50)
    assert [o.success for o in outcomes] == [False] * len(hand_episodes)
    assert [o.spl for o in outcomes] == [0.0] * len(hand_episodes)
    assert all(o.collisions == 0 for o in outcomes)
    expected = ("max_steps", 50) if isinstance(policy, TurnOnly) else ("done", 4)
    assert {(o.ended, o.steps) for o in outcomes} == {expected}


def test_max_steps_cuts_an_episode_off_as_a_failure(hand_world: HouseWorld, hand_episodes: list[EvalEpisode]) -> None:
    ep = hand_episodes[0]
    need = len(ep.expert_actions)  # the expert's actions, done included
    cut, _ = rollout_batch([ep], {0: hand_world}, ExpertPolicy(), max_steps=need - 1)
    assert (cut[0].success, cut[0].spl, cut[0].ended, cut[0].steps) == (False, 0.0, "max_steps", need - 1)
    ok, _ = rollout_batch([ep], {0: hand_world}, ExpertPolicy(), max_steps=need)
    assert (ok[0].success, ok[0].spl, ok[0].ended) == (True, 1.0, "done")


def test_blocked_moves_are_collisions(hand_world: HouseWorld, hand_episodes: list[EvalEpisode]) -> None:
    outcomes, _ = rollout_batch(hand_episodes[:2], {0: hand_world}, MoveAheadPolicy(), max_steps=60)
    for o in outcomes:  # a 6 m room: at most ~24 moves before the wall, every later move is blocked
        assert not o.success and o.ended == "max_steps"
        assert o.collisions >= 60 - 30 and o.path_cost == 60


# -- the dataset's episodes ---------------------------------------------------------------------
@pytest.mark.parametrize("task", ["objectnav", "leave_and_return"])
def test_regenerated_episodes_are_the_shards_episodes(task: str, tiny_data: Path) -> None:
    from embodied_aux.probe.episodes import iter_episode_actions

    settings = dataset_settings(tiny_data)
    for split in ("val", "test"):
        stored = {e.key.rsplit("/", 1)[1]: e for e in iter_episode_actions(tiny_data, split, [task])}
        rebuilt = [(w, ep) for w, eps in split_episodes(settings, split, task) for ep in eps]
        assert sorted(ep.key for _, ep in rebuilt) == sorted(stored)
        for world, ep in rebuilt:
            shard = stored[ep.key]
            assert ep.expert_actions == shard.actions.tolist()
            np.testing.assert_allclose(world.poses(np.array(ep.expert_states)), np.array(shard.meta["poses"]))
            assert ep.goal_object == shard.meta["goal_object"] and ep.return_start == shard.meta["return_start"]
            assert ep.house == shard.meta["house"] and ep.episode == shard.meta["episode"]
            assert ep.expert_cost > 0 and not ep.goal[ep.start] and ep.goal[ep.expert_states[-1]]


def test_first_episodes_only(tiny_data: Path) -> None:
    settings = dataset_settings(tiny_data)
    keys = [ep.key for _, eps in split_episodes(settings, "test", "objectnav", 3) for ep in eps]
    assert keys == ["h000007-e0000-objectnav", "h000007-e0001-objectnav", "h000008-e0000-objectnav"]


# -- the probe as a policy ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def probe_ckpts(tiny_data: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A (briefly trained, end-to-end) probe checkpoint per task on the tiny dataset's frames."""
    from embodied_aux.probe.run import ProbeSettings, run_probe

    out = tmp_path_factory.mktemp("probes")
    ckpts = {}
    for task in ("objectnav", "leave_and_return"):
        res = run_probe(None, tiny_data, ProbeSettings(task=task, max_frames=200, end_to_end=True, hidden_size=16, backbone="random_conv", backbone_args={"channels": 16}, val_split=None, accelerator="cpu"), out_dir=out / task)
        ckpts[task] = Path(res.checkpoint)
    return ckpts


@pytest.mark.parametrize("task", ["objectnav", "leave_and_return"])
def test_probe_stepped_one_frame_at_a_time_equals_the_probe_over_whole_episodes(task: str, tiny_data: Path,
                                                                               probe_ckpts: dict[str, Path]) -> None:
    """Driven along the expert's path, the rollout's per-step logits are ProbeNet.forward's."""
    from embodied_aux.probe.module import load_probe_module

    module = load_probe_module(probe_ckpts[task])
    for p in module.net.readout.parameters():  # a trained-looking readout, so argmax ties cannot hide a mismatch
        torch.nn.init.normal_(p, std=1.0, generator=torch.Generator().manual_seed(0))
    policy = ProbePolicy(module)
    (world, eps), *_ = list(split_episodes(dataset_settings(tiny_data), "test", task))
    policy.begin(eps, {world.index: world})
    for i, ep in enumerate(eps):
        n = len(ep.expert_actions)
        frames = world.render(np.array(ep.expert_states))
        feats = policy.features(frames)[None]
        actions = torch.tensor(ep.expert_actions)[None]
        with torch.no_grad():
            whole, _ = module.net(feats, torch.tensor([n]), None, torch.tensor([ep.goal_object or 0]),
                                  torch.tensor([ep.return_start or 0]), actions)
        r = ep.return_start or 0
        for t in range(r, n):
            logits = policy.step_logits(np.array([i]), frames[t:t + 1])
            torch.testing.assert_close(logits[0], whole[0, t], rtol=1e-4, atol=1e-4)
            policy.prev[i] = ep.expert_actions[t]  # what act() records: the action executed


def test_probe_rollout_from_a_checkpoint_is_reproducible(tiny_data: Path, probe_ckpts: dict[str, Path], tmp_path: Path) -> None:
    from embodied_aux.evaluate.run import EvaluateSettings, WandbTarget, run_evaluate

    for task, ckpt in probe_ckpts.items():
        runs = [run_evaluate(tiny_data, ckpt, None, EvaluateSettings(policy="probe", max_steps=40, mode=mode),
                             out_dir=tmp_path / f"{task}-{mode}-{k}", progress=False, wandb=WandbTarget("disabled")) for mode in ("first_action", "plan") for k in range(2)]
        assert runs[0].task == task and len(runs[0].episodes) == 4
        assert runs[0].episodes == runs[1].episodes and runs[2].episodes == runs[3].episodes
        assert runs[0].frames == sum(o.steps for o in runs[0].episodes)
        written = EvalResult.from_json(tmp_path / f"{task}-first_action-0" / "evaluate.json")
        assert written == runs[0]


def test_random_policy_same_seed_same_rollouts_whatever_the_batching(tiny_data: Path) -> None:
    from embodied_aux.evaluate.rollout import rollout

    settings = dataset_settings(tiny_data)

    def run(seed: int, batch: int) -> list:
        out, _ = rollout(split_episodes(settings, "test", "objectnav"), RandomPolicy(seed), 30, batch_episodes=batch, progress=False)
        return out

    assert run(3, 256) == run(3, 1)
    assert run(3, 256) != run(4, 256)


def test_evaluate_command_writes_json_table_and_an_offline_wandb_run(tiny_data: Path, tmp_path: Path,
                                                                     monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture) -> None:
    from embodied_aux.cli import main

    monkeypatch.setenv("WANDB_MODE", "offline")
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", f"--data.root={tiny_data}", "--task=leave_and_return", "--policy=expert", f"--out={tmp_path / 'e'}",
              "--progress=false"])
    assert exc.value.code == 0
    res = EvalResult.from_json(tmp_path / "e" / "evaluate.json")
    assert (res.policy, res.task, len(res.episodes), res.summary["success"].mean, res.summary["spl"].mean) == \
        ("expert", "leave_and_return", 4, 1.0, 1.0)
    assert json.loads((tmp_path / "e" / "evaluate.json").read_text())["schema"] == "eval_result"
    assert "| expert | leave_and_return | test |" in (tmp_path / "e" / "evaluate.md").read_text()
    assert "| expert | leave_and_return |" in capsys.readouterr().out
    assert list((tmp_path / "e" / "wandb").glob("offline-run-*"))


@pytest.mark.parametrize("args, match", [
    (["--task=objectnav", "--policy=expert", "--mode=bogus"], "mode"),
    (["--task=objectnav", "--policy=walk"], "policy"),
    (["--task=objectnav", "--policy=expert", "--max_steps=0"], "--max_steps"),
    (["--task=objectnav", "--policy=expert", "--episodes=0"], "--episodes"),
    (["--task=objectnav", "--policy=expert", "--split=nope"], "--split"),
    (["--task=objectnav"], "--ckpt_path"),
    (["--policy=random"], "--task"),
    (["--task=objectnav", "--policy=expert", "--no_such_option=1"], "no_such_option"),
])
def test_bad_options_are_one_line_errors(args: list[str], match: str, tiny_data: Path, tmp_path: Path,
                                         capsys: pytest.CaptureFixture) -> None:
    from embodied_aux.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["evaluate", f"--data.root={tiny_data}", f"--out={tmp_path / 'o'}", "--progress=false", *args])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("embodied-aux evaluate: error:") and match in err, err
    assert not (tmp_path / "o" / "evaluate.json").exists()


def test_wrong_task_for_the_checkpoint_and_a_dataset_without_settings_are_errors(tiny_data: Path, probe_ckpts: dict[str, Path],
                                                                               tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from embodied_aux.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["evaluate", f"--data.root={tiny_data}", f"--ckpt_path={probe_ckpts['objectnav']}", "--task=leave_and_return"])
    assert exc.value.code == 2 and "is a objectnav probe" in capsys.readouterr().err
    bare = tmp_path / "bare"
    bare.mkdir()
    info = json.loads((tiny_data / "dataset.json").read_text())
    del info["generator"]
    (bare / "dataset.json").write_text(json.dumps(info))
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", f"--data.root={bare}", "--task=objectnav", "--policy=expert"])
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 2 and len(err.splitlines()) == 1 and "generator" in err, err


def test_eval_result_round_trip_and_refuses_other_schemas(tmp_path: Path) -> None:
    from embodied_aux.errors import UserError
    from embodied_aux.evaluate.result import EpisodeOutcome

    outcomes = [EpisodeOutcome(f"k{i}", 0, i, bool(i % 2), 0.5 * (i % 2), 10 + i, i, 12, 10, "done") for i in range(6)]
    res = EvalResult.from_outcomes(outcomes, seed=1, task="objectnav", split="test", policy="random", mode="first_action",
                                   max_steps=30, ckpt_path=None, data_root="/d")
    assert res.summary["success"].mean == 0.5 and res.summary["success"].low < 0.5 < res.summary["success"].high
    assert EvalResult.from_json(res.to_json(tmp_path / "e.json")) == res
    data = res.to_dict()
    with pytest.raises(UserError, match="schema_version 99"):
        EvalResult.from_dict({**data, "schema_version": 99}, where="x.json")
    with pytest.raises(UserError, match="not an eval_result"):
        EvalResult.from_dict({**data, "schema": "probe_result"}, where="x.json")


def test_a_probe_trained_on_cached_features_runs_their_source_backbone_in_closed_loop(tiny_data: Path, tmp_path: Path) -> None:
    """The study and the demo probe on cached features (backbone `precomputed`); closed loop renders
    frames, so the policy runs the backbone that made the features, and sees what the probe saw."""
    from embodied_aux.backbones.cache import ensure_feature_cache
    from embodied_aux.evaluate.run import build_policy
    from embodied_aux.probe.run import ProbeSettings, run_probe

    args = {"channels": 16, "seed": 0}
    res = run_probe(None, tiny_data, ProbeSettings(task="objectnav", max_frames=100, end_to_end=True, hidden_size=16, backbone="random_conv", backbone_args=args, val_split=None, accelerator="cpu", embed=True), out_dir=tmp_path / "probe")
    cache = ensure_feature_cache(tiny_data, "random_conv", args, progress=False, log=None)
    assert res.data_root == str(cache)
    policy, task = build_policy("probe", res.checkpoint, None, "first_action", 0)
    assert task == "objectnav" and policy.backbone.name == "random_conv" and policy.backbone.args == args
    (world, eps), *_ = list(split_episodes(dataset_settings(tiny_data), "test", task))
    frames = world.render(np.array(eps[0].expert_states))
    from embodied_aux.data.index import read_raw_samples
    from embodied_aux.data.shards import decode_sample, list_shards

    cached = next(decode_sample(s) for s in read_raw_samples(list_shards(cache, "test")[0])
                  if decode_sample(s)["meta"]["task"] == task)
    # the split's first ObjectNav episode, regenerated and rendered, against its cached features (float16)
    torch.testing.assert_close(policy.features(frames[:1]), torch.from_numpy(np.asarray(cached["features"][:1], np.float32)),
                               atol=2e-2, rtol=1e-2)


def test_the_study_job_evaluates_the_checkpoint_its_run_recorded(tiny_data: Path, probe_ckpts: dict[str, Path], tmp_path: Path,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    """``embodied-aux evaluate --config=evaluate.yaml`` as a study plans it (``source``: the probe.json
    its run recorded, ``probe_seed``), and ``--source`` / ``--policy`` typed by hand."""
    from embodied_aux.artifacts import ProbeResult, ProbeSummary
    from embodied_aux.cli import main
    from embodied_aux.study.config import EvaluateSpec, ObjectiveSpec, StudyConfig
    from embodied_aux.study.job import owned_job
    from embodied_aux.study.kinds import EVALUATE

    def run(argv: list[str]) -> int:
        with pytest.raises(SystemExit) as exc:
            main(argv)
        return int(exc.value.code or 0)

    monkeypatch.setenv("WANDB_MODE", "disabled")
    source = ProbeSummary([ProbeResult(task=t, seed=0, acc3=0.3, acc1=0.5, checkpoint=str(probe_ckpts[t]))
                           for t in ("objectnav", "leave_and_return")]).to_json(tmp_path / "probe.json")
    cfg = StudyConfig(objectives=[ObjectiveSpec("imitation")])
    run_dir = tmp_path / "p"
    config = EVALUATE.config(cfg, EvaluateSpec(episodes=2, max_steps=20), tiny_data, "leave_and_return", run_dir, "evaluate-x",
                             {"source": str(source), "probe_seed": 0})
    job = owned_job(EVALUATE, cfg, "evaluate-x", run_dir, config)
    assert job.command == [sys.executable, "-m", "embodied_aux", "evaluate", f"--config={run_dir / 'evaluate.yaml'}", "--progress=false"]
    run_dir.mkdir()
    (run_dir / "evaluate.yaml").write_text(job.files["evaluate.yaml"])
    assert run(job.command[3:]) == 0
    res = EvalResult.from_json(tmp_path / "p" / "evaluate.json")
    assert res.policy == "probe" and res.task == "leave_and_return" and len(res.episodes) == 2 and res.max_steps == 20
    assert res.ckpt_path == str(probe_ckpts["leave_and_return"].resolve())
    common = [f"--data.root={tiny_data}", "--episodes=2", "--max_steps=20", "--wandb.name=evaluate-x"]
    assert run(["evaluate", "--task=objectnav", "--policy=expert", f"--out={tmp_path / 'x'}", *common, "--max_steps=200"]) == 0
    assert EvalResult.from_json(tmp_path / "x" / "evaluate.json").metric("success") == 1.0
    assert run(["evaluate", "--task=objectnav", f"--source={source}", "--probe_seed=5", f"--out={tmp_path / 'n'}", *common]) == 2
    assert not (tmp_path / "n" / "evaluate.json").exists()


