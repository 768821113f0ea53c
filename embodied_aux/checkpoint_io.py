"""Checkpoints written whole or not at all (a Lightning ``CheckpointIO`` plugin).

Why: Lightning's `TorchCheckpointIO` saves through ``fsspec`` in a transaction whose temporary
file lives in the system temp folder; committing it is a *copy* into the checkpoint folder, so a
full disk there left a truncated ``last.ckpt`` (1,044,480 of 1,948,700 bytes) exactly where
``--ckpt_path=last`` and the study's resume read it. `AtomicCheckpointIO` writes the temporary
file beside the checkpoint and renames it (`embodied_aux.atomic`); a full disk is one line.
Lightning's documented hook for this is a custom ``CheckpointIO`` (``Trainer(plugins=[...])``);
every Trainer of ours gets it through `use_atomic_checkpoints`.
"""
from __future__ import annotations

from typing import Any

from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO
from lightning.fabric.utilities.types import _PATH

from embodied_aux.atomic import atomic_path

__all__ = ["AtomicCheckpointIO", "use_atomic_checkpoints"]


class AtomicCheckpointIO(TorchCheckpointIO):
    """`TorchCheckpointIO` whose saves go to ``.NAME.tmp-PID`` beside the file, then one rename.

    Remote paths (``s3://...``) keep Lightning's own writer.
    """

    def save_checkpoint(self, checkpoint: dict[str, Any], path: _PATH, storage_options: Any | None = None) -> None:
        if storage_options is not None or "://" in str(path):
            return super().save_checkpoint(checkpoint, path, storage_options)
        import torch

        with atomic_path(path, what="checkpoint") as tmp, open(tmp, "wb") as fh:
            torch.save(checkpoint, fh)  # a file object: a full disk keeps its errno (a path loses it)


def use_atomic_checkpoints(trainer: Any) -> Any:
    """Give ``trainer``'s strategy an `AtomicCheckpointIO` unless the user configured another
    ``CheckpointIO`` than Lightning's default; returns ``trainer``."""
    strategy = trainer.strategy
    current = getattr(strategy, "_checkpoint_io", None)
    if current is None or type(current) is TorchCheckpointIO:
        strategy.checkpoint_io = AtomicCheckpointIO()
    return trainer
