"""Every command ends by saying what it made and where; bars move while the work happens; the
frames a run trained and the frames its logger shows are one number."""
from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import pytest

from embodied_aux.cli import main
from tests.test_probe_run import write_pretrain_checkpoint, write_probe_dataset

pytestmark = pytest.mark.filterwarnings("ignore:.*treespec, LeafSpec:FutureWarning")  # Lightning 2.6 + torch 2.13
CI = r"\d\.\d{3} \[\d\.\d{3}, \d\.\d{3}\]"


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[str, str]:
    capsys.readouterr()
    try:
        main(argv)  # fit returns; the other commands exit
    except SystemExit as exc:
        assert exc.code in (0, None)
    got = capsys.readouterr()
    return got.out, got.err


def test_baselines_write_into_a_folder_by_default_or_say_they_wrote_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                             capsys: pytest.CaptureFixture[str]) -> None:
    data = write_probe_dataset(tmp_path / "data")
    monkeypatch.chdir(tmp_path)
    out, _ = _run(["baselines", f"--data.root={data}"], capsys)
    folder = Path("runs") / "baselines" / "data"
    assert {p.name for p in folder.iterdir()} >= {"baselines.json", "baselines.md", "baselines.csv", "baselines-episodes"}
    assert out.strip().splitlines()[-1].endswith(f"in {folder}")
    out, _ = _run(["baselines", f"--data.root={data}", f"--out={tmp_path / 'b'}", "--task=objectnav"], capsys)
    assert (tmp_path / "b" / "baselines.json").is_file() and str(tmp_path / "b") in out.splitlines()[-1]
    assert json.loads((tmp_path / "b" / "baselines.json").read_text())["results"].keys() == {"objectnav"}
    out, _ = _run(["baselines", f"--data.root={data}", f"--out={tmp_path / 'c'}", "--write=false"], capsys)
    assert "wrote nothing" in out.splitlines()[-1] and not (tmp_path / "c").exists()


def test_probe_ends_with_acc3_and_acc3_nontrivial_with_their_cis_and_the_folder(tmp_path: Path,
                                                                                capsys: pytest.CaptureFixture[str]) -> None:
    data = write_probe_dataset(tmp_path / "data")
    ckpt = write_pretrain_checkpoint(tmp_path / "ckpt" / "model.ckpt")
    out, _ = _run(["probe", f"--ckpt_path={ckpt}", f"--data.root={data}", "--tasks=[objectnav,leave_and_return]",
                   "--max-frames=100", "--data.max_frames_per_batch=64", f"--out={tmp_path / 'p'}", "--progress=false"], capsys)
    assert not out.lstrip().startswith("{")  # no raw JSON line
    for task in ("objectnav", "leave_and_return"):
        assert re.search(rf"{task}: acc3 {CI}, acc3_nontrivial {CI}", out), out
        folder = tmp_path / "p" / f"{task}-seed0"
        assert f"folder: {folder}" in out and (folder / "result.json").is_file()


def test_evaluate_ends_with_success_and_spl_and_warns_when_the_split_is_short(tiny_data: Path, tmp_path: Path,
                                                                              capsys: pytest.CaptureFixture[str]) -> None:
    out, err = _run(["evaluate", f"--data.root={tiny_data}", "--policy=expert", "--task=objectnav", "--episodes=100000",
                     f"--out={tmp_path / 'e'}", "--wandb.mode=disabled", "--progress=false"], capsys)
    assert re.search(rf"objectnav: success {CI}, SPL {CI} over \d+ episodes", out), out
    assert f"folder: {tmp_path / 'e'}" in out and (tmp_path / "e" / "evaluate.json").is_file()
    warning = [line for line in err.splitlines() if "warning" in line]
    assert len(warning) == 1 and "--episodes=100,000 asked for" in warning[0] and "objectnav episodes" in warning[0]


class _Bar:
    def __init__(self) -> None:
        self.updates: list[float] = []

    def update(self, n: float) -> None:
        self.updates.append(n)


def test_the_evaluate_bar_moves_before_any_episode_ends(tiny_data: Path) -> None:
    """A policy that never says done ends every episode of a batch at max_steps at once: the bar
    sat at 0/N until then."""
    from embodied_aux.evaluate.episodes import dataset_settings, split_episodes
    from embodied_aux.evaluate.policies import MoveAheadPolicy
    from embodied_aux.evaluate.rollout import rollout_batch

    world, episodes = next(iter(split_episodes(dataset_settings(tiny_data), "test", "objectnav", 2)))
    bar = _Bar()
    outcomes, _ = rollout_batch(episodes, {world.index: world}, MoveAheadPolicy(), max_steps=40, bar=bar)
    assert {o.steps for o in outcomes} == {40}
    assert sum(bar.updates[:39]) > 0 and sum(bar.updates) == len(episodes)


# the default interval (10 steps) on purpose, though the run has fewer: the step that stops is logged anyway
@pytest.mark.filterwarnings("ignore:The number of training batches:UserWarning")
def test_fit_logs_the_frames_it_trained_and_says_where_everything_is(tmp_path: Path, tiny_data: Path,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    budget, batch = 700, 300
    out, _ = _run(["fit", f"--data.root={tiny_data}", f"--trainer.default_root_dir={run}", "--model.backbone_args.channels=16",
                   "--model.hidden_size=32", f"--budget.max_frames={budget}", f"--data.max_frames_per_batch={batch}",
                   "--trainer.enable_progress_bar=false", "--trainer.enable_model_summary=false", "--probe.enabled=false",
                   "--trainer.logger=lightning.pytorch.loggers.CSVLogger", f"--trainer.logger.save_dir={run}"], capsys)
    record = json.loads((run / "run.json").read_text())
    rows = [r for path in run.rglob("metrics.csv") for r in csv.DictReader(path.read_text().splitlines()) if r.get("train/frames")]
    logged = float(rows[-1]["train/frames"])
    assert logged == record["frames"] and budget <= record["frames"] < budget + batch
    lines = out.strip().splitlines()
    assert lines[0].startswith(f"embodied-aux fit: finished: imitation, {record['frames']:,} frames (budget {budget})")
    assert f"checkpoint: {record['best_checkpoint']}" in out and f"run folder: {run}" in out
