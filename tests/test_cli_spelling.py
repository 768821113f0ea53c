"""One spelling per option across every subcommand, and mistakes caught before torch or Lightning load.

The walk below builds each subcommand's own parser (by running the command up to its parse, the
parser captured there) and checks what the subcommands share: ``--tasks`` (``--task`` its alias),
``--out`` a folder, ``--wandb.mode`` (``--wandb_mode`` its alias) with one set of choices,
``--accelerator`` with one set of choices and the default ``auto``; and that every option may be
given with dashes, as the README says.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from embodied_aux.cli import EXTRA_COMMANDS, LIGHTNING_COMMANDS, TRAINING_OPTION_HEADS, main
from embodied_aux.options import ACCELERATORS, WANDB_MODES, OptionParser, option_strings, tasks_from
from embodied_aux.study.kinds import KINDS

REPO = Path(__file__).resolve().parents[1]
#: the arguments a command needs before it parses (a positional)
POSITIONAL = {"new-plugin": ["my_loss"], "report": ["somewhere"]}
#: what a command's parser requires
REQUIRED = {"probe": ["--data.root=D"], "evaluate": ["--data.root=D"], "baselines": ["--data.root=D"],
            "decode": ["--data.root=D", "--out=O"], "make-data": ["--out=O"]}


class _Captured(Exception):
    def __init__(self, parser: Any) -> None:
        self.parser = parser


def _parser_of(command: str, monkeypatch: pytest.MonkeyPatch) -> Any:
    """The parser ``embodied-aux COMMAND`` parses its options with (nothing runs)."""
    def capture(self: Any, *args: Any, **kwargs: Any) -> Any:
        raise _Captured(self)

    if command in LIGHTNING_COMMANDS:
        from embodied_aux.training_cli import CLIParser

        monkeypatch.setattr(CLIParser, "parse_args", capture)
    else:
        monkeypatch.setattr(OptionParser, "parse_args", capture)
    with pytest.raises(_Captured) as got:
        main([command, *POSITIONAL.get(command, [])])
    parser = got.value.parser
    if command in LIGHTNING_COMMANDS:  # LightningCLI's main parser holds one parser per subcommand
        parser = parser._subcommands_action._name_parser_map[command]
    return parser


def _actions(parser: Any) -> dict[str, Any]:
    """Canonical option string -> action."""
    return {a.option_strings[0]: a for a in parser._actions if a.option_strings and a.option_strings[0].startswith("-")}


def _choices(action: Any) -> tuple[str, ...]:
    import typing

    found: list[str] = []

    def walk(t: Any) -> None:
        if typing.get_origin(t) is typing.Literal:
            found.extend(typing.get_args(t))
        for arg in typing.get_args(t) if typing.get_origin(t) is not typing.Literal else ():
            walk(arg)

    walk(getattr(action, "_typehint", None))
    return tuple(found)


COMMANDS = sorted([*EXTRA_COMMANDS, "fit"])


@pytest.fixture(scope="module")
def parsers() -> dict[str, Any]:
    mp = pytest.MonkeyPatch()
    try:
        return {c: _parser_of(c, mp) for c in COMMANDS}
    finally:
        mp.undo()


@pytest.mark.parametrize("command", COMMANDS)
def test_shared_options_are_spelt_one_way(command: str, parsers: dict[str, Any]) -> None:
    actions = _actions(parsers[command])
    strings = {s for a in actions.values() for s in a.option_strings}
    # tasks: a list, --tasks, with --task its alias and one name a one-element list
    assert "--task" not in actions, f"{command}: --task is canonical (expected --tasks, --task an alias)"
    if "--tasks" in actions:
        for given in (["--task=objectnav"], ["--tasks", "objectnav"]):
            ns = parsers[command].parse_args([*REQUIRED.get(command, []), *given])
            assert tasks_from(ns.tasks, ["objectnav"]) == ["objectnav"], (command, given)
    # W&B mode: --wandb.mode, --wandb_mode an alias where it existed, one set of choices
    assert "--wandb_mode" not in actions, command
    for name in ("--wandb.mode",):
        if name in actions:
            assert set(_choices(actions[name])) == set(WANDB_MODES), command
    # accelerator: one set of choices and one default
    if "--accelerator" in actions:
        assert _choices(actions["--accelerator"]) == ACCELERATORS and actions["--accelerator"].default == "auto", command
    if "--trainer.accelerator" in strings:
        assert parsers[command].get_defaults()["trainer"]["accelerator"] == "auto"
    # a finished fit run, as the study's probe and decode jobs name it
    if "--fit_run" in actions:
        assert actions["--fit_run"].default is None and "fit run's folder" in actions["--fit_run"].help, command
    # what a study's job reads its options from (--config=RUN_DIR/KIND.yaml), and where a job logs
    if command in {o.subcommand for o in KINDS.values()}:
        assert "--config" in strings, f"{command}: a study job's subcommand reads --config"
    if "--wandb.name" in actions:
        assert {"--wandb.mode", "--wandb.project", "--wandb.group"} <= set(actions), command
        assert actions["--wandb.project"].default == "embodied-aux", command
    # --out names a folder
    if "--out" in actions:
        assert "folder" in (actions["--out"].help or ""), f"{command}: --out's help: {actions['--out'].help!r}"
    # dashes nowhere in a canonical spelling
    assert not [s for s in actions if "-" in s[2:]], command


def test_every_subcommand_walked_logs_and_runs_where_the_others_do(parsers: dict[str, Any]) -> None:
    """The shared options exist where they should, so the checks above check something."""
    have = {c: set(_actions(p)) for c, p in parsers.items()}
    assert {c for c in have if "--tasks" in have[c]} >= {"probe", "evaluate", "baselines", "decode", "make-data"}
    assert {c for c in have if "--wandb.mode" in have[c]} >= {"evaluate", "decode", "report", "study", "demo", "fit"}
    assert {c for c in have if "--accelerator" in have[c]} >= {"probe", "evaluate", "decode", "embed"}
    assert {c for c in have if "--fit_run" in have[c]} >= {"probe", "decode"}
    assert {c for c in have if "--wandb.name" in have[c]} >= {"evaluate", "decode"}


def test_the_training_option_heads_are_lightningclis(parsers: dict[str, Any]) -> None:
    """`precheck_training_argv` rejects a misspelt option before Lightning loads; its list of first
    parts must be the parser's own."""
    heads = {s[2:].split(".", 1)[0] for s in option_strings(parsers["fit"]) if s.startswith("--")}
    assert heads == set(TRAINING_OPTION_HEADS)


@pytest.mark.parametrize("command, argv, key, want", [
    ("probe", ["--data.root=D", "--max-frames=1000"], "max_frames", 1000),
    ("probe", ["--data.root=D", "--data.max-frames-per-batch=64"], "data.max_frames_per_batch", 64),
    ("evaluate", ["--data.root=D", "--max-steps=7", "--wandb-mode=offline"], "max_steps", 7),
    ("decode", ["--data.root=D", "--out=O", "--train-episodes=5"], "train_episodes", 5),
    ("study", ["--pretrain.max-frames=5"], "pretrain.max_frames", 5),
])
def test_every_option_may_be_spelt_with_dashes(command: str, argv: list[str], key: str, want: Any, parsers: dict[str, Any]) -> None:
    ns = parsers[command].parse_args(argv)
    assert ns[key] == want


@pytest.mark.parametrize("argv, key, want", [
    (["--task=objectnav"], "tasks", "objectnav"),
    (["--tasks=[objectnav,leave_and_return]"], "tasks", ["objectnav", "leave_and_return"]),
    (["--wandb_mode=offline"], "wandb.mode", "offline"),
])
def test_old_spellings_stay_aliases(argv: list[str], key: str, want: Any, parsers: dict[str, Any]) -> None:
    ns = parsers["evaluate"].parse_args(["--data.root=D", *argv])
    assert ns[key] == want


def test_a_single_task_is_a_one_element_list() -> None:
    from embodied_aux.options import tasks_from

    assert tasks_from("objectnav", ["objectnav", "leave_and_return"]) == ["objectnav"]
    assert tasks_from(["objectnav"], ["objectnav"]) == ["objectnav"]
    assert tasks_from("objectnav,leave_and_return", ["objectnav", "leave_and_return"]) == ["objectnav", "leave_and_return"]


#: command -> (a misspelt option, the suggestion its one line must make)
TYPOS = {
    "fit": (["--los=imitation"], "did you mean --loss?"),
    "probe": (["--data.root=D", "--max_frame=3"], "did you mean --max_frames?"),
    "evaluate": (["--data.root=D", "--episode=3"], "did you mean --episodes?"),
    "make-data": (["--out=D", "--preset=tyni"], "did you mean tiny?"),
    "study": (["--seed=1"], "did you mean --seeds?"),
    "decode": (["--data.root=D", "--out=O", "--tasks=[objectnav,leave_and_retrun]"], "did you mean leave_and_return?"),
}


def _rejected_before_torch(command: str, argv: list[str], cwd: Path) -> str:
    """The one line ``embodied-aux COMMAND ARGV`` exits 2 with, in a process that has imported
    neither torch (1.8 CPU-s) nor Lightning (6 CPU-s): its import list says so (no timing, which a
    busy machine would break)."""
    code = ("import json, sys\nfrom embodied_aux.cli import main\n"
            f"try:\n    main({[command, *argv]!r})\nexcept SystemExit as exc:\n    code = exc.code\n"
            "print(json.dumps([code, 'torch' in sys.modules, 'lightning' in sys.modules]))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=cwd, timeout=120)
    status, torch_loaded, lightning_loaded = json.loads(proc.stdout.strip().splitlines()[-1])
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert status == 2 and len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert lines[0].startswith(f"embodied-aux {command}: error: "), lines[0]
    assert not torch_loaded and not lightning_loaded
    return lines[0]


@pytest.mark.parametrize("command", sorted(TYPOS))
def test_a_typo_is_one_line_with_the_closest_spelling_and_loads_neither_torch_nor_lightning(command: str, tmp_path: Path) -> None:
    argv, hint = TYPOS[command]
    assert hint in _rejected_before_torch(command, argv, tmp_path)


#: what a study job's subcommand checks of the checkpoint it is told to read, before torch: (argv, the line's start)
JOB_MISTAKES = [
    (["probe", "--data.root=D", "--fit_run=F", "--ckpt_path=C"], "--fit_run: give a checkpoint (--ckpt_path) or a finished fit run"),
    (["probe", "--data.root=D", "--fit_run=nowhere"], "--fit_run: nowhere/run.json does not say the fit run finished"),
    (["evaluate", "--data.root=D", "--policy=expert", "--source=S"], "--source: names the probe to evaluate"),
    (["evaluate", "--data.root=D", "--source=S"], "--tasks: --source records a probe per task"),
    (["evaluate", "--data.root=D", "--task=objectnav", "--source=nowhere.json"], "--source: nowhere.json does not exist"),
    (["evaluate", "--data.root=D", "--task=objectnav"], "--ckpt_path: the probe policy needs a probe checkpoint"),
    # with decode's default --accelerator=auto too: what is decoded is checked before torch is asked for a GPU
    (["decode", "--data.root=D", "--out=O", "--fit_run=F", "--untrained=true"], "--ckpt_path: give a pretraining"),
    (["decode", "--data.root=D", "--out=O", "--fit_run=nowhere"], "--fit_run: nowhere/run.json does not say"),
]


@pytest.mark.parametrize("argv, start", JOB_MISTAKES, ids=[" ".join(a[:1] + a[2:]) for a, _ in JOB_MISTAKES])
def test_what_a_job_reads_is_checked_before_torch(argv: list[str], start: str, tmp_path: Path) -> None:
    line = _rejected_before_torch(argv[0], argv[1:], tmp_path)
    assert line.startswith(f"embodied-aux {argv[0]}: error: {start}"), line


def test_a_misspelt_loss_is_caught_before_lightning_with_the_closest_name(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["fit", "--data.root=D", "--loss", "imitaton"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "--loss: 'imitaton' is not accepted" in err and "did you mean imitation?" in err


@pytest.mark.parametrize("command", COMMANDS)
def test_help_shows_no_doubled_percent(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    """argparse %-formats option help but prints a description as written: ``evaluate --help`` said "95%% CIs"."""
    with pytest.raises(SystemExit):
        main([command, "--help"])
    out = capsys.readouterr().out
    assert "%%" not in out and out.strip()
