"""Training throughput: frames per second of one pretraining step (forward + backward + AdamW).

Prints the median over repeated steps on a fixed batch of whole episodes shaped like the `small`
config (frame cap 2048, 64x64 frames, random_conv backbone, GRU 512), and the fraction of a plain
matmul's FLOP rate, measured in the same run, that the step achieves.

    python benchmarks/bench_train.py [--loss imitation] [--frames 2048] [--episode-len 100] [--repeats 7]
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from embodied_aux.data.batch import TrajectoryBatch
from embodied_aux.pretrain import PretrainModule


def make_batch(frames: int, episode_len: int, resolution: int, seed: int = 0) -> TrajectoryBatch:
    rng = np.random.default_rng(seed)
    lengths = []
    while sum(lengths) < frames:
        lengths.append(int(min(frames - sum(lengths), max(1, rng.normal(episode_len, episode_len / 4)))))
    episodes = [
        {"actions": rng.integers(0, 8, n).astype(np.int8),
         "frames": rng.integers(0, 255, (n, resolution, resolution, 3), dtype=np.uint8),
         "meta": {"task": "explore"}, "key": f"e{i}"}
        for i, n in enumerate(lengths)
    ]
    return TrajectoryBatch.collate(episodes)


def step_flops(module: PretrainModule, batch: TrajectoryBatch) -> float:
    """Multiply-adds x 2 x 3 (forward + backward) of compressor and GRU on the real frames."""
    n = batch.num_frames
    agent = module.agent
    c = agent.in_channels
    comp = 49 * (c * 128 + 128 * 32)
    h, d = agent.hidden_size, agent.obs_dim
    gru = 3 * (d * h + h * h)
    return 2.0 * 3.0 * n * (comp + gru)


def matmul_flops_per_s(size: int = 1024, repeats: int = 10) -> float:
    a, b = torch.randn(size, size), torch.randn(size, size)
    a @ b
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t)
    return 2.0 * size**3 / statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--loss", default="imitation")
    ap.add_argument("--frames", type=int, default=2048)
    ap.add_argument("--episode-len", type=int, default=100)
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()

    torch.manual_seed(0)
    module = PretrainModule(loss_name=args.loss, backbone="random_conv", backbone_args={"channels": 128}).train()
    opt = module.configure_optimizers()
    batch = make_batch(args.frames, args.episode_len, args.resolution)
    gen = torch.Generator().manual_seed(0)

    def step() -> tuple[float, float]:
        t0 = time.perf_counter()
        with torch.no_grad():
            module.features(batch)
        t1 = time.perf_counter()
        _, result = module(batch, gen)
        result["loss"].backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
        return t1 - t0, time.perf_counter() - t0

    step()  # warm-up
    backbone_s, total_s = zip(*(step() for _ in range(args.repeats)))
    med = statistics.median(total_s)
    peak = matmul_flops_per_s()
    achieved = step_flops(module, batch) / (med - statistics.median(backbone_s))
    print(f"threads={torch.get_num_threads()} loss={args.loss} batch: {batch.batch_size} episodes, {batch.num_frames} frames, T={batch.max_len}")
    print(f"step median {med * 1e3:.0f} ms (backbone {statistics.median(backbone_s) * 1e3:.0f} ms) -> {batch.num_frames / med:,.0f} frames/s")
    print(f"matmul 1024^2: {peak / 1e9:.1f} GFLOP/s; agent fwd+bwd: {achieved / 1e9:.1f} GFLOP/s = {achieved / peak:.1%} of matmul")


if __name__ == "__main__":
    main()
