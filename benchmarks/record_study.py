"""Write a record of a finished study or demo folder: commit, date, machine, command, tables, cost.

    python benchmarks/record_study.py demo --command="make demo" --wall_s=1029 --out=benchmarks/results/studies/demo.json

A record is what docs quote figures from (the README's demo and results tables, a study's cost in
docs/reproduce.md): the figures next to the code version and the machine that produced them
(`records`). ``benchmarks/render_docs.py`` renders the docs' tables from them.
"""
from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from embodied_aux.study.cost import study_cost  # noqa: E402
from records import RESULTS, UNKNOWN, commit, machine, make_record, write_record  # noqa: E402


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
    p.add_argument("--threads", type=int, default=None, help="torch threads of the study's jobs (default: unknown)")
    p.add_argument("--note", default="", help="anything a reader of the figures must know (what else ran)")
    p.add_argument("--out", type=Path, default=None, help="the record (default: benchmarks/results/studies/FOLDER_NAME.json)")
    args = p.parse_args(argv)
    if not (args.folder / "study.yaml").is_file():
        p.error(f"{args.folder}: no study.yaml (not a study or demo folder)")
    info = machine() | {"threads": args.threads if args.threads is not None else UNKNOWN}  # the jobs' threads, not this process's
    record = make_record("study", args.command, {"wall_s": args.wall_s, "cost": study_cost(args.folder).to_dict(),
                                                 "tables": _tables(args.folder)},
                         note=args.note, machine_info=info, commit_sha=commit(args.folder))
    print(f"record: {write_record(record, args.out or RESULTS / 'studies' / f'{args.folder.resolve().name}.json')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
