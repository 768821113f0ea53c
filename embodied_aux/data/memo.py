"""Facts about a dataset folder, recorded in it for later processes: checked once, read many times.

Every study job opens the dataset it trains on, and some facts about it cost a pass over every
shard's tar headers: that it matches its ``dataset.json`` (`embodied_aux.data.validate`), where each
episode's members lie (`embodied_aux.data.index.index_shards`), a task's modal plan
(`embodied_aux.probe.scores.task_modal_plan`). Both are functions of the files alone, so
the first process records the answer in ``ROOT/.memo-NAME.json`` with the folder's stamp (names,
sizes and mtimes of ``dataset.json`` and the shards), and a later one reads it back while the stamp
is unchanged. A changed, added or removed file changes the stamp, and with it every recorded fact
is forgotten. Recording is best effort: a read-only folder or a full disk only means computing again.

>>> import tempfile, pathlib
>>> root = pathlib.Path(tempfile.mkdtemp()); _ = (root / "dataset.json").write_text("{}")
>>> recall(root, "demo", "answer") is None
True
>>> remember(root, "demo", "answer", 42); recall(root, "demo", "answer")
42
>>> _ = (root / "train-000000.tar").write_bytes(b"x"); recall(root, "demo", "answer") is None
True
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from embodied_aux.data import schema

__all__ = ["folder_stamp", "memo_path", "recall", "recall_all", "remember", "remember_all"]


def folder_stamp(root: str | os.PathLike[str]) -> list[list[Any]] | None:
    """``[[name, size, mtime_ns], ...]`` of ``dataset.json`` and every shard; None when one is missing."""
    root = Path(root)
    stamp = []
    for f in [root / schema.DATASET_JSON, *sorted(root.glob("*.tar"))]:
        try:
            st = f.stat()
        except OSError:
            return None
        stamp.append([f.name, int(st.st_size), int(st.st_mtime_ns)])
    return stamp


def memo_path(root: str | os.PathLike[str], name: str) -> Path:
    return Path(root) / f".memo-{name}.json"


def _read(root: Path, name: str, stamp: list[list[Any]] | None) -> dict[str, Any]:
    if stamp is None:
        return {}
    try:
        rec = json.loads(memo_path(root, name).read_text())
    except (OSError, ValueError):
        return {}
    if not isinstance(rec, dict) or rec.get("files") != stamp or not isinstance(rec.get("facts"), dict):
        return {}
    return rec["facts"]


def recall(root: str | os.PathLike[str], name: str, key: str) -> Any | None:
    """The fact ``key`` recorded under ``name`` for the folder as it is now; None when there is none."""
    root = Path(root)
    return _read(root, name, folder_stamp(root)).get(key)


def remember(root: str | os.PathLike[str], name: str, key: str, value: Any, since: list[list[Any]] | None = None) -> None:
    """Record ``key = value`` (JSON) under ``name`` for the folder as it is now, beside what is recorded.

    ``since``: the `folder_stamp` taken before ``value`` was computed; when a file changed meanwhile,
    nothing is recorded (the value may describe neither version).
    """
    remember_all(root, name, {key: value}, since)


def recall_all(root: str | os.PathLike[str], name: str) -> dict[str, Any]:
    """Every fact recorded under ``name`` for the folder as it is now (empty when none is)."""
    root = Path(root)
    return dict(_read(root, name, folder_stamp(root)))


def remember_all(root: str | os.PathLike[str], name: str, facts: dict[str, Any], since: list[list[Any]] | None = None) -> None:
    """`remember` for several facts in one write."""
    from embodied_aux.atomic import atomic_write_text

    root = Path(root)
    stamp = folder_stamp(root)
    if not facts or stamp is None or (since is not None and since != stamp):
        return
    facts = _read(root, name, stamp) | facts
    try:
        atomic_write_text(memo_path(root, name), json.dumps({"files": stamp, "facts": facts}, sort_keys=True) + "\n")
    except Exception:  # noqa: BLE001 (an optimisation: never the reason a command fails)
        pass
