"""Decoding probes: what a frozen belief encodes (position, heading, rooms, the goal, the visited map).

The planning probe (`embodied_aux.probe`) says how well a representation supports planning; these
probes say what it holds. `run_decode` runs the frozen agent once over the probe tasks' episodes
(`beliefs`), fits linear and MLP decoders of every target in `targets.TARGETS` (`decoders`), and
scores them on held-out houses with the study's intervals (`scores`, `embodied_aux.stats`),
beside an untrained, a memoryless, a constant and a shuffled control. docs/decode.md teaches it.
"""
from __future__ import annotations

from typing import Any

from embodied_aux.decode.result import DecodeResult, EpisodeSums
from embodied_aux.decode.settings import CONTROLS, DECODERS, DecodeSettings
from embodied_aux.decode.targets import TARGETS, Target

__all__ = ["CONTROLS", "DECODERS", "DecodeResult", "DecodeSettings", "EpisodeSums", "TARGETS", "Target", "run_decode"]


def run_decode(*args: Any, **kwargs: Any) -> Any:
    """`embodied_aux.decode.run.run_decode` (imported when called: it needs torch, the rest of this package does not)."""
    from embodied_aux.decode.run import run_decode as run

    return run(*args, **kwargs)
