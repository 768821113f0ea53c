"""The one option parser of the ``embodied-aux`` subcommands outside LightningCLI.

Every subcommand spells its options as ``fit`` does (jsonargparse): underscores
(``--episodes_per_house``), dots for groups (``--data.root``), lists and dicts as YAML
(``--tasks=[objectnav]``, ``--backbone_args.channels=64``). Every option may also be spelt with
dashes (``--episodes-per-house``, ``--max-frames``): `underscored` reads them as the underscore
spelling before parsing, so old scripts still run; the help and the error messages use the
underscore spelling. A bad option raises `OptionError`: the
top-level CLI prints it as one line naming the option and exits 2; ``--help`` exits 0.

>>> p = OptionParser(prog="embodied-aux example")
>>> add_option(p, "--episodes_per_house", "--episodes-per-house", type=int, default=1)
>>> add_progress(p)
>>> a = p.parse_args(["--episodes-per-house", "3", "--progress=false"])
>>> (a.episodes_per_house, a.progress)
(3, False)
>>> p.parse_args(["--no-progress"]).progress, p.parse_args([]).progress  # the older negated flag
(False, True)
>>> add_option(p, "--max_frames", type=int, default=1)
>>> p.parse_args(["--max-frames=5"]).max_frames  # any option, dashed
5
>>> p.parse_args(["--episodes_per_house=x"])
Traceback (most recent call last):
...
embodied_aux.errors.OptionError: --episodes_per_house: 'x' is not accepted (expected int)
"""
from __future__ import annotations

import argparse
import re
from typing import Any, Mapping, Sequence

from jsonargparse import ArgumentParser

from embodied_aux.errors import OneLineOptionErrors, OptionError, did_you_mean

#: ``--accelerator``'s choices in every subcommand (``gpu`` is Lightning's name for ``cuda``), default ``auto``:
#: ``cuda`` when a GPU is visible, else ``cpu``. ``fit``'s ``--trainer.accelerator`` is Lightning's own, default ``auto`` too.
ACCELERATORS = ("auto", "cpu", "cuda", "gpu")
#: ``--wandb.mode``'s choices in every subcommand that logs (unset: ``WANDB_MODE``, else online only with an account)
WANDB_MODES = ("online", "offline", "disabled")

__all__ = ["ACCELERATORS", "OptionParser", "WANDB_MODES", "add_accelerator", "add_tasks", "add_wandb", "add_wandb_mode", "tasks_from",
           "torch_device", "add_config_file", "add_flag", "underscored", "option_strings", "add_option", "add_progress", "add_settings_arguments", "dataset_root", "as_name_list", "settings_from"]


def option_strings(parser: Any) -> set[str]:
    """Every option string ``parser`` accepts, its subcommands' included (``--data.root``, ``-h``)."""
    found: set[str] = set()
    for action in getattr(parser, "_actions", ()):
        found.update(getattr(action, "option_strings", ()))
        for sub in (getattr(action, "_name_parser_map", None) or {}).values():  # jsonargparse's subcommands
            found |= option_strings(sub)
    return found


def underscored(argv: Sequence[str], known: set[str]) -> list[str]:
    """``argv`` with each dashed option spelling (``--max-frames=5``, ``--data.max-frames-per-batch``)
    replaced by the underscore one ``known`` holds; anything else is left for the parser to judge.

    >>> underscored(["--max-frames=5", "--data.num-workers", "2", "--nope-x", "a-b"], {"--max_frames", "--data.num_workers"})
    ['--max_frames=5', '--data.num_workers', '2', '--nope-x', 'a-b']
    """
    out = []
    for arg in argv:
        name, eq, value = arg.partition("=")
        if arg.startswith("--") and "-" in name[2:] and name not in known:
            alt = "--" + name[2:].replace("-", "_")
            if alt in known or alt.split(".", 1)[0] in known:  # a key inside a dict option: --backbone-args.channels
                arg = alt + eq + value
        out.append(arg)
    return out


def _as_lists(argv: list[str], aliases: Mapping[str, str]) -> list[str]:
    """``--task=a`` / ``--tasks a,b`` -> ``--tasks=[a]`` / ``--tasks=[a,b]`` for ``aliases`` {"--task": "--tasks"}.

    >>> _as_lists(["--task", "objectnav", "--tasks=a,b", "--tasks=[c]", "--x=1"], {"--task": "--tasks"})
    ['--tasks=[objectnav]', '--tasks=[a,b]', '--tasks=[c]', '--x=1']
    """
    if not aliases:
        return argv
    names = {**aliases, **{v: v for v in aliases.values()}}
    out: list[str] = []
    it = iter(argv)
    for arg in it:
        name, eq, value = arg.partition("=")
        if name in names:
            if not eq:
                value = next(it, "")
            value = value.strip()
            arg = f"{names[name]}={value if value.startswith('[') else f'[{value}]'}"
        out.append(arg)
    return out


class OptionParser(OneLineOptionErrors, ArgumentParser):
    """jsonargparse's parser whose mistakes are one `OptionError` line (option, value, what it accepts).

    Environment variables never set options (``default_env=False``): a subcommand does what its
    command line says. Abbreviations are not options (``--name`` is not ``--names``): a typo is
    reported, not guessed.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("default_env", False)
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)
        #: list options declared by a class (the study's ``tasks``) whose singular spelling is an alias
        #: and whose single value is a one-element list: ``--task=objectnav`` = ``--tasks=[objectnav]``
        self.list_aliases: dict[str, str] = {}

    def parse_args(self, args: Sequence[str] | None = None, *rest: Any, **kwargs: Any) -> Any:  # type: ignore[override]
        """jsonargparse's, with dashed spellings of the options read as the underscore ones (`underscored`)
        and `list_aliases` applied."""
        if args is not None and not isinstance(args, str):
            args = _as_lists(underscored(list(args), option_strings(self)), getattr(self, "list_aliases", {}))
        return super().parse_args(args, *rest, **kwargs)

    def error(self, message: str, ex: Exception | None = None) -> Any:
        """A missing positional is named as the help names it (``NAME``), not as an option."""
        missing = re.match(r'(?:Key "([^"]+)" is required|the following arguments are required: (\w+)$)', str(message).strip())
        if missing and getattr(self, "exit_on_error", True):
            for action in self._actions:
                if action.dest == (missing.group(1) or missing.group(2)) and not action.option_strings:
                    raise OptionError(f"{action.metavar or action.dest} is required (see '{self.prog} --help')") from None
        return super().error(message, ex)


def add_option(parser: ArgumentParser, name: str, *aliases: str, **kwargs: Any) -> None:
    """``parser.add_argument(name, *aliases, ...)``; the first spelling is canonical (shown in help and errors)."""
    if "_" not in name and "-" in name.lstrip("-"):
        raise ValueError(f"{name}: the canonical spelling uses underscores; give the dashed one as an alias")
    parser.add_argument(name, *aliases, **kwargs)


def add_config_file(parser: ArgumentParser) -> ArgumentParser:
    """``--config=FILE``: the command's options from a YAML file, keyed as they are spelt
    (``data: {root: DIR}`` is ``--data.root=DIR``); options after it on the command line win. A
    study's jobs run as ``SUBCOMMAND --config=RUN_DIR/KIND.yaml`` (`embodied_aux.study.kinds`)."""
    from jsonargparse import ActionConfigFile

    parser.add_argument("--config", action=ActionConfigFile, help="read these options from a YAML file")
    return parser


def add_flag(parser: ArgumentParser, name: str, *aliases: str, help: str) -> None:  # noqa: A002 (argparse's name)
    """A boolean option, default false, that may be given bare (``--no_progress``) or with a value
    (``--no_progress=false``), as argparse's ``store_true`` flags were."""
    add_option(parser, name, *aliases, type=bool, nargs="?", const=True, default=False, help=help)


class _NoProgress(argparse.Action):
    """``--no_progress`` / ``--no-progress`` [=BOOL]: the older spelling of ``--progress=false``."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs="?", const="true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)

    def __call__(self, parser: Any, namespace: Any, values: Any, option_string: str | None = None) -> None:
        value = str(values).strip().lower()
        if value not in ("true", "false"):
            raise OptionError(f"{option_string}: {values!r} is not accepted (expected true or false; "
                              "the spelling now is --progress=false)")
        setattr(namespace, self.dest, value == "false")


def add_progress(parser: ArgumentParser, *aliases: str, help: str = "show a progress bar") -> None:  # noqa: A002
    """``--progress`` (default true, ``--progress=false`` hides the bar): the one spelling of every
    subcommand, as jsonargparse spells a bool (``fit``'s ``--trainer.enable_progress_bar=false``).
    ``aliases`` are older names of it (``--progress_bar``); the older negated flag ``--no_progress``
    (``--no-progress``) still works and means ``--progress=false``."""
    add_option(parser, "--progress", *aliases, type=bool, nargs="?", const=True, default=True,
               help=f"{help} (--progress=false: none)")
    parser.add_argument("--no_progress", "--no-progress", dest="progress", action=_NoProgress)


def add_tasks(parser: ArgumentParser, choices: Sequence[str], default: Sequence[str] | None, help: str) -> None:  # noqa: A002
    """``--tasks`` (alias ``--task``): a list of tasks in every subcommand, given as YAML
    (``--tasks=[objectnav,leave_and_return]``), comma-separated, or one name (``--task=objectnav``,
    a one-element list); read it with `tasks_from`."""
    add_option(parser, "--tasks", "--task", type=list[str] | str | None, default=None if default is None else list(default),
               help=f"{help}; some of {', '.join(choices)}, as [a,b], a,b or one name")


def tasks_from(value: str | Sequence[str] | None, choices: Sequence[str], option: str = "--tasks") -> list[str] | None:
    """The task list `add_tasks` read, each checked against ``choices`` (the closest one suggested).

    >>> tasks_from("objectnav", ["objectnav", "leave_and_return"]), tasks_from(None, ["objectnav"])
    (['objectnav'], None)
    >>> tasks_from("[objectnav, leave_and_retrun]", ["objectnav", "leave_and_return"])
    Traceback (most recent call last):
    ...
    embodied_aux.errors.OptionError: --tasks: 'leave_and_retrun' is not accepted (expected some of: objectnav, leave_and_return; did you mean leave_and_return?)
    """
    if isinstance(value, str) and value.strip().startswith("["):
        value = value.strip()[1:-1] if value.strip().endswith("]") else value
    names = as_name_list(value, option)
    for name in names or []:
        if name not in choices:
            raise OptionError(f"{option}: {name!r} is not accepted (expected some of: {', '.join(choices)}"
                              f"{did_you_mean(name, choices)})")
    return names


def add_accelerator(parser: ArgumentParser, help: str) -> None:  # noqa: A002
    """``--accelerator``: one of `ACCELERATORS`, default ``auto``, in every subcommand that runs a network."""
    from typing import Literal

    add_option(parser, "--accelerator", type=Literal[ACCELERATORS], default="auto",  # type: ignore[valid-type]
               help=f"{help}: auto (cuda when a GPU is visible, else cpu), cpu, cuda or gpu (= cuda)")


def torch_device(accelerator: str) -> str:
    """``cpu`` or ``cuda`` for an `ACCELERATORS` choice (imports torch only for ``auto``)."""
    if accelerator == "auto":
        import torch

        return "cuda" if torch.cuda.is_available() else "cpu"
    return "cuda" if accelerator in ("cuda", "gpu") else "cpu"


def add_wandb_mode(parser: ArgumentParser, help: str = "default: WANDB_MODE, else online only with an account") -> None:  # noqa: A002
    """``--wandb.mode`` (alias ``--wandb_mode``), the spelling of every subcommand (the study's config too)."""
    from typing import Literal

    add_option(parser, "--wandb.mode", "--wandb_mode", type=Literal[WANDB_MODES] | None, default=None, help=help)  # type: ignore[valid-type]


def add_wandb(parser: ArgumentParser) -> None:
    """``--wandb.mode`` (`add_wandb_mode`) with the run's place, in every subcommand that names its
    own W&B run (a study's jobs set them; `embodied_aux.wandb_mode.WandbTarget`)."""
    add_wandb_mode(parser)
    parser.add_argument("--wandb.project", type=str, default="embodied-aux", help="W&B project")
    parser.add_argument("--wandb.group", type=str | None, default=None, help="W&B group (default: none)")
    parser.add_argument("--wandb.name", type=str | None, default=None, help="W&B run name (default: the command's own)")


def dataset_root(option: str | None, positional: str | None, prog: str) -> str:
    """The dataset folder given as ``--data.root`` (the spelling of every subcommand) or as the
    positional DATASET (the older spelling); exactly one is needed."""
    if option and positional and option != positional:
        raise OptionError(f"--data.root={option} and DATASET {positional}: give the dataset folder once")
    root = option or positional
    if not root:
        raise OptionError(f"--data.root is required: the dataset folder (see '{prog} --help')")
    return root


def as_name_list(value: str | Sequence[str] | None, option: str) -> list[str] | None:
    """A list option given as YAML (``[explore,objectnav]``) or comma-separated (``explore,objectnav``).

    >>> as_name_list("explore, objectnav", "--tasks"), as_name_list(["test"], "--splits"), as_name_list(None, "--tasks")
    (['explore', 'objectnav'], ['test'], None)
    """
    if value is None:
        return None
    items = value.split(",") if isinstance(value, str) else list(value)
    names = [str(v).strip() for v in items if str(v).strip()]
    if not names:
        raise OptionError(f"{option}: no names given (expected e.g. {option}=[a,b] or {option}=a,b)")
    return names


def add_settings_arguments(parser: ArgumentParser, cls: type, *, skip: Sequence[str] = (), defaults: Mapping[str, Any] | None = None,
                           names: Mapping[str, str] | None = None) -> ArgumentParser:
    """One option per field of the settings dataclass ``cls`` (a frozen dataclass whose fields are
    declared once with their type, default and ``metadata["help"]``): ``--NAME``, or
    ``--names[NAME]``. ``skip``: fields the command fixes itself; ``defaults``: a command's own
    defaults where they differ (the study's jobs choose their loader workers as ``fit`` does)."""
    import dataclasses
    import typing

    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        default = (defaults or {}).get(f.name, f.default)
        parser.add_argument(f"--{(names or {}).get(f.name, f.name)}", type=hints[f.name], default=default, help=f.metadata.get("help"))
    return parser


def settings_from(cls: type, ns: Any, names: Mapping[str, str] | None = None, **fixed: Any) -> Any:
    """The ``cls`` settings a parser built by `add_settings_arguments` read from ``ns`` (a field
    the parser lacks keeps its default; ``fixed`` wins)."""
    import dataclasses

    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name in fixed:
            continue
        node = ns
        try:
            for part in (names or {}).get(f.name, f.name).split("."):
                node = node[part] if isinstance(node, Mapping) else getattr(node, part)
        except (AttributeError, KeyError):
            continue
        values[f.name] = node
    return cls(**values, **fixed)

