"""``make demo``: the main job on the embedded default, end to end, resumable, as a study of one row.

The demo is the study ``configs/study/demo.yaml``, run by the study's own code
(`embodied_aux.study.cli.run_parsed_study`, what ``embodied-aux study`` runs): build the ``small``
dataset (``make-data``) and embed it once with the frozen backbone (float16 features cached next to
the data); count the statistical baselines (``baselines``); train the end-to-end upper bound
(``probe --end_to_end=true``); pretrain ``imitation`` on the exploration trajectories (``fit``,
W&B offline by default), after which `FreezeAndProbe` freezes compressor and GRU and trains the
3-step probe on ObjectNav and LeaveAndReturn; then write the study's report. Each finished run is
skipped on a rerun, so an interrupted demo picks up where it stopped. On the console each job says
what it does, its place and, once one has finished, about how long the rest takes
(`embodied_aux.study.runner.Progress`); the command lines are in ``OUT/study.log``.

What the demo adds is its two tables, printed and written as Markdown and CSV in the study folder
(``table-acc3.*``, ``table-acc3_nontrivial.*``): the 3-step accuracy (``acc3``) and the one on steps
whose plan is not the training split's modal plan (``acc3_nontrivial``), each cell with its 95 % CI
over test episodes; and, from the study's ``evaluate`` section, the closed-loop success and SPL of
the same probes beside the reference policies on the same test episodes (``table-success.*``,
``table-spl.*``; docs/evaluate.md; ``--evaluate.episodes=0`` skips them).

    embodied-aux demo [--out=demo] [--data.preset=small] [--pretrain.max_frames=300000]
        [--probe.max_frames=100000] [--seeds=[0]] [--embed=false] [--objectives='[{loss: hindsight_traj}]']
    python -m embodied_aux.demo ...   # the same

Every option is a study option (``embodied-aux study --help``); ``--config`` replaces the demo's
config.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any, Sequence

from embodied_aux.errors import OptionError

__all__ = ["DEMO_CONFIG", "closed_loop_rows", "closing_lines", "demo_main", "demo_rows"]

#: The demo's study config, in the source checkout beside the package.
DEMO_CONFIG = Path(__file__).resolve().parent.parent / "configs" / "study" / "demo.yaml"

TABLES = (("acc3", "3-step accuracy"),
          ("acc3_nontrivial", "3-step accuracy on steps whose plan is not the training split's modal plan"))
CLOSED_LOOP_TABLES = (("success", "closed-loop success"), ("spl", "closed-loop SPL (success weighted by path length)"))


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def demo_rows(cfg: Any, metric: str) -> dict[str, Any]:
    """The demo's table rows from the study folder's plan (`embodied_aux.study.plan.saved_plan`):
    each objective (best over seeds, pretrained and frozen), the statistical baselines and the
    end-to-end upper bound, each read by the owner of its job's kind."""
    from embodied_aux.artifacts import BaselineResult, ProbeSummary
    from embodied_aux.probe.table import baseline_rows, probe_row
    from embodied_aux.study.plan import saved_plan

    out = Path(cfg.out)
    _, plan = saved_plan(out)
    rows: dict[str, Any] = {}
    for obj in cfg.objectives:
        label, results = obj.display_label(), []
        for job in plan:
            if job.kind == "fit" and job.tag("row") == label and job.tag("seed") in cfg.seeds:
                record = job.read(out)
                if record is not None and record.probe is not None:
                    results += record.probe.results
        if results:
            rows[f"{label} (pretrained, frozen)"] = probe_row(ProbeSummary(results), metric)
    for job in plan:
        if job.kind == "baselines" and job.result_path(out).is_file():
            rows.update(baseline_rows(BaselineResult.from_json(job.result_path(out)), metric))
    e2e = [r for job in plan if job.kind == "end_to_end" and job.tag("budget") is None and job.tag("seed") in cfg.seeds
           and job.result_path(out).is_file() for r in ProbeSummary.from_json(job.result_path(out)).results]
    if e2e:
        rows["end_to_end (upper bound)"] = probe_row(ProbeSummary(e2e), metric)
    return rows


def closed_loop_rows(cfg: Any) -> dict[str, dict[str, Any]]:
    """The demo's closed-loop rows per metric (``success``, ``spl``) from the study's evaluations,
    read once: each objective and the end-to-end model (their evaluated seeds combined on the same
    episodes), then the reference policies; ``{}`` when the study has no active ``evaluate`` section."""
    from embodied_aux.artifacts import END_TO_END
    from embodied_aux.stats import Interval
    from embodied_aux.study.collect import collect
    from embodied_aux.study.evaluations import closed_loop_interval

    res = collect(Path(cfg.out))
    loop = res.closed_loop
    if not loop.active:
        return {}
    probed = [(o.display_label(), f"{o.display_label()} (pretrained, frozen)") for o in cfg.objectives]
    probed.append((END_TO_END, "end_to_end (upper bound)"))
    tables: dict[str, dict[str, Any]] = {}
    for metric, _ in CLOSED_LOOP_TABLES:
        rows: dict[str, Any] = {name: {t: closed_loop_interval(res, label, t, metric) for t in cfg.tasks} for label, name in probed}
        for policy in loop.spec.policies if loop.spec else []:
            evs = {t: loop.references.get((policy, t)) for t in cfg.tasks}
            rows[policy] = {t: None if ev is None else Interval(ev.summary[metric].mean, ev.summary[metric].low, ev.summary[metric].high)
                            for t, ev in evs.items()}
        tables[metric] = rows
    return tables


def closing_lines(cfg: Any, tables: Sequence[Path], seconds: float) -> list[str]:
    """The demo's last lines: where its tables, report, checkpoints and W&B runs are (relative to
    the current directory when under it), and how long it took."""
    from embodied_aux.study.plan import saved_plan
    from embodied_aux.study.runner import shown_path
    from embodied_aux.wandb_mode import resolve_wandb_mode

    out = Path(cfg.out)
    lines = [f"tables:      {'  '.join(shown_path(p) for p in tables)}", f"report:      {shown_path(out / 'report.md')}"]
    fits = [j for obj in cfg.objectives for j in saved_plan(out)[1]
            if j.kind == "fit" and j.tag("row") == obj.display_label() and j.tag("seed") in cfg.seeds]
    for job in fits:
        of = f"  ({job.tag('row')}, seed {job.tag('seed')})" if len(fits) > 1 else ""
        record = job.read(out)
        if record is not None and record.best_checkpoint:
            lines.append(f"checkpoint:  {shown_path(record.best_checkpoint)}{of}")
        run = job.run_dir(out)
        folders = sorted((run / "wandb").glob("*run-*"))
        url = _wandb_url(run / "log.txt")
        if url:
            lines.append(f"W&B run:     {url}{of}")
        elif folders:
            where = shown_path(folders[-1])
            upload = f"  (upload with: wandb sync {where})" if folders[-1].name.startswith("offline-") else ""
            lines.append(f"W&B run:     {where}{of}{upload}")
        else:
            lines.append(f"W&B run:     none in {shown_path(run / 'wandb')} (W&B mode {resolve_wandb_mode(cfg.wandb.mode)}){of}")
    lines.append(f"total time:  {seconds / 60:.0f} min" if seconds >= 90 else f"total time:  {seconds:.0f} s")
    return lines


def _wandb_url(log: Path) -> str | None:
    """The URL of an online W&B run, from the line ``fit`` ends its log with (`embodied_aux.wandb_mode.run_line`)."""
    try:
        text = log.read_text(errors="replace")
    except OSError:
        return None
    found = [ln.split("W&B run (online):", 1)[1].strip() for ln in text.splitlines() if "W&B run (online):" in ln]
    return found[-1] if found and found[-1].startswith("http") else None


def _with_config(argv: Sequence[str]) -> list[str]:
    args = list(argv)
    if any(a == "--config" or a.startswith("--config=") for a in args) or any(a in ("-h", "--help") for a in args):
        return args
    if not DEMO_CONFIG.is_file():
        raise OptionError(f"--config: the demo's config {DEMO_CONFIG} is missing (not a source checkout); "
                          "pass --config=configs/study/demo.yaml from one")
    return [f"--config={DEMO_CONFIG}", *args]


def demo_main(argv: Sequence[str]) -> int:
    """``embodied-aux demo [study options]``: run the demo study, then print its tables."""
    from embodied_aux.study.cli import parse_study_args, run_parsed_study

    cfg, extras = parse_study_args(_with_config(argv), prog="embodied-aux demo")
    from embodied_aux.probe.table import write_results_table
    started = time.time()
    code = run_parsed_study(cfg, extras, log=_log, command="embodied-aux demo")
    if code != 0 or extras["dry_run"]:
        return code
    out = Path(cfg.out)
    paths = []
    for metric, what in TABLES:
        md_path, csv_path = write_results_table(demo_rows(cfg, metric), out / f"table-{metric}", cfg.tasks, metric)
        paths += [md_path, csv_path]
        print()
        print(f"{what} on held-out test houses ({cfg.data.preset} dataset, best of seeds {cfg.seeds}; "
              "95 % CI from a bootstrap over test episodes):")
        print(md_path.read_text())
    closed = closed_loop_rows(cfg)
    for metric, what in CLOSED_LOOP_TABLES if closed else ():
        rows = closed[metric]
        md_path, csv_path = write_results_table(rows, out / f"table-{metric}", cfg.tasks, metric)
        paths += [md_path, csv_path]
        episodes = cfg.evaluate.episodes
        print()
        print(f"{what} on the {'first ' + format(episodes, ',') if episodes else 'whole'} {cfg.evaluate.split} episodes per task "
              f"(mean of seeds {cfg.evaluate.seeds or cfg.seeds}; 95 % CI from a bootstrap over those episodes; docs/evaluate.md):")
        print(md_path.read_text())
    for line in closing_lines(cfg, paths, time.time() - started):
        print(line)
    return 0


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m embodied_aux.demo``: ``embodied-aux demo`` (one-line errors, exit status)."""
    from embodied_aux.cli import main as cli_main

    cli_main(["demo", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    main()
