"""Make this folder with the study code of the commit before the plan on disk (1c4a009):

    git archive 1c4a009 embodied_aux | tar -x -C /tmp/legacy
    PYTHONPATH=/tmp/legacy WANDB_MODE=disabled python tests/data/legacy-study/make.py /tmp/work

``plan.json``: that planner's jobs for the study below (interpreter as PYTHON, folders /OUT and
/DATA); ``study/``: what a fake run of it (`embodied_aux.study.testing`) left that a resume
reads: ``study.yaml`` and every job's ``job.json``, result file and ``run.yaml``. The study is
read by `tests.test_study_legacy.legacy_config` from `config` below.
"""
import json
import shutil
import sys
from pathlib import Path

from embodied_aux.study.cli import run_study
from embodied_aux.study.config import DecodeSpec, EvaluateSpec, ObjectiveSpec, StudyConfig
from embodied_aux.study.plan import plan_jobs

HERE = Path(__file__).resolve().parent
KEEP = {"job.json", "run.json", "probe.json", "baselines.json", "evaluate.json", "decode.json", "run.yaml"}


def config(out: Path, runner: list[str] | None) -> StudyConfig:
    cfg = StudyConfig(name="legacy", out=str(out), runner=runner, embed=False, seeds=[0, 1],
                      objectives=[ObjectiveSpec("imitation"), ObjectiveSpec("cpca", {"horizon": 4}, ["objectnav"])],
                      evaluate=EvaluateSpec(episodes=4, seeds=[0]), decode=DecodeSpec(seeds=[1]))
    cfg.data.preset = "tiny"
    cfg.wandb.mode = "disabled"
    cfg.probe.budgets = [1000]
    cfg.probe.budget_seeds = [0]
    return cfg


def main(work: Path) -> None:
    out = Path("/OUT")
    jobs = plan_jobs(config(out, None), out, Path("/DATA/features"), frames_root=Path("/DATA"))
    norm = lambda t: t.replace(sys.executable, "PYTHON")  # noqa: E731
    (HERE / "plan.json").write_text(json.dumps(
        [{"name": j.name, "kind": j.kind, "run_dir": str(j.run_dir), "command": [norm(c) for c in j.command],
          "files": {k: norm(v) for k, v in j.files.items()}, "fingerprint": j.fingerprint, "after": j.after} for j in jobs], indent=1) + "\n")
    cfg = config(work / "study", [sys.executable, "-m", "embodied_aux.study.testing"])
    assert run_study(cfg, log=lambda m: None) == 0
    dest = HERE / "study"
    shutil.rmtree(dest, ignore_errors=True)
    dest.mkdir()
    shutil.copy(Path(cfg.out) / "study.yaml", dest / "study.yaml")
    for p in sorted((Path(cfg.out) / "runs").rglob("*")):
        if p.is_file() and p.name in KEEP:
            (dest / p.relative_to(cfg.out)).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(p, dest / p.relative_to(cfg.out))


if __name__ == "__main__":
    main(Path(sys.argv[1]))
