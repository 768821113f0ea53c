"""The feature cache: keyed, reused, atomic; and the demo, the study, fit and the probe reading it."""
from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import pytest
import torch
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _synthetic import write_dataset  # noqa: E402

import embodied_aux.backbones.embed as embed_mod  # noqa: E402
from embodied_aux.backbones.cache import (  # noqa: E402
    CACHE_ENV,
    dataset_fingerprint,
    ensure_feature_cache,
    feature_cache_path,
    is_finished_cache,
    resolve_data_root,
)
from embodied_aux.data.shards import list_shards, read_dataset_info  # noqa: E402
from embodied_aux.errors import UserError  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SMALL = {"channels": 8}  # a cheap random_conv for tests


@pytest.fixture()
def frames(tmp_path: Path) -> Path:
    return write_dataset(tmp_path / "frames", shards={"train": 2, "val": 1}, episodes_per_shard=3, lengths=(2, 8))


@pytest.fixture()
def tiny(tiny_data: Path, tmp_path: Path) -> Path:
    """A private copy of the session's `tiny` dataset (1.8 MB), so caches built here stay here."""
    return Path(shutil.copytree(tiny_data, tmp_path / "tiny", ignore=shutil.ignore_patterns("features")))


def test_key_follows_backbone_arguments_and_dataset(frames: Path) -> None:
    base = feature_cache_path(frames, "random_conv", SMALL)
    assert base.parent == frames / "features" and base.name.startswith("random_conv-")
    # one backbone, several spellings of its arguments: one cache
    assert feature_cache_path(frames, "random_conv", {"channels": 8, "seed": 0}) == base
    assert feature_cache_path(frames, "random_conv", {}) == feature_cache_path(frames, "random_conv", {"channels": 128})
    # another argument: another key
    assert feature_cache_path(frames, "random_conv", {"channels": 8, "seed": 1}) != base
    assert feature_cache_path(frames, "random_conv", {"channels": 16}) != base
    # a changed dataset: dataset.json, or a shard's size
    fp = dataset_fingerprint(frames)
    info = read_dataset_info(frames)
    (frames / "dataset.json").write_text(json.dumps({**info, "note": "regenerated"}))
    assert dataset_fingerprint(frames) != fp and feature_cache_path(frames, "random_conv", SMALL) != base
    (frames / "dataset.json").write_text(json.dumps(info))
    shard = list_shards(frames, "val")[0]
    shard.write_bytes(shard.read_bytes() + b"\0" * 512)
    assert feature_cache_path(frames, "random_conv", SMALL) != base
    with pytest.raises(UserError, match="not a frame backbone"):
        feature_cache_path(frames, "precomputed")
    with pytest.raises(UserError, match="unknown argument"):
        feature_cache_path(frames, "random_conv", {"chanels": 8})


def test_built_once_then_reused(frames: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = ensure_feature_cache(frames, "random_conv", SMALL, progress=False, log=None)
    assert path == feature_cache_path(frames, "random_conv", SMALL) and is_finished_cache(path)
    info = read_dataset_info(path)
    assert info["storage"] == "features" and info["feature_shape"] == [8, 7, 7]
    assert info["backbone"] == {"name": "random_conv", "args": {"channels": 8, "seed": 0}}
    assert info["cache"]["dataset_fingerprint"] == dataset_fingerprint(frames)
    assert [p.name for p in path.parent.iterdir() if not p.name.endswith(".lock")] == [path.name]  # no partial left
    mtimes = {p.name: p.stat().st_mtime_ns for p in path.iterdir()}

    def no_embedding(*a: object, **k: object) -> None:
        raise AssertionError("a finished cache was embedded again")

    monkeypatch.setattr(embed_mod, "embed_dataset", no_embedding)
    lines: list[str] = []
    assert ensure_feature_cache(frames, "random_conv", {"channels": 8, "seed": 0}, log=lines.append) == path
    assert lines and "reusing" in lines[0]
    assert {p.name: p.stat().st_mtime_ns for p in path.iterdir()} == mtimes
    # run from the folder above the data, the line names the cache as the user would type it
    monkeypatch.chdir(frames.parent)
    lines.clear()
    ensure_feature_cache(frames, "random_conv", SMALL, log=lines.append)
    assert lines == [f"reusing {path.relative_to(frames.parent)}"]


def test_killed_build_leaves_nothing_finished_and_resumes(frames: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real = embed_mod.embed_frames
    calls = {"n": 0}

    def dies_midway(*a: object, **k: object) -> object:
        calls["n"] += 1
        if calls["n"] == 5:  # during the second shard
            raise KeyboardInterrupt("killed")
        return real(*a, **k)

    monkeypatch.setattr(embed_mod, "embed_frames", dies_midway)
    path = feature_cache_path(frames, "random_conv", SMALL)
    with pytest.raises(KeyboardInterrupt):
        ensure_feature_cache(frames, "random_conv", SMALL, progress=False, log=None)
    assert not path.exists() and not is_finished_cache(path)
    partial = path.with_name(f".{path.name}.partial")
    assert partial.is_dir() and not (partial / "dataset.json").exists()
    assert resolve_data_root(frames, "random_conv", SMALL, embed=None) == frames  # not mistaken for a cache
    # the next call finishes the job, keeping the shard that was complete
    monkeypatch.setattr(embed_mod, "embed_frames", real)
    done = embed_mod.embed_dataset
    summary: dict = {}

    def spy(*a: object, **k: object) -> dict:
        summary.update(done(*a, **k))
        return summary

    monkeypatch.setattr(embed_mod, "embed_dataset", spy)
    assert ensure_feature_cache(frames, "random_conv", SMALL, progress=False, log=None) == path
    assert is_finished_cache(path) and not partial.exists()
    assert summary["skipped"] == 1 and summary["written"] == 2
    assert not list(path.glob(".*tmp*"))


def test_cache_folder_from_the_environment(frames: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "fast-disk"))
    path = ensure_feature_cache(frames, "random_conv", SMALL, progress=False, log=None)
    assert path.parent == tmp_path / "fast-disk" and is_finished_cache(path) and not (frames / "features").exists()


def test_resolve_data_root(frames: Path) -> None:
    assert resolve_data_root(frames, "random_conv", SMALL, embed=False) == frames
    assert resolve_data_root(frames, "random_conv", SMALL, embed=None) == frames  # frames-trained: frames
    cache = resolve_data_root(frames, "random_conv", SMALL, embed=True, progress=False, log=None)
    assert cache == feature_cache_path(frames, "random_conv", SMALL) and is_finished_cache(cache)
    assert resolve_data_root(cache, "random_conv", SMALL, embed=True) == cache  # features are read as they are
    source = {"name": "random_conv", "args": {"channels": 8, "seed": 0}}
    # a module trained on features finds the cache of the backbone that made them
    assert resolve_data_root(frames, "precomputed", {"channels": 8, "source": source}, embed=None, log=None) == cache
    with pytest.raises(UserError, match="trained on precomputed features of random_conv"):
        resolve_data_root(frames, "precomputed", {"channels": 8, "source": source}, embed=False)
    with pytest.raises(UserError, match="without a recorded source"):
        resolve_data_root(frames, "precomputed", {"channels": 8}, embed=None)
    with pytest.raises(UserError, match="already a feature dataset"):
        ensure_feature_cache(cache, "random_conv", SMALL)


# two steps, ended before the config's first validation: the best-checkpoint monitor has nothing yet
@pytest.mark.filterwarnings("ignore:.*could not find the monitored key:UserWarning")
def test_fit_on_cache_with_a_frame_config_then_probe_finds_the_same_features(tiny: Path, tmp_path: Path) -> None:
    """``fit --config pretrain_small.yaml --data.root=FEATURES --model.backbone=null`` runs (the config's
    random_conv arguments stay behind), the checkpoint records the backbone behind the features, and
    a probe given the *frame* dataset reads that backbone's cache, not the frames."""
    from embodied_aux.artifacts import PretrainedAgent
    from embodied_aux.probe.run import ProbeSettings, run_probe
    from embodied_aux.training_cli import run_lightning_cli

    cache = ensure_feature_cache(tiny, "random_conv", SMALL, progress=False, log=None)
    run = tmp_path / "run"
    cli = run_lightning_cli([
        "fit", f"--config={REPO / 'configs' / 'pretrain_small.yaml'}", f"--data.root={cache}", "--model.backbone=null",
        "--model.hidden_size=16", "--data.num_workers=0", "--data.max_frames_per_batch=256", "--trainer.max_steps=2",
        "--trainer.limit_val_batches=1", "--trainer.logger=false", "--trainer.enable_progress_bar=false",
        "--trainer.enable_model_summary=false", "--probe.enabled=false", f"--trainer.default_root_dir={run}",
    ])
    ckpt = Path(cli.trainer.checkpoint_callback.last_model_path)
    hp = torch.load(ckpt, weights_only=True)["hyper_parameters"]
    source = {"name": "random_conv", "args": {"channels": 8, "seed": 0}}
    assert hp["backbone"] == "precomputed" and hp["backbone_args"] == {"channels": 8, "source": source}

    res = run_probe(PretrainedAgent.load(ckpt), tiny, ProbeSettings(task="objectnav", max_frames=60, max_frames_per_batch=64, val_split=None, accelerator="cpu"), out_dir=tmp_path / "probe")
    assert res.data_root == str(cache) and res.frames >= 60
    # the features of another backbone are refused, in one line
    other = ensure_feature_cache(tiny, "random_conv", {"channels": 8, "seed": 1}, progress=False, log=None)
    with pytest.raises(UserError, match=r"trained on features of random_conv \{\"channels\": 8, \"seed\": 0\}.*\"seed\": 1"):
        run_probe(PretrainedAgent.load(ckpt), other, ProbeSettings(task="objectnav", max_frames=60, val_split=None, accelerator="cpu"), out_dir=tmp_path / "probe2")
    with pytest.raises(UserError, match="trained on precomputed features"):
        run_probe(PretrainedAgent.load(ckpt), tiny, ProbeSettings(task="objectnav", max_frames=60, val_split=None, accelerator="cpu", embed=False), out_dir=tmp_path / "probe3")


@pytest.mark.parametrize("embed", [True, False])
def test_study_runs_read_the_cache_built_once(tiny: Path, tmp_path: Path, embed: bool) -> None:
    from embodied_aux.study.config import ObjectiveSpec, StudyConfig
    cfg = StudyConfig(name="cached", out=str(tmp_path / "study"), objectives=[ObjectiveSpec("imitation"), ObjectiveSpec("inv_dyn")],
                      seeds=[0], runner=[sys.executable, "-m", "embodied_aux.study.testing"], backbone="random_conv", backbone_args=dict(SMALL), embed=embed)
    cfg.data.root = str(tiny)
    cfg.wandb.mode = "disabled"
    from embodied_aux.study.cli import run_study

    assert run_study(cfg, report=False, log=lambda m: None) == 0
    want = feature_cache_path(tiny, "random_conv", SMALL) if embed else tiny.resolve()
    for name in ("imitation-s0", "inv_dyn-s0"):
        run = yaml.safe_load((tmp_path / "study" / "runs" / name / "run.yaml").read_text())
        assert Path(run["data"]["root"]) == want
        assert run["model"]["backbone"] == "random_conv" and run["model"]["backbone_args"] == SMALL
    assert is_finished_cache(want) == embed
    assert yaml.safe_load((tmp_path / "study" / "study.yaml").read_text())["resolved_run_root"] == str(want)
