"""The study's closed-loop evaluations: one ``evaluate`` job per probe it trains, and their results.

With an ``evaluate:`` section (`EvaluateSpec`) the study adds, beside the jobs it plans anyway:

- one job per (objective, seed, task) probe trained inside a ``fit`` run, and per (seed, task)
  end-to-end probe: ``embodied-aux evaluate --config=evaluate.yaml`` (``source: RUN/run.json``), which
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
from embodied_aux.study.config import EvaluateSpec, StudyConfig
from embodied_aux.study.job import Job, insert_after_sources, owned_job, run_name
from embodied_aux.study.kinds import EVALUATE

if TYPE_CHECKING:
    from embodied_aux.evaluate.result import EvalResult
    from embodied_aux.stats import Interval
    from embodied_aux.study.resultset import StudyResults

__all__ = ["EVALUATE_DIR", "CLOSED_LOOP_METRICS", "ClosedLoop", "add_evaluate_jobs", "closed_loop_interval",
           "closed_loop_section", "closed_loop_table", "collect_evaluations", "evaluate_dir_name", "plan_evaluate_jobs",
           "rank_correlations", "read_eval_json"]

#: folder under ``OUT/runs`` that holds every evaluation's own folder
EVALUATE_DIR = "evaluate"
#: the closed-loop metrics the study reports beside acc3 (each with its CI)
CLOSED_LOOP_METRICS = ("success", "spl")


def evaluate_dir_name(row: str, task: str, seed: int | None = None, probe_seed: int | None = None) -> str:
    """The folder (and, with ``evaluate-`` before it, the job name) of one evaluation:
    ``LABEL-sSEED-TASK`` for a probe (``-pP`` after it when its probe seed is not the run's), and
    ``POLICY-TASK`` for a reference policy."""
    if seed is None:
        return f"{row}-{task}"
    tail = "" if probe_seed is None or probe_seed == seed else f"-p{probe_seed}"
    return f"{row}-s{seed}-{task}{tail}"


def plan_evaluate_jobs(cfg: StudyConfig, out: Path, data_root: Path, jobs: list[Job]) -> list[Job]:
    """The evaluate jobs of ``cfg`` for the probe-training ``jobs`` already planned (empty when the
    section is absent or off). ``data_root`` is the frame dataset (its recorded simulator settings)."""
    spec = cfg.evaluation()
    if spec is None:
        return []
    runs = out / "runs"
    seeds = set(cfg.seeds if spec.seeds is None else spec.seeds)
    by_name = {j.name: j for j in jobs}
    planned: list[Job] = []

    def add(dir_name: str, task: str, rolled: dict[str, Any], source: Job | None, tags: dict[str, Any]) -> None:
        name = f"evaluate-{dir_name}"
        run_dir = runs / EVALUATE_DIR / dir_name
        config = EVALUATE.config(cfg, spec, data_root, task, run_dir, name, rolled)
        if source is None:
            legacy = EVALUATE.legacy_fingerprint(spec, task, policy=rolled["policy"])
        else:  # the source's fingerprint as that code computed it
            legacy = EVALUATE.legacy_fingerprint(spec, task, source_fingerprint=(source.legacy_fingerprints or (source.fingerprint,))[0],
                                                 probe_seed=rolled["probe_seed"])
        planned.append(owned_job(EVALUATE, cfg, name, run_dir, config, after=(source.name,) if source else (),
                                 upstream=(source.fingerprint,) if source else (), legacy=legacy,
                                 tags={**tags, "task": task, **({"source": source.name} if source else {})}))

    for policy in spec.policies:
        for task in cfg.tasks:
            add(evaluate_dir_name(policy, task), task, {"policy": policy}, None, {"row": policy})
    for seed in cfg.seeds:
        if seed not in seeds:
            continue
        e2e = by_name.get(run_name(END_TO_END, seed))
        if e2e is not None and e2e.kind == "end_to_end":
            for task in cfg.tasks:
                add(evaluate_dir_name(END_TO_END, task, seed), task, {"source": str(e2e.result_path), "probe_seed": seed}, e2e,
                    {"row": END_TO_END, "seed": seed, "probe_seed": seed})
        for obj in cfg.objectives:
            fit = by_name.get(run_name(obj.display_label(), seed))
            if fit is None or fit.kind != "fit":
                continue
            probe = fit.config.get("probe") or {}  # fit_overrides included
            for task in probe.get("tasks") or cfg.tasks:
                for ps in probe.get("seeds") or [seed]:
                    add(evaluate_dir_name(obj.display_label(), task, seed, ps), task,
                        {"source": str(fit.result_path), "probe_seed": ps}, fit,
                        {"row": obj.display_label(), "seed": seed, "probe_seed": ps})
    return planned


def add_evaluate_jobs(jobs: list[Job], evaluations: list[Job]) -> list[Job]:
    """``jobs`` with each evaluation placed right after the last job it waits for (the reference
    policies after the baselines, else first), so that an interrupted study has the closed-loop
    numbers of its first seeds; the order of ``jobs`` among themselves is kept."""
    return insert_after_sources(jobs, evaluations, follow=("evaluate",))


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


def collect_evaluations(res: StudyResults, out: Path) -> ClosedLoop:
    """Read the finished evaluations of the study in ``out`` (its plan's ``evaluate`` jobs), fill
    the closed-loop cells of ``res.rows`` (``success``, ``spl`` and their CIs), note the evaluations
    still missing in ``res.incomplete``, and keep the lot as ``res.closed_loop``. A study without an
    active ``evaluate`` section gets an empty `ClosedLoop` and unchanged rows."""
    loop = ClosedLoop(res.config.evaluate if res.config is not None else None)
    res.closed_loop = loop
    if not loop.active:
        return loop
    spec = loop.spec
    assert spec is not None
    seeds = set(res.seeds if spec.seeds is None else spec.seeds)
    evaluations = [j for j in res.plan if j.kind == "evaluate"]

    def read(job: Any) -> EvalResult | None:
        ev = job.read(out)
        if ev is None:
            res.note_missing(job.name, job.run_dir(out))
        return ev

    for job in evaluations:
        if job.tag("seed") is None:  # a reference policy
            ev = read(job)
            if ev is not None:
                loop.references[(job.tag("row"), job.tag("task"))] = ev
    probes = {(j.tag("row"), j.tag("seed"), j.tag("probe_seed"), j.tag("task")): j for j in evaluations if j.tag("seed") is not None}
    for row in res.rows:
        if row.kind not in ("objective", "end_to_end") or row.seed is None or row.seed not in seeds:
            continue
        probe_seed = row.probe_seed if row.probe_seed is not None else row.seed
        job = probes.get((row.label, row.seed, probe_seed, row.task))
        ev = read(job) if job is not None else None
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
    """A probed row's closed-loop ``metric`` on ``task``, its evaluated seeds combined by their mean
    on the same episodes, with its 95 % two-level CI over those seeds and the episodes' houses
    (`embodied_aux.stats.hierarchical_accuracy_ci`, definition 7: a per-episode value is an
    accuracy with one scored unit); None when none of its seeds was evaluated. Seeds evaluated on different episodes (the
    section changed in between, and only some were rerun) cannot be paired: the mean of their means,
    without an interval (NaN ends)."""
    import numpy as np

    from embodied_aux.stats import hierarchical_accuracy_ci

    loop = res.closed_loop
    evs = [e for e in (loop.of(label, task) if loop is not None else []) if e.episodes]
    if not evs:
        return None
    from embodied_aux.stats import Interval as StatInterval

    keys = [o.key for o in evs[0].episodes]
    if any([o.key for o in e.episodes] != keys for e in evs[1:]):
        value = float(np.mean([e.summary[metric].mean for e in evs]))
        return StatInterval(value, float("nan"), float("nan"))
    values = np.array([[float(getattr(o, metric)) for o in e.episodes] for e in evs])
    return hierarchical_accuracy_ci(values, np.ones_like(values), [o.house for o in evs[0].episodes])


def _evaluated_acc3(res: StudyResults, label: str, task: str) -> tuple[float | None, Interval | None]:
    """acc3 of a row over the seeds that were evaluated closed loop (so both columns describe the
    same probes): their mean, and its two-level CI over those seeds and the test houses when they
    saved per-episode scores."""
    from embodied_aux.stats import hierarchical_accuracy_ci, house_of

    rows = [r for r in res.rows if r.label == label and r.task == task and r.acc3 is not None]
    picked = [i for i, r in enumerate(rows) if r.success is not None]
    if not picked:
        return None, None
    mean = sum(rows[i].acc3 for i in picked) / len(picked)  # type: ignore[misc]
    scores = res.episode_scores(label, task)  # aligned, in the order of ``rows``
    if not scores:
        return mean, None
    chosen = [scores[i] for i in picked]
    return mean, hierarchical_accuracy_ci([s.correct["acc3"] for s in chosen], [s.scored["acc3"] for s in chosen],
                                          [house_of(k) for k in chosen[0].keys])


def rank_correlations(res: StudyResults, metric: str = "success") -> dict[str, tuple[Interval | None, int]]:
    """Per task: Spearman's rho between acc3 and closed-loop ``metric`` across the probed rows
    (objectives and end-to-end, each its mean over the evaluated seeds) with its bootstrap CI over
    rows (`embodied_aux.stats.rank_correlation_ci`), and the number of rows."""
    from embodied_aux.stats import rank_correlation_ci

    out: dict[str, tuple[Interval | None, int]] = {}
    for task in res.tasks:
        xs, ys = [], []
        for label in res.labels():
            if res.kind_of(label) not in ("objective", "end_to_end"):
                continue
            acc3, _ = _evaluated_acc3(res, label, task)
            closed = closed_loop_interval(res, label, task, metric)
            if acc3 is not None and closed is not None:
                xs.append(acc3)
                ys.append(closed.value)
        out[task] = (rank_correlation_ci(xs, ys), len(xs))
    return out


def _cell(iv: Any) -> str:
    if iv is None:
        return "—"
    value = iv.value if hasattr(iv, "value") else iv.mean
    if iv.low != iv.low or iv.high != iv.high:  # NaN: no interval
        return f"{value:.3f}"
    return f"{value:.3f} [{iv.low:.3f}, {iv.high:.3f}]"


def closed_loop_table(res: StudyResults) -> str:
    """Per probed row and task: acc3, closed-loop success and SPL (each mean over the evaluated seeds
    [95 % CI over seeds and houses]) and the seeds evaluated; then the reference policies on the same episodes."""
    from embodied_aux.stats import Interval as StatInterval
    from embodied_aux.markdown import md_table

    loop = res.closed_loop
    assert loop is not None
    header = ["row", "kind"]
    for t in res.tasks:
        header += [f"{t} acc3", f"{t} success", f"{t} SPL", f"{t} seeds"]
    rows: list[list[str]] = []
    for label in res.labels():
        kind = res.kind_of(label)
        if kind not in ("objective", "end_to_end"):
            continue
        line = [label, kind]
        for t in res.tasks:
            acc3, acc3_ci = _evaluated_acc3(res, label, t)
            line += [_cell(acc3_ci) if acc3_ci is not None else ("—" if acc3 is None else f"{acc3:.3f}"),
                     _cell(closed_loop_interval(res, label, t, "success")), _cell(closed_loop_interval(res, label, t, "spl")),
                     str(len(loop.of(label, t)))]
        rows.append(line)
    for policy in (loop.spec.policies if loop.spec else []):
        line = [policy, "reference policy"]
        for t in res.tasks:
            ev = loop.references.get((policy, t))
            base = next((r for r in res.rows if r.kind == "baseline" and r.label == policy and r.task == t), None)
            acc3 = "—" if base is None or base.acc3 is None else (
                _cell(StatInterval(base.acc3, base.acc3_ci_low, base.acc3_ci_high))
                if base.acc3_ci_low is not None and base.acc3_ci_high is not None
                else f"{base.acc3:.3f}")
            line += [acc3, _cell(ev.summary["success"]) if ev else "—", _cell(ev.summary["spl"]) if ev else "—", "—"]
        rows.append(line)
    return md_table(header, rows)


def closed_loop_section(res: StudyResults) -> list[str]:
    """The report's closed-loop section (empty without an active ``evaluate`` section)."""
    from embodied_aux.markdown import md_table

    loop = res.closed_loop
    if loop is None or not loop.active or loop.spec is None:
        return []
    spec = loop.spec
    n = "every" if spec.episodes is None else f"the first {spec.episodes}"
    lines = [
        "## Closed loop: success and SPL beside acc3",
        "",
        f"Each probe rolled out as a policy in the simulator (`embodied-aux evaluate`, docs/evaluate.md) on {n} "
        f"episodes of the {spec.split} split per task (`{spec.mode}` mode, cut off after {spec.max_steps} actions), from "
        "its final weights. success / SPL: mean over the row's evaluated seeds [95 % CI over those seeds and the "
        "episodes' houses]; acc3: the offline 3-step accuracy of the same probes [95 % CI likewise]. The "
        "reference policies run on the same episodes (their acc3 is the statistical baseline of that name, where there "
        "is one). `results.csv` holds each run's success and SPL with their CIs.",
        "",
        closed_loop_table(res),
        "",
        "### Does acc3 rank representations as closed-loop success does?",
        "",
        "The reference study's open question. Spearman's rank correlation between acc3 and the closed-loop metric "
        "across the probed rows (objectives and end-to-end, each row's mean over its evaluated seeds), with a 95 % "
        "bootstrap CI over rows (rows resampled whole; `embodied_aux.stats`, definition 5). A CI that contains 0 "
        "leaves the question unresolved.",
        "",
    ]
    table = []
    by_metric = {m: rank_correlations(res, m) for m in CLOSED_LOOP_METRICS}
    for t in res.tasks:
        line = [t]
        for m in CLOSED_LOOP_METRICS:
            rho, rows = by_metric[m][t]
            if rho is None:
                line += ["undefined" + (" (under 3 rows)" if rows < 3 else f" (every row has the same {m} or acc3)"),
                         str(rows), "—"]
            else:
                verdict = "—" if rho.low != rho.low else ("unresolved" if rho.contains(0.0) else
                                                         ("positive" if rho.low > 0 else "negative"))
                line += [_cell(rho), str(rows), verdict]
        table.append(line)
    header = ["task"]
    for m in CLOSED_LOOP_METRICS:
        name = "SPL" if m == "spl" else m
        header += [f"Spearman(acc3, {name}) [95% CI]", "rows", "sign"]
    lines += [md_table(header, table), ""]
    return lines
