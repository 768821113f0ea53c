"""Episode index and batch plans: which episode goes into which batch, decided before loading.

The index lists every episode of a split (shard, key, length, task, and where each of its tar
members lies) by reading only the tar headers and the two small members ``actions.npy`` and
``meta.json`` of each sample (tar members are seeked past, frames are never read). The loaders
then read an episode's members straight from those offsets (`read_episodes`): no tar header is
parsed twice, and other episodes' bytes are never read. From the index:

* `pack` forms batches of whole episodes under a cap on real frames (an episode longer than the
  cap gets a batch to itself);
* `plan_batches` sorts episodes by length inside consecutive windows before packing, so padding
  stays small while memory stays bounded by one window;
* `distribute` deals a plan to ``world_size`` ranks so that every rank gets the same number of
  batches and every episode is used exactly once (see its docstring for the one exception).
"""
from __future__ import annotations

import io
import json
import os
import re
import tarfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Sequence

import numpy as np

from embodied_aux.data import schema
from embodied_aux.data.memo import folder_stamp, recall_all, remember_all
from embodied_aux.errors import DataError

# WebDataset's key/extension split: the key is everything up to the first dot of the basename.
_KEY_RE = re.compile(r"^((?:.*/|)[^./]+)[.]([^/]*)$")


@dataclass(frozen=True)
class EpisodeRef:
    """Where one episode lives and what the loader needs to plan with it."""

    shard: str
    key: str
    length: int
    task: str
    order: int  # position in the split's deterministic order (sorted shards, then tar order)
    #: (extension, offset of the data in the shard, size) of each member; empty when not indexed
    members: tuple[tuple[str, int, int], ...] = ()
    #: (size, mtime_ns) of the shard when it was indexed, to refuse reading a changed shard
    stamp: tuple[int, int] = (0, 0)


def split_member_name(name: str) -> tuple[str, str] | None:
    """``'ep_000.actions.npy'`` -> ``('ep_000', 'actions.npy')``; None for names without an extension.

    >>> split_member_name("a/ep_3.meta.json")
    ('a/ep_3', 'meta.json')
    """
    m = _KEY_RE.match(name)
    return (m.group(1), m.group(2)) if m else None


def read_raw_samples(shard: str | os.PathLike[str], keys: set[str] | None = None,
                     exts: Iterable[str] | None = None, locate: bool = False) -> Iterator[dict[str, Any]]:
    """Raw samples (``__key__``, ``__url__``, extension -> bytes) of one shard, as WebDataset yields them.

    The reader that walks a shard's tar headers: the episode index, the probe's episode lists,
    the baselines and the embedding pass read through it (the loaders read indexed episodes at
    their offsets with `read_episodes` instead). With ``keys``, only those samples are read; with ``exts``, only those members of each sample
    (the others, such as frames, are seeked past), which is how the index and the baselines read
    just ``actions.npy`` and ``meta.json``. With ``locate``, each sample also lists every member's
    (extension, data offset, size) under ``__members__``, read or not.
    """
    url = str(shard)
    wanted = None if exts is None else set(exts)
    current: dict[str, Any] | None = None
    try:
        with tarfile.open(url) as tar:
            for member in tar:
                if not member.isfile():
                    continue
                parts = split_member_name(member.name)
                if parts is None:
                    continue
                key, ext = parts
                if keys is not None and key not in keys:
                    continue
                if current is not None and current["__key__"] != key:
                    yield current
                    current = None
                if current is None:
                    current = {"__key__": key, "__url__": url}
                    if locate:
                        current["__members__"] = []
                if locate:
                    current["__members__"].append((ext, member.offset_data, member.size))
                if wanted is None or ext in wanted:
                    f = tar.extractfile(member)
                    current[ext] = f.read() if f is not None else b""
    except (tarfile.TarError, OSError, EOFError) as exc:
        raise DataError(f"{url}: not a readable shard ({exc})") from None
    if current is not None:
        yield current


def _stamp(stat: os.stat_result) -> tuple[int, int]:
    return int(stat.st_size), int(stat.st_mtime_ns)


def read_episodes(refs: Sequence[EpisodeRef]) -> Iterator[dict[str, Any]]:
    """Raw samples of ``refs`` (all in one shard), in the order given, read at their indexed offsets.

    Only these episodes' bytes are read, with one seek and one read per member and no tar header
    parsed. A shard that changed since it was indexed is a `DataError` naming it.
    """
    if not refs:
        return
    url = refs[0].shard
    try:
        with open(url, "rb") as f:
            if refs[0].stamp != _stamp(os.fstat(f.fileno())):
                raise DataError(f"{url}: changed after its episodes were indexed (rebuild the data module)")
            for r in refs:
                if r.shard != url or not r.members:
                    raise ValueError(f"read_episodes needs indexed refs of one shard, got {r.shard}/{r.key}")
                sample: dict[str, Any] = {"__key__": r.key, "__url__": url}
                for ext, offset, size in r.members:
                    f.seek(offset)
                    sample[ext] = f.read(size)
                    if len(sample[ext]) != size:
                        raise DataError(f"{url} sample {r.key!r}: {ext} is cut short (the shard changed after indexing?)")
                yield sample
    except OSError as exc:
        raise DataError(f"{url}: not a readable shard ({exc})") from None


def _episode_ref(sample: dict[str, Any], order: int, stamp: tuple[int, int] = (0, 0)) -> EpisodeRef:
    where = f"{sample['__url__']} sample {sample['__key__']!r}"
    if schema.ACTIONS_KEY not in sample or schema.META_KEY not in sample:
        raise DataError(f"{where}: missing {schema.ACTIONS_KEY if schema.ACTIONS_KEY not in sample else schema.META_KEY}")
    try:
        actions = np.load(io.BytesIO(sample[schema.ACTIONS_KEY]), allow_pickle=False)
    except Exception as exc:
        raise DataError(f"{where}: {schema.ACTIONS_KEY} is not a valid .npy array ({exc})") from None
    if actions.ndim != 1 or len(actions) == 0:
        raise DataError(f"{where}: {schema.ACTIONS_KEY} must be non-empty [T], got {list(actions.shape)}")
    try:
        meta = json.loads(sample[schema.META_KEY])
        task = str(meta["task"])
    except Exception as exc:
        raise DataError(f"{where}: {schema.META_KEY} has no readable 'task' ({type(exc).__name__}: {exc})") from None
    return EpisodeRef(shard=str(sample["__url__"]), key=str(sample["__key__"]), length=int(len(actions)), task=task, order=order,
                      members=tuple(sample.get("__members__", ())), stamp=stamp)


#: the `embodied_aux.data.memo` record of each shard's index (bump the version when `EpisodeRef` changes)
INDEX_MEMO = "index-v1"


def index_shards(shards: Sequence[str | os.PathLike[str]]) -> list[EpisodeRef]:
    """Every episode of ``shards`` in order, reading only ``actions.npy`` and ``meta.json``.

    Each shard's part of the index is recorded in its folder (`embodied_aux.data.memo`) and read
    back while no file of the folder changed: every study job indexes the splits it reads, and
    walking the shards' tar headers cost a 30K-frame probe job about a seventh of its CPU time.
    """
    refs: list[EpisodeRef] = []
    recorded: dict[Path, dict[str, Any]] = {}
    new: dict[Path, dict[str, Any]] = {}
    before: dict[Path, Any] = {}
    for shard in shards:
        try:
            stamp = _stamp(os.stat(shard))
        except OSError as exc:
            raise DataError(f"{shard}: not a readable shard ({exc})") from None
        folder, name = Path(shard).parent, Path(shard).name
        if folder not in recorded:
            before[folder] = folder_stamp(folder)
            recorded[folder] = recall_all(folder, INDEX_MEMO)
        rows = recorded[folder].get(name)
        if isinstance(rows, list):
            for key, length, task, members in rows:
                refs.append(EpisodeRef(shard=str(shard), key=key, length=int(length), task=task, order=len(refs),
                                       members=tuple((str(e), int(o), int(n)) for e, o, n in members), stamp=stamp))
            continue
        mine = []
        for sample in read_raw_samples(shard, exts=(schema.ACTIONS_KEY, schema.META_KEY), locate=True):
            ref = _episode_ref(sample, len(refs), stamp)
            refs.append(ref)
            mine.append([ref.key, ref.length, ref.task, [list(m) for m in ref.members]])
        new.setdefault(folder, {})[name] = mine
    for folder, facts in new.items():
        remember_all(folder, INDEX_MEMO, facts, since=before[folder])
    return refs


def pack(lengths: Sequence[int], max_frames: int) -> list[list[int]]:
    """Greedy packing of consecutive items under ``max_frames`` real frames per batch (indices).

    An item longer than the cap gets a batch of its own.

    >>> pack([3, 4, 5, 9, 2], max_frames=8)
    [[0, 1], [2], [3], [4]]
    """
    batches: list[list[int]] = []
    cur: list[int] = []
    total = 0
    for i, n in enumerate(lengths):
        if cur and total + n > max_frames:
            batches.append(cur)
            cur, total = [], 0
        cur.append(i)
        total += n
    if cur:
        batches.append(cur)
    return batches


def plan_batches(refs: Sequence[EpisodeRef], max_frames: int, window: int) -> list[list[EpisodeRef]]:
    """Deterministic batches: consecutive windows of ``window`` episodes, sorted by length, packed.

    >>> refs = [EpisodeRef("s", str(i), n, "explore", i) for i, n in enumerate([5, 1, 4, 2, 3])]
    >>> [[r.length for r in b] for b in plan_batches(refs, max_frames=6, window=5)]
    [[1, 2, 3], [4], [5]]
    """
    out: list[list[EpisodeRef]] = []
    window = max(1, window)
    for start in range(0, len(refs), window):
        chunk = sorted(refs[start:start + window], key=lambda r: (r.length, r.order))
        out.extend([chunk[i] for i in b] for b in pack([r.length for r in chunk], max_frames))
    return out


def distribute(batches: Sequence[Sequence[EpisodeRef]], world_size: int) -> list[list[list[EpisodeRef]]]:
    """Deal batches to ranks (batch j -> rank j % world_size) with equal counts per rank.

    When the count is not a multiple of ``world_size``, the batches with the most episodes are
    split in two until it is, so every episode is still used exactly once. Only when there are
    too few episodes to split (fewer episodes than ranks) are batches repeated, and those
    episodes are then counted twice in that epoch's validation metrics.

    >>> refs = [EpisodeRef("s", str(i), 1, "explore", i) for i in range(3)]
    >>> [[len(b) for b in rank] for rank in distribute([refs], 2)]
    [[1], [2]]
    """
    plan = [list(b) for b in batches]
    if world_size <= 1:
        return [plan]
    while len(plan) % world_size:
        j = max(range(len(plan)), key=lambda i: (len(plan[i]), -i)) if plan else -1
        if j < 0 or len(plan[j]) < 2:
            break
        b = plan[j]
        plan[j:j + 1] = [b[: len(b) // 2], b[len(b) // 2:]]
    if not plan:
        return [[] for _ in range(world_size)]
    i = 0
    while len(plan) % world_size:  # fewer episodes than ranks: repeat (documented above)
        plan.append(list(plan[i % len(plan)]))
        i += 1
    return [plan[r::world_size] for r in range(world_size)]


def shards_with(refs: Iterable[EpisodeRef]) -> list[str]:
    """Shards holding at least one of ``refs``, in sorted order."""
    return sorted({r.shard for r in refs}, key=lambda s: Path(s).name)
