"""``embodied-aux embed``: a feature dataset that reads back, float16, resumable, refusing mixed runs."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _synthetic import write_dataset  # noqa: E402

from embodied_aux.backbones import build_backbone  # noqa: E402
from embodied_aux.backbones.embed import STATE_FILE, embed_dataset, main, parse_args  # noqa: E402
from embodied_aux.data.datamodule import TrajectoryDataModule  # noqa: E402
from embodied_aux.data.index import read_raw_samples  # noqa: E402
from embodied_aux.data.shards import decode_sample, list_shards, read_dataset_info  # noqa: E402
from embodied_aux.errors import UserError  # noqa: E402


@pytest.fixture()
def frames_data(tmp_path: Path) -> Path:
    return write_dataset(tmp_path / "frames", shards={"train": 2, "val": 1}, episodes_per_shard=3, lengths=(2, 8))


def episodes(root: Path, split: str) -> list[dict]:
    return [decode_sample(raw) for shard in list_shards(root, split) for raw in read_raw_samples(shard)]


def test_round_trip(frames_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "feats"
    assert main([str(frames_data), "--backbone", "random_conv", "--out", str(out), "--backbone_args.channels=16",
                 "--batch_size", "5", "--device", "cpu", "--no_progress"]) == 0
    assert "3 shard(s) written" in capsys.readouterr().out
    info = read_dataset_info(out)
    assert info["storage"] == "features" and info["feature_shape"] == [16, 7, 7] and "frame_shape" not in info
    assert info["backbone"] == {"name": "random_conv", "args": {"channels": 16, "seed": 0}}
    assert info["counts"] == read_dataset_info(frames_data)["counts"]
    assert info["shards"] == {"train": ["train-000000.tar", "train-000001.tar"], "val": ["val-000000.tar"]}
    assert not (out / STATE_FILE).exists()
    bb = build_backbone("random_conv", channels=16)
    for split in ("train", "val"):
        src, dst = episodes(frames_data, split), episodes(out, split)
        assert [e["key"].rsplit("/", 1)[1] for e in src] == [e["key"].rsplit("/", 1)[1] for e in dst]
        for a, b in zip(src, dst):
            assert b["features"].dtype == np.float16 and b["features"].shape == (len(a["actions"]), 16, 7, 7)
            assert np.array_equal(a["actions"], b["actions"]) and a["meta"] == b["meta"]
            want = bb(torch.from_numpy(a["frames"])).numpy()
            np.testing.assert_allclose(b["features"].astype(np.float32), want, atol=1e-2, rtol=1e-2)
    dm = TrajectoryDataModule(str(out), num_workers=0, batches_per_epoch=2)
    dm.setup("fit")
    assert dm.in_channels == 16
    batch = next(iter(dm.train_dataloader()))
    assert batch.features is not None and batch.features.shape[2:] == (16, 7, 7)


def test_resume_skips_complete_shards(frames_data: Path, tmp_path: Path) -> None:
    out = tmp_path / "feats"
    first = embed_dataset(frames_data, out, "random_conv", {"channels": 8}, device="cpu", progress=False)
    assert (first["written"], first["skipped"]) == (3, 0)
    # an interrupted run: one shard gone, dataset.json not yet written, a stray temporary file
    (out / "train-000001.tar").unlink()
    (out / "dataset.json").unlink()
    (out / STATE_FILE).write_text(json.dumps({"name": "random_conv", "args": {"channels": 8, "seed": 0},
                                              "source": str(frames_data.resolve())}))
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()  # a writer that is gone: its temporary is swept
    (out / f".train-000001.tar.tmp-{dead.pid}").write_bytes(b"partial")
    before = (out / "train-000000.tar").stat().st_mtime_ns
    again = embed_dataset(frames_data, out, "random_conv", {"channels": 8}, device="cpu", progress=False)
    assert (again["written"], again["skipped"]) == (1, 2)
    assert (out / "train-000000.tar").stat().st_mtime_ns == before
    assert read_dataset_info(out)["storage"] == "features"
    assert len(episodes(out, "train")) == 6


def test_refuses_to_mix_backbones_or_reembed(frames_data: Path, tmp_path: Path) -> None:
    out = tmp_path / "feats"
    embed_dataset(frames_data, out, "random_conv", {"channels": 8}, device="cpu", progress=False)
    with pytest.raises(UserError, match="holds features of random_conv"):
        embed_dataset(frames_data, out, "random_conv", {"channels": 16}, device="cpu", progress=False)
    with pytest.raises(UserError, match="already a feature dataset"):
        embed_dataset(out, tmp_path / "again", "random_conv", device="cpu", progress=False)
    with pytest.raises(UserError, match="precomputed: this dataset holds frames"):
        embed_dataset(frames_data, tmp_path / "x", "precomputed", device="cpu", progress=False)
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("mine")
    with pytest.raises(UserError, match="not empty"):
        embed_dataset(frames_data, tmp_path / "busy", "random_conv", device="cpu", progress=False)


def test_arguments(frames_data: Path, tmp_path: Path) -> None:
    ns = parse_args(["D", "--out", "O", "--backbone_args", '{"channels": 4}', "--backbone_args.seed", "3"])
    assert ns.backbone_args == {"channels": 4, "seed": 3} and ns.backbone == "random_conv"
    assert ns.dataset == "D" and parse_args(["--data.root=D", "--out=O"]).dataset == "D"
    with pytest.raises(UserError, match="unknown option.*--chanels=3"):
        parse_args(["D", "--out", "O", "--chanels=3"])
    with pytest.raises(UserError, match="give the dataset folder once"):
        parse_args(["D", "--data.root=E", "--out=O"])
    with pytest.raises(UserError, match="unknown argument"):
        embed_dataset(frames_data, tmp_path / "x", "random_conv", {"chanels": 3})
    assert not (tmp_path / "x").exists()


def test_cli_reports_errors_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from embodied_aux.cli import main as cli_main

    with pytest.raises(SystemExit) as exit_:
        cli_main(["embed", str(tmp_path / "nope"), "--out", str(tmp_path / "o")])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no such dataset folder" in err


@pytest.mark.slow
def test_embed_with_clip_rn50_end_to_end(tmp_path: Path) -> None:
    """224x224 frames through CLIP RN50 (weights from a file the test writes) into a feature dataset
    that the datamodule reads back as [B, T, 2048, 7, 7]."""
    from embodied_aux.backbones.clip_rn50 import ModifiedResNetTrunk

    src = write_dataset(tmp_path / "frames", shards={"train": 1, "val": 1}, episodes_per_shard=1, lengths=(2, 3),
                         frame_shape=(224, 224, 3))
    torch.manual_seed(3)
    weights = tmp_path / "RN50.bin"
    torch.save({f"visual.{k}": v for k, v in ModifiedResNetTrunk().state_dict().items()}, weights)
    out = tmp_path / "clip"
    assert main([str(src), "--backbone", "clip_rn50", "--out", str(out), f"--backbone_args.weights={weights}",
                 "--batch_size", "4", "--device", "cpu", "--no_progress"]) == 0
    info = read_dataset_info(out)
    assert info["feature_shape"] == [2048, 7, 7] and info["backbone"] == {"name": "clip_rn50", "args": {"weights": str(weights)}}
    bb = build_backbone("clip_rn50", weights=str(weights))
    for a, b in zip(episodes(src, "train"), episodes(out, "train")):
        assert b["features"].shape == (len(a["actions"]), 2048, 7, 7)
        np.testing.assert_allclose(b["features"].astype(np.float32), bb(torch.from_numpy(a["frames"])).numpy(), atol=2e-2, rtol=2e-2)
    dm = TrajectoryDataModule(str(out), num_workers=0, batches_per_epoch=1)
    dm.setup("fit")
    assert dm.in_channels == 2048
    batch = next(iter(dm.train_dataloader()))
    assert batch.features is not None and batch.features.shape[2:] == (2048, 7, 7)
