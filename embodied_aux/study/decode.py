"""The study's decoding probes: one ``decode`` job per pretrained checkpoint, the untrained control
once per seed, and the report's "what each belief encodes".

With a ``decode:`` section (`DecodeSpec`) the study adds, beside the jobs it plans anyway:

- per (objective, seed) ``fit`` run: ``embodied-aux decode --config=decode.yaml`` (``fit_run: RUN``)
  after that run finished (`Job.after`), decoding the checkpoint its probe froze, with the
  memoryless, constant and shuffled controls;
- per seed: the same with ``untrained: true``: the architecture with random weights, the
  row (``untrained``) that every row's paired difference is taken against.

Each job owns ``OUT/runs/decode/NAME/`` (``decode.json``, ``sums.npz``, ``log.txt``); they share
``OUT/runs/decode/.episodes/``, the episode cache (what does not depend on the checkpoint: the
chosen episodes and their targets; `embodied_aux.decode.episodes`), written by the first. The jobs the
study planned without the section are untouched (same names, directories, commands and
fingerprints; tested), so adding the section to a finished study runs only these jobs.

Reading (`collect_decoding`): a row's seeds are combined on the same test episodes and every
figure gets the study's two-level interval (seeds, then houses: `embodied_aux.stats`, definitions
7 and 9); differences to ``untrained`` are paired on houses. `decode_section` writes the table, the
figure (``decode.png``) and Spearman's rank correlation across rows between each target's
decodability and acc3.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from embodied_aux.atomic import atomic_path
from embodied_aux.study.config import DecodeSpec, StudyConfig
from embodied_aux.study.job import Job, insert_after_sources, owned_job, run_name
from embodied_aux.study.kinds import DECODE

if TYPE_CHECKING:
    from embodied_aux.stats import Interval
    from embodied_aux.study.resultset import StudyResults

__all__ = ["DECODE_DIR", "DECODING_FILE", "UNTRAINED", "DecodeTable", "add_decode_jobs", "collect_decoding", "decode_report",
           "decode_section", "plan_decode_jobs", "plot_decode"]

#: folder under ``OUT/runs`` that holds every decoding job's own folder
DECODE_DIR = "decode"
#: the decoding section's figures as a record in the study folder, for docs generated from it
DECODING_FILE = "decoding.json"
#: the row of the untrained architecture (control (a))
UNTRAINED = "untrained"
#: folder under ``OUT/runs/decode`` where the jobs share the chosen episodes and their targets (`embodied_aux.decode.episodes`)
EPISODE_CACHE = DECODE.episode_cache
#: the controls each checkpoint's job runs beside its belief (the untrained one is its own job)
JOB_CONTROLS = DECODE.controls


def plan_decode_jobs(cfg: StudyConfig, out: Path, data_root: Path, jobs: list[Job]) -> list[Job]:
    """The decoding jobs of ``cfg`` for the ``fit`` jobs already planned (empty without an active section)."""
    spec = cfg.decoding()
    if spec is None:
        return []
    runs = out / "runs" / DECODE_DIR
    seeds = [s for s in cfg.seeds if spec.seeds is None or s in spec.seeds]
    by_name = {j.name: j for j in jobs}
    hidden = (cfg.fit_overrides.get("model") or {}).get("hidden_size")
    planned: list[Job] = []
    for seed in seeds:
        if spec.untrained:
            dir_name = run_name(UNTRAINED, seed)
            run_dir, name = runs / dir_name, f"decode-{dir_name}"
            decoded = {"untrained": True, "backbone": cfg.backbone, "backbone_args": dict(cfg.backbone_args),
                       **({"hidden_size": hidden} if hidden else {})}
            planned.append(owned_job(DECODE, cfg, name, run_dir, DECODE.config(cfg, spec, data_root, seed, run_dir, name, decoded),
                                     legacy=DECODE.legacy_fingerprint(cfg, spec, seed), tags={"row": UNTRAINED, "seed": seed}))
        for obj in cfg.objectives:
            fit = by_name.get(run_name(obj.display_label(), seed))
            if fit is None or fit.kind != "fit":
                continue
            dir_name = fit.name
            run_dir, name = runs / dir_name, f"decode-{dir_name}"
            config = DECODE.config(cfg, spec, data_root, seed, run_dir, name, {"fit_run": str(fit.run_dir)})
            planned.append(owned_job(DECODE, cfg, name, run_dir, config, after=(fit.name,), upstream=(fit.fingerprint,),
                                     legacy=DECODE.legacy_fingerprint(cfg, spec, seed, fit.fingerprint),
                                     tags={"row": obj.display_label(), "seed": seed, "source": fit.name}))
    return planned


def add_decode_jobs(jobs: list[Job], decodes: list[Job]) -> list[Job]:
    """``jobs`` with each decoding job right after the last job it waits for (and its evaluations;
    the untrained controls after the baselines), keeping the order of ``jobs`` among themselves."""
    return insert_after_sources(jobs, decodes, follow=("evaluate", "decode"))


# ------------------------------------------------------------------------------------------------ reading


@dataclass
class DecodeTable:
    """The study's decoding results: per row (objective labels, then ``untrained``), its seeds'
    `DecodeResult` s and per-episode sums (loaded lazily)."""

    spec: DecodeSpec | None = None
    results: dict[tuple[str, int], Any] = field(default_factory=dict)  # (row, seed) -> DecodeResult
    _sums: dict[tuple[str, int], Any] = field(default_factory=dict, repr=False)

    @property
    def rows(self) -> list[str]:
        out: list[str] = []
        for row, _ in self.results:
            if row not in out:
                out.append(row)
        return [r for r in out if r != UNTRAINED] + ([UNTRAINED] if UNTRAINED in out else [])

    def seeds(self, row: str) -> list[int]:
        return sorted(s for r, s in self.results if r == row)

    def sums(self, row: str, seed: int) -> Any:
        if (row, seed) not in self._sums:
            self._sums[(row, seed)] = self.results[(row, seed)].load_sums()
        return self._sums[(row, seed)]

    def stacked(self, row: str, task: str, rep: str, decoder: str, target: str, metric: str) -> tuple[np.ndarray, list[str]] | None:
        """[S, E, K] sums of a row's seeds on the same test episodes, and their keys; None when a seed
        lacks them or the seeds were decoded on different episodes."""
        arrays, keys = [], None
        for seed in self.seeds(row):
            s = self.sums(row, seed)
            arr = s.get(task, rep, decoder, target, metric)
            if arr is None:
                return None
            if keys is None:
                keys = s.keys.get(task)
            elif s.keys.get(task) != keys:
                return None
            arrays.append(arr)
        if not arrays or keys is None:
            return None
        return np.stack(arrays), keys

    def targets(self, task: str) -> list[tuple[str, str, str]]:
        """(target, kind, primary metric) decoded on ``task``, in the order of the runs' tables."""
        from embodied_aux.decode.scores import PRIMARY

        out: list[tuple[str, str, str]] = []
        for res in self.results.values():
            for s in res.scores:
                item = (s["target"], s["kind"], PRIMARY[s["kind"]])
                if s["task"] == task and item not in out:
                    out.append(item)
        return out

    def tasks(self) -> list[str]:
        out: list[str] = []
        for res in self.results.values():
            out += [t for t in res.tasks if t not in out]
        return out


def collect_decoding(res: StudyResults, out: Path) -> DecodeTable:
    """The finished decoding jobs of the study in ``out`` (its plan's ``decode`` jobs; an empty
    table without an active section), row by row; the missing ones are noted in ``res.incomplete``."""
    spec = res.config.decode if res.config is not None else None
    table = DecodeTable(spec)
    if spec is None or not spec.enabled:
        return table
    jobs = {(j.tag("row"), j.tag("seed")): j for j in res.plan if j.kind == "decode"}
    seeds = [s for s in res.seeds if spec.seeds is None or s in spec.seeds]
    rows = [o.display_label() for o in res.objectives] + ([UNTRAINED] if spec.untrained else [])
    for row in rows:
        for seed in seeds:
            job = jobs.get((row, seed))
            if job is None:
                continue
            folder = job.run_dir(out)
            result = job.read(out)
            if result is None:
                res.note_missing(job.name, folder)
                continue
            result.out_dir = str(folder)
            table.results[(row, seed)] = result
    return table


def _interval(table: DecodeTable, row: str, task: str, target: str, metric: str, rep: str = "belief") -> Interval | None:
    from embodied_aux.decode.scores import STATISTICS
    from embodied_aux.stats import hierarchical_statistic_ci, house_of

    got = table.stacked(row, task, rep, "linear", target, metric)
    if got is None:
        return None
    arr, keys = got
    return hierarchical_statistic_ci(arr, [house_of(k) for k in keys], STATISTICS[metric])


def _difference(table: DecodeTable, row: str, task: str, target: str, metric: str) -> Interval | None:
    from embodied_aux.decode.scores import STATISTICS
    from embodied_aux.stats import hierarchical_statistic_difference_ci, house_of

    a = table.stacked(row, task, "belief", "linear", target, metric)
    b = table.stacked(UNTRAINED, task, "belief", "linear", target, metric)
    if a is None or b is None or a[1] != b[1]:
        return None
    return hierarchical_statistic_difference_ci(a[0], b[0], [house_of(k) for k in a[1]], STATISTICS[metric])


def _cell(iv: Any, signed: bool = False) -> str:
    if iv is None:
        return "—"
    f = "+.3f" if signed else ".3f"
    if iv.low != iv.low:
        return f"{iv.value:{f}}"
    return f"{iv.value:{f}} [{iv.low:{f}}, {iv.high:{f}}]"


def _mean_value(table: DecodeTable, row: str, task: str, target: str, metric: str) -> float | None:
    """A row's decodability: the mean over its seeds of the figure (the interval's point estimate)."""
    iv = _interval(table, row, task, target, metric)
    if iv is not None:
        return iv.value
    vals = [s["value"] for seed in table.seeds(row) if (s := table.results[(row, seed)].score(task, target, metric)) and
            s.get("value") is not None]
    return float(np.mean(vals)) if vals else None


def rank_correlations(res: StudyResults, table: DecodeTable, task: str) -> list[tuple[str, Interval | None, int]]:
    """Per target: Spearman's rho across the objective rows between its decodability (linear, mean
    over seeds) and acc3 (mean over seeds), with its bootstrap CI over rows (definition 5)."""
    from embodied_aux.stats import rank_correlation_ci

    out = []
    for target, _, metric in table.targets(task):
        xs, ys = [], []
        for row in table.rows:
            if row == UNTRAINED:
                continue
            agg = res.acc3(row, task)
            value = _mean_value(table, row, task, target, metric)
            if agg is not None and value is not None:
                xs.append(value)
                ys.append(agg.mean)
        out.append((target, rank_correlation_ci(xs, ys), len(xs)))
    return out


def plot_decode(table: DecodeTable, path: Path) -> Path | None:
    """Heatmap per task: rows x targets, the linear decoder's primary figure (R², balanced accuracy, IoU)."""
    from matplotlib.figure import Figure

    tasks = table.tasks()
    rows = table.rows
    if not tasks or not rows:
        return None
    widths = [len(table.targets(t)) for t in tasks]
    fig = Figure(figsize=(max(6.0, 0.55 * max(widths) + 3.0), (0.35 * len(rows) + 1.6) * len(tasks)), dpi=120)
    axes = fig.subplots(len(tasks), 1, squeeze=False)[:, 0]
    for ax, task in zip(axes, tasks):
        targets = table.targets(task)
        grid = np.full((len(rows), len(targets)), np.nan)
        for i, row in enumerate(rows):
            for j, (target, _, metric) in enumerate(targets):
                v = _mean_value(table, row, task, target, metric)
                grid[i, j] = np.nan if v is None else v
        im = ax.imshow(np.clip(grid, -0.2, 1.0), vmin=-0.2, vmax=1.0, cmap="viridis", aspect="auto")
        for i in range(len(rows)):
            for j in range(len(targets)):
                if np.isfinite(grid[i, j]):
                    ax.text(j, i, f"{grid[i, j]:.2f}", ha="center", va="center", fontsize=6,
                            color="white" if grid[i, j] < 0.5 else "black")
        ax.set_xticks(range(len(targets)), [t for t, _, _ in targets], rotation=45, ha="right", fontsize=7)
        ax.set_yticks(range(len(rows)), rows, fontsize=7)
        ax.set_title(f"{task}: what each belief encodes (linear decoder; R², balanced accuracy, IoU)", fontsize=8)
        fig.colorbar(im, ax=ax, fraction=0.025)
    fig.tight_layout()
    with atomic_path(path, ".png", what="figure") as tmp:
        fig.savefig(tmp)
    return path


def decode_section(res: StudyResults, out: Path, figure: str = "decode.png") -> list[str]:
    """The report's decoding section (empty without an active ``decode`` section)."""
    return decode_report(res, out, figure)[0]


def _iv_dict(iv: Interval | None) -> dict[str, float] | None:
    return None if iv is None else {"value": float(iv.value), "low": float(iv.low), "high": float(iv.high)}


def decode_report(res: StudyResults, out: Path, figure: str = "decode.png") -> tuple[list[str], dict[str, Any] | None]:
    """The report's decoding section and its record (`DECODING_FILE`: per task and target, each row's
    linear figure and its difference to ``untrained`` with their intervals, and the rank correlation
    with acc3); the record is None until a decoding job has finished."""
    from embodied_aux.markdown import md_table

    table = res.decoding if res.decoding is not None else collect_decoding(res, out)
    if table.spec is None or not table.spec.enabled:
        return [], None
    lines = ["## What each belief encodes: decoding probes", ""]
    if not table.results:
        return lines + ["_No decoding job finished yet._", ""], None
    record: dict[str, Any] = {"schema": "study_decoding", "schema_version": 1, "decoder": "linear", "tasks": []}
    plot_decode(table, out / figure)
    lines += [
        "Linear decoders (ridge / logistic, regularisation chosen on val) of each frozen belief, fitted on train "
        "episodes and scored on the test houses (`embodied-aux decode`, docs/decode.md): R² for regression targets, "
        "balanced accuracy for classes, IoU for maps. Cell: mean over the row's seeds [95 % two-level CI: seeds, then "
        "test houses]. `untrained`: the same architecture with random weights (control a); each job's own `decode.md` "
        "(under `runs/decode/`) adds the MLP decoder, the memoryless and constant controls and the selectivity against "
        "the shuffled control task.",
        "",
        f"![decoding]({figure})",
        "",
    ]
    for task in table.tasks():
        targets = table.targets(task)
        header = ["row", *[f"{t} ({m.replace('balanced_accuracy', 'bal. acc.')})" for t, _, m in targets]]
        figures = {(row, t, m): _interval(table, row, task, t, m) for row in table.rows for t, _, m in targets}
        diffs = {(row, t, m): _difference(table, row, task, t, m) for row in table.rows if row != UNTRAINED
                 for t, _, m in targets} if UNTRAINED in table.rows else {}
        body = [[row, *[_cell(figures[(row, t, m)]) for t, _, m in targets]] for row in table.rows]
        lines += [f"### {task}", "", md_table(header, body), ""]
        if UNTRAINED in table.rows:
            diff = [[row, *[_cell(diffs[(row, t, m)], signed=True) for t, _, m in targets]]
                    for row in table.rows if row != UNTRAINED]
            lines += ["Difference to `untrained` (paired on the same test houses; each side's seeds drawn independently); "
                      "a CI that contains 0 is unresolved:", "", md_table(header, diff), ""]
        corr = rank_correlations(res, table, task)
        record["tasks"].append({"task": task, "targets": [
            {"target": t, "metric": m, "rows": {row: {"seeds": len(table.seeds(row)), "figure": _iv_dict(figures[(row, t, m)]),
                                                    "minus_untrained": _iv_dict(diffs.get((row, t, m)))} for row in table.rows},
             "spearman_with_acc3": _iv_dict(next((rho for target, rho, _ in corr if target == t), None)),
             "spearman_rows": next((n for target, _, n in corr if target == t), 0)} for t, _, m in targets]})
        body = []
        for target, rho, n in corr:
            if rho is None:
                body.append([target, "undefined" + (" (under 3 rows)" if n < 3 else " (a column is constant)"), str(n), "—"])
            else:
                sign = "—" if rho.low != rho.low else ("unresolved" if rho.contains(0.0) else ("positive" if rho.low > 0 else "negative"))
                body.append([target, _cell(rho, signed=True), str(n), sign])
        lines += ["Does decodability rank the rows as acc3 does? Spearman's rank correlation across the objective rows "
                  "between each target's decodability and acc3 on this task (each row's mean over its seeds), with a 95 % "
                  "bootstrap CI over rows (`embodied_aux.stats`, definition 5):", "",
                  md_table(["target", "Spearman(decodability, acc3) [95% CI]", "rows", "sign"], body), ""]
    return lines, record
