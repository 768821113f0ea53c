"""The trajectory format in one place: action names and order, tasks, splits, sample keys.

Index order of :data:`ACTION_NAMES` is part of the on-disk format (``actions.npy`` holds these
indices). Everything else in the package imports the names from here.
"""
from __future__ import annotations

from enum import IntEnum

FORMAT_VERSION = 1

ACTION_NAMES: tuple[str, ...] = (
    "move_ahead",
    "rotate_right",
    "small_rotate_right",
    "rotate_left",
    "small_rotate_left",
    "move_back",
    "subdone",
    "done",
)


class Action(IntEnum):
    MOVE_AHEAD = 0
    ROTATE_RIGHT = 1
    SMALL_ROTATE_RIGHT = 2
    ROTATE_LEFT = 3
    SMALL_ROTATE_LEFT = 4
    MOVE_BACK = 5
    SUBDONE = 6
    DONE = 7


NUM_ACTIONS = len(ACTION_NAMES)
#: The six movement actions (``subdone`` and ``done`` excluded), in index order.
MOVE_ACTIONS: tuple[int, ...] = tuple(range(6))
SUBDONE = int(Action.SUBDONE)
DONE = int(Action.DONE)

MOVE_STEP_M = 0.25
ROTATE_DEG = 90
SMALL_ROTATE_DEG = 30

TASKS: tuple[str, ...] = ("explore", "objectnav", "leave_and_return", "random_walk")
SPLITS: tuple[str, ...] = ("train", "val", "test")

#: Whitelisted keys of one WebDataset sample (one episode). Nothing else is decoded.
ACTIONS_KEY = "actions.npy"  # int8 [T]
FRAMES_KEY = "frames.npy"  # uint8 [T, H, W, 3]
FRAMES_COMPRESSED_KEY = "frames.npz"  # see embodied_aux.data.codec
FEATURES_KEY = "features.npy"  # float16 [T, C, 7, 7]
META_KEY = "meta.json"
SAMPLE_KEYS: tuple[str, ...] = (ACTIONS_KEY, FRAMES_KEY, FRAMES_COMPRESSED_KEY, FEATURES_KEY, META_KEY)

DATASET_JSON = "dataset.json"
FEATURE_GRID = 7  # backbone features are [C, 7, 7]


def shard_name(split: str, index: int) -> str:
    """File name of shard ``index`` of ``split``: ``SPLIT-NNNNNN.tar``."""
    return f"{split}-{index:06d}.tar"
