"""`EvaluateSettings`: every setting of one closed-loop evaluation, declared once.

The frozen dataclass that ``embodied-aux evaluate``'s parser, the study's evaluate job and
`~embodied_aux.evaluate.run.run_evaluate` read. Importable without torch: parsers read it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from embodied_aux.errors import OptionError
from embodied_aux.wandb_mode import WandbTarget

__all__ = ["DEFAULT_BATCH_EPISODES", "DEFAULT_MAX_STEPS", "EvaluateSettings", "Mode", "POLICIES", "WandbTarget"]

#: The policies a closed loop rolls out: a trained probe, or a reference.
POLICIES = ("probe", "expert", "random", "move_ahead")
Mode = Literal["first_action", "plan"]
#: over twice the longest expert path of `small`'s test split (measured: ObjectNav 74 actions,
#: LeaveAndReturn's return 89; medians 20 and 22). ProcTHOR's ObjectNav allows 500 in far larger houses.
DEFAULT_MAX_STEPS = 200
DEFAULT_BATCH_EPISODES = 256


def _help(text: str) -> dict[str, str]:
    return {"help": text}


@dataclass(frozen=True)
class EvaluateSettings:
    """One closed-loop evaluation: ``policy`` rolled out on ``split``'s episodes in the embedded world."""

    policy: Literal[POLICIES] = field(default="probe", metadata=_help("the probe's policy, or a reference policy"))  # type: ignore[valid-type]
    mode: Mode = field(default="first_action", metadata=_help(
        "first_action: execute the plan's first action each step; plan: the whole k-step plan, then re-plan"))
    episodes: int | None = field(default=None, metadata=_help("the first N episodes of the split (default: all)"))
    split: str = field(default="test", metadata=_help("the split whose episodes are rolled out"))
    max_steps: int = field(default=DEFAULT_MAX_STEPS, metadata=_help("actions before an episode is cut off as a failure"))
    seed: int = field(default=0, metadata=_help("random policy and bootstrap seed"))
    batch_episodes: int = field(default=DEFAULT_BATCH_EPISODES, metadata=_help("episodes rolled out together"))

    def __post_init__(self) -> None:
        if self.max_steps < 1:
            raise OptionError(f"--max_steps must be >= 1, got {self.max_steps}")
        if self.batch_episodes < 1:
            raise OptionError(f"--batch_episodes must be >= 1, got {self.batch_episodes}")
