"""``embodied-aux decode``: what the frozen belief encodes (jsonargparse options, one-line errors).

A study's decoding jobs are this command (`embodied_aux.study.kinds`): ``decode --config=decode.yaml``
with ``fit_run`` (the checkpoint a finished fit run's main probe froze,
`embodied_aux.probe.recorded.fit_run_checkpoint`) or ``untrained: true``.
"""
from __future__ import annotations

from typing import Any, Literal, Sequence

from embodied_aux.options import OptionParser, add_accelerator, add_config_file, add_tasks, add_wandb, tasks_from, torch_device

__all__ = ["decode_main", "decode_parser"]


def decode_parser() -> OptionParser:
    from embodied_aux.artifacts import PROBE_TASKS
    from embodied_aux.decode.settings import CONTROLS, DECODERS, DecodeSettings

    d = DecodeSettings()
    p = OptionParser(prog="embodied-aux decode",
                     description="Decoding probes: run the frozen agent (compressor + GRU, no goal) over the probe tasks' "
                     "episodes once, fit linear and MLP decoders of position, heading, rooms, the goal and the visited map "
                     "on train, choose their regularisation on val, score on test, beside the untrained, memoryless, constant "
                     "and shuffled controls (docs/decode.md). Prints the table and writes decode.json, decode.md, sums.npz.")
    p.add_argument("--ckpt_path", type=str | None, default=None, help="pretraining checkpoint (frozen compressor + GRU)")
    p.add_argument("--fit_run", type=str | None, default=None,
                   help="instead of --ckpt_path: a finished fit run's folder; decodes the checkpoint its main probe froze "
                        "(its run.json names it)")
    p.add_argument("--untrained", type=bool, default=False,
                   help="decode the architecture with random weights itself (no --ckpt_path; sizes from --backbone ...)")
    p.add_argument("--data.root", type=str, required=True, help="dataset folder made by make-data (or its features)")
    p.add_argument("--data.max_frames_per_batch", type=int, default=d.max_frames_per_batch)
    p.add_argument("--out", type=str, required=True, help="the run's folder (decode.json, decode.md, sums.npz, beliefs.npz)")
    add_tasks(p, PROBE_TASKS, d.tasks, help="the tasks whose episodes are decoded")
    p.add_argument("--seed", type=int, default=d.seed, help="untrained control's weights, shuffled control task, MLP")
    p.add_argument("--train_episodes", type=int | None, default=d.train_episodes, help="episodes per task (null: all)")
    p.add_argument("--val_episodes", type=int | None, default=d.val_episodes)
    p.add_argument("--test_episodes", type=int | None, default=d.test_episodes)
    p.add_argument("--targets", type=list[str] | None, default=None, help="only these targets (default: all; docs/decode.md)")
    p.add_argument("--controls", type=list[Literal[CONTROLS]], default=list(d.controls))  # type: ignore[valid-type]
    p.add_argument("--decoders", type=list[Literal[DECODERS]], default=list(d.decoders))  # type: ignore[valid-type]
    p.add_argument("--logistic_stride", type=int, default=d.logistic_stride,
                   help="fit logistic regression on every k-th train step of each episode (1: every step; docs/decode.md)")
    p.add_argument("--logistic_max_iter", type=int, default=d.logistic_max_iter,
                   help="L-BFGS iterations per penalty of the logistic path at most (docs/decode.md)")
    p.add_argument("--embed", type=bool | None, default=None,
                   help="frame datasets: true reads the cached features of the checkpoint's backbone, false the frames; "
                        "default: what the checkpoint was trained on")
    p.add_argument("--backbone", type=str | None, default=None, help="--untrained: backbone name")
    p.add_argument("--backbone_args", type=dict[str, Any] | None, default=None)
    p.add_argument("--hidden_size", type=int | None, default=None, help="--untrained: GRU size (512)")
    p.add_argument("--prev_action_embed", type=int | None, default=None, help="--untrained: previous-action embedding (6)")
    p.add_argument("--episode_cache", type=str | None, default=None,
                   help="a folder where runs on the same data share the chosen episodes and their targets "
                        "(episodes-KEY.npz; a study gives its jobs one); default: none")
    add_accelerator(p, help="the agent's forward pass")
    add_wandb(p)
    return add_config_file(p)  # a study's decoding jobs: --config=RUN_DIR/decode.yaml


def settings_of(a: Any, device: str | None = None) -> Any:
    """The `DecodeSettings` of parsed options, checked; ``device`` instead of ``--accelerator``'s when given."""
    from embodied_aux.decode.settings import DecodeSettings

    from embodied_aux.artifacts import PROBE_TASKS

    return DecodeSettings(tasks=tuple(tasks_from(a.tasks, PROBE_TASKS) or ()), seed=a.seed, train_episodes=a.train_episodes, val_episodes=a.val_episodes,
                          test_episodes=a.test_episodes, targets=None if a.targets is None else tuple(a.targets), controls=tuple(dict.fromkeys(a.controls)),
                          decoders=tuple(dict.fromkeys(a.decoders)), logistic_stride=a.logistic_stride,
                          logistic_max_iter=a.logistic_max_iter,
                          max_frames_per_batch=a.data.max_frames_per_batch,
                          device=device or torch_device(a.accelerator)).check()


def decode_main(argv: Sequence[str]) -> int:
    """``embodied-aux decode (--ckpt_path=CKPT | --fit_run=RUN | --untrained=true) --data.root=DIR --out=DIR``:
    prints the table and the folder it wrote."""
    from embodied_aux.errors import OptionError

    import dataclasses

    a = decode_parser().parse_args(list(argv))
    settings = settings_of(a, device="cpu")  # the settings' own checks; the device (auto imports torch) after the checkpoint's
    if [a.ckpt_path is not None, a.fit_run is not None, bool(a.untrained)].count(True) != 1:
        raise OptionError("--ckpt_path: give a pretraining checkpoint, a finished fit run (--fit_run), or --untrained=true "
                          "to decode the untrained architecture (one of them)")
    from embodied_aux.probe.recorded import fit_run_checkpoint

    ckpt, where = (a.ckpt_path, "--ckpt_path: ") if a.fit_run is None else (fit_run_checkpoint(a.fit_run).resolve(), "--fit_run: ")
    settings = dataclasses.replace(settings, device=torch_device(a.accelerator)).check()
    from embodied_aux.artifacts import PretrainedAgent
    from embodied_aux.decode.result import markdown_table
    from embodied_aux.decode.run import run_decode
    from embodied_aux.wandb_mode import WandbTarget

    pretrained = None if ckpt is None else PretrainedAgent.load(ckpt, where=where)
    res = run_decode(pretrained, a.data.root, a.out, settings, backbone=a.backbone, backbone_args=a.backbone_args,
                     hidden_size=a.hidden_size, prev_action_embed=a.prev_action_embed, embed=a.embed,
                     wandb=WandbTarget(a.wandb.mode, a.wandb.project, a.wandb.group, a.wandb.name), episode_cache=a.episode_cache)
    print(markdown_table(res))
    tests = ", ".join(f"{task}: {n['test']} test episodes" for task, n in res.episodes.items())
    print(f"\nvalue [95 % CI over test houses] ({tests}); differences paired on the same episodes")
    from embodied_aux.progress import shown_path

    print(f"wrote {shown_path(res.out_dir)} in {res.wall_time_s:.1f}s")
    return 0
