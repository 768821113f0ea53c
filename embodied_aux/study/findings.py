"""The reference study's qualitative findings checked against a study's numbers, with uncertainty.

Every finding is decided by a *difference* of 3-step accuracy on the same test episodes (a paired
bootstrap over episodes, seeds averaged: `embodied_aux.stats` definitions 2 and 3), and its verdict
is ``agrees`` / ``disagrees`` when the 95 % CI of that difference excludes 0 on the side the
finding predicts / the other side, and ``unresolved`` when it contains 0. Findings checked on both
tasks agree only when both agree and disagree when either disagrees. The deciding difference and its
CI are the evidence. Rows without per-episode scores (results from before they were saved) leave a
finding ``unresolved`` and say so.
"""
from __future__ import annotations

from typing import Any

from embodied_aux.artifacts import END_TO_END, STAT_BASELINES
from embodied_aux.stats import Interval
from embodied_aux.study.collect import StudyResults
from embodied_aux.study.reference import TABLE1_OBJECTIVES
from embodied_aux.study.tables import table2_rows

__all__ = ["CONTROL_METRICS", "best_baseline", "controls", "findings", "verdict_of"]

#: "equal or better" (finding 4) holds when the difference's CI lies above -EQUIVALENCE
EQUIVALENCE = 0.005


def verdict_of(diff: Interval | None, expect: str = "positive") -> str:
    """``agrees`` / ``disagrees`` / ``unresolved`` for a difference predicted to be ``positive``
    (or ``non_negative``: > -`EQUIVALENCE`).

    >>> verdict_of(Interval(0.02, 0.01, 0.03)), verdict_of(Interval(-0.02, -0.03, -0.01)), verdict_of(Interval(0.0, -0.01, 0.01))
    ('agrees', 'disagrees', 'unresolved')
    >>> verdict_of(Interval(0.0, -0.004, 0.004), "non_negative"), verdict_of(None)
    ('agrees', 'unresolved')
    """
    if diff is None:
        return "unresolved"
    if diff.high < 0:
        return "disagrees"
    if expect == "non_negative":
        return "agrees" if diff.low > -EQUIVALENCE else "unresolved"
    return "agrees" if diff.low > 0 else "unresolved"


def _combine(verdicts: list[str]) -> str:
    if not verdicts:
        return "not measured"
    if "disagrees" in verdicts:
        return "disagrees"
    return "agrees" if all(v == "agrees" for v in verdicts) else "unresolved"


def _d(diff: Interval | None) -> str:
    return "no per-episode scores" if diff is None else f"{diff.value:+.3f} [{diff.low:+.3f}, {diff.high:+.3f}]"


def findings(res: StudyResults, ref: dict[str, Any]) -> list[tuple[str, str, str]]:
    """The reference study's qualitative findings checked against ours: (finding, verdict, evidence).

    Each deciding difference is a seed-averaged paired bootstrap CI over test episodes (module docstring).
    """
    out: list[tuple[str, str, str]] = []
    objectives = [o.display_label() for o in res.objectives if o.display_label() in res.labels("objective")]
    stat = [b for b in STAT_BASELINES if b in res.labels("baseline")]

    def mean(label: str | None, task: str) -> float | None:
        agg = res.acc3(label, task) if label else None
        return agg.mean if agg else None

    # 1. Pretrained representations beat the statistical baselines: deciding is the weakest row
    #    against the best baseline.
    if objectives and stat:
        parts, verdicts = [], []
        for t in res.tasks:
            floor = max(stat, key=lambda b: mean(b, t) or 0.0)
            rows = [lab for lab in objectives if mean(lab, t) is not None]
            if not rows:
                continue
            diffs = {lab: res.difference(lab, floor, t) for lab in rows}
            row_verdicts = [verdict_of(d) for d in diffs.values()]
            weakest = min(rows, key=lambda lab: (diffs[lab].value if diffs[lab] else (mean(lab, t) or 0.0) - (mean(floor, t) or 0.0)))
            verdicts.append(_combine(row_verdicts))
            parts.append(f"{t}: {row_verdicts.count('agrees')}/{len(rows)} rows resolved above {floor} "
                         f"({row_verdicts.count('disagrees')} below); weakest {weakest} − {floor} {_d(diffs[weakest])}")
        out.append(("All pretrained representations beat the statistical baselines.", _combine(verdicts), "; ".join(parts)))
    else:
        out.append(("All pretrained representations beat the statistical baselines.", "not measured", "no objective or baseline rows"))

    # 2. Single-step action objectives beat the other auxiliary losses: the pooled means of the groups.
    explore = [o.display_label() for o in res.objectives if list(o.pretrain_tasks) == ["explore"]]
    act = [lab for lab in explore if lab in res.action_labels and lab in objectives]  # their plugin declares an action_metric
    other = [lab for lab in explore if lab not in act and lab in objectives]
    parts, verdicts = [], []
    for t in res.tasks:
        a = [lab for lab in act if mean(lab, t) is not None]
        b = [lab for lab in other if mean(lab, t) is not None]
        if a and b:
            d = res.difference(a, b, t)
            verdicts.append(verdict_of(d))
            parts.append(f"{t}: mean of {len(a)} action objectives − mean of {len(b)} others {_d(d)}")
    out.append(("Objectives with single-step action prediction beat the other auxiliary losses downstream.",
                _combine(verdicts), "; ".join(parts) or "needs both groups"))

    # 3. Imitation transfers best to both tasks: imitation against the best other objective.
    imit = res.objective("imitation")
    parts, verdicts = [], []
    if imit:
        for t in res.tasks:
            others = [lab for lab in objectives if lab != imit and mean(lab, t) is not None]
            if others and mean(imit, t) is not None:
                top = max(others, key=lambda lab: mean(lab, t) or 0.0)
                d = res.difference(imit, top, t)
                verdicts.append(verdict_of(d))
                parts.append(f"{t}: imitation − best other ({top}) {_d(d)}")
        ia = res.action_acc(imit)
        for loss in TABLE1_OBJECTIVES[1:]:
            lab = res.objective(loss)
            oa = res.action_acc(lab) if lab else None
            if ia and oa:
                parts.append(f"pretraining action acc {loss} {oa.best:.3f} vs imitation {ia.best:.3f}")
    out.append(("Imitation of exploration gives the best transfer to both tasks (though simple_inv_dyn and the hindsight "
                "objectives reach higher pretraining action accuracy).", _combine(verdicts), "; ".join(parts) or "imitation not run"))

    # 4. Each simple variant is equal or better than its original (variant − original > -EQUIVALENCE).
    pairs = [p for p in table2_rows(res, ref) if p["ours_delta"] is not None]
    verdicts, parts = [], []
    for p in pairs:
        d = res.difference(p["variant_row"], p["original_row"], p["task"])
        verdicts.append(verdict_of(d, "non_negative"))
        parts.append(f"{p['task']} {p['variant_row']} − {p['original_row']} {_d(d)}")
    summary = (f"{verdicts.count('agrees')}/{len(pairs)} pairs resolved >= original (CI above −{EQUIVALENCE}), "
               f"{verdicts.count('disagrees')} resolved below; " + "; ".join(parts)) if pairs else "see Table 2"
    out.append(("Each simple variant is equal or better than its original downstream.", _combine(verdicts), summary))

    # 5. End-to-end is the upper bound: end_to_end against the best objective.
    if END_TO_END in res.labels("end_to_end") and objectives:
        parts, verdicts = [], []
        for t in res.tasks:
            rows = [lab for lab in objectives if mean(lab, t) is not None]
            if mean(END_TO_END, t) is not None and rows:
                top = max(rows, key=lambda lab: mean(lab, t) or 0.0)
                d = res.difference(END_TO_END, top, t)
                verdicts.append(verdict_of(d))
                parts.append(f"{t}: end_to_end − best objective ({top}) {_d(d)}")
        out.append(("The end-to-end model trained from random weights is the upper bound.", _combine(verdicts), "; ".join(parts)))
    else:
        out.append(("The end-to-end model trained from random weights is the upper bound.", "not measured", "no end_to_end rows"))

    # Control left open by the reference study: imitation on random trajectories.
    rw = res.objective("imitation", "random_walk")
    if rw and imit:
        parts, verdicts = [], []
        for t in res.tasks:
            d = res.difference(imit, rw, t)
            verdicts.append(verdict_of(d))
            parts.append(f"{t}: imitation@explore − imitation@random_walk {_d(d)}")
            if stat:
                floor = max(stat, key=lambda b: mean(b, t) or 0.0)
                parts.append(f"{t}: imitation@random_walk − {floor} {_d(res.difference(rw, floor, t))}")
        out.append(("(Open in the reference study) imitation on random trajectories should learn little.", _combine(verdicts),
                    "; ".join(parts)))
    return out


#: the metrics every control is decided on: the reference study's headline and the steps where a
#: baseline has nothing to copy (`acc3_nontrivial`, docs/probe.md)
CONTROL_METRICS = ("acc3", "acc3_nontrivial")


def best_baseline(res: StudyResults, task: str, metric: str) -> str | None:
    """The statistical baseline with the highest ``metric`` on ``task`` (its episode-pooled value;
    the mean over seeds where a baseline has no per-episode scores)."""
    stat = [b for b in STAT_BASELINES if b in res.labels("baseline")]

    def value(label: str) -> float:
        iv = res.interval(label, task, metric)
        if iv is not None:
            return float(iv.value)
        agg = res.acc3(label, task) if metric == "acc3" else None
        return agg.mean if agg else float("-inf")

    return max(stat, key=value) if stat else None


def controls(res: StudyResults) -> list[tuple[str, str, str, str]]:
    """The comparisons a study must resolve before its findings mean anything (issue #16 item 6):
    ``end_to_end`` and ``imitation`` (explore) each against the best statistical baseline, and
    ``imitation`` on exploration against ``imitation`` on random walks; per task and metric in
    `CONTROL_METRICS`. Returns (comparison, task, metric, verdict: difference [CI]) rows; a positive
    difference is the expected side (`verdict_of`). Rows a study did not run are left out.
    """
    present = set(res.labels())
    imit, rw = res.objective("imitation"), res.objective("imitation", "random_walk")
    out: list[tuple[str, str, str, str]] = []
    for task in res.tasks:
        for metric in CONTROL_METRICS:
            best = best_baseline(res, task, metric)
            pairs = [(END_TO_END, best), (imit, best), (imit, rw)]
            for a, b in pairs:
                if a not in present or b not in present:
                    continue
                d = res.difference(a, b, task, metric)
                out.append((f"{a} − {b}", task, metric, f"{verdict_of(d)}: {_d(d)}"))
    return out
