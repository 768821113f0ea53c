"""`embodied_aux.cpu_memory`: glibc keeps freed memory for the next step; a user's malloc settings win."""
from __future__ import annotations

import os
import platform
import subprocess
import sys
import textwrap

import pytest

from embodied_aux import cpu_memory
from embodied_aux.cpu_memory import MMAP_ENV, MMAP_MAX, MMAP_MAX_ENV, TRIM_ENV, TRIM_THRESHOLD, USER_MALLOC_ENVS, MemorySettings

glibc_only = pytest.mark.skipif(not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc",
                                reason="mallopt's options are glibc's")


@pytest.fixture
def clean_env(monkeypatch: pytest.MonkeyPatch) -> pytest.MonkeyPatch:
    for name in (*USER_MALLOC_ENVS, "GLIBC_TUNABLES"):
        monkeypatch.delenv(name, raising=False)
    return monkeypatch


@glibc_only
def test_it_applies_the_settings_and_exports_them_for_child_processes(clean_env: pytest.MonkeyPatch) -> None:
    assert cpu_memory.keep_freed_heap() is True
    assert os.environ[TRIM_ENV] == str(TRIM_THRESHOLD) and os.environ[MMAP_MAX_ENV] == str(MMAP_MAX) == "0"
    assert MMAP_ENV not in os.environ  # with mmap off its threshold does not matter; not ours to set


@pytest.mark.parametrize("name, value", [(TRIM_ENV, "131072"), (MMAP_ENV, "65536"), (MMAP_MAX_ENV, "65536"),
                                         ("GLIBC_TUNABLES", "glibc.malloc.trim_threshold=131072")])
def test_a_users_malloc_setting_is_left_alone(name: str, value: str, clean_env: pytest.MonkeyPatch) -> None:
    clean_env.setenv(name, value)
    clean_env.setattr(cpu_memory, "_glibc", lambda: pytest.fail("mallopt must not be called"))
    assert cpu_memory.keep_freed_heap() is False
    assert os.environ[name] == value
    assert set(USER_MALLOC_ENVS) - {name} - set(os.environ) == set(USER_MALLOC_ENVS) - {name}  # nothing added


def test_settings_a_parent_exported_count_as_in_effect(clean_env: pytest.MonkeyPatch) -> None:
    """glibc reads MALLOC_*_ when a process starts: a study job started by the command has them."""
    clean_env.setenv(TRIM_ENV, str(TRIM_THRESHOLD))
    clean_env.setenv(MMAP_MAX_ENV, str(MMAP_MAX))
    clean_env.setattr(cpu_memory, "_glibc", lambda: pytest.fail("already in effect: no mallopt"))
    assert cpu_memory.keep_freed_heap() is True


def test_another_c_library_is_a_no_op(clean_env: pytest.MonkeyPatch) -> None:
    clean_env.setattr(cpu_memory, "_glibc", lambda: None)
    assert cpu_memory.keep_freed_heap() is False
    assert not set(USER_MALLOC_ENVS) & set(os.environ)


def test_the_settings_print_as_the_benchmarks_report_them() -> None:
    assert str(MemorySettings(huge_pages=True, heap_kept=False)) == "huge_pages=on heap=default"


@glibc_only
@pytest.mark.parametrize("megabytes", [24, 64])
def test_a_tensor_freed_and_allocated_again_reuses_memory_without_faulting_pages_in(megabytes: int) -> None:
    """The point of the setting: with huge pages on, a 24 MB tensor allocated, filled and freed
    again and again faulted its pages in every time (~525 faults each here), and so did every
    tensor from glibc's mmap threshold up (32 MB at most: a 64 MB one always came from fresh
    pages); with the heap kept and mmap off, later ones reuse earlier ones' memory: 0 faults once
    the heap holds a free block big enough for a 2 MB-aligned tensor (up to ~16 allocations in,
    seen here; glibc's aligned allocations leave the first freed blocks a little too small), so
    it warms up first."""
    script = textwrap.dedent(f"""
        import resource, statistics, torch
        from embodied_aux.cpu_memory import configure_cpu_memory
        print(configure_cpu_memory())
        for _ in range(40):  # the first ones fault their pages in
            torch.empty({megabytes} << 18).fill_(1.0)
        faults = []
        for _ in range(20):
            before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
            torch.empty({megabytes} << 18).fill_(1.0)
            faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
        print(statistics.median(faults))
    """)
    env = {k: v for k, v in os.environ.items() if k not in (*USER_MALLOC_ENVS, "GLIBC_TUNABLES")}
    env["THP_MEM_ALLOC_ENABLE"] = "1"
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=120, check=True)
    settings, faults = done.stdout.split("\n")[:2]
    assert settings == "huge_pages=on heap=kept"
    assert float(faults) < megabytes / 2, f"median {faults} page faults per reused {megabytes} MB tensor ({megabytes // 2} would be one per 2 MB page)"
