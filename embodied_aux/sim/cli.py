"""``embodied-aux make-data`` and ``embodied-aux preview``.

Both parse with argparse; a bad option raises `UserError`, which the top-level CLI prints as one
line (exit status 2).
"""
from __future__ import annotations

import argparse
import os
import sys
from typing import NoReturn, Sequence

from embodied_aux.data import schema
from embodied_aux.errors import UserError

__all__ = ["make_data_main", "preview_main"]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise UserError(message)


def _make_data_parser() -> _Parser:
    from embodied_aux.sim.dataset import PRESETS

    p = _Parser(prog="embodied-aux make-data", description="Generate a trajectory dataset with the embedded house simulator.")
    p.add_argument("--preset", default="small", help=f"dataset shape: {', '.join(PRESETS)} (default small)")
    p.add_argument("--out", required=True, help="output directory (created; resumable)")
    p.add_argument("--tasks", default=None, help="comma-separated tasks (default explore,objectnav,leave_and_return; also random_walk)")
    p.add_argument("--houses", type=int, default=None, help="total houses, split 80/10/10 (default: the preset's)")
    p.add_argument("--episodes-per-house", type=int, default=None, help="episodes per house and task (default: the preset's)")
    p.add_argument("--resolution", type=int, default=None, help="frame side in pixels (default 64)")
    p.add_argument("--workers", type=int, default=0, help="worker processes (default 0 = one per CPU, at most 4)")
    p.add_argument("--seed", type=int, default=0, help="generation seed (same seed, same bytes)")
    p.add_argument("--random-walk-length", type=int, default=64, help="steps of a random_walk episode, done included")
    p.add_argument("--houses-per-shard", type=int, default=None, help="houses per shard (default: the preset's)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def make_data_main(argv: Sequence[str]) -> int:
    """Entry point of ``embodied-aux make-data``."""
    from embodied_aux.sim.dataset import make_dataset, resolve_settings

    args = _make_data_parser().parse_args(list(argv))
    tasks = None if args.tasks is None else [t.strip() for t in args.tasks.split(",") if t.strip()]
    settings = resolve_settings(args.preset, seed=args.seed, houses=args.houses, episodes_per_house=args.episodes_per_house,
                                resolution=args.resolution, tasks=tasks, random_walk_length=args.random_walk_length,
                                houses_per_shard=args.houses_per_shard)
    if args.workers < 0:
        raise UserError(f"--workers: must be 0 (auto) or more, got {args.workers}")
    workers = args.workers or min(4, os.cpu_count() or 1)
    info = make_dataset(settings, args.out, workers=workers, progress=not args.no_progress)
    c = info["counts"]
    summary = ", ".join(f"{s}: {sum(v for k, v in c[s].items() if k != 'frames')} episodes / {c[s]['frames']} frames" for s in schema.SPLITS)
    print(f"wrote {args.out} ({summary})", file=sys.stderr)
    return 0


def preview_main(argv: Sequence[str]) -> int:
    """Entry point of ``embodied-aux preview``."""
    p = _Parser(prog="embodied-aux preview", description="Draw a house from above with an episode's path and frames.")
    p.add_argument("data", help="dataset directory")
    p.add_argument("--episode", default=None, help="sample key, e.g. h000000-e0000-explore (default: the first episode)")
    p.add_argument("--out", required=True, help="PNG file to write")
    p.add_argument("--frames", type=int, default=8, help="frames in the strip (default 8)")
    args = p.parse_args(list(argv))
    from embodied_aux.sim.preview import preview

    preview(args.data, args.out, episode=args.episode, n_frames=args.frames)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0
