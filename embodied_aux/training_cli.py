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
import os
import sys
import time
import warnings
from pathlib import Path
from typing import Any, Literal, Sequence

from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI

from embodied_aux.callbacks import FrameBudget, lightning_advisories_silenced
from embodied_aux.data.datamodule import TrajectoryDataModule
from embodied_aux.errors import UserError
from embodied_aux.pretrain import PretrainModule

WANDB_LOGGER = "lightning.pytorch.loggers.WandbLogger"


def _loss_name_type() -> Any:
    """``Literal`` of installed objective names (metadata only, nothing imported); ``str`` if none."""
    from embodied_aux.losses.registry import discover_losses

    names = tuple(discover_losses())
    return Literal[names] if names else str  # type: ignore[valid-type]


def wandb_account_configured() -> bool:
    """True when W&B has credentials: an API key in the environment or a netrc entry."""
    if os.environ.get("WANDB_API_KEY"):
        return True
    netrc = Path(os.environ.get("NETRC", Path.home() / ".netrc"))
    try:
        return "api.wandb.ai" in netrc.read_text()
    except OSError:
        return False


class EmbodiedAuxCLI(LightningCLI):
    """LightningCLI with ``--loss``/``--loss_args``, frame budget, checkpointing and probe options."""

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        parser.add_argument("--loss", type=_loss_name_type(), default="imitation",
                            help="pretraining objective: an entry-point name listed by 'embodied-aux losses'")
        parser.add_argument("--loss_args", type=dict[str, Any], default={},
                            help="keyword arguments of the objective, e.g. --loss_args.horizon=8")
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

    def before_instantiate_classes(self) -> None:
        config = self.config[self.subcommand] if self.subcommand else self.config
        self._resolve_backbone(config)
        trainer = config["trainer"]
        root = Path(trainer.get("default_root_dir") or os.getcwd())
        if config["checkpoint"].get("dirpath") is None:
            # One place for checkpoints whatever the logger (Lightning would nest them under a
            # logger-specific project/version folder).
            config["checkpoint"]["dirpath"] = str(root / "checkpoints")
        logger = trainer.get("logger")
        loggers = logger if isinstance(logger, list) else [logger]
        for spec in loggers:
            if getattr(spec, "class_path", None) == WANDB_LOGGER:
                init = spec.init_args
                if init.get("save_dir") in (None, "", "."):  # WandbLogger's default is the cwd
                    init["save_dir"] = str(root)
                Path(init["save_dir"]).mkdir(parents=True, exist_ok=True)
                if not init.get("offline") and os.environ.get("WANDB_MODE") is None and not wandb_account_configured():
                    os.environ["WANDB_MODE"] = "offline"
                    print(f"W&B: no account configured, logging offline under {init['save_dir']}/wandb; "
                          f"upload later with 'wandb sync {init['save_dir']}/wandb/offline-run-*'", file=sys.stderr)
        self._started = time.time()

    @staticmethod
    def _resolve_backbone(config: Any) -> None:
        """Pick/check the backbone against the dataset: features datasets get ``precomputed`` and
        their channels; a backbone that does not fit the data is a one-line error naming the option."""
        from embodied_aux.backbones import resolve_backbone
        from embodied_aux.data.shards import read_dataset_info

        root = config["data"].get("root")
        if not root:
            raise UserError("--data.root is required: a dataset folder made by 'embodied-aux make-data' or 'embed'")
        model = config["model"]
        spec = resolve_backbone(read_dataset_info(root), model.get("backbone"), model.get("backbone_args"))
        model["backbone"], model["backbone_args"] = spec.name, spec.args
        if model.get("in_channels") is None and spec.out_channels is not None:
            model["in_channels"] = spec.out_channels

    def after_fit(self) -> None:
        write_run_summary(self, time.time() - getattr(self, "_started", time.time()))
        finish_wandb()


def finish_wandb() -> None:
    """Close the W&B run a command opened (Lightning leaves it open for notebooks), so its files are
    flushed and a later run in the same process gets a run of its own."""
    wandb = sys.modules.get("wandb")
    if wandb is not None and getattr(wandb, "run", None) is not None:
        wandb.finish()


def write_run_summary(cli: LightningCLI, wall_time_s: float) -> None:
    """Write ``run.json`` in the run directory (rank zero), atomically."""
    trainer = cli.trainer
    if not trainer.is_global_zero:
        return
    ckpt = trainer.checkpoint_callback
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if k.startswith(("val/", "train/")) and v.numel() == 1}
    budget = next((c for c in trainer.callbacks if isinstance(c, FrameBudget)), None)
    probe = next((c for c in trainer.callbacks if type(c).__name__ == "FreezeAndProbe"), None)
    model = cli.model
    summary = {
        "status": "interrupted" if trainer.interrupted else "finished",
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
    out = Path(trainer.default_root_dir) / "run.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(summary, indent=2, default=str))
    os.replace(tmp, out)
    where = summary["best_checkpoint"] or "(no checkpoint)"
    print(f"embodied-aux fit: {summary['status']}; checkpoint: {where}; summary: {out}", file=sys.stderr)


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
        seed_everything_default=0,
        auto_configure_optimizers=False,
        save_config_kwargs={"overwrite": True},
        args=list(argv),
    )
