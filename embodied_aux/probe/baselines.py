"""Statistical ("blind") baselines of the k-step probe (Li & Weihs 2023, "Baselines").

They see no frames, only the expert's own previous actions in the episode:

- ``move_ahead``: always k move-aheads (unit 0).
- ``modal|A``: the k-step plan that most often follows the previous action.
- ``modal|T``: the k-step plan that most often follows the previous k actions ("triplet" for k=3).

Conditional frequencies are counted on the pretraining *exploration* trajectories (task
``explore``, train split) and the baselines are scored on the downstream tasks' evaluation split,
on the same steps as the probe (:mod:`embodied_aux.probe.tasks`).

Definitions this module fixes:

1. ``subdone`` is transparent: it does not move the agent, so exploration episodes are counted with
   ``subdone`` removed from the action stream (:func:`~embodied_aux.probe.vocab.step_targets` with
   ``subdone="drop"``). Downstream tasks contain no ``subdone``.
2. The first steps of an episode: the context is padded with a ``START`` marker. At t = 0 modal|A's
   context is ``(START,)``; at t < k modal|T's context is ``(START, a_0, ..., a_{t-1})``. Both are
   counted from the first steps of exploration episodes, exactly like any other context, so the
   baselines predict "how exploration episodes begin".
3. Back-off for a context never seen in the counts: modal|T falls back to modal|A's context (the
   previous action), and that to the overall modal plan.
4. Ties go to the lowest unit index (deterministic).
"""
from __future__ import annotations

import os
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

from embodied_aux.artifacts import STAT_BASELINES, BaselineResult, BaselineScore
from embodied_aux.data.schema import SUBDONE
from embodied_aux.errors import UserError
from embodied_aux.probe.scores import PLAN_CLASSES, EpisodeScorer, EpisodeScores, task_modal_plan
from embodied_aux.probe.tasks import PROBE_TASKS, episode_score_mask
from embodied_aux.probe.vocab import IGNORE, KStepVocab, step_targets

START = -1  # context marker before an episode's first action
BASELINES = STAT_BASELINES

__all__ = ["BASELINES", "START", "BaselineModel", "baseline_scores_dir", "compute_baselines", "fit_baselines", "save_baselines",
           "score_baselines"]


def _contexts(stream: Sequence[int], t: int, k: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(modal|A context, modal|T context) before step t of a subdone-free action stream."""
    a_ctx = (stream[t - 1],) if t >= 1 else (START,)
    t_ctx = tuple(stream[t - k : t]) if t >= k else (START, *stream[:t])
    return a_ctx, t_ctx


def _mode(counter: Counter) -> int:
    best = max(counter.values())
    return min(u for u, c in counter.items() if c == best)


@dataclass
class BaselineModel:
    """Counted conditional modes. ``predict(stream, t, name)`` gives a unit for step t."""

    vocab: KStepVocab
    by_action: dict[tuple[int, ...], int] = field(default_factory=dict)
    by_triplet: dict[tuple[int, ...], int] = field(default_factory=dict)
    overall: int = 0
    steps_counted: int = 0
    episodes_counted: int = 0

    def predict(self, stream: Sequence[int], t: int, name: str) -> int:
        if name == "move_ahead":
            return self.vocab.index((0,) * self.vocab.k)
        a_ctx, t_ctx = _contexts(stream, t, self.vocab.k)
        if name == "modal|A":
            return self.by_action.get(a_ctx, self.overall)
        if name == "modal|T":
            return self.by_triplet.get(t_ctx, self.by_action.get(a_ctx, self.overall))
        raise ValueError(f"unknown baseline {name!r} (expected one of {', '.join(BASELINES)})")


def fit_baselines(episodes: Iterable[Sequence[int]], k: int = 3) -> BaselineModel:
    """Count the conditional modes on pretraining episodes (their action sequences).

    >>> m = fit_baselines([[0, 0, 1, 7], [0, 0, 1, 7], [1, 6, 0, 7]], k=3)
    >>> m.vocab.units[m.by_action[(START,)]], m.vocab.units[m.by_action[(0,)]]
    ((0, 0, 1), (0, 1, 7))
    """
    vocab = KStepVocab(k)
    by_a: dict[tuple[int, ...], Counter] = defaultdict(Counter)
    by_t: dict[tuple[int, ...], Counter] = defaultdict(Counter)
    overall: Counter = Counter()
    n_eps = n_steps = 0
    for actions in episodes:
        stream = [int(a) for a in actions if int(a) != SUBDONE]
        targets = step_targets(stream, vocab)
        n_eps += 1
        for t, unit in enumerate(targets.tolist()):
            if unit == IGNORE:
                continue
            a_ctx, t_ctx = _contexts(stream, t, k)
            by_a[a_ctx][unit] += 1
            by_t[t_ctx][unit] += 1
            overall[unit] += 1
            n_steps += 1
    if not overall:
        raise UserError("no countable steps in the baselines' counting episodes")
    return BaselineModel(vocab, {c: _mode(v) for c, v in by_a.items()}, {c: _mode(v) for c, v in by_t.items()},
                         _mode(overall), n_steps, n_eps)


def score_baselines(model: BaselineModel, episodes: Iterable[tuple[Sequence[int], str, int | None]],
                    names: Sequence[str] = BASELINES, scorers: Mapping[str, EpisodeScorer] | None = None,
                    keys: Sequence[str] | None = None) -> dict[str, dict[str, float]]:
    """acc3 (exact k-step plan) and acc1 (first action) of each baseline on scored steps.

    Args:
        episodes: ``(actions, task, return_start)`` per downstream episode.
        scorers: per baseline, an `EpisodeScorer` that also receives every episode's scored steps
            (per-episode scores for CIs and paired comparisons), named by ``keys``.

    Returns:
        ``{name: {"acc3", "acc1", "steps", "episodes"}}``.
    """
    first = model.vocab.first_action
    hits3 = dict.fromkeys(names, 0)
    hits1 = dict.fromkeys(names, 0)
    steps = eps = 0
    for actions, task, return_start in episodes:
        stream = [int(a) for a in actions if int(a) != SUBDONE]
        targets = step_targets(stream, model.vocab)
        scored = episode_score_mask(task, len(stream), return_start)
        preds: dict[str, list[int]] = {name: [] for name in names}
        at = np.flatnonzero(scored & (targets != IGNORE))
        for t in at.tolist():
            steps += 1
            for name in names:
                pred = model.predict(stream, t, name)
                preds[name].append(pred)
                hits3[name] += int(pred == targets[t])
                hits1[name] += int(first[pred] == first[targets[t]])
        if scorers is not None:
            key = keys[eps] if keys is not None else f"episode{eps}"
            for name in names:
                scorers[name].add(key, targets[at], preds[name])
        eps += 1
    return {n: {"acc3": hits3[n] / max(steps, 1), "acc1": hits1[n] / max(steps, 1), "steps": steps, "episodes": eps} for n in names}


def compute_baselines(data_root: str | os.PathLike[str], tasks: Sequence[str] = PROBE_TASKS, split: str = "test", k: int = 3,
                      count_split: str = "train", count_task: str = "explore") -> BaselineResult:
    """Count on ``count_task`` episodes of ``count_split``; score on each of ``tasks`` in ``split``."""
    from embodied_aux.data.validate import validate_dataset
    from embodied_aux.probe.episodes import iter_episode_actions

    validate_dataset(data_root)
    count_eps = [e.actions for e in iter_episode_actions(data_root, count_split, [count_task])]
    if not count_eps:
        raise UserError(f"{data_root}: no {count_task!r} episodes in split {count_split!r} to count the baselines on")
    model = fit_baselines(count_eps, k=k)
    results: dict[str, dict[str, BaselineScore]] = {}
    all_scores: dict[str, dict[str, EpisodeScores]] = {}
    for task in tasks:
        listed = list(iter_episode_actions(data_root, split, [task]))
        if not listed:
            raise UserError(f"{data_root}: no {task!r} episodes in split {split!r}")
        eps = [(e.actions, task, e.meta.get("return_start")) for e in listed]
        modal = task_modal_plan(data_root, task, model.vocab, split="train")  # the probe's training split, as in run_probe
        scorers = {name: EpisodeScorer(model.vocab, modal) for name in BASELINES}
        results[task] = {}
        all_scores[task] = {}
        for name, s in score_baselines(model, eps, scorers=scorers, keys=[e.key for e in listed]).items():
            scores = scorers[name].result()
            values, cis = scores.summary()
            results[task][name] = BaselineScore(**s, acc3_nontrivial=values["acc3_nontrivial"], ci=cis,
                                                plan_classes={c: values[f"acc3_{c}"] for c in PLAN_CLASSES})
            all_scores[task][name] = scores
    res = BaselineResult(k=k, split=split, results=results,
                         counted_on={"split": count_split, "task": count_task, "episodes": model.episodes_counted,
                                     "steps": model.steps_counted})
    res.scores = all_scores  # type: ignore[attr-defined]  # live per-episode scores; `save_baseline_scores` writes them beside baselines.json
    return res


def baseline_scores_dir(json_path: str | os.PathLike[str]) -> Path:
    """Where the per-episode scores of a ``baselines.json`` live: ``<stem>-episodes/`` beside it."""
    p = Path(json_path)
    return p.with_name(p.stem + "-episodes")


def baseline_scores_file(task: str, name: str) -> str:
    """``TASK/NAME.npz`` (``|`` of ``modal|A`` spelt ``_``), relative to `baseline_scores_dir`."""
    return f"{task}/{name.replace('|', '_')}.npz"


def save_baselines(res: BaselineResult, json_path: str | os.PathLike[str]) -> Path:
    """Write ``baselines.json`` and, from a live `compute_baselines` result, each baseline's
    ``episodes.npz``-style scores under `baseline_scores_dir` (recorded in ``episode_scores``)."""
    scores = getattr(res, "scores", None) or {}
    base = baseline_scores_dir(Path(json_path).resolve())
    for task, per in scores.items():
        for name, sc in per.items():
            rel = baseline_scores_file(task, name)
            sc.save(base / rel)
            res.results[task][name].episode_scores = str(base / rel)
    return res.to_json(json_path)
