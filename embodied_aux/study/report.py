"""Build a study's report: ``results.csv``, the Figure-2-style chart and ``report.md`` (and the W&B summary).

The parts live by concern: `~embodied_aux.study.reference` (the reference study's numbers),
`~embodied_aux.study.collect` (reading runs), `~embodied_aux.study.tables`,
`~embodied_aux.study.findings`, `~embodied_aux.study.chart` and `~embodied_aux.study.wandb_log`.
This module puts them together and re-exports the names callers use.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from embodied_aux.atomic import atomic_write_text
from embodied_aux.stats import Interval
from embodied_aux.study.chart import plot_figure2
from embodied_aux.study.collect import Aggregate, StudyResults, collect
from embodied_aux.study.features import sections
from embodied_aux.study.findings import (ALPHA, FLOOR_METRIC, Comparisons, comparisons, controls, finding_rows, findings,
                                        findings_record, floor_rows)
from embodied_aux.study.reference import REFERENCE, REFERENCE_LABEL, TABLE1_OBJECTIVES, load_reference
from embodied_aux.study.results import write_csv
from embodied_aux.study.tables import md_summary, md_table, p_value, table1, table2
from embodied_aux.study.wandb_log import log_to_wandb, resolve_wandb_mode

__all__ = ["REFERENCE", "REFERENCE_LABEL", "StudyResults", "Aggregate", "collect", "build_report", "log_to_wandb",
           "resolve_wandb_mode", "TABLE1_OBJECTIVES", "load_reference"]



def build_report(out: Path, ref: dict[str, Any] | None = None, chart_name: str = "figure2.png") -> StudyResults:
    """Write ``results.csv``, the chart and ``report.md`` into ``out`` from its finished runs (and,
    with ``probe.budgets``, ``curves.csv`` and a learning-curve figure per task)."""
    ref = ref or REFERENCE
    res = collect(out)  # the features' results included (curve rows, closed-loop success/SPL, decoding)
    write_csv(res.rows + res.curve_rows, out / "results.csv", res.csv_columns())
    chart = out / chart_name
    if res.rows:
        plot_figure2(res, chart)
    n = len(res.seeds)
    done = len({r.run_dir for r in res.rows})
    fam = comparisons(res, ref)
    ctl = controls(res, fam)
    found = findings(res, ref, fam)
    atomic_write_text(out / "findings.json", json.dumps(findings_record(res, found, fam), indent=1) + "\n")
    lines = [
        f"# Study `{res.name}`",
        "",
        f"Seeds: {', '.join(map(str, res.seeds))}; probe tasks: {', '.join(res.tasks)}; "
        f"{done} finished runs/baselines. Raw numbers: [`results.csv`](results.csv) (one row per run and task).",
        "",
        f"The **{REFERENCE_LABEL}** column holds the published numbers of {ref.get('source', 'the reference study')} "
        "They are theirs, not ours: different houses, renderer, backbone and budgets.",
        "",
        "## Figure 2: downstream 3-step accuracy",
        "",
        f"One panel per task, its y-axis spanning the data. Bar: mean of {n} seed{'s' if n != 1 else ''}; whisker: its 95 % "
        "two-level bootstrap CI (the row's seeds drawn with replacement, then the test houses, each with all its episodes; "
        "min..max over seeds for rows without per-episode scores); dots: each seed. Lines: the statistical baselines. Grey "
        "background: the end-to-end upper bound. The table gives best of seeds (as the reference study reports), mean with "
        "its CI, and `acc3_nontrivial` (acc3 on steps whose target is not the training split's modal plan) with its CI; "
        "`results.csv` holds every accuracy, its CI over that run's test episodes alone and the breakdown by plan class "
        "per run, task and seed.",
        "",
        *_seed_note(res),
        f"![Figure 2]({chart_name})" if res.rows else "_No finished runs yet._",
        "",
        md_summary(res) if res.rows else "",
        "",
        *sections(res, out, "results"),  # learning curves
        "## Table 1: pretraining single-step action accuracy",
        "",
        "Accuracy of the objective's own single-step action prediction on held-out pretraining (explore) trajectories.",
        "",
        table1(res, ref),
        "",
        "## Table 2: loss variants against their originals (downstream 3-step accuracy, best of seeds)",
        "",
        table2(res, ref),
        "",
        *_floor_section(res),
        "## Controls: does the study resolve anything?",
        "",
        "Before its findings mean anything, a study must separate its controls: the end-to-end ceiling and imitation "
        "(explore) each from the best statistical baseline, and imitation on exploration from imitation on random walks. "
        "Two-level paired bootstrap as below, on acc3 and on `acc3_nontrivial`, resolved under Holm with the findings' "
        "comparisons (`#n` is the comparison's number in the table of comparisons); `unresolved` means the budgets or test "
        "sets are too small to tell, `uninformative` that both rows are on the floor.",
        "",
        md_table(["comparison", "task", "metric", "verdict: difference [95 % CI]"], [list(r) for r in ctl])
        if ctl else "_No control rows finished yet._",
        "",
        "## The reference study's findings, checked mechanically",
        "",
        "Each verdict is decided by differences of 3-step accuracy on the same test episodes (95 % two-level bootstrap: "
        "each row's seeds drawn independently, the test houses with all their episodes drawn once for both rows; seeds "
        "averaged): `agrees` / `disagrees` when the difference survives Holm's correction (below) and its CI lies on the "
        "side the finding predicts / the other side, `unresolved` otherwise, `uninformative` when both rows are on the "
        "floor. The evidence gives each deciding difference `value [low, high] (#n)`.",
        "",
        *_finding_rows_line(res),
        md_table(["finding (reference study)", "ours", "evidence"], [[a, b, c] for a, b, c in found]),
        "",
        *_comparisons_section(res, fam),
        *sections(res, out, "comparisons"),  # anchor pairs
    ]
    lines += sections(res, out, "end")  # closed loop, decoding
    lines += _cost_section(out)
    if res.incomplete:
        lines += ["## Runs without results", "",
                  md_table(["run", "status", "log"], [[a, b, f"`{Path(c).relative_to(out) if Path(c).is_relative_to(out) else c}`"]
                                                       for a, b, c in res.incomplete]), ""]
    text = "\n".join(lines).rstrip() + "\n"
    atomic_write_text(out / "report.md", text)
    return res


def _cost_section(out: Path) -> list[str]:
    """What the study cost so far (`embodied_aux.study.cost`), also written as ``cost.json``."""
    import json

    from embodied_aux.study.cost import COST_HEADER, study_cost

    cost = study_cost(out)
    if not cost.kinds:
        return []
    (out / "cost.json").write_text(json.dumps(cost.to_dict(), indent=2))
    return ["## Cost", "",
            "Per kind of job and stage: frames trained, CPU-seconds (the job's command and its children), wall time, "
            "frames per CPU-second; the bench step's frames per CPU-second on the same settings (the bare training step of "
            "the same objective, trajectories, batch size, probe task and features on as many threads, timed by the study's "
            "bench stage into [`bench.json`](bench.json)); **utilization**, the CPU-seconds that step would take for the "
            "frames trained over the CPU-seconds spent (for `all`: over every CPU-second of the study, stages included); "
            "and the share of the training jobs' wall time outside their training loops (start-up, indexing, validation "
            "and test passes). Fixed costs are the data, embedding and bench stages, baselines, evaluations and the "
            "training jobs' overhead. Also in [`cost.json`](cost.json).", "",
            md_table(COST_HEADER, cost.table()), "",
            *[f"- {line[0].upper()}{line[1:]}." for line in cost.summary_lines()], ""]


def _seed_note(res: StudyResults) -> list[str]:
    """Says which trained rows have one seed on some task: their intervals cannot show seed variation."""
    single = [label for label in res.labels() if res.kind_of(label) != "baseline"
              and any((agg := res.acc3(label, t)) is not None and len(agg.values) == 1 for t in res.tasks)]
    if not single:
        return []
    return [f"One seed only: {', '.join(single)}. With one seed the seed level of the bootstrap is degenerate: those "
            "intervals cover houses and episodes, and cannot show how much another seed would differ.", ""]


def _iv(iv: Interval | None) -> str:
    return "—" if iv is None else f"{iv.value:.3f} [{iv.low:.3f}, {iv.high:.3f}]"


def _floor_section(res: StudyResults) -> list[str]:
    """The per-row, per-task "left the floor" table (`embodied_aux.study.findings.left_floor`)."""
    rows = floor_rows(res)
    if not rows:
        return []
    best = {task: f"{b} {_iv(iv)}" for _, task, _, _, b, iv in rows if b}
    left = {True: "yes", False: "no", None: "—"}
    return ["## Off the floor: did a row learn what a baseline cannot copy?", "",
            f"A row has left the floor on a task when its `{FLOOR_METRIC}` 95 % CI lies entirely above the best statistical "
            "baseline's (" + "; ".join(f"{t}: {v}" for t, v in best.items()) + "). A comparison of two rows on the floor "
            "reads `uninformative`: they are untested, not equal.", "",
            md_table(["row", "task", "left the floor", f"{FLOOR_METRIC} [95 % CI]", "best baseline", f"its {FLOOR_METRIC} [95 % CI]"],
                     [[lab, t, left[ok], _iv(iv), b or "—", _iv(biv)] for lab, t, ok, iv, b, biv in rows]), ""]


def _finding_rows_line(res: StudyResults) -> list[str]:
    """Which rows the findings are checked on, and which rows of the study they leave to the tables."""
    rows = finding_rows(res)
    beside = [lab for lab in res.labels("objective") if lab not in rows]
    if not beside:
        return []
    return [f"The findings speak of the reference study's representations, so they are checked on its objectives "
            f"pretrained as it pretrained them, from every anchor ({len(rows)} row{'s' if len(rows) != 1 else ''}); "
            f"{', '.join(x.replace('|', chr(92) + '|') for x in beside)} "
            "are in the tables and their own sections, not in these verdicts.", ""]


def _comparisons_section(res: StudyResults, fam: Comparisons) -> list[str]:
    """The family: every comparison with its p, Holm-adjusted p and verdict."""
    from embodied_aux.stats import N_RESAMPLES

    cmps = list(fam)
    if not cmps:
        return []
    margin = res.equivalence_margin
    lines = ["## Comparisons: p-values and the family-wise error", "",
             f"The findings and controls make **{len(cmps)} comparisons** ({len(fam.tested)} with per-episode scores, "
             f"tested). Each p is the bootstrap p-value-equivalent against its threshold (the smallest alpha at which the "
             f"two-sided percentile interval excludes it: 2 min(P(d ≤ t), P(d ≥ t)) over {N_RESAMPLES} resamples); Holm's "
             f"step-down over the tested ones keeps the family-wise error rate at {ALPHA:g}, and a comparison is resolved "
             f"only when its Holm-adjusted p is below {ALPHA:g}. Threshold 0, except finding 4's \"equal or better\": "
             f"−{margin}, the study's equivalence margin (`equivalence_margin`, the smallest acc3 difference treated as "
             "practically zero).", "",
             md_table(["#", "comparison", "task", "metric", "difference [95 % CI]", "threshold", "p", "p (Holm)", "verdict",
                       "decides"],
                      [[str(c.number), c.name, c.task, c.metric, _d(c), "0" if c.threshold == 0 else f"{c.threshold:g}",
                        p_value(c.p, N_RESAMPLES), p_value(c.p_holm, N_RESAMPLES), c.verdict, ", ".join(c.used_by)] for c in cmps]), ""]
    return lines


def _d(c: Any) -> str:
    return "no per-episode scores" if c.diff is None else f"{c.diff.value:+.3f} [{c.diff.low:+.3f}, {c.diff.high:+.3f}]"
