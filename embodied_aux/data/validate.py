"""Check a dataset folder against its ``dataset.json`` before anything trains or writes on it.

Every command that reads a dataset (``fit``/``validate``/``test``, ``probe``, ``baselines``,
``embed``, the datamodule itself) calls `validate_dataset` first, so a dataset that does not match
its description fails in one line naming the file, shard, sample or field, before a trainer, a loader
worker or an output folder exists. Checked:

* ``dataset.json``: JSON object, ``format_version``, ``action_names``, ``storage`` (``frames`` or
  ``features``) with ``frame_shape`` [H, W, 3] or ``feature_shape`` [C, 7, 7], ``tasks``,
  ``shards`` and ``counts``;
* the shards listed exist and are the only ``SPLIT-*.tar`` files on disk; each is a readable tar
  holding at least one episode, with only regular members named ``KEY.EXT`` where ``KEY`` is a plain
  name of ``[A-Za-z0-9._-]`` (no folders, no ``..``) and ``EXT`` one of the sample keys;
* each sample: ``actions.npy`` int8 [T] of action indices, ``meta.json`` an object whose ``task``
  is one of ``tasks``, exactly one visual member of the declared storage, whose dtype and shape
  (read from the ``.npy`` header only: frames are never decoded) match ``frame_shape`` /
  ``feature_shape`` and T;
* ``counts``: episodes per task and total frames per split equal what the shards hold.

Values that need the whole array (NaN/Inf features, undecodable pixels) are checked when a sample is
decoded (`embodied_aux.data.shards.decode_sample`). Results are cached per process by the sizes and
mtimes of ``dataset.json`` and the shards, so repeated calls cost a ``stat`` per file; and across
processes by a record in the dataset folder (`embodied_aux.data.memo`, ``MEMO``): every study job
validates the dataset it reads, and re-reading every shard's headers cost a 30K-frame probe job
about an eighth of its CPU time. A changed, added or removed file and the next call checks
everything again; a read-only folder is checked every time.
"""
from __future__ import annotations

import io
import json
import os
import re
import tarfile
import zipfile
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from embodied_aux.data import schema
from embodied_aux.data.memo import folder_stamp, recall, remember
from embodied_aux.data.shards import read_dataset_info
from embodied_aux.errors import DataError, UserError

__all__ = ["CHECKS_VERSION", "MEMO", "PLAIN_NAME", "validate_dataset"]

#: the `embodied_aux.data.memo` record of a dataset folder's last successful check
MEMO = "validated"
#: bump when the checks change: a check recorded by other checks is not trusted
CHECKS_VERSION = 1
_CHECKED = f"checks-v{CHECKS_VERSION}"

#: A sample key or member name: plain characters, no folder separators, not starting with a dot.
PLAIN_NAME = re.compile(r"^[A-Za-z0-9_-][A-Za-z0-9._-]*$")
_VISUAL = {"frames": (schema.FRAMES_KEY, schema.FRAMES_COMPRESSED_KEY), "features": (schema.FEATURES_KEY,)}
_CACHE: dict[tuple[Any, ...], dict[str, Any]] = {}


def validate_dataset(root: str | os.PathLike[str]) -> dict[str, Any]:
    """Check ``root`` (``dataset.json`` and every shard) and return ``dataset.json`` as a dict.

    Raises:
        UserError: a missing folder or ``dataset.json``, a bad field (named), a listed shard missing.
        DataError: a shard or sample that does not match (names the shard, sample key and member).
    """
    root_path = Path(root)
    if not root_path.is_dir():
        raise UserError(f"{root}: no such dataset folder (a folder with dataset.json and shards, made by make-data or embed)")
    stamp = _stamp(root_path)
    cached = _CACHE.get(stamp)
    if cached is not None:
        return dict(cached)
    info = read_dataset_info(root_path)
    before = folder_stamp(root_path)
    if recall(root_path, MEMO, _CHECKED) is True:  # checked by an earlier process, and no file changed since
        _CACHE[stamp] = dict(info)
        return info
    where = root_path / schema.DATASET_JSON
    storage, shape = _check_fields(where, info)
    measured: dict[str, dict[str, int]] = {}
    for split in schema.SPLITS:
        listed = list(info["shards"].get(split, []))
        on_disk = {p.name for p in root_path.glob(f"{split}-*.tar")}
        for name in listed:
            if not (root_path / name).is_file():
                raise UserError(f"{root_path / name}: listed in {where} shards.{split} but not found")
        stray = sorted(on_disk - set(listed))
        if stray:
            raise UserError(f"{root_path / stray[0]}: on disk but not listed in {where} shards.{split}")
        counts = {"frames": 0}
        for name in listed:
            _scan_shard(root_path / name, info, storage, shape, counts)
        if listed:
            measured[split] = counts
    _check_counts(where, info, measured)
    _CACHE[stamp] = dict(info)
    remember(root_path, MEMO, _CHECKED, True, since=before)
    return info


def _stamp(root: Path) -> tuple[Any, ...]:
    files = [root / schema.DATASET_JSON, *sorted(root.glob("*.tar"))]
    stats = []
    for f in files:
        try:
            st = f.stat()
        except OSError:
            return (str(root.resolve()), "missing", str(f))  # never cached: read_dataset_info reports it
        stats.append((f.name, st.st_size, st.st_mtime_ns))
    return (str(root.resolve()), tuple(stats))


def _shape(value: Any, n: int) -> bool:
    return isinstance(value, list) and len(value) == n and all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in value)


def _check_fields(where: Path, info: dict[str, Any]) -> tuple[str, tuple[int, ...]]:
    storage = info.get("storage", "frames")
    if storage not in _VISUAL:
        raise UserError(f"{where}: storage {storage!r} is not 'frames' or 'features'")
    if storage == "frames":
        shape = info.get("frame_shape")
        if not _shape(shape, 3) or shape[2] != 3:
            raise UserError(f"{where}: frame_shape {shape!r} is not [H, W, 3] (storage 'frames')")
    else:
        shape = info.get("feature_shape")
        if not _shape(shape, 3) or shape[1:] != [schema.FEATURE_GRID, schema.FEATURE_GRID]:
            raise UserError(f"{where}: feature_shape {shape!r} is not [C, {schema.FEATURE_GRID}, {schema.FEATURE_GRID}] "
                            "(storage 'features')")
    tasks = info.get("tasks")
    if not isinstance(tasks, list) or not tasks or not all(isinstance(t, str) for t in tasks):
        raise UserError(f"{where}: tasks {tasks!r} is not a non-empty list of task names")
    shards = info.get("shards")
    if not isinstance(shards, dict):
        raise UserError(f"{where}: shards {shards!r} is not an object {{split: [file names]}}")
    for split, names in shards.items():
        if split not in schema.SPLITS:
            raise UserError(f"{where}: shards.{split}: unknown split (expected {', '.join(schema.SPLITS)})")
        if not isinstance(names, list):
            raise UserError(f"{where}: shards.{split} {names!r} is not a list of file names")
        for name in names:
            if not isinstance(name, str) or not PLAIN_NAME.match(name) or not re.fullmatch(rf"{split}-\d+\.tar", name):
                raise UserError(f"{where}: shards.{split}: {name!r} is not a shard file name ({split}-NNNNNN.tar)")
    counts = info.get("counts", {})
    if not isinstance(counts, dict) or not all(isinstance(v, dict) for v in counts.values()):
        raise UserError(f"{where}: counts {counts!r} is not an object {{split: {{task: episodes, 'frames': n}}}}")
    return storage, tuple(shape)


def _check_counts(where: Path, info: dict[str, Any], measured: dict[str, dict[str, int]]) -> None:
    for split, declared in info.get("counts", {}).items():
        have = measured.get(split, {"frames": 0})
        for key in sorted(set(declared) | set(have)):
            want, got = declared.get(key, 0), have.get(key, 0)
            if want != got:
                what = "frames" if key == "frames" else f"{key!r} episodes"
                raise UserError(f"{where}: counts.{split}.{key} is {want!r} but the {split} shards hold {got} {what}")


def _npy_header(stream: BinaryIO, where: str, member: str) -> tuple[tuple[int, ...], np.dtype]:
    """Shape and dtype from a ``.npy`` header, without reading the data (or unpickling anything)."""
    try:
        version = np.lib.format.read_magic(stream)
        reader = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, _, dtype = reader(stream)
    except Exception as exc:
        raise DataError(f"{where}: {member} is not a valid .npy array ({exc})") from None
    if dtype.hasobject:
        raise DataError(f"{where}: {member} holds Python objects (a pickle), refused")
    return tuple(shape), dtype


def _visual_header(tar: tarfile.TarFile, member: tarfile.TarInfo, ext: str, where: str) -> tuple[tuple[int, ...], np.dtype]:
    stream = tar.extractfile(member)
    assert stream is not None  # regular files only
    if ext != schema.FRAMES_COMPRESSED_KEY:
        return _npy_header(stream, where, ext)
    try:
        with zipfile.ZipFile(stream) as zf:
            names = zf.namelist()
            if names != ["frames.npy"]:
                raise DataError(f"{where}: {ext} must hold exactly one frames.npy, holds {names}")
            with zf.open("frames.npy") as inner:
                return _npy_header(inner, where, ext)  # type: ignore[arg-type]
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise DataError(f"{where}: {ext} is not a valid .npz archive ({exc})") from None


def _check_sample(shard: Path, key: str, members: dict[str, Any], info: dict[str, Any], storage: str,
                  shape: tuple[int, ...], counts: dict[str, int]) -> None:
    where = f"{shard} sample {key!r}"
    for needed in (schema.ACTIONS_KEY, schema.META_KEY):
        if needed not in members:
            raise DataError(f"{where}: missing {needed}")
    try:
        actions = np.load(io.BytesIO(members[schema.ACTIONS_KEY]), allow_pickle=False)
    except Exception as exc:
        raise DataError(f"{where}: {schema.ACTIONS_KEY} is not a valid .npy array ({exc})") from None
    if actions.dtype != np.int8 or actions.ndim != 1 or len(actions) == 0:
        raise DataError(f"{where}: {schema.ACTIONS_KEY} must be non-empty int8 [T], got {actions.dtype} {list(actions.shape)}")
    if actions.min() < 0 or actions.max() >= schema.NUM_ACTIONS:
        bad = int(actions.min()) if actions.min() < 0 else int(actions.max())
        raise DataError(f"{where}: {schema.ACTIONS_KEY} holds action {bad} (expected 0..{schema.NUM_ACTIONS - 1})")
    try:
        meta = json.loads(members[schema.META_KEY])
    except Exception as exc:
        raise DataError(f"{where}: {schema.META_KEY} is not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise DataError(f"{where}: {schema.META_KEY} must be a JSON object")
    task = meta.get("task")
    if task not in info["tasks"]:
        raise DataError(f"{where}: {schema.META_KEY} task {task!r} is not one of dataset.json tasks {info['tasks']}")
    visual = [e for e in (schema.FRAMES_KEY, schema.FRAMES_COMPRESSED_KEY, schema.FEATURES_KEY) if e in members]
    if len(visual) != 1:
        raise DataError(f"{where}: expected exactly one of frames.npy, frames.npz, features.npy, found {visual or 'none'}")
    ext = visual[0]
    if ext not in _VISUAL[storage]:
        raise DataError(f"{where}: holds {ext} but dataset.json says storage {storage!r} (expected {' or '.join(_VISUAL[storage])})")
    arr_shape, dtype = members[ext]
    t = len(actions)
    if storage == "frames":
        if dtype != np.uint8 or len(arr_shape) != 4 or tuple(arr_shape[1:]) != shape:
            raise DataError(f"{where}: {ext} is {dtype} {list(arr_shape)} but dataset.json frame_shape says uint8 [T, {', '.join(map(str, shape))}]")
    elif dtype != np.float16 or len(arr_shape) != 4 or tuple(arr_shape[1:]) != shape:
        raise DataError(f"{where}: {ext} is {dtype} {list(arr_shape)} but dataset.json feature_shape says float16 [T, {', '.join(map(str, shape))}]")
    if arr_shape[0] != t:
        raise DataError(f"{where}: {ext} has {arr_shape[0]} steps but {schema.ACTIONS_KEY} has {t}")
    counts[task] = counts.get(task, 0) + 1
    counts["frames"] += t


def _scan_shard(shard: Path, info: dict[str, Any], storage: str, shape: tuple[int, ...], counts: dict[str, int]) -> None:
    """Check one shard's members and samples, adding its episodes to ``counts``."""
    try:
        tar = tarfile.open(shard, "r:")  # uncompressed only: no cascade of gz/bz2/xz attempts
    except (tarfile.TarError, OSError, EOFError) as exc:
        raise DataError(f"{shard}: not a tar archive ({exc})") from None
    seen: set[str] = set()
    current: str | None = None
    members: dict[str, Any] = {}
    episodes = 0
    try:
        with tar:
            for member in tar:
                name = member.name
                if not member.isfile():
                    raise DataError(f"{shard}: member {name!r} is not a regular file")
                if not PLAIN_NAME.match(name) or "." not in name:
                    raise DataError(f"{shard}: member {name!r} is not KEY.EXT with KEY a plain name of [A-Za-z0-9._-] (no folders)")
                key, _, ext = name.partition(".")
                if ext not in schema.SAMPLE_KEYS:
                    raise DataError(f"{shard} sample {key!r}: unexpected member {ext} (allowed: {', '.join(schema.SAMPLE_KEYS)})")
                if key != current:
                    if current is not None:
                        _check_sample(shard, current, members, info, storage, shape, counts)
                        episodes += 1
                    if key in seen:
                        raise DataError(f"{shard} sample {key!r}: its members are not consecutive (or the key repeats)")
                    seen.add(key)
                    current, members = key, {}
                if ext in members:
                    raise DataError(f"{shard} sample {key!r}: {ext} appears twice")
                if ext in (schema.ACTIONS_KEY, schema.META_KEY):
                    stream = tar.extractfile(member)
                    members[ext] = stream.read() if stream is not None else b""
                else:
                    members[ext] = _visual_header(tar, member, ext, f"{shard} sample {key!r}")
            if current is not None:
                _check_sample(shard, current, members, info, storage, shape, counts)
                episodes += 1
    except (tarfile.TarError, OSError, EOFError) as exc:
        raise DataError(f"{shard}: not a readable tar archive ({exc})") from None
    if episodes == 0:
        raise DataError(f"{shard}: holds no episodes (an empty tar archive)")
