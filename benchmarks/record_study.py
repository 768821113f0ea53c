"""Write a record of a finished study or demo folder: commit, machine, command, tables, cost.

    python benchmarks/record_study.py demo --command="make demo" --wall_s=2100 --out=docs/records/demo.json

A record is what docs quote figures from (README's demo tables, a study's cost): the figures next to
the code version and the machine that produced them, instead of dates and diaries in prose.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from embodied_aux.study.cost import study_cost  # noqa: E402


def _machine() -> dict[str, Any]:
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": model or platform.processor(), "cores": len(os.sched_getaffinity(0)), "python": platform.python_version(),
            "torch": _version("torch")}


def _version(module: str) -> str:
    try:
        return str(__import__(module).__version__)
    except Exception:
        return ""


def _commit(folder: Path) -> str:
    """The commit of the checkout that holds ``folder`` (the code that produced it), else of this script."""
    try:
        return subprocess.check_output(["git", "rev-parse", "HEAD"], cwd=folder, text=True).strip()
    except (OSError, subprocess.CalledProcessError):
        return ""


def _tables(folder: Path) -> dict[str, list[dict[str, str]]]:
    tables = {}
    for path in sorted(folder.glob("table-*.csv")):
        with path.open(newline="") as fh:
            tables[path.stem.removeprefix("table-")] = list(csv.DictReader(fh))
    return tables


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folder", type=Path, help="a finished study or demo folder")
    p.add_argument("--command", required=True, help="the command that produced it, as typed")
    p.add_argument("--wall_s", type=float, default=None, help="wall time of the whole command (install included)")
    p.add_argument("--note", default="", help="anything a reader of the figures must know (what else ran)")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    if not (args.folder / "study.yaml").is_file():
        p.error(f"{args.folder}: no study.yaml (not a study or demo folder)")
    record = {"schema": "embodied_aux_record", "schema_version": 1, "commit": _commit(args.folder if args.folder.is_dir() else Path(__file__).parent), "machine": _machine(),
              "command": args.command, "wall_s": args.wall_s, "note": args.note,
              "cost": study_cost(args.folder).to_dict(), "tables": _tables(args.folder)}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=1) + "\n")
    print(f"record: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
