"""Training callbacks shared by pretraining and probing."""
from __future__ import annotations

import contextlib
import warnings
from typing import Any, Iterator

import lightning.pytorch as pl

#: Warnings of Lightning's that users cannot act on (pyproject.toml's test allow-list holds the same):
#: the frozen backbone is in eval mode on purpose; our iterable datasets split shards per worker
#: themselves, so the caution about ``__len__`` does not apply; Lightning 2.6 on torch 2.13 calls
#: torch's deprecated pytree ``LeafSpec`` internally; and LightningCLI cautions against passing
#: ``args`` while ``sys.argv`` has arguments, which ``embodied-aux fit`` always does by design.
LIGHTNING_ADVISORIES: tuple[tuple[str, type[Warning]], ...] = (
    (r"LightningCLI's args parameter is intended", UserWarning),
    (r"Found \d+ module\(s\) in eval mode", UserWarning),
    (r"Your `IterableDataset` has `__len__` defined", UserWarning),
    (r".*LeafSpec.*", FutureWarning),
)


@contextlib.contextmanager
def lightning_advisories_silenced() -> Iterator[None]:
    """Hide `LIGHTNING_ADVISORIES` inside the block only (a Trainer run of ours), never at import."""
    with warnings.catch_warnings():
        for message, category in LIGHTNING_ADVISORIES:
            warnings.filterwarnings("ignore", message=message, category=category)
        yield


def stop_if_not_finite(module: pl.LightningModule, loss: Any, what: str) -> None:
    """Raise `NonFiniteLossError` when the training ``loss`` is NaN or infinite on any rank.

    Why: a diverged run used to train on, write NaN weights into every checkpoint and report
    ``finished``, and a study probed it as a result. Called before ``backward``, so the step that
    diverged changes no weight. Under DDP the ranks agree first (one rank raising alone would leave
    the others waiting in a collective).
    """
    import torch

    from embodied_aux.errors import NonFiniteLossError

    bad = not bool(torch.isfinite(loss.detach()).all())
    trainer = module._trainer
    if trainer is not None and trainer.world_size > 1:
        bad = bool(trainer.strategy.reduce_boolean_decision(bad, all=False))
    if not bad:
        return
    step = module.global_step
    epoch = module.current_epoch
    value = "nan" if bool(torch.isnan(loss.detach()).any()) else "inf" if loss.numel() == 1 else "not finite"
    raise NonFiniteLossError(f"{what}: the training loss is {value} at step {step} (epoch {epoch}); training stopped "
                             "(lower the learning rate or check the objective and its data; the checkpoints so far "
                             "are from finite steps)")


class FrameBudget(pl.Callback):
    """Stop training once a budget of real (unpadded) frames has been consumed across all ranks.

    Budgets in the reference study are in frames (100M pretraining, ~50M probe), not epochs or steps.
    The count is saved in checkpoints so a resumed run keeps its budget. It is logged as
    ``train/frames``: the frames trained so far, all ranks together, at every step (the loggers get
    the last step too, since Lightning logs the step that stops), so the figure W&B shows and the
    one ``run.json`` records are the same number, at most one batch past ``max_frames``.

    Args:
        max_frames: stop after this many frames in total (all ranks together); None disables.
    """

    def __init__(self, max_frames: int | None = None) -> None:
        super().__init__()
        if max_frames is not None and max_frames <= 0:
            raise ValueError(f"max_frames must be positive or None, got {max_frames!r}")
        self.max_frames = max_frames
        self.frames_seen = 0

    def on_train_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        """A run resumed from a checkpoint that had already spent its budget trains no further step
        (the study resumes an interrupted fit job this way to reach its probes)."""
        if self.max_frames is not None and self.frames_seen >= self.max_frames:
            trainer.should_stop = True

    def on_train_batch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule, outputs: Any, batch: Any, batch_idx: int) -> None:
        frames = int(getattr(batch, "num_frames", 0))
        if trainer.world_size > 1:
            # Sum over ranks so every rank reaches the same decision on the same step (a rank that
            # stops alone leaves the others waiting in a collective forever).
            import torch

            total = trainer.strategy.reduce(torch.tensor(float(frames), device=pl_module.device), reduce_op="sum")
            frames = int(total.item())
        self.frames_seen += frames
        if self.max_frames is not None and self.frames_seen >= self.max_frames:
            trainer.should_stop = True
        pl_module.log("train/frames", float(self.frames_seen), on_step=True, on_epoch=False, reduce_fx="max", batch_size=1)

    def state_dict(self) -> dict[str, Any]:
        return {"frames_seen": self.frames_seen, "max_frames": self.max_frames}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.frames_seen = int(state_dict.get("frames_seen", 0))
