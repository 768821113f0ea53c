"""Hindsight goal-conditioned objectives for embodied-aux: ``hindsight_obs`` and ``hindsight_traj``."""
from __future__ import annotations

from embodied_aux_hindsight.hindsight_obs import HindsightObsLoss
from embodied_aux_hindsight.hindsight_traj import HindsightTrajLoss
from embodied_aux_hindsight.sampling import GOAL_DIM, sample_future_steps, sample_window_lengths

__all__ = ["GOAL_DIM", "HindsightObsLoss", "HindsightTrajLoss", "sample_future_steps", "sample_window_lengths"]
