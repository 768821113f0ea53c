"""The reference study's qualitative findings checked mechanically against a study's numbers."""
from __future__ import annotations

import statistics
from typing import Any

from embodied_aux.artifacts import END_TO_END, STAT_BASELINES
from embodied_aux.study.collect import StudyResults
from embodied_aux.study.reference import TABLE1_OBJECTIVES
from embodied_aux.study.tables import _f, table2_rows

__all__ = ["findings"]

def findings(res: StudyResults, ref: dict[str, Any]) -> list[tuple[str, str, str]]:
    """The reference study's qualitative findings checked against ours: (finding, verdict, evidence).

    Mechanical checks on best-of-seeds numbers; a human reading (seed spread, budgets) goes beside them.
    """
    out: list[tuple[str, str, str]] = []
    objectives = [o.display_label() for o in res.objectives if o.display_label() in res.labels("objective")]
    stat = [b for b in STAT_BASELINES if b in res.labels("baseline")]

    def best(label: str | None, task: str) -> float | None:
        agg = res.acc3(label, task) if label else None
        return agg.best if agg else None

    # 1. Pretrained representations beat the statistical baselines.
    if objectives and stat:
        parts, ok = [], True
        for t in res.tasks:
            floor = max((best(b, t) or 0.0) for b in stat)
            rows = [lab for lab in objectives if best(lab, t) is not None]
            beat = [lab for lab in rows if (best(lab, t) or 0.0) > floor + _TIE]  # a tie is not a win
            ok &= len(beat) == len(rows)
            losers = sorted(set(rows) - set(beat))
            parts.append(f"{t}: {len(beat)}/{len(rows)} rows above the best baseline ({floor:.3f})"
                         + (f"; not: {', '.join(losers)}" if losers else ""))
        out.append(("All pretrained representations beat the statistical baselines.", "agrees" if ok else "disagrees", "; ".join(parts)))
    else:
        out.append(("All pretrained representations beat the statistical baselines.", "not measured", "no objective or baseline rows"))

    # 2. Single-step action objectives beat the other auxiliary losses.
    explore = [o.display_label() for o in res.objectives if list(o.pretrain_tasks) == ["explore"]]
    act = [lab for lab in explore if lab in res.action_labels]  # their plugin declares an action_metric
    other = [lab for lab in explore if lab not in act]
    parts, verdicts = [], []
    for t in res.tasks:
        a = [v for v in (best(lab, t) for lab in act) if v is not None]
        b = [v for v in (best(lab, t) for lab in other) if v is not None]
        if a and b:
            parts.append(f"{t}: action objectives mean {statistics.fmean(a):.3f} vs others {statistics.fmean(b):.3f}; "
                         f"worst action objective {min(a):.3f} vs best other {max(b):.3f}")
            verdicts.append(statistics.fmean(a) > statistics.fmean(b))
    out.append(("Objectives with single-step action prediction beat the other auxiliary losses downstream.",
                _verdict(verdicts), "; ".join(parts) or "needs both groups"))

    # 3. Imitation transfers best to both tasks though others reach higher pretraining action accuracy.
    imit = res.objective("imitation")
    parts, verdicts = [], []
    if imit:
        for t in res.tasks:
            ranked = sorted((v, lab) for lab in objectives if (v := best(lab, t)) is not None)[::-1]
            if ranked and best(imit, t) is not None:
                mine = best(imit, t) or 0.0
                rank = 1 + sum(v > mine + _TIE for v, _ in ranked)  # ties share a rank
                ties = sum(abs(v - mine) <= _TIE for v, lab in ranked if lab != imit)
                parts.append(f"{t}: imitation ranks {rank}/{len(ranked)}{f' (tied with {ties})' if ties else ''} "
                             f"(top: {ranked[0][1]} {ranked[0][0]:.3f})")
                verdicts.append(rank == 1)
        ia = res.action_acc(imit)
        for loss in TABLE1_OBJECTIVES[1:]:
            lab = res.objective(loss)
            oa = res.action_acc(lab) if lab else None
            if ia and oa:
                parts.append(f"pretraining action acc {loss} {oa.best:.3f} vs imitation {ia.best:.3f}")
    out.append(("Imitation of exploration gives the best transfer to both tasks (though simple_inv_dyn and the hindsight "
                "objectives reach higher pretraining action accuracy).", _verdict(verdicts), "; ".join(parts) or "imitation not run"))

    # 4. Each simple variant is equal or better than its original.
    pairs = table2_rows(res, ref)
    measured = [p for p in pairs if p["ours_delta"] is not None]
    good = [p for p in measured if p["ours_delta"] >= -0.005]
    out.append(("Each simple variant is equal or better than its original downstream.",
                "not measured" if not measured else ("agrees" if len(good) == len(measured) else ("partly" if good else "disagrees")),
                f"{len(good)}/{len(measured)} measured pairs have variant >= original (within 0.005); see Table 2"))

    # 5. End-to-end is the upper bound.
    if END_TO_END in res.labels("end_to_end") and objectives:
        parts, verdicts = [], []
        for t in res.tasks:
            e = best(END_TO_END, t)
            top = max(((v, lab) for lab in objectives if (v := best(lab, t)) is not None), default=None)
            if e is not None and top is not None:
                parts.append(f"{t}: end_to_end {e:.3f} vs best objective {top[1]} {top[0]:.3f}")
                verdicts.append(e >= top[0] - _TIE)
        out.append(("The end-to-end model trained from random weights is the upper bound.", _verdict(verdicts), "; ".join(parts)))
    else:
        out.append(("The end-to-end model trained from random weights is the upper bound.", "not measured", "no end_to_end rows"))

    # Control left open by the reference study: imitation on random trajectories.
    rw = res.objective("imitation", "random_walk")
    if rw and imit:
        parts = [f"{t}: imitation@random_walk {_f(best(rw, t))} vs imitation@explore {_f(best(imit, t))}" for t in res.tasks]
        stat_best = {t: max((best(b, t) or 0.0) for b in stat) if stat else None for t in res.tasks}
        parts += [f"{t}: best baseline {_f(stat_best[t])}" for t in res.tasks]
        out.append(("(Open in the reference study) imitation on random trajectories should learn little.", "see evidence",
                    "; ".join(parts)))
    return out


#: accuracies closer than this are a tie (well below seed-to-seed spread; float32 noise is ~1e-7)
_TIE = 1e-3


def _verdict(flags: list[bool]) -> str:
    if not flags:
        return "not measured"
    return "agrees" if all(flags) else ("partly" if any(flags) else "disagrees")
