"""The study's closed-loop evaluations: one ``evaluate`` job per probe it trains, and their results.

With an ``evaluate:`` section (`EvaluateSpec`) the study adds, beside the jobs it plans anyway:

- one job per (objective, seed, task) probe trained inside a ``fit`` run, and per (seed, task)
  end-to-end probe: ``python -m embodied_aux.study.jobs evaluate --source=RUN/run.json ...``, which
  runs only after that run finished (`Job.after`) and reads the probe's final weights from what the
  run recorded;
- the reference policies (``expert``, ``random``, ``move_ahead``) once per task.

Each job owns ``OUT/runs/evaluate/NAME/`` (its ``evaluate.json``, ``log.txt``, ``job.json``). The
jobs the study planned without the section are untouched: same names, directories, commands and
fingerprints (tested), so adding the section to a running study only adds these jobs.

Reading: `collect_evaluations` puts each `EvalResult` beside the `ResultRow` of the probe it
rolled out (``success``, ``spl`` and their CIs in ``results.csv``); `closed_loop_interval`
combines a row's seeds on the same episodes (`embodied_aux.stats`, definitions 3 and 4).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from embodied_aux.artifacts import END_TO_END
from embodied_aux.errors import UserError
from embodied_aux.study.config import EvaluateSpec, StudyConfig
from embodied_aux.study.plan import Job, config_hash, fit_config, jobs_prefix

if TYPE_CHECKING:
    from embodied_aux.evaluate.result import EvalResult
    from embodied_aux.stats import Interval
    from embodied_aux.study.collect import StudyResults

__all__ = ["EVALUATE_DIR", "CLOSED_LOOP_METRICS", "ClosedLoop", "add_evaluate_jobs", "closed_loop_interval",
           "collect_evaluations", "evaluate_dir_name", "plan_evaluate_jobs", "read_eval_json"]

#: folder under ``OUT/runs`` that holds every evaluation's own folder
EVALUATE_DIR = "evaluate"
#: the closed-loop metrics the study reports beside acc3 (each with its CI)
CLOSED_LOOP_METRICS = ("success", "spl")


def evaluate_dir_name(row: str, task: str, seed: int | None = None, probe_seed: int | None = None) -> str:
    """``LABEL-sSEED-TASK`` for a probe (``-pP`` when its probe seed is not the run's), ``POLICY-TASK``
    for a reference policy: unique, since labels and policies never contain ``-sN-`` both ways."""
    if seed is None:
        return f"{row}-{task}"
    tail = "" if probe_seed is None or probe_seed == seed else f"-p{probe_seed}"
    return f"{row}-s{seed}-{task}{tail}"


def _common_args(cfg: StudyConfig, spec: EvaluateSpec, data_root: Path, task: str, run_dir: Path, name: str) -> list[str]:
    argv = [f"--data.root={data_root}", f"--task={task}", f"--split={spec.split}", f"--mode={spec.mode}",
            f"--max_steps={spec.max_steps}", f"--accelerator={cfg.trainer.get('accelerator', 'cpu')}",
            f"--wandb.project={cfg.wandb.project}", f"--wandb.group={cfg.group}", f"--wandb.name={name}",
            f"--out={run_dir}"]
    if spec.episodes is not None:
        argv.insert(2, f"--episodes={spec.episodes}")
    return argv


def _spec_key(spec: EvaluateSpec) -> list[Any]:
    """What of the section changes an evaluation's result (not ``seeds``/``policies``: which jobs exist)."""
    return [spec.episodes, spec.split, spec.mode, spec.max_steps]


def plan_evaluate_jobs(cfg: StudyConfig, out: Path, data_root: Path, jobs: list[Job]) -> list[Job]:
    """The evaluate jobs of ``cfg`` for the probe-training ``jobs`` already planned (empty when the
    section is absent or off). ``data_root`` is the frame dataset (its recorded simulator settings)."""
    spec = cfg.evaluation()
    if spec is None:
        return []
    runs = out / "runs"
    prefix = jobs_prefix(cfg)
    seeds = set(cfg.seeds if spec.seeds is None else spec.seeds)
    by_name = {j.name: j for j in jobs}
    planned: list[Job] = []

    def add(dir_name: str, argv: list[str], fingerprint: list[Any], after: list[str], task: str) -> None:
        name = f"evaluate-{dir_name}"
        run_dir = runs / EVALUATE_DIR / dir_name
        command = prefix + ["evaluate", *argv, *_common_args(cfg, spec, data_root, task, run_dir, name)]
        planned.append(Job(name, "evaluate", run_dir, command, fingerprint=config_hash(fingerprint + _spec_key(spec)),
                           after=after))

    for policy in spec.policies:
        for task in cfg.tasks:
            add(evaluate_dir_name(policy, task), [f"--policy={policy}"], ["reference", policy, task], [], task)
    for seed in cfg.seeds:
        if seed not in seeds:
            continue
        e2e = by_name.get(f"end_to_end-s{seed}")
        if e2e is not None and e2e.kind == "end_to_end":
            for task in cfg.tasks:
                add(evaluate_dir_name(END_TO_END, task, seed), [f"--source={e2e.run_dir / 'probe.json'}", f"--probe_seed={seed}"],
                    ["probe", e2e.fingerprint, task, seed], [e2e.name], task)
        for i, obj in enumerate(cfg.objectives):
            fit = by_name.get(f"{obj.display_label()}-s{seed}")
            if fit is None or fit.kind != "fit":
                continue
            probe = fit_config(cfg, i, seed, fit.run_dir, data_root).get("probe") or {}
            for task in probe.get("tasks") or cfg.tasks:
                for ps in probe.get("seeds") or [seed]:
                    add(evaluate_dir_name(obj.display_label(), task, seed, ps),
                        [f"--source={fit.run_dir / 'run.json'}", f"--probe_seed={ps}"],
                        ["probe", fit.fingerprint, task, ps], [fit.name], task)
    return planned


def add_evaluate_jobs(jobs: list[Job], evaluations: list[Job]) -> list[Job]:
    """``jobs`` with each evaluation placed right after the last job it waits for (the reference
    policies after the baselines, else first), so that an interrupted study has the closed-loop
    numbers of its first seeds; the order of ``jobs`` among themselves is kept."""
    out = list(jobs)
    for ev in evaluations:
        names = [j.name for j in out]
        if ev.after:
            at = max(names.index(n) for n in ev.after) + 1
        else:
            at = names.index("baselines") + 1 if "baselines" in names else 0
        while at < len(out) and out[at].kind == "evaluate":  # keep the evaluations of one run in plan order
            at += 1
        out.insert(at, ev)
    return out


# ------------------------------------------------------------------------------------------------ reading


def read_eval_json(path: Path) -> EvalResult | None:
    """The `EvalResult` in ``path``, None while it does not exist (a one-line `UserError` when malformed)."""
    from embodied_aux.evaluate.result import EvalResult

    if not path.exists():
        return None
    return EvalResult.from_json(path)


@dataclass
class ClosedLoop:
    """The study's closed-loop results: its ``evaluate`` section and every finished evaluation.

    Attributes:
        spec: the section as ``study.yaml`` records it (None: the study does not evaluate).
        probes: ``(label, seed, probe_seed, task)`` -> the evaluation of that probe.
        references: ``(policy, task)`` -> the evaluation of a reference policy.
    """

    spec: EvaluateSpec | None = None
    probes: dict[tuple[str, int, int, str], EvalResult] = field(default_factory=dict)
    references: dict[tuple[str, str], EvalResult] = field(default_factory=dict)

    @property
    def active(self) -> bool:
        return self.spec is not None and self.spec.active

    def of(self, label: str, task: str) -> list[Any]:
        """The evaluations of a row's probes on a task, one per seed, in seed order."""
        found = [(k[1], k[2], v) for k, v in self.probes.items() if k[0] == label and k[3] == task]
        return [v for _, _, v in sorted(found, key=lambda t: (t[0], t[1]))]


def _spec_from(data: Any) -> EvaluateSpec | None:
    if not isinstance(data, dict):
        return None
    known = {k: v for k, v in data.items() if k in EvaluateSpec.__dataclass_fields__}
    try:
        return EvaluateSpec(**known)
    except TypeError:
        return None


def collect_evaluations(res: StudyResults, out: Path, study: dict[str, Any]) -> ClosedLoop:
    """Read the study's finished evaluations, fill the closed-loop cells of ``res.rows`` and note
    the evaluations still missing in ``res.incomplete``; also stored as ``res.closed_loop``."""
    from embodied_aux.study.collect import _job_status

    loop = ClosedLoop(_spec_from(study.get("evaluate")))
    res.closed_loop = loop
    if not loop.active:
        return loop
    spec = loop.spec
    assert spec is not None
    base = out / "runs" / EVALUATE_DIR
    seeds = set(res.seeds if spec.seeds is None else spec.seeds)

    def read(name: str) -> Any:
        path = base / name / "evaluate.json"
        try:
            ev = read_eval_json(path)
        except UserError:
            ev = None
        if ev is None:
            res.incomplete.append((f"evaluate-{name}", _job_status(base / name), str(base / name / "log.txt")))
        return ev

    for policy in spec.policies:
        for task in res.tasks:
            ev = read(evaluate_dir_name(policy, task))
            if ev is not None:
                loop.references[(policy, task)] = ev
    for row in res.rows:
        if row.kind not in ("objective", "end_to_end") or row.seed is None or row.seed not in seeds:
            continue
        probe_seed = row.probe_seed if row.probe_seed is not None else row.seed
        ev = read(evaluate_dir_name(row.label, row.task, row.seed, probe_seed))
        if ev is None:
            continue
        loop.probes[(row.label, row.seed, probe_seed, row.task)] = ev
        for m in CLOSED_LOOP_METRICS:
            iv = ev.summary[m]
            setattr(row, m, iv.mean)
            setattr(row, f"{m}_ci_low", iv.low)
            setattr(row, f"{m}_ci_high", iv.high)
    return loop


def closed_loop_interval(res: StudyResults, label: str, task: str, metric: str = "success") -> Interval | None:
    """A probed row's closed-loop ``metric`` on ``task``, its seeds combined by their mean on the
    same episodes, with the 95 % CI over episodes (`embodied_aux.stats.mean_ci`, definitions 3 and
    4); None when none of its seeds was evaluated. Seeds evaluated on other episodes than the first
    seed's (the section changed in between) are a `UserError`."""
    import numpy as np

    from embodied_aux.stats import mean_ci

    loop: ClosedLoop | None = getattr(res, "closed_loop", None)
    evs = [e for e in (loop.of(label, task) if loop is not None else []) if e.episodes]
    if not evs:
        return None
    keys = [o.key for o in evs[0].episodes]
    for e in evs[1:]:
        if [o.key for o in e.episodes] != keys:
            raise UserError(f"{label} on {task}: its seeds were evaluated on different episodes; delete "
                            f"runs/{EVALUATE_DIR}/{label}-s*-{task} and rerun the study to evaluate them alike")
    return mean_ci(np.array([[float(getattr(o, metric)) for o in e.episodes] for e in evs]))
