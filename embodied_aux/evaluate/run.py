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
from embodied_aux.evaluate.rollout import DEFAULT_BATCH_EPISODES, rollout
from embodied_aux.wandb_mode import choose_wandb_mode, init_run, resolve_wandb_mode

__all__ = ["DEFAULT_MAX_STEPS", "default_out_dir", "run_evaluate"]

#: over twice the longest expert path of `small`'s test split (measured: ObjectNav 74 actions,
#: LeaveAndReturn's return 89; medians 20 and 22). ProcTHOR's ObjectNav allows 500 in far larger houses.
DEFAULT_MAX_STEPS = 200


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
        raise OptionError(f"--task: required with --policy={policy} (objectnav or leave_and_return)")
    if policy == "expert":
        return ExpertPolicy(), task
    if policy == "random":
        return RandomPolicy(seed), task
    return MoveAheadPolicy(), task


def run_evaluate(
    data_root: str | os.PathLike[str],
    ckpt_path: str | os.PathLike[str] | None = None,
    task: str | None = None,
    *,
    policy: str = "probe",
    episodes: int | None = None,
    split: str = "test",
    mode: str = "first_action",
    max_steps: int = DEFAULT_MAX_STEPS,
    seed: int = 0,
    out_dir: str | os.PathLike[str] | None = None,
    batch_episodes: int = DEFAULT_BATCH_EPISODES,
    device: str = "cpu",
    progress: bool = True,
    wandb_mode: str | None = None,
    wandb_project: str = "embodied-aux",
    wandb_group: str | None = None,
    wandb_name: str | None = None,
) -> EvalResult:
    """Roll a policy out on a split's episodes; write ``evaluate.json`` and ``evaluate.md`` in
    ``out_dir`` (default: `default_out_dir`) and log to W&B (``wandb_mode``; see `resolve_wandb_mode`;
    a study passes its group and the job's name)."""
    import torch

    if max_steps < 1:
        raise OptionError(f"--max_steps must be >= 1, got {max_steps}")
    if batch_episodes < 1:
        raise OptionError(f"--batch_episodes must be >= 1, got {batch_episodes}")
    settings = dataset_settings(data_root)
    ckpt = None if ckpt_path is None else str(Path(ckpt_path).resolve())
    agent, task = build_policy(policy, ckpt, task, mode, seed, device)
    out = Path(out_dir) if out_dir is not None else default_out_dir(ckpt, task, policy, split, mode)
    wandb_mode = choose_wandb_mode(wandb_mode, out)  # before the rollout: online that cannot work is offline now
    houses = split_episodes(settings, split, task, episodes)
    total = count_split_episodes(settings, split) if episodes is None else min(episodes, count_split_episodes(settings, split))
    torch.manual_seed(seed)
    outcomes, info = rollout(houses, agent, max_steps, batch_episodes=batch_episodes, total=total, progress=progress)
    result = EvalResult.from_outcomes(outcomes, seed=seed, task=task, split=split, policy=policy, mode=mode, max_steps=max_steps,
                                      ckpt_path=ckpt, data_root=str(Path(data_root).resolve()), frames=info["frames"],
                                      wall_time_s=info["wall_time_s"])
    result.to_json(out / "evaluate.json")
    atomic_write_text(out / "evaluate.md", markdown_table([result]))
    log_to_wandb(result, out, wandb_mode, wandb_project, group=wandb_group, name=wandb_name)
    return result


def log_to_wandb(result: EvalResult, out: Path, mode: str | None, project: str, group: str | None = None,
                 name: str | None = None) -> str | None:
    """One short ``evaluate`` W&B run: totals with CIs as summary metrics, the episodes as a table."""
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
        return str(run.dir)
    finally:
        run.finish()
