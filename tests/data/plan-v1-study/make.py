"""Make this folder with the study code of the commit whose jobs were command lines with
fingerprints of hand-picked fields, and whose plan on disk was version 1 (7ceea75):

    git archive 7ceea75 embodied_aux | tar -x -C /tmp/plan-v1
    PYTHONPATH=/tmp/plan-v1 WANDB_MODE=disabled python tests/data/plan-v1-study/make.py /tmp/work

``study/``: what a fake run (`embodied_aux.study.testing`) of the study of
``tests/data/legacy-study/make.py`` left that a resume and a report read: ``study.yaml``,
``jobs.json``, ``stages.json``, ``bench.json``, every job's ``job.json``, result file, ``run.yaml``
and per-episode sums, and the report that code wrote (``report.md``, ``results.csv``,
``findings.json``), which today's code must write byte for byte.
"""
import importlib.util
import shutil
import sys
from pathlib import Path

from embodied_aux.study.cli import run_study

HERE = Path(__file__).resolve().parent
KEEP = {"job.json", "run.json", "probe.json", "baselines.json", "evaluate.json", "decode.json", "run.yaml", "sums.npz"}
TOP = ("study.yaml", "jobs.json", "stages.json", "bench.json", "report.md", "results.csv", "findings.json")


def legacy_config():
    spec = importlib.util.spec_from_file_location("legacy_study_make", HERE.parent / "legacy-study" / "make.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.config


def main(work: Path) -> None:
    cfg = legacy_config()(work / "study", [sys.executable, "-m", "embodied_aux.study.testing"])
    assert run_study(cfg, log=lambda m: None) == 0
    dest = HERE / "study"
    shutil.rmtree(dest, ignore_errors=True)
    dest.mkdir()
    for name in TOP:
        shutil.copy(Path(cfg.out) / name, dest / name)
    for p in sorted((Path(cfg.out) / "runs").rglob("*")):
        if p.is_file() and p.name in KEEP:
            (dest / p.relative_to(cfg.out)).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(p, dest / p.relative_to(cfg.out))


if __name__ == "__main__":
    main(Path(sys.argv[1]))
