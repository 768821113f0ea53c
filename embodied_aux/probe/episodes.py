"""Light reading of episodes' actions and meta (no frames) for the count-based baselines.

Decoding frames only to count actions would dominate the baselines' run time, so this reads just
the ``actions.npy`` and ``meta.json`` members of each shard (``np.load(allow_pickle=False)`` and
JSON, as :mod:`embodied_aux.data.shards` does), in shard and member order.
"""
from __future__ import annotations

import io
import json
import os
import tarfile
from typing import Iterator, NamedTuple, Sequence

import numpy as np

from embodied_aux.data import schema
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
        pending: dict[str, dict[str, bytes]] = {}
        order: list[str] = []
        with tarfile.open(shard) as tar:
            for member in tar:
                if not member.isfile():
                    continue
                base = os.path.basename(member.name)
                key, _, ext = base.partition(".")
                if ext not in (schema.ACTIONS_KEY, schema.META_KEY):
                    continue
                f = tar.extractfile(member)
                if f is None:
                    continue
                if key not in pending:
                    pending[key] = {}
                    order.append(key)
                pending[key][ext] = f.read()
        for key in order:
            parts = pending[key]
            where = f"{shard} sample {key!r}"
            if schema.ACTIONS_KEY not in parts or schema.META_KEY not in parts:
                raise DataError(f"{where}: missing {schema.ACTIONS_KEY} or {schema.META_KEY}")
            try:
                meta = json.loads(parts[schema.META_KEY])
                actions = np.load(io.BytesIO(parts[schema.ACTIONS_KEY]), allow_pickle=False)
            except Exception as exc:
                raise DataError(f"{where}: undecodable actions/meta ({exc})") from None
            if actions.ndim != 1 or len(actions) == 0 or actions.min() < 0 or actions.max() >= schema.NUM_ACTIONS:
                raise DataError(f"{where}: {schema.ACTIONS_KEY} must be a non-empty [T] of action indices")
            if wanted is not None and meta.get("task") not in wanted:
                continue
            yield EpisodeActions(f"{shard}/{key}", actions.astype(np.int64), meta)
