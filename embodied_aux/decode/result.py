"""What a decoding run writes and its readers read: `DecodeResult` (``decode.json``) and its
per-episode sums (``sums.npz``), and the table both ``decode`` and the study print.

``sums.npz`` holds, per task, the test episodes' keys (``TASK.keys``) and for every (representation,
decoder, target, metric) the float [E, K] per-episode sums (``TASK.REP.DECODER.TARGET.METRIC``) that
`embodied_aux.decode.scores` defines, so a study combines the seeds of a row on the same test
episodes and resamples seeds and houses (`embodied_aux.stats`, definition 9). Read with
``allow_pickle=False``.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from embodied_aux.atomic import atomic_path
from embodied_aux.artifacts import _Artifact
from embodied_aux.markdown import md_table
from embodied_aux.errors import UserError

__all__ = ["DecodeResult", "EpisodeSums", "markdown_table", "md_table", "sums_key"]


def sums_key(task: str, representation: str, decoder: str, target: str, metric: str) -> str:
    """``TASK.REP.DECODER.TARGET.METRIC``: the name of one array in ``sums.npz``."""
    return ".".join((task, representation, decoder, target, metric))


@dataclass
class EpisodeSums:
    """Per-episode sums of one decoding run, by task (``keys[task]``: its test episodes)."""

    keys: dict[str, list[str]] = field(default_factory=dict)
    sums: dict[str, np.ndarray] = field(default_factory=dict)

    def save(self, path: str | os.PathLike[str]) -> Path:
        path = Path(path)
        arrays = {f"{task}.keys": np.asarray(keys, dtype=np.str_) for task, keys in self.keys.items()}
        arrays.update(self.sums)
        with atomic_path(path, suffix=".npz", what="decoding sums") as tmp:
            np.savez_compressed(tmp, **arrays)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> EpisodeSums:
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                keys = {name[:-5]: [str(k) for k in data[name]] for name in data.files if name.endswith(".keys")}
                sums = {name: np.asarray(data[name], dtype=np.float64) for name in data.files if not name.endswith(".keys")}
        except (OSError, ValueError) as exc:
            raise UserError(f"{path}: unreadable per-episode sums ({exc})") from None
        return cls(keys, sums)

    def get(self, task: str, representation: str, decoder: str, target: str, metric: str) -> np.ndarray | None:
        return self.sums.get(sums_key(task, representation, decoder, target, metric))


@dataclass
class DecodeResult(_Artifact):
    """One decoding run: what was decoded from what, and every figure with its interval.

    ``scores`` holds one entry per (task, target, representation, decoder, metric): ``value``, its
    95 % ``ci`` over test houses (`embodied_aux.stats`, definitions 7 and 9; one seed), the
    regularisation chosen on val (``penalty``), and for the decoded belief ``vs_untrained`` (the
    paired difference to the same architecture with random weights) and ``selectivity`` (the
    paired difference to the shuffled control task), each ``[value, low, high]``.

    >>> r = DecodeResult(tasks=["objectnav"], seed=0, scores=[{"task": "objectnav", "target": "steps", "metric": "r2",
    ...                  "representation": "belief", "decoder": "linear", "value": 0.5, "ci": [0.4, 0.6]}])
    >>> DecodeResult.from_dict(r.to_dict()) == r, r.score("objectnav", "steps", "r2")["value"]
    (True, 0.5)
    """

    SCHEMA: ClassVar[str] = "decode_result"
    VERSION: ClassVar[int] = 1

    tasks: list[str]
    seed: int
    #: the pretraining checkpoint decoded; None when the decoded agent is the untrained control itself
    ckpt_path: str | None = None
    untrained: bool = False
    data_root: str | None = None
    representations: list[str] = field(default_factory=list)
    decoders: list[str] = field(default_factory=list)
    #: task -> split -> episodes (steps) decoded
    episodes: dict[str, dict[str, int]] = field(default_factory=dict)
    steps: dict[str, dict[str, int]] = field(default_factory=dict)
    scores: list[dict[str, Any]] = field(default_factory=list)
    #: targets not decoded and why (``{"target": ..., "task": ..., "why": ...}``)
    left_out: list[dict[str, str]] = field(default_factory=list)
    #: the per-episode sums file (``sums.npz`` beside ``decode.json``)
    sums: str | None = None
    out_dir: str | None = None
    settings: dict[str, Any] = field(default_factory=dict)
    #: wall seconds ``beliefs`` (reading, backbone, agents, targets), ``fit`` (every decoder), ``total``; and this
    #: process's CPU-seconds per phase, ``cpu_PHASE`` for each of `embodied_aux.decode.run.PHASES`, and ``cpu_total``
    timings: dict[str, float] = field(default_factory=dict)
    wall_time_s: float = 0.0

    def score(self, task: str, target: str, metric: str, representation: str = "belief",
              decoder: str = "linear") -> dict[str, Any] | None:
        for s in self.scores:
            if (s["task"], s["target"], s["metric"], s["representation"], s["decoder"]) == (task, target, metric, representation, decoder):
                return s
        return None

    def load_sums(self) -> EpisodeSums:
        if not self.sums:
            raise UserError(f"{self.out_dir}: this decoding run records no per-episode sums")
        path = Path(self.sums)
        if not path.is_absolute() and self.out_dir:
            path = Path(self.out_dir) / path
        return EpisodeSums.load(path)


def _cell(entry: dict[str, Any] | None, key: str = "value") -> str:
    if entry is None:
        return "—"
    if key == "value":
        value, ci = entry.get("value"), entry.get("ci")
        if value is None:
            return "—"
        return f"{value:.3f}" + (f" [{ci[0]:.3f}, {ci[1]:.3f}]" if ci else "")
    trio = entry.get(key)
    if not trio:
        return "—"
    return f"{trio[0]:+.3f} [{trio[1]:+.3f}, {trio[2]:+.3f}]"


def markdown_table(result: DecodeResult) -> str:
    """Per task: a row per (target, metric), a column per representation and decoder, with the paired
    differences of the belief's linear decoder to the untrained control and to the shuffled task."""
    columns = [(rep, dec) for rep in result.representations for dec in result.decoders if rep != "constant"]
    if "constant" in result.representations:
        columns.append(("constant", "constant"))
    header = ["task", "target", "metric", *[f"{rep} ({dec})" if rep != "constant" else "constant" for rep, dec in columns]]
    extra = [k for k in ("vs_untrained", "selectivity") if any(s.get(k) for s in result.scores)]
    header += ["belief − untrained" if k == "vs_untrained" else "selectivity" for k in extra]
    rows = []
    seen: list[tuple[str, str, str, str]] = []
    for s in result.scores:
        key = (s["task"], s["target"], s["metric"], s.get("unit", ""))
        if key not in seen:
            seen.append(key)
    for task, target, metric, unit in seen:
        name = f"{metric} ({unit})" if metric == "error" and unit else metric
        line = [task, target, name]
        for rep, dec in columns:
            line.append(_cell(result.score(task, target, metric, rep, dec)))
        main = result.score(task, target, metric, "belief", "linear")
        line += [_cell(main, k) for k in extra]
        rows.append(line)
    return md_table(header, rows)
