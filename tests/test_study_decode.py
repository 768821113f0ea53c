"""The study's decoding stage (``decode:`` section): jobs, adding it to a finished study, the report.

Runs use the fake runner (`embodied_aux.study.testing`), whose ``decode`` writes a ``decode.json``
and ``sums.npz`` in milliseconds, with figures rising with the fit run's recorded acc3.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import scipy.stats
import yaml

from embodied_aux.errors import UserError
from embodied_aux.study.cli import run_study
from embodied_aux.study.config import DecodeSpec, ObjectiveSpec, StudyConfig, validate_config
from embodied_aux.study.decode import DECODE_DIR, collect_decoding, rank_correlations
from embodied_aux.study.plan import plan_jobs
from embodied_aux.study.report import collect

FAKE = [sys.executable, "-m", "embodied_aux.study.testing"]


def _study(tmp_path: Path, decode: DecodeSpec | None = None, **over: object) -> StudyConfig:
    cfg = StudyConfig(name="dec", out=str(tmp_path / "study"), runner=FAKE, embed=False, seeds=[0],
                      objectives=[ObjectiveSpec("imitation"), ObjectiveSpec("inv_dyn"), ObjectiveSpec("fwd_dyn")],
                      baselines=["move_ahead"], decode=decode)
    cfg.data.preset = "tiny"
    cfg.wandb.mode = "disabled"
    for key, value in over.items():
        setattr(cfg, key, value)
    return cfg


def _same_job(a: object, b: object) -> bool:
    return all(getattr(a, k) == getattr(b, k) for k in ("name", "kind", "run_dir", "command", "files", "fingerprint", "after"))


def test_the_section_only_adds_decode_jobs(tmp_path: Path) -> None:
    out, data = tmp_path / "out", tmp_path / "data"
    before = plan_jobs(_study(tmp_path, seeds=[0, 1]), out, data)
    after = plan_jobs(_study(tmp_path, DecodeSpec(), seeds=[0, 1]), out, data)
    old = {j.name: j for j in before}
    assert [j.name for j in after if j.name in old] == [j.name for j in before]
    assert all(_same_job(j, old[j.name]) for j in after if j.name in old)
    added = {j.name: j for j in after if j.name not in old}
    labels = ["imitation", "inv_dyn", "fwd_dyn"]
    assert set(added) == {f"decode-{row}-s{s}" for row in [*labels, "untrained"] for s in (0, 1)}
    assert {j.kind for j in added.values()} == {"decode"}
    job = added["decode-inv_dyn-s1"]
    assert job.after == ["inv_dyn-s1"] and job.run_dir == out / "runs" / DECODE_DIR / "inv_dyn-s1"
    assert job.config["fit_run"] == str(out / "runs" / "inv_dyn-s1") and job.config["data"]["root"] == str(data)
    control = added["decode-untrained-s0"]
    assert control.after == [] and control.config["untrained"] is True and control.config["seed"] == 0 and "fit_run" not in control.config
    names = [j.name for j in after]
    assert all(names.index(d) < names.index(j.name) for j in added.values() for d in j.after)
    # what a job measures is in its fingerprint; which jobs exist is not
    fewer = {j.name: j for j in plan_jobs(_study(tmp_path, DecodeSpec(seeds=[1], untrained=False), seeds=[0, 1]), out, data)}
    assert {n for n in fewer if n not in old} == {f"decode-{row}-s1" for row in labels}
    assert fewer["decode-inv_dyn-s1"].fingerprint == job.fingerprint
    other = {j.name: j for j in plan_jobs(_study(tmp_path, DecodeSpec(test_episodes=40), seeds=[0, 1]), out, data)}
    assert other["decode-inv_dyn-s1"].fingerprint != job.fingerprint
    off = plan_jobs(_study(tmp_path, DecodeSpec(enabled=False), seeds=[0, 1]), out, data)
    assert len(off) == len(before) and all(_same_job(a, b) for a, b in zip(before, off))


@pytest.mark.parametrize("spec, needle", [
    (DecodeSpec(test_episodes=1), "decode.test_episodes"),
    (DecodeSpec(seeds=[7]), "decode.seeds"),
    (DecodeSpec(tasks=["explore"]), "decode.tasks"),
    (DecodeSpec(decoders=[]), "decode.decoders"),
])
def test_bad_decode_values_name_the_key(tmp_path: Path, spec: DecodeSpec, needle: str) -> None:
    with pytest.raises(UserError, match=needle.replace(".", r"\.")):
        validate_config(_study(tmp_path, spec))


def test_adding_the_section_to_a_finished_study_runs_only_the_decoding(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    count = tmp_path / "count.txt"
    monkeypatch.setenv("FAKE_COUNT_FILE", str(count))
    cfg = _study(tmp_path, parallel=2)
    assert run_study(cfg, log=lambda m: None) == 0
    out = Path(cfg.out)
    assert "decode" not in yaml.safe_load((out / "study.yaml").read_text())
    assert "What each belief encodes" not in (out / "report.md").read_text()
    results = {p: (p.stat().st_mtime_ns, p.read_text()) for p in (out / "runs").glob("*/*.json")}
    plain_csv = (out / "results.csv").read_text()

    count.write_text("")
    logs: list[str] = []
    assert run_study(_study(tmp_path, DecodeSpec(), parallel=2), log=logs.append) == 0
    ran = count.read_text().split()
    assert sorted(ran) == sorted(f"decode-{row}-s0" for row in ["imitation", "inv_dyn", "fwd_dyn", "untrained"])
    assert not any("different config" in m for m in logs)
    assert all(p.stat().st_mtime_ns == m and p.read_text() == t for p, (m, t) in results.items())
    assert (out / "results.csv").read_text() == plain_csv

    md = (out / "report.md").read_text()
    assert "## What each belief encodes: decoding probes" in md and (out / "decode.png").is_file()
    section = md[md.index("## What each belief encodes"):]
    assert "Spearman(decodability, acc3)" in section and "Difference to `untrained`" in section
    line = next(x for x in section.splitlines() if x.startswith("| imitation |"))
    assert line.count("[") >= 10  # every target with its interval
    # the report's rank correlation is Spearman's rho of the rows' (decodability, acc3), as scipy computes it
    res = collect(out)
    table = collect_decoding(res, out)
    assert table.rows == ["imitation", "inv_dyn", "fwd_dyn", "untrained"]
    for task in res.tasks:
        for target, rho, n in rank_correlations(res, table, task):
            xs = [table.results[(row, 0)].score(task, target, next(m for t, _, m in table.targets(task) if t == target))["value"]
                  for row in table.rows[:3]]
            ys = [res.acc3(row, task).mean for row in table.rows[:3]]
            assert n == 3
            expect = scipy.stats.spearmanr(xs, ys).statistic
            assert rho is None and (len(set(xs)) == 1 or len(set(ys)) == 1) or rho.value == pytest.approx(expect)
    # the same figures as a record beside the report, for docs generated from it
    record = json.loads((out / "decoding.json").read_text())
    assert record["schema"] == "study_decoding" and [t["task"] for t in record["tasks"]] == table.tasks()
    first = record["tasks"][0]
    entry = first["targets"][0]
    assert set(entry["rows"]) == set(table.rows) and entry["rows"]["untrained"]["minus_untrained"] is None
    assert entry["rows"]["imitation"]["figure"]["low"] <= entry["rows"]["imitation"]["figure"]["value"]
    assert entry["spearman_rows"] == 3
