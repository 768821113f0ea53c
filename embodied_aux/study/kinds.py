"""One owner per kind of study job: its config file, its command, its fingerprint, whether it
finished and its result, each in one place.

A study job is a command a user could type with one config file in the job's own folder: ``fit``
reads ``run.yaml``, the curve probes ``probe.yaml``, the end-to-end probes ``end_to_end.yaml``,
the baselines ``baselines.yaml``, the closed loop ``evaluate.yaml`` and the decoding probes
``decode.yaml``; the command is ``embodied-aux SUBCOMMAND --config=FILE`` (the subcommand a user
types: one command line per kind) with the options its kind fixes (`JobOwner.options`: the
end-to-end probes are ``probe ... --end_to_end=true``). A job's fingerprint is the hash of that
config less the keys that say where it reads, writes and logs (`JobOwner.placement`), together
with the fingerprints of the jobs whose output it reads, so that a finished job whose config
changed is reported stale (`embodied_aux.study.runner`); the command is not in it.

Jobs planned before the config files existed recorded fingerprints of hand-picked fields in their
``job.json``; each owner computes that fingerprint too (``legacy_*``), and a finished job that
recorded it is finished with an unchanged config (tested on folders made by that code).

Every owner reads its job's result as the type the study reads (`read`): a `RunRecord`, the
`TaskScore` s of a `ProbeSummary` or `BaselineResult`, an `EvalResult`, a `DecodeResult`.
"""
from __future__ import annotations

import copy
import hashlib
import json
import sys
from abc import ABC, abstractmethod
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from embodied_aux.artifacts import END_TO_END
from embodied_aux.errors import UserError
from embodied_aux.study.results import read_baselines_json, read_probe_json, read_run_json

if TYPE_CHECKING:
    from embodied_aux.study.config import DecodeSpec, EvaluateSpec, StudyConfig

__all__ = ["BASELINES", "DECODE", "END_TO_END_PROBE", "EVALUATE", "FIT", "KINDS", "PROBE", "JobOwner", "config_hash",
           "deep_merge", "owner", "run_name", "runner_prefix"]


def run_name(label: str, seed: int) -> str:
    """``LABEL-sSEED``: a run's directory under ``OUT/runs/`` and its W&B name (``end_to_end-s0`` too)."""
    return f"{label}-s{seed}"


def config_hash(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def deep_merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    """``base`` with ``extra`` merged in recursively (``extra`` wins); neither input is changed."""
    out = copy.deepcopy(base)
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _without(config: dict[str, Any], keys: tuple[str, ...]) -> dict[str, Any]:
    """``config`` less the dotted ``keys`` (``data.root``: ``root`` of the ``data`` mapping, where it is one)."""
    out = copy.deepcopy(config)
    for key in keys:
        *parents, last = key.split(".")
        node: Any = out
        for p in parents:
            node = node.get(p) if isinstance(node, dict) else None
        if isinstance(node, dict):
            node.pop(last, None)
    return out


def runner_prefix(cfg: StudyConfig) -> list[str]:
    """The command that runs ``embodied-aux SUBCOMMAND``: this interpreter's ``-m embodied_aux``, so
    the venv is kept, or the study's ``runner``."""
    return list(cfg.runner) if cfg.runner else [sys.executable, "-m", "embodied_aux"]


def _accelerator(cfg: StudyConfig) -> str:
    return str(cfg.trainer.get("accelerator", "cpu"))


class JobOwner(ABC):
    """What the study knows about one kind of job.

    Attributes:
        kind: the kind's name in ``jobs.json`` and ``job.json``.
        subcommand: the ``embodied-aux`` subcommand it runs.
        options: what every job of the kind gives after its config file (as its subcommand, the
            kind's own: not in the config, so not in the fingerprint).
        config_file: the job's config, in its folder.
        result_file: the file whose content says the job finished, in its folder.
        placement: dotted config keys that say where the job reads, writes and logs, not what it
            computes; left out of the fingerprint.
    """

    kind: ClassVar[str]
    subcommand: ClassVar[str]
    options: ClassVar[tuple[str, ...]] = ()
    config_file: ClassVar[str]
    result_file: ClassVar[str]
    placement: ClassVar[tuple[str, ...]] = ()

    def command(self, cfg: StudyConfig, run_dir: Path) -> list[str]:
        """``embodied-aux SUBCOMMAND --config=RUN_DIR/CONFIG_FILE OPTIONS`` (`runner_prefix`)."""
        return [*runner_prefix(cfg), self.subcommand, f"--config={Path(run_dir) / self.config_file}", *self.options]

    def config_text(self, config: dict[str, Any]) -> str:
        import yaml

        return yaml.safe_dump(config, sort_keys=False)

    def fingerprint(self, config: dict[str, Any], upstream: tuple[str, ...] = ()) -> str:
        """Hash of ``config`` less `placement`, with the fingerprints of the jobs it reads from."""
        trimmed = _without(config, self.placement)
        return config_hash(trimmed if not upstream else {"config": trimmed, "reads": list(upstream)})

    def result_path(self, run_dir: Path) -> Path:
        return Path(run_dir) / self.result_file

    @abstractmethod
    def read(self, run_dir: Path) -> Any:
        """The job's result (None or empty while it has none; a one-line `UserError` when malformed)."""

    def done(self, result: Any) -> bool:
        """Whether ``read``'s result says the job finished."""
        return bool(result)

    def is_finished(self, run_dir: Path) -> bool:
        """True when the job's own output says it finished (the source of truth for resuming)."""
        try:
            return self.done(self.read(run_dir))
        except (OSError, UserError):
            return False


class FitOwner(JobOwner):
    """``embodied-aux fit --config=run.yaml``: pretraining and the main probe inside it (``run.json``)."""

    kind, subcommand, config_file, result_file = "fit", "fit", "run.yaml", "run.json"
    # the val pass after each probe is an extra evaluation, not a different result
    placement = ("trainer.default_root_dir", "trainer.logger", "data.root", "data.num_workers", "probe.val_split")

    def config(self, cfg: StudyConfig, index: int, seed: int, run_dir: Path, data_root: Path) -> dict[str, Any]:
        """The ``fit`` config of objective ``index`` at ``seed``: the study's one-run unit."""
        obj = cfg.objectives[index]
        name = run_name(obj.display_label(), seed)
        trainer = deep_merge({"default_root_dir": str(run_dir), "max_epochs": -1, "accelerator": "cpu"}, cfg.trainer)
        trainer["logger"] = {
            "class_path": "lightning.pytorch.loggers.WandbLogger",
            "init_args": {"project": cfg.wandb.project, "group": cfg.group, "name": name, "save_dir": str(run_dir),
                          "job_type": "pretrain"},
        }
        run: dict[str, Any] = {
            "seed_everything": seed,
            "loss": obj.loss,
            "loss_args": dict(obj.loss_args),
            "model": {"backbone": cfg.backbone, "backbone_args": dict(cfg.backbone_args), "lr": cfg.pretrain.lr},
            "data": {"root": str(data_root), "tasks": list(obj.pretrain_tasks),
                     "max_frames_per_batch": cfg.data.max_frames_per_batch, "num_workers": cfg.data.num_workers},
            "budget": {"max_frames": obj.pretrain_frames if obj.pretrain_frames is not None else cfg.pretrain.max_frames},
            # One probe seed per run, equal to the run's seed: "best of three seeds" is then the best run.
            # No val pass after each probe: the study reports the test split only (its settings are
            # chosen on val by benchmarks/sweep_probe.py), and that pass cost as much as the test's.
            "probe": {"tasks": list(cfg.tasks), "seeds": [seed], "max_frames": cfg.probe.max_frames,
                      "max_frames_per_batch": cfg.probe.max_frames_per_batch, "lr": cfg.probe.lr, "val_split": None},
            "trainer": trainer,
        }
        return deep_merge(run, cfg.fit_overrides)

    def read(self, run_dir: Path) -> Any:
        return read_run_json(self.result_path(run_dir))

    def done(self, result: Any) -> bool:
        return result is not None and result.status == "finished"


class BaselinesOwner(JobOwner):
    """``embodied-aux baselines``: the statistical baselines (``baselines.json``)."""

    kind, subcommand, config_file, result_file = "baselines", "baselines", "baselines.yaml", "baselines.json"
    placement = ("data.root", "out")

    def config(self, cfg: StudyConfig, run_dir: Path, data_root: Path) -> dict[str, Any]:
        return {"data": {"root": str(data_root)}, "tasks": list(cfg.tasks), "out": str(Path(run_dir) / self.result_file)}

    def legacy_fingerprint(self, cfg: StudyConfig) -> str:
        return config_hash([cfg.tasks])

    def read(self, run_dir: Path) -> Any:
        return read_baselines_json(self.result_path(run_dir))


#: What a study's probes fix beside their config: the study reports the test split only (no val
#: pass: `FitOwner.config`'s main probe skips it too), and a job's log is a file (no progress bar).
_PROBE_OPTIONS = ("--val_split=null", "--progress=false")


class EndToEndOwner(JobOwner):
    """``probe --end_to_end=true``: the probe with every module from random weights, on each task
    (``probe.json``: ``out`` names the `ProbeSummary` file)."""

    kind, subcommand, config_file, result_file = "end_to_end", "probe", "end_to_end.yaml", "probe.json"
    options = ("--end_to_end=true", *_PROBE_OPTIONS)
    placement = ("data.root", "data.num_workers", "accelerator", "out")

    def config(self, cfg: StudyConfig, seed: int, run_dir: Path, data_root: Path, max_frames: int | None = None) -> dict[str, Any]:
        """The end-to-end probe at ``seed`` and ``max_frames`` (default ``probe.max_frames``); any
        budget is trained as the main one is."""
        data: dict[str, Any] = {"root": str(data_root), "max_frames_per_batch": cfg.probe.max_frames_per_batch}
        if cfg.data.num_workers is not None:  # none named: the job chooses as ``fit`` does
            data["num_workers"] = cfg.data.num_workers
        return {"data": data, "tasks": list(cfg.tasks), "seed": seed,
                "max_frames": cfg.probe.max_frames if max_frames is None else max_frames,
                "backbone": cfg.backbone, "backbone_args": dict(cfg.backbone_args), "lr": cfg.probe.end_to_end_rate(),
                "accelerator": _accelerator(cfg), "out": str(Path(run_dir) / self.result_file)}

    def legacy_fingerprint(self, cfg: StudyConfig, seed: int, max_frames: int | None = None) -> str:
        main = config_hash([cfg.tasks, seed, cfg.probe.max_frames, cfg.probe.max_frames_per_batch, cfg.probe.end_to_end_rate(),
                            cfg.backbone, cfg.backbone_args, cfg.data.max_frames_per_batch])
        return main if max_frames is None else config_hash([main, {"max_frames": max_frames}])

    def read(self, run_dir: Path) -> Any:
        return read_probe_json(self.result_path(run_dir))


class ProbeOwner(JobOwner):
    """``probe --fit_run=RUN``: a finished fit run's checkpoint probed at another budget, a point of
    a learning curve (``probe.json``)."""

    kind, subcommand, config_file, result_file = "probe", "probe", "probe.yaml", "probe.json"
    options = _PROBE_OPTIONS
    placement = ("fit_run", "data.root", "data.num_workers", "accelerator", "out")

    def config(self, cfg: StudyConfig, fit_dir: Path, run: dict[str, Any], seed: int, budget: int, run_dir: Path) -> dict[str, Any]:
        """Frozen probes of the checkpoint of the fit run in ``fit_dir`` on every task at ``budget``
        frames with the settings of its main probe (``run``: its fit config, ``fit_overrides`` merged in)."""
        probe = dict(run.get("probe") or {})
        return {"fit_run": str(fit_dir),
                "data": {"root": str(probe.get("data_root") or run["data"]["root"]),
                         "max_frames_per_batch": int(probe.get("max_frames_per_batch", cfg.probe.max_frames_per_batch)),
                         "num_workers": int(probe.get("num_workers", 0))},
                "tasks": list(probe.get("tasks", cfg.tasks)), "seed": seed, "max_frames": budget,
                "lr": float(probe.get("lr", cfg.probe.lr)), "k": int(probe.get("k", 3)),
                "eval_split": str(probe.get("eval_split", "test")), "accelerator": _accelerator(cfg),
                "out": str(Path(run_dir) / self.result_file)}

    def legacy_fingerprint(self, config: dict[str, Any], fit_fingerprint: str) -> str:
        settings = {"tasks": config["tasks"], "seed": config["seed"], "max_frames": config["max_frames"], "lr": config["lr"],
                    "max_frames_per_batch": config["data"]["max_frames_per_batch"], "k": config["k"],
                    "eval_split": config["eval_split"]}
        return config_hash([fit_fingerprint, settings])

    def read(self, run_dir: Path) -> Any:
        return read_probe_json(self.result_path(run_dir))


class EvaluateOwner(JobOwner):
    """``evaluate``: a probe a finished run recorded, or a reference policy, rolled out in the
    simulator (``evaluate.json``)."""

    kind, subcommand, config_file, result_file = "evaluate", "evaluate", "evaluate.yaml", "evaluate.json"
    options = ("--progress=false",)  # a job's log is a file
    placement = ("data.root", "source", "accelerator", "wandb", "out")

    def config(self, cfg: StudyConfig, spec: EvaluateSpec, data_root: Path, task: str, run_dir: Path, name: str,
               rolled: dict[str, Any]) -> dict[str, Any]:
        """The evaluation of ``rolled`` (``{"policy": P}``, or ``{"source": RESULT, "probe_seed": S}``)
        on ``task``, with the section's settings; ``name``: its W&B name."""
        config: dict[str, Any] = {**rolled, "data": {"root": str(data_root)}, "task": task}
        if spec.episodes is not None:  # none: the command's own default
            config["episodes"] = spec.episodes
        return {**config, "split": spec.split, "mode": spec.mode, "max_steps": spec.max_steps, "accelerator": _accelerator(cfg),
                "wandb": {"project": cfg.wandb.project, "group": cfg.group, "name": name}, "out": str(run_dir)}

    def legacy_fingerprint(self, spec: EvaluateSpec, task: str, policy: str | None = None, source_fingerprint: str = "",
                           probe_seed: int | None = None) -> str:
        head = ["reference", policy, task] if policy is not None else ["probe", source_fingerprint, task, probe_seed]
        return config_hash([*head, spec.episodes, spec.split, spec.mode, spec.max_steps])

    def read(self, run_dir: Path) -> Any:
        from embodied_aux.evaluate.result import EvalResult

        path = self.result_path(run_dir)
        return EvalResult.from_json(path) if path.is_file() else None

    def done(self, result: Any) -> bool:
        return result is not None


class DecodeOwner(JobOwner):
    """``decode``: decoding probes of a finished fit run's checkpoint, or of the untrained
    architecture (``decode.json``)."""

    kind, subcommand, config_file, result_file = "decode", "decode", "decode.yaml", "decode.json"
    placement = ("data.root", "fit_run", "accelerator", "wandb", "out", "episode_cache")
    #: the controls each checkpoint's job runs beside its belief (the untrained one is its own job)
    controls = ("memoryless", "constant", "shuffled")
    #: folder beside the decoding jobs' own where they share the chosen episodes and their targets
    #: (`embodied_aux.decode.episodes`): checkpoint-independent, so built by the first job and read by the rest
    episode_cache = ".episodes"

    def config(self, cfg: StudyConfig, spec: DecodeSpec, data_root: Path, seed: int, run_dir: Path, name: str,
               decoded: dict[str, Any]) -> dict[str, Any]:
        """The decoding job of ``decoded`` (``{"fit_run": DIR}``, or ``{"untrained": True, "backbone":
        ..., ...}``) at ``seed``, with the section's settings; ``name``: its W&B name."""
        from embodied_aux.decode.settings import DecodeSettings

        accelerator = "cuda" if cfg.trainer.get("accelerator") in ("gpu", "cuda") else "cpu"
        # the logistic path's stride and iterations are written out (not left to decode's defaults) so that a changed default is a new job
        return {**decoded, "data": {"root": str(data_root)}, "tasks": list(spec.tasks or cfg.tasks), "seed": seed,
                "train_episodes": spec.train_episodes, "val_episodes": spec.val_episodes, "test_episodes": spec.test_episodes,
                "controls": list(self.controls), "decoders": list(spec.decoders),
                "logistic_stride": DecodeSettings().logistic_stride,
                "logistic_max_iter": DecodeSettings().logistic_max_iter, "accelerator": accelerator,
                "wandb": {"project": cfg.wandb.project, "group": cfg.group, "name": name}, "out": str(run_dir),
                "episode_cache": str(Path(run_dir).parent / self.episode_cache)}

    def legacy_fingerprint(self, cfg: StudyConfig, spec: DecodeSpec, seed: int, fit_fingerprint: str | None = None) -> str:
        key = [spec.tasks or cfg.tasks, spec.train_episodes, spec.val_episodes, spec.test_episodes, spec.decoders]
        if fit_fingerprint is not None:
            return config_hash(["checkpoint", fit_fingerprint, seed, *key])
        hidden = (cfg.fit_overrides.get("model") or {}).get("hidden_size")
        return config_hash(["untrained", seed, cfg.backbone, cfg.backbone_args, hidden, *key])

    def read(self, run_dir: Path) -> Any:
        from embodied_aux.decode.result import DecodeResult

        path = self.result_path(run_dir)
        return DecodeResult.from_json(path) if path.is_file() else None

    def done(self, result: Any) -> bool:
        return result is not None and bool(result.scores)


FIT, BASELINES, END_TO_END_PROBE, PROBE, EVALUATE, DECODE = (FitOwner(), BaselinesOwner(), EndToEndOwner(), ProbeOwner(),
                                                             EvaluateOwner(), DecodeOwner())
#: Every kind of job, by name.
KINDS: dict[str, JobOwner] = {o.kind: o for o in (FIT, BASELINES, END_TO_END_PROBE, PROBE, EVALUATE, DECODE)}
assert END_TO_END == END_TO_END_PROBE.kind  # the row and the kind share their name


def owner(kind: str) -> JobOwner:
    """The owner of ``kind`` (a one-line `UserError` for a kind this embodied-aux does not know)."""
    try:
        return KINDS[kind]
    except KeyError:
        raise UserError(f"unknown kind of study job {kind!r}; this embodied-aux knows {', '.join(KINDS)}") from None
