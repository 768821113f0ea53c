"""The study's bench stage: the bench step's frames per CPU-second on the study's own settings.

Utilization (`embodied_aux.study.cost`) divides what the study's jobs trained per CPU-second by
what the bare training step (`embodied_aux.benchmarking.pretrain_step` / `probe_step`: forward,
backward, AdamW, no loop, logging, loading or evaluation) trains per CPU-second **on the same
settings**: the objective and its arguments, the pretraining trajectories, the batch size, the
probe task, frozen or end-to-end, the study's backbone features and the jobs' thread count. One
`StepSetting` names such a setting, read the same way from the plan (what to bench) and from a
finished job's folder (what it trained), so the two always meet.

Before the jobs start, the study benches every setting its plan needs that ``OUT/bench.json``
lacks (`ensure_bench`), in a subprocess with the jobs' environment (thread counts, memory
settings), on batches of the study's own data loaded as the jobs load them; the stage's cost is
recorded in ``stages.json`` as ``bench``, a fixed cost. A study begun by an older commit gets
its bench when it is resumed; ``embodied-aux report`` on a folder without one says so.

    python -m embodied_aux.study.bench --data.root=DIR --settings='[...]' --out=OUT/bench.json

The stage has no user-facing twin, so it is this module's own command (`bench_command`), not an
``embodied-aux`` subcommand; a study with a ``runner`` (a fake) runs ``RUNNER bench ...``.
"""
from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterator, Literal

from embodied_aux.atomic import atomic_write_text
from embodied_aux.errors import UserError

if TYPE_CHECKING:
    from embodied_aux.study.config import StudyConfig
    from embodied_aux.study.job import Job

__all__ = ["BENCH_FILE", "BenchRate", "StepSetting", "StudyBench", "bench_command", "bench_parser", "ensure_bench",
           "expected_cpu_s", "job_parts",
           "main", "measure", "plan_settings"]

#: The bench stage's figures, in the study folder.
BENCH_FILE = "bench.json"
#: Model options that change the step's arithmetic (a fit config's ``model`` keys beyond backbone and optimiser).
COST_MODEL_KEYS = ("hidden_size", "prev_action_embed", "in_channels")
#: Defaults of the bench: untimed warm-up steps, then at least MIN_STEPS timed steps and SHARE of the
#: frames the plan trains on the setting, at most MAX_STEPS: the bench costs about 1 % of the training
#: it measures (plus its start-up and warm-up), and a small study is not dominated by it.
WARMUP, MIN_STEPS, MAX_STEPS, SHARE = 2, 3, 20, 0.01

StepKind = Literal["pretrain", "probe", "end_to_end"]


def _canon(obj: Any) -> str:
    return json.dumps(obj or {}, sort_keys=True, default=str)


@dataclass(frozen=True)
class StepSetting:
    """What decides a training step's cost: pretraining with an objective, or a probe on a task.

    Args:
        kind: ``pretrain``, ``probe`` (frozen) or ``end_to_end``.
        tasks: the trajectories trained on (pretraining: the objective's sets; a probe: its task).
        max_frames_per_batch: the batch's cap on real frames.
        loss, loss_args: the objective and its arguments as canonical JSON (pretraining only).
        model: `COST_MODEL_KEYS` set in the fit config, as canonical JSON (pretraining only; the
            frozen probes take the study's, `measure`'s ``model``).
    """

    kind: StepKind
    tasks: tuple[str, ...]
    max_frames_per_batch: int
    loss: str = ""
    loss_args: str = "{}"
    model: str = "{}"

    @property
    def key(self) -> str:
        return _canon(asdict(self))

    def describe(self) -> str:
        """``imitation on explore, 2,048-frame batches``; ``probe objectnav (frozen), 512-frame batches``."""
        if self.kind == "pretrain":
            args = "" if self.loss_args == "{}" else f" {self.loss_args}"
            return f"{self.loss}{args} on {'+'.join(self.tasks)}, {self.max_frames_per_batch:,}-frame batches"
        what = "frozen" if self.kind == "probe" else "end-to-end"
        return f"probe {'+'.join(self.tasks)} ({what}), {self.max_frames_per_batch:,}-frame batches"

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["tasks"] = list(self.tasks)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> StepSetting:
        kind = d.get("kind")
        if kind not in ("pretrain", "probe", "end_to_end"):
            raise ValueError(f"step setting: unknown kind {kind!r} (expected pretrain, probe or end_to_end)")
        return cls(kind, tuple(str(t) for t in d.get("tasks") or ()), int(d["max_frames_per_batch"]), str(d.get("loss", "")),
                   _recanon(d.get("loss_args")), _recanon(d.get("model")))


def _recanon(value: Any) -> str:
    """Canonical JSON of a dict given as itself or as JSON text (an option parser may have decoded it)."""
    return _canon(json.loads(value) if isinstance(value, str) else value)


def pretrain_setting(run: dict[str, Any]) -> StepSetting:
    """The pretraining step of a fit config (the study's ``run.yaml``)."""
    data, model = run.get("data") or {}, run.get("model") or {}
    tasks = data.get("tasks") or ["explore"]
    tasks = [tasks] if isinstance(tasks, str) else list(tasks)
    return StepSetting("pretrain", tuple(tasks), int(data.get("max_frames_per_batch") or 2048), str(run.get("loss", "imitation")),
                       _canon(run.get("loss_args")), _canon({k: model[k] for k in COST_MODEL_KEYS if model.get(k) is not None}))


def probe_setting(task: str, max_frames_per_batch: int | None, end_to_end: bool) -> StepSetting:
    from embodied_aux.probe.defaults import DEFAULT_MAX_FRAMES_PER_BATCH

    return StepSetting("end_to_end" if end_to_end else "probe", (str(task),),
                       int(max_frames_per_batch or DEFAULT_MAX_FRAMES_PER_BATCH))


def _fit_probe_settings(run: dict[str, Any]) -> list[StepSetting]:
    probe = run.get("probe") or {}
    if probe.get("enabled") is False:
        return []
    from embodied_aux.artifacts import PROBE_TASKS

    return [probe_setting(t, probe.get("max_frames_per_batch"), False) for t in probe.get("tasks") or PROBE_TASKS]


def _model_extras(run: dict[str, Any]) -> dict[str, Any]:
    model = run.get("model") or {}
    return {k: model[k] for k in COST_MODEL_KEYS if model.get(k) is not None}


def plan_settings(cfg: StudyConfig, jobs: list[Job]) -> tuple[dict[str, tuple[StepSetting, int]], dict[str, Any]]:
    """The settings the plan's training jobs run, each once in plan order with the frames the plan
    trains on it (key -> (setting, frames)), and the model options of its fit configs (for the
    frozen probes' agent)."""
    planned: dict[str, tuple[StepSetting, int]] = {}
    model: dict[str, Any] = {}
    for job in jobs:
        if job.kind == "fit":
            model = model or _model_extras(job.config)
        for s, frames in _planned_parts(cfg, job):
            have = planned.get(s.key)
            planned[s.key] = (s, frames + (have[1] if have else 0))
    return planned, model


def _planned_parts(cfg: StudyConfig, job: Job) -> list[tuple[StepSetting, int]]:
    """(setting, frames) of what a planned job trains (none for the kinds that train nothing)."""
    if job.kind == "fit":
        run = job.config
        budget = int((run.get("budget") or {}).get("max_frames") or 0)
        probe = int((run.get("probe") or {}).get("max_frames") or 0)
        return [(pretrain_setting(run), budget), *((s, probe) for s in _fit_probe_settings(run))]
    if job.kind in ("end_to_end", "probe"):
        batch = int((job.config.get("data") or {}).get("max_frames_per_batch") or cfg.probe.max_frames_per_batch)
        tasks = list(job.config.get("tasks") or cfg.tasks)
        frames = int(job.config.get("max_frames") or cfg.probe.max_frames)
        return [(probe_setting(t, batch, job.kind == "end_to_end"), frames) for t in tasks]
    return []


def expected_cpu_s(cfg: StudyConfig, jobs: list[Job], bench: StudyBench | None) -> dict[str, float]:
    """The CPU-seconds the bench step takes for what each training job of the plan trains (what
    the study's console expects of it, `embodied_aux.study.runner.Progress`); the jobs with a
    setting the bench lacks, and the kinds that train nothing, are left out."""
    out: dict[str, float] = {}
    for job in jobs if bench is not None else []:
        parts = _planned_parts(cfg, job)
        rates = [bench.rate(s) for s, _ in parts]
        if parts and all(rates):
            out[job.name] = sum(frames / r for (_, frames), r in zip(parts, rates) if r)
    return out


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def job_parts(kind: str, run_dir: Path) -> list[tuple[StepSetting, int]] | None:
    """(setting, frames) of everything a finished training job trained; None when its folder does
    not say (a fit without the study's ``run.yaml``): its frames then have no bench figure."""
    parts: list[tuple[StepSetting, int]] = []
    if kind == "fit":
        import yaml

        try:
            run_cfg = yaml.safe_load((run_dir / "run.yaml").read_text()) or {}
        except (OSError, yaml.YAMLError):
            return None
        run = _read_json(run_dir / "run.json") or {}
        parts.append((pretrain_setting(run_cfg), int(run.get("frames") or 0)))
        batch = (run_cfg.get("probe") or {}).get("max_frames_per_batch")
        probe = run.get("probe") if isinstance(run.get("probe"), dict) else {}
        for r in probe.get("results") or []:
            if isinstance(r, dict):
                parts.append((probe_setting(r.get("task", "?"), r.get("max_frames_per_batch") or batch, False), int(r.get("frames") or 0)))
        return parts
    if kind in ("end_to_end", "probe"):
        data = _read_json(run_dir / "probe.json") or {}
        for r in data.get("results") or [] if isinstance(data, dict) else []:
            if isinstance(r, dict):
                e2e = bool(r.get("end_to_end", kind == "end_to_end"))
                parts.append((probe_setting(r.get("task", "?"), r.get("max_frames_per_batch"), e2e), int(r.get("frames") or 0)))
        return parts
    return []


@dataclass
class BenchRate:
    """The bench step on one setting: its timed frames, steps, CPU and wall seconds."""

    setting: StepSetting
    frames: int
    steps: int
    cpu_s: float
    wall_s: float

    @property
    def frames_per_cpu_s(self) -> float | None:
        return self.frames / self.cpu_s if self.frames and self.cpu_s > 0 else None

    def to_dict(self) -> dict[str, Any]:
        return {"setting": self.setting.to_dict(), "frames": self.frames, "steps": self.steps, "cpu_s": round(self.cpu_s, 4),
                "wall_s": round(self.wall_s, 4), "frames_per_cpu_s": self.frames_per_cpu_s}


@dataclass
class StudyBench:
    """``OUT/bench.json``: the bench step's rate on each setting, with the threads it ran on."""

    SCHEMA = "embodied_aux_study_bench"
    VERSION = 1

    threads: int
    rates: dict[str, BenchRate] = field(default_factory=dict)
    data_root: str = ""
    backbone: str = ""

    def rate(self, setting: StepSetting) -> float | None:
        r = self.rates.get(setting.key)
        return None if r is None else r.frames_per_cpu_s

    def to_json(self, path: Path) -> None:
        data = {"schema": self.SCHEMA, "schema_version": self.VERSION, "threads": self.threads, "data_root": self.data_root,
                "backbone": self.backbone, "rates": [r.to_dict() for r in self.rates.values()]}
        atomic_write_text(path, json.dumps(data, indent=1))

    @classmethod
    def read(cls, path: Path) -> StudyBench | None:
        """The bench of ``path``; None when it is missing or not a bench file of this version."""
        data = _read_json(path)
        if not isinstance(data, dict) or data.get("schema") != cls.SCHEMA or data.get("schema_version") != cls.VERSION:
            return None
        bench = cls(int(data.get("threads") or 0), data_root=str(data.get("data_root", "")), backbone=str(data.get("backbone", "")))
        for r in data.get("rates") or []:
            try:
                s = StepSetting.from_dict(r["setting"])
                bench.rates[s.key] = BenchRate(s, int(r["frames"]), int(r["steps"]), float(r["cpu_s"]), float(r["wall_s"]))
            except (KeyError, TypeError, ValueError):
                continue
        return bench


# ---------------------------------------------------------------------------------------- measuring


def _batches(root: str, tasks: list[str], max_frames_per_batch: int, seed: int = 0) -> Iterator[Any]:
    """The training stream a job reads (in-process loading), endless over epochs."""
    from embodied_aux.data.datamodule import TrajectoryDataModule

    dm = TrajectoryDataModule(root, tasks=tasks, val_split=None, max_frames_per_batch=max_frames_per_batch, num_workers=0, seed=seed)
    dm.setup("fit")
    while True:
        yield from dm.train_dataloader()


def measure(settings: list[StepSetting], data_root: str, backbone: str | None = None, backbone_args: dict[str, Any] | None = None,
            model: dict[str, Any] | None = None, *, min_frames: dict[str, int] | None = None, warmup: int = WARMUP,
            min_steps: int = MIN_STEPS, max_steps: int = MAX_STEPS, log: Callable[[str], None] | None = None,
            save: Callable[[StudyBench], None] | None = None) -> StudyBench:
    """Time the bench step on each setting, on the study's data, in this process and its threads:
    ``warmup`` untimed steps, then at least ``min_steps`` and ``min_frames[key]`` frames, at most
    ``max_steps`` (`embodied_aux.benchmarking.time_steps`). ``save`` gets the bench after each
    setting, so an interrupted bench keeps what it measured.

    The modules are built as the jobs build theirs: `PretrainModule` with the objective, the
    backbone resolved against the data (the cached features of ``backbone``), the fit's model
    options; a frozen probe of a fresh agent of those sizes (a probe's cost does not depend on
    the weights it freezes), an end-to-end probe of the end-to-end job's spec.
    """
    import torch

    from embodied_aux.artifacts import PretrainedAgent
    from embodied_aux.backbones import resolve_backbone
    from embodied_aux.benchmarking import pretrain_step, probe_step, time_steps
    from embodied_aux.data.validate import validate_dataset
    from embodied_aux.pretrain import PretrainModule
    from embodied_aux.probe.module import ProbeModule
    from embodied_aux.probe.run import probe_spec

    info = validate_dataset(data_root)
    spec = resolve_backbone(info, backbone, backbone_args)
    n_types = max(1, len(info.get("object_types", [])))
    bench = StudyBench(torch.get_num_threads(), data_root=str(data_root), backbone=spec.name)
    for s in settings:
        torch.manual_seed(0)
        if s.kind == "pretrain":
            module = PretrainModule(loss_name=s.loss, loss_args=json.loads(s.loss_args), backbone=spec.name, backbone_args=spec.args,
                                    **json.loads(s.model)).train()
            step = pretrain_step(module)
        elif s.kind == "probe":
            agent = PretrainModule(backbone=spec.name, backbone_args=spec.args, **dict(model or {}))
            module = ProbeModule(task=s.tasks[0], pretrained=PretrainedAgent.from_module(agent), num_object_types=n_types)
            step = probe_step(module)
        else:
            e2e = probe_spec(spec.name, spec.args)
            module = ProbeModule(task=s.tasks[0], spec=e2e, end_to_end=True, num_object_types=n_types)
            step = probe_step(module)
        timing = time_steps(step, _batches(data_root, list(s.tasks), s.max_frames_per_batch), warmup=warmup, min_steps=min_steps,
                            min_frames=int((min_frames or {}).get(s.key, 0)), max_steps=max_steps)
        bench.rates[s.key] = BenchRate(s, timing.frames, timing.steps, timing.cpu_s, timing.wall_s)
        if log is not None:
            log(f"bench: {s.describe()}: {timing.frames_per_cpu_s:,.0f} frames per CPU-second "
                f"({timing.steps} steps, {timing.frames:,} frames, {timing.cpu_s:.1f} CPU-s)")
        if save is not None:
            save(bench)
        del module, step
    return bench


def bench_parser() -> Any:
    from embodied_aux.options import OptionParser

    p = OptionParser(prog="python -m embodied_aux.study.bench",
                     description="Time the bare training step on each setting (frames per CPU-second); merge into --out.")
    p.add_argument("--data.root", type=str, required=True, help="the data the jobs read (the study's feature cache)")
    p.add_argument("--settings", type=list[dict[str, Any]], required=True,
                   help="StepSetting dicts (embodied_aux.study.bench), each with the frames to time at least as min_frames")
    p.add_argument("--backbone", type=str | None, default=None)
    p.add_argument("--backbone_args", type=dict[str, Any] | None, default=None)
    p.add_argument("--model", type=dict[str, Any] | None, default=None, help="the fit configs' model sizes, for the frozen probes")
    p.add_argument("--warmup", type=int, default=WARMUP)
    p.add_argument("--min_steps", type=int, default=MIN_STEPS)
    p.add_argument("--max_steps", type=int, default=MAX_STEPS)
    p.add_argument("--out", type=str, required=True, help="bench.json to write (figures of other settings in it are kept)")
    return p


def main(argv: list[str]) -> int:
    """Measure the settings, keep the file's other figures when they ran on as many threads; a user
    mistake (a bad option included) is one line, ``PROG: error: ...``, exit 2, as ``embodied-aux``'s are."""
    from embodied_aux.errors import one_line

    try:
        return _bench(argv)
    except UserError as exc:
        print(f"{bench_parser().prog}: error: {one_line(exc)}", file=sys.stderr)
        return 2


def _bench(argv: list[str]) -> int:
    a = bench_parser().parse_args(argv)
    try:
        settings = [StepSetting.from_dict(d) for d in a.settings]
        min_frames = {s.key: int(d.get("min_frames") or 0) for s, d in zip(settings, a.settings)}
    except (KeyError, TypeError, ValueError) as exc:
        raise UserError(f"--settings: {exc}") from None
    if a.warmup < 0 or a.min_steps < 1 or a.max_steps < a.min_steps:
        raise UserError(f"--warmup/--min_steps/--max_steps: need warmup >= 0 and 1 <= min_steps <= max_steps, "
                        f"got {a.warmup}/{a.min_steps}/{a.max_steps}")
    out = Path(a.out)
    old = StudyBench.read(out)

    def save(bench: StudyBench) -> None:
        merged = StudyBench(bench.threads, dict(bench.rates), bench.data_root, bench.backbone)
        if old is not None and old.threads == bench.threads:
            merged.rates = {**old.rates, **bench.rates}
        merged.to_json(out)

    measure(settings, a.data.root, a.backbone, a.backbone_args, a.model, min_frames=min_frames, warmup=a.warmup,
            min_steps=a.min_steps, max_steps=a.max_steps, log=lambda m: print(m, flush=True), save=save)
    return 0


# ------------------------------------------------------------------------------------------ the stage


def bench_command(cfg: StudyConfig) -> list[str]:
    """``python -m embodied_aux.study.bench`` with this interpreter (the venv is kept); with the
    study's ``runner``, ``RUNNER bench`` (the fake's subcommand, `embodied_aux.study.testing`)."""
    return [*cfg.runner, "bench"] if cfg.runner else [sys.executable, "-m", "embodied_aux.study.bench"]


def ensure_bench(cfg: StudyConfig, out: Path, data_root: Path, jobs: list[Job], env: dict[str, str],
                 log: Callable[[str], None]) -> StudyBench | None:
    """Bench what the plan needs and ``OUT/bench.json`` lacks (everything when the jobs' thread
    count changed); a failed bench is logged and the study goes on without utilization."""
    from embodied_aux.study.launchers import run_logged
    from embodied_aux.study.runner import shown_path

    path = out / BENCH_FILE
    planned, model = plan_settings(cfg, jobs)
    threads = int(env.get("OMP_NUM_THREADS") or 0)
    have = StudyBench.read(path)
    if have is not None and threads and have.threads != threads:
        log(f"bench: {shown_path(path)} ran on {have.threads} threads, the jobs get {threads}: benching again")
        have = None
    todo = [(s, frames) for key, (s, frames) in planned.items() if have is None or key not in have.rates]
    if not todo:
        if planned:
            log(f"bench: reusing {shown_path(path)} ({len(planned)} settings)")
        return have
    if have is None and path.exists():
        path.unlink()
    log_path = out / "bench.log"
    settings = [s.to_dict() | {"min_frames": int(SHARE * frames)} for s, frames in todo]
    argv = [f"--data.root={data_root}", f"--settings={json.dumps(settings)}",
            f"--backbone={cfg.backbone}", f"--backbone_args={json.dumps(cfg.backbone_args)}", f"--model={json.dumps(model)}",
            f"--out={path}"]
    log(f"bench: timing the bare training step on {len(todo)} setting(s), for the report's utilization "
        f"({threads or 'default'} threads; log {shown_path(log_path)})")
    t0 = time.monotonic()
    code = run_logged(bench_command(cfg) + argv, log_path, log, echo="bench:", env=env, every_s=0.0)
    bench = StudyBench.read(path)
    if code != 0 or bench is None:
        log(f"bench: failed (exit {code}; see {shown_path(log_path)}); the report's utilization stays unmeasured")
        return bench
    log(f"bench: done in {time.monotonic() - t0:.0f}s")
    return bench


if __name__ == "__main__":  # the study runs it as `bench_command`
    from embodied_aux.cpu_memory import configure_cpu_memory

    configure_cpu_memory()  # as the embodied-aux command does; a SLURM job may not inherit it
    raise SystemExit(main(sys.argv[1:]))
