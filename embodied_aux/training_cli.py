"""LightningCLI for pretraining: ``embodied-aux fit --loss=NAME [--loss_args.KEY=VALUE] --data.root=DIR``.

``--loss`` takes an objective's entry-point name and ``--loss_args`` its keyword arguments; both are
linked into `PretrainModule` as plain data and checked against the objective's signature when it is
built, so only the chosen plugin is imported, ``--print_config`` output runs again unchanged and the
checkpoint loads with ``weights_only=True``. W&B is the default logger (offline, said in one line,
when no account is configured). After ``fit`` the run directory holds ``run.json``: status, best
checkpoint, final validation metrics, frames and wall time, and the probe results when the
`FreezeAndProbe` callback ran.
"""
from __future__ import annotations

import json
import logging
import os
import re
import sys
import time
import warnings
from pathlib import Path
from typing import Any, Literal, Sequence

from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI

from embodied_aux.atomic import atomic_write_json
from embodied_aux.callbacks import FrameBudget, lightning_advisories_silenced
from embodied_aux.data.datamodule import TrajectoryDataModule
from embodied_aux.errors import NonFiniteLossError, OneLineOptionErrors, OptionError, UserError
from embodied_aux.pretrain import PretrainModule
from embodied_aux.options import WANDB_MODES
from embodied_aux.wandb_mode import (choose_wandb_mode, init_timeout_s, quiet_wandb, resolve_wandb_mode, run_line,
                                     wandb_account_configured)

WANDB_LOGGER = "lightning.pytorch.loggers.WandbLogger"


def _loss_name_type() -> Any:
    """``Literal`` of installed objective names (metadata only, nothing imported); ``str`` if none."""
    from embodied_aux.losses.registry import discover_losses

    names = tuple(discover_losses())
    return Literal[names] if names else str  # type: ignore[valid-type]


class CLIParser(OneLineOptionErrors, LightningArgumentParser):
    """LightningCLI's parser with one-line option errors (option, value, what it accepts).

    LightningCLI builds every parser (the main one and each subcommand's) from this class, so
    abbreviations are off everywhere, as in `embodied_aux.options.OptionParser`: ``--loss_a`` is a
    typo to report, not ``--loss_args`` guessed.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)


#: ``--ckpt_path`` values Lightning resolves itself (not file names).
SPECIAL_CKPT_PATHS = ("last", "best", "hpc", "registry")


def drop_unset_wandb_anonymous(logger: Any) -> None:
    """Keep Lightning's ``WandbLogger`` from handing ``wandb.init`` an ``anonymous=None`` it never set.

    Why: Lightning always passes the key (None unless ``anonymous=True``), and wandb (0.32 here)
    warns "The anonymous setting has no effect and will be removed" whenever it is passed at all,
    so every run's log opened with that line. The logger builds its run lazily from this dict,
    so dropping the unset key before the first use is enough; an explicit ``anonymous=True`` stays.
    """
    init = getattr(logger, "_wandb_init", None)
    if isinstance(init, dict) and "anonymous" in init and init["anonymous"] is None:
        del init["anonymous"]


class EmbodiedAuxCLI(LightningCLI):
    """LightningCLI with ``--loss``/``--loss_args``, frame budget, checkpointing and probe options.

    Every option is checked before anything is written or trained: the dataset
    (`embodied_aux.data.validate`), trainer limits that would train nothing, ``--ckpt_path``, and
    the classes the options build (a ``ValueError`` from a constructor or Lightning's
    ``MisconfigurationException`` becomes an `OptionError`). A command that fails with a user
    error removes what it wrote under ``--trainer.default_root_dir`` (checkpoints excepted), so
    the corrected rerun starts clean.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self._run_root: Path | None = None
        self._files_before: set[Path] = set()
        try:
            super().__init__(*args, **kwargs)
        except NonFiniteLossError:
            raise  # the run is kept: run.json says failed, and why
        except UserError:
            self._discard_partial_run()
            raise

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        parser.add_argument("--loss", type=_loss_name_type(), default="imitation",
                            help="pretraining objective: an entry-point name listed by 'embodied-aux losses'")
        parser.add_argument("--loss_args", type=dict[str, Any], default={},
                            help="keyword arguments of the objective, e.g. --loss_args.horizon=8")
        parser.add_argument("--wandb.mode", type=Literal[WANDB_MODES] | None, default=None,  # type: ignore[valid-type]
                            help="W&B mode of the run's logger (default: WANDB_MODE, else online only with an account)")
        parser.link_arguments("loss", "model.loss_name")
        parser.link_arguments("loss_args", "model.loss_args")
        parser.add_lightning_class_args(FrameBudget, "budget")
        parser.add_lightning_class_args(ModelCheckpoint, "checkpoint")
        parser.set_defaults({
            "checkpoint.monitor": "val/loss",
            "checkpoint.mode": "min",
            "checkpoint.save_last": True,
            "checkpoint.filename": "best-{epoch}-{step}",
            "checkpoint.auto_insert_metric_name": False,
        })
        try:
            from embodied_aux.probe.callback import FreezeAndProbe
        except ImportError:  # the probe package is optional while it is being built
            FreezeAndProbe = None  # noqa: N806
        if FreezeAndProbe is not None:
            parser.add_lightning_class_args(FreezeAndProbe, "probe")
        parser.set_defaults({
            "trainer.logger": {"class_path": WANDB_LOGGER, "init_args": {"project": "embodied-aux"}},
            "trainer.accelerator": "auto",
            "trainer.max_epochs": -1,
            "trainer.log_every_n_steps": 10,
        })

    def parse_arguments(self, parser: LightningArgumentParser, args: Any) -> None:
        """Parse, then check the dataset and the options before Lightning prints or builds anything."""
        super().parse_arguments(parser, args)
        subcommand = self.config.get("subcommand")
        config = self.config[subcommand] if subcommand else self.config
        info = self._resolve_backbone(config)
        check_options(config, info, fit=subcommand == "fit")
        if subcommand == "fit":
            check_trainer_limits(config["trainer"])
        # before LightningCLI reads hyperparameters from it (a raw torch.load traceback otherwise)
        ckpt_path = config.get("ckpt_path")
        if str(ckpt_path) == "last":  # Lightning's pick, checked like a named file
            ckpt_path = last_checkpoint(checkpoint_dir(config))
        check_ckpt_path(ckpt_path, resume=subcommand == "fit")
        if subcommand in ("validate", "test") and not config.get("ckpt_path"):
            raise OptionError(f"{subcommand} needs --ckpt_path: a checkpoint to evaluate (without one it scores random weights)")
        root = Path(config["trainer"].get("default_root_dir") or os.getcwd())
        self._run_root = root
        self._files_before = set(root.rglob("*")) if root.exists() else set()

    def _parse_ckpt_path(self) -> None:
        """``--ckpt_path=FILE`` resumes with the options given, as ``--ckpt_path=last`` does.

        LightningCLI would parse the checkpoint's hyperparameters back in as ``--model.*`` options;
        ours also record what the module derived (``agent_spec``, a feature dataset's nested
        ``backbone_args``), which no option accepts, so a resume by file name failed. Instead the
        checkpoint is checked against the options that decide its weights and objective
        (`check_resume_matches`): a mismatch is a one-line error naming the option, not a
        ``load_state_dict`` traceback or a run that silently trains another objective.
        """
        subcommand = self.config.get("subcommand")
        config = self.config[subcommand] if subcommand else self.config
        ckpt_path = config.get("ckpt_path")
        if ckpt_path and str(ckpt_path) not in SPECIAL_CKPT_PATHS and Path(ckpt_path).is_file():
            check_resume_matches(ckpt_path, config)

    def _run_subcommand(self, subcommand: str) -> None:
        """Run it; a resume (``--ckpt_path``) writes into its own run's checkpoint folder, so
        Lightning's caution that the folder is not empty says nothing there."""
        config = self.config[subcommand] if subcommand in self.config else self.config
        with warnings.catch_warnings():
            if config.get("ckpt_path"):
                warnings.filterwarnings("ignore", message=r"Checkpoint directory .* exists and is not empty", category=UserWarning)
            try:
                super()._run_subcommand(subcommand)
            except NonFiniteLossError as exc:
                if subcommand != "fit":
                    raise
                # a diverged run is a failed one, never "finished"
                write_run_summary(self, time.time() - getattr(self, "_started", time.time()), error=str(exc))
                finish_wandb()
                run_json = Path(self.trainer.default_root_dir) / "run.json"
                raise NonFiniteLossError(f"{exc}; the run is recorded as failed in {run_json}") from None

    def before_instantiate_classes(self) -> None:
        config = self.config[self.subcommand] if self.subcommand else self.config
        trainer = config["trainer"]
        root = Path(trainer.get("default_root_dir") or os.getcwd())
        if config["checkpoint"].get("dirpath") is None:
            # One place for checkpoints whatever the logger (Lightning would nest them under a
            # logger-specific project/version folder).
            config["checkpoint"]["dirpath"] = str(root / "checkpoints")
        logger = trainer.get("logger")
        loggers = logger if isinstance(logger, list) else [logger]
        mode = (config.get("wandb") or {}).get("mode")
        for spec in loggers:
            if getattr(spec, "class_path", None) == WANDB_LOGGER:
                quiet_wandb()  # the command names its run in one line at the end, not wandb's ~25
                if mode:
                    os.environ["WANDB_MODE"] = mode
                init = spec.init_args
                if init.get("save_dir") in (None, "", "."):  # WandbLogger's default is the cwd
                    init["save_dir"] = str(root)
                Path(init["save_dir"]).mkdir(parents=True, exist_ok=True)
                if init.get("offline"):
                    continue
                if os.environ.get("WANDB_MODE") is None and not wandb_account_configured():
                    os.environ["WANDB_MODE"] = "offline"
                    print(f"W&B: no account configured, logging offline under {init['save_dir']}/wandb; "
                          f"upload later with 'wandb sync {init['save_dir']}/wandb/offline-run-*'", file=sys.stderr)
                elif choose_wandb_mode(None, init["save_dir"]) != resolve_wandb_mode(None):  # online cannot work here
                    os.environ["WANDB_MODE"] = "offline"
                # a server that takes the connection but never answers: bounded, then one line (cli.py)
                os.environ.setdefault("WANDB_INIT_TIMEOUT", str(init_timeout_s()))
        self._started = time.time()

    def _set_seed(self) -> None:
        """Seed as LightningCLI does, but say "Seed set to N" only once the classes are built, so an
        option that a constructor rejects is the only line printed."""
        seed_log = logging.getLogger("lightning.fabric.utilities.seed")
        level = seed_log.level
        seed_log.setLevel(logging.WARNING)
        try:
            super()._set_seed()
        finally:
            seed_log.setLevel(level)

    def after_instantiate_classes(self) -> None:
        seed = self._get(self.config, "seed_everything")
        if seed is not False and self.trainer.is_global_zero:
            logging.getLogger("lightning.fabric.utilities.seed").info(f"Seed set to {seed}")
        for logger in self.trainer.loggers:
            drop_unset_wandb_anonymous(logger)

    def instantiate_classes(self) -> None:
        try:
            super().instantiate_classes()
        except UserError:
            raise
        except ValueError as exc:  # a constructor's check of an option value (STYLE.md 1)
            raise OptionError(f"bad option value: {exc}") from None

    def instantiate_trainer(self, **kwargs: Any) -> Any:
        from lightning.fabric.utilities.exceptions import MisconfigurationException

        from embodied_aux.checkpoint_io import use_atomic_checkpoints

        try:
            trainer = super().instantiate_trainer(**kwargs)
        except (MisconfigurationException, ValueError, ImportError) as exc:  # e.g. an accelerator not installed
            raise OptionError(f"--trainer: {' '.join(str(exc).split())}") from None
        return use_atomic_checkpoints(trainer)  # never a truncated last.ckpt (embodied_aux.checkpoint_io)

    def _discard_partial_run(self) -> None:
        """Remove the files this command created under the run folder (never a checkpoint)."""
        import shutil

        root = self._run_root
        if root is None or not root.exists() or int(os.environ.get("RANK", os.environ.get("LOCAL_RANK", 0))) != 0:
            return  # (DDP: only rank 0 cleans up)
        new = sorted((p for p in root.rglob("*") if p not in self._files_before), key=lambda p: len(p.parts), reverse=True)
        if any(p.suffix == ".ckpt" for p in new):
            return  # training got far enough to save: keep the run (it can be resumed)
        for p in new:
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)
        if not self._files_before and root.is_dir() and not any(root.iterdir()):
            root.rmdir()

    @staticmethod
    def _resolve_backbone(config: Any) -> dict[str, Any]:
        """Pick/check the backbone against the dataset: features datasets get ``precomputed`` and
        their channels; a backbone that does not fit the data is a one-line error naming the option."""
        from embodied_aux.backbones import resolve_backbone
        from embodied_aux.data.validate import validate_dataset

        root = config["data"].get("root")
        if not root:
            raise UserError("--data.root is required: a dataset folder made by 'embodied-aux make-data' or 'embed'")
        model = config["model"]
        info = validate_dataset(root)
        spec = resolve_backbone(info, model.get("backbone"), model.get("backbone_args"))
        model["backbone"], model["backbone_args"] = spec.name, spec.args
        if model.get("in_channels") is None and spec.out_channels is not None:
            model["in_channels"] = spec.out_channels
        return info

    def after_fit(self) -> None:
        lines = write_run_summary(self, time.time() - getattr(self, "_started", time.time()))
        wandb_line = wandb_run_line(self.trainer)
        finish_wandb()
        for line in [*lines, *([f"  {wandb_line}"] if wandb_line and lines else [])]:
            print(line, flush=True)


def check_options(config: Any, info: dict[str, Any], fit: bool) -> None:
    """``--data.tasks``, ``--loss``/``--loss_args`` and (for ``fit``) ``--probe.tasks`` against the
    dataset, before the trainer starts (the same checks run again where the parts are used)."""
    from embodied_aux.data.datamodule import _as_tasks
    from embodied_aux.pretrain import build_loss

    available = list(info.get("tasks", []))
    unknown = [t for t in _as_tasks(config["data"].get("tasks") or []) if t not in available]
    if unknown:
        raise OptionError(f"--data.tasks: {', '.join(unknown)} not in dataset {config['data']['root']} "
                          f"(available: {', '.join(available) or 'none'})")
    if "loss" in config:
        build_loss(config["loss"], config.get("loss_args"))
    probe = config.get("probe")
    if fit and probe is not None and probe.get("enabled"):
        from embodied_aux.probe.callback import FreezeAndProbe

        FreezeAndProbe.check_data(probe.get("data_root") or config["data"]["root"], list(probe.get("tasks") or []))


def check_trainer_limits(trainer: Any) -> None:
    """Limits that would make ``fit`` train nothing (and report "finished") or that Lightning
    rejects only after the run has started."""
    for key in ("max_steps", "max_epochs"):
        value = trainer.get(key)
        if value is None:
            continue
        if value == 0:
            raise OptionError(f"--trainer.{key}=0: nothing would be trained (expected a positive number, or -1 for no limit)")
        if value < -1:
            raise OptionError(f"--trainer.{key}={value}: expected a positive number, or -1 for no limit")


def checkpoint_dir(config: Any) -> Path:
    """Where ``fit`` writes its checkpoints: ``--checkpoint.dirpath``, else ``RUN/checkpoints``."""
    dirpath = config["checkpoint"].get("dirpath")
    root = Path(config["trainer"].get("default_root_dir") or os.getcwd())
    return Path(dirpath) if dirpath else root / "checkpoints"


def last_checkpoint(folder: Path) -> str | None:
    """The file ``--ckpt_path=last`` resumes: as Lightning picks it (``last*.ckpt``, the newest),
    or None when there is none (Lightning then starts afresh, with a warning)."""
    if not folder.is_dir():
        return None
    found = [p for p in folder.iterdir() if p.suffix == ".ckpt" and re.match(r"^last(-\d+)?$", p.stem) and p.is_file()]
    return str(max(found, key=lambda p: p.stat().st_mtime)) if found else None


def check_ckpt_path(ckpt_path: str | None, resume: bool) -> None:
    """``--ckpt_path`` must be an embodied-aux checkpoint that loads without unpickling code; it is
    opened by the artifacts layer's one reader, so its errors read as the probe's do."""
    if ckpt_path is None or str(ckpt_path) in SPECIAL_CKPT_PATHS:
        return
    from embodied_aux.artifacts import read_checkpoint

    where = "--ckpt_path: "
    ckpt = read_checkpoint(ckpt_path, where=where, noun="pretraining checkpoint")
    if not isinstance(ckpt, dict) or "state_dict" not in ckpt or "loss_name" not in dict(ckpt.get("hyper_parameters") or {}):
        raise OptionError(f"{where}{ckpt_path}: not an embodied-aux pretraining checkpoint (no state_dict/loss_name)")
    if resume and not {"optimizer_states", "loops"} <= set(ckpt):
        raise OptionError(f"{where}{ckpt_path}: holds weights only, not a training state to resume "
                          "(use a checkpoint from the run's checkpoints/ folder)")


#: Hyperparameters a checkpoint must share with the options it is resumed or evaluated with, and
#: the option that sets each (lr, weight decay and seed may change on a resume).
RESUME_MUST_MATCH = {"loss_name": "--loss", "loss_args": "--loss_args", "backbone": "--model.backbone",
                     "backbone_args": "--model.backbone_args", "in_channels": "--model.in_channels",
                     "hidden_size": "--model.hidden_size", "prev_action_embed": "--model.prev_action_embed"}


def check_resume_matches(ckpt_path: str, config: Any) -> None:
    """The checkpoint's recorded hyperparameters against ``config``'s model options (see
    `RESUME_MUST_MATCH`); the first difference is an `OptionError` naming its option."""
    import torch

    hp = dict((torch.load(ckpt_path, map_location="cpu", weights_only=True) or {}).get("hyper_parameters") or {})
    model = config["model"]
    for key, option in RESUME_MUST_MATCH.items():
        if key not in hp:
            continue
        ours = model.get(key)
        theirs = hp[key]
        if key in ("loss_args", "backbone_args"):
            ours, theirs = _plain(ours or {}), _plain(theirs or {})
        if ours is None and key in ("backbone", "in_channels"):
            continue  # resolved from the data; nothing chosen
        if ours != theirs:
            raise OptionError(f"--ckpt_path: {ckpt_path} was trained with {option}={json.dumps(theirs, default=str)}, "
                              f"but this command has {json.dumps(ours, default=str)}; resume with the run's own config "
                              "(--config=RUN/config.yaml) or start a new run folder")


def _plain(value: Any) -> Any:
    """A jsonargparse Namespace or dict as plain, comparable data."""
    if hasattr(value, "as_dict"):
        value = value.as_dict()
    return json.loads(json.dumps(value, sort_keys=True, default=str))


def finish_wandb() -> None:
    """Close the W&B run a command opened (Lightning leaves it open for notebooks), so its files are
    flushed and a later run in the same process gets a run of its own; then end wandb's session.

    Why the session too: wandb reads ``WANDB_MODE`` and the other ``WANDB_*`` settings once per
    session, so a second command in the same process (a notebook, a test) kept the first one's
    mode: a fit with W&B disabled followed by an offline one wrote no run ("Changes to your
    `wandb` environment variables will be ignored"). ``wandb.teardown`` ends it; the next
    ``wandb.init`` starts a fresh one.
    """
    wandb = sys.modules.get("wandb")
    if wandb is None:
        return
    if getattr(wandb, "run", None) is not None:
        wandb.finish()
    teardown = getattr(wandb, "teardown", None)
    if teardown is not None:
        teardown()


def wandb_run_line(trainer: Any) -> str | None:
    """The line naming the run's W&B run (`embodied_aux.wandb_mode.run_line`), or None: no W&B
    logger, or its run never started (rank zero only)."""
    from lightning.pytorch.loggers import WandbLogger

    for logger in getattr(trainer, "loggers", []):
        run = getattr(logger, "_experiment", None) if isinstance(logger, WandbLogger) else None
        if run is not None and trainer.is_global_zero:
            mode = "offline" if getattr(getattr(run, "settings", None), "_offline", False) else resolve_wandb_mode(None)
            return run_line(getattr(run, "dir", None), mode, getattr(run, "url", None) if mode == "online" else None)
    return None


def closing_lines(summary: dict[str, Any], run_dir: Path, budget: int | None) -> list[str]:
    """What ``fit`` ends by saying: how much it trained, the checkpoint, the run folder, the probes.

    >>> for line in closing_lines({"status": "finished", "loss_name": "imitation", "frames": 4073, "steps": 2, "wall_time_s": 41.2,
    ...                            "best_checkpoint": "r/checkpoints/best-0-1.ckpt", "probe": None}, Path("r"), 3000):
    ...     print(line)
    embodied-aux fit: finished: imitation, 4,073 frames (budget 3,000) in 2 steps, 41 s
      checkpoint: r/checkpoints/best-0-1.ckpt (last: r/checkpoints/last.ckpt)
      run folder: r (run.json, config.yaml, checkpoints/)
    """
    frames = summary.get("frames")
    trained = f"{frames:,} frames" if frames is not None else "frames not counted"
    if budget is not None:
        trained += f" (budget {budget:,})"
    lines = [f"embodied-aux fit: {summary['status']}: {summary.get('loss_name')}, {trained} in {summary.get('steps')} steps, "
             f"{summary.get('wall_time_s', 0):.0f} s"]
    best = summary.get("best_checkpoint")
    last = run_dir / "checkpoints" / "last.ckpt"
    if best:
        lines.append(f"  checkpoint: {best}" + (f" (last: {last})" if Path(best) != last else ""))
    else:
        lines.append("  checkpoint: none written")
    lines.append(f"  run folder: {run_dir} (run.json, config.yaml, checkpoints/)")
    probe = summary.get("probe")
    if probe:
        from embodied_aux.artifacts import ProbeSummary

        ps = ProbeSummary.from_dict(probe)
        for res in ps.results:
            lines.append(f"  probe {res.task} (seed {res.seed}): {res.headline()}")
        lines.append(f"  probe folders: {Path(str(ps.results[0].out_dir)).parent if ps.results and ps.results[0].out_dir else '-'}"
                     f"; summary: {run_dir / 'checkpoints' / 'probe.json'}")
    return lines


def write_run_summary(cli: LightningCLI, wall_time_s: float, error: str | None = None) -> list[str]:
    """Write ``run.json`` in the run directory (rank zero), atomically; returns the lines ``fit``
    ends with (`closing_lines`; none on other ranks or after an error).

    ``error``: why training stopped early (a non-finite loss); the status is then ``failed``, the
    message is kept under ``error``, and no closing lines are returned (the error is the
    command's one line). Non-finite metrics are written as null (JSON has no NaN).
    """
    trainer = cli.trainer
    if not trainer.is_global_zero:
        return []
    ckpt = trainer.checkpoint_callback
    metrics = {k: _finite_or_none(float(v)) for k, v in trainer.callback_metrics.items()
               if k.startswith(("val/", "train/")) and v.numel() == 1}
    budget = next((c for c in trainer.callbacks if isinstance(c, FrameBudget)), None)
    probe = next((c for c in trainer.callbacks if type(c).__name__ == "FreezeAndProbe"), None)
    model = cli.model
    summary = {
        "status": "failed" if error else "interrupted" if trainer.interrupted else "finished",
        "loss_name": model.hparams.get("loss_name"),
        "loss_args": model.hparams.get("loss_args") or {},
        "loss_version": model.hparams.get("loss_version", ""),
        "action_metric": getattr(model.loss, "action_metric", None),
        "seed": cli.config["fit"].get("seed_everything") if "fit" in cli.config else None,
        "best_checkpoint": (ckpt.best_model_path or ckpt.last_model_path) if isinstance(ckpt, ModelCheckpoint) else None,
        "best_score": float(ckpt.best_model_score) if isinstance(ckpt, ModelCheckpoint) and ckpt.best_model_score is not None else None,
        "pretrain_metrics": metrics,
        "frames": budget.frames_seen if budget else None,
        "steps": trainer.global_step,
        "wall_time_s": round(wall_time_s, 2),
        "probe": probe.summary.to_dict() if probe is not None and probe.summary is not None else None,  # = probe.json
    }
    if error:
        summary["error"] = error
    out = Path(trainer.default_root_dir) / "run.json"
    atomic_write_json(out, summary, indent=2, sort_keys=False, default=str)
    if error:
        return []
    return closing_lines(summary, Path(trainer.default_root_dir), budget.max_frames if budget else None)


def _finite_or_none(value: float) -> float | None:
    import math

    return value if math.isfinite(value) else None


def run_lightning_cli(argv: Sequence[str]) -> EmbodiedAuxCLI:
    """Run ``fit``/``validate``/``test`` with the given arguments (the first is the subcommand)."""
    with lightning_advisories_silenced(), warnings.catch_warnings():
        # LightningCLI 2.6 calls jsonargparse functions that jsonargparse has since deprecated
        # (Lightning's to update; nothing a user can act on). Only inside this call.
        warnings.filterwarnings("ignore", category=DeprecationWarning, module=r"lightning\.pytorch\.cli")
        return _cli(argv)


def _cli(argv: Sequence[str]) -> EmbodiedAuxCLI:
    return EmbodiedAuxCLI(
        PretrainModule,
        TrajectoryDataModule,
        parser_class=CLIParser,
        seed_everything_default=0,
        auto_configure_optimizers=False,
        save_config_kwargs={"overwrite": True},
        # from the console script argv is sys.argv[1:]: let LightningCLI read it there (passing both
        # prints a warning meant for notebooks)
        args=None if list(argv) == sys.argv[1:] else list(argv),
    )
