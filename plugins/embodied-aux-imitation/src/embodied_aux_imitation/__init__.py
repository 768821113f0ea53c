"""Behaviour cloning for embodied-aux: the ``imitation`` objective."""
from __future__ import annotations

from embodied_aux_imitation.imitation import ImitationLoss

__all__ = ["ImitationLoss"]
