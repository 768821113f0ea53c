"""`benchmarks/bench_memory.py` runs against the package as it is: one step per configuration, each
in its own process (a broken call into the package shows here, not the next time someone benchmarks)."""
from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("bench_memory")


def test_each_configuration_runs_in_its_own_process_and_reports_a_step(bench, load_benchmark, tmp_path,
                                                                      capsys: pytest.CaptureFixture[str]) -> None:
    assert bench.main(["--losses", "imitation", "--frames", "128", "--steps", "1", "--rounds", "1", "--channels", "8",
                       "--record", str(tmp_path / "r.json")]) == 0
    recorded = load_benchmark("records").read_record(tmp_path / "r.json")["figures"]["rows"]
    assert [(r["loss"], r["mode"]) for r in recorded] == [("imitation", m) for m in ("huge", "huge+heap<32M", "huge+heap")]
    rows = [line.split() for line in capsys.readouterr().out.splitlines() if line.startswith("imitation")]
    assert [r[1] for r in rows] == ["huge", "huge+heap<32M", "huge+heap"]
    for row in rows:
        frames_per_s, wall_ms, user_ms, sys_ms, faults, peak_mb = (float(x.replace(",", "")) for x in row[2:])
        assert frames_per_s > 0 and wall_ms > 0 and user_ms >= 0 and sys_ms >= 0 and faults >= 0 and peak_mb > 50


def test_a_failing_child_is_a_one_line_error_naming_the_run(bench) -> None:
    with pytest.raises(SystemExit, match="the huge run of no_such_objective failed"):
        bench.run_child("huge", "no_such_objective", 8, 64, 1)
