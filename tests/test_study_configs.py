"""Every committed study config parses, validates against the installed objectives and plans its
jobs; the reference study's holds every row of the reference study."""
from __future__ import annotations

from pathlib import Path

import pytest

from embodied_aux.study.cli import _known_losses, parse_study_args
from embodied_aux.study.config import validate_config
from embodied_aux.study.plan import plan_jobs

REPO = Path(__file__).resolve().parents[1]
CONFIGS = sorted((REPO / "configs" / "study").glob("*.yaml"))


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_each_study_config_parses_validates_and_plans(path: Path, tmp_path: Path) -> None:
    cfg, _ = parse_study_args(["--config", str(path), f"--out={tmp_path / 'out'}"])
    validate_config(cfg, _known_losses())
    assert not Path(path.read_text().split("\nout: ", 1)[1].split()[0]).is_absolute()  # relative, as users run them
    jobs = plan_jobs(cfg, tmp_path / "out", tmp_path / "data")
    assert len({j.name for j in jobs}) == len(jobs) and any(j.kind == "fit" for j in jobs)


def test_the_reference_config_has_every_row_of_the_reference_study() -> None:
    cfg, _ = parse_study_args(["--config", str(REPO / "configs/study/reference.yaml")])
    labels = {o.display_label() for o in cfg.objectives}
    reference = {"imitation", "inv_dyn", "simple_inv_dyn", "fwd_dyn", "simple_fwd_dyn", "temp_dist", "simple_temp_dist",
                 "cpca-k4@objectnav", "cpca-k8@objectnav", "cpca_softmax-k4@objectnav", "cpca_softmax-k8@objectnav",
                 "hindsight_obs", "hindsight_traj"}
    assert reference <= labels and {"gid-k4", "adp-k6", "pbl-k8", "imitation@random_walk"} <= labels
    assert len(cfg.seeds) >= 3 and set(cfg.baselines) == {"move_ahead", "modal|A", "modal|T", "end_to_end"}
    assert cfg.evaluate is not None and cfg.evaluate.episodes > 0
    assert cfg.probe.budgets and cfg.probe.budget_seeds == [0]  # every row's learning curve, seed 0's


def test_end_to_end_lr_sets_only_the_end_to_end_jobs_rate(tmp_path: Path) -> None:
    import yaml

    base = ["--config", str(REPO / "configs/study/smoke.yaml"), f"--out={tmp_path}", "--probe.lr=0.003"]
    same, _ = parse_study_args(base)
    other, _ = parse_study_args([*base, "--probe.end_to_end_lr=0.001"])
    jobs = {c: {j.name: j for j in plan_jobs(cfg, tmp_path, tmp_path / "data")} for c, cfg in (("same", same), ("other", other))}
    assert jobs["same"]["end_to_end-s0"].config["lr"] == 0.003 and jobs["other"]["end_to_end-s0"].config["lr"] == 0.001
    assert yaml.safe_load(jobs["other"]["imitation-s0"].files["run.yaml"])["probe"]["lr"] == 0.003  # the frozen probes keep lr
    assert jobs["other"]["imitation-s0"].fingerprint == jobs["same"]["imitation-s0"].fingerprint
    assert jobs["other"]["end_to_end-s0"].fingerprint != jobs["same"]["end_to_end-s0"].fingerprint
    unset, _ = parse_study_args(["--config", str(REPO / "configs/study/smoke.yaml"), f"--out={tmp_path}"])
    explicit, _ = parse_study_args(["--config", str(REPO / "configs/study/smoke.yaml"), f"--out={tmp_path}",
                                    f"--probe.end_to_end_lr={unset.probe.lr}"])
    fp = [{j.name: j.fingerprint for j in plan_jobs(c, tmp_path, tmp_path / "data")} for c in (unset, explicit)]
    assert fp[0] == fp[1]  # unset is lr: a finished study's end-to-end jobs stay finished


def test_a_lock_left_by_a_zombie_does_not_refuse_the_next_study(tmp_path: Path) -> None:
    import subprocess
    import sys
    import time

    from embodied_aux.study.cli import _StudyLock

    child = subprocess.Popen([sys.executable, "-c", "pass"])
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and Path(f"/proc/{child.pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z":
        time.sleep(0.05)  # exited, not reaped: a zombie
    assert Path(f"/proc/{child.pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    (tmp_path / ".study.lock").write_text(str(child.pid))
    with _StudyLock(tmp_path):
        assert (tmp_path / ".study.lock").read_text() == str(__import__("os").getpid())
    child.wait()


def test_the_anchors_config_pairs_each_rollout_objective_with_its_sampled_self_at_equal_cpu(tmp_path: Path) -> None:
    """Every sampled row has its full row (same loss, horizon and trajectories), a fraction < 1 and
    proportionally more pretraining frames; the full rows keep the study's budget."""
    import yaml

    cfg, _ = parse_study_args(["--config", str(REPO / "configs/study/anchors.yaml"), f"--out={tmp_path}"])
    validate_config(cfg, _known_losses())
    jobs = {j.name: j for j in plan_jobs(cfg, tmp_path, tmp_path / "data")}
    labels = cfg.labels()
    assert labels == ["hindsight_traj", "hindsight_traj-a0.25", "cpca-k8@objectnav", "cpca-k8-a0.25@objectnav", "pbl-k8", "pbl-k8-a0.25"]
    assert len(cfg.seeds) >= 3 and cfg.backbone == "random_conv" and cfg.data.preset == "small"
    for full, sampled in zip(cfg.objectives[0::2], cfg.objectives[1::2]):
        assert full.loss == sampled.loss and full.pretrain_tasks == sampled.pretrain_tasks
        assert {k: v for k, v in sampled.loss_args.items() if k != "anchor_fraction"} == full.loss_args
        assert 0 < sampled.loss_args["anchor_fraction"] < 1 and full.pretrain_frames is None
        assert sampled.pretrain_frames is not None and sampled.pretrain_frames > cfg.pretrain.max_frames
        for seed in cfg.seeds:
            run = {label: yaml.safe_load(jobs[f"{label}-s{seed}"].files["run.yaml"]) for label in (full.display_label(), sampled.display_label())}
            budgets = [run[o.display_label()]["budget"]["max_frames"] for o in (full, sampled)]
            assert budgets == [cfg.pretrain.max_frames, sampled.pretrain_frames]
            assert run[sampled.display_label()]["loss_args"]["anchor_fraction"] == sampled.loss_args["anchor_fraction"]
            probes = [run[o.display_label()]["probe"] for o in (full, sampled)]
            assert probes[0] == probes[1]  # the same probes: the difference is the representation's


def test_a_row_budget_must_be_positive(tmp_path: Path) -> None:
    from embodied_aux.errors import UserError

    cfg, _ = parse_study_args(["--config", str(REPO / "configs/study/anchors.yaml"), f"--out={tmp_path}"])
    cfg.objectives[1].pretrain_frames = 0
    with pytest.raises(UserError, match=r"objectives\[1\]\.pretrain_frames: must be a positive"):
        validate_config(cfg, _known_losses())
