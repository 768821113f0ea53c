"""`benchmarks/bench_recurrence.py` runs against the package as it is, at a tiny hidden size."""
from __future__ import annotations

import re

import pytest
import torch

ONEDNN = torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_reorder_linear_weight")


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("bench_recurrence")


@pytest.mark.skipif(not ONEDNN, reason="this torch has no oneDNN linear")
def test_every_comparison_prints_both_times_and_the_ratio(bench, load_benchmark, tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    assert bench.main(["--repeats", "1", "--hidden", "16", "--record", str(tmp_path / "r.json")]) == 0
    figures = load_benchmark("records").read_record(tmp_path / "r.json")["figures"]  # the keys docs/performance.md renders
    assert [m["rows"] for m in figures["matmul"]] == list(bench.ROWS) and all(m["addmm_us"] > 0 for m in figures["matmul"])
    assert [a.keys() >= {"what", "default_ms", "fused_ms", "round_median"} for a in figures["adamw"]] == [True, True]
    out = capsys.readouterr().out
    ratio = r"faster by \d+\.\d\dx \(\d+\.\d\d-\d+\.\d\dx\)"
    rows = re.findall(rf"^\s+(\d+) rows\s+addmm\s+[\d.]+ us\s+reordered\s+[\d.]+ us\s+reordered {ratio}$", out, re.M)
    assert rows == [str(r) for r in bench.ROWS]
    recurrences = re.findall(rf"^\s+(.+?)\s+addmm\s+[\d.]+ ms\s+reordered\s+[\d.]+ ms\s+reordered {ratio}$", out, re.M)
    assert recurrences == list(bench.BATCHES)
    optimizer = re.findall(rf"^\s+(.+?)\s+default\s+[\d.]+ ms\s+fused\s+[\d.]+ ms\s+fused {ratio}$", out, re.M)
    assert len(optimizer) == 2


def test_bad_options_are_a_one_line_error(bench, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        bench.main(["--repeats", "0"])
    assert exc.value.code == 2 and "--repeats" in capsys.readouterr().err
