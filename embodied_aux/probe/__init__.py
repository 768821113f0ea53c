"""The k-step planning probe: vocabulary, probe network, freeze-and-probe callback, baselines.

Public API (imported lazily, so ``import embodied_aux.probe`` does not import Lightning):

- :class:`KStepVocab`, :func:`step_targets`, :func:`vocab_size` (``probe.vocab``)
- :class:`ProbeNet` (``probe.net``), :class:`ProbeModule` (``probe.module``)
- :func:`run_probe` (``probe.run``), :class:`FreezeAndProbe` (``probe.callback``)
- :func:`compute_baselines`, :func:`fit_baselines`, :func:`score_baselines` (``probe.baselines``)
- :func:`results_table`, :func:`write_results_table` (``probe.table``)
"""
from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "KStepVocab": "embodied_aux.probe.vocab",
    "step_targets": "embodied_aux.probe.vocab",
    "vocab_size": "embodied_aux.probe.vocab",
    "ProbeNet": "embodied_aux.probe.net",
    "ProbeModule": "embodied_aux.probe.module",
    "run_probe": "embodied_aux.probe.run",
    "FreezeAndProbe": "embodied_aux.probe.callback",
    "compute_baselines": "embodied_aux.probe.baselines",
    "fit_baselines": "embodied_aux.probe.baselines",
    "score_baselines": "embodied_aux.probe.baselines",
    "results_table": "embodied_aux.probe.table",
    "write_results_table": "embodied_aux.probe.table",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'embodied_aux.probe' has no attribute {name!r}")
