"""Study machinery without training: config checks, report building, resume and failure isolation.

Runs use the fake runner (`embodied_aux.study.testing`), which writes plausible run.json /
probe.json / baselines.json files in milliseconds.
"""
from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

from embodied_aux.errors import UserError
from embodied_aux.study.cli import parse_study_args, report_main, run_study, study_main
from embodied_aux.study.config import ObjectiveSpec, StudyConfig, validate_config
from embodied_aux.study.plan import fit_config, plan_jobs
from embodied_aux.study.report import REFERENCE_LABEL, build_report, collect, load_reference, log_to_wandb
from embodied_aux.artifacts import BaselineResult, BaselineScore, ProbeResult, ProbeSummary
from embodied_aux.study.results import read_csv, read_run_json
from embodied_aux.study.runner import child_env, cpu_count

REPO = Path(__file__).resolve().parents[1]
FAKE = [sys.executable, "-m", "embodied_aux.study.testing"]
OBJECTIVES = {"imitation", "inv_dyn", "simple_inv_dyn", "fwd_dyn", "simple_fwd_dyn", "temp_dist", "simple_temp_dist",
              "cpca", "cpca_softmax", "hindsight_obs", "hindsight_traj", "gid", "adp", "pbl"}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _csv_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def _fake_study(tmp_path: Path, **over: object) -> StudyConfig:
    cfg = StudyConfig(
        name="fake", out=str(tmp_path / "study"),
        objectives=[ObjectiveSpec("imitation"), ObjectiveSpec("inv_dyn"), ObjectiveSpec("simple_inv_dyn"),
                    ObjectiveSpec("cpca", {"horizon": 4}, ["objectnav"]),
                    ObjectiveSpec("cpca_softmax", {"horizon": 4}, ["objectnav"]),
                    ObjectiveSpec("imitation", {}, ["random_walk"])],
        seeds=[0, 1], runner=FAKE, embed=False,  # the fake make-data writes no frames to embed
    )
    cfg.data.preset = "tiny"
    cfg.wandb.mode = "disabled"
    for key, value in over.items():
        setattr(cfg, key, value)
    return cfg


# ----------------------------------------------------------------------------------------------- config


@pytest.mark.parametrize("name", ["smoke", "small", "paper"])
def test_shipped_configs_parse_and_validate(name: str) -> None:
    cfg, _ = parse_study_args(["--config", str(REPO / "configs" / "study" / f"{name}.yaml")])
    validate_config(cfg, OBJECTIVES)
    assert cfg.objectives and cfg.seeds
    if name in ("small", "paper"):
        assert {o.loss for o in cfg.objectives} == OBJECTIVES
        assert len([o for o in cfg.objectives if "random_walk" not in o.pretrain_tasks]) == 16
        assert any(o.pretrain_tasks == ["random_walk"] for o in cfg.objectives)
        assert set(cfg.baselines) == {"move_ahead", "modal|A", "modal|T", "end_to_end"}
    if name == "paper":
        assert cfg.pretrain.max_frames == 100_000_000 and cfg.probe.max_frames == 50_000_000 and len(cfg.seeds) == 3


def test_cli_overrides() -> None:
    cfg, _ = parse_study_args(["--config", str(REPO / "configs/study/small.yaml"), "--seeds=[0]", "--data.root=/d",
                               "--out", "/o", "--parallel", "2", "--pretrain.max_frames=1000"])
    assert cfg.seeds == [0] and cfg.data.root == "/d" and cfg.out == "/o" and cfg.parallel == 2
    assert cfg.pretrain.max_frames == 1000 and isinstance(cfg.objectives[0], ObjectiveSpec)


@pytest.mark.parametrize("workers, flag", [(None, None), (0, "--data.num_workers=0"), (2, "--data.num_workers=2")])
def test_loader_workers_reach_every_run_and_default_to_fits_choice(workers: int | None, flag: str | None, tmp_path: Path) -> None:
    """data.num_workers goes to every fit run and end-to-end job; unset (the default) the fit's
    config says null and the job gets no flag, so both choose as `fit` does (auto_workers)."""
    from embodied_aux.study.plan import plan_jobs

    args = ["--config", str(REPO / "configs/study/smoke.yaml"), "--data.root=/d", f"--out={tmp_path}"]
    cfg, _ = parse_study_args(args + ([] if workers is None else [f"--data.num_workers={workers}"]))
    if workers is None:
        cfg.data.num_workers = None  # smoke.yaml names 0; the dataclass default is what is tested here
    jobs = plan_jobs(cfg, tmp_path, Path("/d"))
    e2e = next(j for j in jobs if j.kind == "end_to_end")
    assert e2e.config["data"].get("num_workers") == workers and ("num_workers" in e2e.config["data"]) == (flag is not None)
    import yaml

    fit = next(j for j in jobs if j.kind == "fit")
    assert yaml.safe_load(fit.files["run.yaml"])["data"]["num_workers"] == workers


def test_data_num_workers_defaults_to_auto() -> None:
    from embodied_aux.study.config import DataSpec

    assert DataSpec().num_workers is None


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("objectives: [{loss: imitation, bogus: 1}]", "bogus"),
        ("objectives: [{loss: imitation}]\nnot_a_key: 3", "not_a_key"),
        ("objectives: [{loss: imitation}]\nparallel: two", "parallel"),
        ("objectives: [{loss: imitation}]\ndata: {preset: huge}", "data.preset"),
        ("objectives: [{loss: imitation}]\npretrain: {max_frames: -5}", "pretrain.max_frames"),
        ("objectives: [{loss: imitation}]\ntasks: [pointnav]", "tasks"),
        ("objectives: [{loss: imitation}]\nbaselines: [modal]", "baselines"),
        ("objectives: [{loss: imitation, pretrain_tasks: [walk]}]", "objectives[0].pretrain_tasks"),
        ("objectives: [{loss: imitation}, {loss: imitation}]", "objectives[1].label"),
        ("objectives: [{loss: no_such_loss}]", "objectives[0].loss"),
        ("objectives: [{loss: imitation}]\nseeds: [1, 1]", "seeds"),
        ("objectives: [{loss: imitation}]\ndata: {num_workers: -1}", "data.num_workers"),
        ("objectives: [{loss: imitation}]\nequivalence_margin: -0.01", "equivalence_margin"),
    ],
)
def test_config_errors_name_the_key(tmp_path: Path, text: str, needle: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text + "\n")
    with pytest.raises(UserError) as info:
        cfg, _ = parse_study_args(["--config", str(path)])
        validate_config(cfg, OBJECTIVES)
    msg = str(info.value)
    assert needle in msg and "\n" not in msg


def test_cli_error_is_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from embodied_aux.cli import main

    path = tmp_path / "bad.yaml"
    path.write_text("objectives: [{loss: imitation, bogus: 1}]\n")
    with pytest.raises(SystemExit) as info:
        main(["study", "--config", str(path)])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("embodied-aux study: error:") and "bogus" in err and len(err.splitlines()) == 1


def test_labels_and_fit_config(tmp_path: Path) -> None:
    cfg = _fake_study(tmp_path)
    assert cfg.labels() == ["imitation", "inv_dyn", "simple_inv_dyn", "cpca-k4@objectnav", "cpca_softmax-k4@objectnav",
                            "imitation@random_walk"]
    cfg.trainer = {"accelerator": "gpu", "precision": "bf16-mixed"}
    cfg.fit_overrides = {"model": {"hidden_size": 256}}
    run = fit_config(cfg, 3, 1, tmp_path / "r", tmp_path / "data")
    assert run["loss"] == "cpca" and run["loss_args"] == {"horizon": 4} and run["seed_everything"] == 1
    assert run["data"]["tasks"] == ["objectnav"] and run["data"]["root"] == str(tmp_path / "data")
    assert run["probe"] == {"tasks": ["objectnav", "leave_and_return"], "seeds": [1], "max_frames": cfg.probe.max_frames,
                            "max_frames_per_batch": cfg.probe.max_frames_per_batch, "lr": cfg.probe.lr,
                            "val_split": None}  # the study reports test only: no val pass after its probes
    assert run["budget"] == {"max_frames": cfg.pretrain.max_frames}
    assert run["trainer"]["accelerator"] == "gpu" and run["trainer"]["precision"] == "bf16-mixed"
    assert run["model"]["hidden_size"] == 256 and run["model"]["backbone"] == "random_conv"
    logger = run["trainer"]["logger"]["init_args"]
    assert logger["group"] == "fake" and logger["name"] == "cpca-k4@objectnav-s1"
    jobs = plan_jobs(cfg, tmp_path / "out", tmp_path / "data")
    assert [j.name for j in jobs][:3] == ["baselines", "end_to_end-s0", "imitation-s0"]
    assert len(jobs) == 1 + 2 * (1 + 6)


def test_child_env_splits_threads() -> None:
    env = child_env(2, "offline", base={})
    assert env["OMP_NUM_THREADS"] == str(max(1, cpu_count() // 2)) and env["WANDB_MODE"] == "offline"
    assert child_env(64, None, base={})["OMP_NUM_THREADS"] == "1"


# ----------------------------------------------------------------------------------------------- report


def _episode_scores(path: Path, acc: float, salt: str) -> dict:
    """Per-episode scores of a synthetic result: 300 test episodes, 10 in each of 30 houses, shared by
    every row (same lengths and difficulty), each step right with probability ``acc`` shifted by its
    episode's difficulty. Keys as the simulator writes them (``<shard>/hNNNNNN-eNNNN-<task>``)."""
    import hashlib

    import numpy as np

    from embodied_aux.artifacts import ACCURACIES
    from embodied_aux.probe.scores import EpisodeScores

    shared = np.random.default_rng(0)
    scored = shared.integers(10, 30, size=300)
    hard = shared.normal(0.0, 0.1, size=300)
    rng = np.random.default_rng(int(hashlib.sha256(salt.encode()).hexdigest()[:8], 16))
    correct = rng.binomial(scored, np.clip(acc + hard, 0.0, 1.0))
    keys = [f"test-000000.tar/h{i // 10:06d}-e{i % 10:04d}-objectnav" for i in range(300)]
    scores = EpisodeScores(keys, {n: correct for n in ACCURACIES}, {n: scored for n in ACCURACIES}, modal_unit=0)
    scores.save(path)
    values, cis = scores.summary()  # as run_probe / compute_baselines record them
    return {"acc3_nontrivial": values["acc3_nontrivial"], "ci": cis}


def _write_synthetic_study(out: Path) -> None:
    """A study folder by hand: two objectives x two seeds, one missing run, baselines, end-to-end."""
    objectives = [{"loss": "imitation", "loss_args": {}, "pretrain_tasks": ["explore"], "label": "imitation"},
                  {"loss": "simple_inv_dyn", "loss_args": {}, "pretrain_tasks": ["explore"], "label": "simple_inv_dyn"},
                  {"loss": "inv_dyn", "loss_args": {}, "pretrain_tasks": ["explore"], "label": "inv_dyn"}]
    (out / "runs").mkdir(parents=True)
    (out / "study.yaml").write_text(yaml.safe_dump({"name": "synth", "objectives": objectives, "seeds": [0, 1],
                                                    "tasks": ["objectnav", "leave_and_return"],
                                                    "baselines": ["move_ahead", "modal|A", "modal|T", "end_to_end"],
                                                    "wandb": {"project": "p", "group": "g", "mode": "disabled"}}))
    acc = {("imitation", 0): 0.50, ("imitation", 1): 0.40, ("simple_inv_dyn", 0): 0.45, ("simple_inv_dyn", 1): 0.47,
           ("inv_dyn", 0): 0.30}
    for (label, seed), a in acc.items():
        d = out / "runs" / f"{label}-s{seed}"
        probe = ProbeSummary([ProbeResult(t, seed, acc3=a + dt, acc1=a + 0.3,
                                          episodes=str(d / "probe" / f"{t}-seed{seed}" / "episodes.npz"),
                                          **_episode_scores(d / "probe" / f"{t}-seed{seed}" / "episodes.npz", a + dt, f"{label}{seed}{t}"))
                              for t, dt in (("objectnav", 0.0), ("leave_and_return", 0.05))]).to_dict()
        (d / "run.json").write_text(json.dumps({
            "status": "finished", "loss_name": label, "loss_args": {}, "seed": seed, "action_metric": "action_acc",
            "pretrain_metrics": {"val/loss": 1.2, "val/action_acc": 0.6 + seed / 10}, "frames": 1000 + seed,
            "wall_time_s": 12.5, "probe": probe}))
    d = out / "runs" / "inv_dyn-s1"  # a run that failed
    d.mkdir()
    (d / "job.json").write_text(json.dumps({"status": "failed", "returncode": 3}))
    (d / "log.txt").write_text("boom\n")
    b = out / "runs" / "baselines"
    b.mkdir()
    BaselineResult(3, "test", {}, {
        t: {name: BaselineScore(a, 0.4, 9, 1, episode_scores=str(b / "baselines-episodes" / t / f"{name[-1]}.npz"),
                                **_episode_scores(b / "baselines-episodes" / t / f"{name[-1]}.npz", a, name + t))
            for name, a in (("move_ahead", 0.1), ("modal|A", 0.15), ("modal|T", 0.2))}
        for t in ("objectnav", "leave_and_return")}).to_json(b / "baselines.json")
    for seed in (0, 1):
        e = out / "runs" / f"end_to_end-s{seed}"
        e.mkdir()
        ProbeSummary([ProbeResult(t, seed, acc3=0.6 + seed / 100, acc1=0.8,
                                  episodes=str(e / f"{t}-seed{seed}" / "episodes.npz"),
                                  **_episode_scores(e / f"{t}-seed{seed}" / "episodes.npz", 0.6 + seed / 100, f"e2e{seed}{t}"))
                      for t in ("objectnav", "leave_and_return")]).to_json(e / "probe.json")


def test_report_from_synthetic_runs(tmp_path: Path) -> None:
    out = tmp_path / "s"
    _write_synthetic_study(out)
    res = build_report(out, ref=load_reference(Path("/work/shared/reference/paper_results.json"))
                       if Path("/work/shared/reference/paper_results.json").exists() else None)
    rows = _csv_rows(out / "results.csv")
    # 5 finished objective runs x 2 tasks + 3 baselines x 2 tasks + 2 end-to-end seeds x 2 tasks
    assert len(rows) == 5 * 2 + 3 * 2 + 2 * 2
    imit0 = [r for r in rows if r["label"] == "imitation" and r["seed"] == "0" and r["task"] == "objectnav"]
    assert len(imit0) == 1 and float(imit0[0]["acc3"]) == pytest.approx(0.5)
    assert float(imit0[0]["pretrain_action_acc"]) == pytest.approx(0.6) and imit0[0]["frames"] == "1000"
    assert imit0[0]["wall_time_s"] == "12.5" and imit0[0]["pretrain_tasks"] == "explore"
    assert {r["kind"] for r in rows} == {"objective", "baseline", "end_to_end"}
    assert read_csv(out / "results.csv")[0].acc3 is not None

    png = (out / "figure2.png").read_bytes()
    assert png.startswith(PNG_MAGIC)
    from PIL import Image

    with Image.open(out / "figure2.png") as im:
        im.verify()

    md = (out / "report.md").read_text()
    assert "![Figure 2](figure2.png)" in md and REFERENCE_LABEL in md
    # Table 1: four rows with the reference numbers; imitation's best of seeds is 0.7 (seed 1)
    assert "| imitation | explore | 0.700 | 0.650 | 2 | 0.756 |" in md
    assert "| hindsight_traj | explore | — | — | 0 | 0.894 |" in md
    # Table 2: inv_dyn vs simple_inv_dyn on objectnav: ours 0.300 vs 0.470, reference 0.558 vs 0.601
    assert "| explore | objectnav | inv_dyn | 0.300 | simple_inv_dyn | 0.470 | +0.170 | 0.558 | 0.601 | +0.043 | agrees |" in md
    assert "| explore | leave_and_return | temp_dist | — | simple_temp_dist | — | — | 0.458 | 0.553 | +0.095 | not measured |" in md
    assert "modal\\|A" in md  # pipes inside cells are escaped
    assert "| inv_dyn-s1 | failed |" in md
    # summary table: best and mean over seeds
    line = next(x for x in md.splitlines() if x.startswith("| imitation | objective |"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[:6] == ["imitation", "objective", "imitation", "explore", "0.500", "0.450"] and cells[-1] == "0.700"
    # the mean's two-level CI (seeds, then houses): seeds 0.50 and 0.40 differ by far more than one run's
    # test-set error, and the interval shows it (over episodes alone, seeds fixed, it lay inside 0.42..0.48)
    low, high = map(float, cells[6].strip("[]").split(","))
    assert 0.36 < low < 0.42 and 0.48 < high < 0.54 and cells[9] == "2"
    assert float(imit0[0]["acc3_ci_high"]) - float(imit0[0]["acc3_ci_low"]) < (high - low) / 2  # results.csv: one run's episodes
    # every row of results.csv with per-episode scores carries CIs around its accuracies
    for r in rows:
        assert r["episodes"] and float(r["acc3_ci_low"]) < float(r["acc3_ci_high"]) and r["acc3_nontrivial_ci_low"]
    # findings: deciding differences with their CIs; the clear ones resolved
    from embodied_aux.study.findings import findings

    verdicts = {f[:40]: (v, e) for f, v, e in findings(res, load_reference(None))}
    e2e = next(v for k, v in verdicts.items() if k.startswith("The end-to-end"))
    assert e2e[0] == "agrees" and "end_to_end − best objective" in e2e[1] and "[+" in e2e[1]
    beat = next(v for k, v in verdicts.items() if k.startswith("All pretrained"))
    assert beat[0] == "agrees" and "weakest inv_dyn − modal|T" in beat[1]
    assert "end-to-end model" in md and "| agrees |" in md
    # findings.json: the same verdicts, each with its deciding comparison from the family
    record = json.loads((out / "findings.json").read_text())
    by_tag = {f["tag"]: f for f in record["findings"]}
    assert [f["verdict"] for f in record["findings"]] == [v for v, _ in verdicts.values()]
    deciding = {c["number"]: c for c in record["comparisons"]}[by_tag["finding 5"]["deciding"]]
    assert (deciding["a"], deciding["verdict"], deciding["threshold"]) == ("end_to_end", "agrees", 0.0)
    assert deciding["low"] > 0 and deciding["p_holm"] < record["alpha"] and "finding 5" in deciding["used_by"]
    assert by_tag["finding 1"]["counts"]["agrees"] == len(by_tag["finding 1"]["comparisons"]) > 0
    assert record["family_size"] == len(record["comparisons"])
    imit_on = next(r for r in record["rows"] if r["label"] == "imitation" and r["task"] == "objectnav")
    assert (imit_on["seeds"], imit_on["best"], imit_on["mean"]) == (2, 0.5, 0.45)
    assert imit_on["acc3"]["low"] == pytest.approx(low, abs=5e-4) and imit_on["left_floor"] in (True, False)
    assert len(res.incomplete) == 1
    # action objectives are those whose plugin declares an action_metric (inv_dyn does), not a fixed list
    assert res.action_labels == {"imitation", "simple_inv_dyn", "inv_dyn"}
    run = out / "runs" / "inv_dyn-s0" / "run.json"
    run.write_text(json.dumps({**json.loads(run.read_text()), "action_metric": None}))
    assert collect(out).action_labels == {"imitation", "simple_inv_dyn"}


def test_report_main_and_not_a_study(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "s"
    _write_synthetic_study(out)
    assert report_main([str(out)]) == 0
    assert (out / "report.md").exists() and "report:" in capsys.readouterr().out
    with pytest.raises(UserError, match="study.yaml"):
        report_main([str(tmp_path)])
    with pytest.raises(UserError, match="not a folder"):
        report_main([str(tmp_path / "nope")])


def test_wandb_offline_logs_table_and_image(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("WANDB_MODE", "offline")
    out = tmp_path / "s"
    _write_synthetic_study(out)
    res = build_report(out)
    run_dir = log_to_wandb(out, res, "p", "g", None)
    assert run_dir is not None
    offline = list((out / "wandb").glob("offline-run-*"))
    assert len(offline) == 1
    media = [p.name for p in offline[0].rglob("*") if p.is_file()]
    assert any(n.endswith(".table.json") for n in media) and any(n.endswith(".png") for n in media)


# ----------------------------------------------------------------------------------------------- running


def test_fake_study_failure_isolation_and_resume(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    count = tmp_path / "count.txt"
    monkeypatch.setenv("FAKE_COUNT_FILE", str(count))
    monkeypatch.setenv("FAKE_FAIL", "inv_dyn-s1")
    cfg = _fake_study(tmp_path, parallel=2)
    logs: list[str] = []
    assert run_study(cfg, log=logs.append) == 1
    out = Path(cfg.out)
    ran = count.read_text().split()
    assert sorted(ran) == sorted(["make-data", "baselines", "end_to_end-s0", "end_to_end-s1"]
                                 + [f"{lab}-s{s}" for s in (0, 1) for lab in cfg.labels()])
    assert any("FAILED inv_dyn-s1" in m for m in logs)
    assert (out / "runs" / "inv_dyn-s1" / "log.txt").read_text().count("fake failure") == 1
    assert json.loads((out / "runs" / "inv_dyn-s1" / "job.json").read_text())["status"] == "failed"
    rows = _csv_rows(out / "results.csv")
    assert len(rows) == (2 * 6 - 1) * 2 + 3 * 2 + 2 * 2
    assert "| inv_dyn-s1 | failed |" in (out / "report.md").read_text()
    mtimes = {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*/run.json")}

    # rerun: only the failed run runs again (and now succeeds); finished runs are not touched
    count.write_text("")
    monkeypatch.setenv("FAKE_FAIL", "")
    assert run_study(cfg, log=logs.append) == 0
    assert count.read_text().split() == ["inv_dyn-s1"]
    assert all(p.stat().st_mtime_ns == m for p, m in mtimes.items())
    assert (out / "runs" / "inv_dyn-s1" / "log.1.txt").exists()  # the failed attempt's log is kept
    assert "Runs without results" not in (out / "report.md").read_text()

    # a changed budget makes finished runs stale: reported, not silently mixed or redone
    cfg.pretrain.max_frames += 1
    logs.clear()
    count.write_text("")
    assert run_study(cfg, log=logs.append) == 0
    assert count.read_text().split() == []
    assert any("different config" in m and "imitation-s0" in m for m in logs)


def test_failed_runs_left_alone_when_rerun_failed_false(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    count = tmp_path / "count.txt"
    monkeypatch.setenv("FAKE_COUNT_FILE", str(count))
    monkeypatch.setenv("FAKE_FAIL", "imitation-s0")
    cfg = _fake_study(tmp_path, seeds=[0], rerun_failed=False, baselines=[])
    cfg.objectives = cfg.objectives[:2]
    assert run_study(cfg, log=lambda m: None) == 1
    count.write_text("")
    assert run_study(cfg, log=lambda m: None) == 1
    assert count.read_text() == ""


def test_study_main_end_to_end_with_fake(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    cfg_path = tmp_path / "s.yaml"
    cfg_path.write_text(yaml.safe_dump({
        "name": "viacli", "out": str(tmp_path / "o"), "runner": FAKE, "seeds": [0], "embed": False,
        "data": {"preset": "tiny"}, "wandb": {"mode": "disabled"},
        "objectives": [{"loss": "imitation"}, {"loss": "hindsight_traj"}]}))
    assert study_main(["--config", str(cfg_path), "--parallel", "2"]) == 0
    out = tmp_path / "o"
    assert {p.name for p in out.iterdir()} >= {"results.csv", "report.md", "figure2.png", "study.yaml", "study.log", "runs", "data"}
    assert "report:" in capsys.readouterr().out
    rec = read_run_json(out / "runs" / "hindsight_traj-s0" / "run.json")
    assert rec is not None and rec.status == "finished" and rec.pretrain_action_acc is not None
    assert [o.display_label() for o in collect(out).objectives] == ["imitation", "hindsight_traj"]


def test_missing_data_without_preset_is_a_user_error(tmp_path: Path) -> None:
    cfg = _fake_study(tmp_path)
    cfg.data.preset = None
    cfg.data.root = str(tmp_path / "none")
    with pytest.raises(UserError, match="data.root"):
        run_study(cfg, log=lambda m: None)


@pytest.mark.parametrize("dry_run", [False, True])
def test_reused_data_without_a_rows_trajectories_is_a_user_error(tmp_path: Path, dry_run: bool) -> None:
    """A reused dataset without random_walk trajectories stops the study before anything runs (a
    dry run too), naming the task, the row that needs it and what the dataset holds."""
    cfg = _fake_study(tmp_path)
    root = tmp_path / "data"
    root.mkdir()
    from embodied_aux.data.schema import ACTION_NAMES

    (root / "dataset.json").write_text(json.dumps({"format_version": 1, "action_names": list(ACTION_NAMES),
                                                   "tasks": ["explore", "objectnav", "leave_and_return"]}))
    cfg.data.root = str(root)
    with pytest.raises(UserError, match=r"^data.root: .* has no random_walk trajectories, which the study needs: "
                                        r"random_walk \(imitation@random_walk\); it holds explore, objectnav, leave_and_return"):
        run_study(cfg, log=lambda m: None, dry_run=dry_run)
    assert not (Path(cfg.out) / "runs").exists()  # nothing planned or run
    cfg.objectives = [o for o in cfg.objectives if o.pretrain_tasks != ["random_walk"]]
    if dry_run:  # the same dataset serves a study without the row
        assert run_study(cfg, log=lambda m: None, dry_run=True) == 0


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_kill_midway_then_resume_fake(tmp_path: Path, sig: signal.Signals) -> None:
    """Kill the study while its second run is going; the rerun does only what was unfinished."""
    out = tmp_path / "o"
    cfg_path = tmp_path / "s.yaml"
    cfg_path.write_text(yaml.safe_dump({
        "name": "killme", "out": str(out), "runner": FAKE, "seeds": [0], "baselines": [], "embed": False,
        "data": {"preset": "tiny"}, "wandb": {"mode": "disabled"},
        "objectives": [{"loss": "imitation"}, {"loss": "simple_inv_dyn"}, {"loss": "hindsight_obs"}]}))
    count = tmp_path / "count.txt"
    env = {**os.environ, "FAKE_SLEEP": "1.5", "FAKE_COUNT_FILE": str(count)}
    cmd = [sys.executable, "-m", "embodied_aux", "study", "--config", str(cfg_path)]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    first = out / "runs" / "imitation-s0" / "run.json"
    deadline = time.monotonic() + 60
    while not first.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert first.exists(), proc.communicate()[0]
    time.sleep(0.3)  # the second run has started
    proc.send_signal(sig)
    text = proc.communicate(timeout=30)[0].decode()
    if sig == signal.SIGTERM:  # graceful: children stopped, exit 130
        assert proc.returncode == 130, text
        assert "interrupted" in text
    else:  # SIGKILL: the children die with the study (PR_SET_PDEATHSIG); its stale lock is ignored
        assert proc.returncode == -signal.SIGKILL
        assert (out / ".study.lock").exists()
    assert not (out / "runs" / "hindsight_obs-s0" / "run.json").exists()
    mtime = first.stat().st_mtime_ns
    count.write_text("")
    env["FAKE_SLEEP"] = "0"
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "finished before, skipped (imitation-s0)" in done.stdout
    assert sorted(count.read_text().split()) == ["hindsight_obs-s0", "simple_inv_dyn-s0"]
    assert first.stat().st_mtime_ns == mtime
    assert len(_csv_rows(out / "results.csv")) == 3 * 2


def test_controls_compare_against_the_best_baseline_per_task_and_metric(tmp_path: Path) -> None:
    from embodied_aux.study.findings import best_baseline, controls

    out = tmp_path / "s"
    _write_synthetic_study(out)
    res = collect(out)
    # modal|T (0.2) is the highest baseline on both tasks in the synthetic study
    assert best_baseline(res, "objectnav", "acc3") == "modal|T"
    rows = controls(res)
    # no imitation@random_walk row: two comparisons x two tasks x two metrics
    assert [(c, t, m) for c, t, m, _ in rows][:2] == [("end_to_end − modal|T", "objectnav", "acc3"),
                                                      ("imitation − modal|T", "objectnav", "acc3")]
    assert len(rows) == 2 * 2 * 2
    e2e = dict(((c, t, m), v) for c, t, m, v in rows)[("end_to_end − modal|T", "objectnav", "acc3")]
    verdict, diff = e2e.split(": ")
    value = float(diff.split(" ")[0])
    assert verdict == "agrees" and value == pytest.approx(0.605 - 0.2, abs=0.03)
    md = (build_report(out), (out / "report.md").read_text())[1]
    assert "## Controls: does the study resolve anything?" in md and "| end_to_end − modal\\|T | objectnav | acc3 | agrees:" in md


def _rewrite_nontrivial(path: Path, correct: object) -> None:
    """Replace one saved run's ``acc3_nontrivial`` correct counts (acc3 left as it was)."""
    import numpy as np

    from embodied_aux.probe.scores import EpisodeScores

    scores = EpisodeScores.load(path)
    scores.correct["acc3_nontrivial"] = np.asarray(correct(scores), dtype=np.int64)  # type: ignore[operator]
    scores.save(path)


def test_rows_on_the_floor_make_their_comparisons_uninformative(tmp_path: Path) -> None:
    """inv_dyn and simple_inv_dyn get nothing right where a baseline cannot copy (acc3_nontrivial 0 on
    ObjectNav): both on the floor, so "simple_inv_dyn ≥ inv_dyn" there reads uninformative although
    their acc3 differ by +0.16, and the report flags them "no" beside the best baseline's interval."""
    from embodied_aux.study.findings import comparisons, floor_rows, left_floor

    out = tmp_path / "s"
    _write_synthetic_study(out)
    for run in ("inv_dyn-s0", "simple_inv_dyn-s0", "simple_inv_dyn-s1"):
        seed = run[-1]
        _rewrite_nontrivial(out / "runs" / run / "probe" / f"objectnav-seed{seed}" / "episodes.npz", lambda s: 0 * s.scored["acc3"])
    res = collect(out)
    assert left_floor(res, "inv_dyn", "objectnav") is False and left_floor(res, "simple_inv_dyn", "objectnav") is False
    assert left_floor(res, "imitation", "objectnav") is True and left_floor(res, "inv_dyn", "leave_and_return") is True
    assert left_floor(res, "modal|T", "objectnav") is False  # the best baseline is the floor itself
    fam = comparisons(res, load_reference(None))
    pair = next(c for c in fam if c.name == "simple_inv_dyn − inv_dyn" and c.task == "objectnav")
    assert pair.diff is not None and pair.diff.low > 0.1 and pair.p_holm is not None and pair.p_holm < 0.05
    assert pair.verdict == "uninformative" and pair.used_by == ["finding 4"]
    # one row off the floor is enough to inform: imitation against an on-floor row is decided as usual
    imit = next(c for c in fam if c.name == "imitation − simple_inv_dyn" and c.task == "objectnav")
    assert imit.verdict != "uninformative" and not imit.on_floor
    flags = {(lab, t): ok for lab, t, ok, _, _, _ in floor_rows(res)}
    assert flags[("inv_dyn", "objectnav")] is False and flags[("end_to_end", "objectnav")] is True
    build_report(out)
    md = (out / "report.md").read_text()
    floor = md.split("## Off the floor")[1].split("\n## ")[0]
    assert "| inv_dyn | objectnav | no | 0.000 [0.000, 0.000] | modal\\|T | 0.1" in floor
    assert "| imitation | objectnav | yes |" in floor
    found = md.split("## The reference study's findings")[1].split("\n## ")[0]
    simple = next(ln for ln in found.splitlines() if ln.startswith("| Each simple variant"))
    assert "| uninformative |" in simple and "equivalence margin 0.005" in simple


def test_comparisons_are_one_holm_family_counted_once(tmp_path: Path) -> None:
    """The findings and the controls share one family: a comparison both use is made once; every
    adjusted p is at least its raw p; a verdict resolves only when its Holm p is below 0.05."""
    from embodied_aux.study.findings import Comparisons, comparisons, controls, findings

    out = tmp_path / "s"
    _write_synthetic_study(out)
    res = collect(out)
    fam = comparisons(res, load_reference(None))
    names = [(c.name, c.task, c.metric, c.expect) for c in fam]
    assert len(names) == len(set(names)) == len(fam)
    # per task: finding 1's 3 rows against modal|T, findings 3 and 5 one each, the controls' e2e − modal|T on acc3
    # and both on acc3_nontrivial (their imitation − modal|T on acc3 is finding 1's); finding 4's one pair
    # (objectnav); finding 2 has no group of non-action objectives here
    assert len(fam) == 2 * (3 + 1 + 1 + 3) + 1
    shared = next(c for c in fam if c.name == "imitation − modal|T" and c.task == "objectnav" and c.metric == "acc3")
    assert shared.used_by == ["finding 1", "controls"]
    assert [c.number for c in fam] == list(range(1, len(fam) + 1))
    for c in fam.tested:
        assert c.p is not None and c.p_holm is not None and c.p <= c.p_holm <= 1.0
        if c.verdict in ("agrees", "disagrees"):
            assert c.p_holm < 0.05
    # a verdict resolved on its own CI but not under Holm is unresolved
    some = fam.tested[0]
    assert some.verdict == "agrees"
    some.p_holm = 0.2
    assert some.verdict == "unresolved"
    # findings and controls given the family reuse it; without it they build the same one
    assert findings(res, load_reference(None)) == findings(res, load_reference(None), comparisons(res, load_reference(None)))
    assert controls(res) == controls(res, comparisons(res))
    late = Comparisons(res)
    late.adjust()
    with pytest.raises(RuntimeError, match="after the family was adjusted"):
        late.compare("imitation", "inv_dyn", "objectnav")
    md = (build_report(out), (out / "report.md").read_text())[1]
    section = md.split("## Comparisons: p-values and the family-wise error")[1].split("\n## ")[0]
    assert f"make **{len(fam)} comparisons** ({len(fam.tested)} with per-episode scores, tested)" in section
    assert section.count("\n| ") == len(fam) + 1  # a header and a line per comparison
    assert "| p | p (Holm) | verdict | decides |" in section
    # inv_dyn has one seed (its s1 run failed): the report says its interval cannot show seed variation
    assert "One seed only: inv_dyn." in md


def test_equivalence_margin_is_a_study_option_read_back_with_its_default(tmp_path: Path) -> None:
    import dataclasses

    from embodied_aux.study.config import EQUIVALENCE_MARGIN
    from embodied_aux.study.findings import comparisons

    assert StudyConfig().equivalence_margin == EQUIVALENCE_MARGIN == 0.005
    assert dataclasses.asdict(StudyConfig(equivalence_margin=0.01))["equivalence_margin"] == 0.01  # study.yaml records it
    cfg, _ = parse_study_args(["--config", str(REPO / "configs/study/smoke.yaml"), "--equivalence_margin=0.02"])
    assert cfg.equivalence_margin == 0.02
    out = tmp_path / "s"
    _write_synthetic_study(out)  # a study.yaml from before the option: the default
    assert collect(out).equivalence_margin == 0.005
    spec = yaml.safe_load((out / "study.yaml").read_text())
    (out / "study.yaml").write_text(yaml.safe_dump({**spec, "equivalence_margin": 0.2}))
    res = collect(out)
    assert res.equivalence_margin == 0.2
    pair = next(c for c in comparisons(res, load_reference(None)) if c.expect == "non_negative")
    assert pair.margin == 0.2 and pair.threshold == -0.2
    build_report(out)
    md = (out / "report.md").read_text()
    assert "equivalence margin 0.2 (study option `equivalence_margin`)" in md and "| -0.2 |" in md


def test_episode_keys_without_a_house_are_a_user_error(tmp_path: Path) -> None:
    """The two-level bootstrap needs each episode's house; a scores file whose keys name none says so."""
    from embodied_aux.probe.scores import EpisodeScores

    out = tmp_path / "s"
    _write_synthetic_study(out)
    for path in (out / "runs").rglob("*.npz"):
        scores = EpisodeScores.load(path)
        EpisodeScores([f"test-000000.tar/ep{i:04d}" for i in range(len(scores))], scores.correct, scores.scored,
                      scores.modal_unit).save(path)
    res = collect(out)
    with pytest.raises(UserError, match="names no house") as err:
        res.interval("imitation", "objectnav")
    assert "\n" not in str(err.value)


def test_an_interrupted_fit_job_resumes_from_its_training_checkpoint(tmp_path: Path) -> None:
    """The study reruns an unfinished fit job with ``--ckpt_path`` at its ``last.ckpt`` (rerun from
    scratch, its probes' folders would refuse the renamed best checkpoint); a job without one, or
    of another kind, starts as planned."""
    import sys

    from embodied_aux.study.plan import Job
    from embodied_aux.study.runner import run_jobs

    def job(name: str, kind: str, with_ckpt: bool) -> Job:
        run_dir = tmp_path / name
        if with_ckpt:
            (run_dir / "checkpoints").mkdir(parents=True)
            (run_dir / "checkpoints" / "last.ckpt").write_bytes(b"x")
        argv_file = tmp_path / f"{name}.argv.json"
        code = "import sys, json, pathlib; pathlib.Path(sys.argv[1]).write_text(json.dumps(sys.argv[2:]))"
        return Job(name, kind, run_dir, [sys.executable, "-c", code, str(argv_file), "fit", "--config=run.yaml"])  # type: ignore[arg-type]

    jobs = [job("interrupted", "fit", True), job("fresh", "fit", False), job("e2e", "end_to_end", True)]
    logs: list[str] = []
    summary = run_jobs(jobs, parallel=1, log=logs.append)
    assert len(summary.failed) == 3  # the stand-in commands write no result: what matters is what they were given
    argv = {j.name: json.loads((tmp_path / f"{j.name}.argv.json").read_text()) for j in jobs}
    assert argv["interrupted"] == ["fit", "--config=run.yaml", f"--ckpt_path={tmp_path / 'interrupted' / 'checkpoints' / 'last.ckpt'}"]
    assert argv["fresh"] == ["fit", "--config=run.yaml"] and argv["e2e"] == ["fit", "--config=run.yaml"]
    assert any("interrupted: resuming from" in line for line in logs)
    assert jobs[0].command[-1] == "--config=run.yaml"  # the plan's job is left as planned


def test_frame_budget_spent_before_a_resume_trains_no_further_step(tmp_path: Path) -> None:
    import lightning.pytorch as pl
    import torch

    from embodied_aux.callbacks import FrameBudget

    class Frames(torch.Tensor):
        pass

    class Tiny(pl.LightningModule):
        def __init__(self) -> None:
            super().__init__()
            self.layer = torch.nn.Linear(2, 1)

        def training_step(self, batch: torch.Tensor, batch_idx: int) -> torch.Tensor:
            return self.layer(batch).pow(2).mean()

        def configure_optimizers(self) -> torch.optim.Optimizer:
            return torch.optim.SGD(self.parameters(), lr=0.1)

        def train_dataloader(self) -> Any:
            class Batches(torch.utils.data.IterableDataset):
                def __iter__(self) -> Any:
                    for _ in range(100):
                        b = torch.randn(4, 2).as_subclass(Frames)
                        b.num_frames = 4  # type: ignore[attr-defined]
                        yield b
            return torch.utils.data.DataLoader(Batches(), batch_size=None)

    def trainer(budget: FrameBudget) -> pl.Trainer:
        return pl.Trainer(max_epochs=-1, callbacks=[budget], logger=False, enable_progress_bar=False,
                          enable_model_summary=False, default_root_dir=str(tmp_path), enable_checkpointing=False)

    first = trainer(FrameBudget(12))
    first.fit(Tiny())
    assert first.global_step == 3
    first.save_checkpoint(tmp_path / "last.ckpt")
    model = Tiny()
    resumed = trainer(FrameBudget(12))
    resumed.fit(model, ckpt_path=str(tmp_path / "last.ckpt"))
    assert resumed.global_step == 3  # no fourth step: the restored count already met the budget
    saved = torch.load(tmp_path / "last.ckpt", weights_only=True)["state_dict"]
    assert torch.equal(model.layer.weight, saved["layer.weight"])


def test_a_study_folder_s_study_yaml_given_back_as_config_plans_the_same_jobs(tmp_path: Path) -> None:
    """``study.yaml`` records the folders the study resolved (``resolved_*``) beside its options; read back
    as ``--config`` (to rerun a committed study elsewhere) those are ignored, and the plan is the same:
    every job's name, kind and fingerprint."""
    first = tmp_path / "first"
    cfg_path = tmp_path / "s.yaml"
    cfg_path.write_text(yaml.safe_dump({
        "name": "again", "out": str(first), "runner": FAKE, "seeds": [0, 1], "embed": False,
        "data": {"preset": "tiny"}, "wandb": {"mode": "disabled"},
        "objectives": [{"loss": "imitation"}, {"loss": "hindsight_traj"}]}))
    assert study_main(["--config", str(cfg_path), "--dry_run=true"]) == 0
    saved = yaml.safe_load((first / "study.yaml").read_text())
    assert saved.get("resolved_data_root")  # what the test is about: the keys a plain config does not have
    second = tmp_path / "second"
    assert study_main(["--config", str(first / "study.yaml"), f"--out={second}", "--dry_run=true"]) == 0

    def plan(out: Path) -> list[tuple[str, str, str]]:
        jobs = json.loads((out / "jobs.json").read_text())["jobs"]
        return sorted((j["name"], j["kind"], j["fingerprint"]) for j in jobs)

    assert plan(first) == plan(second) and len(plan(first)) > 4
