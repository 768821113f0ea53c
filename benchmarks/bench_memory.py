"""What the process's memory settings (`embodied_aux.cpu_memory`) do to a training step.

Each configuration runs in its own process (glibc's settings are per process and cannot be undone),
and the processes alternate (A, B, A, B, ...) so that a change in the machine's load spreads over
both. Per objective it prints the medians of the project's training step (bench_train's batch and
step, precomputed features) in wall time, user and system CPU time and minor page faults, and the
processes' peak resident memory:

- ``huge``: huge pages only (PyTorch's THP_MEM_ALLOC_ENABLE=1; the setting before the heap one);
- ``huge+heap<32M``: huge pages, and glibc keeping 1 GiB of freed heap but serving blocks of 32 MB
  and more with mmap, as before `keep_freed_heap` turned mmap off (``MALLOC_TRIM_THRESHOLD_``,
  ``MALLOC_MMAP_THRESHOLD_`` in the child's environment);
- ``huge+heap``: huge pages and glibc serving everything from its kept heap (`configure_cpu_memory`,
  the default);
- ``neither``: 4 KB pages, glibc's defaults (with ``--all``).

Page faults and system time are the steady figures on a noisy machine: what the kernel spends
handing out fresh pages shows up there, whatever the wall clock does.

    .venv/bin/python benchmarks/bench_memory.py
    .venv/bin/python benchmarks/bench_memory.py --losses imitation pbl --rounds 3 --all

``--record [PATH]`` writes the run's record (`records`): ``figures.rows`` holds per objective and
memory mode ``frames_per_s``, ``wall_ms``, ``user_ms``, ``sys_ms``, ``faults`` and ``peak_mb``.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

from embodied_aux.cpu_memory import MMAP_ENV, THP_ENV, TRIM_ENV, TRIM_THRESHOLD, USER_MALLOC_ENVS

CHILD = r"""
import json, resource, sys, time
sys.path.insert(0, {bench_dir!r})
from embodied_aux import cpu_memory
mode = {mode!r}
if mode == "huge+heap":
    cpu_memory.configure_cpu_memory()
elif mode in ("huge", "huge+heap<32M"):
    cpu_memory.enable_huge_pages()
import torch
import bench_train
from embodied_aux.pretrain import PretrainModule
torch.manual_seed(0)
batch = bench_train.make_batch({frames}, 64, channels={channels})
module = PretrainModule(loss_name={loss!r}, loss_args={loss_args!r}, backbone="precomputed",
                        backbone_args={{"channels": {channels}}}).train()
step = bench_train.project_step(module, batch)
step(); step()
rows = []
for _ in range({steps}):
    r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
    step()
    wall, r1 = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_SELF)
    rows.append([wall, r1.ru_utime - r0.ru_utime, r1.ru_stime - r0.ru_stime, r1.ru_minflt - r0.ru_minflt])
print(json.dumps({{"frames": batch.num_frames, "rows": rows, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}}))
"""

sys.path.insert(0, str(Path(__file__).resolve().parent))
from records import add_record_option, recording  # noqa: E402

MODES = ("huge", "huge+heap<32M", "huge+heap")
LOSS_ARGS = {"cpca": {"horizon": 4}}


def run_child(mode: str, loss: str, channels: int, frames: int, steps: int) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in (THP_ENV, *USER_MALLOC_ENVS)}
    if mode == "huge+heap<32M":  # glibc reads these at the child's start
        env.update({TRIM_ENV: str(TRIM_THRESHOLD), MMAP_ENV: str(32 << 20)})
    if mode == "neither":
        env["THP_MEM_ALLOC_ENABLE"] = "0"
    code = CHILD.format(bench_dir=str(Path(__file__).resolve().parent), mode=mode, loss=loss, loss_args=LOSS_ARGS.get(loss, {}),
                        channels=channels, frames=frames, steps=steps)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=False)
    if done.returncode != 0:
        raise SystemExit(f"bench_memory: the {mode} run of {loss} failed:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--losses", nargs="+", default=["imitation", "cpca", "pbl", "hindsight_traj"])
    ap.add_argument("--channels", type=int, default=128)
    ap.add_argument("--frames", type=int, default=2048)
    ap.add_argument("--steps", type=int, default=5, help="timed steps per process")
    ap.add_argument("--rounds", type=int, default=2, help="processes per configuration, alternating")
    ap.add_argument("--all", action="store_true", help="also run without huge pages (glibc's defaults)")
    add_record_option(ap)
    args = ap.parse_args(argv)
    with recording("bench_memory", argv, args.record) as rec:
        rec.figures.update({"frames": args.frames, "channels": args.channels, "steps": args.steps, "rounds": args.rounds, "rows": []})
        _run(args, rec.figures["rows"])
    return 0


def _run(args: argparse.Namespace, recorded: list[dict[str, object]]) -> None:
    modes = (("neither",) if args.all else ()) + MODES
    print(f"C={args.channels} frames={args.frames}, {args.rounds} processes x {args.steps} steps per configuration, alternating")
    print(f"{'objective':<16} {'memory':<14} {'frames/s':>9} {'wall ms':>8} {'user ms':>8} {'sys ms':>7} {'faults':>7} {'peak MB':>8}")
    for loss in args.losses:
        rows: dict[str, list[list[float]]] = {m: [] for m in modes}
        peak: dict[str, float] = {m: 0.0 for m in modes}
        frames = 0
        for _ in range(args.rounds):
            for mode in modes:
                out = run_child(mode, loss, args.channels, args.frames, args.steps)
                rows[mode] += out["rows"]
                peak[mode] = max(peak[mode], out["peak_rss_mb"])
                frames = out["frames"]
        for mode in modes:
            wall, user, sys_, faults = (statistics.median(r[i] for r in rows[mode]) for i in range(4))
            print(f"{loss:<16} {mode:<14} {frames / wall:>9,.0f} {wall * 1e3:>8.0f} {user * 1e3:>8.0f} {sys_ * 1e3:>7.0f} {faults:>7.0f} {peak[mode]:>8,.0f}")
            recorded.append({"loss": loss, "mode": mode, "frames_per_s": round(frames / wall), "wall_ms": round(wall * 1e3),
                        "user_ms": round(user * 1e3), "sys_ms": round(sys_ * 1e3), "faults": round(faults), "peak_mb": round(peak[mode])})


if __name__ == "__main__":
    raise SystemExit(main())
