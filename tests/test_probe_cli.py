"""``embodied-aux probe`` / ``baselines`` subcommands and the results table on tiny synthetic data."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from embodied_aux.cli import main
from tests.test_probe_run import write_pretrain_checkpoint, write_probe_dataset

pytestmark = pytest.mark.filterwarnings("ignore:.*treespec, LeafSpec:FutureWarning")  # Lightning 2.6 + torch 2.13


def test_baselines_cli_writes_json_and_tables(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = write_probe_dataset(tmp_path / "data")
    with pytest.raises(SystemExit) as exc:
        main(["baselines", f"--data.root={data}", "--out", str(tmp_path / "b.json")])
    assert exc.value.code == 0
    res = json.loads((tmp_path / "b.json").read_text())
    assert res["counted_on"]["task"] == "explore" and res["split"] == "test"
    assert set(res["results"]["objectnav"]) == {"move_ahead", "modal|A", "modal|T"}
    assert "| modal\\|T |" in (tmp_path / "b.md").read_text()  # "|" escaped inside a Markdown cell
    assert (tmp_path / "b.csv").read_text().startswith(
        "model,objectnav_acc3,objectnav_acc3_ci_low,objectnav_acc3_ci_high,leave_and_return_acc3,")
    # every baseline's per-episode scores saved beside the JSON, and its CIs in it
    from embodied_aux.probe.scores import EpisodeScores

    score = res["results"]["objectnav"]["modal|T"]
    assert score["ci"]["acc3"][0] <= score["acc3"] <= score["ci"]["acc3"][1] and "acc3_nontrivial" in score
    assert EpisodeScores.load(score["episode_scores"]).accuracy("acc3") == pytest.approx(score["acc3"])
    assert (tmp_path / "b-episodes" / "objectnav" / "modal_T.npz").is_file()
    assert "move_ahead" in capsys.readouterr().out


def test_probe_cli_frozen_and_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = write_probe_dataset(tmp_path / "data")
    ckpt = write_pretrain_checkpoint(tmp_path / "ckpt" / "model.ckpt")
    for extra in ([f"--ckpt_path={ckpt}"], ["--end_to_end=true", "--hidden_size=16"]):
        with pytest.raises(SystemExit) as exc:
            main(["probe", *extra, f"--data.root={data}", "--task=leave_and_return", "--max_frames=100",
                  "--data.max_frames_per_batch=64", "--out", str(tmp_path / ("e2e" if len(extra) == 2 else "frozen"))])
        assert exc.value.code == 0
        out = tmp_path / ("e2e" if len(extra) == 2 else "frozen")
        res = json.loads((out / "result.json").read_text())
        assert res["task"] == "leave_and_return" and res["frames"] >= 100 and res["end_to_end"] == (len(extra) == 2)
        said = capsys.readouterr().out
        assert ("end-to-end probe" in said) == (len(extra) == 2) and f"folder: {out}" in said and "leave_and_return: acc3 " in said


def test_probe_cli_user_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = write_probe_dataset(tmp_path / "data")
    with pytest.raises(SystemExit) as exc:
        main(["probe", f"--data.root={data}", "--task=objectnav"])  # neither --ckpt_path nor --end_to_end
    assert exc.value.code == 2 and "ckpt_path" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["probe", f"--data.root={data}", "--task=nope"])
    assert exc.value.code == 2
