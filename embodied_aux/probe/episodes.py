"""Light reading of episodes' actions and meta (no frames) for the count-based baselines.

Decoding frames only to count actions would dominate the baselines' run time, so this reads just
the ``actions.npy`` and ``meta.json`` members of each sample through the data layer's one shard
reader (`embodied_aux.data.index.read_raw_samples`), in shard and member order.
"""
from __future__ import annotations

import io
import json
import os
from typing import Iterator, NamedTuple, Sequence

import numpy as np

from embodied_aux.data import schema
from embodied_aux.data.index import read_raw_samples
from embodied_aux.data.shards import list_shards
from embodied_aux.errors import DataError, UserError


class EpisodeActions(NamedTuple):
    key: str
    actions: np.ndarray  # int64 [T]
    meta: dict


def iter_episode_actions(root: str | os.PathLike[str], split: str, tasks: Sequence[str] | None = None) -> Iterator[EpisodeActions]:
    """Every episode of ``split`` (optionally only ``tasks``), actions and meta only, in a fixed order."""
    shards = list_shards(root, split)
    if not shards:
        raise UserError(f"{root}: no {split}-*.tar shards")
    wanted = set(tasks) if tasks else None
    for shard in shards:
        for sample in read_raw_samples(shard, exts=(schema.ACTIONS_KEY, schema.META_KEY)):
            key = sample["__key__"]
            where = f"{shard} sample {key!r}"
            if schema.ACTIONS_KEY not in sample or schema.META_KEY not in sample:
                raise DataError(f"{where}: missing {schema.ACTIONS_KEY} or {schema.META_KEY}")
            try:
                meta = json.loads(sample[schema.META_KEY])
                actions = np.load(io.BytesIO(sample[schema.ACTIONS_KEY]), allow_pickle=False)
            except Exception as exc:
                raise DataError(f"{where}: undecodable actions/meta ({exc})") from None
            if actions.ndim != 1 or len(actions) == 0 or actions.min() < 0 or actions.max() >= schema.NUM_ACTIONS:
                raise DataError(f"{where}: {schema.ACTIONS_KEY} must be a non-empty [T] of action indices")
            if wanted is not None and meta.get("task") not in wanted:
                continue
            yield EpisodeActions(f"{shard}/{key}", actions.astype(np.int64), meta)
