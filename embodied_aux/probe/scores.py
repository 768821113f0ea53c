"""Per-episode scores of a k-step predictor on a test split, and the accuracies (with CIs) read off them.

The probe and the statistical baselines score the same steps of the same test episodes; both record,
per episode, how many scored steps they got right for each accuracy below (an `EpisodeScores`,
saved as ``episodes.npz`` beside the result), so that any two of them can be compared later with a
paired bootstrap over episodes (:mod:`embodied_aux.stats`).

Accuracies (the step subsets they are taken over):

- ``acc3``: exact k-step plan, every scored step (the reference study's metric, the headline);
- ``acc1``: first action of the plan, every scored step;
- ``acc3_nontrivial``: acc3 on the scored steps whose target is *not* the overall modal plan of the
  task's training split (`modal_plan`; ``move_ahead`` x k on our data, 53-57 % of the steps), so
  a predictor that always says "straight on" scores 0 here;
- ``acc3_<class>`` per plan class of the target (classes overlap; a plan may turn and end in done):
  ``forward`` (every action ``move_ahead``), ``turn`` (contains a rotation), ``back`` (contains
  ``move_back``), ``done`` (ends in ``done``).
"""
from __future__ import annotations

import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from embodied_aux.artifacts import ACCURACIES, PLAN_CLASSES
from embodied_aux.data.schema import DONE, Action
from embodied_aux.errors import UserError
from embodied_aux.probe.tasks import episode_score_mask
from embodied_aux.probe.vocab import IGNORE, KStepVocab, step_targets
from embodied_aux.stats import Interval, accuracy_ci

_TURNS = {int(Action.ROTATE_RIGHT), int(Action.SMALL_ROTATE_RIGHT), int(Action.ROTATE_LEFT), int(Action.SMALL_ROTATE_LEFT)}
SCORES_VERSION = 1

__all__ = ["ACCURACIES", "PLAN_CLASSES", "EpisodeScores", "EpisodeScorer", "episode_id", "modal_plan", "plan_class_masks"]


def episode_id(key: str) -> str:
    """The key that names a test episode across runs: ``<shard file>/<sample key>`` (the data
    layer's keys start with the shard's path, which differs between machines and copies)."""
    return "/".join(str(key).replace("\\", "/").split("/")[-2:])


def plan_class_masks(vocab: KStepVocab) -> dict[str, np.ndarray]:
    """bool [vocab.size] per plan class: which units belong to it.

    >>> m = plan_class_masks(KStepVocab(3))
    >>> v = KStepVocab(3)
    >>> [c for c in PLAN_CLASSES if m[c][v.index((0, 3, 7))]], [c for c in PLAN_CLASSES if m[c][v.index((0, 0, 0))]]
    (['turn', 'done'], ['forward'])
    """
    units = vocab.units
    return {
        "forward": np.array([all(a == int(Action.MOVE_AHEAD) for a in u) for u in units]),
        "turn": np.array([any(a in _TURNS for a in u) for u in units]),
        "back": np.array([int(Action.MOVE_BACK) in u for u in units]),
        "done": np.array([u[-1] == DONE for u in units]),
    }


def modal_plan(episodes: Iterable[tuple[Sequence[int], str, int | None]], vocab: KStepVocab) -> int:
    """The most frequent target unit over the scored steps of ``(actions, task, return_start)`` episodes
    (ties to the lowest unit, as the baselines break them)."""
    counts: Counter = Counter()
    for actions, task, return_start in episodes:
        targets = step_targets(actions, vocab, subdone="ignore")
        scored = episode_score_mask(task, len(targets), return_start) & (targets != IGNORE)
        counts.update(targets[scored].tolist())
    if not counts:
        raise UserError("no scored steps to find the modal plan of the training split on")
    best = max(counts.values())
    return min(u for u, c in counts.items() if c == best)


#: bump when `modal_plan`'s rule changes: plans recorded under another rule are not reused
MODAL_PLAN_VERSION = 1


def task_modal_plan(data_root: str | os.PathLike[str], task: str, vocab: KStepVocab, split: str = "train") -> int:
    """`modal_plan` of ``task``'s episodes in ``split`` of a dataset (actions only, no frames).

    Recorded in the dataset folder (`embodied_aux.data.memo`): every probe and baselines job of a
    study needs it, and reading every episode's actions cost a 30K-frame probe job about a tenth
    of its CPU time.
    """
    from embodied_aux.data.memo import folder_stamp, recall, remember
    from embodied_aux.probe.episodes import iter_episode_actions

    key = f"{task}/{split}/k{vocab.k}/v{MODAL_PLAN_VERSION}"
    before = folder_stamp(data_root)
    known = recall(data_root, "modal_plans", key)
    if isinstance(known, int) and 0 <= known < len(vocab):
        return known
    eps = [(e.actions, task, e.meta.get("return_start")) for e in iter_episode_actions(data_root, split, [task])]
    if not eps:
        raise UserError(f"{data_root}: no {task!r} episodes in split {split!r} to find the modal plan on")
    plan = modal_plan(eps, vocab)
    remember(data_root, "modal_plans", key, int(plan), since=before)
    return plan


@dataclass
class EpisodeScores:
    """Per test episode, ``correct[name]`` and ``scored[name]`` step counts of every accuracy in
    `ACCURACIES` (int arrays [E], episodes in ``keys`` order); ``modal_unit`` is the plan that
    ``acc3_nontrivial`` leaves out. Saved as ``episodes.npz``."""

    keys: list[str]
    correct: dict[str, np.ndarray]
    scored: dict[str, np.ndarray]
    modal_unit: int
    k: int = 3

    def __len__(self) -> int:
        return len(self.keys)

    def accuracy(self, name: str) -> float | None:
        s = int(self.scored[name].sum())
        return None if s == 0 else float(self.correct[name].sum()) / s

    def interval(self, name: str, **kwargs: Any) -> Interval | None:
        """Bootstrap CI over these episodes (:func:`embodied_aux.stats.accuracy_ci`)."""
        if not self.keys:
            return None
        return accuracy_ci(self.correct[name], self.scored[name], **kwargs)

    def summary(self) -> tuple[dict[str, float | None], dict[str, list[float]]]:
        """(value per accuracy, ``[low, high]`` per accuracy that has one)."""
        values: dict[str, float | None] = {}
        cis: dict[str, list[float]] = {}
        for name in ACCURACIES:
            ci = self.interval(name)
            values[name] = self.accuracy(name)
            if ci is not None:
                cis[name] = ci.to_list()
        return values, cis

    def aligned(self, keys: Sequence[str], where: str = "") -> EpisodeScores:
        """The same scores in the order of ``keys`` (another run's episodes); a missing episode is an error."""
        index = {k: i for i, k in enumerate(self.keys)}
        missing = [k for k in keys if k not in index]
        if missing or len(keys) != len(self.keys):
            raise UserError(f"{where or 'episode scores'}: not scored on the same test episodes "
                            f"({len(self.keys)} vs {len(keys)} episodes, e.g. {missing[:1] or sorted(set(self.keys) - set(keys))[:1]})")
        order = np.array([index[k] for k in keys], dtype=np.int64)
        return EpisodeScores(list(keys), {n: v[order] for n, v in self.correct.items()},
                             {n: v[order] for n, v in self.scored.items()}, self.modal_unit, self.k)

    def save(self, path: str | os.PathLike[str]) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, np.ndarray] = {"schema_version": np.array(SCORES_VERSION), "keys": np.array(self.keys, dtype=str),
                                         "modal_unit": np.array(self.modal_unit), "k": np.array(self.k)}
        for name in ACCURACIES:
            arrays[f"{name}.correct"] = self.correct[name].astype(np.int32)
            arrays[f"{name}.scored"] = self.scored[name].astype(np.int32)
        from embodied_aux.atomic import atomic_path

        with atomic_path(path, suffix=".npz", what="per-episode scores") as tmp:
            np.savez_compressed(tmp, **arrays)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> EpisodeScores:
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                version = int(z["schema_version"])
                if version != SCORES_VERSION:
                    raise UserError(f"{path}: episode scores schema_version {version} is not supported (this version reads {SCORES_VERSION})")
                return cls([str(k) for k in z["keys"]], {n: z[f"{n}.correct"].astype(np.int64) for n in ACCURACIES},
                           {n: z[f"{n}.scored"].astype(np.int64) for n in ACCURACIES}, int(z["modal_unit"]), int(z["k"]))
        except FileNotFoundError:
            raise UserError(f"{path}: not found") from None
        except (KeyError, ValueError, OSError) as exc:
            raise UserError(f"{path}: unreadable episode scores ({exc})") from None


@dataclass
class EpisodeScorer:
    """Accumulates `EpisodeScores` one episode at a time from its scored steps' (target, prediction) units."""

    vocab: KStepVocab
    modal_unit: int
    _keys: list[str] = field(default_factory=list)
    _rows: list[list[int]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._classes = plan_class_masks(self.vocab)
        self._first = self.vocab.first_action

    def add(self, key: str, targets: Any, preds: Any) -> None:
        """One episode: ``targets``/``preds`` are int unit indices of its scored steps only."""
        t = np.asarray(targets, dtype=np.int64)
        p = np.asarray(preds, dtype=np.int64)
        hit3 = t == p
        hit1 = self._first[t] == self._first[p]
        nontrivial = t != self.modal_unit
        row = [int(hit3.sum()), len(t), int(hit1.sum()), len(t), int(hit3[nontrivial].sum()), int(nontrivial.sum())]
        for c in PLAN_CLASSES:
            in_c = self._classes[c][t]
            row += [int(hit3[in_c].sum()), int(in_c.sum())]
        self._keys.append(episode_id(key))
        self._rows.append(row)

    def result(self) -> EpisodeScores:
        rows = np.array(self._rows, dtype=np.int64).reshape(-1, 2 * len(ACCURACIES))
        if len(set(self._keys)) != len(self._keys):
            dup = next(k for k in self._keys if self._keys.count(k) > 1)
            raise UserError(f"episode {dup!r} scored twice (two shards with the same file name and key?)")
        return EpisodeScores(list(self._keys), {n: rows[:, 2 * i] for i, n in enumerate(ACCURACIES)},
                             {n: rows[:, 2 * i + 1] for i, n in enumerate(ACCURACIES)}, self.modal_unit, self.vocab.k)
