"""`FreezeAndProbe`: when pretraining ends, freeze the best checkpoint and probe it on each task.

Wired into ``embodied-aux fit`` as ``--probe.*`` options; after Lightning's `BaseFinetuning` habits
the freezing itself lives in the probe Trainer's `FreezePretrained` callback, and this callback
keeps state (``state_dict``/``load_state_dict``: which probes finished and their results), so a
resumed pretraining run does not redo finished probes. Each probe also resumes from its own
checkpoint (`run_probe`), so an interrupted probe continues where it stopped.

What happens in ``on_fit_end`` (after Lightning's teardown of the pretraining loop):

1. Global rank 0 only runs the probes (on one device, the one rank 0 trained on); the other ranks
   wait at a barrier when a process group is still up (``barrier=True``; the process group's
   timeout must then exceed the probing time, or set ``barrier=False``).
2. The checkpoint: ``trainer.checkpoint_callback.best_model_path``, else its ``last_model_path``,
   else the module's current weights written to ``ROOT/probe-source.ckpt``.
3. For each task and seed: `run_probe` in ``CKPT_DIR/probe/TASK-seedS`` with the frame budget.
4. ``probe/{task}/acc3``, ``acc1``, ``loss`` (max over seeds), ``.../acc3_mean``, the val split's
   ``probe/{task}/val_acc3`` and per seed ``probe/{task}/seed{S}/acc3`` go to every logger of the
   pretraining Trainer (W&B included), and ``probe.json`` is written beside the checkpoint: per
   seed, max and mean over seeds, frames used and wall time.
"""
from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import torch

from embodied_aux.errors import OptionError, UserError
from embodied_aux.probe.run import DEFAULT_LR, DEFAULT_MAX_FRAMES, DEFAULT_MAX_FRAMES_PER_BATCH, run_probe
from embodied_aux.probe.tasks import PROBE_TASKS

log = logging.getLogger(__name__)

__all__ = ["FreezeAndProbe", "summarize"]

METRICS = ("acc3", "acc1", "loss")


def summarize(per_seed: dict[int, dict[str, Any]]) -> dict[str, Any]:
    """Per-seed results -> ``{"per_seed", "max", "mean", "frames", "wall_time_s"}`` (loss: min, not max)."""
    out: dict[str, Any] = {"per_seed": {str(s): r for s, r in per_seed.items()}, "max": {}, "mean": {}}
    for m in METRICS:
        vals = [float(r[m]) for r in per_seed.values() if r.get(m) is not None]
        if vals:
            out["max"][m] = min(vals) if m == "loss" else max(vals)
            out["mean"][m] = sum(vals) / len(vals)
    val = [float(r["metrics"]["val"]["acc3"]) for r in per_seed.values() if "acc3" in r.get("metrics", {}).get("val", {})]
    if val:
        out["max"]["val_acc3"] = max(val)
        out["mean"]["val_acc3"] = sum(val) / len(val)
    out["frames"] = sum(int(r.get("frames", 0)) for r in per_seed.values())
    out["wall_time_s"] = round(sum(float(r.get("wall_time_s", 0.0)) for r in per_seed.values()), 3)
    return out


class FreezeAndProbe(pl.Callback):
    """Probe the pretrained compressor + GRU on downstream tasks when ``fit`` ends.

    Args:
        tasks: downstream tasks to probe (``objectnav``, ``leave_and_return``).
        seeds: one probe per seed; the study reports the max over 3 seeds.
        max_frames: frame budget of each probe (the study: ~50M; the default fits minutes of CPU).
        lr: AdamW learning rate of the probe's new modules.
        max_frames_per_batch: cap on real frames per batch of whole episodes.
        data_root: downstream dataset (default: the fit datamodule's ``root``).
        eval_split: split reported as ``acc3``/``acc1`` (held-out houses); ``val`` is also evaluated.
        k: plan horizon of the readout.
        num_workers: loader workers of the probe.
        enabled: switch the probe off without removing the callback.
        barrier: make other ranks wait for rank 0's probes (see the module docstring).
    """

    def __init__(
        self,
        tasks: list[str] = list(PROBE_TASKS),  # noqa: B006 (copied; plain data for the CLI)
        seeds: list[int] = [0],  # noqa: B006
        max_frames: int = DEFAULT_MAX_FRAMES,
        lr: float = DEFAULT_LR,
        max_frames_per_batch: int = DEFAULT_MAX_FRAMES_PER_BATCH,
        data_root: str | None = None,
        eval_split: str = "test",
        k: int = 3,
        num_workers: int = 0,
        enabled: bool = True,
        barrier: bool = True,
    ) -> None:
        super().__init__()
        self.tasks = list(tasks)
        bad = [t for t in self.tasks if t not in PROBE_TASKS]
        if bad:
            raise OptionError(f"--probe.tasks: unknown task(s) {bad} (expected some of {list(PROBE_TASKS)})")
        self.seeds = [int(s) for s in seeds]
        if not self.seeds:
            raise OptionError("--probe.seeds must name at least one seed")
        if max_frames < 1:
            raise OptionError(f"--probe.max_frames must be >= 1, got {max_frames!r}")
        self.max_frames = int(max_frames)
        self.lr = float(lr)
        self.max_frames_per_batch = int(max_frames_per_batch)
        self.data_root = data_root
        self.eval_split = eval_split
        self.k = int(k)
        self.num_workers = int(num_workers)
        self.enabled = bool(enabled)
        self.barrier = bool(barrier)
        self.results: dict[str, dict[str, Any]] = {}  # "task/seed" -> run_probe result (the state)
        self.summary: dict[str, Any] | None = None

    # -- state, as BaseFinetuning keeps it ---------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {"results": json.loads(json.dumps(self.results))}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.results = dict(state_dict.get("results", {}))

    # -- the hooks ---------------------------------------------------------------------------
    def on_fit_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        """Check the probe tasks exist in the data before pretraining, not after hours of it."""
        if not self.enabled:
            return
        from embodied_aux.data.shards import read_dataset_info

        root = self._data_root(trainer)
        info = read_dataset_info(root)
        available = [t for t, n in info.get("counts", {}).get("train", {}).items() if t != "frames" and n]
        missing = [t for t in self.tasks if t not in available]
        if missing:
            raise UserError(f"--probe.tasks: {', '.join(missing)} not in {root} (its train split has: "
                            f"{', '.join(available) or 'nothing'}); choose others or set --probe.enabled=false")

    def on_fit_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if not self.enabled or trainer.fast_dev_run or trainer.sanity_checking:
            return
        if trainer.global_rank == 0:
            self.summary = self.probe(trainer, pl_module)
        if self.barrier and torch.distributed.is_available() and torch.distributed.is_initialized():
            torch.distributed.barrier()

    def source_checkpoint(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> Path:
        cb = trainer.checkpoint_callback
        for attr in ("best_model_path", "last_model_path"):
            path = getattr(cb, attr, "") if cb is not None else ""
            if path and Path(path).is_file():
                return Path(path).resolve()
        # No checkpoint on disk: save the final weights in the format load_pretrained_agent reads.
        # (Not trainer.save_checkpoint: it waits at a barrier that only rank 0 would reach.)
        path = Path(trainer.default_root_dir) / "probe-source.ckpt"
        path.parent.mkdir(parents=True, exist_ok=True)
        state = {k: v.detach().cpu() for k, v in pl_module.state_dict().items()}
        torch.save({"state_dict": state, "hyper_parameters": dict(pl_module.hparams)}, path)
        return path

    def _data_root(self, trainer: pl.Trainer) -> str:
        if self.data_root:
            return self.data_root
        root = getattr(trainer.datamodule, "root", None)
        if not root:
            raise UserError("--probe.data_root is not set and the fit datamodule has no root")
        return str(root)

    def probe(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> dict[str, Any]:
        """Run every (task, seed) probe, log the metrics, write ``probe.json``; returns its content."""
        start = time.perf_counter()
        ckpt = self.source_checkpoint(trainer, pl_module)
        data_root = self._data_root(trainer)
        device = trainer.strategy.root_device
        accelerator, devices = ("gpu", [device.index or 0]) if device.type == "cuda" else ("cpu", 1)
        tasks: dict[str, Any] = {}
        for task in self.tasks:
            per_seed: dict[int, dict[str, Any]] = {}
            for seed in self.seeds:
                key = f"{task}/{seed}"
                prev = self.results.get(key)
                if prev is None or prev.get("source") != str(ckpt):
                    log.info("probe: %s seed %d on %s", task, seed, ckpt)
                    res = run_probe(ckpt, data_root, task, seed, self.max_frames, self.lr, max_frames_per_batch=self.max_frames_per_batch,
                                    eval_split=self.eval_split, k=self.k, num_workers=self.num_workers,
                                    accelerator=accelerator, devices=devices, out_dir=ckpt.parent / "probe" / f"{task}-seed{seed}")
                    prev = {**res, "source": str(ckpt)}
                    self.results[key] = prev
                per_seed[seed] = prev
            tasks[task] = summarize(per_seed)
        summary = {
            "checkpoint": str(ckpt), "data_root": data_root, "eval_split": self.eval_split, "k": self.k,
            "max_frames": self.max_frames, "lr": self.lr, "seeds": self.seeds, "tasks": tasks,
            "frames": sum(t["frames"] for t in tasks.values()), "wall_time_s": round(time.perf_counter() - start, 3),
        }
        (ckpt.parent / "probe.json").write_text(json.dumps(summary, indent=1, sort_keys=True))
        self.log_summary(trainer, summary)
        return summary

    @staticmethod
    def log_summary(trainer: pl.Trainer, summary: dict[str, Any]) -> None:
        metrics: dict[str, float] = {}
        for task, t in summary["tasks"].items():
            for m, v in t["max"].items():
                metrics[f"probe/{task}/{m}"] = float(v)
            for m, v in t["mean"].items():
                metrics[f"probe/{task}/{m}_mean"] = float(v)
            for seed, r in t["per_seed"].items():
                for m in METRICS:
                    if r.get(m) is not None:
                        metrics[f"probe/{task}/seed{seed}/{m}"] = float(r[m])
            metrics[f"probe/{task}/frames"] = float(t["frames"])
        for logger in trainer.loggers:
            logger.log_metrics(metrics, step=trainer.global_step)
            logger.save()
