"""The datamodule under a real Trainer: single process, and 2-process DDP (gloo) with odd shard counts."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _synthetic import write_dataset  # noqa: E402

TOY = '''
from __future__ import annotations
import json, os, sys
import torch
import lightning.pytorch as pl
from embodied_aux.data.datamodule import TrajectoryDataModule

class Toy(pl.LightningModule):
    """Counts the batches each rank sees; a gradient all-reduce per step would hang on unequal counts."""
    def __init__(self):
        super().__init__()
        self.w = torch.nn.Parameter(torch.ones(()))
        self.counts = {"train": [], "val": []}
        self.val_keys = []
    def _loss(self, batch):
        return (self.w * batch.frames.float().mean() / 255).pow(2)
    def training_step(self, batch, i):
        assert batch.frames.device == self.device
        self.counts["train"][-1] += 1
        return self._loss(batch)
    def on_train_epoch_start(self):
        self.counts["train"].append(0)
    def on_validation_epoch_start(self):
        self.counts["val"].append(0)
    def validation_step(self, batch, i):
        self.counts["val"][-1] += 1
        self.val_keys += batch.keys
        # a collective per val step: unequal val batch counts across ranks would hang here
        t = torch.ones(()); torch.distributed.all_reduce(t) if torch.distributed.is_initialized() else None
        self.log("val/loss", self._loss(batch), batch_size=batch.batch_size, sync_dist=True)
    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.1)

def main(root, out, devices):
    from datetime import timedelta
    from lightning.pytorch.strategies import DDPStrategy
    dm = TrajectoryDataModule(root, num_workers=2, max_frames_per_batch=40, shuffle_buffer=4)
    model = Toy()
    strategy = DDPStrategy(timeout=timedelta(seconds=60)) if devices > 1 else "auto"
    trainer = pl.Trainer(accelerator="cpu", devices=devices, strategy=strategy, max_epochs=2, logger=False,
                         enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                         num_sanity_val_steps=0)
    trainer.fit(model, datamodule=dm)
    with open(os.path.join(out, f"rank{trainer.global_rank}.json"), "w") as f:
        json.dump({"counts": model.counts, "val_keys": model.val_keys, "world": trainer.world_size,
                   "state": dm.state_dict()}, f)

if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]))
'''


def run_toy(tmp_path: Path, root: Path, devices: int) -> list[dict]:
    script = tmp_path / "toy_fit.py"
    script.write_text(TOY)
    out = tmp_path / "out"
    out.mkdir()
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "OMP_NUM_THREADS": "1"}
    env.pop("RANK", None)
    env.pop("WORLD_SIZE", None)
    proc = subprocess.run([sys.executable, str(script), str(root), str(out), str(devices)], env=env,
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return [json.loads((out / f"rank{r}.json").read_text()) for r in range(devices)]


def test_fit_single_process(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "d", shards={"train": 2, "val": 1}, episodes_per_shard=4)
    (rank0,) = run_toy(tmp_path, root, 1)
    assert len(rank0["counts"]["train"]) == 2 and min(rank0["counts"]["train"]) >= 1
    assert rank0["state"] == {"train_epochs": 2}


@pytest.mark.slow
def test_ddp_two_ranks_odd_shards_equal_batches(tmp_path: Path) -> None:
    # 3 train shards and 3 val shards for 2 ranks x 2 workers: the case that hangs a naive split
    root = write_dataset(tmp_path / "d", shards={"train": 3, "val": 3}, episodes_per_shard=5)
    ranks = run_toy(tmp_path, root, 2)
    assert ranks[0]["world"] == 2
    assert ranks[0]["counts"]["train"] == ranks[1]["counts"]["train"]
    assert ranks[0]["counts"]["val"] == ranks[1]["counts"]["val"]
    val = ranks[0]["val_keys"] + ranks[1]["val_keys"]  # two val epochs
    assert len(val) == 2 * len(set(val)), "every val episode exactly once per epoch across ranks"
