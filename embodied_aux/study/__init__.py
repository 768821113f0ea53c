"""Studies: sweeps of objectives x seeds run as resumable ``fit`` subprocesses, with tables and charts.

``embodied-aux study --config configs/study/smoke.yaml`` runs one; ``embodied-aux report DIR``
rebuilds its ``results.csv``, ``report.md`` and chart from the finished runs.
"""
from __future__ import annotations

from embodied_aux.study.config import ObjectiveSpec, StudyConfig, validate_config

__all__ = ["ObjectiveSpec", "StudyConfig", "validate_config"]
