"""`embodied_aux.study.cost` and `embodied_aux.study.bench`: a study's frames, CPU-seconds, wall time and
utilization per kind of job."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from embodied_aux.study.bench import BENCH_FILE, BenchRate, StepSetting, StudyBench, measure, pretrain_setting, probe_setting
from embodied_aux.study.cost import COST_HEADER, STAGES_FILE, record_stage, study_cost

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _study import FAKE  # noqa: E402


def _job(out: Path, name: str, kind: str, cpu: float, wall: float, status: str = "finished", **files: dict) -> None:
    run = out / "runs" / name
    run.mkdir(parents=True)
    (run / "job.json").write_text(json.dumps({"name": name, "kind": kind, "status": status, "cpu_s": cpu, "wall_time_s": wall}))
    for fname, data in files.items():
        (run / f"{fname}.json").write_text(json.dumps(data))


def test_cost_adds_up_frames_cpu_and_wall_per_kind(tmp_path: Path) -> None:
    probe = {"results": [{"task": "objectnav", "frames": 1000, "wall_time_s": 10.0},
                         {"task": "leave_and_return", "frames": 500, "wall_time_s": 5.0}]}
    _job(tmp_path, "imitation-s0", "fit", 100.0, 60.0, run={"frames": 4000, "wall_time_s": 45.0, "probe": probe})
    _job(tmp_path, "imitation-s1", "fit", 50.0, 30.0, status="failed", run={"frames": 99})  # not counted
    _job(tmp_path, "end_to_end-s0", "end_to_end", 40.0, 20.0, probe=probe)
    _job(tmp_path, "baselines", "baselines", 5.0, 5.0)
    (tmp_path / STAGES_FILE).write_text(json.dumps({"data": {"wall_s": 30.0, "cpu_s": 55.0}}))
    cost = study_cost(tmp_path)
    kinds = {k.kind: k for k in cost.kinds}
    assert [k.kind for k in cost.kinds] == ["data", "fit", "end_to_end", "baselines"]
    fit = kinds["fit"]
    assert (fit.jobs, fit.frames, fit.cpu_s, fit.wall_s) == (1, 5500, 100.0, 60.0)  # pretraining + its probes' frames
    assert fit.frames_per_cpu_s == pytest.approx(55.0) and fit.overhead_share == pytest.approx(0.25)  # 15 of 60 s outside
    e2e = kinds["end_to_end"]
    assert (e2e.frames, e2e.training_s) == (1500, 15.0) and e2e.overhead_share == pytest.approx(0.25)
    assert kinds["baselines"].overhead_share is None and kinds["baselines"].frames_per_cpu_s is None
    assert cost.total.cpu_s == 200.0 and cost.total.frames == 7000
    # fixed: all of data and baselines, a quarter of each training job's CPU time
    assert cost.fixed_cpu_s == pytest.approx(55 + 5 + 0.25 * 100 + 0.25 * 40)
    assert cost.fixed_share == pytest.approx(cost.fixed_cpu_s / 200.0)
    table = cost.table()
    assert table[-1][0] == "all" and table[1][2] == "5,500"


def test_record_stage_adds_each_finished_block_and_skips_an_interrupted_one(tmp_path: Path) -> None:
    with record_stage(tmp_path, "embed"):
        sum(i * i for i in range(200_000))
    first = json.loads((tmp_path / STAGES_FILE).read_text())["embed"]
    assert first["wall_s"] > 0 and first["cpu_s"] > 0
    with pytest.raises(KeyboardInterrupt):
        with record_stage(tmp_path, "embed"):
            raise KeyboardInterrupt
    assert json.loads((tmp_path / STAGES_FILE).read_text())["embed"] == first
    with record_stage(tmp_path, "embed"):
        pass
    assert json.loads((tmp_path / STAGES_FILE).read_text())["embed"]["wall_s"] >= first["wall_s"]


# ------------------------------------------------------------------------------------------- utilization


def _bench(out: Path, rates: dict, threads: int = 2) -> None:
    """bench.json with the bench step at ``rates[setting] = frames per CPU-second`` (1,000 frames timed)."""
    bench = StudyBench(threads)
    for s, fps in rates.items():
        bench.rates[s.key] = BenchRate(s, 1000, 5, 1000 / fps, 500 / fps)
    bench.to_json(out / BENCH_FILE)


_RUN_YAML = {"loss": "imitation", "loss_args": {}, "model": {"backbone": "random_conv", "lr": 3e-4},
             "data": {"tasks": ["explore"], "max_frames_per_batch": 2048},
             "probe": {"tasks": ["objectnav", "leave_and_return"], "max_frames_per_batch": 512}}
_PRETRAIN = StepSetting("pretrain", ("explore",), 2048, "imitation")
_ON, _LAR = probe_setting("objectnav", 512, False), probe_setting("leave_and_return", 512, False)
_E2E_ON, _E2E_LAR = probe_setting("objectnav", 512, True), probe_setting("leave_and_return", 512, True)


def _training_jobs(out: Path) -> None:
    """A fit (4,000 pretraining frames, probes of 1,000 and 500) at 100 CPU-s, an end-to-end job
    (1,000 + 1,000 frames) at 40 CPU-s, a budget probe (2,000 ObjectNav frames) at 50 CPU-s."""
    probe = {"results": [{"task": "objectnav", "frames": 1000, "wall_time_s": 10.0, "max_frames_per_batch": 512},
                         {"task": "leave_and_return", "frames": 500, "wall_time_s": 5.0, "max_frames_per_batch": 512}]}
    _job(out, "imitation-s0", "fit", 100.0, 60.0, run={"frames": 4000, "wall_time_s": 45.0, "probe": probe})
    (out / "runs" / "imitation-s0" / "run.yaml").write_text(yaml.safe_dump(_RUN_YAML))
    e2e = {"results": [{"task": t, "frames": 1000, "wall_time_s": 10.0, "max_frames_per_batch": 512, "end_to_end": True}
                       for t in ("objectnav", "leave_and_return")]}
    _job(out, "end_to_end-s0", "end_to_end", 40.0, 20.0, probe=e2e)
    curve = {"results": [{"task": "objectnav", "frames": 2000, "wall_time_s": 20.0, "max_frames_per_batch": 512, "end_to_end": False}]}
    _job(out, "imitation-s0-probe2000", "probe", 50.0, 30.0, probe=curve)
    (out / STAGES_FILE).write_text(json.dumps({"data": {"wall_s": 30.0, "cpu_s": 10.0}}))


def test_utilization_is_the_bench_steps_cpu_seconds_for_the_frames_over_the_jobs(tmp_path: Path) -> None:
    _training_jobs(tmp_path)
    _bench(tmp_path, {_PRETRAIN: 100.0, _ON: 50.0, _LAR: 25.0, _E2E_ON: 50.0, _E2E_LAR: 20.0})
    cost = study_cost(tmp_path)
    kinds = {k.kind: k for k in cost.kinds}
    # fit: 4,000 / 100 + 1,000 / 50 + 500 / 25 = 80 bench CPU-s of 100 spent
    assert kinds["fit"].bench_cpu_s == pytest.approx(80.0) and kinds["fit"].utilization == pytest.approx(0.8)
    assert kinds["fit"].bench_frames_per_cpu_s == pytest.approx(5500 / 80)
    assert kinds["end_to_end"].utilization == pytest.approx((20.0 + 50.0) / 40.0)  # above 1: the jobs beat the bench
    assert kinds["probe"].utilization == pytest.approx(40.0 / 50.0)
    assert kinds["data"].utilization is None
    # the whole study: every bench CPU-second over every CPU-second spent, the data stage's included
    assert cost.total.utilization == pytest.approx((80 + 70 + 40) / (100 + 40 + 50 + 10))
    row = dict(zip(COST_HEADER, cost.table()[1]))
    assert row["kind"] == "fit" and row["utilization"] == "80%" and row["bench frames per CPU-s"] == "69"
    lines = cost.summary_lines()
    assert "utilization of the fit jobs 80% (target >= 70%: met)" in lines
    assert any(line.startswith("utilization of the probe jobs 80%") for line in lines)
    d = cost.to_dict()
    assert d["benched"] and d["kinds"][1]["utilization"] == pytest.approx(0.8) and d["total"]["utilization"] == cost.total.utilization


def test_a_setting_without_a_bench_figure_leaves_its_kind_unmeasured_and_is_named(tmp_path: Path) -> None:
    _training_jobs(tmp_path)
    _bench(tmp_path, {_PRETRAIN: 100.0, _ON: 50.0, _LAR: 25.0, _E2E_ON: 50.0})  # no end-to-end LeaveAndReturn
    cost = study_cost(tmp_path)
    kinds = {k.kind: k for k in cost.kinds}
    assert kinds["fit"].utilization == pytest.approx(0.8)
    assert kinds["end_to_end"].utilization is None and kinds["end_to_end"].unbenched == 1000
    assert cost.total.utilization is None
    assert cost.missing == ["probe leave_and_return (end-to-end), 512-frame batches"]
    assert dict(zip(COST_HEADER, cost.table()[2]))["utilization"] == "not measured"
    assert any("1 setting(s) bench.json lacks: probe leave_and_return (end-to-end)" in line for line in cost.summary_lines())


def test_without_bench_json_utilization_is_not_measured_and_the_report_says_why(tmp_path: Path) -> None:
    from embodied_aux.study.report import _cost_section

    _training_jobs(tmp_path)
    cost = study_cost(tmp_path)
    assert not cost.benched and all(k.utilization is None for k in cost.kinds) and cost.total.utilization is None
    text = "\n".join(_cost_section(tmp_path))
    assert "| utilization |" in text and "not measured" in text and "no bench.json" in text
    assert json.loads((tmp_path / "cost.json").read_text())["benched"] is False


def test_a_bench_of_another_thread_count_or_schema_is_not_read(tmp_path: Path) -> None:
    _bench(tmp_path, {_PRETRAIN: 100.0}, threads=1)
    assert StudyBench.read(tmp_path / BENCH_FILE).threads == 1
    data = json.loads((tmp_path / BENCH_FILE).read_text())
    (tmp_path / BENCH_FILE).write_text(json.dumps(data | {"schema_version": 99}))
    assert StudyBench.read(tmp_path / BENCH_FILE) is None


def test_fake_study_benches_every_setting_its_jobs_train_once(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The plan's settings and the finished jobs' parts meet: every part of every training job finds its bench figure."""
    from embodied_aux.study.cli import run_study
    from embodied_aux.study.config import ObjectiveSpec, StudyConfig

    monkeypatch.delenv("FAKE_FAIL", raising=False)
    cfg = StudyConfig(name="fake", out=str(tmp_path / "study"), runner=FAKE, embed=False, seeds=[0],
                      objectives=[ObjectiveSpec("imitation"), ObjectiveSpec("cpca", {"horizon": 4}, ["objectnav"])])
    cfg.data.preset, cfg.wandb.mode, cfg.probe.budgets = "tiny", "disabled", [1000]
    logs: list[str] = []
    assert run_study(cfg, log=logs.append) == 0
    out = Path(cfg.out)
    bench = StudyBench.read(out / BENCH_FILE)
    assert bench is not None
    kinds = sorted(r.setting.kind for r in bench.rates.values())
    assert kinds == ["end_to_end"] * 2 + ["pretrain"] * 2 + ["probe"] * 2  # probes at 1,000 frames share the main ones'
    cost = study_cost(out)
    assert {k.kind for k in cost.kinds} >= {"bench", "fit", "end_to_end", "probe"} and not cost.missing
    trained = [k for k in cost.kinds if k.kind in ("fit", "end_to_end", "probe")]
    assert all(k.unbenched == 0 for k in trained)  # every part of every job found its bench figure
    assert cost.kind("fit").utilization is not None  # (the fake's probes report 0 frames: no utilization to have)
    # the per-kind table goes to the study log; the console gets the verdicts and where the table is
    assert any("cost: kind=fit" in m and "utilization=" in m for m in (out / "study.log").read_text().splitlines())
    assert not any("cost: kind=" in m for m in logs) and any("cost: per job kind in" in m for m in logs)
    logs.clear()
    assert run_study(cfg, log=logs.append) == 0  # resumed: nothing new to bench
    assert any("bench: reusing" in m for m in logs) and StudyBench.read(out / BENCH_FILE).rates.keys() == bench.rates.keys()


def test_measure_times_the_real_steps_on_the_data(tiny_data: Path) -> None:
    settings = [StepSetting("pretrain", ("explore",), 256, "imitation"), probe_setting("objectnav", 128, False),
                probe_setting("leave_and_return", 128, True)]
    bench = measure(settings, str(tiny_data), "random_conv", {"channels": 8, "seed": 0}, {"hidden_size": 32},
                    min_frames={settings[0].key: 300}, warmup=1, min_steps=1, max_steps=3)
    assert set(bench.rates) == {s.key for s in settings}
    first = bench.rates[settings[0].key]
    assert first.frames >= 300 or first.steps == 3
    assert all(r.frames > 0 and r.cpu_s > 0 and r.frames_per_cpu_s > 0 for r in bench.rates.values())
    assert all(r.steps == 1 for r in list(bench.rates.values())[1:])


def test_bench_command_rejects_bad_settings_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The bench stage is its own module's command (no user-facing twin), with the subcommands' one-line errors."""
    from embodied_aux.study.bench import bench_command, main
    from embodied_aux.study.config import ObjectiveSpec, StudyConfig

    cfg = StudyConfig(objectives=[ObjectiveSpec("imitation")])
    assert bench_command(cfg) == [sys.executable, "-m", "embodied_aux.study.bench"]
    cfg.runner = FAKE
    assert bench_command(cfg) == [*FAKE, "bench"]  # the fake's subcommand
    bad = json.dumps([{"kind": "finetune", "tasks": ["explore"], "max_frames_per_batch": 8}])
    proc = subprocess.run([sys.executable, "-m", "embodied_aux.study.bench", f"--data.root={tmp_path}", f"--settings={bad}",
                           f"--out={tmp_path / 'b.json'}"], capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0 and "unknown kind 'finetune'" in proc.stderr
    assert proc.stderr.startswith("python -m embodied_aux.study.bench: error: --settings: "), proc.stderr
    capsys.readouterr()
    assert main([f"--data.root={tmp_path}", "--settings=[]", "--min_steps=0", f"--out={tmp_path / 'b.json'}"]) == 2
    assert main([f"--data.root={tmp_path}", "--settings=[]", "--min_step=1", f"--out={tmp_path / 'b.json'}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "--min_steps" in err[0] and "unknown option(s) --min_step=1" in err[1], err


def test_bench_study_prints_the_cost_and_its_utilization_last(tmp_path: Path, load_benchmark, capsys: pytest.CaptureFixture[str]) -> None:
    bench_study = load_benchmark("bench_study")
    out = tmp_path / "s"
    code = bench_study.main([f"--out={out}", f"--runner={json.dumps(FAKE)}", "--embed=false", "--wandb.mode=disabled",
                             "--objectives=[{loss: imitation}]", "--baselines=[end_to_end]"])
    printed = capsys.readouterr().out.strip().splitlines()
    util = study_cost(out).total.utilization
    assert code == 0 and util is not None
    assert printed[-1] == f"utilization={util:.2f}"
    assert any(line.startswith("fit  1  ") for line in printed) and any("utilization of the fit jobs" in line for line in printed)


def test_study_probes_skip_the_val_pass_without_making_finished_fits_stale(tmp_path: Path) -> None:
    """The fit jobs' probes run no val pass; a fit an older commit finished (its run.yaml without
    ``probe.val_split``) keeps its fingerprint, so a resumed study does not call it stale."""
    from embodied_aux.study.config import ObjectiveSpec, StudyConfig
    from embodied_aux.study.kinds import FIT
    from embodied_aux.study.plan import fit_config

    cfg = StudyConfig(objectives=[ObjectiveSpec("imitation")], seeds=[0])
    run = fit_config(cfg, 0, 0, tmp_path / "run", tmp_path / "data")
    assert run["probe"]["val_split"] is None
    older = json.loads(json.dumps(run))
    del older["probe"]["val_split"]
    assert FIT.fingerprint(run) == FIT.fingerprint(older)


def test_a_setting_reads_back_to_the_same_key_whether_its_arguments_come_as_json_or_decoded() -> None:
    s = pretrain_setting({"loss": "cpca", "loss_args": {"horizon": 4}, "data": {"tasks": ["objectnav"]}})
    d = s.to_dict()
    assert StepSetting.from_dict(d).key == s.key
    assert StepSetting.from_dict(d | {"loss_args": {"horizon": 4}}).key == s.key  # as jsonargparse hands it over
