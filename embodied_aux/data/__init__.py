"""Trajectory format, shard I/O and the Lightning data module."""
from __future__ import annotations

from embodied_aux.data.batch import PAD_ACTION, TrajectoryBatch
from embodied_aux.data.schema import ACTION_NAMES, DONE, MOVE_ACTIONS, NUM_ACTIONS, SUBDONE, TASKS, Action

__all__ = ["ACTION_NAMES", "Action", "DONE", "MOVE_ACTIONS", "NUM_ACTIONS", "PAD_ACTION", "SUBDONE", "TASKS", "TrajectoryBatch"]
