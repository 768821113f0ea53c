"""TrajectoryDataModule: frame caps, small padding, task filtering, seeds, workers, equal batches per rank."""
from __future__ import annotations

import itertools
import os
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _synthetic import write_dataset  # noqa: E402

from embodied_aux.data.batch import TrajectoryBatch  # noqa: E402
from embodied_aux.data.datamodule import TrajectoryDataModule, bucket_batches  # noqa: E402
from embodied_aux.data.index import distribute, plan_batches  # noqa: E402
from embodied_aux.errors import UserError  # noqa: E402


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("synth") / "d", shards={"train": 3, "val": 3, "test": 1},
                         episodes_per_shard=8, lengths=(2, 30))


def dm_for(root: Path, **kw: object) -> TrajectoryDataModule:
    kw.setdefault("num_workers", 0)
    kw.setdefault("max_frames_per_batch", 48)
    kw.setdefault("shuffle_buffer", 8)
    dm = TrajectoryDataModule(str(root), **kw)  # type: ignore[arg-type]
    dm.setup("fit")
    return dm


def signature(batches: list[TrajectoryBatch]) -> list[tuple[str, ...]]:
    return [tuple(b.keys) for b in batches]


def test_train_batches_respect_the_cap_and_pad_little(data: Path) -> None:
    dm = dm_for(data, batches_per_epoch=30)
    batches = list(dm.train_dataloader())
    assert len(batches) == 30
    real = padded = 0
    for b in batches:
        assert b.num_frames <= 48 or b.batch_size == 1  # an episode over the cap rides alone
        assert b.frames is not None and b.frames.dtype == torch.uint8 and b.frames.shape[:2] == b.mask.shape
        assert torch.equal(b.mask.sum(1), b.lengths)
        real += b.num_frames
        padded += b.batch_size * b.max_len
    assert 1 - real / padded < 0.25, f"padding fraction {1 - real / padded:.2f}"


def test_sorting_reduces_padding_compared_with_stream_order(data: Path) -> None:
    dm = dm_for(data)
    refs = dm.episode_index("train")
    def waste(window: int) -> float:
        plan = plan_batches(refs, 48, window)
        return 1 - sum(r.length for b in plan for r in b) / sum(len(b) * max(r.length for r in b) for b in plan)
    assert waste(len(refs)) < waste(1) or waste(1) == 0


def test_long_episode_gets_a_batch_of_its_own() -> None:
    eps = [{"actions": np.zeros(n)} for n in (5, 100, 6, 7)]
    out = list(bucket_batches(eps, max_frames=20, buffer_size=4, rng=np.random.default_rng(0)))
    assert sorted(sorted(len(e["actions"]) for e in b) for b in out) == [[5, 6, 7], [100]]


def test_task_filtering(data: Path) -> None:
    for tasks in ("explore", "objectnav", ["explore", "objectnav"]):
        dm = dm_for(data, tasks=tasks, batches_per_epoch=10)
        want = {tasks} if isinstance(tasks, str) else set(tasks)
        seen = {t for b in dm.train_dataloader() for t in b.tasks}
        assert seen <= want and seen
        seen_val = {t for b in dm.val_dataloader() for t in b.tasks}
        assert seen_val == want
    refs = dm_for(data).episode_index("val", "objectnav")
    assert refs and {r.task for r in refs} == {"objectnav"}


def test_train_stream_reads_only_the_chosen_tasks_members(data: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Shards hold every task: the other tasks' members are seeked past, never read."""
    import tarfile

    dm = dm_for(data, tasks="objectnav", batches_per_epoch=4)
    wanted = {r.key for r in dm.episode_index("train", "objectnav")}
    others = {r.key for r in dm.episode_index("train", "explore")}
    assert wanted and others
    read: list[str] = []
    real_extract = tarfile.TarFile.extractfile

    def recording(self: tarfile.TarFile, member: tarfile.TarInfo | str):  # type: ignore[no-untyped-def]
        read.append(member.name if isinstance(member, tarfile.TarInfo) else member)
        return real_extract(self, member)

    monkeypatch.setattr(tarfile.TarFile, "extractfile", recording)
    keys = {k.rsplit("/", 1)[1] for b in dm.train_dataloader() for k in b.keys}
    assert keys and keys <= wanted
    read_keys = {name.split(".", 1)[0] for name in read}
    assert read_keys <= wanted and not read_keys & others


def test_loaders_refuse_a_shard_changed_after_indexing(tmp_path: Path) -> None:
    """Episodes are read at their indexed offsets: a rewritten shard is a one-line DataError, not garbage."""
    from embodied_aux.data.index import read_raw_samples
    from embodied_aux.data.shards import write_shard
    from embodied_aux.errors import DataError

    root = write_dataset(tmp_path / "d", shards={"train": 1, "val": 1}, episodes_per_shard=4)
    dm = dm_for(root, batches_per_epoch=2)
    train, val = dm.train_dataloader(), dm.val_dataloader()
    for split, loader in (("train", train), ("val", val)):
        shard = dm.shards(split)[0]
        samples = list(read_raw_samples(shard))
        write_shard(shard, [{k: v for k, v in s.items() if k != "__url__"} for s in samples[1:]])
        with pytest.raises(DataError, match=rf"^{shard}: changed after its episodes were indexed"):
            list(loader)


def test_indexed_reads_match_the_tar_reader(data: Path) -> None:
    from embodied_aux.data.index import read_episodes, read_raw_samples

    dm = dm_for(data)
    refs = dm.episode_index("train")
    shard = refs[0].shard
    mine = [r for r in refs if r.shard == shard][::-1]  # any order: each member is read at its offset
    by_key = {s["__key__"]: s for s in read_raw_samples(shard)}
    got = list(read_episodes(mine))
    assert [g["__key__"] for g in got] == [r.key for r in mine]
    for g in got:
        assert g == by_key[g["__key__"]]


def test_an_index_read_back_from_the_folder_equals_a_fresh_one_until_a_shard_changes(tmp_path: Path,
                                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """The first index of a split records each shard's part in the folder; a later process reads it
    back (no tar header walked) and gets the same refs; a rewritten shard is walked again."""
    from embodied_aux.data import index
    from embodied_aux.data.memo import memo_path
    from embodied_aux.data.shards import write_shard

    root = write_dataset(tmp_path / "d", shards={"train": 2, "val": 1}, episodes_per_shard=4)
    shards = sorted(str(p) for p in root.glob("train-*.tar"))
    fresh = index.index_shards(shards)
    assert memo_path(root, index.INDEX_MEMO).is_file()
    walked: list[str] = []
    real = index.read_raw_samples
    monkeypatch.setattr(index, "read_raw_samples", lambda shard, **k: (walked.append(Path(shard).name), real(shard, **k))[1])
    again = index.index_shards(shards)
    assert again == fresh and walked == []
    assert list(index.read_episodes([r for r in again if r.shard == shards[0]]))[0]["__key__"] == fresh[0].key

    samples = list(real(shards[1]))
    write_shard(shards[1], [{k: v for k, v in s.items() if k != "__url__"} for s in samples[1:]])  # one episode fewer
    rebuilt = index.index_shards(shards)
    assert sorted(walked) == ["train-000000.tar", "train-000001.tar"] and len(rebuilt) == len(fresh) - 1
    assert [r.order for r in rebuilt] == list(range(len(rebuilt)))


def test_seeded_and_epochs_differ(data: Path) -> None:
    a, b, c = (dm_for(data, batches_per_epoch=6, seed=s) for s in (1, 1, 2))
    la, lb, lc = a.train_dataloader(), b.train_dataloader(), c.train_dataloader()
    first = signature(list(la))
    assert first == signature(list(lb))
    assert first != signature(list(lc))
    assert signature(list(la)) != first  # the next epoch draws new data
    assert a.state_dict() == {"train_epochs": 2}


@pytest.mark.parametrize("num_workers", [0, 2])
def test_a_run_resumed_mid_epoch_replays_the_rest_of_that_epoch(data: Path, num_workers: int) -> None:
    """What a resumed probe or fit sees after ``load_state_dict`` of a mid-epoch checkpoint: the
    batches the uninterrupted run trains on next, then the same next epoch (docs/probe.md)."""
    full = dm_for(data, batches_per_epoch=6, seed=3, num_workers=num_workers)
    loader = full.train_dataloader()
    epochs = [signature(list(loader)) for _ in range(2)]
    resumed = dm_for(data, batches_per_epoch=6, seed=3, num_workers=num_workers)
    resumed.load_state_dict({"train_epochs": 1, "epoch_batches": 4})  # saved after 4 batches of epoch 0
    loader = resumed.train_dataloader()
    assert signature(list(loader)) == epochs[0][4:]
    assert signature(list(loader)) == epochs[1]
    assert resumed.state_dict() == {"train_epochs": 2}


def test_val_is_every_episode_once_in_fixed_order(data: Path) -> None:
    dm = dm_for(data)
    keys = [k for b in dm.val_dataloader() for k in b.keys]
    assert sorted(keys) == sorted(f"{r.shard}/{r.key}" for r in dm.episode_index("val", "explore"))
    assert keys == [k for b in dm.val_dataloader() for k in b.keys]
    assert len(dm.val_dataloader()) == len(list(dm.val_dataloader()))


@pytest.mark.parametrize("world", [2, 3])
def test_simulated_ranks_get_equal_batch_counts(data: Path, monkeypatch: pytest.MonkeyPatch, world: int) -> None:
    monkeypatch.setenv("WORLD_SIZE", str(world))
    train, val = [], []
    for rank in range(world):
        monkeypatch.setenv("RANK", str(rank))
        dm = dm_for(data, max_frames_per_batch=40)  # 3 train and 3 val shards: odd for world 2
        train.append([tuple(b.keys) for b in dm.train_dataloader()])
        val.append([tuple(b.keys) for b in dm.val_dataloader()])
    assert len({len(t) for t in train}) == 1 and len(train[0]) >= 1
    assert len({len(v) for v in val}) == 1
    val_keys = [k for v in val for b in v for k in b]
    assert sorted(val_keys) == sorted(f"{r.shard}/{r.key}" for r in dm.episode_index("val", "explore"))  # once each overall
    assert len({k for b in train[0] for k in b} & {k for b in train[1] for k in b}) < len(train[0]) * 4


def test_distribute_pads_only_when_it_must() -> None:
    from embodied_aux.data.index import EpisodeRef

    one = [[EpisodeRef("s", "a", 3, "explore", 0)]]
    ranks = distribute(one, 2)
    assert [len(r) for r in ranks] == [1, 1]  # a single episode: repeated on the second rank


def test_fewer_shards_than_workers_is_clamped(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "one", shards={"train": 1, "val": 1}, episodes_per_shard=4)
    dm = dm_for(root, num_workers=2, batches_per_epoch=3)
    loader = dm.train_dataloader()
    assert loader.num_workers == 1
    assert len(list(loader)) == 3
    val = dm.val_dataloader()
    assert len(list(val)) == len(val) >= 1


def test_two_workers_split_shards(data: Path) -> None:
    dm = dm_for(data, num_workers=2, batches_per_epoch=8)
    batches = list(dm.train_dataloader())
    assert len(batches) == 8
    shards = {k.rsplit("/", 1)[0] for b in batches for k in b.keys}
    assert len(shards) >= 2
    val = [k for b in dm.val_dataloader() for k in b.keys]
    assert sorted(val) == sorted(k for b in dm_for(data).val_dataloader() for k in b.keys)


def test_default_epoch_length_is_about_one_pass(data: Path) -> None:
    dm = dm_for(data)
    n_eps = len(dm.episode_index("train", "explore"))
    loader = dm.train_dataloader()
    seen = sum(b.batch_size for b in loader)
    assert 0.5 * n_eps <= seen <= 2 * n_eps


def test_feature_datasets_batch_features(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "f", shards={"train": 2, "val": 1}, feature_shape=(16, 7, 7))
    dm = dm_for(root, batches_per_epoch=2)
    assert dm.in_channels == 16 and dm.frame_shape is None and dm.feature_shape == (16, 7, 7)
    b = next(iter(dm.train_dataloader()))
    assert b.frames is None and b.features is not None and b.features.shape[2:] == (16, 7, 7)


def test_dataset_facts(data: Path) -> None:
    dm = TrajectoryDataModule(str(data))
    assert dm.frame_shape == (32, 32, 3) and dm.in_channels is None
    assert dm.object_types == ["apple", "bed", "chair"]
    assert dm.dataset_info["storage"] == "frames"


def test_batches_move_to_device(data: Path) -> None:
    dm = dm_for(data)
    b = next(iter(dm.val_dataloader()))
    moved = dm.transfer_batch_to_device(b, torch.device("cpu"), 0)
    assert isinstance(moved, TrajectoryBatch) and moved.actions.device.type == "cpu"


def test_user_errors(data: Path, tmp_path: Path) -> None:
    with pytest.raises(UserError, match="no such directory"):
        TrajectoryDataModule(str(tmp_path / "missing")).setup("fit")
    with pytest.raises(UserError, match=r"leave_and_return not in dataset .*available: explore, objectnav"):
        TrajectoryDataModule(str(data), tasks="leave_and_return").setup("fit")
    with pytest.raises(UserError, match="no shards for split 'test'"):
        TrajectoryDataModule(str(write_dataset(tmp_path / "nt", shards={"train": 1, "val": 1}))).setup("test")
    with pytest.raises(UserError, match="max_frames_per_batch"):
        TrajectoryDataModule(str(data), max_frames_per_batch=0)
    only = write_dataset(tmp_path / "only", shards={"train": 1, "val": 1}, tasks=("explore", "objectnav"), episodes_per_shard=1)
    with pytest.raises(UserError, match="no episodes of task"):
        TrajectoryDataModule(str(only), tasks="objectnav").setup("fit")


def test_rank_comes_from_the_trainer_when_attached(data: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    class FakeTrainer:
        global_rank, world_size = 1, 2

    monkeypatch.delenv("RANK", raising=False)
    dm = dm_for(data)
    dm.trainer = FakeTrainer()  # type: ignore[assignment]
    assert dm._rank() == (1, 2)
    assert os.environ.get("RANK") is None


@pytest.mark.parametrize("visual", ["features", "frames"])
def test_a_batch_collated_in_a_worker_equals_the_in_process_one_padding_included(visual: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """In a DataLoader worker the batch lives in fresh shared memory, which reads as zeros, so its
    padding is not written at all (its pages are never touched); the values are the same."""
    import embodied_aux.data.batch as batch_module

    rng = np.random.default_rng(0)
    episodes = []
    for i, n in enumerate((5, 2, 9)):
        pixels = (rng.standard_normal((n, 16, 7, 7)) + 1).astype(np.float16) if visual == "features" else \
            rng.integers(1, 256, (n, 8, 8, 3), dtype=np.uint8)
        episodes.append({"actions": np.full(n, 1, np.int8), visual: pixels, "meta": {"task": "explore"}, "key": f"e{i}"})
    torch.empty(1 << 22).fill_(float("nan"))  # leave freed memory that is not zero for the next allocation
    here = TrajectoryBatch.collate(episodes)
    monkeypatch.setattr(batch_module, "get_worker_info", lambda: object())
    worker = TrajectoryBatch.collate(episodes)
    a, b = getattr(here, visual), getattr(worker, visual)
    assert b.is_shared() and not a.is_shared()
    assert a.stride() == b.stride()  # features channels-last in both
    assert torch.equal(a, b) and torch.equal(here.actions, worker.actions) and torch.equal(here.mask, worker.mask)
    assert not b[~worker.mask].any()  # the padding reads as zeros
    assert torch.equal(b[1, :2], torch.from_numpy(episodes[1][visual]).to(b.dtype))


def test_each_epoch_is_the_same_data_in_process_and_in_one_worker(data: Path) -> None:
    """Epoch e draws from (seed, e) wherever the stream runs: in-process loading used to add a
    local counter to the loader's epoch (epochs 0, 2, 4, ...), so 0 and 1 workers parted after
    the first epoch."""
    in_process, worker = dm_for(data, batches_per_epoch=4, num_workers=0), dm_for(data, batches_per_epoch=4, num_workers=1)
    la, lb = in_process.train_dataloader(), worker.train_dataloader()
    epochs_a = [signature(list(la)) for _ in range(3)]
    epochs_b = [signature(list(lb)) for _ in range(3)]
    assert epochs_a == epochs_b
    assert len({tuple(e) for e in epochs_a}) == 3  # and every epoch is new data


def test_a_stream_iterated_directly_still_draws_new_data_each_pass(data: Path) -> None:
    """Nobody sets ``epoch`` on a persistent worker's copy: its local counter moves it on."""
    stream = dm_for(data, batches_per_epoch=4).train_dataloader().dataset
    first, second = (signature(list(itertools.islice(iter(stream), 3))) for _ in range(2))
    assert first != second


@pytest.mark.parametrize("cores, expected", [(1, 0), (2, 0), (3, 1), (16, 1)])
def test_no_worker_count_means_in_process_on_two_cores_or_fewer(cores: int, expected: int, data: Path,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(cores)), raising=False)
    assert dm_for(data, num_workers=None).num_workers == expected
    assert dm_for(data, num_workers=3).num_workers == 3  # a count given is kept
