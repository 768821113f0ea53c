"""A reduced study's cost: per kind of job frames, CPU-seconds, wall time and utilization; the utilization last.

Runs ``embodied-aux study`` on a small config (default ``configs/study/smoke.yaml``: the ``tiny``
dataset, tiny budgets) into a fresh folder, with the study's own bench stage (the bare training
step timed on the study's settings, `embodied_aux.study.bench`), then prints the study's cost
table (`embodied_aux.study.cost`), its verdicts against the cost targets, and as its last line
``utilization=0.NN``: the bench step's CPU-seconds for every frame the study trained over every
CPU-second the study spent (stages, baselines and evaluations included).

    python benchmarks/bench_study.py [--config configs/study/smoke.yaml] [--out DIR] [--keep] [STUDY OPTIONS ...]
    python benchmarks/bench_study.py --data.root=/tmp/tiny --objectives='[{loss: imitation}]' --parallel=2

Any other option goes to the study (``--data.root`` reuses a dataset; without it the config's
preset is generated, which is counted as the ``data`` stage). An existing ``--out`` resumes: its
finished jobs are not rerun, so their figures are of the earlier run. On a tiny study start-up
and evaluation dominate; the figures say where a real study's fixed costs come from, not what it
reaches. Exit 1 when the utilization could not be measured (the last line then reads ``nan``).
``--record [PATH]`` writes the run's record (`records`): ``figures.cost`` is the study's cost
(`embodied_aux.study.cost`, per kind and in total), ``figures.utilization`` its last line.
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from embodied_aux.study.cost import COST_HEADER, study_cost  # noqa: E402
from records import add_record_option, recording  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=REPO / "configs" / "study" / "smoke.yaml")
    ap.add_argument("--out", type=Path, default=None, help="study folder (default: a fresh temporary one, removed unless --keep)")
    ap.add_argument("--keep", action="store_true", help="keep the temporary study folder")
    add_record_option(ap)
    args, study_args = ap.parse_known_args(argv)
    if not args.config.is_file():
        ap.error(f"--config: {args.config} is not a file")
    from embodied_aux.study.cli import parse_study_args

    out = args.out or Path(tempfile.mkdtemp(prefix="bench-study-"))
    cfg, extras = parse_study_args(["--config", str(args.config), *study_args, f"--out={out}"], prog="bench_study.py")
    try:
        with recording("bench_study", argv, args.record) as rec:
            return _run(cfg, extras, out, rec.figures)
    finally:
        if args.out is None and not args.keep:
            shutil.rmtree(out, ignore_errors=True)


def _run(cfg: Any, extras: dict[str, Any], out: Path, figures: dict[str, Any]) -> int:
    from embodied_aux.study.cli import run_parsed_study

    code = run_parsed_study(cfg, extras | {"no_report": True}, log=lambda m: print(m, flush=True), command="bench_study.py")
    if code == 130:
        return code
    cost = study_cost(out)
    print("  ".join(COST_HEADER))
    for row in cost.table():
        print("  ".join(row))
    for line in cost.summary_lines():
        print(line)
    util = cost.total.utilization
    if code != 0:
        print(f"bench_study.py: some jobs failed (see {out}/study.log); the figures count the finished ones", file=sys.stderr)
    print(f"utilization={'nan' if util is None else f'{util:.2f}'}")
    figures.update({"cost": cost.to_dict(), "utilization": util})
    return 0 if util is not None and code == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
