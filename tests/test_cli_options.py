"""Every subcommand outside LightningCLI parses with jsonargparse in one spelling (`embodied_aux.options`).

The underscore spelling is canonical (``--episodes_per_house``), the old dashed one is still
accepted and means the same; ``--help`` exits 0; an unknown option and a bad value are each one
line on stderr naming the option, exit status 2, and nothing is written.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Callable

import pytest

from embodied_aux.cli import main


def _make_data(argv: list[str]) -> Any:
    from embodied_aux.sim.cli import make_data_parser

    return make_data_parser().parse_args(argv)


def _embed(argv: list[str]) -> Any:
    from embodied_aux.backbones.embed import parse_args

    return parse_args(argv)


def _preview(argv: list[str]) -> Any:
    from embodied_aux.sim.cli import preview_parser

    return preview_parser().parse_args(argv)


def _probe(argv: list[str]) -> Any:
    from embodied_aux.probe.cli import probe_parser

    return probe_parser().parse_args(argv)


def _evaluate(argv: list[str]) -> Any:
    from embodied_aux.evaluate.cli import evaluate_parser

    return evaluate_parser().parse_args(argv)


#: (parser, canonical argv, the same options in the old spelling)
SPELLINGS: dict[str, tuple[Callable[[list[str]], Any], list[str], list[str]]] = {
    "make-data": (_make_data,
                  ["--out=D", "--episodes_per_house=3", "--random_walk_length=9", "--houses_per_shard=2", "--progress=false"],
                  ["--out", "D", "--episodes-per-house", "3", "--random-walk-length", "9", "--houses-per-shard", "2", "--no-progress"]),
    "make-data --tasks": (_make_data, ["--out=D", "--tasks=[explore,objectnav]"], ["--out=D", "--tasks", "explore,objectnav"]),
    "embed": (_embed, ["--data.root=D", "--out=O", "--batch_size=7", "--backbone_args.channels=16", "--progress=false", "--splits=[val]"],
              ["D", "--out", "O", "--batch-size", "7", "--backbone-args", '{"channels": 16}', "--no-progress", "--splits", "val"]),
    "preview": (_preview, ["--data.root=D", "--out=p.png"], ["D", "--out", "p.png"]),
    "make-data --no_progress": (_make_data, ["--out=D", "--progress", "false"], ["--out=D", "--no_progress"]),
    "embed --no_progress=false": (_embed, ["--data.root=D", "--out=O", "--progress"], ["--data.root=D", "--out=O", "--no_progress=false"]),
    "probe --progress_bar": (_probe, ["--data.root=D", "--progress=false"], ["--data.root=D", "--progress_bar=false"]),
    "probe --no-progress": (_probe, ["--data.root=D", "--progress=false"], ["--data.root=D", "--no-progress"]),
    "evaluate --no_progress": (_evaluate, ["--data.root=D", "--progress=false"], ["--data.root=D", "--no_progress"]),
}


def _plain(ns: Any) -> dict[str, Any]:
    d = ns.as_dict()
    if "tasks" in d and isinstance(d["tasks"], str):  # comma-separated and YAML lists are one value
        d["tasks"] = d["tasks"].split(",")
    if "data" in d and "dataset" in d:  # the positional DATASET and --data.root name one folder
        d["dataset"] = d.pop("data")["root"] or d["dataset"]
    return d


@pytest.mark.parametrize("case", sorted(SPELLINGS))
def test_old_dashed_spelling_means_the_same(case: str) -> None:
    parse, canonical, old = SPELLINGS[case]
    new_ns, old_ns = _plain(parse(canonical)), _plain(parse(old))
    assert new_ns == old_ns
    if case == "make-data":
        assert new_ns["episodes_per_house"] == 3 and new_ns["progress"] is False
    if "progress" in case:
        assert new_ns["progress"] is (case == "embed --no_progress=false")
        assert "no_progress" not in new_ns and "progress_bar" not in new_ns  # one option, whatever its spelling
    if case == "embed":
        assert new_ns["batch_size"] == 7 and new_ns["backbone_args"] == {"channels": 16} and new_ns["splits"] == ["val"]


@pytest.mark.parametrize("command", ["make-data", "preview", "embed", "losses", "new-plugin", "probe", "baselines",
                                     "evaluate", "study", "report"])
def test_help_exits_0_and_shows_the_canonical_spelling(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code in (0, None)
    out = capsys.readouterr().out
    assert f"embodied-aux {command}" in out
    if command == "make-data":
        assert "--episodes_per_house" in out and "--progress" in out and "--no_progress" not in out
    if command == "embed":
        assert "--batch_size" in out and "--data.root" in out


#: command -> (an unknown option, a bad value and what its line must name: the option, or the positional NAME)
MISTAKES: dict[str, tuple[list[str], list[str], str]] = {
    "make-data": (["make-data", "--out=OUT", "--episode_per_house=3"],
                  ["make-data", "--out=OUT", "--episodes-per-house=three"], "--episodes_per_house"),
    "preview": (["preview", "--data.root=OUT", "--out=OUT/p.png", "--frame=3"],
                ["preview", "--data.root=OUT", "--out=OUT/p.png", "--frames=many"], "--frames"),
    "embed": (["embed", "--data.root=OUT", "--out=OUT/f", "--batchsize=3"],
              ["embed", "--data.root=OUT", "--out=OUT/f", "--batch-size=big"], "--batch_size"),
    "losses": (["losses", "--name"], ["losses", "--names=perhaps"], "--names"),
    "new-plugin": (["new-plugin", "my_loss", "--out=OUT", "--force"], ["new-plugin", "Bad-Name", "--out=OUT"], "plugin name 'Bad-Name'"),
    "probe": (["probe", "--data.root=OUT", "--max_frame=3"], ["probe", "--data.root=OUT", "--max_frames=lots"], "--max_frames"),
    "baselines": (["baselines", "--data.root=OUT", "--kk=3"], ["baselines", "--data.root=OUT", "--k=x"], "--k"),
    "evaluate": (["evaluate", "--data.root=OUT", "--episode=3"], ["evaluate", "--data.root=OUT", "--episodes=many"], "--episodes"),
    "study": (["study", "--out=OUT", "--seed=3"], ["study", "--out=OUT", "--seeds=many"], "--seeds"),
    "report": (["report", "OUT", "--wandb=offline"], ["report", "OUT", "--wandb_mode=sometimes"], "--wandb.mode"),
    # LightningCLI's parsers: no abbreviations either (--los is not --loss)
    "fit": (["fit", "--trainer.default_root_dir=OUT", "--los=x"], ["fit", "--trainer.default_root_dir=OUT", "--trainer.max_steps=abc"],
            "--trainer.max_steps"),
}


@pytest.mark.parametrize("kind", ["unknown option", "bad value"])
@pytest.mark.parametrize("command", sorted(MISTAKES))
def test_mistakes_are_one_line_naming_the_option(command: str, kind: str, tmp_path: Path,
                                                 capfd: pytest.CaptureFixture[str]) -> None:
    unknown, bad, option = MISTAKES[command]
    out = tmp_path / "out"
    argv = [a.replace("OUT", str(out)) for a in (unknown if kind == "unknown option" else bad)]
    capfd.readouterr()
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capfd.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert exc.value.code == 2 and len(lines) == 1 and "Traceback" not in err, err
    named = unknown[-1].split("=")[0] if kind == "unknown option" else option
    assert lines[0].startswith(f"embodied-aux {command}: error: ") and named in lines[0], lines[0]
    if kind == "unknown option":  # the same line from every parser, LightningCLI's included, with the closest option
        flag = argv[-1]
        assert re.fullmatch(rf"embodied-aux {command}: error: unknown option\(s\) {re.escape(flag)}(; did you mean --[\w.]+\?)? "
                            rf"\(see 'embodied-aux {command} --help'\)", lines[0]), lines[0]
    assert not out.exists()


@pytest.mark.parametrize("kind", ["probe", "end_to_end", "evaluate", "decode"])
def test_study_jobs_are_the_subcommands_and_report_mistakes_as_they_do(kind: str, tmp_path: Path,
                                                                       capsys: pytest.CaptureFixture[str]) -> None:
    """A study's probe, end-to-end, evaluate and decode jobs run ``embodied-aux SUBCOMMAND --config=FILE``
    (one CLI per job kind: the study's own job module is gone), so a mistake in one is the subcommand's line."""
    import importlib.util
    import sys

    from embodied_aux.study.config import ObjectiveSpec, StudyConfig
    from embodied_aux.study.kinds import owner

    job = owner(kind)
    config = tmp_path / job.config_file
    config.write_text(f"data: {{root: {tmp_path}}}\nout: {tmp_path / 'out'}\nmax_frame: 3\n")
    command = job.command(StudyConfig(objectives=[ObjectiveSpec("imitation")]), tmp_path)
    assert command == [sys.executable, "-m", "embodied_aux", job.subcommand, f"--config={config}", *job.options]
    with pytest.raises(SystemExit) as exc:
        main(command[3:])
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert exc.value.code == 2 and len(lines) == 1, lines
    assert lines[0].startswith(f"embodied-aux {job.subcommand}: error: "), lines[0]
    assert "max_frame" in lines[0], lines[0]
    assert importlib.util.find_spec("embodied_aux.study.jobs") is None


def test_the_study_calls_make_data_in_its_own_spelling(tmp_path: Path) -> None:
    from embodied_aux.sim.cli import make_data_parser
    from embodied_aux.study.cli import make_data_argv
    from embodied_aux.study.config import ObjectiveSpec, StudyConfig

    cfg = StudyConfig(objectives=[ObjectiveSpec("imitation", pretrain_tasks=["random_walk"]), ObjectiveSpec("imitation")])
    cfg.data.preset = "tiny"
    argv = make_data_argv(cfg, tmp_path / "data")
    a = make_data_parser().parse_args(argv[1:])
    assert argv[0] == "make-data" and (a.preset, a.out, a.progress) == ("tiny", str(tmp_path / "data"), True)  # its lines go to the console
    assert a.tasks == ["explore", "objectnav", "leave_and_return", "random_walk"]  # the simulator's order


@pytest.mark.parametrize("preset, expected", [(None, "1"), ("0", "0")])
def test_the_command_asks_for_huge_pages_unless_the_user_chose(preset: str | None, expected: str,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    """`embodied-aux` turns on PyTorch's huge-page allocation (speed only) before any command runs;
    a user's THP_MEM_ALLOC_ENABLE=0 stays. Study jobs and loader workers inherit the variable."""
    import os

    from embodied_aux.cli import main
    from embodied_aux import cpu_memory
    from embodied_aux.cpu_memory import MMAP_MAX_ENV, THP_ENV, TRIM_ENV, USER_MALLOC_ENVS

    for name in (*USER_MALLOC_ENVS, "GLIBC_TUNABLES"):  # restored afterwards
        monkeypatch.delenv(name, raising=False)
    if preset is None:
        monkeypatch.delenv(THP_ENV, raising=False)
    else:
        monkeypatch.setenv(THP_ENV, preset)
    with pytest.raises(SystemExit) as exc:
        main(["losses"])
    assert exc.value.code == 0
    assert os.environ[THP_ENV] == expected
    if cpu_memory._glibc() is not None:  # and glibc keeps its freed heap, exported for the same children
        assert os.environ[TRIM_ENV] and os.environ[MMAP_MAX_ENV] == "0"
