"""`EvalResult`: what ``embodied-aux evaluate`` writes (``evaluate.json``) and the study reads.

One dataclass with ``to_dict``/``from_dict`` (``to_json``/``from_json`` for files), a ``schema``
name and a ``schema_version``, in the form of the artifacts module's `ProbeResult` (STYLE.md 11): per-episode
outcomes plus, per metric, the mean over episodes with a 95 % bootstrap CI over episodes
(`embodied_aux.stats.mean_ci`: percentile method; episodes are the independent units).
"""
from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence


from embodied_aux.errors import UserError

__all__ = ["EVAL_SCHEMA", "EVAL_SCHEMA_VERSION", "EpisodeOutcome", "EvalResult", "Interval", "METRICS", "episode_interval", "markdown_table"]

EVAL_SCHEMA = "eval_result"
EVAL_SCHEMA_VERSION = 1
METRICS = ("success", "spl", "steps", "collisions")


@dataclass(frozen=True)
class Interval:
    """A mean over episodes with its 95 % bootstrap CI."""

    mean: float
    low: float
    high: float

    def to_dict(self) -> dict[str, float]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "Interval":
        return cls(float(data["mean"]), float(data["low"]), float(data["high"]))


def episode_interval(values: Sequence[float], seed: int = 0) -> Interval:
    """Mean of per-episode ``values`` with its 95 % CI over episodes: `embodied_aux.stats.mean_ci`
    (the one bootstrap of the package), in this file's ``mean``/``low``/``high`` form.

    >>> episode_interval([1.0, 1.0]).to_dict()
    {'mean': 1.0, 'low': 1.0, 'high': 1.0}
    >>> iv = episode_interval([0, 1] * 50)
    >>> iv.low < 0.5 < iv.high
    True
    """
    from embodied_aux.stats import mean_ci

    if len(values) == 0:
        return Interval(float("nan"), float("nan"), float("nan"))
    ci = mean_ci(values, seed=seed)
    return Interval(ci.value, ci.low, ci.high)


@dataclass(frozen=True)
class EpisodeOutcome:
    """One rolled-out episode.

    Attributes:
        key: the shard sample key. house, episode: its indices.
        success: ``done`` in a success state.
        spl: success * expert_cost / max(path_cost, expert_cost).
        steps: actions taken by the policy (``done`` included).
        collisions: ``move_ahead``/``move_back`` actions that left the pose unchanged (blocked).
        path_cost: the policy's summed action costs (the planner's units: 1, ``move_back`` 3).
        expert_cost: the expert's least cost from the same state (SPL's shortest path).
        ended: ``done`` or ``max_steps`` (cut off: a failure).
    """

    key: str
    house: int
    episode: int
    success: bool
    spl: float
    steps: int
    collisions: int
    path_cost: int
    expert_cost: int
    ended: str

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class EvalResult:
    """A closed-loop evaluation of one policy on one task and split.

    Attributes:
        task, split, policy, mode, max_steps, seed: what was run.
        ckpt_path: the probe checkpoint (None for reference policies). data_root: the dataset.
        summary: metric -> `Interval` (mean over episodes, 95 % CI).
        episodes: per-episode outcomes, in (house, episode) order.
        frames: frames rendered. wall_time_s: rollout time.
    """

    task: str
    split: str
    policy: str
    mode: str
    max_steps: int
    seed: int
    ckpt_path: str | None
    data_root: str
    summary: dict[str, Interval]
    episodes: list[EpisodeOutcome]
    frames: int = 0
    wall_time_s: float = 0.0
    schema_version: int = EVAL_SCHEMA_VERSION
    extra: dict[str, Any] = field(default_factory=dict)
    #: the folder ``evaluate.json`` and ``evaluate.md`` were written to (None: not written)
    out_dir: str | None = None
    #: the line naming the W&B run (this process only: not in ``evaluate.json``, which precedes the run)
    wandb_line: str | None = field(default=None, compare=False, repr=False)

    @classmethod
    def from_outcomes(cls, outcomes: Sequence[EpisodeOutcome], *, seed: int = 0, **kw: Any) -> "EvalResult":
        summary = {m: episode_interval([float(getattr(o, m)) for o in outcomes], seed=seed) for m in METRICS}
        return cls(summary=summary, episodes=list(outcomes), seed=seed, **kw)

    def metric(self, name: str) -> float:
        return self.summary[name].mean

    def to_dict(self) -> dict[str, Any]:
        d = {k: v for k, v in asdict(self).items() if k not in ("summary", "episodes", "schema_version", "wandb_line")}
        d["summary"] = {k: v.to_dict() for k, v in self.summary.items()}
        d["episodes"] = [o.to_dict() for o in self.episodes]
        return {"schema": EVAL_SCHEMA, "schema_version": EVAL_SCHEMA_VERSION, **d}

    @classmethod
    def from_dict(cls, data: Any, where: str = EVAL_SCHEMA) -> "EvalResult":
        if not isinstance(data, dict):
            raise UserError(f"{where}: expected an {EVAL_SCHEMA} object, got {type(data).__name__}")
        if data.get("schema") != EVAL_SCHEMA:
            raise UserError(f"{where}: not an {EVAL_SCHEMA} (schema {data.get('schema')!r})")
        version = data.get("schema_version")
        if version != EVAL_SCHEMA_VERSION:
            raise UserError(f"{where}: {EVAL_SCHEMA} schema_version {version!r} is not supported (this version reads "
                            f"{EVAL_SCHEMA_VERSION}; rerun 'embodied-aux evaluate')")
        d = {k: v for k, v in data.items() if k != "schema"}
        try:
            d["summary"] = {k: Interval.from_dict(v) for k, v in d["summary"].items()}
            d["episodes"] = [EpisodeOutcome(**o) for o in d["episodes"]]
            return cls(**d)
        except (KeyError, TypeError, ValueError) as exc:
            raise UserError(f"{where}: malformed {EVAL_SCHEMA} ({type(exc).__name__}: {exc})") from None

    def to_json(self, path: str | os.PathLike[str]) -> Path:
        """Write atomically (a temporary name, then rename): never a half-written file."""
        from embodied_aux.atomic import atomic_write_json

        return atomic_write_json(path, self.to_dict())

    @classmethod
    def from_json(cls, path: str | os.PathLike[str]) -> "EvalResult":
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise UserError(f"{path}: not found") from None
        except (OSError, json.JSONDecodeError) as exc:
            raise UserError(f"{path}: unreadable JSON ({exc})") from None
        return cls.from_dict(data, where=str(path))


def _fmt(iv: Interval, digits: int = 3) -> str:
    return f"{iv.mean:.{digits}f} [{iv.low:.{digits}f}, {iv.high:.{digits}f}]"


def markdown_table(results: Sequence[EvalResult]) -> str:
    """One row per result: policy, task, episodes, success, SPL, steps, collisions (mean [95 % CI])."""
    lines = ["| policy | task | split | mode | episodes | success | SPL | steps | collisions |",
             "|---|---|---|---|---:|---|---|---|---|"]
    for r in results:
        s = r.summary
        lines.append(f"| {r.policy} | {r.task} | {r.split} | {r.mode if r.policy == 'probe' else '-'} | {len(r.episodes)} | "
                     f"{_fmt(s['success'])} | {_fmt(s['spl'])} | {_fmt(s['steps'], 1)} | {_fmt(s['collisions'], 1)} |")
    return "\n".join(lines) + "\n"
