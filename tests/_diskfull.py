"""Run commands on a small, nearly full tmpfs (issue #32's disk-full cases), as a test helper.

``python tests/_diskfull.py SPEC.json``, run inside a private mount namespace (``unshare -rm``),
mounts a tmpfs of ``size_kb`` at ``mount``, fills it with a filler file until ``free_kb`` are
left, runs each step's command (``unfill: true`` first removes the filler: "a rerun with space"),
and prints one JSON line: per step the exit code, stderr, and every file left on the tmpfs with
its size (and, for ``.ckpt`` files, whether they load). The tmpfs vanishes with the namespace, so
everything the test checks is measured in here.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

FILLER = ".filler"


def _fill(mount: Path, free_kb: int) -> None:
    free = shutil.disk_usage(mount).free - free_kb * 1024
    with open(mount / FILLER, "wb") as fh:
        block = b"\0" * (1 << 16)
        while free > 0:
            n = min(free, len(block))
            try:
                fh.write(block[:n])
                fh.flush()
            except OSError:
                break
            free -= n


def _files(mount: Path) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for p in sorted(mount.rglob("*")):
        if p.is_file() and p.name != FILLER:
            entry: dict[str, Any] = {"size": p.stat().st_size}
            if p.suffix == ".ckpt":
                import torch

                try:
                    torch.load(p, map_location="cpu", weights_only=True)
                    entry["loads"] = True
                except Exception:
                    entry["loads"] = False
            out[str(p.relative_to(mount))] = entry
    return out


def main(spec_path: str) -> int:
    spec = json.loads(Path(spec_path).read_text())
    mount = Path(spec["mount"])
    mount.mkdir(parents=True, exist_ok=True)
    subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={spec['size_kb']}k", "tmpfs", str(mount)], check=True)
    _fill(mount, spec["free_kb"])
    steps = []
    for step in spec["steps"]:
        if step.get("unfill"):
            (mount / FILLER).unlink(missing_ok=True)
        proc = subprocess.run(step["argv"], capture_output=True, text=True, timeout=step.get("timeout", 300),
                              cwd=step.get("cwd"), env={**os.environ, **step.get("env", {})})
        steps.append({"rc": proc.returncode, "stderr": proc.stderr, "files": _files(mount)})
    print(json.dumps({"steps": steps}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1]))
