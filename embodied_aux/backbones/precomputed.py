"""`precomputed`: the identity for datasets whose shards hold ``features.npy``.

Made by ``embodied-aux embed`` (or by any tool writing the feature format), so large runs pay for
an expensive backbone once. There is nothing to compute; the module exists so the rest of the
code treats every dataset alike.
"""
from __future__ import annotations

from typing import Any

from torch import Tensor

from embodied_aux.backbones.base import FrozenBackbone, check_features


class PrecomputedFeatures(FrozenBackbone):
    """Features [N, C, 7, 7] in, float32 features out.

    Args:
        channels: C, from the dataset's ``feature_shape``; None when not yet known (then the
            caller must say ``in_channels`` itself, or use `resolve_backbone`).
        source: the frame backbone that made the features, ``{"name", "args"}`` as the feature
            dataset's ``dataset.json`` records it (None: unknown). Plain data kept in checkpoints,
            so a probe can find the same backbone's features for another frame dataset
            (`embodied_aux.backbones.cache`).

    >>> import torch
    >>> PrecomputedFeatures(channels=8)(torch.ones(3, 8, 7, 7, dtype=torch.float16)).dtype
    torch.float32
    """

    name = "precomputed"
    takes_frames = False

    def __init__(self, channels: int | None = None, source: dict[str, Any] | None = None) -> None:
        args: dict[str, Any] = {} if channels is None else {"channels": int(channels)}
        if source is not None:
            if not isinstance(source, dict) or not isinstance(source.get("name"), str):
                raise ValueError(f"precomputed: source must be {{'name': ..., 'args': {{...}}}}, got {source!r}")
            args["source"] = {"name": source["name"], "args": dict(source.get("args") or {})}
        super().__init__(channels, args)
        self.source = args.get("source")
        self._freeze()

    def forward(self, features: Tensor) -> Tensor:  # type: ignore[override]
        check_features(features, self.name)
        if self.out_channels is not None and features.shape[1] != self.out_channels:
            raise ValueError(f"precomputed: expected {self.out_channels} channels, got {features.shape[1]}")
        return features.detach().float()
