"""Shared fixtures: W&B pointed at tmp paths and disabled unless a test asks, the memory settings'
environment restored after every test, a tiny dataset per session, the benchmark scripts as modules."""
from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path
from types import ModuleType
from typing import Callable, Iterator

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


@pytest.fixture(autouse=True)
def _restored_memory_env() -> Iterator[None]:
    """Put back the variables `embodied_aux.cpu_memory` exports (huge pages, glibc's heap settings).

    An in-process ``main()`` (or ``configure_cpu_memory()``) exports them for its children, and
    ``monkeypatch.delenv(name, raising=False)`` records nothing for a variable that was absent,
    so without this they leaked into every later test's subprocesses.
    """
    from embodied_aux.cpu_memory import THP_ENV, USER_MALLOC_ENVS

    names = (THP_ENV, *USER_MALLOC_ENVS)
    saved = {name: os.environ.get(name) for name in names}
    yield
    for name, value in saved.items():
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A `tiny` dataset from the embedded simulator, built once per test session (seconds)."""
    from embodied_aux.sim.cli import make_data_main

    out = tmp_path_factory.mktemp("tiny") / "data"
    assert make_data_main(["--preset", "tiny", "--out", str(out), "--workers", "1"]) in (0, None)
    return out


@pytest.fixture(scope="module")
def load_benchmark() -> Iterator[Callable[[str], ModuleType]]:
    """``load_benchmark("bench_losses")``: ``benchmarks/bench_losses.py`` imported as a module (it is
    a script, not part of the package), registered in ``sys.modules`` while the test module runs
    (dataclasses look their module up) and removed after."""
    loaded: list[str] = []

    def load(name: str) -> ModuleType:
        path = Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py"
        spec = importlib.util.spec_from_file_location(name, path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        loaded.append(name)
        spec.loader.exec_module(module)
        return module

    yield load
    for name in loaded:
        sys.modules.pop(name, None)
