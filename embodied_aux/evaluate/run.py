"""`run_evaluate`: one closed-loop evaluation from options to ``evaluate.json``, a table and W&B."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from embodied_aux.atomic import atomic_write_text
from embodied_aux.errors import OptionError, UserError
from embodied_aux.evaluate.episodes import count_split_episodes, dataset_settings, split_episodes
from embodied_aux.evaluate.policies import POLICIES, ExpertPolicy, MoveAheadPolicy, Policy, ProbePolicy, RandomPolicy
from embodied_aux.evaluate.result import METRICS, EvalResult, markdown_table
from embodied_aux.evaluate.rollout import rollout
from embodied_aux.evaluate.settings import DEFAULT_BATCH_EPISODES, DEFAULT_MAX_STEPS, EvaluateSettings, WandbTarget
from embodied_aux.wandb_mode import choose_wandb_mode, init_run, resolve_wandb_mode, run_line

__all__ = ["DEFAULT_BATCH_EPISODES", "DEFAULT_MAX_STEPS", "EvaluateSettings", "WandbTarget", "default_out_dir", "run_evaluate"]



def default_out_dir(ckpt_path: str | None, task: str, policy: str, split: str, mode: str) -> Path:
    """``PROBE_RUN/evaluate/SPLIT-MODE`` beside a probe checkpoint's run folder, else
    ``runs/evaluate/TASK-POLICY-SPLIT``."""
    if ckpt_path is not None and policy == "probe":
        ckpt = Path(ckpt_path)
        run = ckpt.parent.parent if ckpt.parent.name == "checkpoints" else ckpt.parent
        return run / "evaluate" / f"{split}-{mode}"
    return Path("runs") / "evaluate" / f"{task}-{policy}-{split}"


def build_policy(policy: str, ckpt_path: str | None, task: str | None, mode: str, seed: int,
                 device: str = "cpu") -> tuple[Policy, str]:
    """The policy and the task it runs (a probe's task comes from its checkpoint)."""
    if policy not in POLICIES:
        raise OptionError(f"--policy: expected one of {', '.join(POLICIES)}, got {policy!r}")
    if mode not in ("first_action", "plan"):
        raise OptionError(f"--mode: expected first_action or plan, got {mode!r}")
    if policy == "probe":
        if ckpt_path is None:
            raise OptionError("--ckpt_path: the probe policy needs a probe checkpoint (a probe run's checkpoints/last.ckpt)")
        from embodied_aux.probe.module import load_probe_module

        module = load_probe_module(ckpt_path)
        if task is not None and task != module.task:
            raise OptionError(f"--task={task}: {ckpt_path} is a {module.task} probe")
        if str(module.hparams.get("backbone")) == "precomputed":
            # probed on cached features: closed loop renders frames, so run the backbone that made them
            source = getattr(module.backbone, "source", None)
            if not source:
                raise UserError(f"--ckpt_path: {ckpt_path} was probed on precomputed features that do not record the backbone "
                                f"that made them; closed-loop evaluation renders frames and needs that backbone")
            from embodied_aux.backbones import build_backbone

            module.backbone = build_backbone(source["name"], **dict(source.get("args") or {}))
        return ProbePolicy(module, mode=mode, device=device), module.task  # type: ignore[arg-type]
    if task is None:
        raise OptionError(f"--tasks: required with --policy={policy} (objectnav or leave_and_return)")
    if policy == "expert":
        return ExpertPolicy(), task
    if policy == "random":
        return RandomPolicy(seed), task
    return MoveAheadPolicy(), task


def run_evaluate(
    data_root: str | os.PathLike[str],
    ckpt_path: str | os.PathLike[str] | None = None,
    task: str | None = None,
    settings: EvaluateSettings = EvaluateSettings(),
    *,
    out_dir: str | os.PathLike[str] | None = None,
    device: str = "cpu",
    progress: bool = True,
    wandb: WandbTarget = WandbTarget(),
) -> EvalResult:
    """Roll a policy out on a split's episodes (`EvaluateSettings`); write ``evaluate.json`` and
    ``evaluate.md`` in ``out_dir`` (default: `default_out_dir`) and log to W&B (``wandb.mode``; see
    `resolve_wandb_mode`; a study passes its group and the job's name)."""
    import torch

    s = settings
    data = dataset_settings(data_root)
    ckpt = None if ckpt_path is None else str(Path(ckpt_path).resolve())
    agent, task = build_policy(s.policy, ckpt, task, s.mode, s.seed, device)
    out = Path(out_dir) if out_dir is not None else default_out_dir(ckpt, task, s.policy, s.split, s.mode)
    wandb_mode = choose_wandb_mode(wandb.mode, out)  # before the rollout: online that cannot work is offline now
    houses = split_episodes(data, s.split, task, s.episodes)
    n = count_split_episodes(data, s.split)
    total = n if s.episodes is None else min(s.episodes, n)
    torch.manual_seed(s.seed)
    outcomes, info = rollout(houses, agent, s.max_steps, batch_episodes=s.batch_episodes, total=total, progress=progress)
    result = EvalResult.from_outcomes(outcomes, seed=s.seed, task=task, split=s.split, policy=s.policy, mode=s.mode,
                                      max_steps=s.max_steps, ckpt_path=ckpt, data_root=str(Path(data_root).resolve()),
                                      frames=info["frames"], wall_time_s=info["wall_time_s"], out_dir=str(out))
    result.to_json(out / "evaluate.json")
    atomic_write_text(out / "evaluate.md", markdown_table([result]))
    result.wandb_line = log_to_wandb(result, out, wandb_mode, wandb.project, group=wandb.group, name=wandb.name)
    return result


def log_to_wandb(result: EvalResult, out: Path, mode: str | None, project: str, group: str | None = None,
                 name: str | None = None) -> str | None:
    """One short ``evaluate`` W&B run: totals with CIs as summary metrics, the episodes as a table;
    returns the line that names it (`embodied_aux.wandb_mode.run_line`), None when disabled."""
    mode = resolve_wandb_mode(mode)
    if mode == "disabled":
        return None
    import wandb

    name = name or f"evaluate-{result.task}-{result.policy}" + (f"-{result.mode}" if result.policy == "probe" else "")
    config = {k: v for k, v in result.to_dict().items() if k not in ("summary", "episodes")}
    run = init_run(dict(project=project, group=group, name=name, job_type="evaluate", dir=str(out), config=config,
                        reinit="create_new"), mode, out)
    try:
        prefix = f"evaluate/{result.task}"
        payload: dict[str, Any] = {}
        for m in METRICS:
            iv = result.summary[m]
            payload.update({f"{prefix}/{m}": iv.mean, f"{prefix}/{m}_low": iv.low, f"{prefix}/{m}_high": iv.high})
        cols = list(result.episodes[0].to_dict()) if result.episodes else []
        payload[f"{prefix}/episodes"] = wandb.Table(columns=cols, data=[list(o.to_dict().values()) for o in result.episodes])
        run.log(payload)
        return run_line(run.dir, mode, getattr(run, "url", None) if mode == "online" else None)  # offline: url warns
    finally:
        run.finish()
