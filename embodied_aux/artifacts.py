"""What one layer writes and another reads, as types: names, probe and baseline results, pretrained agents.

Every artifact is a dataclass with one ``to_dict``/``from_dict`` (and ``to_json``/``from_json`` for
files) carrying a ``schema`` name and a ``schema_version``. Readers never try spellings: a file
of another schema, or of a version this code does not know, is a one-line `UserError` naming the
file. Within one process the live objects are passed around; a file only crosses processes.

- task names (`PROBE_TASKS`) and baseline names (`STAT_BASELINES`, `END_TO_END`) are defined here once;
- `ProbeResult`: one probe (task, seed) on held-out houses (``result.json`` of a probe folder);
- `ProbeSummary`: every probe of one representation, per task and seed (``probe.json``);
- `BaselineResult`: the statistical baselines per task (``baselines.json``);
- `AgentSpec` / `PretrainedAgent`: the agent's sizes and backbone, and the rebuilt agent, from a
  pretraining checkpoint (which states the sizes; older checkpoints are read by their weights).

This module sits just above ``models``: it imports ``data``, ``backbones`` and ``models`` only.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar, Mapping, TypeVar

from embodied_aux.errors import UserError

__all__ = [
    "ACCURACIES", "AGENT_SPEC_VERSION", "END_TO_END", "PLAN_CLASSES", "PROBE_TASKS", "STAT_BASELINES", "AgentSpec", "BaselineResult", "BaselineScore",
    "PretrainedAgent", "ProbeResult", "ProbeSummary", "read_json", "write_json",
]

#: The probe's downstream tasks (DESIGN.md, "Probe").
PROBE_TASKS: tuple[str, ...] = ("objectnav", "leave_and_return")
#: The statistical ("blind") baselines, in table order (`embodied_aux.probe.baselines`).
STAT_BASELINES: tuple[str, ...] = ("move_ahead", "modal|A", "modal|T")
#: The upper bound: every module trained from random weights on the downstream task.
END_TO_END = "end_to_end"
#: Plan classes of a k-step target (`embodied_aux.probe.scores`): all ``move_ahead``, contains a
#: rotation, contains ``move_back``, ends in ``done``.
PLAN_CLASSES: tuple[str, ...] = ("forward", "turn", "back", "done")
#: Every accuracy a probe or baseline reports on its test split, in report order; each has a CI.
ACCURACIES: tuple[str, ...] = ("acc3", "acc1", "acc3_nontrivial", *(f"acc3_{c}" for c in PLAN_CLASSES))

#: Version of the ``agent_spec`` a pretraining checkpoint's hyperparameters carry.
AGENT_SPEC_VERSION = 1

T = TypeVar("T", bound="_Artifact")


def write_json(path: str | os.PathLike[str], data: Mapping[str, Any]) -> Path:
    """Write ``data`` as JSON atomically (a reader never sees half a file)."""
    from embodied_aux.atomic import atomic_write_json

    return atomic_write_json(path, data)


def read_json(path: str | os.PathLike[str]) -> Any:
    """JSON content of ``path``; a missing or unreadable file is a one-line `UserError` naming it."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"{path}: not found") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise UserError(f"{path}: unreadable JSON ({exc})") from None


def _opt_float(value: Any) -> float | None:
    if value is None:
        return None
    out = float(value)
    return None if math.isnan(out) else out


class _Artifact:
    """``to_dict``/``from_dict`` with a schema name and version; ``to_json``/``from_json`` for files."""

    SCHEMA: ClassVar[str]
    VERSION: ClassVar[int]

    def to_dict(self) -> dict[str, Any]:
        return {"schema": self.SCHEMA, "schema_version": self.VERSION, **self._fields_to_dict()}

    def _fields_to_dict(self) -> dict[str, Any]:
        return asdict(self)  # type: ignore[call-overload]

    @classmethod
    def from_dict(cls: type[T], data: Any, where: str = "") -> T:
        where = where or cls.SCHEMA
        if not isinstance(data, dict):
            raise UserError(f"{where}: expected a {cls.SCHEMA} object, got {type(data).__name__}")
        schema, version = data.get("schema"), data.get("schema_version")
        if schema != cls.SCHEMA:
            raise UserError(f"{where}: not a {cls.SCHEMA} (schema {schema!r})")
        if version != cls.VERSION:
            raise UserError(f"{where}: {cls.SCHEMA} schema_version {version!r} is not supported (this version reads {cls.VERSION})")
        body = {k: v for k, v in data.items() if k not in ("schema", "schema_version")}
        try:
            return cls._fields_from_dict(body)
        except (KeyError, TypeError, ValueError) as exc:
            raise UserError(f"{where}: malformed {cls.SCHEMA} ({type(exc).__name__}: {exc})") from None

    @classmethod
    def _fields_from_dict(cls: type[T], body: dict[str, Any]) -> T:
        return cls._construct(body)

    @classmethod
    def _construct(cls: type[T], body: dict[str, Any]) -> T:
        names = {f.name for f in fields(cls)}  # type: ignore[arg-type]
        unknown = sorted(set(body) - names)
        if unknown:
            raise ValueError(f"unknown fields {unknown}")
        return cls(**body)

    def to_json(self, path: str | os.PathLike[str]) -> Path:
        return write_json(path, self.to_dict())

    @classmethod
    def from_json(cls: type[T], path: str | os.PathLike[str]) -> T:
        return cls.from_dict(read_json(path), where=str(path))


# ---------------------------------------------------------------------------------------------- probe


@dataclass
class ProbeResult(_Artifact):
    """One k-step probe (task, seed) evaluated on held-out houses; ``result.json`` of a probe run.

    ``acc3``/``acc1``/``loss`` are those of ``eval_split``; ``metrics`` holds every evaluated split.

    >>> r = ProbeResult(task="objectnav", seed=0, acc3=0.5, acc1=0.75, loss=1.25)
    >>> ProbeResult.from_dict(r.to_dict()) == r
    True
    >>> ProbeResult.from_dict({**r.to_dict(), "schema_version": 99}, where="x/result.json")
    Traceback (most recent call last):
    ...
    embodied_aux.errors.UserError: x/result.json: probe_result schema_version 99 is not supported (this version reads 1)
    """

    SCHEMA: ClassVar[str] = "probe_result"
    VERSION: ClassVar[int] = 1

    task: str
    seed: int
    acc3: float | None = None
    acc1: float | None = None
    loss: float | None = None
    k: int = 3
    end_to_end: bool = False
    eval_split: str = "test"
    metrics: dict[str, dict[str, float]] = field(default_factory=dict)
    frames: int = 0
    steps: int = 0
    wall_time_s: float = 0.0
    ckpt_path: str | None = None
    resumed_from: str | None = None
    frozen_unchanged: bool | None = None
    lr: float | None = None
    max_frames: int | None = None
    max_frames_per_batch: int | None = None
    out_dir: str | None = None
    #: the folder read: the frames, or the cached features of the agent's backbone (`resolve_data_root`)
    data_root: str | None = None
    #: the probe's final weights (``checkpoints/last.ckpt``), the ones these metrics come from
    checkpoint: str | None = None
    #: acc3 on the scored steps whose target is not the training split's modal plan (`embodied_aux.probe.scores`)
    acc3_nontrivial: float | None = None
    #: acc3 per plan class of the target (``forward``, ``turn``, ``back``, ``done``)
    plan_classes: dict[str, float | None] = field(default_factory=dict)
    #: 95 % bootstrap CI over test episodes, ``[low, high]``, of every accuracy above (``acc3``,
    #: ``acc1``, ``acc3_nontrivial``, ``acc3_<class>``)
    ci: dict[str, list[float]] = field(default_factory=dict)
    #: the per-episode scores on ``eval_split`` (an `~embodied_aux.probe.scores.EpisodeScores` file,
    #: ``episodes.npz`` in ``out_dir``), for paired comparisons across runs
    episodes: str | None = None

    def metric(self, name: str) -> float | None:
        """``acc3``, ``acc1``, ``loss`` or ``acc3_nontrivial`` on ``eval_split``, ``acc3_<class>`` per
        plan class; ``val_acc3`` etc. on the val split."""
        if name.startswith("val_"):
            return _opt_float(self.metrics.get("val", {}).get(name[4:]))
        if name.startswith("acc3_") and name != "acc3_nontrivial":
            return _opt_float(self.plan_classes.get(name[5:]))
        return _opt_float(getattr(self, name))

    def interval(self, name: str) -> tuple[float, float] | None:
        """The CI ``(low, high)`` of an accuracy, or None where it was not measured (older results)."""
        ci = self.ci.get(name)
        return None if not ci else (float(ci[0]), float(ci[1]))

    def headline(self) -> str:
        """``acc3`` and ``acc3_nontrivial`` with their 95 % CIs, as the commands end by saying them.

        >>> ProbeResult("objectnav", 0, acc3=0.5, ci={"acc3": [0.45, 0.55]}, acc3_nontrivial=0.125).headline()
        'acc3 0.500 [0.450, 0.550], acc3_nontrivial 0.125 (no CI)'
        """
        parts = []
        for name in ("acc3", "acc3_nontrivial"):
            value, ci = self.metric(name), self.interval(name)
            if value is None:
                parts.append(f"{name} not measured")
            else:
                parts.append(f"{name} {value:.3f} " + (f"[{ci[0]:.3f}, {ci[1]:.3f}]" if ci else "(no CI)"))
        return ", ".join(parts)


_BEST = {"acc3": max, "acc1": max, "loss": min, "val_acc3": max}  # "best" of a loss is its minimum


@dataclass
class ProbeSummary(_Artifact):
    """Every probe of one representation (a pretraining run, or end-to-end): ``probe.json``.

    Args:
        results: one `ProbeResult` per (task, seed).
        checkpoint: the probed pretraining checkpoint (None: the live module, or end-to-end).
        data_root: the downstream dataset.
        eval_split, k, max_frames, lr, seeds: the probe settings.
        wall_time_s: time for all probes.

    >>> s = ProbeSummary([ProbeResult("objectnav", 0, acc3=0.4, loss=2.0), ProbeResult("objectnav", 1, acc3=0.6, loss=1.0)])
    >>> s.tasks, s.best("objectnav", "acc3"), s.best("objectnav", "loss"), s.mean("objectnav", "acc3")
    (['objectnav'], 0.6, 1.0, 0.5)
    >>> ProbeSummary.from_dict(s.to_dict()) == s
    True
    """

    SCHEMA: ClassVar[str] = "probe_summary"
    VERSION: ClassVar[int] = 1

    results: list[ProbeResult] = field(default_factory=list)
    checkpoint: str | None = None
    data_root: str | None = None
    eval_split: str = "test"
    k: int = 3
    max_frames: int | None = None
    lr: float | None = None
    seeds: list[int] = field(default_factory=list)
    wall_time_s: float = 0.0

    @property
    def tasks(self) -> list[str]:
        out: list[str] = []
        for r in self.results:
            if r.task not in out:
                out.append(r.task)
        return out

    @property
    def frames(self) -> int:
        return sum(r.frames for r in self.results)

    def of(self, task: str) -> list[ProbeResult]:
        return [r for r in self.results if r.task == task]

    def _values(self, task: str, metric: str) -> list[float]:
        return [v for r in self.of(task) if (v := r.metric(metric)) is not None]

    def best(self, task: str, metric: str = "acc3") -> float | None:
        """Best over seeds (the reference study's "best of three seeds"); for ``loss`` the minimum."""
        vals = self._values(task, metric)
        return _BEST.get(metric, max)(vals) if vals else None

    def mean(self, task: str, metric: str = "acc3") -> float | None:
        vals = self._values(task, metric)
        return sum(vals) / len(vals) if vals else None

    def _fields_to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["results"] = [r.to_dict() for r in self.results]
        return out

    @classmethod
    def _fields_from_dict(cls, body: dict[str, Any]) -> ProbeSummary:
        body = dict(body)
        body["results"] = [ProbeResult.from_dict(r, where="probe_summary.results") for r in body.get("results", [])]
        return cls._construct(body)


# ---------------------------------------------------------------------------------------------- baselines


@dataclass
class BaselineScore:
    """One baseline on one task: acc3 (exact k-step plan) and acc1 (first action) on scored steps."""

    acc3: float
    acc1: float
    steps: int
    episodes: int
    acc3_nontrivial: float | None = None
    plan_classes: dict[str, float | None] = field(default_factory=dict)
    ci: dict[str, list[float]] = field(default_factory=dict)  # as `ProbeResult.ci`
    episode_scores: str | None = None  # as `ProbeResult.episodes`

    def metric(self, name: str) -> float | None:
        if name.startswith("acc3_") and name != "acc3_nontrivial":
            return _opt_float(self.plan_classes.get(name[5:]))
        return _opt_float(getattr(self, name))

    def interval(self, name: str) -> tuple[float, float] | None:
        ci = self.ci.get(name)
        return None if not ci else (float(ci[0]), float(ci[1]))


@dataclass
class BaselineResult(_Artifact):
    """The statistical baselines, counted on ``counted_on`` and scored per task: ``baselines.json``.

    ``results[task][baseline]`` is a `BaselineScore`; baselines are named as in `STAT_BASELINES`.

    >>> b = BaselineResult(k=3, split="test", counted_on={"split": "train", "task": "explore", "episodes": 2, "steps": 9},
    ...                    results={"objectnav": {"move_ahead": BaselineScore(0.25, 0.5, 8, 2)}})
    >>> BaselineResult.from_dict(b.to_dict()) == b, b.score("objectnav", "move_ahead").acc3
    (True, 0.25)
    """

    SCHEMA: ClassVar[str] = "baseline_result"
    VERSION: ClassVar[int] = 1

    k: int
    split: str
    counted_on: dict[str, Any]
    results: dict[str, dict[str, BaselineScore]]

    @property
    def tasks(self) -> list[str]:
        return list(self.results)

    def score(self, task: str, baseline: str) -> BaselineScore:
        return self.results[task][baseline]

    @classmethod
    def _fields_from_dict(cls, body: dict[str, Any]) -> BaselineResult:
        body = dict(body)
        body["results"] = {task: {name: BaselineScore(**s) for name, s in per.items()} for task, per in body["results"].items()}
        return cls._construct(body)


# ---------------------------------------------------------------------------------------------- agents


@dataclass(frozen=True)
class AgentSpec:
    """The sizes and backbone that rebuild a pretrained agent; stated in every pretraining checkpoint
    (``hyper_parameters["agent_spec"]``) so that loading never infers a shape from a weight.

    >>> spec = AgentSpec(in_channels=8, goal_dim=32, hidden_size=16, prev_action_embed=6, backbone="random_conv")
    >>> AgentSpec.from_dict(spec.to_dict()) == spec
    True
    >>> spec.build_agent().goal_dim
    32
    """

    in_channels: int
    goal_dim: int
    hidden_size: int
    prev_action_embed: int
    backbone: str
    backbone_args: dict[str, Any] = field(default_factory=dict)

    def __hash__(self) -> int:
        return hash((self.in_channels, self.goal_dim, self.hidden_size, self.prev_action_embed, self.backbone,
                     json.dumps(self.backbone_args, sort_keys=True)))

    def to_dict(self) -> dict[str, Any]:
        return {"schema_version": AGENT_SPEC_VERSION, **asdict(self)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "agent_spec") -> AgentSpec:
        if data.get("schema_version") != AGENT_SPEC_VERSION:
            raise UserError(f"{where}: agent_spec schema_version {data.get('schema_version')!r} is not supported "
                            f"(this version reads {AGENT_SPEC_VERSION})")
        try:
            return cls(in_channels=int(data["in_channels"]), goal_dim=int(data["goal_dim"]), hidden_size=int(data["hidden_size"]),
                       prev_action_embed=int(data["prev_action_embed"]), backbone=str(data["backbone"]),
                       backbone_args=dict(data.get("backbone_args") or {}))
        except (KeyError, TypeError, ValueError) as exc:
            raise UserError(f"{where}: malformed agent_spec ({type(exc).__name__}: {exc})") from None

    def build_agent(self) -> Any:
        from embodied_aux.models.agent import Agent

        return Agent(self.in_channels, goal_dim=self.goal_dim, hidden_size=self.hidden_size, prev_action_embed=self.prev_action_embed)

    def build_backbone(self) -> Any:
        from embodied_aux.backbones import build_backbone

        return build_backbone(self.backbone, **dict(self.backbone_args))


def _legacy_spec(hp: Mapping[str, Any], state: Mapping[str, Any]) -> AgentSpec:
    """The spec of a checkpoint written before ``agent_spec`` existed, read off its weights.

    Kept only so that older checkpoints still load: the goal fusion's input is O (32 channels)
    plus the goal, and checkpoints from before the previous-action option have no embedding.
    """
    goal_dim = 0
    fusion = state.get("agent.goal_fusion.net.0.weight")
    if fusion is not None:
        goal_dim = int(fusion.shape[1]) - 32
    embed = state.get("agent.action_embedding.embedding.weight")
    return AgentSpec(in_channels=int(hp["in_channels"]), goal_dim=goal_dim, hidden_size=int(hp.get("hidden_size", 512)),
                     prev_action_embed=0 if embed is None else int(embed.shape[1]), backbone=str(hp.get("backbone") or "random_conv"),
                     backbone_args=dict(hp.get("backbone_args") or {}))


@dataclass
class PretrainedAgent:
    """A pretrained agent (compressor, goal fusion, previous-action embedding, GRU) and its frozen backbone.

    Built from a live `~embodied_aux.pretrain.PretrainModule` (`from_module`: the same modules, no
    copy) or from a checkpoint (`load`), without the objective's plugin installed.

    Args:
        spec: sizes and backbone.
        agent: the `~embodied_aux.models.Agent`.
        backbone: the frozen backbone.
        hparams: the pretraining hyperparameters (``loss_name``, ``loss_args``, ...), plain data.
        path: the checkpoint it was loaded from (None for a live module).
    """

    spec: AgentSpec
    agent: Any
    backbone: Any
    hparams: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None

    @classmethod
    def from_module(cls, module: Any) -> PretrainedAgent:
        """The live agent and backbone of a `PretrainModule` (shared, not copied)."""
        hp = dict(module.hparams)
        return cls(AgentSpec.from_dict(hp["agent_spec"]), module.agent, module.backbone, hp, None)

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write a checkpoint in the layout `load` reads (and Lightning writes): ``state_dict`` with
        ``agent.``/``backbone.`` prefixes, ``hyper_parameters`` with ``agent_spec``."""
        import torch

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        state = {f"agent.{k}": v.detach().cpu() for k, v in self.agent.state_dict().items()}
        state.update({f"backbone.{k}": v.detach().cpu() for k, v in self.backbone.state_dict().items()})
        hp = {**self.hparams, **spec_hparams(self.spec)}
        from embodied_aux.atomic import atomic_path

        with atomic_path(path, what="checkpoint") as tmp, open(tmp, "wb") as fh:
            torch.save({"state_dict": state, "hyper_parameters": hp}, fh)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str], map_location: Any = "cpu", where: str = "") -> PretrainedAgent:
        """Rebuild backbone and agent from a pretraining checkpoint (`read_checkpoint`).

        The sizes come from ``hyper_parameters["agent_spec"]``; a checkpoint from before it existed
        is read by `_legacy_spec`. ``where`` prefixes every error (the CLIs pass ``--ckpt_path: ``).
        """
        path = Path(path)
        ckpt = read_checkpoint(path, map_location=map_location, where=where, noun="pretraining checkpoint")
        hp = dict(ckpt.get("hyper_parameters", {}))
        if "loss_name" not in hp or "in_channels" not in hp:
            raise UserError(f"{where}{path}: not an embodied-aux pretraining checkpoint (no loss_name/in_channels in hyper_parameters)")
        state = ckpt["state_dict"]
        spec = AgentSpec.from_dict(hp["agent_spec"], where=f"{where}{path}") if "agent_spec" in hp else _legacy_spec(hp, state)
        backbone = spec.build_backbone()
        bb_state = {k[len("backbone."):]: v for k, v in state.items() if k.startswith("backbone.")}
        if bb_state:
            backbone.load_state_dict(bb_state)
        agent = spec.build_agent()
        try:
            agent.load_state_dict({k[len("agent."):]: v for k, v in state.items() if k.startswith("agent.")})
        except RuntimeError as exc:
            raise UserError(f"{where}{path}: weights do not match its agent_spec ({str(exc).splitlines()[0]})") from None
        return cls(spec, agent, backbone, hp, path)


def read_checkpoint(path: str | os.PathLike[str], *, map_location: Any = "cpu", where: str = "",
                    noun: str = "checkpoint") -> dict[str, Any]:
    """The one way a checkpoint file is opened: ``weights_only=True`` (no pickled objects ever run),
    a missing or unreadable file a one-line `UserError` (``where`` prefixes it, e.g. ``--ckpt_path: ``)."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise UserError(f"{where}{path}: {noun} not found")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:
        raise UserError(f"{where}{path}: not a loadable checkpoint ({describe_load_error(exc)})") from None


def describe_load_error(exc: BaseException) -> str:
    """One short reason why ``torch.load(weights_only=True)`` refused a file (torch's text is a page)."""
    import re

    text = re.sub(r"\x1b\[[0-9;]*m", "", " ".join(str(exc).split()))
    m = re.search(r"WeightsUnpickler error: (.*?)(?: Please use| Please file| Check the documentation|$)", text)
    if m and "global" in m.group(1).lower():
        return f"it holds pickled Python objects, refused by a weights-only load ({m.group(1).strip().rstrip('.')})"
    if m:
        return f"not a torch checkpoint file ({m.group(1).strip().rstrip('.')})"
    return f"{type(exc).__name__}: {text[:160]}"


def spec_hparams(spec: AgentSpec) -> dict[str, Any]:
    """The hyperparameter entries a pretraining checkpoint carries for ``spec`` (flat ones kept for
    readers of older code, ``agent_spec`` the one `PretrainedAgent.load` reads)."""
    return {"backbone": spec.backbone, "backbone_args": dict(spec.backbone_args), "in_channels": spec.in_channels,
            "hidden_size": spec.hidden_size, "prev_action_embed": spec.prev_action_embed, "agent_spec": spec.to_dict()}
