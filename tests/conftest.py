"""Shared fixtures: W&B pointed at tmp paths and disabled unless a test asks, a tiny dataset per session."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

WANDB_DIR_VARS = ("WANDB_DIR", "WANDB_DATA_DIR", "WANDB_CACHE_DIR", "WANDB_CONFIG_DIR")


@pytest.fixture(autouse=True)
def _isolated_wandb(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Every W&B directory under a tmp path; W&B disabled unless a test sets WANDB_MODE itself."""
    root = tmp_path_factory.mktemp("wandb")
    for var in WANDB_DIR_VARS:
        monkeypatch.setenv(var, str(root / var.lower()))
    monkeypatch.setenv("WANDB_MODE", os.environ.get("EMBODIED_AUX_TEST_WANDB_MODE", "disabled"))
    monkeypatch.setenv("WANDB_SILENT", "true")
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    return root


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A `tiny` dataset from the embedded simulator, built once per test session (seconds)."""
    from embodied_aux.sim.cli import make_data_main

    out = tmp_path_factory.mktemp("tiny") / "data"
    assert make_data_main(["--preset", "tiny", "--out", str(out), "--workers", "1"]) in (0, None)
    return out
