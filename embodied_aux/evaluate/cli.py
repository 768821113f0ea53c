"""``embodied-aux evaluate``: roll a probed policy (or a reference policy) out in the embedded world."""
from __future__ import annotations

import json
import sys
from typing import Literal, Sequence

from embodied_aux.options import OptionParser, add_progress, add_settings_arguments, settings_from

__all__ = ["evaluate_main", "evaluate_parser"]


def evaluate_parser() -> OptionParser:
    from embodied_aux.artifacts import PROBE_TASKS
    from embodied_aux.evaluate.settings import EvaluateSettings

    p = OptionParser(prog="embodied-aux evaluate",
                     description="Closed-loop evaluation: run a probe's policy (frozen representation + its trained goal "
                     "encoder, fusion and readout) in the embedded simulator on a split's episodes; success, SPL, steps, "
                     "collisions with 95%% CIs over episodes. Writes evaluate.json and evaluate.md.")
    p.add_argument("--ckpt_path", type=str | None, default=None, help="probe checkpoint (a probe run's checkpoints/last.ckpt)")
    p.add_argument("--data.root", type=str, required=True, help="dataset folder made by make-data (its dataset.json's settings)")
    p.add_argument("--task", type=Literal[PROBE_TASKS] | None, default=None,  # type: ignore[valid-type]
                   help="default: the probe checkpoint's task")
    add_settings_arguments(p, EvaluateSettings)
    p.add_argument("--accelerator", type=Literal["cpu", "cuda"], default="cpu")
    p.add_argument("--out", type=str | None, default=None, help="output folder (default: PROBE_RUN/evaluate/SPLIT-MODE)")
    p.add_argument("--wandb_mode", type=Literal["online", "offline", "disabled"] | None, default=None,
                   help="default: WANDB_MODE, else online only with an account")
    add_progress(p, help="show a progress bar of the finished episodes")
    return p


def evaluate_main(argv: Sequence[str]) -> int:
    """``embodied-aux evaluate --ckpt_path=CKPT --data.root=DIR [--task=...] [--policy=...] [--out=DIR]``."""
    from embodied_aux.evaluate.result import markdown_table
    from embodied_aux.evaluate.run import run_evaluate
    from embodied_aux.evaluate.settings import EvaluateSettings, WandbTarget

    a = evaluate_parser().parse_args(list(argv))
    settings = settings_from(EvaluateSettings, a)
    res = run_evaluate(a.data.root, a.ckpt_path, a.task, settings, out_dir=a.out, device=a.accelerator, progress=a.progress,
                       wandb=WandbTarget(mode=a.wandb_mode))
    print(markdown_table([res]), end="")
    print(json.dumps({"task": res.task, "policy": res.policy, "episodes": len(res.episodes),
                      **{m: round(res.metric(m), 4) for m in ("success", "spl")}, "wall_time_s": res.wall_time_s}), file=sys.stderr)
    return 0
