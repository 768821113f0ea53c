"""Per-episode sums of a decoder's predictions, and the figures computed from them.

Every figure is a function of sums over steps (`embodied_aux.stats`, definition 9), so each test
episode contributes one vector of sums and the study's two-level bootstrap (seeds, then houses)
resamples episodes whole:

==========================  ==========================================  =============================
metric                      sums per episode                            figure
==========================  ==========================================  =============================
``r2`` (regression)         squared error, squared deviation from the   1 - sum(SSE) / sum(SST): the
                            *train* mean (all dimensions pooled)        share of the constant
                                                                        predictor's error removed
``error`` (regression)      error, steps                                mean error: metres (positions,
                                                                        distances), degrees (angles),
                                                                        steps, rooms
``balanced_accuracy``       correct and counted steps per class         mean recall over the classes
(classification, map)       (a map: its cells as two classes)           present
``iou`` (map)               cells predicted and visited/open, cells     sum(intersection) / sum(union)
                            predicted or visited/open                   over the cells scored
==========================  ==========================================  =============================

>>> r2 = STATISTICS["r2"]
>>> float(r2(np.array([1.0, 4.0])))  # SSE 1 of SST 4
0.75
>>> float(STATISTICS["balanced_accuracy"](np.array([3.0, 1.0, 4.0, 4.0])))  # recalls 3/4 and 1/4
0.5
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from embodied_aux.decode.targets import Target

__all__ = ["METRICS", "PRIMARY", "STATISTICS", "episode_sums", "metrics_of", "predict_classes"]


def _ratio_complement(s: np.ndarray) -> np.ndarray:
    return 1.0 - s[..., 0] / s[..., 1]


def _ratio(s: np.ndarray) -> np.ndarray:
    return s[..., 0] / s[..., 1]


def _balanced(s: np.ndarray) -> np.ndarray:
    k = s.shape[-1] // 2
    correct, count = s[..., :k], s[..., k:]
    with np.errstate(invalid="ignore", divide="ignore"):
        recall = np.where(count > 0, correct / np.where(count > 0, count, 1.0), np.nan)
    present = np.isfinite(recall)
    n = present.sum(axis=-1)
    total = np.where(present, recall, 0.0).sum(axis=-1)
    return np.where(n > 0, total / np.maximum(n, 1), np.nan)


#: metric name -> statistic of the summed vector (vectorised over leading axes)
STATISTICS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "r2": _ratio_complement, "error": _ratio, "balanced_accuracy": _balanced, "iou": _ratio,
}
#: the metrics of each kind of target, primary first
METRICS: dict[str, tuple[str, ...]] = {"regression": ("r2", "error"), "classification": ("balanced_accuracy",),
                                       "map": ("iou", "balanced_accuracy")}
PRIMARY: dict[str, str] = {kind: names[0] for kind, names in METRICS.items()}


def metrics_of(target: Target) -> tuple[str, ...]:
    return METRICS[target.kind]


def _angle(v: np.ndarray) -> np.ndarray:
    return np.degrees(np.arctan2(v[:, 0], v[:, 1]))


def _errors(target: Target, pred: np.ndarray, y: np.ndarray) -> np.ndarray:
    if target.error == "euclidean":
        return np.linalg.norm(pred - y, axis=1)
    if target.error == "angle":
        return np.abs((_angle(pred) - _angle(y) + 180.0) % 360.0 - 180.0)
    return np.abs(pred - y).sum(axis=1)


def predict_classes(target: Target, scores: np.ndarray) -> np.ndarray:
    """Class index [N] (classification: argmax of the scores) or cells [N, cells] (map: score > 0.5)."""
    if target.kind == "classification":
        return scores.argmax(axis=1)
    return scores > 0.5


def _per_episode(values: np.ndarray, episode: np.ndarray, n: int) -> np.ndarray:
    out = np.zeros((n, values.shape[1]))
    np.add.at(out, episode, values)
    return out


def episode_sums(target: Target, pred: np.ndarray, y: np.ndarray, valid: np.ndarray, episode: np.ndarray, n_episodes: int,
                 train_mean: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Per-episode sums [E, K] of every metric of ``target`` (module docstring).

    Args:
        pred: regression predictions [N, d]; classification class indices [N]; map cells bool [N, cells].
        y: the targets [N, d] (class index [N, 1], map cells [N, cells]).
        valid: bool [N] (map: [N, cells]), the steps (cells) scored.
        episode: int [N], the episode of each step; ``n_episodes`` of them.
        train_mean: the train split's mean target [d] (regression: R²'s reference).
    """
    out: dict[str, np.ndarray] = {}
    if target.kind == "regression":
        assert train_mean is not None
        rows = valid.astype(bool)
        sse = ((pred - y) ** 2).sum(axis=1)
        sst = ((y - train_mean[None, :]) ** 2).sum(axis=1)
        keep = rows.astype(np.float64)
        out["r2"] = _per_episode(np.stack([sse * keep, sst * keep], axis=1), episode, n_episodes)
        err = np.where(rows, _errors(target, pred, y), 0.0)
        out["error"] = _per_episode(np.stack([err, keep], axis=1), episode, n_episodes)
        return out
    if target.kind == "classification":
        truth = y[:, 0].astype(np.int64)
        k = target.classes
        rows = valid.astype(bool)
        onehot = np.zeros((len(truth), k))
        onehot[np.arange(len(truth)), np.clip(truth, 0, k - 1)] = 1.0
        onehot *= rows[:, None]
        correct = onehot * (pred == truth)[:, None]
        out["balanced_accuracy"] = _per_episode(np.concatenate([correct, onehot], axis=1), episode, n_episodes)
        return out
    truth, cells = y.astype(bool), valid.astype(bool)
    p = pred.astype(bool)
    inter = (p & truth & cells).sum(axis=1)
    union = ((p | truth) & cells).sum(axis=1)
    tp, tn = (p & truth & cells).sum(axis=1), (~p & ~truth & cells).sum(axis=1)
    pos, neg = (truth & cells).sum(axis=1), (~truth & cells).sum(axis=1)
    out["iou"] = _per_episode(np.stack([inter, union], axis=1).astype(np.float64), episode, n_episodes)
    out["balanced_accuracy"] = _per_episode(np.stack([tn, tp, neg, pos], axis=1).astype(np.float64), episode, n_episodes)
    return out
