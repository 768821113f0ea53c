"""The smoke study end to end on tiny simulator data (real ``fit`` + freeze-and-probe subprocesses),
and a study killed midway that resumes without redoing finished runs.

Both take minutes on 2 CPU cores, hence ``slow``. ``EMBODIED_AUX_STUDY_TEST_RUNNER`` (a JSON list)
swaps the command that runs each job, for trying the tests against a patched checkout.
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

import pytest

REPO = Path(__file__).resolve().parents[1]
SMOKE = REPO / "configs" / "study" / "smoke.yaml"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
pytestmark = pytest.mark.slow


def _study_cmd(out: Path, data: Path, *extra: str) -> list[str]:
    cmd = [sys.executable, "-m", "embodied_aux", "study", "--config", str(SMOKE), "--out", str(out), f"--data.root={data}", *extra]
    runner = os.environ.get("EMBODIED_AUX_STUDY_TEST_RUNNER")
    if runner:
        cmd.append(f"--runner={runner}")
    return cmd


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def test_smoke_study_end_to_end(tiny_data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("WANDB_MODE", "offline")  # the report run must land in the study's W&B folder
    out = tmp_path / "smoke"
    t0 = time.monotonic()
    done = subprocess.run(_study_cmd(out, tiny_data), capture_output=True, text=True, timeout=1200)
    took = time.monotonic() - t0
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-4000:]
    print(f"smoke study took {took:.0f}s")

    rows = _rows(out / "results.csv")
    by_kind: dict[str, list[dict[str, str]]] = {}
    for r in rows:
        by_kind.setdefault(r["kind"], []).append(r)
    tasks = {"objectnav", "leave_and_return"}
    objectives = {(r["label"], r["task"]) for r in by_kind["objective"]}
    assert objectives == {(lab, t) for lab in ("imitation", "simple_inv_dyn", "cpca-k4") for t in tasks}
    assert {(r["label"], r["task"]) for r in by_kind["baseline"]} == {(b, t) for b in ("move_ahead", "modal|A", "modal|T") for t in tasks}
    assert {r["task"] for r in by_kind["end_to_end"]} == tasks
    for r in rows:
        assert 0.0 <= float(r["acc3"]) <= float(r["acc1"]) <= 1.0, r
        # real probes and baselines: every row has its CI and its per-episode scores in the study folder
        assert float(r["acc3_ci_low"]) - 1e-6 <= float(r["acc3"]) <= float(r["acc3_ci_high"]) + 1e-6, r
        assert r["acc3_nontrivial"] != "" and (out / r["episodes"]).is_file(), r
    findings = (out / "report.md").read_text().split("## The reference study's findings")[1].split("\n## ")[0]
    verdicts = [ln.split("|")[2].strip() for ln in findings.splitlines() if ln.startswith("| ")][1:]  # the finding has no "|"
    assert verdicts and set(verdicts) <= {"agrees", "disagrees", "unresolved", "uninformative", "not measured"}, findings
    for r in by_kind["objective"]:
        assert r["seed"] == "0" and int(r["frames"]) >= 3000 and float(r["wall_time_s"]) > 0
        if r["loss"] in ("imitation", "simple_inv_dyn"):  # objectives with a single-step action metric
            assert 0.0 <= float(r["pretrain_action_acc"]) <= 1.0
        else:
            assert r["pretrain_action_acc"] == ""

    assert (out / "figure2.png").read_bytes().startswith(PNG_MAGIC)
    from PIL import Image

    with Image.open(out / "figure2.png") as im:
        im.verify()

    md = (out / "report.md").read_text()
    assert "![Figure 2](figure2.png)" in md
    assert "reference study (ProcTHOR, CLIP RN50; not directly comparable)" in md
    table1 = md.split("## Table 1")[1].split("## Table 2")[0]
    imit = next(ln for ln in table1.splitlines() if ln.startswith("| imitation |"))
    assert "| 0.756 |" in imit and "—" not in imit.split("|")[3]  # ours measured, reference beside it
    assert "| hindsight_traj | explore | — |" in table1  # not in the smoke study
    table2 = md.split("## Table 2")[1].split("## The reference")[0]
    assert "| explore | objectnav | inv_dyn | — | simple_inv_dyn |" in table2  # variant measured, original not
    assert "Runs without results" not in md

    offline = list((out / "wandb").glob("offline-run-*"))
    assert offline, "the summary run was not logged to W&B offline"
    assert any(p.name.endswith(".table.json") for p in offline[0].rglob("*"))
    for run in ("imitation-s0", "simple_inv_dyn-s0", "cpca-k4-s0"):
        assert json.loads((out / "runs" / run / "run.json").read_text())["status"] == "finished"
    for run in ("imitation-s0", "end_to_end-s0"):  # each job's log is a file: no progress bar in it
        assert "it/s]" not in (out / "runs" / run / "log.txt").read_text(), run


def test_killed_study_resumes_without_redoing_finished_runs(tiny_data: Path, tmp_path: Path) -> None:
    """SIGKILL the study while its second run trains; the rerun skips the first and finishes the rest."""
    out = tmp_path / "killed"
    extra = ["--baselines=[]", "--objectives=[{loss: imitation}, {loss: simple_inv_dyn}]"]
    proc = subprocess.Popen(_study_cmd(out, tiny_data, *extra), stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    first = out / "runs" / "imitation-s0" / "run.json"
    deadline = time.monotonic() + 900
    while time.monotonic() < deadline and proc.poll() is None:
        if first.exists() and json.loads(first.read_text()).get("status") == "finished":
            break
        time.sleep(0.5)
    assert first.exists(), (proc.communicate()[0] or b"").decode()[-4000:]
    second_log = out / "runs" / "simple_inv_dyn-s0" / "log.txt"
    while time.monotonic() < deadline and not second_log.exists():
        time.sleep(0.2)
    time.sleep(3)  # the second run is under way
    assert proc.poll() is None, "the study finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    assert not (out / "runs" / "simple_inv_dyn-s0" / "run.json").exists()
    mtime = first.stat().st_mtime_ns

    done = subprocess.run(_study_cmd(out, tiny_data, *extra), capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-4000:]
    assert "finished before, skipped (imitation-s0)" in done.stdout
    assert first.stat().st_mtime_ns == mtime
    log = (out / "study.log").read_text()
    assert log.count("start imitation-s0") == 1 and log.count("start simple_inv_dyn-s0") == 2
    assert json.loads((out / "runs" / "simple_inv_dyn-s0" / "run.json").read_text())["status"] == "finished"
    assert {r["label"] for r in _rows(out / "results.csv")} == {"imitation", "simple_inv_dyn"}
