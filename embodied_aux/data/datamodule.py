"""`TrajectoryDataModule`: streams whole episodes from trajectory shards in length-sorted batches.

How loading works (details and the DDP trade-offs are in ``docs/data.md``):

1. **Index.** ``setup`` reads each split's episode index (shard, key, length, task) from the tar
   headers and the small ``actions.npy``/``meta.json`` members, never the frames. It validates the
   chosen tasks and drives the two plans below.
2. **Train** is an endless, seeded stream per (rank, worker). Each pass over the data shuffles the
   train shards with a seed shared by all ranks and deals them out, so each shard is read by one
   (rank, worker) slot per pass (with fewer shards than slots, slots share shards). Only the
   chosen tasks' episodes are read, at the offsets the index recorded (shards hold every task;
   the others are never read), then decoded and validated by `decode_sample`. Episodes collect
   in a buffer of ``shuffle_buffer``; a full buffer is sorted by length, packed into batches
   under ``max_frames_per_batch`` real frames, and the batches are yielded in random order. The
   loader cuts the stream at ``batches_per_epoch``, which makes **every rank run the same number
   of batches**, whatever the shard count.
3. **Val/test** follow a fixed plan: the split's episodes in order, sorted by length within
   windows, packed, then dealt to ranks with equal counts per rank (`distribute`). Each episode
   is validated exactly once per epoch, and an odd number of shards cannot hang DDP.

The seed, the epoch number, the rank and the worker id determine everything, so a run repeats.
"""
from __future__ import annotations

import itertools
import logging
import math
import os
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

import lightning.pytorch as pl
import numpy as np
import torch
from torch.utils.data import DataLoader, IterableDataset, get_worker_info

from embodied_aux.cpus import usable_cpus
from embodied_aux.data.batch import TrajectoryBatch
from embodied_aux.data.index import EpisodeRef, distribute, index_shards, pack, plan_batches, read_episodes, shards_with
from embodied_aux.data.shards import decode_sample, list_shards
from embodied_aux.errors import UserError

log = logging.getLogger(__name__)

__all__ = ["TrajectoryDataModule", "rank_info"]


def rank_info() -> tuple[int, int]:
    """(rank, world_size) from ``torch.distributed`` when initialised, else ``RANK``/``WORLD_SIZE``."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))


def bucket_batches(episodes: Iterable[dict[str, Any]], max_frames: int, buffer_size: int,
                   rng: np.random.Generator) -> Iterator[list[dict[str, Any]]]:
    """Batches of whole episodes from a stream: buffer, sort by length, pack, yield in random order.

    The last (longest, usually under-full) batch of each buffer is carried into the next one so
    batches stay close to the cap; at the end of a finite stream everything is flushed.

    >>> eps = [{"actions": np.zeros(n)} for n in [3, 1, 2, 2, 3, 1]]
    >>> out = list(bucket_batches(eps, max_frames=4, buffer_size=6, rng=np.random.default_rng(0)))
    >>> sorted(sorted(len(e["actions"]) for e in b) for b in out)
    [[1, 1, 2], [2], [3], [3]]
    """
    buf: list[dict[str, Any]] = []

    def packed(items: list[dict[str, Any]]) -> list[list[dict[str, Any]]]:
        keys = rng.random(len(items))  # random tie-breaks: equal lengths do not always pair the same way
        order = sorted(range(len(items)), key=lambda i: (len(items[i]["actions"]), keys[i]))
        items = [items[i] for i in order]
        return [[items[i] for i in b] for b in pack([len(e["actions"]) for e in items], max_frames)]

    for ep in episodes:
        buf.append(ep)
        if len(buf) < buffer_size:
            continue
        batches = packed(buf)
        buf = []
        last = batches[-1]
        if len(batches) > 1 and sum(len(e["actions"]) for e in last) < max_frames:
            buf = batches.pop()
        for i in rng.permutation(len(batches)):
            yield batches[i]
    if buf:
        batches = packed(buf)
        for i in rng.permutation(len(batches)):
            yield batches[i]


class TrainStream(IterableDataset):
    """Endless train stream of `TrajectoryBatch` for one rank; each loader worker takes a slot.

    ``episodes`` maps each shard to its chosen episodes (index refs, in tar order): only those are
    read, at their indexed offsets (`read_episodes`). WebDataset's stream of whole shards, then a
    filter (as before), read every task's features to keep one task's: in-process on the resolve
    study's C=128 features the ObjectNav stream ran 4,172 frames/s that way and 34,000-42,000 now
    (explore 13,424 and 36,000-38,000), same episodes, same order.

    ``epoch`` is set by the loader before each epoch (it travels to freshly started workers);
    a local counter advances it when nobody does (persistent workers, whose copy never sees the
    loader's setting, or a stream iterated directly), so epochs differ either way, and an epoch
    is the same data in-process and in one worker.
    """

    def __init__(self, episodes: dict[str, Sequence[EpisodeRef]], max_frames: int, buffer_size: int, seed: int,
                 rank: int, world_size: int) -> None:
        super().__init__()
        if not episodes:
            raise ValueError("TrainStream needs at least one shard")
        self.refs = {str(shard): list(refs) for shard, refs in episodes.items()}
        self.shards = list(self.refs)
        self.max_frames = max_frames
        self.buffer_size = buffer_size
        self.seed = seed
        self.rank = rank
        self.world_size = world_size
        self.epoch = 0
        self._counted_from = 0  # the ``epoch`` the local counter counts from
        self._local_iters = 0

    def _slot(self) -> tuple[int, int]:
        info = get_worker_info()
        wid, nw = (info.id, info.num_workers) if info is not None else (0, 1)
        return self.rank * nw + wid, self.world_size * nw

    def shard_urls(self, epoch: int) -> Iterator[str]:
        """This slot's shards, pass after pass (a fresh shared shuffle per pass), forever."""
        slot, slots = self._slot()
        n = len(self.shards)
        for p in itertools.count():
            perm = np.random.default_rng([self.seed, epoch, p]).permutation(n)
            mine = perm[slot::slots] if n >= slots else perm[slot % n: slot % n + 1]
            for i in mine:
                yield self.shards[int(i)]

    def episodes(self, epoch: int) -> Iterator[dict[str, Any]]:
        """Decoded chosen episodes of this slot's shards, in shard order, forever."""
        for shard in self.shard_urls(epoch):
            yield from map(decode_sample, read_episodes(self.refs[shard]))

    def __iter__(self) -> Iterator[TrajectoryBatch]:
        if self.epoch != self._counted_from:  # the loader set this epoch: count from it (in-process,
            self._counted_from, self._local_iters = self.epoch, 0  # the counter used to add to it: 0, 2, 4)
        epoch = self.epoch + self._local_iters
        self._local_iters += 1
        slot, slots = self._slot()
        rng = np.random.default_rng([self.seed, epoch, slot, slots, 1])
        for batch in bucket_batches(self.episodes(epoch), self.max_frames, self.buffer_size, rng):
            yield TrajectoryBatch.collate(batch)


class PlannedStream(IterableDataset):
    """A fixed list of batches (one rank's share of a `plan_batches` plan), read episode by episode.

    Loader workers take every ``num_workers``-th batch; each reads only the members its batches
    need, at their indexed offsets.
    """

    def __init__(self, batches: Sequence[Sequence[EpisodeRef]]) -> None:
        super().__init__()
        self.batches = [list(b) for b in batches]

    def __len__(self) -> int:
        return len(self.batches)

    def __iter__(self) -> Iterator[TrajectoryBatch]:
        info = get_worker_info()
        wid, nw = (info.id, info.num_workers) if info is not None else (0, 1)
        for batch in self.batches[wid::nw]:
            # each episode read at its indexed offsets, one open per run of episodes from the same
            # shard, in the batch's order: nothing is held between batches
            runs = (list(refs) for _, refs in itertools.groupby(batch, key=lambda r: r.shard))
            yield TrajectoryBatch.collate([decode_sample(raw) for refs in runs for raw in read_episodes(refs)])


class EpochLoader:
    """A `DataLoader` over an iterable dataset, cut to ``length`` batches per epoch.

    Like WebDataset's ``loader.with_epoch(n)`` (it counts batches per rank, not per worker), plus
    an epoch counter handed to the dataset before each epoch so every epoch draws new data.
    ``epoch_source`` returns the epoch, or ``(epoch, skip)``: the epoch and how many of its first
    batches were already trained on (a run resumed mid-epoch replays the same epoch from there).
    """

    def __init__(self, dataset: IterableDataset, length: int, num_workers: int,
                 epoch_source: Callable[[], int | tuple[int, int]] | None = None) -> None:
        self.dataset = dataset
        self.length = int(length)
        self.num_workers = num_workers
        self.epoch_source = epoch_source
        self.loader = DataLoader(dataset, batch_size=None, num_workers=num_workers, pin_memory=torch.cuda.is_available(),
                                 persistent_workers=False, prefetch_factor=2 if num_workers else None)

    def __len__(self) -> int:
        return self.length

    def __iter__(self) -> Iterator[TrajectoryBatch]:
        skip = 0
        if self.epoch_source is not None and hasattr(self.dataset, "epoch"):
            got = self.epoch_source()
            epoch, skip = got if isinstance(got, tuple) else (got, 0)
            self.dataset.epoch = epoch
        it = iter(self.loader)
        try:
            yield from itertools.islice(it, min(skip, self.length), self.length)
        finally:
            shutdown = getattr(it, "_shutdown_workers", None)
            if shutdown is not None:
                shutdown()
            del it


def _as_tasks(tasks: list[str] | str) -> list[str]:
    items = tasks.split(",") if isinstance(tasks, str) else list(tasks)
    out = [t.strip() for t in items if t.strip()]
    if not out:
        raise UserError("--data.tasks: choose at least one task")
    return out


def auto_workers() -> int:
    """Loader workers when the user names none: one, unless this process has two cores or fewer.

    On two cores a worker competes with the two training threads, and a descheduled thread stalls
    the other at every parallel op: `bench_pipeline`'s fit ran at 74-83 % of the bench step with a
    worker and 83-93 % loading in-process (docs/performance.md); with more cores the worker's
    loading overlaps the step for free.
    """
    return 0 if usable_cpus() <= 2 else 1


class TrajectoryDataModule(pl.LightningDataModule):
    """Trajectory shards -> batches (`TrajectoryBatch`) of whole episodes for pretraining and probing.

    Args:
        root: dataset folder (``dataset.json`` plus ``SPLIT-NNNNNN.tar`` shards).
        tasks: which trajectories to train on: one task, a comma-separated string or a list (the
            reference study pretrains on ``explore``; its CPC|A rows on ``objectnav``).
        train_split: split streamed for training.
        val_split: split for validation (None: no validation).
        test_split: split for testing.
        max_frames_per_batch: cap on real (unpadded) frames in a batch; whole episodes are packed
            under it, and an episode longer than the cap gets a batch to itself.
        num_workers: loader worker processes per rank (0: load in the training process; None:
            `auto_workers`, in-process on two cores or fewer, else one). Clamped to the shards
            available per rank, so fewer shards than workers is not an error. An epoch is the same
            data in-process and in one worker.
        shuffle_buffer: episodes held per worker for shuffling and length-sorting; larger means
            less padding and better mixing, at the cost of memory.
        batches_per_epoch: train batches per epoch *per rank*; None estimates one pass over the
            chosen train episodes split across ranks.
        seed: seeds shard order, buffer shuffling and batch order (with epoch, rank, worker).

    >>> TrajectoryDataModule(root="data/tiny", tasks="explore,objectnav").tasks
    ['explore', 'objectnav']
    """

    def __init__(
        self,
        root: str,
        tasks: list[str] | str = "explore",
        train_split: str = "train",
        val_split: str | None = "val",
        test_split: str = "test",
        max_frames_per_batch: int = 2048,
        num_workers: int | None = None,
        shuffle_buffer: int = 64,
        batches_per_epoch: int | None = None,
        seed: int = 0,
    ) -> None:
        super().__init__()
        if max_frames_per_batch < 1:
            raise UserError(f"--data.max_frames_per_batch must be >= 1, got {max_frames_per_batch}")
        if num_workers is None:
            num_workers = auto_workers()
        if num_workers < 0:
            raise UserError(f"--data.num_workers must be >= 0, got {num_workers}")
        if shuffle_buffer < 1:
            raise UserError(f"--data.shuffle_buffer must be >= 1, got {shuffle_buffer}")
        if batches_per_epoch is not None and batches_per_epoch < 1:
            raise UserError(f"--data.batches_per_epoch must be >= 1, got {batches_per_epoch}")
        self.save_hyperparameters()  # plain data: lands in checkpoints as datamodule_hyper_parameters
        self.root = str(root)
        self.tasks = _as_tasks(tasks)
        self.train_split = train_split
        self.val_split = val_split
        self.test_split = test_split
        self.max_frames_per_batch = int(max_frames_per_batch)
        self.num_workers = int(num_workers)
        self.shuffle_buffer = int(shuffle_buffer)
        self.batches_per_epoch = batches_per_epoch
        self.seed = int(seed)
        self._info: dict[str, Any] | None = None
        self._index: dict[str, list[EpisodeRef]] = {}
        self._train_epochs = 0
        self._resume_batches = 0  # batches of the current epoch a resumed run already trained on

    # -- dataset facts -----------------------------------------------------------------------
    @property
    def dataset_info(self) -> dict[str, Any]:
        """``dataset.json`` as a dict (read once; a missing root is a `UserError`)."""
        if self._info is None:
            if not Path(self.root).is_dir():
                raise UserError(f"--data.root={self.root}: no such directory")
            from embodied_aux.data.validate import validate_dataset

            self._info = validate_dataset(self.root)  # dataset.json against the shards, once per process
        return self._info

    @property
    def storage(self) -> str:
        return str(self.dataset_info.get("storage", "frames"))

    @property
    def frame_shape(self) -> tuple[int, int, int] | None:
        """[H, W, 3] of a frame dataset, None for a feature dataset."""
        shape = self.dataset_info.get("frame_shape")
        return tuple(shape) if self.storage == "frames" and shape else None  # type: ignore[return-value]

    @property
    def feature_shape(self) -> tuple[int, int, int] | None:
        """[C, 7, 7] of a feature dataset, None for a frame dataset."""
        shape = self.dataset_info.get("feature_shape")
        return tuple(shape) if self.storage == "features" and shape else None  # type: ignore[return-value]

    @property
    def in_channels(self) -> int | None:
        """Feature channels C when the dataset holds features; None for frames (the backbone decides:
        see `embodied_aux.backbones.resolve_backbone`)."""
        shape = self.feature_shape
        return int(shape[0]) if shape else None

    @property
    def object_types(self) -> list[str]:
        return list(self.dataset_info.get("object_types", []))

    @property
    def available_tasks(self) -> list[str]:
        return list(self.dataset_info.get("tasks", []))

    def _check_tasks(self, tasks: Sequence[str]) -> list[str]:
        tasks = list(tasks)
        unknown = [t for t in tasks if t not in self.available_tasks]
        if unknown:
            raise UserError(f"--data.tasks: {', '.join(unknown)} not in dataset {self.root} "
                            f"(available: {', '.join(self.available_tasks) or 'none'})")
        return tasks

    def shards(self, split: str) -> list[str]:
        """Sorted shard paths of ``split``; none is a `UserError`."""
        found = list_shards(self.root, split)
        if not found:
            raise UserError(f"{self.root}: no shards for split {split!r} (expected {split}-000000.tar, ...)")
        return [str(p) for p in found]

    def episode_index(self, split: str, tasks: Sequence[str] | str | None = None) -> list[EpisodeRef]:
        """Every episode of ``split`` (optionally of ``tasks``) in deterministic order, without loading frames."""
        _ = self.dataset_info
        if split not in self._index:
            self._index[split] = index_shards(self.shards(split))
        refs = self._index[split]
        if tasks is None:
            return list(refs)
        chosen = set(self._check_tasks(_as_tasks(tasks)))
        return [r for r in refs if r.task in chosen]

    def _selected(self, split: str, tasks: Sequence[str]) -> list[EpisodeRef]:
        refs = self.episode_index(split, tasks)
        if not refs:
            raise UserError(f"{self.root}: split {split!r} has no episodes of task(s) {', '.join(tasks)}")
        return refs

    def plan(self, split: str, tasks: Sequence[str] | None = None, max_frames_per_batch: int | None = None,
             rank: int = 0, world_size: int = 1) -> list[list[EpisodeRef]]:
        """Rank ``rank``'s batches of ``split``: same count on every rank, each episode once overall."""
        refs = self._selected(split, self.tasks if tasks is None else list(tasks))
        batches = plan_batches(refs, max_frames_per_batch or self.max_frames_per_batch, self.shuffle_buffer)
        return distribute(batches, world_size)[rank]

    # -- Lightning hooks ---------------------------------------------------------------------
    def _rank(self) -> tuple[int, int]:
        trainer = getattr(self, "trainer", None)
        if trainer is not None:
            return int(trainer.global_rank), int(trainer.world_size)
        return rank_info()

    def setup(self, stage: str | None = None) -> None:
        """Check root, splits and tasks early (one-line errors) and build the indices needed."""
        self._check_tasks(self.tasks)
        if stage in (None, "fit"):
            self._selected(self.train_split, self.tasks)
        if stage in (None, "fit", "validate") and self.val_split is not None:
            self._selected(self.val_split, self.tasks)
        if stage in (None, "test"):
            self._selected(self.test_split, self.tasks)

    def estimated_train_batches(self, world_size: int = 1) -> int:
        """Batches per rank for about one pass over the chosen train episodes."""
        refs = self._selected(self.train_split, self.tasks)
        total = len(plan_batches(refs, self.max_frames_per_batch, self.shuffle_buffer))
        return max(1, math.ceil(total / world_size))

    def _workers(self, available: int, what: str) -> int:
        if self.num_workers == 0:
            return 0
        n = max(1, min(self.num_workers, available))
        if n < self.num_workers:
            log.info("%s: using %d loader worker(s) instead of %d (only %d shard(s)/batch(es) per rank)",
                     what, n, self.num_workers, available)
        return n

    def train_dataloader(self) -> EpochLoader:
        rank, world = self._rank()
        refs = self._selected(self.train_split, self.tasks)
        by_shard: dict[str, list[EpisodeRef]] = {}
        for r in refs:  # only shards holding chosen tasks: no worker can starve
            by_shard.setdefault(r.shard, []).append(r)
        length = self.batches_per_epoch or self.estimated_train_batches(world)
        stream = TrainStream({shard: by_shard[shard] for shard in shards_with(refs)}, self.max_frames_per_batch,
                             self.shuffle_buffer, self.seed, rank, world)
        workers = self._workers(len(by_shard) // world, "train")

        def next_epoch() -> tuple[int, int]:
            if self._resume_batches and self._train_epochs > 0:  # resumed mid-epoch: the same epoch, from there
                skip, self._resume_batches = self._resume_batches, 0
                return self._train_epochs - 1, skip
            self._train_epochs += 1
            return self._train_epochs - 1, 0

        return EpochLoader(stream, length, workers, next_epoch)

    def _planned_loader(self, split: str) -> EpochLoader:
        rank, world = self._rank()
        stream = PlannedStream(self.plan(split, self.tasks, None, rank, world))
        return EpochLoader(stream, len(stream), self._workers(len(stream), split))

    def val_dataloader(self) -> EpochLoader | list[Any]:
        if self.val_split is None:
            return []
        return self._planned_loader(self.val_split)

    def test_dataloader(self) -> EpochLoader:
        return self._planned_loader(self.test_split)

    def transfer_batch_to_device(self, batch: Any, device: torch.device, dataloader_idx: int) -> Any:
        if isinstance(batch, TrajectoryBatch):
            return batch.to(device, non_blocking=True)
        return super().transfer_batch_to_device(batch, device, dataloader_idx)

    def state_dict(self) -> dict[str, Any]:
        """The train epoch counter and, saved mid-epoch, how many of the epoch's batches were trained
        on: a resumed run replays the rest of the same epoch (skipping those), so it sees the batches
        an uninterrupted run sees and stops on its frame budget at the same step with the same frames.

        Why not the loader's own position: Lightning's fetcher reads one batch ahead, so the loader
        has always yielded one more batch than was trained on; Lightning's batch progress
        (``ready``: the batches handed to the training step this epoch) is the count that resumes.
        """
        state: dict[str, Any] = {"train_epochs": self._train_epochs}
        trainer = self.trainer
        try:
            ready = int(trainer.fit_loop.epoch_loop.batch_progress.current.ready)  # type: ignore[union-attr]
            total = trainer.num_training_batches  # type: ignore[union-attr]
        except (AttributeError, TypeError, ValueError):
            return state
        state_ = trainer.state  # type: ignore[union-attr]
        fitting = state_.fn == "fit" and state_.status == "running" and not trainer.should_stop  # type: ignore[union-attr]
        if fitting and 0 < ready < total:  # (a run that finished or is stopping needs no continuation)
            state["epoch_batches"] = ready
        return state

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self._train_epochs = int(state_dict.get("train_epochs", 0))
        self._resume_batches = int(state_dict.get("epoch_batches", 0))
