"""Learning curves over probe budgets (``probe.budgets``, issue #16 item 4): config errors, the jobs
they add (and the ones they must not change), the ``probe`` job itself, collection, the figures and
the sample-efficiency summary."""
from __future__ import annotations

import csv
import json
import math
import sys
from pathlib import Path

import pytest
import yaml

from embodied_aux.artifacts import BaselineResult, BaselineScore, ProbeResult, ProbeSummary
from embodied_aux.errors import UserError
from embodied_aux.study.cli import parse_study_args, run_study
from embodied_aux.study.config import ObjectiveSpec, StudyConfig, validate_config
from embodied_aux.study.curves import curve_filename, frames_to_reach, learning_curves
from embodied_aux.study.plan import budget_job_name, plan_jobs
from embodied_aux.study.report import build_report, collect
from embodied_aux.study.results import CSV_COLUMNS, read_csv
from tests.test_study_unit import _episode_scores, _write_synthetic_study

FAKE = [sys.executable, "-m", "embodied_aux.study.testing"]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
TASKS = ("objectnav", "leave_and_return")


def _csv_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def _cfg(tmp_path: Path, **over: object) -> StudyConfig:
    cfg = StudyConfig(name="curves", out=str(tmp_path / "study"),
                      objectives=[ObjectiveSpec("imitation"), ObjectiveSpec("inv_dyn"),
                                  ObjectiveSpec("cpca", {"horizon": 4}, ["objectnav"])],
                      seeds=[0, 1], runner=FAKE, embed=False)
    cfg.data.preset = "tiny"
    cfg.wandb.mode = "disabled"
    for key, value in over.items():
        setattr(cfg, key, value)
    return cfg


# ----------------------------------------------------------------------------------------------- config


@pytest.mark.parametrize("budgets", ["[0, 1000]", "[-5]", "[30000, 10000, 30000]", "[1000, 1000]", "[1000, abc]",
                                     "[1000, 1.5]", "5000", "[true]"])
def test_bad_budgets_are_one_line_errors_naming_the_key(tmp_path: Path, budgets: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(f"objectives: [{{loss: imitation}}]\nprobe: {{budgets: {budgets}}}\n")
    with pytest.raises(UserError) as info:
        cfg, _ = parse_study_args(["--config", str(path)])
        validate_config(cfg, None)
    msg = str(info.value)
    assert "probe.budgets" in msg and "\n" not in msg


def test_bad_budgets_exit_2_from_the_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from embodied_aux.cli import main

    path = tmp_path / "bad.yaml"
    path.write_text("objectives: [{loss: imitation}]\nprobe: {budgets: [10000, 10000]}\n")
    with pytest.raises(SystemExit) as info:
        main(["study", "--config", str(path), "--runner", json.dumps(FAKE)])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "probe.budgets" in err and "10000" in err and len(err.splitlines()) == 1


def test_budgets_in_any_order_and_the_main_probe_is_a_point(tmp_path: Path) -> None:
    cfg = _cfg(tmp_path)
    cfg.probe.budgets = [300_000, 10_000, 100_000]
    validate_config(cfg, None)
    assert cfg.probe.curve_budgets() == [10_000, 100_000, 300_000]  # 100K is probe.max_frames
    cfg.probe.budgets = [30_000]
    assert cfg.probe.curve_budgets() == [30_000, 100_000]
    for none in (None, []):
        cfg.probe.budgets = none
        assert cfg.probe.curve_budgets() == []


# ----------------------------------------------------------------------------------------------- plan


def test_budgets_add_jobs_and_leave_the_others_as_they_were(tmp_path: Path) -> None:
    """A running study that gains probe.budgets must rerun nothing: every job it had keeps its name,
    folder, command, files and fingerprint; the budget jobs come on top."""
    out, data = tmp_path / "out", tmp_path / "data"
    cfg = _cfg(tmp_path)
    cfg.fit_overrides = {"probe": {"lr": 0.002}}  # the budget probes take the fit runs' probe settings
    before = plan_jobs(cfg, out, data)
    cfg.probe.budgets = []
    assert [(j.name, j.command, j.fingerprint) for j in plan_jobs(cfg, out, data)] == [(j.name, j.command, j.fingerprint) for j in before]

    budgets = [10_000, 30_000, 100_000, 300_000]  # 100K = probe.max_frames: the main probe, no new job
    cfg.probe.budgets = budgets
    after = plan_jobs(cfg, out, data)
    by_name = {j.name: j for j in after}
    assert len(by_name) == len(after)
    for job in before:
        new = by_name[job.name]
        assert (new.kind, new.run_dir, new.command, new.files, new.fingerprint, new.after) == \
               (job.kind, job.run_dir, job.command, job.files, job.fingerprint, [])

    added = [j for j in after if j.name not in {b.name for b in before}]
    sources = [f"{lab}-s{s}" for s in cfg.seeds for lab in (*cfg.labels(), "end_to_end")]
    assert sorted(j.name for j in added) == sorted(budget_job_name(src, b) for src in sources for b in (10_000, 30_000, 300_000))
    assert len(added) == len(cfg.seeds) * (len(cfg.objectives) + 1) * 3
    assert len({j.fingerprint for j in added}) == len(added)
    for job in added:
        source, budget = job.name.rsplit("-probe", 1)
        assert job.config["max_frames"] == int(budget) and job.config["out"] == str(job.run_dir / "probe.json")
        assert job.command[3:] == ["probe", f"--config={job.run_dir / job.owner.config_file}", *job.owner.options]
        assert job.owner.config_file in job.files
        if source.startswith("end_to_end"):
            main = by_name[source]
            assert job.kind == "end_to_end" and job.after == []
            # the same end-to-end config but for the budget and the output
            assert main.config.keys() == job.config.keys()
            assert {k for k in main.config if main.config[k] != job.config[k]} == {"max_frames", "out"}
        else:
            fit = by_name[source]
            assert job.kind == "probe" and job.after == [source] and job.config["fit_run"] == str(fit.run_dir)
            assert job.config["lr"] == 0.002 and job.config["seed"] == int(source.rsplit("-s", 1)[1])
            assert after.index(job) > after.index(fit)

    # a budget job is stale when its checkpoint's run changes, not otherwise
    cfg.pretrain.max_frames += 1
    again = {j.name: j for j in plan_jobs(cfg, out, data)}
    assert again["imitation-s0-probe10000"].fingerprint != by_name["imitation-s0-probe10000"].fingerprint
    assert again["end_to_end-s0-probe10000"].fingerprint == by_name["end_to_end-s0-probe10000"].fingerprint


def test_budget_seeds_give_curves_to_some_seeds_and_change_no_other_job(tmp_path: Path) -> None:
    """probe.budget_seeds [1]: budget jobs for seed 1 only (fits and end_to_end); every other job as before."""
    out, data = tmp_path / "out", tmp_path / "data"
    cfg = _cfg(tmp_path)
    cfg.probe.budgets = [10_000, 30_000]
    every = plan_jobs(cfg, out, data)
    cfg.probe.budget_seeds = [1]
    some = plan_jobs(cfg, out, data)
    sources = [f"{lab}-s1" for lab in (*cfg.labels(), "end_to_end")]
    added = sorted(j.name for j in some if "-probe" in j.name)
    assert added == sorted(budget_job_name(src, b) for src in sources for b in (10_000, 30_000))
    kept = {j.name: (j.command, j.fingerprint) for j in every}
    assert all(kept[j.name] == (j.command, j.fingerprint) for j in some)
    assert len(some) == len(every) - len(cfg.labels() + ["end_to_end"]) * 2


@pytest.mark.parametrize("seeds", [[2], []])
def test_budget_seeds_must_be_study_seeds(tmp_path: Path, seeds: list[int]) -> None:
    cfg = _cfg(tmp_path)
    cfg.probe.budgets = [10_000]
    cfg.probe.budget_seeds = seeds
    with pytest.raises(UserError, match=r"^probe.budget_seeds: expected some of the study's seeds \[0, 1\]"):
        validate_config(cfg)


def test_no_end_to_end_budget_jobs_without_end_to_end(tmp_path: Path) -> None:
    cfg = _cfg(tmp_path, baselines=["modal|T"], seeds=[0])
    cfg.probe.budgets = [1000]
    names = [j.name for j in plan_jobs(cfg, tmp_path / "o", tmp_path / "d")]
    assert names == ["baselines", "imitation-s0", "imitation-s0-probe1000", "inv_dyn-s0", "inv_dyn-s0-probe1000",
                     "cpca-k4@objectnav-s0", "cpca-k4@objectnav-s0-probe1000"]


# ----------------------------------------------------------------------------------------------- running (fake)


def test_study_gains_budgets_and_reruns_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    count = tmp_path / "count.txt"
    monkeypatch.setenv("FAKE_COUNT_FILE", str(count))
    cfg = _cfg(tmp_path, seeds=[0])
    cfg.objectives = cfg.objectives[:1]
    logs: list[str] = []
    assert run_study(cfg, log=logs.append) == 0
    out = Path(cfg.out)
    assert sorted(count.read_text().split()) == ["baselines", "end_to_end-s0", "imitation-s0", "make-data"]
    assert "Learning curves" not in (out / "report.md").read_text()
    assert "probe_frames" not in (out / "results.csv").read_text().splitlines()[0].split(",")
    assert not (out / "curves.csv").exists() and not list(out.glob("learning_curves_*.png"))
    results = [*out.glob("runs/*/run.json"), *out.glob("runs/*/probe.json"), *out.glob("runs/*/baselines.json")]
    mtimes = {p: p.stat().st_mtime_ns for p in results}

    count.write_text("")
    logs.clear()
    cfg.probe.budgets = [10_000, 300_000]
    assert run_study(cfg, log=logs.append) == 0
    assert sorted(count.read_text().split()) == ["end_to_end-s0-probe10000", "end_to_end-s0-probe300000",
                                                 "imitation-s0-probe10000", "imitation-s0-probe300000"]
    assert all(p.stat().st_mtime_ns == m for p, m in mtimes.items())
    assert not any("different config" in m for m in logs)
    assert {m.split("skipped (")[1] for m in logs if "finished before, skipped (" in m} == \
           {"baselines)", "end_to_end-s0)", "imitation-s0)"}

    rows = _csv_rows(out / "results.csv")
    assert len(rows) == 3 * 2 + 2 * 2 + 2 * 2 * 2  # baselines, main e2e + imitation, their 2 budgets
    assert {r["probe_frames"] for r in rows if r["kind"] != "baseline"} == {"10000", "100000", "300000"}
    assert {r["probe_frames"] for r in rows if r["kind"] == "baseline"} == {""}
    # the fake shifts acc3 by 0.05 per decade of probe frames: the curve goes up as log frames
    imit = {int(r["probe_frames"]): float(r["acc3"]) for r in rows if r["label"] == "imitation" and r["task"] == "objectnav"}
    assert imit[300_000] - imit[100_000] == pytest.approx(0.05 * math.log10(3), abs=1e-5)
    assert imit[100_000] - imit[10_000] == pytest.approx(0.05, abs=1e-5)
    curves = _csv_rows(out / "curves.csv")
    assert len(curves) == 2 * 2 * 3 and {c["row"] for c in curves} == {"imitation", "end_to_end"}
    md = (out / "report.md").read_text()
    assert "## Learning curves: the low-data regime" in md and "### Sample efficiency" in md
    for task in TASKS:
        assert (out / curve_filename(task)).read_bytes().startswith(PNG_MAGIC)
        assert f"]({curve_filename(task)})" in md

    count.write_text("")  # and a third run has nothing left to do
    assert run_study(cfg, log=lambda m: None) == 0
    assert count.read_text() == ""


def test_budget_probe_waits_for_its_fit_and_is_not_started_when_it_fails(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    count = tmp_path / "count.txt"
    monkeypatch.setenv("FAKE_COUNT_FILE", str(count))
    monkeypatch.setenv("FAKE_FAIL", "imitation-s0")
    cfg = _cfg(tmp_path, seeds=[0], baselines=[], parallel=2)
    cfg.objectives = cfg.objectives[:2]
    cfg.probe.budgets = [1000]
    logs: list[str] = []
    assert run_study(cfg, log=logs.append) == 1
    ran = count.read_text().split()
    assert "imitation-s0" in ran and "imitation-s0-probe1000" not in ran
    assert ran.index("inv_dyn-s0-probe1000") > ran.index("inv_dyn-s0")  # started only after its fit finished
    assert any("] not started imitation-s0-probe1000: it runs after imitation-s0, which failed" in m for m in logs)
    out = Path(cfg.out)
    assert "imitation-s0-probe1000" in (out / "report.md").read_text()  # listed among the runs without results

    count.write_text("")
    monkeypatch.setenv("FAKE_FAIL", "")
    assert run_study(cfg, log=lambda m: None) == 0
    assert count.read_text().split() == ["imitation-s0", "imitation-s0-probe1000"]


# ----------------------------------------------------------------------------------------------- the probe job


def _embodied_aux(argv: list[str]) -> int:
    """``embodied-aux ARGV`` in this process: its exit status."""
    from embodied_aux.cli import main

    with pytest.raises(SystemExit) as exc:
        main(argv)
    return int(exc.value.code or 0)


def test_probe_job_probes_the_fit_runs_checkpoint(tmp_path: Path) -> None:
    """A curve point is ``embodied-aux probe --config=probe.yaml`` as the study plans it (``fit_run``:
    the checkpoint the fit run's probe froze, probed again at another budget); it writes the
    `ProbeSummary` its ``out`` names, and its result.json is the main probe's kind (acc3,
    acc3_nontrivial, CIs)."""
    from embodied_aux.study.job import owned_job
    from embodied_aux.study.kinds import PROBE
    from tests.test_probe_run import write_pretrain_checkpoint, write_probe_dataset

    data = write_probe_dataset(tmp_path / "data")
    run = tmp_path / "runs" / "imitation-s0"
    ckpt = write_pretrain_checkpoint(run / "checkpoints" / "best.ckpt")
    run_dir = tmp_path / "runs" / "imitation-s0-probe300"
    out = run_dir / "probe.json"
    cfg = StudyConfig(objectives=[ObjectiveSpec("imitation")], tasks=["objectnav"])
    fit_config = {"data": {"root": str(data)}, "probe": {"max_frames_per_batch": 64}}
    job = owned_job(PROBE, cfg, run_dir.name, run_dir, PROBE.config(cfg, run, fit_config, 1, 300, run_dir))
    config_file = run_dir / PROBE.config_file
    assert job.command == [sys.executable, "-m", "embodied_aux", "probe", f"--config={config_file}", "--val_split=null",
                           "--progress=false"]
    run_dir.mkdir(parents=True)
    config_file.write_text(job.files[PROBE.config_file])

    run.joinpath("run.json").write_text(json.dumps({"status": "running"}))
    assert _embodied_aux(job.command[3:]) == 2 and not out.exists()  # not before the fit run finished
    main_probe = ProbeSummary([], checkpoint=str(ckpt.resolve()), max_frames=5000).to_dict()
    run.joinpath("run.json").write_text(json.dumps({"status": "finished", "probe": main_probe, "best_checkpoint": "/nowhere.ckpt"}))

    assert _embodied_aux(job.command[3:]) == 0
    summary = ProbeSummary.from_json(out)
    assert summary.checkpoint == str(ckpt.resolve()) and summary.max_frames == 300 and summary.seeds == [1]
    assert (summary.data_root, summary.eval_split, summary.k, summary.lr) == (str(data), "test", 3, job.config["lr"])
    (res,) = summary.results
    assert res.task == "objectnav" and res.seed == 1 and res.max_frames == 300 and res.frames >= 300
    assert Path(res.out_dir) == out.parent / "objectnav-seed1" and not res.end_to_end
    assert summary.wall_time_s == round(res.wall_time_s, 3)
    on_disk = ProbeResult.from_json(Path(res.out_dir) / "result.json")
    assert on_disk == res and res.acc3 is not None and res.acc3_nontrivial is not None
    assert set(res.ci) >= {"acc3", "acc3_nontrivial"} and res.ci["acc3"][0] <= res.acc3 <= res.ci["acc3"][1]
    assert res.episodes and Path(res.episodes).is_file()
    recorded = json.loads((Path(res.out_dir) / "probe-config.json").read_text())  # what a resumed probe checks
    assert recorded["val_split"] is None and recorded["ckpt_path"] == str(ckpt.resolve()) and not recorded["end_to_end"]


def test_probe_job_errors_name_fit_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "fit"
    run.mkdir()
    argv = ["probe", f"--fit_run={run}", f"--data.root={tmp_path}", '--tasks=["objectnav"]', "--max_frames=10",
            f"--out={tmp_path / 'p.json'}"]
    assert _embodied_aux(argv) == 2
    run.joinpath("run.json").write_text(json.dumps({"status": "finished", "best_checkpoint": str(tmp_path / "gone.ckpt")}))
    assert _embodied_aux(argv) == 2
    assert _embodied_aux([*argv, f"--ckpt_path={tmp_path / 'x.ckpt'}"]) == 2  # one checkpoint, named one way
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("embodied-aux probe: error: --fit_run:") for line in err) and "gone.ckpt" in err[1]
    assert "not both" in err[2]


# ----------------------------------------------------------------------------------------------- collect, figure, summary

#: nominal acc3 of the hand-made study's rows on objectnav at each probe budget (leave_and_return: +0.05)
CURVE = {"imitation": {10_000: 0.20, 100_000: 0.40, 1_000_000: 0.60},
         "inv_dyn": {10_000: 0.10, 100_000: 0.15, 1_000_000: 0.25},
         "end_to_end": {10_000: 0.50, 100_000: 0.70, 1_000_000: 0.80}}
BASE = {"move_ahead": 0.1, "modal|A": 0.2, "modal|T": 0.3}


def _probe_summary(d: Path, label: str, seed: int, frames: int, where: str = "") -> dict:
    results = []
    for task, dt in (("objectnav", 0.0), ("leave_and_return", 0.05)):
        a = CURVE[label][frames] + dt
        ep = d / where / f"{task}-seed{seed}" / "episodes.npz"
        results.append(ProbeResult(task, seed, acc3=a, acc1=a + 0.1, max_frames=frames, episodes=str(ep),
                                   **_episode_scores(ep, a, f"{label}{seed}{task}{frames}")))
    return ProbeSummary(results, max_frames=frames, seeds=[seed]).to_dict()


def _write_curve_study(out: Path) -> None:
    """A study folder by hand with probe.budgets [10K, 1M] around probe.max_frames 100K: two
    objectives and end-to-end at two seeds, each probed at the three budgets, and the baselines."""
    objectives = [{"loss": lab, "loss_args": {}, "pretrain_tasks": ["explore"], "label": lab} for lab in ("imitation", "inv_dyn")]
    (out / "runs").mkdir(parents=True)
    (out / "study.yaml").write_text(yaml.safe_dump({
        "name": "handmade", "objectives": objectives, "seeds": [0, 1], "tasks": list(TASKS),
        "baselines": [*BASE, "end_to_end"], "probe": {"max_frames": 100_000, "budgets": [1_000_000, 10_000]},
        "wandb": {"mode": "disabled"}}))
    for seed in (0, 1):
        for label in ("imitation", "inv_dyn"):
            d = out / "runs" / f"{label}-s{seed}"
            d.mkdir()
            (d / "run.json").write_text(json.dumps({"status": "finished", "loss_name": label, "seed": seed, "frames": 5000,
                                                    "probe": _probe_summary(d, label, seed, 100_000, "probe")}))
        e = out / "runs" / f"end_to_end-s{seed}"
        e.mkdir()
        (e / "probe.json").write_text(json.dumps(_probe_summary(e, "end_to_end", seed, 100_000)))
        for label in ("imitation", "inv_dyn", "end_to_end"):
            for frames in (10_000, 1_000_000):
                b = out / "runs" / budget_job_name(f"{label}-s{seed}", frames)
                b.mkdir()
                (b / "probe.json").write_text(json.dumps(_probe_summary(b, label, seed, frames)))
    b = out / "runs" / "baselines"
    b.mkdir()
    BaselineResult(3, "test", {}, {
        t: {name: BaselineScore(a, 0.4, 9, 1, episode_scores=str(b / t / f"{name[-1]}.npz"),
                                **_episode_scores(b / t / f"{name[-1]}.npz", a, name + t))
            for name, a in BASE.items()}
        for t in TASKS}).to_json(b / "baselines.json")


def test_curves_collected_from_result_files(tmp_path: Path) -> None:
    out = tmp_path / "s"
    _write_curve_study(out)
    res = collect(out)
    assert res.budgets == [10_000, 100_000, 1_000_000] and res.main_frames == 100_000
    assert len(res.rows) == 3 * 2 + 3 * 2 * 2 and not res.incomplete  # main rows as without budgets
    assert len(res.curve_rows) == 3 * 2 * 2 * 2  # (2 objectives + end_to_end) x 2 seeds x 2 tasks x 2 budgets
    assert {r.probe_frames for r in res.curve_rows} == {10_000, 1_000_000}
    assert {r.probe_frames for r in res.rows if r.kind != "baseline"} == {100_000}
    assert {r.run_dir for r in res.curve_rows if r.label == "inv_dyn" and r.seed == 1} == \
           {"runs/inv_dyn-s1-probe10000", "runs/inv_dyn-s1-probe1000000"}
    assert all(r.kind == "end_to_end" for r in res.curve_rows if r.label == "end_to_end")

    curves = learning_curves(res)
    assert curves is not None and curves.labels == ["imitation", "inv_dyn", "end_to_end"]
    assert learning_curves(res) is curves  # computed once
    for label, by_frames in CURVE.items():
        for task, dt in (("objectnav", 0.0), ("leave_and_return", 0.05)):
            pts = curves.curve(label, task, "acc3")
            assert [p.frames for p in pts] == [10_000, 100_000, 1_000_000] and all(p.seeds == 2 for p in pts)
            assert [p.mean for p in pts] == pytest.approx([by_frames[f] + dt for f in (10_000, 100_000, 1_000_000)])
            for p in pts:  # the CI over the 300 test episodes is around the measured accuracy
                assert p.ci is not None and p.ci.low < p.ci.value < p.ci.high and p.ci.high - p.ci.low < 0.06
                assert abs(p.ci.value - p.mean) < 0.03
            nontrivial = curves.curve(label, task, "acc3_nontrivial")
            assert len(nontrivial) == 3 and all(p.ci is not None for p in nontrivial)

    # one budget run missing: its point has one seed left and the run is reported
    for f in (out / "runs" / "inv_dyn-s1-probe10000").rglob("*"):
        if f.is_file():
            f.unlink()
    res = collect(out)
    assert ("inv_dyn-s1-probe10000", "not started", str(out / "runs" / "inv_dyn-s1-probe10000" / "log.txt")) in res.incomplete
    # every point of the curve combines the seeds it has at every budget: one seed, also at 100K and 1M
    pts = learning_curves(res).curve("inv_dyn", "objectnav", "acc3")  # type: ignore[union-attr]
    assert [(p.frames, p.seeds) for p in pts] == [(10_000, 1), (100_000, 1), (1_000_000, 1)]
    assert all(p.seeds == 2 for p in learning_curves(res).curve("imitation", "objectnav", "acc3"))  # type: ignore[union-attr]


def test_sample_efficiency_on_a_hand_made_curve(tmp_path: Path) -> None:
    out = tmp_path / "s"
    _write_curve_study(out)
    curves = learning_curves(collect(out))
    assert curves is not None
    key = ("objectnav", "acc3")
    assert curves.best[key] == "modal|T" and curves.baselines[key] == pytest.approx(BASE)
    # T: half-way from modal|T (0.3) to end_to_end at its largest budget (0.8)
    assert curves.targets[key] is not None and curves.targets[key][0] == pytest.approx(0.55)
    # imitation: 0.2 @ 10K, 0.4 @ 100K, 0.6 @ 1M: 0.3 half-way in log frames between 10K and 100K
    how, frames = curves.to_baseline[("imitation", *key)]
    assert how == "at" and frames == pytest.approx(10 ** 4.5, rel=1e-6)
    how, frames = curves.to_target[("imitation", *key)]
    assert how == "at" and frames == pytest.approx(10 ** 5.75, rel=1e-6)
    assert curves.to_baseline[("inv_dyn", *key)] == ("not_reached", None)
    assert curves.to_target[("inv_dyn", *key)] == ("not_reached", None)
    assert curves.to_baseline[("end_to_end", *key)] == ("at_most", 10_000.0)
    how, frames = curves.to_target[("end_to_end", *key)]
    assert how == "at" and frames == pytest.approx(10 ** 4.25, rel=1e-6)
    # resolved: imitation is 0.1 above modal|T from 100K on (not at 10K, where it is below); inv_dyn never
    first, diff = curves.resolved[("imitation", *key)]  # type: ignore[misc]
    assert first == 100_000 and diff is not None and 0.05 < diff.low < diff.value < diff.high and abs(diff.value - 0.1) < 0.03
    assert curves.resolved[("inv_dyn", *key)] == (None, None)
    assert curves.resolved[("end_to_end", *key)][0] == 10_000  # type: ignore[index]


def test_frames_to_reach_interpolates_in_log_frames() -> None:
    assert frames_to_reach([(1000, 0.2), (10_000, 0.3), (100_000, 0.5)], 0.4) == ("at", pytest.approx(10 ** 4.5))
    assert frames_to_reach([(1000, 0.2), (10_000, 0.4)], 0.4) == ("at", 10_000.0)  # reached at a budget
    # the first crossing counts, even when a later point dips below again
    assert frames_to_reach([(1000, 0.1), (10_000, 0.5), (100_000, 0.2)], 0.3) == ("at", pytest.approx(10 ** 3.5))
    assert frames_to_reach([(1000, 0.3)], 0.3) == ("at_most", 1000.0)
    assert frames_to_reach([], 0.3) == ("not_reached", None)


def test_report_draws_the_curves_and_the_summary(tmp_path: Path) -> None:
    out = tmp_path / "s"
    _write_curve_study(out)
    res = build_report(out)
    md = (out / "report.md").read_text()
    assert md.index("## Learning curves") < md.index("## Table 1")
    from PIL import Image

    for task in TASKS:
        path = out / curve_filename(task)
        assert path.read_bytes().startswith(PNG_MAGIC)
        with Image.open(path) as im:
            im.verify()
            assert im.size[0] > im.size[1] > 300  # two panels side by side
        assert f"]({curve_filename(task)})" in md
    assert "| row | 10K | 100K | 1M |" in md
    assert "| imitation | 0.200 [" in md
    assert "ObjectNav, `acc3`: B = modal|T (0.300); T = 0.550 (half-way from modal|T (0.300) to end_to_end at 1M frames (0.800))." in md
    assert "| imitation | 31.6K | 562K | 100K (+0.1" in md
    assert "| inv_dyn | not reached | not reached | not resolved |" in md
    assert "| end_to_end | ≤ 10K | 17.8K | 10K (+" in md
    lines = _csv_rows(out / "curves.csv")
    assert len(lines) == 3 * 2 * 3
    imit = [ln for ln in lines if ln["row"] == "imitation" and ln["task"] == "objectnav"]
    assert [int(ln["probe_frames"]) for ln in imit] == [10_000, 100_000, 1_000_000]
    assert [float(ln["acc3"]) for ln in imit] == pytest.approx([0.2, 0.4, 0.6])
    assert all(float(ln["acc3_ci_low"]) < float(ln["acc3_ci_high"]) and ln["acc3_nontrivial_ci_low"] for ln in lines)
    rows = read_csv(out / "results.csv")
    assert len(rows) == len(res.rows) + len(res.curve_rows)
    assert {r.probe_frames for r in rows if r.label == "inv_dyn"} == {10_000, 100_000, 1_000_000}


def test_without_budgets_the_report_is_as_before(tmp_path: Path) -> None:
    """No probe.budgets (absent, or empty): no curve files, no section, results.csv's columns as before."""
    out = tmp_path / "s"
    _write_synthetic_study(out)
    build_report(out)
    md, header = (out / "report.md").read_text(), (out / "results.csv").read_text().splitlines()[0]
    assert "Learning curves" not in md and "probe_frames" not in md
    from embodied_aux.study.results import CLOSED_LOOP_COLUMNS

    assert header.split(",") == [c for c in CSV_COLUMNS if c != "probe_frames" and c not in CLOSED_LOOP_COLUMNS]
    assert not (out / "curves.csv").exists() and not list(out.glob("learning_curves_*"))
    spec = yaml.safe_load((out / "study.yaml").read_text())
    (out / "study.yaml").write_text(yaml.safe_dump({**spec, "probe": {"max_frames": 100_000, "budgets": []}}))
    build_report(out)
    assert (out / "report.md").read_text() == md and (out / "results.csv").read_text().splitlines()[0] == header
    assert learning_curves(collect(out)) is None


def test_wandb_offline_logs_the_curves(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from embodied_aux.study.report import log_to_wandb

    monkeypatch.setenv("WANDB_MODE", "offline")
    out = tmp_path / "s"
    _write_curve_study(out)
    res = build_report(out)
    assert log_to_wandb(out, res, "p", "g", None) is not None
    (offline,) = (out / "wandb").glob("offline-run-*")
    media = [p for p in offline.rglob("*") if p.is_file()]
    tables = [p for p in media if p.name.endswith(".table.json")]
    curves = [p for p in tables if "curves" in p.name]
    assert curves and json.loads(curves[0].read_text())["columns"][:4] == ["row", "kind", "task", "probe_frames"]
    assert len(json.loads(curves[0].read_text())["data"]) == 3 * 2 * 3
    results = next(p for p in tables if "results" in p.name)
    assert "probe_frames" in json.loads(results.read_text())["columns"]
    assert sum(p.name.endswith(".png") and "learning_curves" in str(p) for p in media) == 2
