"""Public API for pretraining objectives: the `AuxLoss` base class and the plugin registry.

Plugins import only from here and from :mod:`embodied_aux.models` (and the data schema).
"""
from __future__ import annotations

from embodied_aux.losses.anchors import AnchorSample, anchor_mean, check_anchor_fraction, sample_anchors
from embodied_aux.losses.base import AgentDims, AuxLoss, action_cross_entropy, check_range, masked_mean
from embodied_aux.losses.registry import (
    ENTRY_POINT_GROUP,
    AUTOLOAD_ENV,
    LossEntry,
    PluginError,
    create_loss,
    discover_losses,
    get_loss_class,
    register_loss,
)

__all__ = [
    "AUTOLOAD_ENV",
    "AgentDims",
    "AnchorSample",
    "AuxLoss",
    "ENTRY_POINT_GROUP",
    "LossEntry",
    "PluginError",
    "action_cross_entropy",
    "anchor_mean",
    "check_anchor_fraction",
    "check_range",
    "create_loss",
    "discover_losses",
    "get_loss_class",
    "masked_mean",
    "register_loss",
    "sample_anchors",
]
