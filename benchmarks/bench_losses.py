"""Forward + backward time of every installed pretraining objective on one fixed batch.

Each objective is attached to the same agent (compressor, goal fusion when it supplies a goal, GRU
512) on the same batch of whole episodes with precomputed backbone features, and the time of one
training step without the optimiser (agent forward, ``goal``, objective forward, ``backward``) is
measured; the table prints the median over repeats, the median relative to ``imitation`` (the
cheapest possible objective: one linear readout) and frames per second.

    python benchmarks/bench_losses.py [--frames 1024] [--episode-len 64] [--channels 512] [--repeats 5]
                                      [--device cpu|cuda] [--only cpca,cpca_softmax] [--loss-args cpca:horizon=8]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time

import torch

from embodied_aux.data.batch import PAD_ACTION, TrajectoryBatch
from embodied_aux.data.schema import DONE
from embodied_aux.losses import AgentDims
from embodied_aux.losses.registry import load_all
from embodied_aux.models import PREV_ACTION_EMBED, Agent


def fixed_batch(frames: int, episode_len: int, channels: int, seed: int = 0) -> TrajectoryBatch:
    """Episodes of lengths around ``episode_len`` (one of length 1) totalling ``frames`` frames."""
    gen = torch.Generator().manual_seed(seed)
    lengths = [1]
    while sum(lengths) < frames:
        n = int(torch.randint(episode_len // 2, episode_len * 3 // 2 + 1, (1,), generator=gen))
        lengths.append(min(n, frames - sum(lengths)))
    lengths_t = torch.tensor(lengths)
    b, t = len(lengths), int(lengths_t.max())
    mask = torch.arange(t)[None, :] < lengths_t[:, None]
    actions = torch.randint(0, DONE, (b, t), generator=gen)
    actions[torch.arange(b), lengths_t - 1] = DONE
    features = torch.relu(torch.randn(b, t, channels, 7, 7, generator=gen)) * mask[:, :, None, None, None]
    return TrajectoryBatch(actions=actions.masked_fill(~mask, PAD_ACTION), lengths=lengths_t, mask=mask, features=features)


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_loss(cls: type, kwargs: dict, batch: TrajectoryBatch, channels: int, hidden: int, repeats: int, device: torch.device) -> list[float]:
    torch.manual_seed(0)
    loss = cls(**kwargs)
    agent = Agent(channels, goal_dim=loss.goal_dim, hidden_size=hidden, prev_action_embed=PREV_ACTION_EMBED).to(device)
    loss.build(AgentDims(feature_channels=channels, obs_dim=agent.obs_dim, belief_dim=hidden))
    loss.to(device)
    batch = batch.to(device)
    times = []
    for i in range(repeats + 1):  # the first run warms up kernels and allocator
        generator = torch.Generator(device=device).manual_seed(i)
        agent.zero_grad(set_to_none=True)
        loss.zero_grad(set_to_none=True)
        sync(device)
        start = time.perf_counter()
        goal_fn = (lambda obs, mask: loss.goal(obs, mask, batch, generator)) if loss.goal_dim else None
        out = agent(batch.features, batch.lengths, batch.mask, goal_fn, actions=batch.actions)
        result = loss(out, batch, generator)
        result["loss"].backward()
        loss.after_optimizer_step(agent)  # part of a training step (pbl's EMA update; a no-op for most)
        sync(device)
        if i:
            times.append(time.perf_counter() - start)
    return times


def parse_loss_args(items: list[str]) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for item in items:
        name, _, assignments = item.partition(":")
        for pair in filter(None, assignments.split(",")):
            key, _, value = pair.partition("=")
            out.setdefault(name, {})[key] = int(value) if value.lstrip("-").isdigit() else float(value) if "." in value else value
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1024, help="real frames in the batch")
    parser.add_argument("--episode-len", type=int, default=64)
    parser.add_argument("--channels", type=int, default=512, help="backbone feature channels C (2048 for CLIP RN50)")
    parser.add_argument("--hidden", type=int, default=512, help="GRU belief size")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--only", default="", help="comma-separated objective names (default: every installed one)")
    parser.add_argument("--loss-args", nargs="*", default=[], help="NAME:key=value,key=value")
    args = parser.parse_args(argv)
    device = torch.device(args.device)
    loaded, errors = load_all()
    for name, err in errors.items():
        print(f"skipping broken plugin {name}: {err}", file=sys.stderr)
    names = [n for n in (args.only.split(",") if args.only else sorted(loaded)) if n]
    extra = parse_loss_args(args.loss_args)
    batch = fixed_batch(args.frames, args.episode_len, args.channels)
    print(f"# device={device} torch={torch.__version__} threads={torch.get_num_threads()} episodes={batch.batch_size} "
          f"T={batch.max_len} frames={batch.num_frames} C={args.channels} hidden={args.hidden} repeats={args.repeats}")
    medians: dict[str, float] = {}
    for name in names:
        times = time_loss(loaded[name], extra.get(name, {}), batch, args.channels, args.hidden, args.repeats, device)
        medians[name] = statistics.median(times)
    base = medians.get("imitation")
    print(f"{'loss':<18} {'median ms':>10} {'x imitation':>12} {'frames/s':>10}")
    for name in names:
        rel = f"{medians[name] / base:.2f}" if base else "-"
        print(f"{name:<18} {medians[name] * 1e3:>10.1f} {rel:>12} {batch.num_frames / medians[name]:>10.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
