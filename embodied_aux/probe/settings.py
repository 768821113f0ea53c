"""`ProbeSettings`: every setting of one probe run (task, seed), declared once.

The one frozen dataclass that ``embodied-aux probe``'s parser (`add_probe_arguments`),
`~embodied_aux.probe.callback.FreezeAndProbe` (its defaults), the study's probe and end-to-end
jobs and `~embodied_aux.probe.run.run_probe` read, and whose `ProbeSettings.fingerprint` is the
resume check a probe folder records (``probe-config.json``). Importable without torch or
Lightning: command-line parsers read it.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Mapping

from embodied_aux.artifacts import PROBE_TASKS
from embodied_aux.errors import UserError
from embodied_aux.probe.defaults import DEFAULT_LR, DEFAULT_MAX_FRAMES, DEFAULT_MAX_FRAMES_PER_BATCH

__all__ = ["CLI_NAMES", "ProbeSettings", "add_probe_arguments"]

#: The option a user types for a setting, where it is not ``--NAME`` (the loader's options are
#: spelt under ``--data.``, as ``fit``'s are).
CLI_NAMES = {"max_frames_per_batch": "data.max_frames_per_batch", "num_workers": "data.num_workers"}


ProbeTask = Literal[PROBE_TASKS]  # type: ignore[valid-type]


def _help(text: str) -> dict[str, str]:
    return {"help": text}


@dataclass(frozen=True)
class ProbeSettings:
    """One probe run: the k-step readout on ``task`` trained ``max_frames`` real frames from ``seed``.

    Attributes are documented where they are declared (``help``: what the command line says).
    """

    task: ProbeTask = field(default=PROBE_TASKS[0], metadata=_help("downstream task"))
    seed: int = field(default=0, metadata=_help("initialisation and data-order seed"))
    max_frames: int = field(default=DEFAULT_MAX_FRAMES, metadata=_help("training budget in real frames"))
    lr: float = field(default=DEFAULT_LR, metadata=_help("AdamW learning rate of the probe's new modules"))
    max_frames_per_batch: int = field(default=DEFAULT_MAX_FRAMES_PER_BATCH,
                                      metadata=_help("cap on real frames per batch of whole episodes"))
    end_to_end: bool = field(default=False, metadata=_help("train every module from random weights (upper bound)"))
    eval_split: str = field(default="test", metadata=_help("split reported as acc3/acc1 (held-out houses)"))
    val_split: str | None = field(default="val", metadata=_help("also evaluated after training (None: skip)"))
    k: int = field(default=3, metadata=_help("plan horizon"))
    weight_decay: float = field(default=0.0, metadata=_help("AdamW weight decay"))
    num_workers: int | None = field(default=0, metadata=_help("loader workers (None: in-process on two cores or fewer, else one)"))
    backbone: str | None = field(default=None, metadata=_help("end-to-end without --ckpt_path: backbone name"))
    backbone_args: dict[str, Any] | None = field(default=None, metadata=_help("end-to-end without --ckpt_path: backbone arguments"))
    hidden_size: int | None = field(default=None, metadata=_help("end-to-end without --ckpt_path: GRU size (512)"))
    prev_action_embed: int | None = field(
        default=None, metadata=_help("end-to-end without --ckpt_path: previous-action embedding size (6; 0 for none)"))
    embed: bool | None = field(
        default=None, metadata=_help("frame datasets: true reads the cached float16 features of the checkpoint's backbone "
                                     "(built if missing), false the frames; default: what the checkpoint was trained on"))
    accelerator: str = field(default="auto", metadata=_help("the probe Trainer's accelerator (one device)"))
    devices: int | list[int] | str = field(default=1, metadata=_help("the probe Trainer's devices (one)"))
    save_every_n_steps: int = field(default=100, metadata=_help("probe checkpoint interval (resume granularity)"))

    def __post_init__(self) -> None:
        if isinstance(self.max_frames, bool) or not isinstance(self.max_frames, int) or self.max_frames < 1:
            raise UserError(f"--max_frames must be >= 1, got {self.max_frames}")
        if self.backbone_args is not None:  # frozen and hashable in spirit: a copy nobody else holds
            object.__setattr__(self, "backbone_args", dict(self.backbone_args))

    def replace(self, **changes: Any) -> ProbeSettings:
        """These settings with ``changes`` (unknown names are a `TypeError`, as the constructor's)."""
        return dataclasses.replace(self, **changes)

    def fingerprint(self, ckpt_path: str | Path | None, data_root: str | Path) -> dict[str, Any]:
        """What ``probe-config.json`` records: the checkpoint and dataset (absolute) with every
        setting that changes the result. ``prev_action_embed`` and ``embed`` only when set, so
        probe folders from before those options existed still resume."""
        config: dict[str, Any] = {
            "ckpt_path": None if ckpt_path is None else str(Path(ckpt_path).resolve()),
            "data_root": str(Path(data_root).resolve()),
            "task": self.task, "seed": self.seed, "max_frames": self.max_frames, "lr": self.lr,
            "max_frames_per_batch": self.max_frames_per_batch, "end_to_end": self.end_to_end,
            "eval_split": self.eval_split, "val_split": self.val_split, "k": self.k, "weight_decay": self.weight_decay,
            "backbone": self.backbone, "backbone_args": self.backbone_args, "hidden_size": self.hidden_size,
        }
        if self.prev_action_embed is not None:
            config["prev_action_embed"] = self.prev_action_embed
        if self.embed is not None:
            config["embed"] = self.embed
        return config

    @classmethod
    def from_namespace(cls, ns: Any, **fixed: Any) -> ProbeSettings:
        """The settings a parser built by `add_probe_arguments` read (``fixed`` wins)."""
        from embodied_aux.options import settings_from

        return settings_from(cls, ns, CLI_NAMES, **fixed)


def add_probe_arguments(parser: Any, *, skip: tuple[str, ...] = (), defaults: Mapping[str, Any] | None = None) -> Any:
    """One option per `ProbeSettings` field on ``parser``, spelt as users type them (`CLI_NAMES`)."""
    from embodied_aux.options import add_settings_arguments

    return add_settings_arguments(parser, ProbeSettings, skip=skip, defaults=defaults, names=CLI_NAMES)
