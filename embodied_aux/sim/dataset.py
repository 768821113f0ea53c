"""Dataset generation: presets, house splits, shard jobs, parallel workers, resumption.

A shard is a fixed group of consecutive houses of one split; it holds every episode (all tasks)
of those houses and is a pure function of the settings and its house indices, so shards can be
built in any order, by any number of worker processes, and give the same bytes. Each shard is
written to a temporary name and renamed when complete (``shards.write_shard``). The settings are
recorded in ``.make-data.json`` before the first shard; ``dataset.json`` comes last. A rerun with
the same settings skips complete shards; one with other settings is refused.
"""
from __future__ import annotations

import json
import multiprocessing as mp
import os
import tarfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from embodied_aux import __version__
from embodied_aux.atomic import atomic_write_json, sweep_temporaries
from embodied_aux.data import schema
from embodied_aux.data.shards import encode_episode, is_complete_shard, read_dataset_info, write_shard
from embodied_aux.errors import UserError
from embodied_aux.sim.world import ROOM_TYPES, object_type_names

__all__ = ["PRESETS", "Settings", "make_dataset", "regenerate_episode", "resolve_settings", "shard_jobs", "build_shard", "SIM_VERSION"]

SIM_VERSION = 2  #: bump when the world, renderer or experts change what a seed produces (2: move_back costs 3)
#: What ``make-data`` generates unless told: every task of the format but the random-walk control.
DEFAULT_TASKS: tuple[str, ...] = tuple(t for t in schema.TASKS if t != "random_walk")
PROGRESS_FILE = ".make-data.json"


@dataclass(frozen=True)
class Preset:
    train_houses: int
    val_houses: int
    test_houses: int
    episodes_per_house: int
    houses_per_shard: int
    resolution: int = 64


#: tiny: 5 train shards (odd, for DDP tests), 2 val, 2 test; small: 36/4/4 shards; large: the study's shape
PRESETS: dict[str, Preset] = {
    "tiny": Preset(train_houses=5, val_houses=2, test_houses=2, episodes_per_house=2, houses_per_shard=1),
    "small": Preset(train_houses=180, val_houses=100, test_houses=100, episodes_per_house=10, houses_per_shard=5),
    "large": Preset(train_houses=9500, val_houses=1000, test_houses=1000, episodes_per_house=10, houses_per_shard=10),
}


@dataclass(frozen=True)
class Settings:
    """Everything that determines the bytes of a dataset (recorded as ``generator`` in dataset.json)."""

    preset: str
    seed: int
    houses: dict[str, int]
    episodes_per_house: int
    resolution: int
    tasks: list[str]
    houses_per_shard: int
    random_walk_length: int = 64
    sim_version: int = SIM_VERSION
    package_version: str = __version__
    house_ranges: dict[str, list[int]] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def resolve_settings(preset: str = "small", *, seed: int = 0, houses: int | None = None,
                     episodes_per_house: int | None = None, resolution: int | None = None,
                     tasks: list[str] | None = None, random_walk_length: int = 64,
                     houses_per_shard: int | None = None) -> Settings:
    """Validate options against a preset; every mistake is a one-line `UserError`."""
    if preset not in PRESETS:
        raise UserError(f"--preset: unknown preset {preset!r} (expected one of {', '.join(PRESETS)})")
    p = PRESETS[preset]
    task_list = list(DEFAULT_TASKS if tasks is None else tasks)
    for t in task_list:
        if t not in schema.TASKS:
            raise UserError(f"--tasks: unknown task {t!r} (expected a comma-separated subset of {', '.join(schema.TASKS)})")
    if not task_list:
        raise UserError("--tasks: no task given")
    if len(set(task_list)) != len(task_list):
        raise UserError(f"--tasks: a task is listed twice ({','.join(task_list)})")
    if houses is None:
        split_houses = {"train": p.train_houses, "val": p.val_houses, "test": p.test_houses}
    else:
        if houses < 3:
            raise UserError(f"--houses: need at least 3 houses (one per split), got {houses}")
        val = max(1, round(houses * 0.1))
        split_houses = {"train": houses - 2 * val, "val": val, "test": val}
    epi = p.episodes_per_house if episodes_per_house is None else episodes_per_house
    if epi < 1:
        raise UserError(f"--episodes_per_house: must be at least 1, got {epi}")
    res = p.resolution if resolution is None else resolution
    if not 16 <= res <= 512:
        raise UserError(f"--resolution: must be between 16 and 512 pixels, got {res}")
    if random_walk_length < 2:
        raise UserError(f"--random_walk_length: must be at least 2, got {random_walk_length}")
    hps = p.houses_per_shard if houses_per_shard is None else houses_per_shard
    if hps < 1:
        raise UserError(f"--houses_per_shard: must be at least 1, got {hps}")
    ranges, lo = {}, 0
    for split in schema.SPLITS:
        ranges[split] = [lo, lo + split_houses[split]]
        lo += split_houses[split]
    return Settings(preset=preset, seed=int(seed), houses=split_houses, episodes_per_house=int(epi),
                    resolution=int(res), tasks=task_list, houses_per_shard=int(hps),
                    random_walk_length=int(random_walk_length), house_ranges=ranges)


def shard_jobs(settings: Settings) -> list[tuple[str, int, list[int]]]:
    """(split, shard index, house indices) for every shard. Houses are split-disjoint by construction."""
    jobs = []
    for split in schema.SPLITS:
        lo, hi = settings.house_ranges[split]
        houses = list(range(lo, hi))
        for i in range(0, len(houses), settings.houses_per_shard):
            jobs.append((split, i // settings.houses_per_shard, houses[i:i + settings.houses_per_shard]))
    return jobs


def episode_key(house: int, episode: int, task: str) -> str:
    """Sample key, unique within a dataset: ``h000123-e0004-explore``."""
    return f"h{house:06d}-e{episode:04d}-{task}"


def regenerate_episode(settings: Settings, tasks: Any, house_index: int, task: str, episode: int) -> Any:
    """Expert episode ``episode`` of ``task`` in house ``house_index`` (its `HouseTasks`): the one the
    dataset holds, as its random draws (start, goal) come from a generator seeded by exactly these.

    `house_samples` writes shards with it and ``embodied-aux evaluate`` rebuilds a split's episodes
    with it, so the two cannot drift apart.
    """
    rng = np.random.default_rng([settings.seed, house_index, schema.TASKS.index(task), episode, 0xE915])
    return tasks.episode(task, rng, random_walk_length=settings.random_walk_length)


def house_samples(settings: Settings, house_index: int, split: str) -> list[dict[str, Any]]:
    """Encoded samples of every episode of one house (pure function of settings and index)."""
    from embodied_aux.sim.experts import HouseTasks, build_world, episode_meta
    from embodied_aux.sim.render import Renderer

    house, nav = build_world(settings.seed, house_index)
    tasks = HouseTasks(house, nav)
    renderer = Renderer(house, resolution=settings.resolution)
    samples = []
    for task in settings.tasks:
        for e in range(settings.episodes_per_house):
            ep = regenerate_episode(settings, tasks, house_index, task, e)
            meta = episode_meta(tasks, ep, house=house_index, split=split, episode=e)
            poses = np.array(meta["poses"], dtype=np.float64)
            frames = np.concatenate([renderer.render(poses[i:i + 128]) for i in range(0, len(poses), 128)])
            samples.append(encode_episode(episode_key(house_index, e, task), np.asarray(ep.actions, np.int8), meta, frames=frames))
    return samples


def build_shard(args: tuple[dict[str, Any], str, str, int, list[int]]) -> tuple[str, int]:
    """Worker entry point (top level, so spawn can pickle it): write one shard, return (name, episodes)."""
    settings_json, out, split, index, houses = args
    settings = Settings(**settings_json)
    path = Path(out) / schema.shard_name(split, index)
    samples: list[dict[str, Any]] = []
    for h in houses:
        samples += house_samples(settings, h, split)
    count = write_shard(path, samples)
    return path.name, count


def _scan_shard(path: Path) -> dict[str, int]:
    """Episode counts per task and total frames of a complete shard (reads only meta.json)."""
    counts: dict[str, int] = {"frames": 0}
    with tarfile.open(path) as tar:
        for m in tar.getmembers():
            if m.name.endswith("." + schema.META_KEY):
                f = tar.extractfile(m)
                assert f is not None
                meta = json.loads(f.read())
                counts[meta["task"]] = counts.get(meta["task"], 0) + 1
                counts["frames"] += int(meta["length"])
    return counts


def _check_out_dir(out: Path, settings: Settings) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out: cannot create {out} ({exc.strerror or exc})") from None
    if not out.is_dir():
        raise UserError(f"--out: {out} is not a directory")
    if not os.access(out, os.W_OK | os.X_OK):
        raise UserError(f"--out: {out} is not writable")
    want = settings.to_json()
    for name in (schema.DATASET_JSON, PROGRESS_FILE):
        p = out / name
        if p.is_file():
            if name == schema.DATASET_JSON:
                have = read_dataset_info(out).get("generator")  # the one reader: a list or bad JSON is one line
            else:
                try:
                    have = json.loads(p.read_text())
                except json.JSONDecodeError:
                    raise UserError(f"{p}: not valid JSON; remove it or choose another --out") from None
            if not isinstance(have, dict):
                raise UserError(f"{p}: records no generator settings (a JSON object); remove it or choose another --out")
            if have != want:
                diff = sorted(k for k in set(have) | set(want) if have.get(k) != want.get(k))
                raise UserError(f"{out} holds a dataset made with other settings (differs in {', '.join(diff)}); "
                                f"use another --out or the same options")
            return
    foreign = [p.name for p in out.iterdir() if not (p.name.endswith(".tar") or p.name.startswith("."))]
    if foreign:
        raise UserError(f"--out: {out} is not empty and is not an embodied-aux dataset (found {foreign[0]!r})")


def make_dataset(settings: Settings, out: str | os.PathLike[str], workers: int = 1, progress: bool = True) -> dict[str, Any]:
    """Generate (or finish) the dataset in ``out``; returns the dataset.json contents."""
    out = Path(out)
    _check_out_dir(out, settings)
    sweep_temporaries(out)  # left by an interrupted writer; never a final name
    progress_path = out / PROGRESS_FILE
    if not progress_path.exists() and not (out / schema.DATASET_JSON).exists():
        atomic_write_json(progress_path, settings.to_json())
    jobs = shard_jobs(settings)
    todo = [(s, i, h) for s, i, h in jobs if not (out / schema.shard_name(s, i)).is_file() or not is_complete_shard(out / schema.shard_name(s, i))]
    args = [(settings.to_json(), str(out), s, i, h) for s, i, h in todo]
    if args:
        from embodied_aux.procs import die_with_parent
        from embodied_aux.progress import progress_bar

        bar = progress_bar(total=len(jobs), initial=len(jobs) - len(args), unit="shard", desc="make-data", enabled=progress)
        try:
            if workers <= 1 or len(args) == 1:
                for a in args:
                    build_shard(a)
                    bar.update(1)
            else:
                ctx = mp.get_context("spawn")
                with ctx.Pool(min(workers, len(args)), initializer=die_with_parent) as pool:  # none outlives make-data
                    for _ in pool.imap_unordered(build_shard, args):
                        bar.update(1)
        finally:
            bar.close()
    counts: dict[str, dict[str, int]] = {}
    shards: dict[str, list[str]] = {}
    for split in schema.SPLITS:
        c = {t: 0 for t in settings.tasks} | {"frames": 0}
        names = [schema.shard_name(s, i) for s, i, _ in jobs if s == split]
        for name in names:
            for k, v in _scan_shard(out / name).items():
                c[k] = c.get(k, 0) + v
        counts[split], shards[split] = c, names
    info = {
        "format_version": schema.FORMAT_VERSION,
        "action_names": list(schema.ACTION_NAMES),
        "object_types": object_type_names(),
        "room_types": list(ROOM_TYPES),
        "tasks": list(settings.tasks),
        "storage": "frames",
        "frame_shape": [settings.resolution, settings.resolution, 3],
        "counts": counts,
        "shards": shards,
        "generator": settings.to_json(),
    }
    atomic_write_json(out / schema.DATASET_JSON, info)
    if progress_path.exists():
        progress_path.unlink()
    return info
