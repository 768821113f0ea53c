"""Training throughput: the project's pretraining step against a plain PyTorch step, same batch, same run.

The plain step is what one would write by hand from DESIGN.md: 1x1 convs C->128->32 over the
padded batch, a 6-d previous-action embedding concatenated to O, ``nn.GRU(1574, 512)`` over the
padded batch, a linear head, masked cross-entropy, AdamW. The project's step is `PretrainModule`
with ``imitation`` (the same arithmetic; `embodied_aux.models.gru` says how it differs).
Both see the same batch of whole episodes (~64 steps, 2,048 real frames) and are timed
alternately, so the ratio is fair on a noisy machine: "ratio" is the medians' ratio, beside it
the median and range of the per-round ratios (how much the machine moved within the run).
Four settings: precomputed features and raw 64x64 frames (through the frozen ``random_conv``
backbone, no gradient), at C=128 and at C=2048 (CLIP RN50's channels).

"GFLOP" counts the matmuls and convolutions of one project step (forward and backward), "%peak"
is how near the best matmul rate of this process the whole step runs, and the last column, for
issue #14's targets (1.5x at C=128, 1.2x at C=2048, from features), how near that rate the step
would have to run to meet it (``embodied_aux.benchmarking``).

    python benchmarks/bench_train.py [--frames 2048] [--episode-len 64] [--repeats 5] [--channels 128 2048]
        [--inputs features frames] [--threads N] [--device cpu|cuda] [--profile]

"h/100M" is the hours the project's step would take for 100M frames (the GPU target: under one,
from features, with ``--device cuda``). ``--record [PATH]`` writes the run's record (`records`):
``figures.rows`` holds one entry per setting (``inputs``, ``channels``, ``plain_frames_per_s``,
``project_frames_per_s``, ``ratio``, ``round_median``/``round_low``/``round_high``, ``gflop``,
``peak_gflops``, ``share_of_peak``, ``target_needs``), what ``docs/performance.md`` renders.
"""
from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from torch import nn

from embodied_aux.benchmarking import MatmulPeak, interleaved_times, matmul_flops, pretrain_step, round_ratios
from embodied_aux.cpu_memory import configure_cpu_memory
from embodied_aux.data.batch import TrajectoryBatch
from embodied_aux.pretrain import PretrainModule

sys.path.insert(0, str(Path(__file__).resolve().parent))
from records import Recording, add_record_option, recording  # noqa: E402


def make_batch(frames: int, episode_len: int, *, channels: int | None = None, resolution: int = 64, seed: int = 0) -> TrajectoryBatch:
    """Whole episodes of normally distributed lengths summing to ``frames``: features (fp16) or frames."""
    rng = np.random.default_rng(seed)
    lengths: list[int] = []
    while sum(lengths) < frames:
        lengths.append(int(min(frames - sum(lengths), max(1, rng.normal(episode_len, episode_len / 4)))))
    episodes = []
    for i, n in enumerate(lengths):
        ep = {"actions": rng.integers(0, 8, n).astype(np.int8), "meta": {"task": "explore"}, "key": f"e{i}"}
        if channels is not None:
            ep["features"] = rng.standard_normal((n, channels, 7, 7)).astype(np.float16)
        else:
            ep["frames"] = rng.integers(0, 255, (n, resolution, resolution, 3), dtype=np.uint8)
        episodes.append(ep)
    return TrajectoryBatch.collate(episodes)


class PlainStep(nn.Module):
    """The hand-written reference: compressor, 6-d previous-action embedding, nn.GRU, head, all on the padded batch."""

    def __init__(self, in_channels: int, hidden: int = 512, embed: int = 6, num_actions: int = 8) -> None:
        super().__init__()
        self.compressor = nn.Sequential(nn.Conv2d(in_channels, 128, 1), nn.ReLU(), nn.Conv2d(128, 32, 1), nn.ReLU())
        self.embed = nn.Embedding(num_actions + 1, embed)
        self.gru = nn.GRU(32 * 49 + embed, hidden, batch_first=True)
        self.head = nn.Linear(hidden, num_actions)

    def forward(self, features: torch.Tensor, actions: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        b, t = features.shape[:2]
        obs = self.compressor(features.flatten(0, 1)).flatten(1).unflatten(0, (b, t))
        prev = torch.cat([torch.zeros_like(actions[:, :1]), (actions[:, :-1] + 1).clamp(min=0)], dim=1)
        beliefs, _ = self.gru(torch.cat([obs, self.embed(prev)], dim=-1))
        logits = self.head(beliefs)
        loss = nn.functional.cross_entropy(logits.flatten(0, 1), actions.clamp(min=0).flatten(), reduction="none")
        return (loss * mask.flatten()).sum() / mask.sum()


#: issue #14's targets for project / plain, from features, by C (1.2x at the very least at C=128)
TARGETS = {128: 1.5, 2048: 1.2}


def project_step(module: PretrainModule, batch: TrajectoryBatch) -> Callable[[], None]:
    """`embodied_aux.benchmarking.pretrain_step` (the bench step the study's utilization divides by) on ``batch``."""
    step = pretrain_step(module)
    return lambda: step(batch)


def plain_step(module: PretrainModule, plain: PlainStep, batch: TrajectoryBatch) -> Callable[[], None]:
    opt = torch.optim.AdamW(plain.parameters(), lr=3e-4)

    def step() -> None:
        features = module.features(batch)  # the same frozen backbone (or features), no gradient
        plain(features, batch.actions, batch.mask).backward()
        opt.step()
        opt.zero_grad(set_to_none=True)

    return step


#: issue #14's GPU target: 100M pretraining frames from precomputed features in under an hour
GPU_FRAMES = 100_000_000


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--loss", default="imitation")
    ap.add_argument("--frames", type=int, default=2048)
    ap.add_argument("--episode-len", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--channels", type=int, nargs="+", default=[128, 2048])
    ap.add_argument("--inputs", nargs="+", default=["features", "frames"], choices=["features", "frames"])
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's, one per core)")
    ap.add_argument("--device", default="cpu", help="cpu, or cuda on a GPU machine (the agent's GRU then runs cuDNN's packed path)")
    ap.add_argument("--profile", action="store_true", help="print torch.profiler's top ops of the project's step")
    add_record_option(ap)
    args = ap.parse_args(argv)
    try:
        device = torch.device(args.device)
    except RuntimeError as exc:
        ap.error(f"--device: {exc}")
    if device.type == "cuda" and not torch.cuda.is_available():
        ap.error(f"--device {args.device}: this torch sees no CUDA device (torch.cuda.is_available() is False)")
    memory = configure_cpu_memory()  # as the embodied-aux command does (embodied_aux.cpu_memory)
    if args.threads:
        torch.set_num_threads(args.threads)
    with recording("bench_train", argv, args.record) as rec:
        return _run(args, device, memory, rec)


def _run(args: argparse.Namespace, device: torch.device, memory: Any, rec: Recording) -> int:
    rec.figures["rows"] = rows = []
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)

    def timed(step: Callable[[], None]) -> Callable[[int], None]:
        def run(i: int) -> None:
            step()
            sync()  # a CUDA step is done when the device says so

        return run

    peak = MatmulPeak(device=device)  # sampled in every round; each row's figures use the best so far
    print(f"device={device} threads={torch.get_num_threads()} {memory} loss={args.loss} frames={args.frames} episode_len~{args.episode_len}")
    print(f"{'input':<9} {'C':>5} {'B':>3} {'T':>4} {'plain f/s':>10} {'project f/s':>12} {'ratio':>6} "
          f"{'ratio per round (median, range)':>32} {'GFLOP':>6} {'peak GFLOP/s':>12} {'%peak':>6} {'h/100M':>7}  "
          "target: how near the peak it needs")
    for inputs in args.inputs:
        for c in args.channels:
            torch.manual_seed(0)
            batch = make_batch(args.frames, args.episode_len, channels=c if inputs == "features" else None).to(device)
            backbone = ("precomputed", {"channels": c}) if inputs == "features" else ("random_conv", {"channels": c})
            module = PretrainModule(loss_name=args.loss, backbone=backbone[0], backbone_args=backbone[1]).train().to(device)
            plain = PlainStep(c).train().to(device)
            steps = {"plain": plain_step(module, plain, batch), "project": project_step(module, batch)}
            times = interleaved_times({**{name: timed(step) for name, step in steps.items()}, "peak": peak}, args.repeats)
            med = {name: statistics.median(times[name]) for name in steps}
            mid, low, high = round_ratios(times["plain"], times["project"])
            flops = matmul_flops(steps["project"])  # one untimed call
            floor = flops / peak.best  # the project step's matmuls at the peak
            bound = TARGETS.get(c) if inputs == "features" else None
            # to be `bound` x the plain step the project step may take plain / bound: how near the peak is that?
            target = f"{bound:g}x: {floor / (med['plain'] / bound):.0%}" if bound else "-"
            n = batch.num_frames
            rows.append({"inputs": inputs, "channels": c, "plain_frames_per_s": round(n / med["plain"]),
                         "project_frames_per_s": round(n / med["project"]), "ratio": round(med["plain"] / med["project"], 3),
                         "round_median": round(mid, 3), "round_low": round(low, 3), "round_high": round(high, 3),
                         "gflop": round(flops / 1e9, 2), "peak_gflops": round(peak.best / 1e9, 1),
                         "share_of_peak": round(floor / med["project"], 3),
                         "target_needs": round(floor / (med["plain"] / bound), 3) if bound else None})
            print(f"{inputs:<9} {c:>5} {batch.batch_size:>3} {batch.max_len:>4} {n / med['plain']:>10,.0f} {n / med['project']:>12,.0f} "
                  f"{med['plain'] / med['project']:>5.2f}x {mid:>16.2f}x ({low:.2f}-{high:.2f}x) {flops / 1e9:>6.1f} {peak.best / 1e9:>12.0f} "
                  f"{floor / med['project']:>6.0%} {GPU_FRAMES / (n / med['project']) / 3600:>7.1f}  {target}")
            if args.profile:
                from torch.profiler import ProfilerActivity, profile

                step = project_step(module, batch)
                activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if device.type == "cuda" else [])
                with profile(activities=activities) as prof:
                    for _ in range(3):
                        step()
                    sync()
                print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=15))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
