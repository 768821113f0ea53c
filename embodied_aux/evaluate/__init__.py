"""Closed-loop evaluation: run probed policies in the embedded world (success, SPL, steps, collisions).

The probe measures offline 3-step accuracy against the expert's actions on recorded episodes;
this package runs the same trained probe as a policy in the simulator, on the very houses, starts
and goals of a dataset's split, and scores what it achieves (see docs/evaluate.md).

Public API (imported lazily, so ``import embodied_aux.evaluate`` does not import torch):

- :func:`run_evaluate` (``evaluate.run``): options -> :class:`EvalResult`, ``evaluate.json``, W&B
- :class:`EvalResult`, :class:`EpisodeOutcome`, :class:`Interval` (``evaluate.result``)
- :func:`split_episodes`, :func:`dataset_settings` (``evaluate.episodes``)
- :func:`rollout` (``evaluate.rollout``); the policies (``evaluate.policies``)
"""
from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "run_evaluate": "embodied_aux.evaluate.run",
    "EvalResult": "embodied_aux.evaluate.result",
    "EpisodeOutcome": "embodied_aux.evaluate.result",
    "Interval": "embodied_aux.evaluate.result",
    "markdown_table": "embodied_aux.evaluate.result",
    "split_episodes": "embodied_aux.evaluate.episodes",
    "dataset_settings": "embodied_aux.evaluate.episodes",
    "rollout": "embodied_aux.evaluate.rollout",
    "ProbePolicy": "embodied_aux.evaluate.policies",
    "ExpertPolicy": "embodied_aux.evaluate.policies",
    "RandomPolicy": "embodied_aux.evaluate.policies",
    "MoveAheadPolicy": "embodied_aux.evaluate.policies",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'embodied_aux.evaluate' has no attribute {name!r}")
