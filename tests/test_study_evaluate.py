"""The study's closed-loop stage (``evaluate:`` section): jobs, resume, results, report, bad values.

Runs use the fake runner (`embodied_aux.study.testing`), whose ``evaluate`` writes an
``evaluate.json`` in milliseconds with success rising with the probe's recorded acc3.
"""
from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import pytest
import scipy.stats
import yaml

from embodied_aux.errors import UserError
from embodied_aux.study.cli import parse_study_args, run_study
from embodied_aux.study.config import EvaluateSpec, ObjectiveSpec, StudyConfig, validate_config
from embodied_aux.study.evaluations import EVALUATE_DIR, rank_correlations
from embodied_aux.study.plan import plan_jobs
from embodied_aux.study.report import collect
from embodied_aux.study.results import CLOSED_LOOP_COLUMNS, read_csv

FAKE = [sys.executable, "-m", "embodied_aux.study.testing"]
TASKS = ("objectnav", "leave_and_return")


def _study(tmp_path: Path, evaluate: EvaluateSpec | None = None, **over: object) -> StudyConfig:
    cfg = StudyConfig(name="cl", out=str(tmp_path / "study"), runner=FAKE, embed=False, seeds=[0, 1],
                      objectives=[ObjectiveSpec("imitation"), ObjectiveSpec("inv_dyn"), ObjectiveSpec("cpca", {"horizon": 4}),
                                  ObjectiveSpec("fwd_dyn"), ObjectiveSpec("imitation", {}, ["random_walk"])],
                      evaluate=evaluate)
    cfg.data.preset = "tiny"
    cfg.wandb.mode = "disabled"
    for key, value in over.items():
        setattr(cfg, key, value)
    return cfg


def _same_job(a: object, b: object) -> bool:
    return all(getattr(a, k) == getattr(b, k) for k in ("name", "kind", "run_dir", "command", "files", "fingerprint"))


def _csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


# ------------------------------------------------------------------------------------------------ planning


def test_the_section_only_adds_evaluate_jobs(tmp_path: Path) -> None:
    out, data = tmp_path / "out", tmp_path / "data"
    before = plan_jobs(_study(tmp_path), out, data / "features", frames_root=data)
    after = plan_jobs(_study(tmp_path, EvaluateSpec()), out, data / "features", frames_root=data)
    # every job planned without the section is planned with it exactly as before, in the same order
    old = {j.name: j for j in before}
    shared = [j for j in after if j.name in old]
    assert [j.name for j in shared] == [j.name for j in before]
    assert all(_same_job(j, old[j.name]) for j in shared)
    assert all(not j.after for j in shared)
    added = [j for j in after if j.name not in old]
    assert {j.kind for j in added} == {"evaluate"}
    labels = ["imitation", "inv_dyn", "cpca-k4", "fwd_dyn", "imitation@random_walk"]
    expect = {f"evaluate-{p}-{t}" for p in ("expert", "random", "move_ahead") for t in TASKS}
    expect |= {f"evaluate-{row}-s{s}-{t}" for row in [*labels, "end_to_end"] for s in (0, 1) for t in TASKS}
    assert {j.name for j in added} == expect and len(added) == len(expect)
    by = {j.name: j for j in after}
    ev = by["evaluate-cpca-k4-s1-leave_and_return"]
    assert ev.after == ["cpca-k4-s1"] and ev.run_dir == out / "runs" / EVALUATE_DIR / "cpca-k4-s1-leave_and_return"
    assert ev.config["source"] == str(out / "runs" / "cpca-k4-s1" / "run.json") and ev.config["probe_seed"] == 1
    assert ev.config["data"]["root"] == str(data)  # the frames, not the feature cache the runs train on
    assert ev.config["episodes"] == 200 and ev.config["task"] == "leave_and_return"
    e2e = by["evaluate-end_to_end-s0-objectnav"]
    assert e2e.after == ["end_to_end-s0"] and e2e.config["source"] == str(out / "runs" / "end_to_end-s0" / "probe.json")
    ref = by["evaluate-expert-objectnav"]
    assert ref.after == [] and ref.config["policy"] == "expert" and "source" not in ref.config
    # each evaluation comes after the run it waits for, so an interrupted study has its first seeds' numbers
    names = [j.name for j in after]
    for j in added:
        assert all(names.index(dep) < names.index(j.name) for dep in j.after)
    assert names.index("evaluate-imitation-s0-objectnav") < names.index("imitation-s1")
    # what the evaluation measures is in its fingerprint; which jobs exist is not
    other = plan_jobs(_study(tmp_path, EvaluateSpec(max_steps=50)), out, data / "features", frames_root=data)
    fp = {j.name: j.fingerprint for j in other}
    assert fp["evaluate-imitation-s0-objectnav"] != by["evaluate-imitation-s0-objectnav"].fingerprint
    fewer = plan_jobs(_study(tmp_path, EvaluateSpec(policies=["expert"], seeds=[1])), out, data / "features", frames_root=data)
    fewer_added = {j.name: j for j in fewer if j.name not in old}
    assert set(fewer_added) == {f"evaluate-expert-{t}" for t in TASKS} | {
        f"evaluate-{row}-s1-{t}" for row in [*labels, "end_to_end"] for t in TASKS}
    assert fewer_added["evaluate-imitation-s1-objectnav"].fingerprint == by["evaluate-imitation-s1-objectnav"].fingerprint


def test_with_learning_curves_the_section_adds_only_evaluations_of_the_main_probes(tmp_path: Path) -> None:
    out, data = tmp_path / "out", tmp_path / "data"
    cfg = _study(tmp_path, seeds=[0])
    cfg.probe.budgets = [1000]
    before = plan_jobs(cfg, out, data)
    cfg.evaluate = EvaluateSpec(policies=[])
    after = plan_jobs(cfg, out, data)
    old = {j.name: j for j in before}
    assert any(j.kind == "probe" for j in before)  # the budget probes are planned
    assert [j.name for j in after if j.name in old] == [j.name for j in before]
    assert all(_same_job(j, old[j.name]) for j in after if j.name in old)
    added = [j.name for j in after if j.name not in old]
    assert len(added) == 6 * 2 and not any("probe1000" in n for n in added)


@pytest.mark.parametrize("spec", [EvaluateSpec(enabled=False), EvaluateSpec(episodes=0)])
def test_a_section_that_is_off_plans_what_no_section_plans(tmp_path: Path, spec: EvaluateSpec) -> None:
    out, data = tmp_path / "out", tmp_path / "data"
    before = plan_jobs(_study(tmp_path), out, data)
    off = plan_jobs(_study(tmp_path, spec), out, data)
    assert len(off) == len(before) and all(_same_job(a, b) for a, b in zip(before, off))


def test_probe_objectives_of_fit_overrides_get_their_evaluations(tmp_path: Path) -> None:
    cfg = _study(tmp_path, EvaluateSpec(policies=[]), baselines=[], seeds=[0])
    cfg.objectives = cfg.objectives[:1]
    cfg.fit_overrides = {"probe": {"tasks": ["objectnav"]}}
    names = [j.name for j in plan_jobs(cfg, tmp_path / "o", tmp_path / "d") if j.kind == "evaluate"]
    assert names == ["evaluate-imitation-s0-objectnav"]


# ------------------------------------------------------------------------------------------------ running


def test_adding_the_section_to_a_finished_study_runs_only_the_evaluations(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    count = tmp_path / "count.txt"
    monkeypatch.setenv("FAKE_COUNT_FILE", str(count))
    cfg = _study(tmp_path, parallel=2)
    assert run_study(cfg, log=lambda m: None) == 0
    out = Path(cfg.out)
    plain_csv = (out / "results.csv").read_text()
    plain_md = (out / "report.md").read_text()
    assert not set(CLOSED_LOOP_COLUMNS) & set(plain_csv.splitlines()[0].split(","))
    assert "Closed loop" not in plain_md and "evaluate" not in yaml.safe_load((out / "study.yaml").read_text())
    results = {p: (p.stat().st_mtime_ns, p.read_text()) for p in (out / "runs").glob("*/*.json")}

    # the same study with the section: nothing reruns, nothing is stale, only the evaluations run
    count.write_text("")
    logs: list[str] = []
    cfg = _study(tmp_path, EvaluateSpec(episodes=30), parallel=2)
    assert run_study(cfg, log=logs.append) == 0
    ran = count.read_text().split()
    assert ran and all(name.startswith("evaluate-") for name in ran)
    assert len(ran) == 3 * 2 + 6 * 2 * 2  # reference policies x tasks + (5 objectives + end_to_end) x seeds x tasks
    assert not any("different config" in m for m in logs)
    assert all(p.stat().st_mtime_ns == m and p.read_text() == t for p, (m, t) in results.items())

    rows = _csv(out / "results.csv")
    assert set(CLOSED_LOOP_COLUMNS) <= set(rows[0])
    for r in rows:
        if r["kind"] == "baseline":
            assert r["success"] == ""
            continue
        assert 0.0 <= float(r["success_ci_low"]) <= float(r["success"]) <= float(r["success_ci_high"]) <= 1.0
        assert 0.0 <= float(r["spl"]) <= float(r["success"])  # SPL <= success, episode by episode
        ev = json.loads((out / "runs" / EVALUATE_DIR / f"{r['label']}-s{r['seed']}-{r['task']}" / "evaluate.json").read_text())
        assert float(r["success"]) == pytest.approx(ev["summary"]["success"]["mean"], abs=1e-5) and len(ev["episodes"]) == 30
    # without the section, the same rows and values as before it was added (only the new columns differ)
    back = read_csv(out / "results.csv")
    assert [(r.label, r.seed, r.task, r.acc3) for r in back] == [(r.label, r.seed, r.task, r.acc3) for r in read_csv_text(plain_csv, tmp_path)]

    md = (out / "report.md").read_text()
    assert "## Closed loop: success and SPL beside acc3" in md and "Spearman(acc3, success)" in md
    section = md[md.index("## Closed loop"):].splitlines()
    line = next(x for x in section if x.startswith("| imitation | objective |"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert len(cells) == 2 + 4 * 2 and cells[5] == cells[9] == "2"  # acc3, success, SPL, seeds per task
    assert all("[" in cells[i] for i in (3, 4, 7, 8))  # success and SPL with their CIs (the fake saves no acc3 episodes)
    assert float(cells[2]) == pytest.approx(sum(r.acc3 for r in read_csv(out / "results.csv")
                                                if r.label == "imitation" and r.task == "objectnav") / 2, abs=1e-3)
    expert = next(x for x in section if x.startswith("| expert | reference policy |"))
    assert "1.000 [1.000, 1.000]" in expert
    # the report's rank correlation is Spearman's rho of the rows' (mean acc3, mean success), as scipy computes it
    res = _collected(out)
    for task in TASKS:
        per = {}
        for r in back:
            if r.task == task and r.kind != "baseline":
                per.setdefault(r.label, []).append((r.acc3, r.success))
        xs = [sum(a for a, _ in v) / len(v) for v in per.values()]
        ys = [sum(s for _, s in v) / len(v) for v in per.values()]
        rho, n = rank_correlations(res)[task]
        assert n == 6 and rho is not None
        assert rho.value == pytest.approx(scipy.stats.spearmanr(xs, ys).statistic)
        assert rho.value > 0.5 and rho.low <= rho.value <= rho.high  # the fake's success rises with acc3


def read_csv_text(text: str, tmp_path: Path) -> list:
    path = tmp_path / "plain.csv"
    path.write_text(text)
    return read_csv(path)


def _collected(out: Path):  # type: ignore[no-untyped-def]
    from embodied_aux.study.evaluations import collect_evaluations

    res = collect(out)
    collect_evaluations(res, out)
    return res


def test_an_evaluation_waits_for_its_run_and_is_not_started_when_the_run_failed(tmp_path: Path,
                                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    count = tmp_path / "count.txt"
    monkeypatch.setenv("FAKE_COUNT_FILE", str(count))
    monkeypatch.setenv("FAKE_FAIL", "inv_dyn-s0,evaluate-random-objectnav")
    cfg = _study(tmp_path, EvaluateSpec(episodes=10, policies=["random"]), seeds=[0], baselines=[], parallel=2)
    cfg.objectives = cfg.objectives[:2]
    logs: list[str] = []
    assert run_study(cfg, log=logs.append) == 1
    ran = count.read_text().split()
    assert "inv_dyn-s0" in ran and not any(n.startswith("evaluate-inv_dyn") for n in ran)
    assert ran.index("imitation-s0") < ran.index("evaluate-imitation-s0-objectnav")
    assert any("evaluate-inv_dyn-s0-objectnav" in m and "inv_dyn-s0" in m for m in logs)
    out = Path(cfg.out)
    md = (out / "report.md").read_text()
    assert "| inv_dyn-s0 | failed |" in md and "| evaluate-random-objectnav | failed |" in md  # runs without results
    rows = {(r.label, r.task): r for r in read_csv(out / "results.csv")}
    assert rows[("imitation", "objectnav")].success is not None
    # two rows only: no ranking worth a number
    assert "undefined (under 3 rows)" in md

    # fixed: the rerun runs the failed run, then its evaluations, and the failed evaluation
    count.write_text("")
    monkeypatch.setenv("FAKE_FAIL", "")
    assert run_study(cfg, log=lambda m: None) == 0
    assert sorted(count.read_text().split()) == sorted(["inv_dyn-s0", "evaluate-inv_dyn-s0-objectnav",
                                                         "evaluate-inv_dyn-s0-leave_and_return", "evaluate-random-objectnav"])


# ------------------------------------------------------------------------------------------------ config


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("evaluate: {episodes: -1}", "evaluate.episodes"),
        ("evaluate: {max_steps: 0}", "evaluate.max_steps"),
        ("evaluate: {split: dev}", "evaluate.split"),
        ("evaluate: {mode: greedy}", "evaluate.mode"),
        ("evaluate: {seeds: [7]}", "evaluate.seeds"),
        ("evaluate: {seeds: []}", "evaluate.seeds"),
        ("evaluate: {policies: [oracle]}", "evaluate.policies"),
        ("evaluate: {policies: [expert, expert]}", "evaluate.policies"),
        ("evaluate: {bogus: 1}", "bogus"),
        ("evaluate: {enabled: false, max_steps: 0}", "evaluate.max_steps"),  # checked while off, too
    ],
)
def test_bad_evaluate_values_are_one_line_errors_naming_the_option(tmp_path: Path, text: str, needle: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text("objectives: [{loss: imitation}]\nseeds: [0, 1]\n" + text + "\n")
    with pytest.raises(UserError) as info:
        cfg, _ = parse_study_args(["--config", str(path)])
        validate_config(cfg, {"imitation"})
    msg = str(info.value)
    assert needle in msg and "\n" not in msg


def test_evaluate_section_parses_from_yaml(tmp_path: Path) -> None:
    path = tmp_path / "ok.yaml"
    path.write_text("objectives: [{loss: imitation}]\nseeds: [0, 1]\nevaluate: {episodes: 50, mode: plan, seeds: [1]}\n")
    cfg, _ = parse_study_args(["--config", str(path)])
    validate_config(cfg, {"imitation"})
    spec = cfg.evaluation()
    assert spec is not None and spec.episodes == 50 and spec.mode == "plan" and spec.seeds == [1]
    assert spec.policies == ["expert", "random", "move_ahead"] and spec.max_steps == 200 and spec.split == "test"
    cfg, _ = parse_study_args(["--config", str(path), "--evaluate.enabled=false"])
    assert cfg.evaluation() is None


# ------------------------------------------------------------------------------------------------ the job


def test_the_job_finds_the_probe_a_run_recorded(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from embodied_aux.artifacts import ProbeResult, ProbeSummary
    from embodied_aux.cli import main as cli_main
    from embodied_aux.probe.recorded import probe_checkpoint

    def main(argv: list[str]) -> int:
        with pytest.raises(SystemExit) as exc:
            cli_main(argv)
        return int(exc.value.code or 0)

    summary = ProbeSummary([ProbeResult("objectnav", 0, acc3=0.5, acc1=0.7, checkpoint="/r/probe/objectnav-seed0/checkpoints/last.ckpt"),
                            ProbeResult("leave_and_return", 0, acc3=0.4, acc1=0.6)])
    run_json = tmp_path / "run.json"
    run_json.write_text(json.dumps({"status": "finished", "probe": summary.to_dict()}))
    probe_json = summary.to_json(tmp_path / "probe.json")
    for source in (run_json, probe_json):
        assert probe_checkpoint(source, "objectnav", 0) == "/r/probe/objectnav-seed0/checkpoints/last.ckpt"
    with pytest.raises(UserError, match="--source: .* has no objectnav probe of seed 3 .*objectnav/0"):
        probe_checkpoint(run_json, "objectnav", 3)
    with pytest.raises(UserError, match="records no checkpoint"):
        probe_checkpoint(run_json, "leave_and_return", 0)
    with pytest.raises(UserError, match="does not exist"):
        probe_checkpoint(tmp_path / "nope.json", "objectnav", 0)
    (tmp_path / "unprobed.json").write_text(json.dumps({"status": "finished", "probe": None}))
    with pytest.raises(UserError, match="records no probe results"):
        probe_checkpoint(tmp_path / "unprobed.json", "objectnav", 0)
    # a probe needs its checkpoint or source, a reference policy must not have one, --source one task, an
    # unknown policy is no policy: each a one-line error, exit 2, before torch is imported
    capsys.readouterr()
    assert main(["evaluate", "--data.root=/d", "--task=objectnav", f"--out={tmp_path}"]) == 2
    assert main(["evaluate", "--data.root=/d", "--task=objectnav", "--policy=expert", f"--source={run_json}", f"--out={tmp_path}"]) == 2
    assert main(["evaluate", "--data.root=/d", f"--source={run_json}", f"--out={tmp_path}"]) == 2
    assert main(["evaluate", "--data.root=/d", "--task=objectnav", "--policy=oracle", f"--out={tmp_path}"]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 4 and all(line.startswith("embodied-aux evaluate: error: ") for line in err), err
    assert [line.split(": ")[2] for line in err] == ["--ckpt_path", "--source", "--tasks", "--policy"], err
