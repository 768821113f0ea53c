"""``make demo`` is the study ``configs/study/demo.yaml`` run by the study's code, plus its tables.

The demo used to run ``fit`` and the end-to-end probes in one process with its own arguments; its
numbers are kept (issue 10 item 7) because the study config states the same settings. The first
two tests check that on the full default config (too long to run here): the ``fit`` config the
study writes and the end-to-end job's options parse to what the demo passed before. The last runs
the demo on the fake runner and checks its tables and where its runs read.
"""
from __future__ import annotations

import shutil
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from embodied_aux.cli import main
from embodied_aux.demo import DEMO_CONFIG
from embodied_aux.study.cli import parse_study_args
from embodied_aux.study.plan import plan_jobs

FAKE = f"--runner=[{sys.executable}, -m, embodied_aux.study.testing]"


def _print_config(argv: list[str], capsys: pytest.CaptureFixture[str]) -> dict[str, Any]:
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--print_config"])
    assert exc.value.code in (0, None)
    return yaml.safe_load(capsys.readouterr().out)


def test_the_demo_config_trains_what_the_demo_trained(tmp_path: Path, tiny_data: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg, _ = parse_study_args([f"--config={DEMO_CONFIG}", f"--out={tmp_path / 'demo'}"])
    assert [o.loss for o in cfg.objectives] == ["imitation"] and cfg.seeds == [0] and cfg.data.preset == "small"
    fit = next(j for j in plan_jobs(cfg, tmp_path / "demo", tiny_data) if j.kind == "fit")
    run = yaml.safe_load(fit.files["run.yaml"])
    assert run["trainer"]["logger"]["class_path"].endswith("WandbLogger")
    run["trainer"]["logger"] = False  # W&B only records (its init arguments need wandb's signature, warning under pytest)
    (tmp_path / "run.yaml").write_text(yaml.safe_dump(run))
    new = _print_config(["fit", f"--config={tmp_path / 'run.yaml'}"], capsys)
    # what the demo ran before it was a study (main's embodied_aux/demo.py, `pretrain`)
    old = _print_config(["fit", f"--data.root={tiny_data}", f"--trainer.default_root_dir={tmp_path / 'run-imitation'}",
                         "--loss=imitation", "--budget.max_frames=300000", "--trainer.max_epochs=-1",
                         "--trainer.val_check_interval=null", "--trainer.check_val_every_n_epoch=1",
                         "--probe.tasks=[objectnav,leave_and_return]", "--probe.seeds=[0]", "--probe.max_frames=100000",
                         "--trainer.logger=false"], capsys)  # it named its W&B run: --trainer.logger.init_args.name=demo-imitation
    for c in (old, new):
        for key in ("default_root_dir", "logger", "enable_progress_bar"):  # where it writes and what it shows
            c["trainer"].pop(key)
    # the demo left the backbone unset, the study names fit's default: on the demo's feature
    # dataset both resolve to the same `precomputed` backbone (test_feature_cache)
    assert (old["model"].pop("backbone"), old["model"].pop("backbone_args")) == (None, None)
    assert (new["model"].pop("backbone"), new["model"].pop("backbone_args")) == ("random_conv", {})
    assert (old["data"].pop("tasks"), new["data"].pop("tasks")) == ("explore", ["explore"])  # fit's default, as a list
    # the demo leaves the loader workers to fit's own choice (auto), as the old demo did
    assert new["data"]["num_workers"] is None
    # the study's probes skip the val pass the old demo made: nothing reports it (test figures unchanged)
    assert (old["probe"].pop("val_split"), new["probe"].pop("val_split")) == ("val", None)
    assert new == old


def test_the_demo_end_to_end_job_is_the_one_the_demo_ran(tmp_path: Path, tiny_data: Path) -> None:
    from embodied_aux.probe.cli import probe_parser
    from embodied_aux.probe.defaults import DEFAULT_LR, DEFAULT_MAX_FRAMES_PER_BATCH

    cfg, _ = parse_study_args([f"--config={DEMO_CONFIG}", f"--out={tmp_path / 'demo'}"])
    job = next(j for j in plan_jobs(cfg, tmp_path / "demo", tiny_data) if j.kind == "end_to_end")
    fixed = ["--end_to_end=true", "--val_split=null", "--progress=false"]
    assert job.command[job.command.index("probe") + 1:] == [f"--config={job.run_dir / 'end_to_end.yaml'}", *fixed]
    a = probe_parser().parse_args([f"--config={job.files['end_to_end.yaml']}", *fixed])  # what the job reads
    assert (a.end_to_end, a.val_split, a.ckpt_path, a.fit_run, a.out) == (True, None, None, None, str(job.run_dir / "probe.json"))
    # main's demo called study.jobs.end_to_end(data, TASKS, seed, probe_frames, out) with its defaults
    assert (a.data.root, a.tasks, a.seed, a.max_frames) == (str(tiny_data), ["objectnav", "leave_and_return"], 0, 100_000)
    # workers: None, the job chooses as fit does (in-process on two cores or fewer, where main's demo ran with 0);
    # an epoch is the same data either way (test_data_datamodule's test_each_epoch_is_the_same_data_in_process_and_in_one_worker)
    assert (a.data.max_frames_per_batch, a.data.num_workers, a.lr, a.accelerator) == (DEFAULT_MAX_FRAMES_PER_BATCH, None, DEFAULT_LR, "auto")


@pytest.mark.parametrize("embed", [True, False])
def test_demo_runs_the_study_and_prints_its_tables(embed: bool, tiny_data: Path, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    from embodied_aux.backbones.cache import feature_cache_path, is_finished_cache

    tiny = Path(shutil.copytree(tiny_data, tmp_path / "tiny", ignore=shutil.ignore_patterns("features")))
    out = tmp_path / "demo"
    with pytest.raises(SystemExit) as exc:
        main(["demo", f"--out={out}", f"--data.root={tiny}", FAKE, "--wandb.mode=disabled", f"--embed={str(embed).lower()}",
              "--backbone_args={channels: 8}", "--evaluate.episodes=0"])
    assert exc.value.code == 0
    printed = capsys.readouterr().out
    want = feature_cache_path(tiny, "random_conv", {"channels": 8}) if embed else tiny.resolve()
    assert is_finished_cache(want) == embed
    run = yaml.safe_load((out / "runs" / "imitation-s0" / "run.yaml").read_text())
    assert Path(run["data"]["root"]) == want and run["data"]["num_workers"] is None  # fit's own choice of workers
    started = [line for line in (out / "study.log").read_text().splitlines() if " start " in line]
    assert len(started) == 3
    from embodied_aux.study.job import read_plan

    configs = [yaml.safe_load((out / j.folder / j.config_file).read_text()) for j in read_plan(out) or [] if j.kind != "fit"]
    assert len(configs) == 2 and all(c["data"]["root"] == str(want) for c in configs)
    # the tables: every row, from the runs' own files, beside the study's report (not over it)
    from embodied_aux.artifacts import BaselineResult
    from embodied_aux.study.results import read_run_json

    probe = read_run_json(out / "runs" / "imitation-s0" / "run.json").probe
    base = BaselineResult.from_json(out / "runs" / "baselines" / "baselines.json")
    md = (out / "table-acc3.md").read_text()
    assert md.strip() in printed and (out / "table-acc3_nontrivial.md").read_text().strip() in printed
    rows = {line.split(" | ")[0].lstrip("| "): line for line in md.splitlines()[2:]}
    assert list(rows) == ["imitation (pretrained, frozen)", "move_ahead", "modal\\|A", "modal\\|T", "end_to_end (upper bound)"]
    assert f"{probe.best('objectnav'):.3f}" in rows["imitation (pretrained, frozen)"]
    assert f"{base.score('leave_and_return', 'modal|T').acc3:.3f}" in rows["modal\\|T"]
    assert (out / "report.md").is_file() and (out / "results.csv").read_text() != (out / "table-acc3.csv").read_text()
    assert "3-step accuracy on held-out test houses (small dataset, best of seeds [0]" in printed
    assert "closed-loop" not in printed and not (out / "table-success.md").exists()  # --evaluate.episodes=0
    # the closing table says where the report, the checkpoint and the W&B run are (none here: disabled)
    closing = {line.split(":", 1)[0]: line for line in printed.splitlines() if line[:12].rstrip().endswith(":")}
    assert {"report", "checkpoint", "W&B run"} <= set(closing) and "W&B mode disabled" in closing["W&B run"]


def test_demo_prints_closed_loop_success_and_spl_beside_the_reference_policies(tiny_data: Path, tmp_path: Path,
                                                                               capsys: pytest.CaptureFixture[str]) -> None:
    """The demo's evaluate section rolls its probes and the end-to-end model out closed loop (the fake
    evaluate job here), beside the reference policies; its tables read the study's evaluations."""
    import csv

    from embodied_aux.evaluate.result import EvalResult

    out = tmp_path / "demo"
    argv = ["demo", f"--out={out}", f"--data.root={tiny_data}", FAKE, "--wandb.mode=disabled", "--embed=false",
            "--evaluate.episodes=5"]
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 0
    printed = capsys.readouterr().out
    assert "closed-loop success on the first 5 test episodes per task" in printed and "closed-loop SPL" in printed
    assert (out / "table-success.md").read_text().strip() in printed
    rows = {r[0]: r[1:] for r in list(csv.reader((out / "table-success.csv").read_text().splitlines()))[1:]}
    assert list(rows) == ["imitation (pretrained, frozen)", "end_to_end (upper bound)", "expert", "random", "move_ahead"]
    assert [float(v) for v in rows["expert"][::3]] == [1.0, 1.0] and [float(v) for v in rows["move_ahead"][::3]] == [0.0, 0.0]
    evaluated = EvalResult.from_json(out / "runs" / "evaluate" / "imitation-s0-objectnav" / "evaluate.json")
    assert float(rows["imitation (pretrained, frozen)"][0]) == pytest.approx(evaluated.metric("success"), abs=5e-4)  # 3 decimals
    spl = {r[0]: r[1:] for r in list(csv.reader((out / "table-spl.csv").read_text().splitlines()))[1:]}
    assert float(spl["end_to_end (upper bound)"][3]) == pytest.approx(
        EvalResult.from_json(out / "runs" / "evaluate" / "end_to_end-s0-leave_and_return" / "evaluate.json").metric("spl"), abs=5e-4)
    stamp = (out / "runs" / "evaluate" / "expert-objectnav" / "evaluate.json").stat().st_mtime_ns
    with pytest.raises(SystemExit) as exc:
        main(argv)  # resumed: nothing is evaluated again
    assert exc.value.code == 0
    assert (out / "runs" / "evaluate" / "expert-objectnav" / "evaluate.json").stat().st_mtime_ns == stamp


def test_demo_mistakes_are_one_line(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    for argv, named in ((["demo", "--pretrain.max_frame=3"], "--pretrain.max_frame"),
                        (["demo", "--pretrain.max_frames=lots"], "--pretrain.max_frames")):
        capfd.readouterr()
        with pytest.raises(SystemExit) as exc:
            main([*argv, f"--out={tmp_path / 'demo'}"])
        err = [line for line in capfd.readouterr().err.splitlines() if line.strip()]
        assert exc.value.code == 2 and len(err) == 1 and err[0].startswith("embodied-aux demo: error:") and named in err[0], err
    assert not (tmp_path / "demo").exists()


def test_the_demo_closing_lines_name_the_report_checkpoint_and_wandb_run_relative_to_where_it_ran(
        tiny_data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    from embodied_aux.demo import closing_lines

    monkeypatch.chdir(tmp_path)
    argv = ["--out=demo", f"--data.root={tiny_data}", FAKE, "--wandb.mode=disabled", "--embed=false", "--evaluate.episodes=0",
            "--baselines=[]"]
    with pytest.raises(SystemExit) as exc:
        main(["demo", *argv])
    assert exc.value.code == 0
    printed = capsys.readouterr().out
    closing = {line.split(":", 1)[0]: line for line in printed.splitlines() if line[:12].rstrip().endswith(":")}
    assert closing["report"] == "report:      demo/report.md"
    assert closing["tables"].split()[1:3] == ["demo/table-acc3.md", "demo/table-acc3.csv"]
    assert closing["checkpoint"] == "checkpoint:  demo/runs/imitation-s0/best.ckpt"  # the fake fit's run.json names it
    assert closing["W&B run"] == "W&B run:     none in demo/runs/imitation-s0/wandb (W&B mode disabled)"
    # an offline W&B run names its folder and how to upload it; an online one its URL, as the fit's log ends with it
    cfg, _ = parse_study_args([f"--config={DEMO_CONFIG}", *argv[:1], *argv[2:]])
    run = Path("demo") / "runs" / "imitation-s0"
    (run / "wandb" / "offline-run-20260101_000000-abc").mkdir(parents=True)
    folder = "demo/runs/imitation-s0/wandb/offline-run-20260101_000000-abc"
    assert f"W&B run:     {folder}  (upload with: wandb sync {folder})" in closing_lines(cfg, [], 30.0)
    with (run / "log.txt").open("a") as fh:
        fh.write("embodied-aux fit: finished\n  W&B run (online): https://wandb.ai/me/embodied-aux/runs/abc\n")
    lines = closing_lines(cfg, [], 30.0)
    assert "W&B run:     https://wandb.ai/me/embodied-aux/runs/abc" in lines and lines[-1] == "total time:  30 s"
