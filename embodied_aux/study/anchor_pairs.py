"""Anchor sampling at equal CPU time: each row trained from a fraction of its anchors against its full row.

A row whose objective has ``anchor_fraction`` F < 1 (docs/pretraining.md, "Rolling out from fewer
anchors") is *paired* with the study's row of the same objective, arguments and pretraining
trajectories at F = 1. The sampled row is given more pretraining frames (``pretrain_frames``) so
that both spend about the same pretraining CPU time; the question is whether the extra frames buy
back what the noisier gradient costs downstream.

Per pair and probe task the report gives ``acc3(sampled) − acc3(full)`` with the study's two-level
interval (seeds drawn per row, test houses shared: `StudyResults.difference`) and reads it as
finding 4 reads "equal or better": ``agrees`` (not worse) when the interval lies above
``−equivalence_margin``, ``disagrees`` (worse) when below, ``unresolved`` otherwise,
``uninformative`` when both rows are on the floor. These comparisons answer a question of this
package's, not of the reference study's, so they form **their own family**: Holm's step-down over
the pairs' comparisons alone, leaving the findings' family (and its power) as it was.

Each side's cost is read from its runs: pretraining frames (``run.json``), the fit job's CPU-seconds
(``job.json``; pretraining plus the row's probes, which cost the same for both sides of a pair) and
the pretraining wall time (the run's wall time less its probes').
"""
from __future__ import annotations

import json
import statistics
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from embodied_aux.stats import N_RESAMPLES
from embodied_aux.study.resultset import StudyResults
from embodied_aux.study.config import ObjectiveSpec
from embodied_aux.study.findings import Comparison, Comparisons
from embodied_aux.study.tables import md_table, p_value

__all__ = ["ANCHOR_PAIRS_FILE", "AnchorPair", "SideCost", "anchor_pairs", "anchor_pairs_report", "anchor_pairs_section",
           "pair_comparisons", "side_cost"]

#: The pairs' verdicts, differences and costs as a record in the study folder, for docs generated from it.
ANCHOR_PAIRS_FILE = "anchor_pairs.json"

FRACTION = "anchor_fraction"


@dataclass(frozen=True)
class AnchorPair:
    """A sampled row and the full row it is compared with."""

    sampled: str
    full: str
    fraction: float


@dataclass(frozen=True)
class SideCost:
    """One side's cost, mean over its finished seeds."""

    seeds: int
    frames: float | None  #: pretraining frames trained
    fit_cpu_s: float | None  #: the fit job's CPU-seconds (pretraining, evaluation passes and its probes)
    pretrain_wall_s: float | None  #: the run's wall time less its probes' wall time


def _fraction(o: ObjectiveSpec) -> float:
    return float(o.loss_args.get(FRACTION, 1.0))


def _key(o: ObjectiveSpec) -> tuple[str, str, tuple[str, ...]]:
    args = {k: v for k, v in o.loss_args.items() if k != FRACTION}
    return o.loss, json.dumps(args, sort_keys=True), tuple(o.pretrain_tasks)


def anchor_pairs(res: StudyResults) -> list[AnchorPair]:
    """Every finished sampled row (F < 1) whose full row (same objective, arguments and
    trajectories, F = 1) has finished too, in the study's row order."""
    present = set(res.labels("objective"))
    full = {_key(o): o.display_label() for o in res.objectives if _fraction(o) == 1.0}
    out = []
    for o in res.objectives:
        label, partner = o.display_label(), full.get(_key(o))
        if _fraction(o) < 1.0 and partner and label in present and partner in present:
            out.append(AnchorPair(label, partner, _fraction(o)))
    return out


def pair_comparisons(res: StudyResults, pairs: list[AnchorPair]) -> Comparisons:
    """The pairs' family: ``sampled − full`` on acc3 per task, "not worse" against ``−margin``,
    Holm-adjusted together (module docstring)."""
    fam = Comparisons(res)
    for pair in pairs:
        for task in res.tasks:
            if res.acc3(pair.sampled, task) and res.acc3(pair.full, task):
                fam.compare(pair.sampled, pair.full, task, expect="non_negative", used_by="anchor sampling")
    fam.adjust()
    return fam


def _read(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _mean(values: list[float]) -> float | None:
    return statistics.fmean(values) if values else None


def side_cost(res: StudyResults, label: str) -> SideCost:
    """A row's pretraining frames, fit-job CPU-seconds and pretraining wall time over its seeds."""
    root = res.root or Path(".")
    run_dirs = sorted({r.run_dir for r in res.rows if r.label == label})
    frames, cpu, wall = [], [], []
    for rel in run_dirs:
        run, job = _read(root / rel / "run.json"), _read(root / rel / "job.json")
        if run.get("frames") is not None:
            frames.append(float(run["frames"]))
        if job.get("cpu_s") is not None:
            cpu.append(float(job["cpu_s"]))
        probe = run.get("probe") if isinstance(run.get("probe"), dict) else {}
        probes = [float(p.get("wall_time_s") or 0.0) for p in probe.get("results") or [] if isinstance(p, dict)]
        if run.get("wall_time_s") is not None:
            wall.append(float(run["wall_time_s"]) - sum(probes))
    return SideCost(len(run_dirs), _mean(frames), _mean(cpu), _mean(wall))


def _combine(verdicts: list[str]) -> str:
    if "disagrees" in verdicts:
        return "disagrees"
    if verdicts and all(v == "agrees" for v in verdicts):
        return "agrees"
    return "unresolved" if "unresolved" in verdicts or not verdicts else "uninformative"


#: what the evidence favours, by a pair's verdict over its tasks
CHOICE = {
    "agrees": "sampling: not worse at equal CPU time on every task",
    "disagrees": "the full objective: sampling is worse on a task",
    "unresolved": "the full objective (the reference study's): the study cannot tell them apart",
    "uninformative": "neither: both rows are on the floor",
}


def _n(x: float | None, fmt: str = ",.0f") -> str:
    return "—" if x is None else format(x, fmt)


def _evidence(c: Comparison) -> str:
    if c.diff is None:
        return "no per-episode scores"
    return f"{c.diff.value:+.3f} [{c.diff.low:+.3f}, {c.diff.high:+.3f}]"


def anchor_pairs_section(res: StudyResults) -> list[str]:
    """The report's "Anchor sampling at equal CPU time" section; empty without a finished pair."""
    return anchor_pairs_report(res)[0]


def anchor_pairs_report(res: StudyResults) -> tuple[list[str], dict[str, Any] | None]:
    """The report's section and its record (`ANCHOR_PAIRS_FILE`: per pair, each task's sampled − full
    difference with its interval, Holm p and verdict, both sides' costs, the combined verdict and
    what it favours); ``([], None)`` without a finished pair."""
    pairs = anchor_pairs(res)
    if not pairs:
        return [], None
    fam = pair_comparisons(res, pairs)
    by_pair: dict[tuple[str, str], list[Comparison]] = {}
    for c in fam:
        by_pair.setdefault((c.a, c.b), []).append(c)
    margin = res.equivalence_margin
    diff_rows, cost_rows, choice_rows = [], [], []
    record: dict[str, Any] = {"schema": "anchor_pairs", "schema_version": 1, "equivalence_margin": margin,
                              "family_size": len(fam), "pairs": []}
    for pair in pairs:
        cmps = by_pair.get((pair.sampled, pair.full), [])
        for c in cmps:
            p = p_value(c.p_holm, N_RESAMPLES)
            diff_rows.append([f"{pair.sampled} − {pair.full}", c.task, _evidence(c), p, c.verdict])
        s, f = side_cost(res, pair.sampled), side_cost(res, pair.full)
        ratio = None if not (s.fit_cpu_s and f.fit_cpu_s) else s.fit_cpu_s / f.fit_cpu_s
        for label, side in ((pair.sampled, s), (pair.full, f)):
            cost_rows.append([label, f"{pair.fraction:g}" if label == pair.sampled else "1", str(side.seeds),
                              _n(side.frames), _n(side.fit_cpu_s), _n(side.pretrain_wall_s)])
        verdict = _combine([c.verdict for c in cmps])
        choice_rows.append([pair.full, f"{pair.fraction:g}", verdict, CHOICE[verdict],
                            "—" if ratio is None else f"{ratio:.2f}"])
        record["pairs"].append({
            "sampled": pair.sampled, "full": pair.full, "fraction": pair.fraction, "verdict": verdict,
            "favours": CHOICE[verdict], "fit_cpu_ratio": ratio,
            "tasks": [{"task": c.task, "value": None if c.diff is None else float(c.diff.value),
                       "low": None if c.diff is None else float(c.diff.low), "high": None if c.diff is None else float(c.diff.high),
                       "threshold": c.threshold, "p_holm": c.p_holm, "verdict": c.verdict} for c in cmps],
            "cost": {label: asdict(side) for label, side in ((pair.sampled, s), (pair.full, f))}})
    return (["## Anchor sampling at equal CPU time", "",
            "Each row trained from a fraction of its anchors (`anchor_fraction` F < 1, an unbiased estimate of the same "
            "loss) against its full row, given more pretraining frames so that both spend about the same pretraining CPU "
            "time. Difference of 3-step accuracy, sampled − full, on the same test episodes (95 % two-level bootstrap: "
            f"seeds per row, test houses shared); `agrees` (not worse) when the interval lies above −{margin} (the study's "
            "`equivalence_margin`), `disagrees` (worse) when below, under Holm's correction over these "
            f"{len(fam)} comparisons as their own family (they are this package's question, not the reference study's, "
            "so they leave the findings' family as it was).", "",
            md_table(["pair", "task", "sampled − full acc3 [95 % CI]", "p (Holm)", "verdict"], diff_rows), "",
            "What each side spent, mean per seed: pretraining frames; the fit job's CPU-seconds (pretraining, its "
            "evaluation passes and the row's probes, which cost the same for both sides); pretraining wall time (the run's "
            "wall time less its probes').", "",
            md_table(["row", "F", "seeds", "pretraining frames", "fit job CPU-s", "pretraining wall-s"], cost_rows), "",
            md_table(["objective", "F", "verdict", "the evidence favours", "fit CPU-s, sampled / full"], choice_rows), ""]), record
