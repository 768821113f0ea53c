"""Ye et al. 2021's ObjectNav auxiliary objectives for embodied-aux: ``gid``, ``adp``, ``pbl``."""
from __future__ import annotations

from embodied_aux_ye.adp import ADPLoss, action_histogram
from embodied_aux_ye.gid import GIDLoss
from embodied_aux_ye.pbl import PBLLoss
from embodied_aux_ye.windows import window_actions, window_mask

__all__ = ["ADPLoss", "GIDLoss", "PBLLoss", "action_histogram", "window_actions", "window_mask"]
