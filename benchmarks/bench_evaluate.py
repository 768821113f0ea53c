"""Benchmark closed-loop evaluation: 200 ObjectNav episodes of `small`'s test split (20 houses).

Run: ``python benchmarks/bench_evaluate.py [--episodes 200] [--max_steps 200] [--threads 2]``.

No dataset on disk is needed: the episodes are rebuilt from `small`'s settings (as ``evaluate``
rebuilds them from dataset.json). The probe is a freshly initialised one (random_conv 128
channels, GRU 512, the demo's shape): its argmax rarely says ``done``, so nearly every episode
runs to ``--max_steps``, the worst case for time (a trained probe stops earlier). Prints, per
policy, wall time and CPU time of the process (world building included), episodes, frames
rendered and frames/s, and the load average: on a shared machine wall time measures the load,
CPU-s / threads is what the same work takes on idle cores. ``--record [PATH]`` writes the run's
record (`records`): ``figures.policies`` (per policy ``episodes``, ``frames``, ``wall_s``, ``cpu_s``,
``steps_per_episode``, ``success``, ``spl``) and ``load_average`` (before, after).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from records import add_record_option, recording  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--max_steps", type=int, default=200)
    ap.add_argument("--threads", type=int, default=2, help="torch intra-op threads (the target is 2 cores)")
    ap.add_argument("--policies", default="expert,probe")
    add_record_option(ap)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    with recording("bench_evaluate", argv, args.record) as rec:
        _run(args, rec.figures)
    return 0


def _run(args: argparse.Namespace, figures: dict[str, object]) -> None:

    from embodied_aux.evaluate.episodes import split_episodes
    from embodied_aux.evaluate.policies import ExpertPolicy, ProbePolicy
    from embodied_aux.evaluate.result import EvalResult
    from embodied_aux.evaluate.rollout import rollout
    from embodied_aux.probe.module import ProbeModule
    from embodied_aux.sim.dataset import resolve_settings
    from embodied_aux.sim.world import object_type_names

    settings = resolve_settings("small")
    before = os.getloadavg()
    policies: list[dict[str, object]] = []
    figures["policies"] = policies
    print(f"load average before: {' '.join(f'{x:.1f}' for x in os.getloadavg())}; cpus {os.cpu_count()}; torch threads {args.threads}")
    for name in args.policies.split(","):
        if name == "probe":
            module = ProbeModule(task="objectnav", end_to_end=True, num_object_types=len(object_type_names()), backbone="random_conv",
                                 backbone_args={"channels": 128}, hidden_size=512)
            policy = ProbePolicy(module)
        else:
            policy = ExpertPolicy()
        t, cpu = time.perf_counter(), time.process_time()
        outcomes, info = rollout(split_episodes(settings, "test", "objectnav", args.episodes), policy, args.max_steps, progress=False)
        wall, cpu = time.perf_counter() - t, time.process_time() - cpu
        res = EvalResult.from_outcomes(outcomes, task="objectnav", split="test", policy=name, mode="first_action",
                                       max_steps=args.max_steps, ckpt_path=None, data_root="")
        frames = info["frames"]
        print(f"{name:>7}: {len(outcomes)} episodes in {wall:.1f} s wall, {cpu:.1f} CPU-s (all threads); "
              f"{frames} frames rendered ({frames / wall:.0f} frames/s); steps {res.metric('steps'):.1f}/episode, "
              f"success {res.metric('success'):.3f}, SPL {res.metric('spl'):.3f}")
        policies.append({"policy": name, "episodes": len(outcomes), "frames": frames, "wall_s": round(wall, 1), "cpu_s": round(cpu, 1),
                         "steps_per_episode": round(res.metric("steps"), 1), "success": round(res.metric("success"), 3),
                         "spl": round(res.metric("spl"), 3)})
    figures["load_average"] = [round(before[0], 1), round(os.getloadavg()[0], 1)]
    print(f"load average after: {' '.join(f'{x:.1f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    raise SystemExit(main())
