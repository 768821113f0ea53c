"""Temporal-distance objectives for embodied-aux: ``temp_dist`` and ``simple_temp_dist``."""
from __future__ import annotations

from embodied_aux_tempdist.sampling import sample_pairs, sample_past_offsets
from embodied_aux_tempdist.simple_temp_dist import SimpleTempDistLoss
from embodied_aux_tempdist.temp_dist import TempDistLoss

__all__ = ["SimpleTempDistLoss", "TempDistLoss", "sample_pairs", "sample_past_offsets"]
