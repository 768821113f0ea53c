"""Dynamics objectives for embodied-aux: ``inv_dyn``, ``simple_inv_dyn``, ``fwd_dyn``, ``simple_fwd_dyn``."""
from __future__ import annotations

from embodied_aux_dynamics.fwd_dyn import FwdDynLoss
from embodied_aux_dynamics.inv_dyn import InvDynLoss
from embodied_aux_dynamics.sampling import next_step_mask, subsample_mask
from embodied_aux_dynamics.simple_fwd_dyn import SimpleFwdDynLoss
from embodied_aux_dynamics.simple_inv_dyn import SimpleInvDynLoss

__all__ = ["FwdDynLoss", "InvDynLoss", "SimpleFwdDynLoss", "SimpleInvDynLoss", "next_step_mask", "subsample_mask"]
