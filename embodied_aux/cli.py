"""The ``embodied-aux`` command line.

Training commands (``fit``, ``validate``, ``test``) go through a `LightningCLI` subclass; other
commands (``make-data``, ``preview``, ``losses``, ``probe``, ...) dispatch before LightningCLI,
because its subcommand names cannot contain hyphens and they need no trainer. Each extra command is
a ``main(argv) -> int | None`` in its own module, imported only when it is chosen, and parses its
options before it imports torch or Lightning, so a mistake is reported in well under a second.
``fit``'s parser is Lightning's: `precheck_training_argv` checks what it can without it first (the
option names' first part and ``--loss``), the rest is checked once Lightning is imported.
"""
from __future__ import annotations

import importlib
import sys
from typing import Sequence

from embodied_aux.cpu_memory import configure_cpu_memory
from embodied_aux.errors import OptionError, UserError, did_you_mean, one_line

#: name -> (module, function, one-line help)
EXTRA_COMMANDS: dict[str, tuple[str, str, str]] = {
    "make-data": ("embodied_aux.sim.cli", "make_data_main", "generate a trajectory dataset with the embedded simulator"),
    "preview": ("embodied_aux.sim.cli", "preview_main", "draw a house, an episode's path and its frames to a PNG"),
    "embed": ("embodied_aux.backbones.embed", "main", "run a frozen backbone over a dataset once and write a feature dataset"),
    "losses": ("embodied_aux.losses.listing", "main", "list installed pretraining objectives"),
    "new-plugin": ("embodied_aux.losses.scaffold", "main", "scaffold a third-party loss plugin package"),
    "probe": ("embodied_aux.probe.cli", "probe_main", "freeze a checkpoint and train the k-step action probe on a task"),
    "evaluate": ("embodied_aux.evaluate.cli", "evaluate_main", "run a probed policy in the embedded world: success, SPL (closed loop)"),
    "decode": ("embodied_aux.decode.cli", "decode_main", "decoding probes: what the frozen belief encodes (position, rooms, goal, map)"),
    "baselines": ("embodied_aux.probe.cli", "baselines_main", "score the statistical baselines (move_ahead, modal|A, modal|T)"),
    "study": ("embodied_aux.study.cli", "study_main", "run a sweep of objectives and seeds and write the report"),
    "report": ("embodied_aux.study.cli", "report_main", "rebuild a study's tables and chart from finished runs"),
    "demo": ("embodied_aux.demo", "demo_main", "make demo: the study configs/study/demo.yaml, then its acc3 tables"),
}
LIGHTNING_COMMANDS = ("fit", "validate", "test")
#: The first part of every option of ``fit``/``validate``/``test`` (``--trainer.max_steps`` -> ``trainer``);
#: tests/test_cli_spelling.py checks it against LightningCLI's parser.
TRAINING_OPTION_HEADS = ("budget", "checkpoint", "ckpt_path", "config", "data", "help", "loss", "loss_args", "model",
                         "print_config", "probe", "seed_everything", "trainer", "wandb", "weights_only")


def precheck_training_argv(command: str, argv: Sequence[str]) -> list[str]:
    """``fit``'s command line with dashed option names read as underscores (no option of LightningCLI's
    has a dash), after the checks that need no Lightning: every option's first part is one of
    `TRAINING_OPTION_HEADS`, and a ``--loss`` given on the command line is an installed objective
    (entry-point metadata only). A mistake is an `OptionError` naming the closest accepted spelling.

    >>> precheck_training_argv("fit", ["--trainer.max-steps=3", "--data.root", "d"])
    ['--trainer.max_steps=3', '--data.root', 'd']
    >>> precheck_training_argv("fit", ["--trainr.max_steps=3"])
    Traceback (most recent call last):
    ...
    embodied_aux.errors.OptionError: unknown option(s) --trainr.max_steps=3; did you mean --trainer? (see 'embodied-aux fit --help')
    """
    out = list(argv)
    for i, arg in enumerate(out):
        if not arg.startswith("--") or arg == "--":
            continue
        name, eq, value = arg.partition("=")
        name = "--" + name[2:].replace("-", "_")
        out[i] = name + eq + value
        head = name[2:].split(".", 1)[0].rstrip("+")
        if head not in TRAINING_OPTION_HEADS:
            hint = did_you_mean(f"--{head}", [f"--{h}" for h in TRAINING_OPTION_HEADS])
            raise OptionError(f"unknown option(s) {out[i]}{hint} (see 'embodied-aux {command} --help')")
        if name == "--loss":
            given = value if eq else (out[i + 1] if i + 1 < len(out) else "")
            _check_loss_name(given)
    return out


def _check_loss_name(name: str) -> None:
    from embodied_aux.losses.registry import discover_losses

    names = sorted(discover_losses())
    if names and name and name not in names:
        raise OptionError(f"--loss: {name!r} is not accepted (expected one of: {', '.join(names)}{did_you_mean(name, names)})")


def _usage() -> str:
    lines = ["usage: embodied-aux COMMAND [options]", "", "training (LightningCLI):"]
    lines += [f"  {c:<11} see 'embodied-aux {c} --help'" for c in LIGHTNING_COMMANDS]
    lines += ["", "other commands:"]
    lines += [f"  {name:<11} {help_}" for name, (_, _, help_) in EXTRA_COMMANDS.items()]
    return "\n".join(lines)


def environment_fault_line(exc: BaseException) -> str | None:
    """The one line for a fault of the machine rather than of the code, or None (a bug: traceback).

    A full disk met by a writer other than ours (`embodied_aux.atomic` already names the file) and
    a W&B run that could not start (a bad API key, a server that does not answer within the init
    timeout; `embodied_aux.wandb_mode` handles the missing account and the unreachable server).
    """
    from embodied_aux.atomic import disk_full_line, is_disk_full

    if is_disk_full(exc):
        return disk_full_line(getattr(exc, "filename", None))
    if type(exc).__module__.startswith("wandb"):
        text = " ".join(str(exc).split())[:300]
        return (f"W&B: the run could not start ({type(exc).__name__}: {text}); check 'wandb login' and the network "
                "(WANDB_BASE_URL), or log offline with WANDB_MODE=offline")
    return None


def run_extra_command(name: str, argv: Sequence[str]) -> int:
    module_name, func_name, _ = EXTRA_COMMANDS[name]
    func = getattr(importlib.import_module(module_name), func_name)
    result = func(list(argv))
    return int(result or 0)


def main(args: Sequence[str] | None = None) -> None:
    """Entry point of the ``embodied-aux`` console script."""
    configure_cpu_memory()  # faster CPU steps, same numbers (embodied_aux.cpu_memory)
    argv = list(sys.argv[1:] if args is None else args)
    if not argv or argv[0] in {"-h", "--help"}:
        print(_usage())
        raise SystemExit(0 if argv else 2)
    command = argv[0]
    try:
        if command in EXTRA_COMMANDS:
            raise SystemExit(run_extra_command(command, argv[1:]))
        if command in LIGHTNING_COMMANDS:
            argv = [command, *precheck_training_argv(command, argv[1:])]  # before Lightning is imported
            from embodied_aux.training_cli import run_lightning_cli

            run_lightning_cli(argv)
            return
    except UserError as exc:  # the one place a user error becomes one line (loader workers' included)
        print(f"embodied-aux {command}: error: {one_line(exc)}", file=sys.stderr)
        raise SystemExit(2) from None
    except Exception as exc:
        line = environment_fault_line(exc)  # a full disk a library hit, W&B refusing to start: one line too
        if line is None:
            raise
        print(f"embodied-aux {command}: error: {line}", file=sys.stderr)
        raise SystemExit(1) from None
    except KeyboardInterrupt:
        print(f"embodied-aux {command}: interrupted", file=sys.stderr)
        raise SystemExit(130) from None
    print(f"embodied-aux: error: unknown command {command!r}\n\n{_usage()}", file=sys.stderr)
    raise SystemExit(2)
