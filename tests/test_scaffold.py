"""``embodied-aux new-plugin``: the generated package installs, is listed, and passes its own tests.

It is installed with pip into a ``--target`` folder under tmp_path (never into the shared venv),
and ``embodied-aux losses`` / pytest run in subprocesses with that folder on PYTHONPATH.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from embodied_aux.errors import UserError
from embodied_aux.losses import scaffold
from embodied_aux.losses.scaffold import class_name_for, main, render, write_plugin

EXE = Path(sys.executable).with_name("embodied-aux")


def _env(target: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(target) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.pop("EMBODIED_AUX_DISABLE_PLUGIN_AUTOLOAD", None)
    return env


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("scaffold")
    pkg = root / "embodied-aux-prev-action"
    assert main(["prev_action", "--out", str(pkg)]) == 0
    target = root / "target"
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--no-index", "--target", str(target), str(pkg)],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    return pkg, target


def test_generated_files() -> None:
    files = render("prev_action")
    assert set(files) == {
        "pyproject.toml", "README.md", "src/embodied_aux_prev_action/__init__.py", "src/embodied_aux_prev_action/prev_action.py",
        "src/embodied_aux_prev_action/py.typed", "tests/test_prev_action.py",
    }
    assert 'prev_action = "embodied_aux_prev_action.prev_action:PrevActionLoss"' in files["pyproject.toml"]
    assert "AuxLossContract" in files["tests/test_prev_action.py"]
    assert class_name_for("prev_action") == "PrevActionLoss"


def test_generated_loss_passes_the_kit_in_process(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    write_plugin("kit_probe", tmp_path / "pkg")
    monkeypatch.syspath_prepend(str(tmp_path / "pkg" / "src"))
    from embodied_aux.losses.testing import check_loss, contract_checks

    module = __import__("embodied_aux_kit_probe")
    for check in contract_checks():
        check_loss(module.KitProbeLoss, check)
    sys.modules.pop("embodied_aux_kit_probe", None)
    sys.modules.pop("embodied_aux_kit_probe.kit_probe", None)


def test_installed_plugin_is_listed(installed: tuple[Path, Path]) -> None:
    _, target = installed
    proc = subprocess.run([str(EXE), "losses"], capture_output=True, text=True, timeout=120, env=_env(target))
    assert proc.returncode == 0, proc.stderr
    line = next(line for line in proc.stdout.splitlines() if line.startswith("prev_action "))
    assert "embodied-aux-prev-action" in line and "0.1.0" in line and "PrevActionLoss" in line
    assert "imitation" in proc.stdout  # the built-ins are still listed


def test_installed_plugin_passes_its_own_tests(installed: tuple[Path, Path]) -> None:
    pkg, target = installed
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(pkg / "tests")],
        capture_output=True, text=True, timeout=300, env=_env(target), cwd=pkg,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert " passed" in proc.stdout and "failed" not in proc.stdout


@pytest.mark.parametrize("bad", ["Bad-Name", "1st", "class", "with space", "CamelCase", ""])
def test_bad_names_are_one_line_errors(bad: str, tmp_path: Path) -> None:
    with pytest.raises(UserError, match="invalid plugin name") as info:
        write_plugin(bad, tmp_path / "x")
    assert "\n" not in str(info.value)
    assert not (tmp_path / "x").exists()


def test_existing_name_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="'imitation' already exists.*embodied-aux-imitation"):
        write_plugin("imitation", tmp_path / "x")


def test_non_empty_out_is_an_error(tmp_path: Path) -> None:
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep.txt").write_text("mine")
    with pytest.raises(UserError, match="not empty"):
        write_plugin("fresh_name", tmp_path / "x")
    assert (tmp_path / "x" / "keep.txt").read_text() == "mine"


def test_cli_bad_name_exits_2_with_one_line(tmp_path: Path) -> None:
    proc = subprocess.run([str(EXE), "new-plugin", "Bad-Name", "--out", str(tmp_path / "x")], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "invalid plugin name 'Bad-Name'" in proc.stderr


def test_the_docs_scaffold_the_skeleton_under_a_name_that_says_what_it_does() -> None:
    """The skeleton predicts the previous action a_{t-1}; the docs' example used to call it
    ``next_obs``, a name that promised another objective."""
    from embodied_aux.losses.scaffold import EXAMPLE_NAME

    doc = (Path(__file__).resolve().parents[1] / "docs" / "writing-a-plugin.md").read_text()
    named = set(re.findall(r"embodied-aux new-plugin (\w+)", doc))
    assert named == {EXAMPLE_NAME}
    loss = render(EXAMPLE_NAME)[f"src/embodied_aux_{EXAMPLE_NAME}/{EXAMPLE_NAME}.py"]
    assert "predicts the previous action" in loss and "previous = " in loss and "prev_action_acc" in loss
    for text in (doc, Path(scaffold.__file__).read_text()):
        assert "next_obs" not in text and "NextObs" not in text
