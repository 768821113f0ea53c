"""The study's configuration schema: typed dataclasses that jsonargparse parses and checks.

A study is a list of objectives (each an entry-point name, its arguments and the trajectories it
pretrains on) crossed with seeds, plus the baselines to score beside them. Everything a run needs is
here so that ``configs/study/NAME.yaml`` alone reproduces a study; any field can be overridden on
the command line (``--seeds=[0] --pretrain.max_frames=50000``).
"""
from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from embodied_aux.artifacts import END_TO_END, PROBE_TASKS, STAT_BASELINES
from embodied_aux.data.schema import SPLITS, TASKS
from embodied_aux.errors import UserError, one_line

__all__ = [
    "BASELINES",
    "LAUNCHERS",
    "PRETRAIN_TASKS",
    "PROBE_TASKS",
    "DataSpec",
    "DecodeSpec",
    "EQUIVALENCE_MARGIN",
    "EvaluateSpec",
    "REFERENCE_POLICIES",
    "ObjectiveSpec",
    "PretrainSpec",
    "ProbeSpec",
    "SlurmSpec",
    "StudyConfig",
    "WandbSpec",
    "load_saved_config",
    "validate_config",
]

#: Trajectory sets an objective may pretrain on (``make-data --tasks`` names).
PRETRAIN_TASKS = TASKS
#: Rows the study can add beside the objectives (statistical lower bounds and the end-to-end upper bound).
BASELINES = (*STAT_BASELINES, END_TO_END)

#: Default of `StudyConfig.equivalence_margin`: an acc3 difference smaller than this is practically zero.
EQUIVALENCE_MARGIN = 0.005

_LABEL_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.@=+-]*$")


@dataclass
class ObjectiveSpec:
    """One row of the study: an objective, its arguments and its pretraining trajectories.

    Args:
        loss: entry-point name of the objective (``embodied-aux losses`` lists them).
        loss_args: the objective's keyword arguments, e.g. ``{horizon: 4}``.
        pretrain_tasks: trajectory sets to pretrain on; ``explore`` in the reference study, except its
            Table 2 CPC|A rows (``objectnav``); ``random_walk`` is the control it leaves open.
        label: the row's name in tables, charts, run directories and W&B; derived when empty
            (``cpca-k4``, ``imitation@random_walk``, ``pbl-k8-a0.25`` for ``anchor_fraction: 0.25``).
        pretrain_frames: this row's pretraining budget in frames; None (the default) is
            ``pretrain.max_frames``. For comparisons at equal compute: a cheaper variant of an
            objective (e.g. a sampled ``anchor_fraction``) gets proportionally more frames.
    """

    loss: str
    loss_args: dict[str, Any] = field(default_factory=dict)
    pretrain_tasks: list[str] = field(default_factory=lambda: ["explore"])
    label: str = ""
    pretrain_frames: int | None = None

    def display_label(self) -> str:
        """The explicit label, or one built from the loss name, its horizon and its pretraining set."""
        if self.label:
            return self.label
        name = self.loss
        if "horizon" in self.loss_args:
            name += f"-k{self.loss_args['horizon']}"
        if self.loss_args.get("anchor_fraction", 1.0) != 1.0:
            name += f"-a{self.loss_args['anchor_fraction']:g}"
        if list(self.pretrain_tasks) != ["explore"]:
            name += "@" + "+".join(self.pretrain_tasks)
        return name


@dataclass
class DataSpec:
    """Where the trajectories are, or how to build them.

    Args:
        root: dataset folder (shards + ``dataset.json``); default ``OUT/data``.
        preset: ``make-data`` preset to generate into ``root`` when it has no ``dataset.json``;
            None means the dataset must already exist.
        max_frames_per_batch: frames per training batch (episodes are packed up to this many).
        num_workers: DataLoader workers per run; None (the default) chooses as ``fit`` does: loading
            in the training process on two cores or fewer (faster there), one worker otherwise.
            Results do not depend on it (runs are fingerprinted without it).
    """

    root: str | None = None
    preset: Literal["tiny", "small", "large"] | None = None
    max_frames_per_batch: int = 2048
    num_workers: int | None = None


@dataclass
class PretrainSpec:
    """Stage 1: the pretraining budget and optimiser.

    Args:
        max_frames: pretraining budget in frames (100M in the reference study).
        lr: AdamW learning rate.
    """

    max_frames: int = 200_000
    lr: float = 3e-4


@dataclass
class ProbeSpec:
    """Stage 2: the frozen-representation probe (also the end-to-end baseline's budget).

    Args:
        max_frames: probe training budget in frames per task and seed (~50M in the reference study).
        max_frames_per_batch: frames per probe batch; with small budgets, smaller batches give the
            probe enough optimiser steps to leave the majority-action solution.
        lr: AdamW learning rate of the probe.
        end_to_end_lr: AdamW learning rate of the end-to-end baseline, whose compressor and GRU
            train with the probe and may want another rate (chosen on the val split, like ``lr``:
            benchmarks/sweep_probe.py); None: ``lr``.
        budgets: probe budgets (frames per task and seed) of the learning curves, the low-data
            regime: every pretrained checkpoint and ``end_to_end`` is also probed at each of them,
            with the main probe's lr, batch and seed, one probe training run per budget
            (`embodied_aux.study.curves`). The main probe (``max_frames``) is always a point of the
            curve and is reused where a budget equals it. Any order, each budget once; None (or
            empty): no learning curves, and the study is as without this option.
        budget_seeds: the study seeds whose representations are probed at ``budgets`` (None: all);
            every point of a curve, the main probe's included, then combines these seeds only, so
            a curve's points differ in budget and nothing else. A curve of one seed costs a third
            of one of three, which is what lets a whole study carry curves for every row.
    """

    max_frames: int = 100_000
    max_frames_per_batch: int = 512
    lr: float = 1e-3
    end_to_end_lr: float | None = None
    budgets: list[int] | None = None
    budget_seeds: list[int] | None = None

    def end_to_end_rate(self) -> float:
        """The end-to-end baseline's learning rate (``end_to_end_lr``, else ``lr``)."""
        return self.lr if self.end_to_end_lr is None else self.end_to_end_lr

    def curve_budgets(self) -> list[int]:
        """The points of a learning curve, sorted: every budget plus the main probe's; empty without budgets."""
        return sorted({*self.budgets, self.max_frames}) if self.budgets else []


@dataclass
class WandbSpec:
    """Weights & Biases: one run per (objective, seed) plus a short report run, all in one group.

    Args:
        project: W&B project.
        group: W&B group; default the study's name.
        mode: ``online``, ``offline`` or ``disabled``; default: ``WANDB_MODE`` if set, else online
            when ``WANDB_API_KEY`` is set, else offline (sync later with ``wandb sync``).
    """

    project: str = "embodied-aux"
    group: str | None = None
    mode: Literal["online", "offline", "disabled"] | None = None


@dataclass
class SlurmSpec:
    """SLURM resources of each job when ``launcher: slurm`` (see docs/cluster.md).

    Every run of the study is one SLURM job; the runs of one invocation go in as job arrays. The
    ``fit`` runs get all of the resources below; the end-to-end probes and the baselines are single
    processes and get one task, one node and at most one GPU.

    Args:
        partition: ``sbatch --partition``; None: the cluster's default.
        gpus_per_node: GPUs per node of each ``fit`` job (``--gpus-per-node``); None: none requested.
        tasks_per_node: processes per node of each ``fit`` job (``--ntasks-per-node``). Lightning's
            SLURM environment runs one DDP rank per task, so this must equal ``trainer.devices``;
            None: ``trainer.devices`` when that is a number, else 1.
        nodes: nodes per ``fit`` job (``--nodes``); must equal ``trainer.num_nodes`` when that is set.
        cpus_per_task: CPU cores per task (``--cpus-per-task``); None: the cluster's default. Each
            run's threads (``OMP_NUM_THREADS``...) follow the cores the task is given.
        mem_gb: memory per node in GB (``--mem``); None: the cluster's default.
        timeout_min: wall-clock limit of each job in minutes (``--time``); a run that hits it fails.
        array_parallelism: at most this many jobs of one array run at once (``--array=0-N%P``).
        job_name: ``--job-name``; default ``ea-`` plus the study's name.
        setup: shell lines run in the batch script before the job (``module load ...``,
            ``source .venv/bin/activate``).
        additional_parameters: any other ``sbatch`` options as ``{name: value}``, e.g.
            ``{account: myproj, qos: high, constraint: a100}`` (written ``#SBATCH --name=value``).
        folder: where submitit keeps its batch scripts, pickles and SLURM's own logs; default
            ``OUT/submitit``.
    """

    partition: str | None = None
    gpus_per_node: int | None = None
    tasks_per_node: int | None = None
    nodes: int = 1
    cpus_per_task: int | None = None
    mem_gb: float | None = None
    timeout_min: int = 24 * 60
    array_parallelism: int = 256
    job_name: str | None = None
    setup: list[str] = field(default_factory=list)
    additional_parameters: dict[str, Any] = field(default_factory=dict)
    folder: str | None = None


#: Policies the closed-loop evaluation runs beside the probes, once per task (`embodied_aux.evaluate.policies`).
REFERENCE_POLICIES = ("expert", "random", "move_ahead")


@dataclass
class EvaluateSpec:
    """Closed-loop evaluation (``embodied-aux evaluate``, docs/evaluate.md) of every probed checkpoint.

    With this section the study adds one job per probe it trains (each objective x seed x task
    probe of a ``fit`` run, each end-to-end seed x task) that rolls the probe out as a policy in
    the simulator after its run finished, plus the reference policies once per task. Without it
    (or with ``enabled: false`` or ``episodes: 0``) the study plans exactly the jobs it planned
    before the section existed, so adding it to a running study's config only adds jobs.

    Args:
        enabled: false turns the evaluation off and keeps the section.
        episodes: the first N episodes of ``split`` per task (0: off; None: the whole split). The
            default, 200, bounds each job: 200 ObjectNav episodes take at most ~2 minutes on 2
            cores even when no episode stops before ``max_steps`` (docs/evaluate.md), and give a
            success CI of about +-0.07 at a success rate of 0.5.
        split: the dataset split whose houses, starts and goals are rolled out.
        mode: ``first_action`` (execute the plan's first action each step) or ``plan`` (the whole
            k-step plan open-loop, then re-plan).
        max_steps: actions before an episode is cut off as a failure.
        seeds: the study seeds whose probes are evaluated (None: all of them).
        policies: reference policies evaluated once per task on the same episodes.
    """

    enabled: bool = True
    episodes: int | None = 200
    split: str = "test"
    mode: Literal["first_action", "plan"] = "first_action"
    max_steps: int = 200
    seeds: list[int] | None = None
    policies: list[str] = field(default_factory=lambda: list(REFERENCE_POLICIES))

    @property
    def active(self) -> bool:
        return self.enabled and self.episodes != 0


@dataclass
class DecodeSpec:
    """Decoding probes (``embodied-aux decode``, docs/decode.md) of every pretrained checkpoint.

    With this section the study adds one ``decode`` job per (objective, seed) ``fit`` run, after it
    finished, that decodes position, heading, rooms, the goal and the visited map from its frozen
    belief (beside its memoryless, constant and shuffled controls), and one job per seed that
    decodes the untrained architecture (random weights: control (a), a row of its own, that every
    row's paired differences are taken against). The report gains the table "what each belief
    encodes", its figure and the rank correlation of each target's decodability with acc3. Without
    the section (or with ``enabled: false``) the study plans exactly what it planned before, so
    adding it to a finished study runs only the decoding jobs.

    Args:
        enabled: false turns the decoding off and keeps the section.
        seeds: the study seeds whose checkpoints are decoded (None: all of them).
        tasks: the probe tasks whose episodes are decoded (None: the study's ``tasks``).
        train_episodes, val_episodes, test_episodes: episodes per task and split (None: all), as
            `embodied_aux.decode.run.DecodeSettings` (its defaults keep a job cheap).
        decoders: ``linear`` (primary) and/or ``mlp``.
        untrained: also decode the untrained architecture once per seed (the rows' control).
    """

    enabled: bool = True
    seeds: list[int] | None = None
    tasks: list[str] | None = None
    train_episodes: int | None = 200
    val_episodes: int | None = 50
    test_episodes: int | None = 100
    decoders: list[Literal["linear", "mlp"]] = field(default_factory=lambda: ["linear", "mlp"])
    untrained: bool = True


#: Where a study's jobs run: subprocesses here, SLURM jobs, or submitit's local executor (tests).
LAUNCHERS = ("local", "slurm", "submitit_local")


@dataclass
class StudyConfig:
    """A sweep of objectives x seeds, pretrained and probed by ``embodied-aux fit`` runs.

    Args:
        name: the study's name (default W&B group, report title).
        out: output folder: ``runs/LABEL-sSEED/``, ``results.csv``, ``report.md``, ``figure2.png``.
        objectives: the rows to pretrain and probe.
        seeds: seeds per objective (the report shows the best of them, as the reference study does).
        tasks: downstream tasks to probe.
        baselines: rows to add beside the objectives.
        backbone: frozen visual backbone (``random_conv`` for simulator frames, ``clip_rn50``, ``precomputed``).
        backbone_args: its keyword arguments.
        embed: train and probe every run from the backbone's float16 features, embedded once and
            cached next to the data (`embodied_aux.backbones.cache`); false: every run reads frames.
        data: dataset location or the preset to build it from.
        pretrain: pretraining budget and optimiser.
        probe: probe budget.
        wandb: W&B project, group and mode.
        parallel: runs at once on this machine (``local``, ``submitit_local``); CPU threads are
            split between them. SLURM runs as many as the cluster allows (``slurm.array_parallelism``).
        trainer: extra ``trainer`` keys for every run (e.g. ``{accelerator: gpu, precision: bf16-mixed}``).
        fit_overrides: extra top-level keys merged into every run's ``fit`` config.
        rerun_failed: on a rerun, retry runs that failed before (otherwise they are reported and left).
        launcher: where the runs go: ``local`` subprocesses, ``slurm`` jobs (through submitit), or
            ``submitit_local`` (submitit's executor on this machine; what the tests use).
        slurm: SLURM resources of each job when ``launcher`` is ``slurm``.
        evaluate: closed-loop evaluation of every probe (success, SPL); None (the default): none.
        decode: decoding probes of every pretrained checkpoint (docs/decode.md); None (the default): none.
        runner: command prefix that runs ``embodied-aux`` subcommands, every job's; default this
            Python's ``-m embodied_aux`` (tests point it at a fake, which also runs the bench
            stage as ``RUNNER bench``: `embodied_aux.study.bench.bench_command`).
        equivalence_margin: the smallest acc3 difference the study treats as practically zero; the
            non-inferiority margin of "each simple variant is equal or better than its original"
            (agrees when variant − original is resolved above −margin, disagrees when resolved
            below it). Why 0.005: the reference study counts simple_temp_dist at 0.002 below
            temp_dist (ObjectNav, Table 2) as "equal", and its other variants gain +0.022 to +0.095;
            a margin that covers the first and stays far below the second makes a tie a tie.
    """

    name: str = "study"
    out: str = "studies/study"
    objectives: list[ObjectiveSpec] = field(default_factory=list)
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    tasks: list[str] = field(default_factory=lambda: list(PROBE_TASKS))
    baselines: list[str] = field(default_factory=lambda: list(BASELINES))
    backbone: str = "random_conv"
    backbone_args: dict[str, Any] = field(default_factory=dict)
    embed: bool = True
    data: DataSpec = field(default_factory=DataSpec)
    pretrain: PretrainSpec = field(default_factory=PretrainSpec)
    probe: ProbeSpec = field(default_factory=ProbeSpec)
    wandb: WandbSpec = field(default_factory=WandbSpec)
    parallel: int = 1
    trainer: dict[str, Any] = field(default_factory=dict)
    fit_overrides: dict[str, Any] = field(default_factory=dict)
    rerun_failed: bool = True
    launcher: Literal["local", "slurm", "submitit_local"] = "local"
    slurm: SlurmSpec = field(default_factory=SlurmSpec)
    runner: list[str] | None = None
    evaluate: EvaluateSpec | None = None
    equivalence_margin: float = EQUIVALENCE_MARGIN
    decode: DecodeSpec | None = None

    @property
    def group(self) -> str:
        return self.wandb.group or self.name

    def labels(self) -> list[str]:
        return [o.display_label() for o in self.objectives]

    def evaluation(self) -> EvaluateSpec | None:
        """The closed-loop evaluation section when it is on, else None."""
        return self.evaluate if self.evaluate is not None and self.evaluate.active else None

    def decoding(self) -> DecodeSpec | None:
        """The decoding section when it is on, else None."""
        return self.decode if self.decode is not None and self.decode.enabled else None


def validate_config(cfg: StudyConfig, known_losses: set[str] | None = None) -> None:
    """Check what the types cannot: names, ranges, uniqueness. Raise `UserError` naming the key.

    Args:
        cfg: the parsed study.
        known_losses: installed objective names; None skips that check (tests with fake runners).
    """
    if not cfg.objectives and "end_to_end" not in cfg.baselines:
        raise UserError("objectives: the study lists no objectives")
    if not cfg.seeds:
        raise UserError("seeds: at least one seed is needed")
    if len(set(cfg.seeds)) != len(cfg.seeds):
        raise UserError(f"seeds: duplicate seeds in {cfg.seeds}")
    if not cfg.tasks:
        raise UserError("tasks: at least one probe task is needed")
    for task in cfg.tasks:
        if task not in PROBE_TASKS:
            raise UserError(f"tasks: unknown probe task {task!r}; expected one of {', '.join(PROBE_TASKS)}")
    for b in cfg.baselines:
        if b not in BASELINES:
            raise UserError(f"baselines: unknown baseline {b!r}; expected one of {', '.join(BASELINES)}")
    if cfg.parallel < 1:
        raise UserError(f"parallel: must be >= 1, got {cfg.parallel}")
    if not 0.0 <= cfg.equivalence_margin < 1.0:
        raise UserError(f"equivalence_margin: must be an acc3 difference in [0, 1), got {cfg.equivalence_margin}")
    for key, value in (("pretrain.max_frames", cfg.pretrain.max_frames), ("probe.max_frames", cfg.probe.max_frames),
                       ("data.max_frames_per_batch", cfg.data.max_frames_per_batch)):
        if value <= 0:
            raise UserError(f"{key}: must be positive, got {value}")
    _validate_budgets(cfg.probe.budgets)
    if cfg.probe.budget_seeds is not None:
        extra = [s for s in cfg.probe.budget_seeds if s not in cfg.seeds]
        if extra or not cfg.probe.budget_seeds:
            raise UserError(f"probe.budget_seeds: expected some of the study's seeds {cfg.seeds}, got {cfg.probe.budget_seeds}")
    _validate_slurm(cfg)
    _validate_evaluate(cfg)
    _validate_decode(cfg)
    if cfg.data.num_workers is not None and cfg.data.num_workers < 0:
        raise UserError(f"data.num_workers: must be >= 0, got {cfg.data.num_workers}")
    seen: dict[str, int] = {}
    for i, obj in enumerate(cfg.objectives):
        key = f"objectives[{i}]"
        if known_losses is not None and obj.loss not in known_losses:
            known = ", ".join(sorted(known_losses)) or "none installed"
            raise UserError(f"{key}.loss: unknown objective {obj.loss!r}; installed: {known}")
        if not obj.pretrain_tasks:
            raise UserError(f"{key}.pretrain_tasks: at least one trajectory set is needed")
        if obj.pretrain_frames is not None and (isinstance(obj.pretrain_frames, bool) or obj.pretrain_frames <= 0):
            raise UserError(f"{key}.pretrain_frames: must be a positive number of frames (or null: pretrain.max_frames), got {obj.pretrain_frames}")
        for task in obj.pretrain_tasks:
            if task not in PRETRAIN_TASKS:
                raise UserError(f"{key}.pretrain_tasks: unknown trajectory set {task!r}; expected one of {', '.join(PRETRAIN_TASKS)}")
        label = obj.display_label()
        if not _LABEL_RE.match(label) or label in BASELINES or label == "baselines":
            raise UserError(f"{key}.label: {label!r} is not usable as a run name (letters, digits, _ . @ = + -; not a baseline name)")
        if label in seen:
            raise UserError(f"{key}.label: {label!r} is also objectives[{seen[label]}]'s label; give one of them a label")
        seen[label] = i


def _validate_budgets(budgets: Any) -> None:
    """Learning-curve budgets: a list of positive whole frame counts, each once (any order)."""
    if budgets is None:
        return
    if not isinstance(budgets, (list, tuple)):
        raise UserError(f"probe.budgets: expected a list of positive frame counts, e.g. [10000, 30000], got {budgets!r}")
    for b in budgets:
        if isinstance(b, bool) or not isinstance(b, int) or b <= 0:
            raise UserError(f"probe.budgets: every budget must be a positive whole number of frames, got {b!r} in {list(budgets)}")
    dup = sorted({b for b in budgets if budgets.count(b) > 1})
    if dup:
        raise UserError(f"probe.budgets: each budget may appear once, got {', '.join(map(str, dup))} more than once in {list(budgets)}")


def _validate_slurm(cfg: StudyConfig) -> None:
    """SLURM sizes that cannot work: Lightning's SLURM environment wants one task per device."""
    spec = cfg.slurm
    for key in ("gpus_per_node", "tasks_per_node", "cpus_per_task", "mem_gb"):
        value = getattr(spec, key)
        if value is not None and value <= 0:
            raise UserError(f"slurm.{key}: must be positive, got {value}")
    for key in ("nodes", "timeout_min", "array_parallelism"):
        if getattr(spec, key) < 1:
            raise UserError(f"slurm.{key}: must be >= 1, got {getattr(spec, key)}")
    if cfg.launcher != "slurm":
        return
    devices, num_nodes = cfg.trainer.get("devices"), cfg.trainer.get("num_nodes")
    if spec.tasks_per_node is not None and isinstance(devices, int) and devices != spec.tasks_per_node:
        raise UserError(f"slurm.tasks_per_node: {spec.tasks_per_node} tasks per node but trainer.devices is {devices}; "
                        "Lightning runs one DDP rank per SLURM task, so they must match")
    if isinstance(num_nodes, int) and num_nodes != spec.nodes:
        raise UserError(f"slurm.nodes: {spec.nodes} but trainer.num_nodes is {num_nodes}; they must match")


def _validate_evaluate(cfg: StudyConfig) -> None:
    """The closed-loop section (checked even when it is off, so a typo does not wait for ``enabled: true``)."""
    spec = cfg.evaluate
    if spec is None:
        return
    if spec.episodes is not None and spec.episodes < 0:
        raise UserError(f"evaluate.episodes: must be >= 0 (0 turns the evaluation off; null: the whole split), got {spec.episodes}")
    if spec.max_steps < 1:
        raise UserError(f"evaluate.max_steps: must be >= 1, got {spec.max_steps}")
    if spec.split not in SPLITS:
        raise UserError(f"evaluate.split: expected one of {', '.join(SPLITS)}, got {spec.split!r}")
    if spec.seeds is not None:
        if not spec.seeds:
            raise UserError("evaluate.seeds: empty; list study seeds to evaluate, or null for all of them")
        unknown = [s for s in spec.seeds if s not in cfg.seeds]
        if unknown:
            raise UserError(f"evaluate.seeds: {unknown[0]} is not one of the study's seeds {cfg.seeds}")
        if len(set(spec.seeds)) != len(spec.seeds):
            raise UserError(f"evaluate.seeds: duplicate seeds in {spec.seeds}")
    for p in spec.policies:
        if p not in REFERENCE_POLICIES:
            raise UserError(f"evaluate.policies: unknown policy {p!r}; expected some of {', '.join(REFERENCE_POLICIES)}")
    if len(set(spec.policies)) != len(spec.policies):
        raise UserError(f"evaluate.policies: duplicate policies in {spec.policies}")


def _validate_decode(cfg: StudyConfig) -> None:
    """The decoding section (checked even when it is off, as ``evaluate`` is)."""
    spec = cfg.decode
    if spec is None:
        return
    for key in ("train_episodes", "val_episodes", "test_episodes"):
        value = getattr(spec, key)
        if value is not None and value < 2:
            raise UserError(f"decode.{key}: must be at least 2 episodes (null: all of them), got {value}")
    if spec.seeds is not None:
        unknown = [s for s in spec.seeds if s not in cfg.seeds]
        if not spec.seeds or unknown:
            raise UserError(f"decode.seeds: {unknown[0] if unknown else 'empty'}: expected some of the study's seeds {cfg.seeds} "
                            "(null: all of them)")
    if spec.tasks is not None:
        bad = [t for t in spec.tasks if t not in cfg.tasks]
        if not spec.tasks or bad:
            raise UserError(f"decode.tasks: {bad[0] if bad else 'empty'}: expected some of the study's tasks {cfg.tasks}")
    if not spec.decoders or len(set(spec.decoders)) != len(spec.decoders):
        raise UserError(f"decode.decoders: expected linear and/or mlp, each once, got {spec.decoders}")


#: The file a study writes its config to, in its folder (with the data folders it resolved).
SAVED_CONFIG = "study.yaml"
_SECTIONS: dict[str, type] = {"data": DataSpec, "pretrain": PretrainSpec, "probe": ProbeSpec, "wandb": WandbSpec,
                              "slurm": SlurmSpec, "evaluate": EvaluateSpec, "decode": DecodeSpec}


def _known(cls: type, data: dict[str, Any]) -> dict[str, Any]:
    names = {f.name for f in dataclasses.fields(cls)}
    return {k: v for k, v in data.items() if k in names}


def load_saved_config(out: str | Path) -> tuple[StudyConfig, Path, Path]:
    """The `StudyConfig` a study folder's ``study.yaml`` records, with ``out`` the folder itself
    (it may have been copied), and the folders its jobs read: the one the runs train on (the
    feature cache when the study embeds) and the frame dataset. Keys this embodied-aux does not
    know are ignored; a missing or malformed file is a one-line `UserError`."""
    import yaml

    out = Path(out)
    path = out / SAVED_CONFIG
    if not path.is_file():
        raise UserError(f"{out}: no {SAVED_CONFIG} here; is this a study folder (the --out of 'embodied-aux study')?")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise UserError(f"{path}: unreadable ({one_line(exc)})") from None
    if not isinstance(data, dict):
        raise UserError(f"{path}: expected a mapping of study options, got {type(data).__name__}")
    fields_ = _known(StudyConfig, data)
    try:
        for key, cls in _SECTIONS.items():
            if isinstance(fields_.get(key), dict):
                fields_[key] = cls(**_known(cls, fields_[key]))
        fields_["objectives"] = [ObjectiveSpec(**_known(ObjectiveSpec, o)) for o in fields_.get("objectives") or []]
        if fields_.get("equivalence_margin") is None:
            fields_.pop("equivalence_margin", None)
        cfg = StudyConfig(**{**fields_, "name": str(data.get("name", out.name)), "out": str(out)})
    except TypeError as exc:
        raise UserError(f"{path}: not a study config ({exc})") from None
    frames = Path(data.get("resolved_data_root") or cfg.data.root or out / "data")
    return cfg, Path(data.get("resolved_run_root") or frames), frames
