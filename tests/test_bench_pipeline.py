"""`benchmarks/bench_pipeline.py` runs against the package as it is: each of its timed parts, once, on
`tiny` (a broken call into the package shows here, not the next time someone benchmarks)."""
from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("bench_pipeline")


# a run of a few batches, without validation: what the benchmark's short fits are
@pytest.mark.filterwarnings("ignore:The number of training batches:UserWarning")
@pytest.mark.filterwarnings("ignore:.*could not find the monitored key:UserWarning")
def test_every_timed_part_runs_and_reports_a_rate(bench, tiny_data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from embodied_aux.backbones.cache import ensure_feature_cache

    monkeypatch.setenv("WANDB_MODE", "disabled")
    monkeypatch.setattr(sys.modules["__main__"], "StepTimer", bench.StepTimer, raising=False)  # fit's --trainer.callbacks
    feats = ensure_feature_cache(tiny_data, "random_conv", {"channels": 8, "seed": 0}, progress=False, log=None)
    rate, cpu_rate, batches = bench.loader_rate(feats, 256, 0, batches=3)
    assert rate > 0 and cpu_rate > 0 and len(batches) == 3 and all(b.num_frames > 0 for b in batches)
    again = bench.loader_rate(feats, 256, 0, batches=3)[2]  # epoch 0 of the fit's data module: the same batches every time
    assert [b.keys for b in again] == [b.keys for b in batches]
    step, step_cpu = bench.bench_step_rate(batches, "precomputed", {"channels": 8}, warmup=1)
    assert step > 0 and step_cpu > 0
    with pytest.raises(ValueError, match="need more than warmup"):
        bench.bench_step_rate(batches, "precomputed", {"channels": 8}, warmup=3)
    # no W&B logger in this process: with it (disabled), the W&B tests that run later in the same
    # session wrote no offline run directory (seen with wandb 0.31; a plain wandb.init in disabled
    # then offline mode does not reproduce it, so the cause is in the logger's state, not found yet)
    fit, fit_cpu, ckpt, keys = bench.fit_rate(feats, tmp_path / "fit", 2, None, 8, extra=("--trainer.logger=false",))
    assert fit > 0 and not math.isnan(fit_cpu) and ckpt.is_file()
    # the bench step is timed on the fit's own batches: the loader's epoch 0 is what the fit trained on
    first = bench.loader_rate(feats, 2048, 0, batches=2 + 3)[2]  # the config's batch size
    assert keys == [list(b.keys) for b in first[3:]]
    assert bench.probe_rate(ckpt, tiny_data, tmp_path / "probe", 4000, 0, None) > 0
