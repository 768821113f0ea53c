"""A small synthetic trajectory dataset in the on-disk format, for data and backbone tests.

Independent of the simulator so these tests run (fast) before and without it. Episodes have
random lengths, so length-sorting and frame caps have something to do.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from embodied_aux.data import schema
from embodied_aux.data.shards import encode_episode, write_shard

OBJECT_TYPES = ["apple", "bed", "chair"]


def synthetic_episode(rng: np.random.Generator, task: str, split: str, house: int, length: int,
                      frame_shape: Sequence[int] | None, feature_shape: Sequence[int] | None) -> dict[str, Any]:
    actions = rng.integers(0, 6, size=length).astype(np.int8)
    actions[-1] = schema.DONE
    meta = {
        "task": task, "house": f"{split}-{house}", "split": split,
        "goal_object": int(rng.integers(len(OBJECT_TYPES))) if task == "objectnav" else None,
        "return_start": int(length // 2) if task == "leave_and_return" else None,
        "poses": [[0.0, 0.0, 0] for _ in range(length)], "rooms": [0] * length,
    }
    out: dict[str, Any] = {"actions": actions, "meta": meta}
    if feature_shape is not None:
        out["features"] = rng.standard_normal((length, *feature_shape)).astype(np.float16)
    else:
        h, w, _ = frame_shape or (32, 32, 3)
        base = rng.integers(0, 256, size=(1, h, w, 3))
        out["frames"] = ((base + np.arange(length)[:, None, None, None] * 7) % 256).astype(np.uint8)
    return out


def write_dataset(root: str | Path, *, shards: dict[str, int] | None = None, episodes_per_shard: int = 6,
                  tasks: Sequence[str] = ("explore", "objectnav"), lengths: tuple[int, int] = (3, 20),
                  frame_shape: Sequence[int] = (32, 32, 3), feature_shape: Sequence[int] | None = None,
                  seed: int = 0, compress_frames: bool = True) -> Path:
    """Write ``root`` with ``shards[split]`` shards per split; tasks alternate episode by episode."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    shards = shards or {"train": 3, "val": 3, "test": 1}
    rng = np.random.default_rng(seed)
    counts: dict[str, dict[str, int]] = {}
    names: dict[str, list[str]] = {}
    for split, n_shards in shards.items():
        counts[split] = {t: 0 for t in tasks} | {"frames": 0}
        names[split] = []
        k = 0
        for s in range(n_shards):
            samples = []
            for _ in range(episodes_per_shard):
                task = tasks[k % len(tasks)]
                length = int(rng.integers(lengths[0], lengths[1] + 1))
                ep = synthetic_episode(rng, task, split, s, length, frame_shape, feature_shape)
                samples.append(encode_episode(f"ep_{k:06d}", ep["actions"], ep["meta"], frames=ep.get("frames"),
                                              features=ep.get("features"), compress_frames=compress_frames))
                counts[split][task] += 1
                counts[split]["frames"] += length
                k += 1
            name = schema.shard_name(split, s)
            write_shard(root / name, samples)
            names[split].append(name)
    info: dict[str, Any] = {
        "format_version": schema.FORMAT_VERSION, "action_names": list(schema.ACTION_NAMES),
        "object_types": OBJECT_TYPES, "tasks": list(tasks),
        "storage": "features" if feature_shape is not None else "frames",
        "counts": counts, "shards": names, "generator": {"name": "tests._synthetic", "seed": seed},
    }
    if feature_shape is not None:
        info["feature_shape"] = list(feature_shape)
        info["backbone"] = {"name": "synthetic", "args": {}}
    else:
        info["frame_shape"] = list(frame_shape)
    (root / schema.DATASET_JSON).write_text(json.dumps(info, indent=1))
    return root
