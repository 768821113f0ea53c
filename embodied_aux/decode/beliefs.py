"""Run the frozen agent once over the probe tasks' episodes and keep what it computed, step by step.

Nothing upstream of a belief is trained while decoding (compressor and GRU are frozen, the backbone
always is), so the beliefs of one forward pass *are* the beliefs: they are computed once per
episode, exactly as the agent computes them (`Agent.forward` without a goal, with the previous
actions when the agent embeds them), and every decoder reads the same cached arrays.

Per split and task, `EpisodeSet` holds the chosen episodes (spread over the split's houses: the
first episode of every house, then the second, ... up to the cap), their lengths, and one float32
row per step for each representation:

- ``belief``: the GRU output B_t of the agent (what the probe reads);
- ``memoryless``: the compressor output O_t flattened (1568), the current observation alone;
- ``untrained``: B_t of the same architecture with random weights (seeded), the same backbone
  (its features computed once per batch for both agents).

It reads shards through the data layer's one reader (`index_shards`, `read_episodes`,
`decode_sample`), without Lightning.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, Iterator, Sequence

import numpy as np

from embodied_aux.data.index import EpisodeRef, index_shards, read_episodes
from embodied_aux.data.shards import decode_sample, list_shards
from embodied_aux.errors import UserError
from embodied_aux.stats import house_of

__all__ = ["EpisodeSet", "REPRESENTATIONS", "agent_rows", "batch_inputs", "index_split", "iter_batches", "select_episodes", "split_refs"]

#: the representations a decoder reads (module docstring), in table order
REPRESENTATIONS: tuple[str, ...] = ("belief", "memoryless", "untrained")


@dataclass
class EpisodeSet:
    """The chosen episodes of one split and task, and each representation's rows (steps in episode order)."""

    keys: list[str]
    lengths: np.ndarray  # int64 [E]
    metas: list[dict[str, Any]] = field(default_factory=list)
    reps: dict[str, np.ndarray] = field(default_factory=dict)  # name -> float32 [N, D], N = lengths.sum()

    @property
    def steps(self) -> int:
        return int(self.lengths.sum())

    def episode_index(self) -> np.ndarray:
        """int [N]: the episode of each step row."""
        return np.repeat(np.arange(len(self.lengths)), self.lengths)


def index_split(data_root: str | os.PathLike[str], split: str) -> list[EpisodeRef]:
    """Every episode of ``split`` (all tasks), in the split's order (tar headers and small members only).

    Indexing reads every episode's ``actions.npy`` and ``meta.json``, whatever its task: a run
    indexes each split once and picks each task's episodes from it (`split_refs`' ``index``)."""
    shards = list_shards(data_root, split)
    if not shards:
        raise UserError(f"--data.root: {data_root} has no {split}-*.tar shards")
    return index_shards([str(s) for s in shards])


def split_refs(data_root: str | os.PathLike[str], split: str, task: str, index: Sequence[EpisodeRef] | None = None) -> list[EpisodeRef]:
    """Every ``task`` episode of ``split``, in the split's order: from ``index`` (`index_split` of
    that split) when given, else indexed here."""
    return [r for r in (index_split(data_root, split) if index is None else index) if r.task == task]


def select_episodes(refs: Sequence[EpisodeRef], limit: int | None) -> list[EpisodeRef]:
    """At most ``limit`` episodes spread over the houses: every house's first episode, then every
    house's second, ...; kept in the split's order. None: all of them.

    >>> refs = [EpisodeRef("s.tar", f"h{h:06d}-e{e:04d}-objectnav", 3, "objectnav", i) for i, (h, e) in
    ...         enumerate([(0, 0), (0, 1), (0, 2), (1, 0), (1, 1)])]
    >>> [r.key[:13] for r in select_episodes(refs, 3)]
    ['h000000-e0000', 'h000000-e0001', 'h000001-e0000']
    """
    if limit is None or limit >= len(refs):
        return list(refs)
    rank: dict[str, int] = {}
    keyed = []
    for r in refs:
        house = house_of(r.key)
        keyed.append((rank.get(house, 0), r.order, r))
        rank[house] = rank.get(house, 0) + 1
    chosen = sorted(keyed, key=lambda t: (t[0], t[1]))[:limit]
    return [r for _, _, r in sorted(chosen, key=lambda t: t[1])]


def iter_batches(refs: Sequence[EpisodeRef], max_frames: int) -> Iterator[Any]:
    """`TrajectoryBatch` es of ``refs`` in their order, each under ``max_frames`` real frames (one
    episode longer than that is a batch of its own)."""
    from embodied_aux.data.batch import TrajectoryBatch

    group: list[EpisodeRef] = []
    frames = 0

    def flush(items: list[EpisodeRef]) -> Any:
        episodes: list[dict[str, Any]] = []
        by_shard: dict[str, list[EpisodeRef]] = {}
        for r in items:
            by_shard.setdefault(r.shard, []).append(r)
        decoded = {}
        for shard, rs in by_shard.items():
            for ref, sample in zip(rs, read_episodes(rs)):
                decoded[(shard, ref.key)] = decode_sample(sample)
        episodes = [decoded[(r.shard, r.key)] for r in items]
        return TrajectoryBatch.collate(episodes)

    for r in refs:
        if group and frames + r.length > max_frames:
            yield flush(group)
            group, frames = [], 0
        group.append(r)
        frames += r.length
    if group:
        yield flush(group)


def batch_inputs(backbone: Any, batch: Any, device: str = "cpu") -> tuple[Any, Any]:
    """(the batch on ``device``, its backbone features V): computed once per batch and shared by every
    agent that reads it (the decoded one and the untrained control have the same frozen backbone)."""
    from embodied_aux.backbones import batch_features

    batch = batch.to(device)
    return batch, batch_features(backbone, batch)


def agent_rows(agent: Any, features: Any, batch: Any) -> tuple[np.ndarray, np.ndarray]:
    """(beliefs B [N, hidden], observations O [N, 1568]) of a batch's real steps, in ``x[mask]`` order:
    the agent's own forward pass on the batch's backbone features (`batch_inputs`), without a goal,
    in eval mode and without gradients."""
    import torch

    with torch.no_grad():
        out = agent(features, batch.lengths, batch.mask, None, actions=batch.actions)
    mask = out.mask
    return (out.beliefs[mask].float().cpu().numpy(), out.obs_flat[mask].float().cpu().numpy())
