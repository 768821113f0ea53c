"""Action-conditional CPC objectives for embodied-aux: ``cpca`` and ``cpca_softmax``."""
from __future__ import annotations

from embodied_aux_cpca.cpca import CPCALoss, sample_negatives
from embodied_aux_cpca.cpca_softmax import CPCASoftmaxLoss
from embodied_aux_cpca.rollout import ActionRollout, FutureTargets, future_targets, sample_queries

__all__ = ["ActionRollout", "CPCALoss", "CPCASoftmaxLoss", "FutureTargets", "future_targets", "sample_negatives", "sample_queries"]
