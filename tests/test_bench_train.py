"""`benchmarks/bench_train.py` runs against the package as it is: one tiny setting end to end, and a
clear error for a device this torch does not have."""
from __future__ import annotations

import pytest
import torch


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("bench_train")


def test_one_setting_prints_rates_flops_and_the_target_share(bench, capsys: pytest.CaptureFixture[str]) -> None:
    assert bench.main(["--frames", "48", "--episode-len", "12", "--channels", "8", "--inputs", "features", "--repeats", "1"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("device=cpu ")
    (row,) = [line for line in out if line.startswith("features")]
    fields = row.split()
    assert fields[1] == "8" and fields[6].endswith("x")  # C, then project / plain
    gflop, peak = float(fields[9]), float(fields[10])
    assert gflop > 0 and peak > 0
    assert fields[-1] == "-"  # C=8 has no target of its own


def test_the_flop_count_is_the_project_steps(bench) -> None:
    """48 real frames at C=8 through compressor and GRU: the counted FLOPs cover at least their
    forward and backward matmuls (1x1 convs 8->128->32 over 49 cells, GRU 1584 + 512 -> 1536)."""
    from embodied_aux.benchmarking import matmul_flops
    from embodied_aux.pretrain import PretrainModule

    batch = bench.make_batch(48, 12, channels=8)
    module = PretrainModule(loss_name="imitation", backbone="precomputed", backbone_args={"channels": 8}).train()
    flops = matmul_flops(bench.project_step(module, batch))
    n = batch.num_frames
    minimum = 3 * 2 * n * (49 * (8 * 128 + 128 * 32) + 3 * 512 * (1568 + 6 + 512)) - 2 * n * 49 * 8 * 128  # no gradient into V
    assert minimum <= flops <= 1.1 * minimum


def test_its_record_is_what_the_performance_page_renders(bench, load_benchmark, tmp_path, monkeypatch, capsys) -> None:
    """``--record PATH`` leaves the run's rows in the keys `render_docs` reads: a new run moves the table."""
    out = tmp_path / "bench_train" / "run.json"
    assert bench.main(["--frames", "48", "--episode-len", "12", "--channels", "8", "--inputs", "features", "--repeats", "1",
                       "--record", str(out)]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == f"record: {out}"
    rec = load_benchmark("records").read_record(out)
    (row,) = rec["figures"]["rows"]
    assert row["channels"] == 8 and row["project_frames_per_s"] > 0 and row["ratio"] > 0 and row["target_needs"] is None
    assert rec["machine"]["threads"] == torch.get_num_threads() and rec["output"][0].startswith("device=cpu ")
    render = load_benchmark("render_docs")
    monkeypatch.setattr(render, "ROOT", tmp_path)
    assert f"| 1 | 8 | {row['plain_frames_per_s']:,} | {row['project_frames_per_s']:,} |" in "\n".join(render.block_train_throughput())


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_a_cuda_device_without_cuda_is_a_one_line_error(bench, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        bench.main(["--device", "cuda", "--frames", "16"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "--device cuda" in err and "no CUDA device" in err


def test_a_malformed_device_is_a_one_line_error(bench, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        bench.main(["--device", "gpu0", "--frames", "16"])
    assert exc.value.code == 2 and "--device" in capsys.readouterr().err
