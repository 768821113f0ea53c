"""The reference study's qualitative findings checked against a study's numbers, with uncertainty.

Every finding and control is decided by *comparisons*: differences of 3-step accuracy (controls:
also ``acc3_nontrivial``) between two rows on the same test episodes, each with its two-level
bootstrap CI (`embodied_aux.stats`, definition 7: seeds drawn per row, then houses with all their
episodes, shared by both rows; seeds averaged). How a comparison reads:

1. **Family-wise error**: the findings and the controls together make one family of comparisons
   (`comparisons`: each counted once, however many findings use it). Each has a bootstrap
   p-value-equivalent against its threshold (`embodied_aux.stats.Difference.p_value`: the smallest
   alpha at which its two-sided percentile interval excludes the threshold), and Holm's step-down
   (`embodied_aux.stats.holm`) adjusts them so that the chance of resolving any comparison
   wrongly stays at most 5 %. A comparison is resolved only when its Holm-adjusted p is below 0.05.
2. **Verdict** (`verdict_of`): ``agrees`` / ``disagrees`` when the comparison is resolved and its
   CI lies on the side of the threshold the finding predicts / the other side, ``unresolved``
   otherwise. The threshold is 0, except for "equal or better" (finding 4): ``-margin``, the study's
   ``equivalence_margin`` (`embodied_aux.study.config.StudyConfig`), so a variant resolved within
   the margin of its original agrees and one resolved below ``-margin`` disagrees.
3. **Uninformative**: a row is *on the floor* for a task when its ``acc3_nontrivial`` CI is not
   above the best statistical baseline's (`left_floor`; a baseline is on the floor by this rule).
   A comparison of two rows on the floor reads ``uninformative``, never agrees or disagrees: two
   rows that both failed to learn anything beyond the statistics are not equal, they are untested.
   Uninformative comparisons stay in the family (they were made), so they still count for Holm.

4. **Whose rows**: the findings speak of the reference study's representations, so they are checked on
   its objectives pretrained as it pretrained them, from every anchor (`finding_rows`). Rows a study
   adds beside them (Ye et al.'s objectives, imitation on random walks, anchor-sampled variants)
   are in the tables and in their own sections (controls, anchor sampling), not in these verdicts:
   the random-walk row is the open control's subject, and a sampled variant is the same objective
   counted twice.

A finding checked on several comparisons disagrees when one disagrees, agrees when all agree, is
unresolved when one is unresolved, and uninformative otherwise (the rest agree or are
uninformative). Rows without per-episode scores (results from before they were saved) leave a
comparison ``unresolved`` and say so.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Iterator

from embodied_aux.artifacts import END_TO_END, STAT_BASELINES
from embodied_aux.stats import CONFIDENCE, Difference, Interval, holm
from embodied_aux.study.resultset import StudyResults
from embodied_aux.study.config import EQUIVALENCE_MARGIN
from embodied_aux.study.reference import REFERENCE, REFERENCE_OBJECTIVES, TABLE1_OBJECTIVES
from embodied_aux.study.tables import table2_rows

__all__ = ["ALPHA", "CONTROL_METRICS", "FLOOR_METRIC", "Comparison", "Comparisons", "best_baseline", "comparisons",
           "controls", "deciding", "finding_rows", "findings", "findings_record", "floor_rows", "left_floor", "verdict_of"]

#: family-wise error rate the comparisons are held to (Holm), the complement of the CIs' level
ALPHA = round(1 - CONFIDENCE, 10)
#: the accuracy a row must beat the best baseline on to be off the floor: steps a baseline cannot copy
FLOOR_METRIC = "acc3_nontrivial"


def verdict_of(diff: Interval | None, expect: str = "positive", *, margin: float = EQUIVALENCE_MARGIN,
               p_holm: float | None = None) -> str:
    """``agrees`` / ``disagrees`` / ``unresolved`` for a difference predicted to be ``positive``
    (threshold 0) or ``non_negative`` (threshold ``-margin``), resolved only when its Holm-adjusted
    p (``p_holm``; None: not adjusted) is below `ALPHA` (module docstring, 2).

    >>> verdict_of(Interval(0.02, 0.01, 0.03)), verdict_of(Interval(-0.02, -0.03, -0.01)), verdict_of(Interval(0.0, -0.01, 0.01))
    ('agrees', 'disagrees', 'unresolved')
    >>> verdict_of(Interval(0.0, -0.004, 0.004), "non_negative"), verdict_of(Interval(-0.01, -0.02, -0.006), "non_negative")
    ('agrees', 'disagrees')
    >>> verdict_of(Interval(0.02, 0.01, 0.03), p_holm=0.2), verdict_of(None)
    ('unresolved', 'unresolved')
    """
    if diff is None or (p_holm is not None and p_holm >= ALPHA):
        return "unresolved"
    threshold = -margin if expect == "non_negative" else 0.0
    if diff.low > threshold:
        return "agrees"
    if diff.high < threshold:
        return "disagrees"
    return "unresolved"


@dataclass
class Comparison:
    """One difference ``a − b`` that findings or controls decide on, and how it reads."""

    number: int  #: its place in the family (1-based), as the report numbers it
    a: str
    b: str
    task: str
    metric: str
    expect: str  #: ``positive`` or ``non_negative`` (`verdict_of`)
    margin: float  #: the equivalence margin of a ``non_negative`` comparison (0 otherwise)
    diff: Difference | None
    on_floor: bool  #: both sides on the floor for ``task``: uninformative
    used_by: list[str] = field(default_factory=list)
    p_holm: float | None = None  #: Holm-adjusted p (None until `Comparisons.adjust`, or without scores)

    @property
    def name(self) -> str:
        return f"{self.a} − {self.b}"

    @property
    def threshold(self) -> float:
        return -self.margin if self.expect == "non_negative" else 0.0

    @property
    def p(self) -> float | None:
        """Unadjusted bootstrap p against `threshold` (None without per-episode scores)."""
        return None if self.diff is None else self.diff.p_value(self.threshold)

    @property
    def verdict(self) -> str:
        if self.on_floor:
            return "uninformative"
        return verdict_of(self.diff, self.expect, margin=self.margin, p_holm=self.p_holm)

    def evidence(self) -> str:
        """``value [low, high] (#n)``, or why there is none."""
        if self.diff is None:
            return f"no per-episode scores (#{self.number})"
        d = self.diff
        return f"{d.value:+.3f} [{d.low:+.3f}, {d.high:+.3f}] (#{self.number})"


def _side(side: str | list[str]) -> tuple[str, ...]:
    return (side,) if isinstance(side, str) else tuple(side)


def _side_name(side: str | list[str]) -> str:
    labels = _side(side)
    return labels[0] if len(labels) == 1 else f"mean of {len(labels)} ({', '.join(labels)})"


class Comparisons:
    """The family of comparisons of one study (module docstring, 1): each made once by `compare`,
    then Holm-adjusted together by `adjust`."""

    def __init__(self, res: StudyResults) -> None:
        self.res = res
        self._by_key: dict[tuple[Any, ...], Comparison] = {}
        self.adjusted = False

    def compare(self, a: str | list[str], b: str | list[str], task: str, metric: str = "acc3", expect: str = "positive",
                used_by: str = "") -> Comparison:
        """The comparison ``a − b`` on ``task`` and ``metric`` (a list side is the rows' pooled mean),
        made on first use; ``used_by`` names what it decides."""
        key = (_side(a), _side(b), task, metric, expect)
        cmp = self._by_key.get(key)
        if cmp is None:
            if self.adjusted:
                raise RuntimeError(f"comparison {_side_name(a)} − {_side_name(b)} on {task} made after the family was adjusted")
            margin = self.res.equivalence_margin if expect == "non_negative" else 0.0
            floor = self._on_floor(a, task) and self._on_floor(b, task)
            cmp = Comparison(len(self._by_key) + 1, _side_name(a), _side_name(b), task, metric, expect, margin,
                             self.res.difference(a, b, task, metric), floor)
            self._by_key[key] = cmp
        if used_by and used_by not in cmp.used_by:
            cmp.used_by.append(used_by)
        return cmp

    def _on_floor(self, side: str | list[str], task: str) -> bool:
        """Every row of the side is on the floor (not merely without an interval)."""
        return all(left_floor(self.res, label, task) is False for label in _side(side))

    def adjust(self) -> None:
        """Holm's step-down over every comparison with a p (those without per-episode scores are
        not tested and cannot be resolved)."""
        tested = self.tested
        for cmp, p in zip(tested, holm([c.p for c in tested])):  # type: ignore[misc]
            cmp.p_holm = p
        self.adjusted = True

    @property
    def tested(self) -> list[Comparison]:
        return [c for c in self._by_key.values() if c.p is not None]

    def __iter__(self) -> Iterator[Comparison]:
        return iter(self._by_key.values())

    def __len__(self) -> int:
        return len(self._by_key)


def comparisons(res: StudyResults, ref: dict[str, Any] | None = None) -> Comparisons:
    """Every comparison `findings` and `controls` decide on, Holm-adjusted as one family."""
    fam = Comparisons(res)
    _findings(res, ref or REFERENCE, fam)  # first pass: make the comparisons (the text is discarded)
    _controls(res, fam)
    fam.adjust()
    return fam


def _combine(verdicts: list[str]) -> str:
    if not verdicts:
        return "not measured"
    if "disagrees" in verdicts:
        return "disagrees"
    if all(v == "agrees" for v in verdicts):
        return "agrees"
    return "unresolved" if "unresolved" in verdicts else "uninformative"


def _d(diff: Interval | None) -> str:
    return "no per-episode scores" if diff is None else f"{diff.value:+.3f} [{diff.low:+.3f}, {diff.high:+.3f}]"


def _counts(verdicts: list[str]) -> str:
    return ", ".join(f"{verdicts.count(v)} {v}" for v in ("agrees", "disagrees", "unresolved", "uninformative") if v in verdicts)


def findings(res: StudyResults, ref: dict[str, Any], family: Comparisons | None = None) -> list[tuple[str, str, str]]:
    """The reference study's qualitative findings checked against ours: (finding, verdict, evidence).

    Each deciding difference is a two-level bootstrap CI, resolved under Holm across ``family``
    (default: `comparisons` of ``res`` and ``ref``); evidence names each comparison's number in it.
    """
    return _findings(res, ref, family if family is not None else comparisons(res, ref))


def finding_rows(res: StudyResults) -> list[str]:
    """The objective rows the reference study's findings are checked on (module docstring, 4): its
    objectives (`REFERENCE_OBJECTIVES`), each pretrained on the trajectories it used, from every
    anchor (no ``anchor_fraction`` below 1), that have results."""
    have = set(res.labels("objective"))
    return [o.display_label() for o in res.objectives
            if o.display_label() in have and o.loss in REFERENCE_OBJECTIVES
            and list(o.pretrain_tasks) == [REFERENCE_OBJECTIVES[o.loss]]
            and float(o.loss_args.get("anchor_fraction", 1.0)) >= 1.0]


def _findings(res: StudyResults, ref: dict[str, Any], fam: Comparisons) -> list[tuple[str, str, str]]:
    out: list[tuple[str, str, str]] = []
    objectives = finding_rows(res)
    stat = [b for b in STAT_BASELINES if b in res.labels("baseline")]

    def mean(label: str | None, task: str) -> float | None:
        agg = res.acc3(label, task) if label else None
        return agg.mean if agg else None

    # 1. Pretrained representations beat the statistical baselines: every row against the best baseline.
    if objectives and stat:
        parts, verdicts = [], []
        for t in res.tasks:
            floor = max(stat, key=lambda b: mean(b, t) or 0.0)
            rows = [lab for lab in objectives if mean(lab, t) is not None]
            if not rows:
                continue
            cmps = {lab: fam.compare(lab, floor, t, used_by="finding 1") for lab in rows}
            row_verdicts = [c.verdict for c in cmps.values()]
            gap = {lab: c.diff.value if c.diff else (mean(lab, t) or 0.0) - (mean(floor, t) or 0.0) for lab, c in cmps.items()}
            weakest = min(rows, key=gap.__getitem__)
            verdicts.append(_combine(row_verdicts))
            parts.append(f"{t}: rows against {floor}: {_counts(row_verdicts)}; weakest {weakest} − {floor} "
                         f"{cmps[weakest].evidence()}")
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
            c = fam.compare(a, b, t, used_by="finding 2")
            verdicts.append(c.verdict)
            parts.append(f"{t}: mean of {len(a)} action objectives − mean of {len(b)} others {c.evidence()}")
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
                c = fam.compare(imit, top, t, used_by="finding 3")
                verdicts.append(c.verdict)
                parts.append(f"{t}: imitation − best other ({top}) {c.evidence()}")
        ia = res.action_acc(imit)
        for loss in TABLE1_OBJECTIVES[1:]:
            lab = res.objective(loss)
            oa = res.action_acc(lab) if lab else None
            if ia and oa:
                parts.append(f"pretraining action acc {loss} {oa.best:.3f} vs imitation {ia.best:.3f}")
    out.append(("Imitation of exploration gives the best transfer to both tasks (though simple_inv_dyn and the hindsight "
                "objectives reach higher pretraining action accuracy).", _combine(verdicts), "; ".join(parts) or "imitation not run"))

    # 4. Each simple variant is equal or better than its original (variant − original > -margin).
    pairs = [p for p in table2_rows(res, ref) if p["ours_delta"] is not None]
    verdicts, parts = [], []
    for p in pairs:
        c = fam.compare(p["variant_row"], p["original_row"], p["task"], expect="non_negative", used_by="finding 4")
        verdicts.append(c.verdict)
        parts.append(f"{p['task']} {p['variant_row']} − {p['original_row']} {c.evidence()}")
    summary = (f"equivalence margin {res.equivalence_margin} (study option `equivalence_margin`): a pair agrees when "
               f"its CI lies above −{res.equivalence_margin}, disagrees when below; {len(pairs)} pairs: {_counts(verdicts)}; "
               + "; ".join(parts)) if pairs else "see Table 2"
    out.append(("Each simple variant is equal or better than its original downstream.", _combine(verdicts), summary))

    # 5. End-to-end is the upper bound: end_to_end against the best objective.
    if END_TO_END in res.labels("end_to_end") and objectives:
        parts, verdicts = [], []
        for t in res.tasks:
            rows = [lab for lab in objectives if mean(lab, t) is not None]
            if mean(END_TO_END, t) is not None and rows:
                top = max(rows, key=lambda lab: mean(lab, t) or 0.0)
                c = fam.compare(END_TO_END, top, t, used_by="finding 5")
                verdicts.append(c.verdict)
                parts.append(f"{t}: end_to_end − best objective ({top}) {c.evidence()}")
        out.append(("The end-to-end model trained from random weights is the upper bound.", _combine(verdicts), "; ".join(parts)))
    else:
        out.append(("The end-to-end model trained from random weights is the upper bound.", "not measured", "no end_to_end rows"))

    # Control left open by the reference study: imitation on random trajectories.
    rw = res.objective("imitation", "random_walk")
    if rw and imit:
        parts, verdicts = [], []
        for t in res.tasks:
            c = fam.compare(imit, rw, t, used_by="open control")
            verdicts.append(c.verdict)
            parts.append(f"{t}: imitation@explore − imitation@random_walk {c.evidence()}")
            if stat:  # evidence only (it decides nothing, so it is not in the family)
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


def left_floor(res: StudyResults, label: str, task: str) -> bool | None:
    """Whether a row has left the floor on ``task``: its `FLOOR_METRIC` CI lies entirely above the
    best statistical baseline's (low end above the baseline's high end). None when there is no
    baseline or either has no per-episode scores (the floor is unknown)."""
    best = best_baseline(res, task, FLOOR_METRIC)
    if best is None or res.acc3(label, task) is None:
        return None
    row, base = res.interval(label, task, FLOOR_METRIC), res.interval(best, task, FLOOR_METRIC)
    if row is None or base is None:
        return None
    return bool(row.low > base.high)


def floor_rows(res: StudyResults) -> list[tuple[str, str, bool | None, Interval | None, str | None, Interval | None]]:
    """Per row and task: (row, task, left the floor, its `FLOOR_METRIC` CI, best baseline, that
    baseline's CI), for the report's table (`left_floor`)."""
    out = []
    for task in res.tasks:
        best = best_baseline(res, task, FLOOR_METRIC)
        base = res.interval(best, task, FLOOR_METRIC) if best else None
        for label in res.labels():
            if res.acc3(label, task) is None:
                continue
            out.append((label, task, left_floor(res, label, task), res.interval(label, task, FLOOR_METRIC), best, base))
    return out


def controls(res: StudyResults, family: Comparisons | None = None) -> list[tuple[str, str, str, str]]:
    """The comparisons a study must resolve before its findings mean anything (issue #16 item 6):
    ``end_to_end`` and ``imitation`` (explore) each against the best statistical baseline, and
    ``imitation`` on exploration against ``imitation`` on random walks; per task and metric in
    `CONTROL_METRICS`. Returns (comparison, task, metric, verdict: difference [CI] (#n)) rows; a
    positive difference is the expected side (`verdict_of`), resolved under Holm across ``family``
    (default: `comparisons` of ``res`` with the shipped reference). Rows a study did not run are left out.
    """
    return _controls(res, family if family is not None else comparisons(res))


def _controls(res: StudyResults, fam: Comparisons) -> list[tuple[str, str, str, str]]:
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
                c = fam.compare(a, b, task, metric, used_by="controls")  # type: ignore[arg-type]
                out.append((f"{a} − {b}", task, metric, f"{c.verdict}: {c.evidence()}"))
    return out


#: what each finding's comparisons are marked with (`Comparison.used_by`), in `findings`' order
FINDING_TAGS = ("finding 1", "finding 2", "finding 3", "finding 4", "finding 5", "open control")


def deciding(cmps: list[Comparison], verdict: str) -> Comparison | None:
    """The comparison that decides a finding's ``verdict``: among those that read the same, the one
    nearest its threshold (the weakest agreement, the narrowest miss); None without one."""
    same = [c for c in cmps if c.verdict == verdict and c.diff is not None] or [c for c in cmps if c.diff is not None]
    if not same:
        return None
    return min(same, key=lambda c: abs(c.diff.value - c.threshold))  # type: ignore[union-attr]


def findings_record(res: StudyResults, found: list[tuple[str, str, str]], fam: Comparisons) -> dict[str, Any]:
    """``findings.json``: every row's mean acc3 and `FLOOR_METRIC` per task with their two-level
    intervals and whether it left the floor, every finding with its verdict and deciding
    comparison, and the whole family (each comparison's difference, interval, threshold, p and Holm
    p), for docs generated from a study's results instead of copied by hand."""
    def interval(label: str, task: str, metric: str) -> dict[str, float] | None:
        iv = res.interval(label, task, metric)
        return None if iv is None else {"value": float(iv.value), "low": float(iv.low), "high": float(iv.high)}

    rows = []
    for label in res.labels():
        for task in res.tasks:
            agg = res.acc3(label, task)
            if agg is None:
                continue
            rows.append({"label": label, "kind": res.kind_of(label), "task": task, "seeds": len(agg.values),
                         "best": agg.best, "mean": agg.mean, "acc3": interval(label, task, "acc3"),
                         FLOOR_METRIC: interval(label, task, FLOOR_METRIC), "left_floor": left_floor(res, label, task)})

    def comparison(c: Comparison) -> dict[str, Any]:
        d = c.diff
        return {"number": c.number, "a": c.a, "b": c.b, "task": c.task, "metric": c.metric, "expect": c.expect,
                "threshold": c.threshold, "value": None if d is None else float(d.value),
                "low": None if d is None else float(d.low), "high": None if d is None else float(d.high),
                "p": c.p, "p_holm": c.p_holm, "on_floor": c.on_floor, "verdict": c.verdict, "used_by": list(c.used_by)}

    out = []
    for (text, verdict, evidence), tag in zip(found, FINDING_TAGS):
        cmps = [c for c in fam if tag in c.used_by]
        top = deciding(cmps, verdict)
        counts = {v: sum(c.verdict == v for c in cmps) for v in ("agrees", "disagrees", "unresolved", "uninformative")}
        out.append({"tag": tag, "finding": text, "verdict": verdict, "evidence": evidence, "counts": counts,
                    "comparisons": [c.number for c in cmps], "deciding": None if top is None else top.number})
    return {"schema": "study_findings", "schema_version": 1, "alpha": ALPHA, "family_size": len(fam),
            "tested": len(fam.tested), "rows": rows, "findings": out, "comparisons": [comparison(c) for c in fam]}
