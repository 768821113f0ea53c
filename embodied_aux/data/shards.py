"""Shard I/O for the trajectory format: atomic deterministic writing, whitelisted validated reading.

One WebDataset sample per episode (see DESIGN.md and ``docs/data-format.md``). Writing goes
through ``webdataset.TarWriter`` with a fixed mtime, so the same episodes give the same bytes, to
a temporary name that is renamed into place only when complete. Reading decodes only the keys in
:data:`~embodied_aux.data.schema.SAMPLE_KEYS`, with ``np.load(allow_pickle=False)`` and JSON, and
validates every field; a bad sample raises `DataError` naming the shard and the sample key.
"""
from __future__ import annotations

import io
import json
import os
import sys
import tarfile
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np

from embodied_aux.data import schema
from embodied_aux.data.codec import decode_frames, encode_frames
from embodied_aux.errors import DataError, UserError


def _npy_bytes(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getvalue()


def encode_episode(key: str, actions: np.ndarray, meta: dict[str, Any], frames: np.ndarray | None = None,
                   features: np.ndarray | None = None, compress_frames: bool = True) -> dict[str, Any]:
    """Build the raw WebDataset sample (key -> bytes) of one episode."""
    if (frames is None) == (features is None):
        raise ValueError("an episode holds exactly one of frames and features")
    sample: dict[str, Any] = {"__key__": key, schema.ACTIONS_KEY: _npy_bytes(np.asarray(actions, dtype=np.int8))}
    if frames is not None:
        if compress_frames:
            sample[schema.FRAMES_COMPRESSED_KEY] = encode_frames(frames)
        else:
            sample[schema.FRAMES_KEY] = _npy_bytes(np.asarray(frames, dtype=np.uint8))
    else:
        sample[schema.FEATURES_KEY] = _npy_bytes(np.asarray(features, dtype=np.float16))
    sample[schema.META_KEY] = json.dumps(meta, sort_keys=True, separators=(",", ":")).encode("utf-8")
    return sample


def write_shard(path: str | os.PathLike[str], samples: Iterable[dict[str, Any]]) -> int:
    """Write encoded samples to ``path`` atomically (temporary name, then rename). Returns the count."""
    from embodied_aux.atomic import atomic_path

    count = 0
    with atomic_path(path, what="shard", mkdir=False) as tmp, open(tmp, "wb") as stream:
        import webdataset as wds  # here, not at import: 'make-data --help' needs none of it

        writer = wds.TarWriter(stream, encoder=False, mtime=0.0, user="", group="", mode=0o444)
        try:
            for sample in samples:
                writer.write(sample)
                count += 1
        finally:  # also when a sample fails: closed before its file, not by the garbage collector
            writer.close()
    return count


def _load_npy(data: bytes, where: str, field: str) -> np.ndarray:
    try:
        return np.load(io.BytesIO(data), allow_pickle=False)
    except Exception as exc:
        raise DataError(f"{where}: {field} is not a valid .npy array ({exc})") from None


def _view_npy(data: bytes, where: str, field: str) -> np.ndarray:
    """A read-only array over the bytes of a ``.npy`` member, without copying them.

    ``np.load`` copies the payload out of the bytes WebDataset already holds; for float16
    features that copy was a third of decoding. The header is parsed with numpy's own reader and
    an object dtype is refused, so this never unpickles either.
    """
    buf = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(buf)
        read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, fortran_order, dtype = read_header(buf)
        if dtype.hasobject:
            raise ValueError("object arrays are not allowed")
        if fortran_order:  # not what our writer makes; let numpy handle the layout
            return _load_npy(data, where, field)
        count = int(np.prod(shape, dtype=np.int64))
        return np.frombuffer(data, dtype=dtype, count=count, offset=buf.tell()).reshape(shape)
    except Exception as exc:
        raise DataError(f"{where}: {field} is not a valid .npy array ({exc})") from None


def _all_finite_f16(a: np.ndarray) -> bool:
    """All finite, for float16: no value has its exponent bits all set (inf, nan). A bit test on the
    uint16 view is ~5x faster than ``np.isfinite`` on float16, which converts as it goes."""
    return bool(a.size == 0 or (a.view(np.uint16) & 0x7FFF).max() < 0x7C00)


def decode_sample(sample: dict[str, Any]) -> dict[str, Any]:
    """Decode and validate one raw sample (as WebDataset yields it: ``__key__``, ``__url__``, bytes).

    Returns ``{"key", "actions" (int8 [T]), "frames" (uint8 [T,H,W,3]) or "features" (float16
    [T,C,7,7], a read-only view of the sample's bytes), "meta" (dict)}``.

    Raises:
        DataError: naming ``shard/key`` and the field that is wrong.
    """
    key = str(sample.get("__key__", "?"))
    url = str(sample.get("__url__", "?"))
    where = f"{url} sample {key!r}"
    unknown = [k for k in sample if not k.startswith("__") and k not in schema.SAMPLE_KEYS]
    if unknown:
        raise DataError(f"{where}: unexpected keys {sorted(unknown)} (allowed: {', '.join(schema.SAMPLE_KEYS)})")
    if schema.ACTIONS_KEY not in sample:
        raise DataError(f"{where}: missing {schema.ACTIONS_KEY}")
    if schema.META_KEY not in sample:
        raise DataError(f"{where}: missing {schema.META_KEY}")
    actions = _load_npy(sample[schema.ACTIONS_KEY], where, schema.ACTIONS_KEY)
    if actions.dtype != np.int8 or actions.ndim != 1 or len(actions) == 0:
        raise DataError(f"{where}: {schema.ACTIONS_KEY} must be non-empty int8 [T], got {actions.dtype} {list(actions.shape)}")
    if actions.min() < 0 or actions.max() >= schema.NUM_ACTIONS:
        raise DataError(f"{where}: {schema.ACTIONS_KEY} holds an out-of-range action {int(actions.max()) if actions.max() >= schema.NUM_ACTIONS else int(actions.min())} (expected 0..{schema.NUM_ACTIONS - 1})")
    try:
        meta = json.loads(sample[schema.META_KEY])
    except Exception as exc:
        raise DataError(f"{where}: {schema.META_KEY} is not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise DataError(f"{where}: {schema.META_KEY} must be a JSON object")
    out: dict[str, Any] = {"key": f"{url}/{key}", "actions": actions, "meta": meta}
    visual = [k for k in (schema.FRAMES_KEY, schema.FRAMES_COMPRESSED_KEY, schema.FEATURES_KEY) if k in sample]
    if len(visual) != 1:
        raise DataError(f"{where}: expected exactly one of frames.npy, frames.npz, features.npy, found {visual or 'none'}")
    field = visual[0]
    t = len(actions)
    if field == schema.FEATURES_KEY:
        feats = _view_npy(sample[field], where, field)  # read-only, zero-copy
        if feats.dtype != np.float16 or feats.ndim != 4 or feats.shape[2:] != (schema.FEATURE_GRID, schema.FEATURE_GRID):
            raise DataError(f"{where}: {field} must be float16 [T, C, 7, 7], got {feats.dtype} {list(feats.shape)}")
        if not _all_finite_f16(feats):
            raise DataError(f"{where}: {field} holds non-finite values")
        arr, name = feats, "features"
    else:
        if field == schema.FRAMES_KEY:
            frames = _load_npy(sample[field], where, field)
        else:
            try:
                frames = decode_frames(sample[field])
            except Exception as exc:
                raise DataError(f"{where}: {field} could not be decoded ({exc})") from None
        if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
            raise DataError(f"{where}: {field} must be uint8 [T, H, W, 3], got {frames.dtype} {list(frames.shape)}")
        arr, name = frames, "frames"
    if len(arr) != t:
        raise DataError(f"{where}: {field} has {len(arr)} steps but {schema.ACTIONS_KEY} has {t}")
    out[name] = arr
    return out


def iter_shard(path: str | os.PathLike[str]) -> Iterator[dict[str, Any]]:
    """Decoded, validated episodes of one shard, in order (no shuffling, no splitting)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: shard not found")
    # open the file ourselves: webdataset's url_opener leaves it to the garbage collector
    # (a ResourceWarning, an error under filterwarnings=error)
    with open(path, "rb") as stream:
        from webdataset.tariterators import group_by_keys, tar_file_expander

        files = tar_file_expander([{"url": str(path), "stream": stream}])
        for sample in group_by_keys(files):
            yield decode_sample(sample)


#: The keys of ``dataset.json`` this version reads (`embodied_aux.data.validate` checks their
#: values). Others, from a newer writer or a user's notes, are named in one warning and ignored.
DATASET_KEYS = frozenset({
    "format_version", "action_names", "object_types", "room_types", "tasks", "storage", "frame_shape", "feature_shape",
    "counts", "shards", "generator", "backbone", "source", "cache",
})
_WARNED: set[tuple[str, tuple[str, ...]]] = set()


def warn_unknown_keys(where: str | os.PathLike[str], keys: Iterable[str], known: Iterable[str], what: str = "key") -> None:
    """One warning line (once per process and file) naming the keys of ``where`` this version does
    not read: forward compatible (a newer writer's additions are ignored), yet never silent."""
    unknown = tuple(sorted(set(keys) - set(known)))
    if not unknown or (str(where), unknown) in _WARNED:
        return
    _WARNED.add((str(where), unknown))
    print(f"warning: {where}: ignoring unknown {what}{'s' if len(unknown) > 1 else ''} {', '.join(unknown)} "
          "(written by a newer embodied-aux?)", file=sys.stderr, flush=True)


def read_dataset_info(root: str | os.PathLike[str]) -> dict[str, Any]:
    """Load and check ``ROOT/dataset.json``: the one reader of it, for every command.

    Strict about what every reader needs (a JSON object, ``format_version``, ``action_names``;
    `embodied_aux.data.validate` checks the rest against the shards), tolerant of keys it does not
    know (`warn_unknown_keys`). A missing or malformed file is a one-line `UserError` naming it.
    """
    path = Path(root) / schema.DATASET_JSON
    if not path.is_file():
        raise UserError(f"{path}: not found (is {root} a dataset made by 'embodied-aux make-data' or 'embed'?)")
    try:
        info = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise UserError(f"{path}: not valid JSON ({exc})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: unreadable ({getattr(exc, 'strerror', None) or exc})") from None
    if not isinstance(info, dict):
        raise UserError(f"{path}: expected a JSON object {{\"format_version\": ..., \"shards\": ...}}, got a "
                        f"{type(info).__name__}; remake the dataset with 'embodied-aux make-data' or 'embed'")
    warn_unknown_keys(path, info, DATASET_KEYS)
    version = info.get("format_version")
    if version != schema.FORMAT_VERSION:
        raise UserError(f"{path}: format_version {version!r} is not supported (expected {schema.FORMAT_VERSION})")
    if tuple(info.get("action_names", ())) != schema.ACTION_NAMES:
        raise UserError(f"{path}: action_names {info.get('action_names')} differ from {list(schema.ACTION_NAMES)}")
    return info


def list_shards(root: str | os.PathLike[str], split: str) -> list[Path]:
    """Complete shards of ``split`` under ``root``, sorted (temporary files are never listed)."""
    if split not in schema.SPLITS:
        raise UserError(f"unknown split {split!r} (expected one of {', '.join(schema.SPLITS)})")
    return sorted(p for p in Path(root).glob(f"{split}-*.tar") if p.is_file())


def is_complete_shard(path: str | os.PathLike[str]) -> bool:
    """True if ``path`` is a readable tar archive (used when resuming generation)."""
    try:
        with tarfile.open(path) as tar:
            tar.getmembers()
        return True
    except (tarfile.TarError, OSError, EOFError):
        return False
