"""Every malformed sample is a `DataError` naming its shard and sample key (never a crash deeper in)."""
from __future__ import annotations

import io
import json
import sys
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _synthetic import write_dataset  # noqa: E402

from embodied_aux.data import schema  # noqa: E402
from embodied_aux.data.datamodule import TrajectoryDataModule  # noqa: E402
from embodied_aux.data.index import read_raw_samples  # noqa: E402
from embodied_aux.data.shards import decode_sample, encode_episode, write_shard  # noqa: E402
from embodied_aux.errors import DataError  # noqa: E402

SHARD = "/data/train-000003.tar"
KEY = "ep_000042"


def npy(array: np.ndarray, allow_pickle: bool = False) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=allow_pickle)
    return buf.getvalue()


def good(features: bool = False) -> dict[str, Any]:
    actions = np.array([0, 1, 7], dtype=np.int8)
    meta = {"task": "explore", "house": "h", "split": "train", "goal_object": None, "return_start": None, "poses": [], "rooms": []}
    if features:
        s = encode_episode(KEY, actions, meta, features=np.zeros((3, 4, 7, 7), np.float16))
    else:
        s = encode_episode(KEY, actions, meta, frames=np.zeros((3, 8, 8, 3), np.uint8), compress_frames=False)
    s["__url__"] = SHARD
    return s


def set_(key: str, value: Any, features: bool = False) -> dict[str, Any]:
    s = good(features)
    s[key] = value
    return s


BAD: dict[str, Callable[[], dict[str, Any]]] = {
    "actions wrong dtype": lambda: set_(schema.ACTIONS_KEY, npy(np.array([0, 1, 7], np.int64))),
    "actions wrong shape": lambda: set_(schema.ACTIONS_KEY, npy(np.zeros((3, 1), np.int8))),
    "action out of range": lambda: set_(schema.ACTIONS_KEY, npy(np.array([0, 8, 7], np.int8))),
    "negative action": lambda: set_(schema.ACTIONS_KEY, npy(np.array([0, -1, 7], np.int8))),
    "frames wrong dtype": lambda: set_(schema.FRAMES_KEY, npy(np.zeros((3, 8, 8, 3), np.float32))),
    "frames wrong shape": lambda: set_(schema.FRAMES_KEY, npy(np.zeros((3, 8, 8), np.uint8))),
    "frames/actions length mismatch": lambda: set_(schema.FRAMES_KEY, npy(np.zeros((4, 8, 8, 3), np.uint8))),
    "features wrong dtype": lambda: set_(schema.FEATURES_KEY, npy(np.zeros((3, 4, 7, 7), np.float32)), features=True),
    "features wrong grid": lambda: set_(schema.FEATURES_KEY, npy(np.zeros((3, 4, 6, 6), np.float16)), features=True),
    "features/actions length mismatch": lambda: set_(schema.FEATURES_KEY, npy(np.zeros((2, 4, 7, 7), np.float16)), features=True),
    "non-finite feature": lambda: set_(schema.FEATURES_KEY, npy(np.full((3, 4, 7, 7), np.nan, np.float16)), features=True),
    "infinite feature": lambda: set_(schema.FEATURES_KEY, npy(np.full((3, 4, 7, 7), np.inf, np.float16)), features=True),
    "one nan among finite features": lambda: set_(schema.FEATURES_KEY, npy(_one(np.nan)), features=True),
    "one -inf among finite features": lambda: set_(schema.FEATURES_KEY, npy(_one(-np.inf)), features=True),
    "pickle in features refused": lambda: set_(schema.FEATURES_KEY, npy(np.array([{"a": 1}], dtype=object), allow_pickle=True),
                                               features=True),
    "truncated features": lambda: set_(schema.FEATURES_KEY, npy(np.zeros((3, 4, 7, 7), np.float16))[:-10], features=True),
    "big-endian features": lambda: set_(schema.FEATURES_KEY, npy(np.zeros((3, 4, 7, 7), ">f2")), features=True),
    "unknown key": lambda: set_("evil.pyd", b"x"),
    "pickle in npy refused": lambda: set_(schema.ACTIONS_KEY, npy(np.array([{"a": 1}], dtype=object), allow_pickle=True)),
    "meta not json": lambda: set_(schema.META_KEY, b"{nope"),
    "missing actions": lambda: {k: v for k, v in good().items() if k != schema.ACTIONS_KEY},
    "frames and features both": lambda: set_(schema.FEATURES_KEY, npy(np.zeros((3, 4, 7, 7), np.float16))),
    "corrupt compressed frames": lambda: {**{k: v for k, v in good().items() if k != schema.FRAMES_KEY}, schema.FRAMES_COMPRESSED_KEY: b"PK junk"},
}


def _one(value: float) -> np.ndarray:
    a = np.linspace(-60000, 60000, 3 * 4 * 49).astype(np.float16).reshape(3, 4, 7, 7)  # large but finite
    a[1, 2, 3, 4] = value
    return a


def test_good_samples_decode() -> None:
    assert decode_sample(good())["frames"].shape == (3, 8, 8, 3)
    assert decode_sample(good(features=True))["features"].dtype == np.float16
    extreme = set_(schema.FEATURES_KEY, npy(_one(65504.0)), features=True)  # float16's largest finite value
    feats = decode_sample(extreme)["features"]
    assert np.array_equal(feats, _one(65504.0)) and not feats.flags.writeable  # a zero-copy view of the bytes


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_sample_names_shard_and_key(case: str) -> None:
    with pytest.raises(DataError) as err:
        decode_sample(BAD[case]())
    assert SHARD in str(err.value) and KEY in str(err.value), str(err.value)


def test_bad_sample_inside_a_shard_fails_when_the_datamodule_starts(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "d", shards={"train": 1, "val": 1}, episodes_per_shard=2)
    bad = set_(schema.ACTIONS_KEY, npy(np.array([0, 9, 7], np.int8)))
    bad.pop("__url__")
    for split in ("train", "val"):
        write_shard(root / f"{split}-000001.tar", [bad])
    info = json.loads((root / schema.DATASET_JSON).read_text())
    info["shards"] = {s: [f"{s}-000000.tar", f"{s}-000001.tar"] for s in ("train", "val")}
    (root / schema.DATASET_JSON).write_text(json.dumps(info))
    dm = TrajectoryDataModule(str(root), tasks="explore", num_workers=0, batches_per_epoch=50)
    with pytest.raises(DataError, match=rf"train-000001\.tar sample '{KEY}'.*action 9"):
        dm.setup("fit")


def test_non_finite_features_surface_from_the_loaders(tmp_path: Path) -> None:
    """NaN/Inf need the whole array, so the loaders find them (startup validation reads headers only)."""
    root = write_dataset(tmp_path / "d", shards={"train": 1, "val": 1}, episodes_per_shard=2, feature_shape=(4, 7, 7))
    for split in ("train", "val"):
        shard = root / f"{split}-000000.tar"
        samples = [{k: v for k, v in s.items() if k != "__url__"} for s in read_raw_samples(shard)]
        shape = np.load(io.BytesIO(samples[0][schema.FEATURES_KEY])).shape
        samples[0][schema.FEATURES_KEY] = npy(np.full(shape, np.nan, np.float16))
        shard.unlink()
        write_shard(shard, samples)
    dm = TrajectoryDataModule(str(root), tasks="explore", num_workers=0, batches_per_epoch=50)
    dm.setup("fit")
    for loader in (dm.train_dataloader(), dm.val_dataloader()):
        with pytest.raises(DataError, match=r"-000000\.tar sample 'ep_000000'.*non-finite"):
            for _ in loader:
                pass


def test_a_later_process_trusts_the_recorded_check_until_a_file_changes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The first check records the files' stamp in the folder; a later process (here: the per-process
    cache cleared) reads no shard while nothing changed, and checks everything again once a shard did."""
    from embodied_aux.data import validate

    root = write_dataset(tmp_path / "d", shards={"train": 1, "val": 1}, episodes_per_shard=2)
    info = validate.validate_dataset(root)
    from embodied_aux.data.memo import memo_path

    assert json.loads(memo_path(root, validate.MEMO).read_text())["facts"] == {f"checks-v{validate.CHECKS_VERSION}": True}
    scanned: list[str] = []
    real_scan = validate._scan_shard
    monkeypatch.setattr(validate, "_scan_shard", lambda path, *a: (scanned.append(Path(path).name), real_scan(path, *a))[1])

    validate._CACHE.clear()
    assert validate.validate_dataset(root) == info and scanned == []  # trusted: no shard read

    bad = set_(schema.ACTIONS_KEY, npy(np.array([0, 9, 7], np.int8)))
    bad.pop("__url__")
    write_shard(root / "train-000000.tar", [bad])  # same name, new contents: the stamp differs
    validate._CACHE.clear()
    with pytest.raises(DataError, match=rf"train-000000\.tar sample '{KEY}'.*action 9"):
        validate.validate_dataset(root)
    assert "train-000000.tar" in scanned


def test_a_check_by_other_checks_or_an_unwritable_folder_means_checking_again(tmp_path: Path,
                                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    from embodied_aux import atomic
    from embodied_aux.data import validate
    from embodied_aux.data.memo import memo_path

    root = write_dataset(tmp_path / "d", shards={"train": 1, "val": 1}, episodes_per_shard=2)
    validate.validate_dataset(root)
    scanned: list[str] = []
    real_scan = validate._scan_shard
    monkeypatch.setattr(validate, "_scan_shard", lambda path, *a: (scanned.append(Path(path).name), real_scan(path, *a))[1])
    monkeypatch.setattr(validate, "_CHECKED", f"checks-v{validate.CHECKS_VERSION + 1}")  # the checks changed
    validate._CACHE.clear()
    validate.validate_dataset(root)
    assert sorted(scanned) == ["train-000000.tar", "val-000000.tar"]

    memo_path(root, validate.MEMO).unlink()

    def read_only(*a: object, **k: object) -> None:
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(atomic, "atomic_write_text", read_only)
    validate._CACHE.clear()
    assert validate.validate_dataset(root)["storage"] == "frames"  # the check itself still passes
    assert not memo_path(root, validate.MEMO).exists()
