"""`embodied_aux.study.cost`: a study's frames, CPU-seconds and wall time per kind of job."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from embodied_aux.study.cost import STAGES_FILE, record_stage, study_cost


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
