"""The feature cache: a frame dataset embedded once per frozen backbone, reused by every run and probe.

A frozen backbone gives the same features for a frame every time, yet training on frames pays
for it on every step of every epoch of every run. `ensure_feature_cache` runs it once
(`embed_dataset`, with a progress bar) and keeps the float16 feature dataset next to the data:

    DATA_ROOT/features/BACKBONE-KEY/      (or $EMBODIED_AUX_FEATURE_CACHE/BACKBONE-KEY/)

``KEY`` hashes what the features depend on: the backbone's name, its arguments with defaults
filled in (`normalize_backbone_args`: ``{}`` and ``{channels: 128, seed: 0}`` are one cache), the
dataset's fingerprint (`dataset_fingerprint`) and :data:`FEATURE_CACHE_VERSION`. A changed
dataset or argument is a new key, so a stale cache is never read; old ones stay until deleted.

Atomic: the cache is built in ``.BACKBONE-KEY.partial`` and renamed into place only when complete
(``dataset.json`` written, stray temporaries gone), so a killed run leaves nothing that looks
finished; the next call resumes the partial folder (complete shards are kept). A lock file makes
concurrent callers wait for one builder instead of embedding twice.

`resolve_data_root` is the one call the demo, the study and the probe make: the folder to read
for a backbone choice (the data itself, or the cache of its backbone's features).
"""
from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import shutil
import sys
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

from embodied_aux.backbones import FRAME_BACKBONES, feature_source, normalize_backbone_args
from embodied_aux.data import schema
from embodied_aux.atomic import sweep_temporaries
from embodied_aux.data.shards import read_dataset_info
from embodied_aux.errors import UserError
from embodied_aux.progress import shown_path

__all__ = ["CACHE_DIR", "CACHE_ENV", "FEATURE_CACHE_VERSION", "dataset_fingerprint", "ensure_feature_cache",
           "feature_cache_path", "is_finished_cache", "resolve_data_root"]

#: bump when what a cache holds changes for the same key (a backbone's arithmetic, the feature format)
FEATURE_CACHE_VERSION = 1
#: folder under the dataset root that holds its caches
CACHE_DIR = "features"
#: environment variable naming another folder for caches (faster or larger storage than the data's)
CACHE_ENV = "EMBODIED_AUX_FEATURE_CACHE"


def dataset_fingerprint(data_root: str | os.PathLike[str]) -> str:
    """Hash of a dataset's ``dataset.json`` and of its shards' names and sizes.

    Cheap (no shard is read) and unchanged when the dataset is copied elsewhere. The generator is
    deterministic, so a regenerated dataset with the same settings is the same dataset; a
    different one changes ``dataset.json`` (settings, counts) and, in practice, shard sizes. A shard
    edited by hand to the same size is not noticed: delete the cache after such surgery.
    """
    root = Path(data_root)
    info_path = root / schema.DATASET_JSON
    read_dataset_info(root)  # a missing or unsupported dataset is a one-line error here
    h = hashlib.sha256(info_path.read_bytes())
    for shard in sorted(root.glob("*.tar")):
        h.update(f"\0{shard.name}\0{shard.stat().st_size}".encode())
    return h.hexdigest()


def _cache_key(name: str, args: Mapping[str, Any], fingerprint: str) -> str:
    blob = json.dumps({"version": FEATURE_CACHE_VERSION, "backbone": name, "args": dict(args), "dataset": fingerprint},
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _cache_root(data_root: Path, cache_root: str | os.PathLike[str] | None) -> Path:
    if cache_root is not None:
        return Path(cache_root)
    env = os.environ.get(CACHE_ENV)
    return Path(env) if env else data_root / CACHE_DIR


def feature_cache_path(data_root: str | os.PathLike[str], backbone: str = "random_conv",
                       backbone_args: Mapping[str, Any] | None = None,
                       cache_root: str | os.PathLike[str] | None = None) -> Path:
    """Where the features of ``backbone`` (with ``backbone_args``) for ``data_root`` live (built or not)."""
    if backbone not in FRAME_BACKBONES:
        raise UserError(f"feature cache: {backbone!r} is not a frame backbone (expected one of {', '.join(FRAME_BACKBONES)})")
    args = normalize_backbone_args(backbone, backbone_args)
    key = _cache_key(backbone, args, dataset_fingerprint(data_root))
    return _cache_root(Path(data_root), cache_root) / f"{backbone}-{key}"


def is_finished_cache(path: str | os.PathLike[str]) -> bool:
    """True when ``path`` is a complete cache: its ``dataset.json`` records the key its name ends with."""
    path = Path(path)
    if not (path / schema.DATASET_JSON).is_file():
        return False
    try:
        info = read_dataset_info(path)
    except UserError:
        return False  # not ours to trust: rebuilt
    cache = info.get("cache")
    return isinstance(cache, dict) and cache.get("key") == path.name.rsplit("-", 1)[-1]


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """An exclusive lock on ``path`` (released when the process dies, so a kill never leaves it held)."""
    with open(path, "a+b") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _log(msg: str) -> None:
    print(f"feature cache: {msg}", file=sys.stderr, flush=True)


def ensure_feature_cache(data_root: str | os.PathLike[str], backbone: str = "random_conv",
                         backbone_args: Mapping[str, Any] | None = None, *, batch_size: int = 256, device: str = "auto",
                         progress: bool = True, cache_root: str | os.PathLike[str] | None = None,
                         log: Callable[[str], None] | None = _log) -> Path:
    """The folder of ``data_root``'s features under ``backbone``: reused if finished, else embedded now.

    Args:
        data_root: a frame dataset (``dataset.json`` with ``storage: frames``).
        backbone: a frame backbone (``random_conv``, ``clip_rn50``).
        backbone_args: its arguments (defaults filled in for the key).
        batch_size, device: of the embedding pass (`embed_dataset`); not part of the key.
        progress: show a progress bar while embedding.
        cache_root: folder holding caches; default ``$EMBODIED_AUX_FEATURE_CACHE`` or ``DATA_ROOT/features``.
        log: one line when a cache is built or reused (None: silent).

    Raises:
        UserError: not a frame dataset, not a frame backbone, bad arguments, or an unwritable cache folder.
    """
    from embodied_aux.backbones.embed import embed_dataset

    root = Path(data_root)
    info = read_dataset_info(root)
    if info.get("storage", "frames") != "frames":
        raise UserError(f"{root}: already a feature dataset (storage={info.get('storage')!r}); nothing to cache")
    args = normalize_backbone_args(backbone, backbone_args)
    path = feature_cache_path(root, backbone, args, cache_root)
    if is_finished_cache(path):
        if log:
            log(f"reusing {shown_path(path)}")
        return path
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"feature cache: cannot create {path.parent} ({exc.strerror or exc}); set {CACHE_ENV} to a "
                        "writable folder or pass --embed=false") from None
    partial = path.with_name(f".{path.name}.partial")
    with _locked(path.with_name(f".{path.name}.lock")):
        if is_finished_cache(path):  # another process built it while this one waited
            if log:
                log(f"reusing {shown_path(path)} (built by another process)")
            return path
        if path.exists():  # not finished but under a final name: not ours to trust
            shutil.rmtree(path)
        if log:
            log(f"embedding {shown_path(root)} with {backbone} {json.dumps(args, sort_keys=True)} into {shown_path(path)} (once; reused by every run)")
        key = path.name.rsplit("-", 1)[-1]
        embed_dataset(root, partial, backbone, args, batch_size=batch_size, device=device, progress=progress,
                      extra_info={"cache": {"key": key, "version": FEATURE_CACHE_VERSION,
                                            "dataset_fingerprint": dataset_fingerprint(root)}})
        sweep_temporaries(partial)  # a killed earlier attempt's half-written shard
        os.replace(partial, path)
    return path


def resolve_data_root(data_root: str | os.PathLike[str], backbone: str | None = None,
                      backbone_args: Mapping[str, Any] | None = None, embed: bool | None = True, *,
                      progress: bool = True, log: Callable[[str], None] | None = _log) -> Path:
    """The dataset folder to read for a backbone choice: ``data_root`` or its cached features.

    - A feature dataset is read as it is (`resolve_backbone` checks it against the backbone).
    - A frame dataset with a frame backbone (None: ``random_conv``): its cache when ``embed`` is
      True (built if missing), the frames when ``embed`` is None or False.
    - A frame dataset with ``precomputed`` (a checkpoint trained on features) needs the features
      of the backbone its ``source`` names: the cache, built if missing, unless ``embed`` is False.

    So ``embed=True`` is "train from features" (the demo's and the study's default) and
    ``embed=None`` is "read what the module was trained on" (the probe's default).
    """
    root = Path(data_root)
    info = read_dataset_info(root)
    if info.get("storage", "frames") != "frames":
        return root
    name = backbone or "random_conv"
    source = feature_source(name, backbone_args)
    needs_features = name == "precomputed"
    if needs_features and source is None:
        raise UserError(f"{root} holds frames, but the backbone is 'precomputed' without a recorded source backbone; "
                        "pass a feature dataset made by 'embodied-aux embed'")
    if embed is False or (embed is None and not needs_features):
        if needs_features:
            raise UserError(f"{root} holds frames, but the checkpoint was trained on precomputed features of "
                            f"{source['name']} {json.dumps(source['args'], sort_keys=True)}; drop --embed=false to use "
                            "(or build) their cache, or pass a feature dataset")
        return root
    return ensure_feature_cache(root, source["name"], source["args"], progress=progress, log=log)
