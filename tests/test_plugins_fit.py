"""``embodied-aux fit --loss=NAME`` end to end for each of the fourteen built-in objectives.

Runs the real CLI in-process (``embodied_aux.cli.main``) for a few steps on CPU, on the simulator's
``tiny`` dataset when the simulator is installed, else on a small synthetic feature dataset in the
same on-disk format. Checks the run finishes, leaves a checkpoint and logs every metric the
objective returns under ``val/``. Two objectives run in the fast suite; the rest are
``slow`` (``make test`` runs them all).
"""
from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest
import torch

from embodied_aux.cli import main as cli_main

pytestmark = pytest.mark.filterwarnings("ignore:.*treespec, LeafSpec:FutureWarning")

FAST = {"imitation", "hindsight_traj"}  # one goal-free, one goal-supplying objective
ALL = ["imitation", "inv_dyn", "simple_inv_dyn", "fwd_dyn", "simple_fwd_dyn", "temp_dist", "simple_temp_dist",
       "cpca", "cpca_softmax", "hindsight_obs", "hindsight_traj", "gid", "adp", "pbl"]
EXPECTED_METRICS = {"imitation": {"action_acc"}, "simple_inv_dyn": {"action_acc"}, "hindsight_obs": {"action_acc"},
                    "hindsight_traj": {"action_acc", "window_acc"}, "cpca": {"acc_h1", "acc_h2"}, "cpca_softmax": {"acc_h1", "acc_h2"},
                    "gid": {"action_acc", "window_acc"}, "adp": {"mode_acc"}, "pbl": {"cos_h1", "cos_h2", "reverse_loss"}}


@pytest.fixture(scope="module")
def fit_data(tmp_path_factory: pytest.TempPathFactory, request: pytest.FixtureRequest) -> tuple[Path, list[str]]:
    """(dataset root, model options): sim `tiny` frames with random_conv, or synthetic features."""
    if importlib.util.find_spec("embodied_aux.sim") and importlib.util.find_spec("embodied_aux.sim.cli"):
        root = request.getfixturevalue("tiny_data")
        return root, ["--model.backbone=random_conv", "--model.backbone_args={channels: 8}"]
    sys.path.insert(0, str(Path(__file__).parent))
    try:
        from _synthetic import write_dataset
    finally:
        sys.path.pop(0)
    root = write_dataset(tmp_path_factory.mktemp("fit") / "data", shards={"train": 1, "val": 1, "test": 1}, episodes_per_shard=6,
                         tasks=("explore", "objectnav", "leave_and_return"), lengths=(1, 12), feature_shape=(8, 7, 7))
    return root, ["--model.backbone=precomputed", "--model.in_channels=8"]


@pytest.mark.parametrize("name", [n if n in FAST else pytest.param(n, marks=pytest.mark.slow) for n in ALL])
def test_fit_runs_for_each_objective(name: str, fit_data: tuple[Path, list[str]], tmp_path: Path) -> None:
    root, model_opts = fit_data
    run = tmp_path / "run"
    argv = ["fit", f"--loss={name}", f"--data.root={root}", "--data.num_workers=0", "--data.tasks=explore",
            *model_opts, "--model.hidden_size=16", "--trainer.max_steps=2", "--trainer.limit_val_batches=1",
            "--trainer.logger=false", "--trainer.enable_progress_bar=false", "--trainer.enable_model_summary=false",
            "--probe.enabled=false", f"--trainer.default_root_dir={run}"]
    if name in {"cpca", "cpca_softmax", "gid", "adp", "pbl"}:
        argv.append("--loss_args.horizon=2")
    try:
        cli_main(argv)
    except SystemExit as exc:
        assert exc.code in (0, None), f"embodied-aux fit --loss={name} exited with {exc.code}"
    summary = json.loads((run / "run.json").read_text())
    assert summary["status"] == "finished" and summary["loss_name"] == name
    assert summary["steps"] == 2
    assert summary["best_checkpoint"] and Path(summary["best_checkpoint"]).exists()
    metrics = summary["pretrain_metrics"]
    assert "val/loss" in metrics and any(k.startswith("train/loss") for k in metrics), sorted(metrics)
    for key in EXPECTED_METRICS.get(name, set()):
        assert f"val/{key}" in metrics, sorted(metrics)
    ckpt = torch.load(summary["best_checkpoint"], weights_only=True, map_location="cpu")
    assert ckpt["hyper_parameters"]["loss_name"] == name
