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
2. The agent: `PretrainedAgent.load` of ``trainer.checkpoint_callback.best_model_path``, else of
   its ``last_model_path``, else the live module's agent (`PretrainedAgent.from_module`; nothing
   is written to disk for it).
3. For each task and seed: `run_probe` in ``CKPT_DIR/probe/TASK-seedS`` (``ROOT/probe/...`` for
   the live module) with the frame budget.
4. ``probe/{task}/acc3``, ``acc1`` (best over seeds), ``loss`` (lowest over seeds), ``.../acc3_mean``,
   the val split's ``probe/{task}/val_acc3`` and per seed ``probe/{task}/seed{S}/acc3`` go to every
   logger of the pretraining Trainer (W&B included), and ``probe.json`` (a `ProbeSummary`) is
   written beside the checkpoint.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import torch

from embodied_aux.artifacts import PLAN_CLASSES, PROBE_TASKS, PretrainedAgent, ProbeResult, ProbeSummary
from embodied_aux.errors import OptionError, UserError
from embodied_aux.probe.run import run_probe
from embodied_aux.probe.settings import ProbeSettings

log = logging.getLogger(__name__)

__all__ = ["FreezeAndProbe"]

METRICS = ("acc3", "acc1", "loss", "acc3_nontrivial", *(f"acc3_{c}" for c in PLAN_CLASSES))
SUMMARY_METRICS = (*METRICS, "val_acc3")
#: The probe's defaults, declared once in `ProbeSettings`; the callback's options are its per-run view.
_DEFAULT = ProbeSettings()


class FreezeAndProbe(pl.Callback):
    """Probe the pretrained compressor + GRU on downstream tasks when ``fit`` ends.

    Args:
        tasks: downstream tasks to probe (``objectnav``, ``leave_and_return``).
        seeds: one probe per seed; the study reports the max over 3 seeds.
        max_frames: frame budget of each probe (the study: ~50M; the default fits minutes of CPU).
        lr: AdamW learning rate of the probe's new modules.
        max_frames_per_batch: cap on real frames per batch of whole episodes.
        data_root: downstream dataset (default: the fit datamodule's ``root``).
        eval_split: split reported as ``acc3``/``acc1`` (held-out houses).
        val_split: also evaluated after training (``probe/{task}/val_acc3``); None skips that pass
            (the study does: nothing it reports reads it, and it costs as much as the test pass).
        k: plan horizon of the readout.
        num_workers: loader workers of the probe.
        enabled: switch the probe off without removing the callback.
        barrier: make other ranks wait for rank 0's probes (see the module docstring).
    """

    def __init__(
        self,
        tasks: list[str] = list(PROBE_TASKS),  # noqa: B006 (copied; plain data for the CLI)
        seeds: list[int] = [0],  # noqa: B006
        max_frames: int = _DEFAULT.max_frames,
        lr: float = _DEFAULT.lr,
        max_frames_per_batch: int = _DEFAULT.max_frames_per_batch,
        data_root: str | None = None,
        eval_split: str = _DEFAULT.eval_split,
        val_split: str | None = _DEFAULT.val_split,
        k: int = _DEFAULT.k,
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
        self.val_split = val_split
        self.k = int(k)
        self.num_workers = int(num_workers)
        self.enabled = bool(enabled)
        self.barrier = bool(barrier)
        self.results: dict[str, tuple[str, ProbeResult]] = {}  # "task/seed" -> (source, result): the state
        self.summary: ProbeSummary | None = None

    # -- state, as BaseFinetuning keeps it ---------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {"results": {key: {"source": src, "result": r.to_dict()} for key, (src, r) in self.results.items()}}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.results = {}
        for key, entry in state_dict.get("results", {}).items():
            if isinstance(entry, dict) and "result" in entry:  # state of an older version: those probes rerun
                self.results[key] = (str(entry["source"]), ProbeResult.from_dict(entry["result"], where="FreezeAndProbe state"))

    # -- the hooks ---------------------------------------------------------------------------
    def on_fit_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        """Check the probe tasks exist in the data before pretraining, not after hours of it."""
        if not self.enabled:
            return
        self.check_data(self._data_root(trainer), self.tasks)

    @staticmethod
    def check_data(root: str, tasks: list[str]) -> None:
        """The probe tasks must have train episodes in ``root`` (also checked by ``fit`` at parse time)."""
        from embodied_aux.data.shards import read_dataset_info

        bad = [t for t in tasks if t not in PROBE_TASKS]
        if bad:
            raise OptionError(f"--probe.tasks: unknown task(s) {bad} (expected some of {list(PROBE_TASKS)})")
        info = read_dataset_info(root)
        available = [t for t, n in info.get("counts", {}).get("train", {}).items() if t != "frames" and n]
        missing = [t for t in tasks if t not in available]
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

    @staticmethod
    def source(trainer: pl.Trainer, pl_module: pl.LightningModule) -> PretrainedAgent:
        """The agent to probe: the best (else last) checkpoint when one is on disk, else the live module."""
        cb = trainer.checkpoint_callback
        for attr in ("best_model_path", "last_model_path"):
            path = getattr(cb, attr, "") if cb is not None else ""
            if path and Path(path).is_file():
                return PretrainedAgent.load(Path(path).resolve())
        return PretrainedAgent.from_module(pl_module)

    def settings(self, task: str, seed: int, accelerator: str = "auto", devices: Any = 1) -> ProbeSettings:
        """The `ProbeSettings` of this callback's (task, seed) probe on the pretraining run's device."""
        return ProbeSettings(task=task, seed=seed, max_frames=self.max_frames, lr=self.lr,
                             max_frames_per_batch=self.max_frames_per_batch, eval_split=self.eval_split,
                             val_split=self.val_split, k=self.k, num_workers=self.num_workers, accelerator=accelerator,
                             devices=devices)

    def _data_root(self, trainer: pl.Trainer) -> str:
        if self.data_root:
            return self.data_root
        root = getattr(trainer.datamodule, "root", None)
        if not root:
            raise UserError("--probe.data_root is not set and the fit datamodule has no root")
        return str(root)

    def probe(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> ProbeSummary:
        """Run every (task, seed) probe, log the metrics, write ``probe.json``; returns its content."""
        start = time.perf_counter()
        pretrained = self.source(trainer, pl_module)
        source = str(pretrained.path) if pretrained.path is not None else "live module"
        where = pretrained.path.parent if pretrained.path is not None else Path(trainer.default_root_dir)
        data_root = self._data_root(trainer)
        device = trainer.strategy.root_device
        accelerator, devices = ("gpu", [device.index or 0]) if device.type == "cuda" else ("cpu", 1)
        results: list[ProbeResult] = []
        for task in self.tasks:
            for seed in self.seeds:
                key = f"{task}/{seed}"
                prev = self.results.get(key)
                if prev is None or prev[0] != source:
                    log.info("probe: %s seed %d on %s", task, seed, source)
                    res = run_probe(pretrained, data_root, self.settings(task, seed, accelerator, devices),
                                    out_dir=where / "probe" / f"{task}-seed{seed}",
                                    progress_bar=trainer.progress_bar_callback is not None)
                    prev = (source, res)
                    self.results[key] = prev
                results.append(prev[1])
        summary = ProbeSummary(results, checkpoint=None if pretrained.path is None else str(pretrained.path), data_root=data_root,
                               eval_split=self.eval_split, k=self.k, max_frames=self.max_frames, lr=self.lr, seeds=self.seeds,
                               wall_time_s=round(time.perf_counter() - start, 3))
        summary.to_json(where / "probe.json")
        self.log_summary(trainer, summary)
        return summary

    @staticmethod
    def log_summary(trainer: pl.Trainer, summary: ProbeSummary) -> None:
        """``probe/TASK/M`` (best over seeds; for the loss its minimum), ``.../M_mean``, per seed, frames."""
        metrics: dict[str, float] = {}
        for task in summary.tasks:
            for m in SUMMARY_METRICS:
                best, mean = summary.best(task, m), summary.mean(task, m)
                if best is not None and mean is not None:
                    metrics[f"probe/{task}/{m}"] = best
                    metrics[f"probe/{task}/{m}_mean"] = mean
            for r in summary.of(task):
                for m in METRICS:
                    value = r.metric(m)
                    if value is not None:
                        metrics[f"probe/{task}/seed{r.seed}/{m}"] = value
                    ci = r.interval(m) if m != "loss" else None
                    if ci is not None:  # the 95 % bootstrap CI over test episodes
                        metrics[f"probe/{task}/seed{r.seed}/{m}_ci_low"], metrics[f"probe/{task}/seed{r.seed}/{m}_ci_high"] = ci
            metrics[f"probe/{task}/frames"] = float(sum(r.frames for r in summary.of(task)))
        for logger in trainer.loggers:
            logger.log_metrics(metrics, step=trainer.global_step)
            logger.save()
