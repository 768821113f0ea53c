"""`run_probe`: one probe (task, seed) from a checkpoint to metrics, resumable from its own checkpoint.

A probe run lives in its own folder ``out_dir``:

- ``probe-config.json``: the settings (a rerun with different settings is refused, not mixed);
- ``checkpoints/last.ckpt``: the probe Trainer's checkpoint, saved every ``save_every_n_steps``
  and, once training stops, with the final weights (the ones ``result.json`` reports: Lightning's
  ``ModelCheckpoint`` rewrites ``last.ckpt`` at the end only when it already saved at that step,
  so without the explicit final save a run stopping at step 206 left step 200's weights); a rerun
  resumes from it (Lightning ``ckpt_path``: weights, optimizer, step, frame count, data epoch) and
  ``embodied-aux evaluate`` rolls it out;
- ``result.json``: the final metrics (a `ProbeResult`: acc3, acc1, acc3_nontrivial, acc3 per plan
  class, each with its 95 % bootstrap CI over test episodes); a rerun of a finished probe just returns it;
- ``episodes.npz``: the per-episode scores of the test evaluation (`EpisodeScores`), for paired
  comparisons with other probes and the baselines on the same episodes.

Training stops on a frame budget (`FrameBudget`), counted in real frames like the study's ~50M.
Evaluation runs once at the end on ``eval_split`` (``test``) and, unless ``val_split`` is None (the
study's jobs), on the ``val`` split: held-out houses. The reported ``acc3``/``acc1`` are those of
``eval_split``; the val pass changes none of them.
"""
from __future__ import annotations

import json
import logging
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import lightning.pytorch as pl
import torch
from lightning.pytorch.callbacks import Callback, ModelCheckpoint

from embodied_aux.artifacts import AgentSpec, PretrainedAgent, ProbeResult
from embodied_aux.atomic import atomic_write_json
from embodied_aux.callbacks import FrameBudget, lightning_advisories_silenced
from embodied_aux.checkpoint_io import use_atomic_checkpoints
from embodied_aux.data.validate import validate_dataset
from embodied_aux.errors import UserError
from embodied_aux.models.action_embedding import PREV_ACTION_EMBED
from embodied_aux.probe.defaults import DEFAULT_LR, DEFAULT_MAX_FRAMES, DEFAULT_MAX_FRAMES_PER_BATCH
from embodied_aux.probe.module import FreezePretrained, ProbeModule
from embodied_aux.probe.scores import PLAN_CLASSES, EpisodeScorer, task_modal_plan
from embodied_aux.probe.settings import ProbeSettings

log = logging.getLogger(__name__)


__all__ = ["DEFAULT_LR", "DEFAULT_MAX_FRAMES", "DEFAULT_MAX_FRAMES_PER_BATCH", "ProbeSettings", "default_out_dir", "run_probe"]


def default_out_dir(ckpt_path: str | None, task: str, seed: int, end_to_end: bool) -> Path:
    """``CKPT_DIR/probe/TASK-seedS`` beside the checkpoint (``probe-end_to_end/...`` for end-to-end)."""
    name = "probe-end_to_end" if end_to_end else "probe"
    base = Path(ckpt_path).parent if ckpt_path else Path("runs")
    return base / name / f"{task}-seed{seed}"


def probe_spec(backbone: str | None = None, backbone_args: dict[str, Any] | None = None, hidden_size: int | None = None,
               prev_action_embed: int | None = None, in_channels: int | None = None) -> AgentSpec:
    """The agent of an end-to-end probe without a pretrained one: `PretrainModule`'s defaults for
    whatever is not given (its backbone, its channels, 512, 6)."""
    from embodied_aux.backbones import backbone_out_channels
    from embodied_aux.pretrain import DEFAULT_BACKBONE, DEFAULT_HIDDEN_SIZE

    backbone = backbone or DEFAULT_BACKBONE
    backbone_args = dict(backbone_args or {})
    channels = in_channels or backbone_out_channels(backbone, **backbone_args)
    if not channels:
        raise UserError(f"backbone {backbone!r}: cannot tell its feature channels; set its channels")
    return AgentSpec(in_channels=int(channels), goal_dim=0, hidden_size=int(hidden_size or DEFAULT_HIDDEN_SIZE),
                     prev_action_embed=PREV_ACTION_EMBED if prev_action_embed is None else int(prev_action_embed),
                     backbone=backbone, backbone_args=backbone_args)


def _metrics(results: Sequence[dict[str, float]], stage: str, task: str) -> dict[str, float]:
    out: dict[str, float] = {}
    for res in results:
        for name in ("acc3", "acc1", "loss"):
            key = f"{stage}/{task}/{name}"
            if key in res:
                out[name] = float(res[key])
    return out


def _probe_data(pretrained: PretrainedAgent | None, data_root: str | os.PathLike[str], backbone: str | None,
                backbone_args: dict[str, Any] | None, embed: bool | None) -> tuple[Path, str | None, dict[str, Any] | None]:
    """The folder the probe reads and, without a checkpoint, the backbone it builds.

    With a checkpoint the backbone is the checkpoint's: its cached features are found by the
    backbone it names (`precomputed` records the frame backbone that made them as ``source``), and
    a feature dataset made by another backbone is refused.
    """
    from embodied_aux.backbones import resolve_backbone
    from embodied_aux.backbones.cache import resolve_data_root

    if pretrained is not None:
        name, args = pretrained.spec.backbone, dict(pretrained.spec.backbone_args)
        root = resolve_data_root(data_root, name, args, embed)
        where = pretrained.path or "the pretrained agent"
        resolve_backbone(validate_dataset(root), name, args, option=f"{where}: backbone")  # same features or an error
        return root, backbone, backbone_args
    root = resolve_data_root(data_root, backbone, backbone_args, embed)
    spec = resolve_backbone(validate_dataset(root), backbone, backbone_args, option="--backbone")
    return root, spec.name, spec.args


def run_probe(
    pretrained: PretrainedAgent | None,
    data_root: str | os.PathLike[str],
    settings: ProbeSettings,
    *,
    out_dir: str | os.PathLike[str] | None = None,
    resume: bool = True,
    callbacks: Sequence[Callback] = (),
    logger: Any = False,
    progress_bar: bool = True,
) -> ProbeResult:
    """Train the k-step probe on ``settings.task`` and evaluate it on held-out houses.

    Args:
        pretrained: the pretrained agent whose compressor and GRU are frozen and probed (a live one
            from `FreezeAndProbe`, or `PretrainedAgent.load` of a checkpoint in the CLI); with
            ``settings.end_to_end`` optional and used only for its backbone and sizes.
        data_root: dataset folder with the task's episodes in the train, val and test splits.
        settings: the probe's settings (`ProbeSettings`: task, seed, budget, optimiser, splits,
            architecture for an end-to-end probe without a checkpoint, storage, Trainer). With
            ``embed`` None it reads what the checkpoint was trained on (the cached features of its
            backbone when it trained on features, else the frames); True reads the cached features
            of the checkpoint's backbone (built if missing); False reads frames.
        out_dir: the probe run's folder (default: `default_out_dir`).
        resume: continue from ``out_dir/checkpoints/last.ckpt`` / return a finished ``result.json``.
        callbacks: extra callbacks for the probe Trainer (tests use one to interrupt it).
        logger: a Lightning logger for the probe Trainer, or False.
        progress_bar: show Lightning's progress bar (a line per probe says task, seed and budget).

    Returns:
        the `ProbeResult` (also written to ``out_dir/result.json``).

    The phases: validate, resume check, build, fit, evaluate, write.
    """
    n_types = _validate(pretrained, data_root, settings)
    ckpt = None if pretrained is None or pretrained.path is None else str(pretrained.path)
    out = Path(out_dir) if out_dir is not None else default_out_dir(ckpt, settings.task, settings.seed, settings.end_to_end)
    config = settings.fingerprint(ckpt, data_root)
    done = _resume_check(out, config, resume)
    if done is not None:
        return done
    start = time.perf_counter()
    data_root, module = _build(pretrained, data_root, settings, n_types)
    existed = {p for p in out.rglob("*")} if out.exists() else None
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / CONFIG_FILE, config)
    what = "end-to-end" if settings.end_to_end else f"frozen {ckpt}"
    print(f"probe: task {settings.task}, seed {settings.seed}, budget {settings.max_frames:,} frames, {what} -> {out}",
          file=sys.stderr, flush=True)
    try:
        frozen_before = module.frozen_state()
        trainer, budget, resume_from = _fit(module, data_root, settings, out, resume, callbacks, logger, progress_bar)
        steps = int(trainer.global_step)
        metrics, scores = _evaluate(trainer, module, data_root, settings)
        frozen_after = module.frozen_state()
        unchanged = all(torch.equal(frozen_before[key], frozen_after[key].cpu()) for key in frozen_before)
        if not settings.end_to_end and not unchanged:
            raise RuntimeError("probe changed the frozen pretrained weights (bug): compressor/GRU differ after probing")
        return _write(out, settings, config, metrics, scores, _Run(budget.frames_seen, steps, resume_from,
                                                                   unchanged, time.perf_counter() - start, str(data_root)))
    except Exception:
        _discard_unstarted(out, existed)
        raise


CONFIG_FILE, RESULT_FILE = "probe-config.json", "result.json"


def _validate(pretrained: PretrainedAgent | None, data_root: str | os.PathLike[str], s: ProbeSettings) -> int:
    """Refuse a probe that cannot run (no agent, no episodes of the task in a split it reads);
    returns the dataset's number of object types (the goal encoder's vocabulary)."""
    if pretrained is None and not s.end_to_end:
        raise UserError("a frozen probe needs a pretrained agent (--ckpt_path or --fit_run), or --end_to_end")
    info = validate_dataset(data_root)
    for split in dict.fromkeys(["train", s.val_split, s.eval_split]):
        if split is not None and not info.get("counts", {}).get(split, {}).get(s.task):
            have = [t for t, n in info.get("counts", {}).get(split, {}).items() if t != "frames" and n]
            raise UserError(f"--task={s.task}: {data_root} has no {s.task} episodes in split {split!r} "
                            f"(it has: {', '.join(have) or 'none'})")
    return max(1, len(info.get("object_types", [])))


def _resume_check(out: Path, config: dict[str, Any], resume: bool) -> ProbeResult | None:
    """A finished probe of the same settings in ``out``: its result; a probe of other settings
    there: refused (not mixed); None: train (from ``last.ckpt`` when there is one)."""
    config_path, result_path, last = out / CONFIG_FILE, out / RESULT_FILE, out / "checkpoints" / "last.ckpt"
    if config_path.is_file() and resume:
        try:
            previous = json.loads(config_path.read_text())
        except ValueError:
            previous = None
        if not isinstance(previous, dict):
            raise UserError(f"{config_path}: unreadable probe settings (not a JSON object); remove {out} or choose another --out")
        # val_split only adds an evaluation after training: a run started with another resumes
        changed = sorted(key for key in {*config, *previous} - {"val_split"} if previous.get(key) != config.get(key))
        if changed:
            raise UserError(f"{out}: holds a probe run with different settings ({', '.join(changed)}); choose another --out")
        if result_path.is_file():
            return ProbeResult.from_json(result_path)
    elif not resume and (result_path.exists() or last.exists()):
        raise UserError(f"{out}: holds a previous probe run; choose another --out or resume")
    return None


def _build(pretrained: PretrainedAgent | None, data_root: str | os.PathLike[str], s: ProbeSettings,
           n_types: int) -> tuple[Path, ProbeModule]:
    """The folder the probe reads and its module, built before anything is written: a bad
    checkpoint or option leaves no probe folder behind."""
    root, backbone, backbone_args = _probe_data(pretrained, data_root, s.backbone, s.backbone_args, s.embed)
    spec = None if pretrained is not None else probe_spec(backbone, backbone_args, s.hidden_size, s.prev_action_embed)
    module = ProbeModule(task=s.task, pretrained=pretrained, spec=spec, end_to_end=s.end_to_end, num_object_types=n_types,
                         k=s.k, lr=s.lr, weight_decay=s.weight_decay, seed=s.seed)
    return root, module


def _datamodule(data_root: Path, s: ProbeSettings, val_split: str | None) -> Any:
    from embodied_aux.data.datamodule import TrajectoryDataModule

    return TrajectoryDataModule(str(data_root), tasks=[s.task], val_split=val_split, test_split=s.eval_split,
                                max_frames_per_batch=s.max_frames_per_batch, num_workers=s.num_workers, seed=s.seed)


def _fit(module: ProbeModule, data_root: Path, s: ProbeSettings, out: Path, resume: bool, callbacks: Sequence[Callback],
         logger: Any, progress_bar: bool) -> tuple[pl.Trainer, FrameBudget, str | None]:
    """Train to the frame budget (resuming from ``last.ckpt``), then save the final weights."""
    last = out / "checkpoints" / "last.ckpt"
    budget = FrameBudget(s.max_frames)
    checkpoint = ModelCheckpoint(dirpath=out / "checkpoints", filename="step{step}", save_last=True, save_top_k=0,
                                 every_n_train_steps=s.save_every_n_steps, auto_insert_metric_name=False)
    trainer = use_atomic_checkpoints(pl.Trainer(
        accelerator=s.accelerator, devices=s.devices, max_epochs=-1, max_steps=-1, logger=logger,
        callbacks=[budget, FreezePretrained(), checkpoint, *callbacks], default_root_dir=str(out),
        enable_progress_bar=progress_bar, enable_model_summary=False, num_sanity_val_steps=0, limit_val_batches=0,
        log_every_n_steps=10,
    ))
    resume_from = str(last) if resume and last.is_file() else None
    with lightning_advisories_silenced():
        trainer.fit(module, datamodule=_datamodule(data_root, s, None), ckpt_path=resume_from)
    # The final weights, whatever step training stopped at: these produce the metrics. The whole
    # training state (optimizer, loops), so a probe run resumes from it; named, because
    # Lightning >= 2.6 logs a line when it is left to default.
    trainer.save_checkpoint(last, weights_only=False)
    return trainer, budget, resume_from


def _evaluate(trainer: pl.Trainer, module: ProbeModule, data_root: Path, s: ProbeSettings) -> tuple[dict[str, dict[str, float]], Any]:
    """Metrics on ``val_split`` (when set) and ``eval_split``, and the latter's per-episode scores."""
    metrics: dict[str, dict[str, float]] = {}
    if s.val_split is not None:
        trainer.limit_val_batches = 1.0  # training ran with validation off; evaluate the whole split now
        with lightning_advisories_silenced():
            metrics[s.val_split] = _metrics(trainer.validate(module, datamodule=_datamodule(data_root, s, s.val_split),
                                                             verbose=False), "val", s.task)
    module.scorer = EpisodeScorer(module.net.vocab, task_modal_plan(data_root, s.task, module.net.vocab))
    with lightning_advisories_silenced():
        metrics[s.eval_split] = _metrics(trainer.test(module, datamodule=_datamodule(data_root, s, None), verbose=False),
                                         "test", s.task)
    scores, module.scorer = module.scorer.result(), None
    return metrics, scores


@dataclass(frozen=True)
class _Run:
    """What training left for the result beside the metrics."""

    frames: int
    steps: int
    resumed_from: str | None
    frozen_unchanged: bool
    wall_time_s: float
    data_root: str


def _write(out: Path, s: ProbeSettings, config: dict[str, Any], metrics: dict[str, dict[str, float]], scores: Any,
           run: _Run) -> ProbeResult:
    """``episodes.npz`` and ``result.json`` (the `ProbeResult`), the latter last: it says the probe finished."""
    final = metrics[s.eval_split]
    episodes_path = scores.save(out / "episodes.npz")
    values, cis = scores.summary()
    result = ProbeResult(
        task=s.task, seed=s.seed, acc3=final.get("acc3"), acc1=final.get("acc1"), loss=final.get("loss"), k=s.k,
        end_to_end=s.end_to_end, eval_split=s.eval_split, metrics=metrics, frames=int(run.frames), steps=int(run.steps),
        wall_time_s=round(run.wall_time_s, 3), ckpt_path=config["ckpt_path"], resumed_from=run.resumed_from,
        frozen_unchanged=bool(run.frozen_unchanged) if not s.end_to_end else None, lr=s.lr, max_frames=s.max_frames,
        max_frames_per_batch=s.max_frames_per_batch, out_dir=str(out), data_root=run.data_root,
        checkpoint=str(out / "checkpoints" / "last.ckpt"),
        acc3_nontrivial=values["acc3_nontrivial"], plan_classes={c: values[f"acc3_{c}"] for c in PLAN_CLASSES}, ci=cis,
        episodes=str(episodes_path.resolve()),
    )
    result.to_json(out / RESULT_FILE)
    return result


def _discard_unstarted(out: Path, existed: set[Path] | None) -> None:
    """After a failure before the first probe checkpoint, remove what this call wrote (so the
    corrected rerun is not refused as "different settings"); a run with a checkpoint stays resumable."""
    import shutil

    new = [p for p in out.rglob("*") if existed is None or p not in existed]
    if any(p.suffix == ".ckpt" for p in new):
        return
    for p in sorted(new, key=lambda p: len(p.parts), reverse=True):
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
    if existed is None:
        shutil.rmtree(out, ignore_errors=True)
