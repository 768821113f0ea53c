"""Benchmark the embedded simulator: batched render fps and end-to-end generation fps.

Run: ``python benchmarks/bench_sim.py [--repeats 7] [--houses 4] [--record [PATH]]``. Prints medians
over repeats (the machine may be shared; medians are steadier than means). One process, one core.
``--record`` writes the run's record (`records`): ``figures.render`` (per ``resolution`` and
``batch``: ``frames_per_s``), ``planning_steps_per_s`` per task, ``generation_frames_per_s`` and
``generation_s_per_house``.
"""
from __future__ import annotations

import argparse
import io
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from embodied_aux.sim.dataset import house_samples, resolve_settings
from embodied_aux.sim.experts import HouseTasks, build_world
from embodied_aux.sim.render import Renderer

sys.path.insert(0, str(Path(__file__).resolve().parent))
from records import add_record_option, recording  # noqa: E402


def _poses(nav, n: int, seed: int = 0) -> np.ndarray:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    return np.array([nav.world(nav.pose(int(s))) for s in rng.integers(nav.num_states, size=n)])


def bench_render(resolution: int, batch: int, repeats: int, houses: int) -> float:
    rates = []
    for h in range(houses):
        house, nav = build_world(0, h)
        r = Renderer(house, resolution=resolution)
        poses = _poses(nav, batch, h)
        r.render(poses)
        for _ in range(repeats):
            t = time.perf_counter()
            r.render(poses)
            rates.append(batch / (time.perf_counter() - t))
    return statistics.median(rates)


def bench_planning(repeats: int, houses: int) -> dict[str, float]:
    out: dict[str, list[float]] = {}
    for h in range(houses):
        house, nav = build_world(0, h)
        tasks = HouseTasks(house, nav)
        for task in ("explore", "objectnav", "leave_and_return"):
            for e in range(repeats):
                tasks._centre_dist = None  # count the explore BFS every time
                t = time.perf_counter()
                ep = tasks.episode(task, np.random.default_rng([h, e]))
                out.setdefault(task, []).append(len(ep.actions) / (time.perf_counter() - t))
    return {k: statistics.median(v) for k, v in out.items()}


def bench_generation(houses: int, resolution: int) -> tuple[float, float]:
    settings = resolve_settings("small", resolution=resolution)
    frames, secs = [], []
    for h in range(houses):
        t = time.perf_counter()
        samples = house_samples(settings, 100 + h, "train")
        secs.append(time.perf_counter() - t)
        n = sum(len(np.load(io.BytesIO(s["actions.npy"]))) for s in samples)
        frames.append(n)
    fps = [f / s for f, s in zip(frames, secs)]
    return statistics.median(fps), sum(secs) / len(secs)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--houses", type=int, default=4)
    add_record_option(p)
    a = p.parse_args(argv)
    with recording("bench_sim", argv, a.record) as rec:
        rec.figures["render"] = []
        for res, batch in ((64, 64), (64, 256), (64, 1), (224, 8), (224, 64)):
            fps = bench_render(res, batch, a.repeats, a.houses)
            rec.figures["render"].append({"resolution": res, "batch": batch, "frames_per_s": round(fps)})
            print(f"render {res}x{res} batch {batch:>3}: {fps:8.0f} frames/s")
        planning = bench_planning(a.repeats, a.houses)
        rec.figures["planning_steps_per_s"] = {task: round(fps) for task, fps in planning.items()}
        for task, fps in planning.items():
            print(f"planning {task:<17}: {fps:8.0f} steps/s (expert actions per second, BFS included)")
        fps, per_house = bench_generation(a.houses, 64)
        rec.figures.update({"generation_frames_per_s": round(fps), "generation_s_per_house": round(per_house, 3)})
        print(f"end-to-end generation 64x64: {fps:8.0f} frames/s per process (world + planning + rendering + encoding), "
              f"{per_house:.2f} s per house of the small preset")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
