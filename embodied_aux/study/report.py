"""Build a study's results: ``results.csv``, the Figure-2-style chart, ``report.md`` and the W&B summary.

Everything is rebuilt from the study folder alone (``study.yaml`` plus each run's files), so
``embodied-aux report DIR`` works on a half-finished or copied study. The reference study's
published numbers sit in their own column, labelled as theirs: they come from ProcTHOR houses with
a CLIP RN50 backbone and 100M frames, so they show the shape of a result, not a target to match.
"""
from __future__ import annotations

import json
import re
import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

from embodied_aux.artifacts import PROBE_TASKS, STAT_BASELINES
from embodied_aux.errors import UserError
from embodied_aux.study.config import ObjectiveSpec
from embodied_aux.study.results import (
    ResultRow,
    read_baselines_json,
    read_probe_json,
    read_run_json,
    write_csv,
)

__all__ = ["REFERENCE", "REFERENCE_LABEL", "StudyResults", "Aggregate", "collect", "build_report", "log_to_wandb",
           "resolve_wandb_mode", "TABLE1_OBJECTIVES", "load_reference"]

REFERENCE_LABEL = "reference study (ProcTHOR, CLIP RN50; not directly comparable)"
TABLE1_OBJECTIVES = ("imitation", "simple_inv_dyn", "hindsight_obs", "hindsight_traj")
#: Objectives whose loss is single-step action prediction (the reference study's winning group).
ACTION_OBJECTIVES = TABLE1_OBJECTIVES
STAT_ORDER = STAT_BASELINES
TASK_TITLES = {"objectnav": "ObjectNav", "leave_and_return": "LeaveAndReturn"}

#: The reference study's published numbers (Li & Weihs 2023, Tables 1 and 2), copied from
#: ``shared/reference/paper_results.json`` so the package carries them.
REFERENCE: dict[str, Any] = {
    "source": "Li & Weihs, 'Understanding Representations Pretrained with Auxiliary Losses for Embodied Agent "
              "Planning', NeurIPS 2023 workshop. ProcTHOR houses, CLIP RN50 backbone, 100M pretraining frames, "
              "~50M probe frames, best of 3 seeds.",
    "table1_pretraining_action_accuracy": {
        "imitation": 0.756, "simple_inv_dyn": 0.867, "hindsight_obs": 0.824, "hindsight_traj": 0.894,
    },
    "table2_variants_acc3": [
        {"pretrain": "explore", "task": "leave_and_return", "original": "temp_dist", "original_acc3": 0.458,
         "variant": "simple_temp_dist", "variant_acc3": 0.553},
        {"pretrain": "explore", "task": "objectnav", "original": "temp_dist", "original_acc3": 0.518,
         "variant": "simple_temp_dist", "variant_acc3": 0.516},
        {"pretrain": "explore", "task": "objectnav", "original": "inv_dyn", "original_acc3": 0.558,
         "variant": "simple_inv_dyn", "variant_acc3": 0.601},
        {"pretrain": "explore", "task": "objectnav", "original": "fwd_dyn", "original_acc3": 0.488,
         "variant": "simple_fwd_dyn", "variant_acc3": 0.532},
        {"pretrain": "objectnav", "task": "objectnav", "original": "cpca(k=4)", "original_acc3": 0.515,
         "variant": "cpca_softmax(k=4)", "variant_acc3": 0.551},
        {"pretrain": "objectnav", "task": "objectnav", "original": "cpca(k=8)", "original_acc3": 0.516,
         "variant": "cpca_softmax(k=8)", "variant_acc3": 0.538},
    ],
}


def load_reference(path: Path | None = None) -> dict[str, Any]:
    """The reference numbers; from ``paper_results.json`` when given (same shape), else built in."""
    if path is None:
        return REFERENCE
    data = json.loads(Path(path).read_text())
    return {"source": data.get("source", ""),
            "table1_pretraining_action_accuracy": {k: v for k, v in data["table1_pretraining_action_accuracy"].items()
                                                   if isinstance(v, (int, float))},
            "table2_variants_acc3": list(data["table2_variants_acc3"]["rows"])}


# ---------------------------------------------------------------------------------------------- collect


@dataclass
class Aggregate:
    """A row's results on one task over its seeds (``best`` is what the reference study reports)."""

    values: list[float]

    @property
    def best(self) -> float:
        return max(self.values)

    @property
    def worst(self) -> float:
        return min(self.values)

    @property
    def mean(self) -> float:
        return statistics.fmean(self.values)


@dataclass
class StudyResults:
    """All finished results of a study plus what is missing, in the study's row order."""

    name: str
    tasks: list[str]
    seeds: list[int]
    objectives: list[ObjectiveSpec]
    rows: list[ResultRow] = field(default_factory=list)
    incomplete: list[tuple[str, str, str]] = field(default_factory=list)  # run name, status, log path

    def labels(self, kind: str | None = None) -> list[str]:
        """Row labels in display order: objectives, statistical baselines, end-to-end."""
        out: list[str] = []
        for row in self.rows:
            if (kind is None or row.kind == kind) and row.label not in out:
                out.append(row.label)
        order = {o.display_label(): i for i, o in enumerate(self.objectives)}
        kind_rank = {"objective": 0, "baseline": 1, "end_to_end": 2}
        kinds = {r.label: r.kind for r in self.rows}

        def key(label: str) -> tuple[int, int, str]:
            k = kinds[label]
            if k == "baseline":
                return (1, STAT_ORDER.index(label) if label in STAT_ORDER else 99, label)
            return (kind_rank.get(k, 3), order.get(label, 999), label)

        return sorted(out, key=key)

    def acc3(self, label: str, task: str) -> Aggregate | None:
        vals = [r.acc3 for r in self.rows if r.label == label and r.task == task and r.acc3 is not None]
        return Aggregate(vals) if vals else None

    def action_acc(self, label: str) -> Aggregate | None:
        """Pretraining single-step action accuracy over the row's seeds (one value per run)."""
        per_run: dict[Any, float] = {}
        for r in self.rows:
            if r.label == label and r.pretrain_action_acc is not None:
                per_run[r.run_dir] = r.pretrain_action_acc
        return Aggregate(list(per_run.values())) if per_run else None

    def kind_of(self, label: str) -> str:
        return next((r.kind for r in self.rows if r.label == label), "")

    def objective(self, loss: str, pretrain: str = "explore", horizon: Any = None) -> str | None:
        """Label of the first objective row with this loss (and horizon) pretrained on ``pretrain``."""
        for o in self.objectives:
            if o.loss == loss and list(o.pretrain_tasks) == [pretrain] and (
                    horizon is None or o.loss_args.get("horizon") == horizon):
                return o.display_label()
        return None


def _objectives_from(data: dict[str, Any]) -> list[ObjectiveSpec]:
    out = []
    for o in data.get("objectives") or []:
        out.append(ObjectiveSpec(loss=o["loss"], loss_args=dict(o.get("loss_args") or {}),
                                 pretrain_tasks=list(o.get("pretrain_tasks") or ["explore"]), label=o.get("label") or ""))
    return out


def _job_status(run_dir: Path) -> str:
    try:
        return str(json.loads((run_dir / "job.json").read_text()).get("status", "not started"))
    except (OSError, ValueError):
        return "not started"


def collect(out: Path) -> StudyResults:
    """Read every finished run of the study in ``out`` (described by ``out/study.yaml``)."""
    import yaml

    spec_path = out / "study.yaml"
    if not spec_path.exists():
        raise UserError(f"{out}: no study.yaml here; is this a study folder (the --out of 'embodied-aux study')?")
    data = yaml.safe_load(spec_path.read_text()) or {}
    objectives = _objectives_from(data)
    tasks = list(data.get("tasks") or PROBE_TASKS)
    seeds = [int(s) for s in data.get("seeds") or [0]]
    baselines = list(data.get("baselines") or [])
    res = StudyResults(name=str(data.get("name", out.name)), tasks=tasks, seeds=seeds, objectives=objectives)
    runs = out / "runs"

    def note(run_dir: Path) -> None:
        res.incomplete.append((run_dir.name, _job_status(run_dir), str(run_dir / "log.txt")))

    if any(b in STAT_ORDER for b in baselines):
        bdir = runs / "baselines"
        try:
            scores = read_baselines_json(bdir / "baselines.json")
        except UserError:
            scores = {}
        if not scores:
            note(bdir)
        for name in baselines:
            for s in scores.get(name, []):
                if s.task in tasks:
                    res.rows.append(ResultRow("baseline", name, "", "", "explore", None, None, s.task, s.acc3, s.acc1,
                                              None, None, None, None, str(bdir.relative_to(out))))
    for seed in seeds:
        if "end_to_end" in baselines:
            edir = runs / f"end_to_end-s{seed}"
            try:
                scores_e = read_probe_json(edir / "probe.json")
            except UserError:
                scores_e = []
            if not scores_e:
                note(edir)
            wall = _job_wall(edir)
            for s in scores_e:
                if s.task in tasks:
                    res.rows.append(ResultRow("end_to_end", "end_to_end", "", "", "", seed,
                                              s.seed if s.seed is not None else seed, s.task, s.acc3, s.acc1,
                                              None, None, None, wall, str(edir.relative_to(out))))
        for obj in objectives:
            label = obj.display_label()
            rdir = runs / f"{label}-s{seed}"
            try:
                rec = read_run_json(rdir / "run.json")
            except UserError:
                rec = None
            if rec is None or rec.status != "finished":
                note(rdir)
                continue
            for s in rec.scores:
                if s.task not in tasks:
                    continue
                res.rows.append(ResultRow(
                    "objective", label, obj.loss, json.dumps(obj.loss_args, sort_keys=True), "+".join(obj.pretrain_tasks),
                    seed, s.seed if s.seed is not None else seed, s.task, s.acc3, s.acc1, rec.pretrain_action_acc,
                    rec.pretrain_val_loss, rec.frames, rec.wall_time_s if rec.wall_time_s is not None else _job_wall(rdir),
                    str(rdir.relative_to(out))))
    return res


def _job_wall(run_dir: Path) -> float | None:
    try:
        value = json.loads((run_dir / "job.json").read_text()).get("wall_time_s")
        return float(value) if value is not None else None
    except (OSError, ValueError, TypeError):
        return None


# ---------------------------------------------------------------------------------------------- chart


def plot_figure2(res: StudyResults, path: Path) -> Path:
    """Grouped bars of 3-step accuracy, one group per row and one bar per task: bar = best seed,
    whisker = min..max over seeds, dots = each seed (as the reference study's Figure 2, plus spread)."""
    from matplotlib.figure import Figure

    labels = res.labels()
    tasks = res.tasks
    width = 0.8 / max(1, len(tasks))
    colors = ["#3b75af", "#ef8636", "#519e3e", "#c53a32"]
    fig = Figure(figsize=(max(6.0, 0.55 * len(labels) + 2.5), 4.2), dpi=120)
    ax = fig.add_subplot(1, 1, 1)
    for ti, task in enumerate(tasks):
        xs, best, lo, hi, dots_x, dots_y = [], [], [], [], [], []
        for li, label in enumerate(labels):
            agg = res.acc3(label, task)
            if agg is None:
                continue
            x = li - 0.4 + width * (ti + 0.5)
            xs.append(x)
            best.append(agg.best)
            lo.append(agg.best - agg.worst)
            hi.append(0.0)
            dots_x += [x] * len(agg.values)
            dots_y += agg.values
        ax.bar(xs, best, width=width * 0.95, color=colors[ti % len(colors)], label=TASK_TITLES.get(task, task))
        if any(v > 0 for v in lo):
            ax.errorbar(xs, best, yerr=[lo, hi], fmt="none", ecolor="black", elinewidth=0.8, capsize=2)
        ax.scatter(dots_x, dots_y, s=7, color="black", zorder=3, linewidths=0)
    for li, label in enumerate(labels):  # shade baselines / end-to-end so the objectives stand out
        if res.kind_of(label) != "objective":
            ax.axvspan(li - 0.5, li + 0.5, color="0.93", zorder=0)
    ax.set_xticks(range(len(labels)))
    ax.set_xticklabels(labels, rotation=55, ha="right", fontsize=8)
    ax.set_xlim(-0.6, len(labels) - 0.4)
    ax.set_ylabel("3-step accuracy (best of seeds)")
    ax.set_ylim(0, 1)
    n = len(res.seeds)
    ax.set_title(f"{res.name}: downstream 3-step accuracy, best of {n} seed{'s' if n != 1 else ''} (whisker: range)", fontsize=9)
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    return path


# ---------------------------------------------------------------------------------------------- tables


def _f(x: float | None, digits: int = 3) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def _md_table(header: list[str], rows: Iterable[list[str]]) -> str:
    def cell(text: str) -> str:  # "modal|A" would otherwise split the cell
        return str(text).replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(map(cell, header)) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(map(cell, r)) + " |" for r in rows]
    return "\n".join(lines)


def summary_table(res: StudyResults) -> tuple[list[str], list[list[Any]]]:
    """Figure 2 as numbers: per row and task, best / mean / n of 3-step accuracy (also logged to W&B)."""
    header = ["row", "kind", "loss", "pretrain"]
    for t in res.tasks:
        header += [f"{t} acc3 best", f"{t} acc3 mean", f"{t} seeds"]
    header += ["pretrain action acc (best)"]
    rows: list[list[Any]] = []
    for label in res.labels():
        first = next(r for r in res.rows if r.label == label)
        row: list[Any] = [label, first.kind, first.loss or "", first.pretrain_tasks if first.kind == "objective" else ""]
        for t in res.tasks:
            agg = res.acc3(label, t)
            row += [agg.best if agg else None, agg.mean if agg else None, len(agg.values) if agg else 0]
        act = res.action_acc(label)
        row.append(act.best if act else None)
        rows.append(row)
    return header, rows


def _md_summary(res: StudyResults) -> str:
    header, rows = summary_table(res)
    cells = [[str(c) if not isinstance(c, float) else _f(c) for c in r] for r in rows]
    cells = [[c if c != "None" else "—" for c in r] for r in cells]
    return _md_table(header, cells)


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
    return _md_table(header, rows)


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
    for other in ("explore", "objectnav", "leave_and_return", "random_walk"):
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
                    "ours_delta": ours_delta, "ref_delta": ref_delta, "original_label": (o_label or r["original"]) + o_note,
                    "variant_label": (v_label or r["variant"]) + v_note})
    return out


def _agree(ours: float | None, theirs: float) -> str:
    if ours is None:
        return "not measured"
    # The reference's claim is "variant >= original"; compare signs with a small tie band.
    tie = 0.005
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
                     _f(r["original_acc3"]), _f(r["variant_acc3"]), f"{r['ref_delta']:+.3f}", _agree(r["ours_delta"], r["ref_delta"])])
    return _md_table(header, rows)


def findings(res: StudyResults, ref: dict[str, Any]) -> list[tuple[str, str, str]]:
    """The reference study's qualitative findings checked against ours: (finding, verdict, evidence).

    Mechanical checks on best-of-seeds numbers; a human reading (seed spread, budgets) goes beside them.
    """
    out: list[tuple[str, str, str]] = []
    objectives = [o.display_label() for o in res.objectives if o.display_label() in res.labels("objective")]
    stat = [b for b in STAT_ORDER if b in res.labels("baseline")]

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
    act = [lab for lab in explore if res.objectives[[o.display_label() for o in res.objectives].index(lab)].loss in ACTION_OBJECTIVES]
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
    if "end_to_end" in res.labels("end_to_end") and objectives:
        parts, verdicts = [], []
        for t in res.tasks:
            e = best("end_to_end", t)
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


# ---------------------------------------------------------------------------------------------- report


def build_report(out: Path, ref: dict[str, Any] | None = None, chart_name: str = "figure2.png") -> StudyResults:
    """Write ``results.csv``, the chart and ``report.md`` into ``out`` from its finished runs."""
    ref = ref or REFERENCE
    res = collect(out)
    write_csv(res.rows, out / "results.csv")
    chart = out / chart_name
    if res.rows:
        plot_figure2(res, chart)
    n = len(res.seeds)
    done = len({r.run_dir for r in res.rows})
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
        f"Bar: best of {n} seed{'s' if n != 1 else ''} (as the reference study reports); whisker: min..max over seeds; "
        "dots: each seed. Grey background: statistical baselines and the end-to-end upper bound.",
        "",
        f"![Figure 2]({chart_name})" if res.rows else "_No finished runs yet._",
        "",
        _md_summary(res) if res.rows else "",
        "",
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
        "## The reference study's findings, checked mechanically",
        "",
        _md_table(["finding (reference study)", "ours", "evidence"], [[a, b, c] for a, b, c in findings(res, ref)]),
        "",
    ]
    if res.incomplete:
        lines += ["## Runs without results", "",
                  _md_table(["run", "status", "log"], [[a, b, f"`{Path(c).relative_to(out) if Path(c).is_relative_to(out) else c}`"]
                                                       for a, b, c in res.incomplete]), ""]
    text = "\n".join(lines).rstrip() + "\n"
    tmp = out / "report.md.tmp"
    tmp.write_text(text)
    tmp.replace(out / "report.md")
    return res


def resolve_wandb_mode(mode: str | None) -> str:
    """The study's W&B mode: explicit, else ``WANDB_MODE``, else online only when an account is
    configured (the rule ``fit`` applies, so the report run lands where the training runs do)."""
    import os

    if mode:
        return mode
    env = os.environ.get("WANDB_MODE")
    if env:
        return {"dryrun": "offline", "run": "online"}.get(env, env)
    try:
        from embodied_aux.training_cli import wandb_account_configured
    except ImportError:  # pragma: no cover - training CLI always ships; keep the report usable without it
        return "online" if os.environ.get("WANDB_API_KEY") else "offline"
    return "online" if wandb_account_configured() else "offline"


def log_to_wandb(out: Path, res: StudyResults, project: str, group: str, mode: str | None = None,
                 chart_name: str = "figure2.png") -> str | None:
    """Log the summary table, all rows and the chart as one short ``report`` run in the study's group.

    Returns the run's local directory (None when W&B is disabled).
    """
    import wandb

    mode = resolve_wandb_mode(mode)
    if mode == "disabled":
        return None
    (out / "wandb").mkdir(parents=True, exist_ok=True)
    run = wandb.init(project=project, group=group, name=f"{group}-report", job_type="report", dir=str(out),
                     mode=mode, config={"study": res.name, "seeds": res.seeds, "tasks": res.tasks}, reinit="create_new")
    try:
        header, rows = summary_table(res)
        payload: dict[str, Any] = {"study/summary": wandb.Table(columns=header, data=rows)}
        from embodied_aux.study.results import CSV_COLUMNS

        payload["study/results"] = wandb.Table(columns=CSV_COLUMNS, data=[list(vars(r).values()) for r in res.rows])
        chart = out / chart_name
        if chart.exists():
            payload["study/figure2"] = wandb.Image(str(chart), caption="3-step accuracy, best of seeds")
        run.log(payload)
        return str(run.dir)
    finally:
        run.finish()
