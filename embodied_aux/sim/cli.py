"""``embodied-aux make-data`` and ``embodied-aux preview``.

Both parse with jsonargparse in the spelling of every subcommand (`embodied_aux.options`):
``--episodes_per_house``, ``--data.root``, ``--progress=false``; the older spellings
(``--episodes-per-house``, ``--no_progress``/``--no-progress``) and ``preview``'s positional DATASET are
still accepted. A bad option raises
`OptionError`, which the top-level CLI prints as one line (exit status 2).
"""
from __future__ import annotations

import os
from typing import Literal, Sequence

from embodied_aux.data import schema
from embodied_aux.errors import UserError
from embodied_aux.options import OptionParser, add_option, add_progress, add_tasks, dataset_root, tasks_from

__all__ = ["make_data_main", "make_data_parser", "preview_main", "preview_parser"]


def make_data_parser() -> OptionParser:
    from embodied_aux.sim.dataset import PRESETS

    p = OptionParser(prog="embodied-aux make-data", description="Generate a trajectory dataset with the embedded house simulator.")
    add_option(p, "--preset", type=Literal[tuple(PRESETS)], default="small", help="dataset shape")  # type: ignore[misc]
    add_option(p, "--out", type=str, required=True, help="output folder (created; resumable)")
    add_tasks(p, schema.TASKS, None, help="tasks (default explore,objectnav,leave_and_return)")
    add_option(p, "--houses", type=int | None, default=None, help="total houses, split 80/10/10 (default: the preset's)")
    add_option(p, "--episodes_per_house", "--episodes-per-house", type=int | None, default=None,
               help="episodes per house and task (default: the preset's)")
    add_option(p, "--resolution", type=int | None, default=None, help="frame side in pixels (default: the preset's, 64)")
    add_option(p, "--workers", type=int, default=0, help="worker processes (0 = one per CPU, at most 4)")
    add_option(p, "--seed", type=int, default=0, help="generation seed (same seed, same bytes)")
    add_option(p, "--random_walk_length", "--random-walk-length", type=int, default=64,
               help="steps of a random_walk episode, done included")
    add_option(p, "--houses_per_shard", "--houses-per-shard", type=int | None, default=None,
               help="houses per shard (default: the preset's)")
    add_progress(p, help="show a progress bar of the shards")
    return p


def make_data_main(argv: Sequence[str]) -> int:
    """Entry point of ``embodied-aux make-data``."""
    from embodied_aux.sim.dataset import make_dataset, resolve_settings

    args = make_data_parser().parse_args(list(argv))
    settings = resolve_settings(args.preset, seed=args.seed, houses=args.houses, episodes_per_house=args.episodes_per_house,
                                resolution=args.resolution, tasks=tasks_from(args.tasks, schema.TASKS),
                                random_walk_length=args.random_walk_length, houses_per_shard=args.houses_per_shard)
    if args.workers < 0:
        raise UserError(f"--workers: must be 0 (auto) or more, got {args.workers}")
    workers = args.workers or min(4, os.cpu_count() or 1)
    info = make_dataset(settings, args.out, workers=workers, progress=args.progress)
    c = info["counts"]
    summary = ", ".join(f"{s}: {sum(v for k, v in c[s].items() if k != 'frames')} episodes / {c[s]['frames']} frames" for s in schema.SPLITS)
    print(f"embodied-aux make-data: wrote {args.out} ({summary})")
    return 0


def preview_parser() -> OptionParser:
    p = OptionParser(prog="embodied-aux preview", description="Draw a house from above with an episode's path and frames.")
    add_option(p, "dataset", metavar="DATASET", type=str | None, nargs="?", default=None,
               help="dataset directory (or --data.root)")
    add_option(p, "--data.root", type=str | None, default=None, help="dataset directory")
    add_option(p, "--episode", type=str | None, default=None,
               help="sample key, e.g. h000000-e0000-explore (default: the first episode)")
    add_option(p, "--out", type=str, required=True,
               help="folder to write the PNG into (EPISODE.png, or preview.png for the first episode; created); "
                    "a path ending in .png names the file itself")
    add_option(p, "--frames", type=int, default=8, help="frames in the strip")
    return p


def preview_main(argv: Sequence[str]) -> int:
    """Entry point of ``embodied-aux preview``."""
    args = preview_parser().parse_args(list(argv))
    root = dataset_root(args.data.root, args.dataset, "embodied-aux preview")
    from pathlib import Path

    from embodied_aux.sim.preview import preview

    out = Path(args.out)
    if out.suffix.lower() != ".png":
        out.mkdir(parents=True, exist_ok=True)
        out = out / f"{args.episode or 'preview'}.png"
    preview(root, out, episode=args.episode, n_frames=args.frames)
    print(f"embodied-aux preview: wrote {out}")
    return 0
