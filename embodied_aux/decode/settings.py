"""The settings of a decoding run, declared once (light: the CLI's parser and the study read them
without importing torch)."""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from embodied_aux.artifacts import PROBE_TASKS
from embodied_aux.errors import OptionError

__all__ = ["CONTROLS", "DECODERS", "SPLITS", "DecodeSettings"]

#: the controls that make a figure mean something (docs/decode.md)
CONTROLS: tuple[str, ...] = ("untrained", "memoryless", "constant", "shuffled")
DECODERS: tuple[str, ...] = ("linear", "mlp")
SPLITS = ("train", "val", "test")  #: fitted on, regularised on, scored on


@dataclass(frozen=True)
class DecodeSettings:
    """Every setting of a decoding run, declared once (the CLI, the study's jobs and the resume check read it).

    Args:
        tasks: the probe tasks whose episodes are decoded.
        seed: seeds the untrained control's weights, the shuffled control task and the MLP.
        train_episodes, val_episodes, test_episodes: at most this many episodes of each task per
            split, spread over the split's houses (None: all). The defaults keep a run cheap: the
            decoders see ~4-9 thousand train steps per task, and the test houses set the interval.
        targets: which targets of `embodied_aux.decode.targets.TARGETS` (None: every one defined on
            each task's episodes).
        controls: which of `CONTROLS` to run beside the belief.
        decoders: which of `DECODERS`; ``linear`` is the primary one.
        logistic_stride: logistic regression (the linear decoder of classes and maps) is fitted on
            the steps 0, k, 2k, ... of each train episode: consecutive steps of an episode are nearly
            the same example, and logistic regression was most of a decoding job's fitting CPU
            (2: half of it; docs/decode.md, Cost, gives what it moves). 1: every step. Ridge and the
            MLP use every step, val and test are scored on every step.
        logistic_max_iter: L-BFGS iterations per penalty of the logistic path at most (its fits
            are preconditioned and warm-started down the path). 20 ends within a few thousandths of
            each probability of the optimum on a badly conditioned test problem; 10 costs half as
            much, moved a study's val and test figures by under a hundredth, but ends up to 0.05
            from the optimum there (docs/decode.md, Cost).
        max_frames_per_batch: real frames per forward pass of the agent.
        device: ``cpu`` or ``cuda`` for the agent's forward pass (decoders fit on the CPU).
    """

    tasks: tuple[str, ...] = PROBE_TASKS
    seed: int = 0
    train_episodes: int | None = 200
    val_episodes: int | None = 50
    test_episodes: int | None = 100
    targets: tuple[str, ...] | None = None
    controls: tuple[str, ...] = CONTROLS
    decoders: tuple[str, ...] = DECODERS
    logistic_stride: int = 2
    logistic_max_iter: int = 20
    max_frames_per_batch: int = 2048
    device: str = "cpu"

    def check(self) -> DecodeSettings:
        """One-line errors naming the option for values the types allow but a run cannot use."""
        if not self.tasks:
            raise OptionError("--tasks: no task given (expected some of " + ", ".join(PROBE_TASKS) + ")")
        for t in self.tasks:
            if t not in PROBE_TASKS:
                raise OptionError(f"--tasks: unknown task {t!r} (expected some of {', '.join(PROBE_TASKS)})")
        for name in ("train_episodes", "val_episodes", "test_episodes"):
            value = getattr(self, name)
            if value is not None and value < 2:
                raise OptionError(f"--{name}: must be at least 2 (or null for all), got {value}")
        from embodied_aux.decode.targets import TARGETS

        if self.targets is not None:
            unknown = [t for t in self.targets if t not in TARGETS]
            if not self.targets or unknown:
                raise OptionError(f"--targets: unknown target {unknown[0] if unknown else '(none given)'!r} "
                                  f"(expected some of {', '.join(TARGETS)})")
            for task in self.tasks:
                if not any(task in TARGETS[t].tasks for t in self.targets):
                    raise OptionError(f"--targets: none of {', '.join(self.targets)} is defined on {task} episodes")
        for c in self.controls:
            if c not in CONTROLS:
                raise OptionError(f"--controls: unknown control {c!r} (expected some of {', '.join(CONTROLS)})")
        if not self.decoders or any(d not in DECODERS for d in self.decoders):
            raise OptionError(f"--decoders: expected some of {', '.join(DECODERS)}, got {list(self.decoders)}")
        if self.logistic_stride < 1:
            raise OptionError(f"--logistic_stride: must be >= 1 (1: every train step), got {self.logistic_stride}")
        if self.logistic_max_iter < 1:
            raise OptionError(f"--logistic_max_iter: must be >= 1, got {self.logistic_max_iter}")
        if self.max_frames_per_batch < 1:
            raise OptionError(f"--data.max_frames_per_batch: must be >= 1, got {self.max_frames_per_batch}")
        if self.device not in ("cpu", "cuda"):
            raise OptionError(f"--accelerator: expected cpu or cuda, got {self.device!r}")
        return self

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for key in ("tasks", "controls", "decoders", "targets"):
            d[key] = None if d[key] is None else list(d[key])
        d.pop("device")  # where it ran does not change a figure
        return d
