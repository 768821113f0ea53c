"""What a study cost: frames trained, CPU-seconds and wall time per kind of job and for the whole study.

Budgets are sized in CPU-seconds (independent of how busy the machine was), so every job's
``job.json`` records the CPU time of its command and children (``wait4``), and the study records
its own stages (data generation, embedding) in ``OUT/stages.json``. This module adds them up:

- **frames**: training frames, read from the jobs' results: a ``fit`` job's pretraining frames
  plus its probes' (they train inside the fit), an ``end_to_end`` or ``probe`` job's probes'.
  Evaluations and baselines train nothing.
- **training seconds**: the wall time the results report for themselves (``run.json``'s for a fit
  with its probes, each probe's own: training with its validation and test passes). What a job's
  wall time holds beyond it is **overhead**: interpreter start-up, imports, reading the options
  and the dataset's index.
- **fixed costs**: every CPU-second not spent in a training job (data, embedding, baselines,
  evaluations), plus the training jobs' overhead share (their CPU time times overhead / wall).

- **utilization**: the CPU-seconds the bench step would take for the frames trained (each part
  of a job, pretraining and each probe, at the bench step's frames per CPU-second on its own
  settings: ``OUT/bench.json``, `embodied_aux.study.bench`) over the CPU-seconds spent: per kind
  of training job over its jobs' CPU time, and for the whole study over all of its CPU time
  (stages, baselines and evaluations included). With one setting it is the kind's frames per
  CPU-second divided by the bench step's. A kind whose frames lack a bench figure (no
  ``bench.json``, or a setting it does not hold) has none: the report names what is missing.

Targets (issue #28): utilization >= 70 % for the fit and probe jobs, fixed costs under 20 % of
the study's CPU time (`TARGETS`).
"""
from __future__ import annotations

import json
import resource
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Iterator

from embodied_aux.atomic import atomic_write_text
from embodied_aux.study.jobfile import JOB_FILE, read_job_status

__all__ = ["COST_HEADER", "STAGES_FILE", "TARGETS", "KindCost", "StudyCost", "record_stage", "study_cost", "TRAINING_KINDS"]

#: The study's own stages (data generation, embedding), in the study folder.
STAGES_FILE = "stages.json"
#: Columns of `StudyCost.table`.
COST_HEADER = ["kind", "jobs", "frames", "CPU-s", "wall", "frames per CPU-s", "bench frames per CPU-s", "utilization", "overhead"]
#: Job kinds that train (their frames count towards utilization).
TRAINING_KINDS = ("fit", "end_to_end", "probe")
#: Issue #28's targets: the least utilization of these kinds, and the most fixed costs may take of the study's CPU time.
TARGETS = {"utilization": {"fit": 0.70, "probe": 0.70}, "fixed_share": 0.20}


@dataclass
class KindCost:
    """The cost of one kind of job (or stage) in a study."""

    kind: str
    jobs: int = 0
    frames: int = 0
    cpu_s: float = 0.0
    wall_s: float = 0.0
    training_s: float = 0.0  # wall time the results report for themselves
    bench_cpu_s: float = 0.0  # CPU time the bench step would take for the benched frames
    unbenched: int = 0  # frames without a bench figure for their setting

    @property
    def frames_per_cpu_s(self) -> float | None:
        return self.frames / self.cpu_s if self.frames and self.cpu_s > 0 else None

    @property
    def bench_frames_per_cpu_s(self) -> float | None:
        """The bench step's rate on this kind's mix of settings (frames over its CPU-seconds for them)."""
        return self.frames / self.bench_cpu_s if self.frames and self.bench_cpu_s > 0 and not self.unbenched else None

    @property
    def utilization(self) -> float | None:
        """Bench CPU-seconds for the frames over the CPU-seconds spent; None without every figure."""
        return self.bench_cpu_s / self.cpu_s if self.bench_cpu_s > 0 and self.cpu_s > 0 and not self.unbenched else None

    @property
    def overhead_share(self) -> float | None:
        """Share of the jobs' wall time outside their training loops (None for kinds that do not train)."""
        if self.kind not in TRAINING_KINDS or self.wall_s <= 0:
            return None
        return max(0.0, 1.0 - self.training_s / self.wall_s)


@dataclass
class StudyCost:
    """Per kind (`KindCost`, stages first), with the study's totals."""

    kinds: list[KindCost] = field(default_factory=list)
    #: whether the study folder holds a bench (``bench.json``); settings its jobs trained that it lacks
    benched: bool = False
    missing: list[str] = field(default_factory=list)

    @property
    def total(self) -> KindCost:
        t = KindCost("all")
        for k in self.kinds:
            t.jobs, t.frames, t.cpu_s, t.wall_s, t.training_s = (t.jobs + k.jobs, t.frames + k.frames, t.cpu_s + k.cpu_s,
                                                                 t.wall_s + k.wall_s, t.training_s + k.training_s)
            t.bench_cpu_s, t.unbenched = t.bench_cpu_s + k.bench_cpu_s, t.unbenched + k.unbenched
        return t

    @property
    def fixed_cpu_s(self) -> float:
        """CPU-seconds not spent in training loops (see the module docstring)."""
        fixed = 0.0
        for k in self.kinds:
            share = k.overhead_share
            fixed += k.cpu_s if share is None else k.cpu_s * share
        return fixed

    @property
    def fixed_share(self) -> float | None:
        total = self.total.cpu_s
        return self.fixed_cpu_s / total if total > 0 else None

    def kind(self, name: str) -> KindCost | None:
        return next((k for k in self.kinds if k.kind == name), None)

    def table(self) -> list[list[str]]:
        """Rows for a Markdown table, one per kind and the total (`COST_HEADER`)."""
        rows = []
        for k in [*self.kinds, self.total]:
            fps, bench, util, share = k.frames_per_cpu_s, k.bench_frames_per_cpu_s, k.utilization, k.overhead_share
            if util is None and k.frames and (k.kind in TRAINING_KINDS or k.kind == "all"):
                shown = "not measured"  # trained frames without a bench figure
            else:
                shown = "—" if util is None else f"{util:.0%}"
            rows.append([k.kind, str(k.jobs), f"{k.frames:,}", f"{k.cpu_s:,.0f}", _hms(k.wall_s),
                         "—" if fps is None else f"{fps:,.0f}", "—" if bench is None else f"{bench:,.0f}", shown,
                         "—" if share is None else f"{share:.0%}"])
        return rows

    def summary_lines(self) -> list[str]:
        """The verdicts against `TARGETS`, and what keeps utilization unmeasured, one line each."""
        lines = []
        for name, least in TARGETS["utilization"].items():
            k = self.kind(name)
            if k is not None and k.utilization is not None:
                lines.append(f"utilization of the {name} jobs {k.utilization:.0%} (target >= {least:.0%}: "
                             f"{'met' if k.utilization >= least else 'not met'})")
        util = self.total.utilization
        if util is not None:
            lines.append(f"utilization of the whole study {util:.0%} (the bench step's CPU-seconds for every frame trained "
                         "over all the study's CPU-seconds)")
        share, most = self.fixed_share, TARGETS["fixed_share"]
        if share is not None:
            lines.append(f"fixed costs {self.fixed_cpu_s:,.0f} CPU-s, {share:.0%} of the study's CPU time "
                         f"(target < {most:.0%}: {'met' if share < most else 'not met'})")
        if self.total.frames and not self.benched:
            lines.append("utilization not measured: no bench.json in the study folder (a study begun before the bench stage); "
                         "resuming it with `embodied-aux study` benches the step before its remaining jobs")
        elif self.missing:
            lines.append(f"utilization not measured for {len(self.missing)} setting(s) bench.json lacks: {'; '.join(self.missing)}")
        return lines

    def to_dict(self) -> dict[str, Any]:
        def row(k: KindCost) -> dict[str, Any]:
            return asdict(k) | {"frames_per_cpu_s": k.frames_per_cpu_s, "bench_frames_per_cpu_s": k.bench_frames_per_cpu_s,
                                "utilization": k.utilization}

        return {"kinds": [row(k) for k in self.kinds], "total": row(self.total), "fixed_cpu_s": self.fixed_cpu_s,
                "fixed_share": self.fixed_share, "benched": self.benched, "missing_bench": list(self.missing), "targets": TARGETS}


def _hms(seconds: float) -> str:
    m, s = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}"


class record_stage:  # noqa: N801 - used as a context manager, like contextlib's
    """``with record_stage(out, "embed"):`` adds the block's wall time and CPU time (this process's and
    its finished children's) to ``OUT/stages.json``; a stage that found its output already there costs
    ~0 and is recorded as such."""

    def __init__(self, out: Path, name: str) -> None:
        self.out, self.name = out, name

    def __enter__(self) -> "record_stage":
        self._t0, self._cpu0 = time.monotonic(), _cpu_now()
        return self

    def __exit__(self, exc_type: Any, *rest: Any) -> None:
        if exc_type is not None:
            return  # an interrupted stage is redone on resume; its partial cost is not a stage's cost
        path = self.out / STAGES_FILE
        stages = _read_json(path)
        entry = stages.get(self.name) or {"wall_s": 0.0, "cpu_s": 0.0}
        entry["wall_s"] = float(entry.get("wall_s", 0.0)) + time.monotonic() - self._t0
        entry["cpu_s"] = float(entry.get("cpu_s", 0.0)) + _cpu_now() - self._cpu0
        stages[self.name] = entry
        atomic_write_text(path, json.dumps(stages, indent=2))


def _cpu_now() -> float:
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
        return data if isinstance(data, dict) else {}
    except (OSError, ValueError):
        return {}


def _probe_results(data: dict[str, Any] | None) -> Iterator[dict[str, Any]]:
    for r in (data or {}).get("results") or []:
        if isinstance(r, dict):
            yield r


def _trained(kind: str, run_dir: Path) -> tuple[int, float]:
    """(frames, training wall seconds) a finished job's results report."""
    frames, seconds = 0, 0.0
    if kind == "fit":
        run = _read_json(run_dir / "run.json")
        frames += int(run.get("frames") or 0)
        seconds += float(run.get("wall_time_s") or 0.0)
        probe = run.get("probe")
        # the fit's wall time includes its probes; count their frames, not their seconds twice
        for r in _probe_results(probe if isinstance(probe, dict) else None):
            frames += int(r.get("frames") or 0)
    elif kind in ("end_to_end", "probe"):
        for r in _probe_results(_read_json(run_dir / "probe.json")):
            frames += int(r.get("frames") or 0)
            seconds += float(r.get("wall_time_s") or 0.0)
    return frames, seconds


def _bench_cpu(kind: str, run_dir: Path, bench: Any, missing: dict[str, str]) -> tuple[float, int]:
    """(CPU-seconds the bench step takes for the job's frames, frames without a bench figure)."""
    from embodied_aux.study.bench import job_parts

    parts = job_parts(kind, run_dir)
    if parts is None:
        frames, _ = _trained(kind, run_dir)
        missing.setdefault(f"?{run_dir.name}", f"{run_dir.name} (its folder does not say what it trained)")
        return 0.0, frames
    cpu, unbenched = 0.0, 0
    for setting, frames in parts:
        rate = None if bench is None else bench.rate(setting)
        if rate is None:
            unbenched += frames
            if bench is not None and frames:
                missing.setdefault(setting.key, setting.describe())
        else:
            cpu += frames / rate
    return cpu, unbenched


def study_cost(out: Path) -> StudyCost:
    """The cost of the study in ``out`` so far: its stages, then every finished job by kind, with
    the bench step's CPU time for their frames where ``bench.json`` has it."""
    from embodied_aux.study.bench import BENCH_FILE, StudyBench

    bench = StudyBench.read(out / BENCH_FILE)
    cost = StudyCost(benched=bench is not None)
    missing: dict[str, str] = {}
    for name, entry in _read_json(out / STAGES_FILE).items():
        if isinstance(entry, dict):
            cost.kinds.append(KindCost(name, 1, 0, float(entry.get("cpu_s", 0.0)), float(entry.get("wall_s", 0.0))))
    by_kind: dict[str, KindCost] = {}
    for status_path in sorted((out / "runs").glob(f"**/{JOB_FILE}")):
        status = read_job_status(status_path.parent)
        if status.get("status") != "finished":
            continue
        kind = str(status.get("kind", "?"))
        k = by_kind.setdefault(kind, KindCost(kind))
        frames, seconds = _trained(kind, status_path.parent)
        k.jobs += 1
        k.frames += frames
        k.cpu_s += float(status.get("cpu_s") or 0.0)
        k.wall_s += float(status.get("wall_time_s") or 0.0)
        k.training_s += seconds
        if kind in TRAINING_KINDS:
            bench_cpu, unbenched = _bench_cpu(kind, status_path.parent, bench, missing)
            k.bench_cpu_s += bench_cpu
            k.unbenched += unbenched
    cost.missing = list(missing.values())
    order = {kind: i for i, kind in enumerate(("fit", "end_to_end", "probe", "evaluate", "baselines"))}
    cost.kinds += sorted(by_kind.values(), key=lambda k: order.get(k.kind, len(order)))
    return cost
