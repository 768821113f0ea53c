"""The episode cache: what a decoding run reads that does not depend on the checkpoint, kept once per study.

Which episodes a run decodes (`select_episodes` over the split's index), where their members lie in
the shards (`EpisodeRef`), their keys and lengths, and every target of every step (`targets`) are
the same for every checkpoint decoded on the same data with the same episode caps, tasks and
targets. A study decodes some sixty checkpoints: indexing the splits (every episode's
``actions.npy`` and ``meta.json``, whatever its task), validating the dataset and rebuilding the
houses for the targets would be repeated by every job. With an episode cache folder
(``--episode_cache``; a study gives its jobs one), the first run writes ``episodes-KEY.npz`` and
every later run reads it instead; only the features of the chosen episodes are read from the shards
again (at their indexed offsets), for the checkpoint's forward pass.

The key (`fingerprint`) covers the folder read (resolved), the dataset's stamp (``dataset.json``'s
bytes, every shard's name, size and modification time: `data_stamp`), the tasks, the per-split
episode caps, each task's targets, and `EPISODE_CACHE_VERSION`. The file holds the fingerprint it
was made for and is used only when it matches exactly: a cache of other data, other settings, an
edited shard or an older version is rebuilt (and rewritten), never read; an unreadable one too.
Written to a temporary name and renamed, so concurrent jobs at worst both write the same file.

A dataset is validated (`embodied_aux.data.validate.validate_dataset`: every shard's members read
through) by the run that builds the cache; a run that finds the cache of the same stamp skips that
scan, as `validate_dataset` itself does within a process for an unchanged stamp.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from embodied_aux.atomic import atomic_path
from embodied_aux.data import schema
from embodied_aux.data.index import EpisodeRef

__all__ = ["EPISODE_CACHE_VERSION", "CachedEpisodes", "cache_path", "data_stamp", "fingerprint", "load_episodes", "save_episodes"]

#: bump when what the cache holds changes for the same key (a target's definition, the episode choice)
EPISODE_CACHE_VERSION = 1


@dataclass
class CachedEpisodes:
    """One split of one task: the chosen episodes and their targets, concatenated over steps."""

    refs: list[EpisodeRef]
    keys: list[str]
    values: dict[str, np.ndarray]
    valid: dict[str, np.ndarray]


def data_stamp(root: str | os.PathLike[str]) -> dict[str, Any]:
    """``dataset.json``'s hash and every shard's (name, size, mtime in ns): changes whenever the data does."""
    root = Path(root)
    shards = []
    for p in sorted(root.glob("*.tar")):
        st = p.stat()
        shards.append([p.name, int(st.st_size), int(st.st_mtime_ns)])
    return {"dataset_json": hashlib.sha256((root / schema.DATASET_JSON).read_bytes()).hexdigest(), "shards": shards}


def fingerprint(root: str | os.PathLike[str], tasks: Sequence[str], limits: dict[str, int | None],
                targets: dict[str, Sequence[str]]) -> dict[str, Any]:
    """What the cached episodes and targets depend on (module docstring)."""
    return {"version": EPISODE_CACHE_VERSION, "root": str(Path(root).resolve()), "stamp": data_stamp(root), "tasks": list(tasks),
            "limits": dict(limits), "targets": {t: list(targets[t]) for t in tasks}}


def cache_path(folder: str | os.PathLike[str], fp: dict[str, Any]) -> Path:
    key = hashlib.sha256(json.dumps(fp, sort_keys=True).encode()).hexdigest()[:16]
    return Path(folder) / f"episodes-{key}.npz"


def _ref_row(r: EpisodeRef) -> list[Any]:
    return [r.shard, r.key, r.length, r.task, r.order, [list(m) for m in r.members], list(r.stamp)]


def _ref_of(row: list[Any]) -> EpisodeRef:
    shard, key, length, task, order, members, stamp = row
    return EpisodeRef(str(shard), str(key), int(length), str(task), int(order), tuple((str(e), int(o), int(s)) for e, o, s in members),
                      (int(stamp[0]), int(stamp[1])))


def save_episodes(path: Path, fp: dict[str, Any], data: dict[str, dict[str, CachedEpisodes]]) -> Path:
    """Write the cache atomically (a temporary name, then renamed)."""
    arrays: dict[str, np.ndarray] = {"fingerprint": np.asarray(json.dumps(fp, sort_keys=True))}
    for task, splits in data.items():
        for split, e in splits.items():
            p = f"{task}.{split}"
            arrays[f"{p}.refs"] = np.asarray(json.dumps([_ref_row(r) for r in e.refs]))
            arrays[f"{p}.keys"] = np.asarray(e.keys, dtype=np.str_)
            for name in e.values:
                arrays[f"{p}.y.{name}"] = e.values[name]
                arrays[f"{p}.v.{name}"] = e.valid[name]
    with atomic_path(path, ".npz", what="episode cache") as tmp:
        np.savez(tmp, **arrays)
    return path


def load_episodes(path: Path, fp: dict[str, Any], splits: Sequence[str]) -> dict[str, dict[str, CachedEpisodes]] | None:
    """The cached episodes when ``path`` holds exactly ``fp``'s (every task, split and target), else None."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if json.loads(str(z["fingerprint"])) != json.loads(json.dumps(fp, sort_keys=True)):
                return None
            out: dict[str, dict[str, CachedEpisodes]] = {}
            for task in fp["tasks"]:
                for split in splits:
                    p = f"{task}.{split}"
                    refs = [_ref_of(row) for row in json.loads(str(z[f"{p}.refs"]))]
                    keys = [str(k) for k in z[f"{p}.keys"]]
                    steps = sum(r.length for r in refs)
                    values, valid = {}, {}
                    for name in fp["targets"][task]:
                        values[name], valid[name] = z[f"{p}.y.{name}"], z[f"{p}.v.{name}"]
                        if len(values[name]) != steps or len(valid[name]) != steps:
                            return None
                    if len(keys) != len(refs):
                        return None
                    out.setdefault(task, {})[split] = CachedEpisodes(refs, keys, values, valid)
            return out
    except (OSError, ValueError, KeyError, TypeError):
        return None
