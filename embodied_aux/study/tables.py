"""The report's tables: the Figure-2 numbers, Table 1 (pretraining action accuracy) and Table 2
(variants against their originals), ours beside the reference study's."""
from __future__ import annotations

import re
from typing import Any

from embodied_aux.data.schema import TASKS
from embodied_aux.markdown import md_table
from embodied_aux.study.resultset import StudyResults
from embodied_aux.study.reference import REFERENCE_LABEL, TABLE1_OBJECTIVES

__all__ = ["md_table", "md_summary", "p_value", "summary_table", "table1", "table2", "table2_rows"]


def p_value(p: float | None, n_resamples: int) -> str:
    """A bootstrap p as every table of the report prints it: below the resolution of ``n_resamples``
    resamples it reads ``< 1/n``, never a false ``0.0000``."""
    if p is None:
        return "—"
    return f"< {1 / n_resamples:.4f}" if p == 0 else f"{p:.4f}"

def _f(x: float | None, digits: int = 3) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def summary_table(res: StudyResults) -> tuple[list[str], list[list[Any]]]:
    """Figure 2 as numbers, per row and task: best and mean over seeds of 3-step accuracy, the mean's
    95 % two-level CI (seeds, then houses with their episodes: `StudyResults.interval`),
    acc3_nontrivial's mean and CI, the number of seeds (also logged to W&B). CI columns end in
    ``ci_low``/``ci_high``; None where unmeasured."""
    header = ["row", "kind", "loss", "pretrain"]
    for t in res.tasks:
        header += [f"{t} acc3 best", f"{t} acc3 mean", f"{t} acc3 ci_low", f"{t} acc3 ci_high",
                   f"{t} acc3_nontrivial mean", f"{t} acc3_nontrivial ci_low", f"{t} acc3_nontrivial ci_high", f"{t} seeds"]
    header += ["pretrain action acc (best)"]
    rows: list[list[Any]] = []
    for label in res.labels():
        first = next(r for r in res.rows if r.label == label)
        row: list[Any] = [label, first.kind, first.loss or "", first.pretrain_tasks if first.kind == "objective" else ""]
        for t in res.tasks:
            agg = res.acc3(label, t)
            ci = res.interval(label, t) if agg else None
            nt = res.interval(label, t, "acc3_nontrivial") if agg else None
            nt_vals = [r.acc3_nontrivial for r in res.rows if r.label == label and r.task == t and r.acc3_nontrivial is not None]
            row += [agg.best if agg else None, agg.mean if agg else None, ci.low if ci else None, ci.high if ci else None,
                    sum(nt_vals) / len(nt_vals) if nt_vals else None, nt.low if nt else None, nt.high if nt else None,
                    len(agg.values) if agg else 0]
        act = res.action_acc(label)
        row.append(act.best if act else None)
        rows.append(row)
    return header, rows


def md_summary(res: StudyResults) -> str:
    """`summary_table` in Markdown, each ``ci_low``/``ci_high`` pair as one ``[low, high]`` cell."""
    header, rows = summary_table(res)
    keep = [i for i, h in enumerate(header) if not h.endswith("ci_high")]
    out_header = [header[i].replace("ci_low", "95% CI") for i in keep]
    cells = []
    for r in rows:
        line = []
        for i in keep:
            if header[i].endswith("ci_low"):
                line.append("—" if r[i] is None or r[i + 1] is None else f"[{r[i]:.3f}, {r[i + 1]:.3f}]")
            else:
                line.append("—" if r[i] is None else _f(r[i]) if isinstance(r[i], float) else str(r[i]))
        cells.append(line)
    return md_table(out_header, cells)


def table1(res: StudyResults, ref: dict[str, Any]) -> str:
    """Pretraining single-step action accuracy of the action-predicting objectives, ours beside theirs."""
    ref1 = ref["table1_pretraining_action_accuracy"]
    n = len(res.seeds)
    header = ["objective", "pretrained on", f"ours: best of {n} seed{'s' if n != 1 else ''}", "ours: mean", "ours: seeds",
              REFERENCE_LABEL]
    rows = []
    shown: set[str] = set()
    for loss in TABLE1_OBJECTIVES:
        label = res.objective(loss)
        agg = res.action_acc(label) if label else None
        rows.append([loss, "explore", _f(agg.best if agg else None), _f(agg.mean if agg else None), str(len(agg.values) if agg else 0),
                     _f(ref1.get(loss))])
        if label:
            shown.add(label)
    for o in res.objectives:  # other rows that define a single-step action metric (no published number)
        label = o.display_label()
        agg = res.action_acc(label)
        if label in shown or agg is None:
            continue
        rows.append([label, "+".join(o.pretrain_tasks), _f(agg.best), _f(agg.mean), str(len(agg.values)), "—"])
    return md_table(header, rows)


_REF_NAME = re.compile(r"^(?P<loss>[a-z_]+)(\(k=(?P<k>\d+)\))?$")


def _resolve(res: StudyResults, ref_name: str, pretrain: str) -> tuple[str | None, str]:
    """Our row for a reference name like ``cpca(k=4)``: same loss and horizon, same pretraining set
    if we ran it, else the explore-pretrained one (flagged)."""
    m = _REF_NAME.match(ref_name)
    if not m:
        return None, ""
    loss, k = m.group("loss"), (int(m.group("k")) if m.group("k") else None)
    label = res.objective(loss, pretrain, k)
    if label:
        return label, ""
    for other in TASKS:  # every pretraining set, in the schema's order
        label = res.objective(loss, other, k)
        if label:
            return label, f" (pretrained on {other})"
    return None, ""


def table2_rows(res: StudyResults, ref: dict[str, Any]) -> list[dict[str, Any]]:
    """Each reference variant/original pair with our best-of-seeds numbers beside theirs."""
    out = []
    for r in ref["table2_variants_acc3"]:
        task = r["task"]
        o_label, o_note = _resolve(res, r["original"], r["pretrain"])
        v_label, v_note = _resolve(res, r["variant"], r["pretrain"])
        o = res.acc3(o_label, task) if o_label and task in res.tasks else None
        v = res.acc3(v_label, task) if v_label and task in res.tasks else None
        ours_delta = (v.best - o.best) if (o and v) else None
        ref_delta = r["variant_acc3"] - r["original_acc3"]
        out.append({**r, "ours_original": o.best if o else None, "ours_variant": v.best if v else None,
                    "ours_delta": ours_delta, "ref_delta": ref_delta, "original_row": o_label, "variant_row": v_label,
                    "original_label": (o_label or r["original"]) + o_note,
                    "variant_label": (v_label or r["variant"]) + v_note})
    return out


def _agree(ours: float | None, theirs: float, tie: float) -> str:
    if ours is None:
        return "not measured"
    # The reference's claim is "variant >= original"; compare signs with the study's equivalence
    # margin as the tie band (a difference smaller than it is practically zero).
    if theirs >= -tie:
        return "agrees" if ours >= -tie else "disagrees"
    return "agrees" if ours < tie else "disagrees"


def table2(res: StudyResults, ref: dict[str, Any]) -> str:
    header = ["pretrain", "task", "original", "ours", "variant", "ours", "ours: variant − original",
              f"{REFERENCE_LABEL}: original", "reference: variant", "reference: variant − original", "same direction?"]
    rows = []
    for r in table2_rows(res, ref):
        rows.append([r["pretrain"], r["task"], r["original_label"], _f(r["ours_original"]), r["variant_label"],
                     _f(r["ours_variant"]), _f(r["ours_delta"]) if r["ours_delta"] is None else f"{r['ours_delta']:+.3f}",
                     _f(r["original_acc3"]), _f(r["variant_acc3"]), f"{r['ref_delta']:+.3f}",
                     _agree(r["ours_delta"], r["ref_delta"], res.equivalence_margin)])
    return md_table(header, rows)
