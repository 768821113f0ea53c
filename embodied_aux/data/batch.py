"""`TrajectoryBatch`: whole episodes padded to a common length, with lengths and a mask."""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field, fields, replace
from typing import Any, Sequence

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import get_worker_info

PAD_ACTION = -1  # value of ``actions`` at padded steps (never a valid action index)


def _empty(shape: tuple[int, ...], dtype: torch.dtype) -> tuple[Tensor, bool]:
    """A tensor to fill, and whether it already reads as zeros.

    In a DataLoader worker it is in shared memory from the start, as ``default_collate`` does, so
    handing the batch to the training process copies nothing; a fresh shared-memory file reads as
    zeros, and its pages are only made when first touched, so padding left alone costs nothing in
    the worker (no page faults, no writes) nor in the training process, which reads real steps
    only. Elsewhere it is uninitialised memory (False): the caller zeroes the padding.
    """
    if get_worker_info() is None:
        return torch.empty(shape, dtype=dtype), False
    numel = int(np.prod(shape, dtype=np.int64))
    proto = torch.empty(0, dtype=dtype)
    return proto.new(proto._typed_storage()._new_shared(numel)).view(shape), True


@dataclass
class TrajectoryBatch:
    """A batch of B episodes, right-padded to T steps.

    Exactly one of ``frames`` and ``features`` is set: raw frames go through the frozen backbone
    on the training device; precomputed features are used as they are.

    Attributes:
        actions: long [B, T], the expert action after frame t; ``PAD_ACTION`` where padded.
        lengths: long [B], episode lengths (>= 1).
        mask: bool [B, T], True on real steps.
        frames: uint8 [B, T, H, W, 3] or None.
        features: float [B, T, C, 7, 7] or None.
        goal_object: long [B], target object type (ObjectNav), -1 otherwise.
        return_start: long [B], first step of the return phase (LeaveAndReturn), -1 otherwise.
        tasks: task name per episode.
        keys: WebDataset sample key per episode (``shard.tar/key`` for error messages).
        meta: the decoded ``meta.json`` per episode.
    """

    actions: Tensor
    lengths: Tensor
    mask: Tensor
    frames: Tensor | None = None
    features: Tensor | None = None
    goal_object: Tensor | None = None
    return_start: Tensor | None = None
    tasks: list[str] = field(default_factory=list)
    keys: list[str] = field(default_factory=list)
    meta: list[dict[str, Any]] = field(default_factory=list)

    @property
    def batch_size(self) -> int:
        return int(self.actions.shape[0])

    @property
    def max_len(self) -> int:
        return int(self.actions.shape[1])

    @property
    def num_frames(self) -> int:
        """Real (unpadded) steps in the batch."""
        return int(self.lengths.sum())

    def to(self, device: torch.device | str, non_blocking: bool = False) -> "TrajectoryBatch":
        moved = {}
        for f in fields(self):
            v = getattr(self, f.name)
            moved[f.name] = v.to(device, non_blocking=non_blocking) if isinstance(v, Tensor) else v
        return replace(self, **moved)

    def pin_memory(self) -> "TrajectoryBatch":
        pinned = {f.name: getattr(self, f.name).pin_memory() for f in fields(self) if isinstance(getattr(self, f.name), Tensor)}
        return replace(self, **pinned)

    @classmethod
    def collate(cls, episodes: Sequence[dict[str, Any]]) -> "TrajectoryBatch":
        """Pad a list of decoded episodes into a batch.

        Each episode is a dict with ``actions`` (int array [T]), exactly one of ``frames`` /
        ``features`` (arrays with leading dim T), ``meta`` (dict) and ``key`` (str).
        """
        if not episodes:
            raise ValueError("cannot collate an empty list of episodes")
        lengths = torch.tensor([len(e["actions"]) for e in episodes], dtype=torch.long)
        b, t = len(episodes), int(lengths.max())
        actions = torch.full((b, t), PAD_ACTION, dtype=torch.long)
        for i, e in enumerate(episodes):
            actions[i, : lengths[i]] = torch.as_tensor(np.asarray(e["actions"], dtype=np.int64))
        mask = torch.arange(t)[None, :] < lengths[:, None]

        def pad(name: str, dtype: torch.dtype) -> Tensor | None:
            arrays = [e.get(name) for e in episodes]
            if all(a is None for a in arrays):
                return None
            if any(a is None for a in arrays):
                raise ValueError(f"cannot mix episodes with and without {name!r} in one batch")
            shape = (b, t, *np.shape(arrays[0])[1:])
            if name == "features" and len(shape) == 5:
                # channels-last in memory ([B, T, 7, 7, C] viewed as [B, T, C, 7, 7]): the compressor's
                # 1x1 convolutions run ~2x faster on it, and the conversion costs nothing here
                out, zeroed = _empty((b, t, shape[3], shape[4], shape[2]), dtype)
                out = out.permute(0, 1, 4, 2, 3)
            else:
                out, zeroed = _empty(shape, dtype)
            with warnings.catch_warnings():
                # decoded features are read-only views of the shard's bytes; they are only read here
                warnings.filterwarnings("ignore", message="The given NumPy array is not writable", category=UserWarning)
                for i, a in enumerate(arrays):
                    n = int(lengths[i])
                    out[i, :n].copy_(torch.from_numpy(np.ascontiguousarray(a)))  # converts (and permutes) in one pass
                    if not zeroed:
                        out[i, n:].zero_()  # only the padding is cleared, not the whole batch first
            return out

        metas = [e.get("meta", {}) for e in episodes]
        goal = torch.tensor([int(m.get("goal_object", -1) if m.get("goal_object") is not None else -1) for m in metas], dtype=torch.long)
        ret = torch.tensor([int(m.get("return_start", -1) if m.get("return_start") is not None else -1) for m in metas], dtype=torch.long)
        return cls(
            actions=actions,
            lengths=lengths,
            mask=mask,
            frames=pad("frames", torch.uint8),
            features=pad("features", torch.float32),
            goal_object=goal,
            return_start=ret,
            tasks=[m.get("task", "") for m in metas],
            keys=[e.get("key", "") for e in episodes],
            meta=metas,
        )
