"""Preview picture of an episode: the house from above plus a strip of its first-person frames.

The house is rebuilt from the dataset's seed and the episode's house index (generation is a pure
function of the two), so the picture needs nothing but the dataset folder.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from embodied_aux.data import schema
from embodied_aux.data.shards import iter_shard, list_shards, read_dataset_info
from embodied_aux.errors import UserError

__all__ = ["preview", "find_episode"]

_ROOM_COLOURS = ["#f4d9a6", "#c9e7c1", "#c8d4f2", "#bfe9ef", "#e3d0ef", "#eee3c8", "#f2c7bb", "#f7f1a8"]


def find_episode(root: str | os.PathLike[str], key: str | None) -> dict[str, Any]:
    """The decoded episode with sample ``key`` (or the first one of the first shard)."""
    for split in ("train", "val", "test"):
        for shard in list_shards(root, split):
            for sample in iter_shard(shard):
                if key is None or sample["key"].rsplit("/", 1)[-1] == key:
                    return sample
    raise UserError(f"--episode: no episode {key!r} in {root}" if key else f"{root}: the dataset holds no episodes")


def preview(root: str | os.PathLike[str], out: str | os.PathLike[str], episode: str | None = None, n_frames: int = 8) -> Path:
    """Write the preview PNG of ``episode`` of the dataset at ``root``; returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    from embodied_aux.sim.experts import build_world
    from embodied_aux.sim.world import CELL, OBJECT_TYPES, ROOM_TYPES

    info = read_dataset_info(root)
    out = Path(out)
    if out.suffix.lower() != ".png":
        raise UserError(f"--out: {out} must end in .png")
    if not out.parent.exists():
        raise UserError(f"--out: folder {out.parent} does not exist")
    if n_frames < 1:
        raise UserError(f"--frames: must be at least 1, got {n_frames}")
    sample = find_episode(root, episode)
    meta, frames = sample["meta"], sample.get("frames")
    house, nav = build_world(int(info["generator"]["seed"]), int(meta["house"]))
    nx, nz = house.wall.shape
    fig = plt.figure(figsize=(10, 8.2))
    ax = fig.add_axes((0.03, 0.27, 0.94, 0.66))
    ax.set_aspect("equal")
    for room in house.rooms:
        x0, z0, x1, z1 = room.rect
        ax.add_patch(Rectangle(((x0 + 1) * CELL, (z0 + 1) * CELL), (x1 - x0 - 1) * CELL, (z1 - z0 - 1) * CELL,
                               color=_ROOM_COLOURS[room.type % len(_ROOM_COLOURS)], zorder=0))
        ax.text(room.centre[0], room.centre[1] + 0.45, ROOM_TYPES[room.type].replace("_", " "), ha="center",
                fontsize=8, color="#555555", zorder=4)
    wx, wz = np.nonzero(house.wall)
    for x, z in zip(wx, wz):
        ax.add_patch(Rectangle((x * CELL, z * CELL), CELL, CELL, color="#333333", lw=0, zorder=1))
    goal = meta.get("goal_object")
    for o in house.objects:
        c = np.asarray(OBJECT_TYPES[o.type].colour) / 255
        is_goal = goal is not None and o.type == goal
        ax.add_patch(Rectangle((o.x - o.w / 2, o.z - o.d / 2), o.w, o.d, facecolor=c, edgecolor="red" if is_goal else "black",
                               lw=2.5 if is_goal else 0.5, zorder=2))
        if is_goal or o.w * o.d > 0.6:
            ax.text(o.x, o.z, OBJECT_TYPES[o.type].name.replace("_", " "), ha="center", va="center", fontsize=6, zorder=5,
                    color="red" if is_goal else "black")
    poses = np.asarray(meta["poses"], dtype=float)
    ax.plot(poses[:, 0], poses[:, 1], "-", color="#1f4fd1", lw=1.8, zorder=6, label="path")
    ax.plot(*poses[0, :2], "o", color="#1f4fd1", ms=8, zorder=7, label="start")
    end = poses[-1]
    ax.arrow(end[0], end[1], 0.35 * np.sin(np.radians(end[2])), 0.35 * np.cos(np.radians(end[2])), width=0.05,
             color="#1f4fd1", zorder=7)
    task = meta["task"]
    if task == "explore":
        c = np.asarray(meta["room_centres"])
        ax.plot(c[:, 0], c[:, 1], "*", color="#d18f1f", ms=14, zorder=7, label="room centres")
        for k, r in enumerate(meta["room_order"]):
            ax.text(c[r, 0] + 0.15, c[r, 1] - 0.3, str(k + 1), fontsize=9, color="#a0670c", zorder=8)
    elif task == "leave_and_return":
        a, b = meta["a_position"], meta["b_position"]
        ax.plot(*a, "s", color="green", ms=10, zorder=7, label="A")
        ax.plot(*b, "D", color="purple", ms=10, zorder=7, label="B")
        rs = meta["return_start"]
        ax.plot(poses[rs:, 0], poses[rs:, 1], "--", color="#c2185b", lw=1.6, zorder=6, label="return")
    ax.set_xlim(-0.2, nx * CELL + 0.2)
    ax.set_ylim(-0.2, nz * CELL + 0.2)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    title = f"{sample['key'].rsplit('/', 1)[-1]}  ({task}, {len(poses)} steps"
    title += f", goal: {meta['goal_object_name']})" if meta.get("goal_object_name") else ")"
    ax.set_title(title, fontsize=10)
    if frames is not None:
        idx = np.unique(np.linspace(0, len(frames) - 1, min(n_frames, len(frames))).round().astype(int))
        width = 0.94 / len(idx)
        for j, t in enumerate(idx):
            fax = fig.add_axes((0.03 + j * width, 0.02, width * 0.96, 0.2))
            fax.imshow(frames[t], interpolation="nearest")
            fax.set_axis_off()
            fax.set_title(f"t={t} {schema.ACTION_NAMES[int(sample['actions'][t])]}", fontsize=6)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
