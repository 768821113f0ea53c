"""Trajectory format, shard I/O and the Lightning data module.

The public names are imported lazily (``embodied_aux.data.schema`` needs no torch), so a command
line that only reads the action names or the task list starts without importing torch.
"""
from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "PAD_ACTION": "embodied_aux.data.batch",
    "TrajectoryBatch": "embodied_aux.data.batch",
    **{name: "embodied_aux.data.schema" for name in ("ACTION_NAMES", "DONE", "MOVE_ACTIONS", "NUM_ACTIONS", "SUBDONE", "TASKS", "Action")},
}
__all__ = ["ACTION_NAMES", "Action", "DONE", "MOVE_ACTIONS", "NUM_ACTIONS", "PAD_ACTION", "SUBDONE", "TASKS", "TrajectoryBatch"]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'embodied_aux.data' has no attribute {name!r}")
