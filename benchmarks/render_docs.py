"""Render the docs' generated tables from the records under ``benchmarks/results/`` and the committed study.

    python benchmarks/render_docs.py           # rewrite every generated block in README.md and docs/*.md
    python benchmarks/render_docs.py --check   # exit 1 naming each block that differs (the test suite checks this)

A generated block is the text between ``<!-- generated: NAME -->`` and ``<!-- end: NAME -->`` in a
Markdown file; ``BLOCKS[NAME]`` renders it. The figures come only from records (`records`) and,
for the README's results table, from the committed study's ``results.csv``: adding a record (a
benchmark run with ``--record``) and running this script is how a table moves. Each block names
the records it read (folder, commits, machine), never a date: the dates live in the records.
"""
from __future__ import annotations

import argparse
import csv
import re
import statistics
import sys
from pathlib import Path
from typing import Any, Callable, Iterable

sys.path.insert(0, str(Path(__file__).resolve().parent))

from records import RESULTS, UNKNOWN, load_records  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
#: the committed study whose table the README shows (swap the folder to show another)
README_STUDY = REPO / "docs" / "results" / "resolve"
#: the files whose generated blocks this script renders: the README and every user doc
FILES = ("README.md", *sorted(str(p.relative_to(REPO)) for p in (REPO / "docs").glob("*.md")))
BLOCK = re.compile(r"(<!-- generated: (?P<name>[a-z0-9-]+) -->\n)(?P<body>.*?)(<!-- end: (?P=name) -->)", re.S)


# -- formatting ------------------------------------------------------------------------------------------
def known(v: Any) -> bool:
    return v is not None and v != UNKNOWN


def num(v: Any, spec: str = ",.0f", suffix: str = "") -> str:
    """``v`` formatted, or ``unknown`` for a figure the record does not hold."""
    return f"{v:{spec}}{suffix}" if known(v) else UNKNOWN


def pct(v: Any) -> str:
    return num(v * 100 if known(v) else v, ".0f", " %")


def times(v: Any) -> str:
    return num(v, ".2f", "x")


def table(header: Iterable[str], rows: Iterable[Iterable[Any]], align: str | None = None) -> list[str]:
    header = list(header)
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(align or ["---"] * len(header)) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines


def short(sha: Any) -> str:
    return str(sha)[:7] if known(sha) else UNKNOWN


def provenance(records: list[dict[str, Any]], what: str = "") -> str:
    """One line naming where a table's figures come from: folder(s), commits, machines."""
    def where(r: dict[str, Any]) -> str:
        folder = Path(r["path"]).resolve().parent
        return str(folder.relative_to(REPO)) if folder.is_relative_to(REPO) else str(folder)

    folders = sorted({where(r) for r in records})
    commits = sorted({short(r["commit"]) for r in records})
    machines = []
    for r in records:
        m = r["machine"]
        threads = m.get("threads", UNKNOWN)
        text = f"{m.get('cpu', UNKNOWN)}, {m.get('cores', UNKNOWN)} cores, torch {m.get('torch', UNKNOWN)}, " \
               f"{threads} thread{'' if threads == 1 else 's'}"
        if text not in machines:
            machines.append(text)
    count = f"{len(records)} record{'s' if len(records) != 1 else ''}"
    return (f"*{what}{count} in {', '.join(f'`{f}/`' for f in folders)}; commit {', '.join(commits)}; "
            f"{'; '.join(machines)}.*")


def latest(folder: str, n: int = 1, where: Callable[[dict[str, Any]], bool] = lambda r: True) -> list[dict[str, Any]]:
    """The ``n`` newest records of ``folder`` that ``where`` accepts, oldest first."""
    found = [r for r in load_records(folder, ROOT) if where(r)]
    if not found:
        raise LookupError(f"no record in {ROOT / folder} for this table")
    return found[-n:]


ROOT = RESULTS


# -- targets -------------------------------------------------------------------------------------------------
def _verdict(values: list[float], bound: float, at_most: bool) -> str:
    vals = [v for v in values if known(v)]
    if not vals:
        return "not measured"
    met = sum((v <= bound) if at_most else (v >= bound) for v in vals)
    return "met" if met == len(vals) else ("not met" if met == 0 else f"met in {met} of {len(vals)}")


def _train_ratios(records: list[dict[str, Any]], channels: int) -> list[float]:
    return [row["ratio"] for r in records for row in r["figures"]["rows"] if row["channels"] == channels and row["inputs"] == "features"]


def _loss_target(records: list[dict[str, Any]], what: str) -> tuple[list[Any], list[Any]]:
    values, needed = [], []
    for r in records:
        row = next((t for t in r["figures"].get("targets", []) if t["what"] == what), None)
        values.append(row["value"] if row else UNKNOWN)
        needed.append(row.get("needed") if row else UNKNOWN)
    return values, needed


def block_targets() -> list[str]:
    train = latest("bench_train", 3, lambda r: any(known(row.get("ratio")) for row in r["figures"]["rows"]))
    losses = latest("bench_losses", 2, lambda r: len(r["figures"].get("targets", [])) > 3)
    pipe = latest("bench_pipeline")[0]
    probe = latest("probe_against_f2999f2")[0]
    rows = []
    for c, bound in ((128, 1.5), (2048, 1.2)):
        vals = _train_ratios(train, c)
        rows.append([f"training step, project / plain, C={c} features", f">= {bound}x", ", ".join(times(v) for v in vals),
                     _verdict(vals, bound, False)])

    def losses_row(label: str, parts: list[tuple[str, str]], bound: float, at_most: bool) -> list[str]:
        measured, verdicts = [], []
        for what, tag in parts:
            vals, needed = _loss_target(losses, what)
            verdict = _verdict(vals, bound, at_most)
            reach = [n for n in needed if known(n)]
            if verdict != "met" and reach and min(reach) > 1:
                verdict += f" (needs {pct(min(reach))}-{pct(max(reach))} of the matmul peak)"
            measured.append(f"{tag}{', '.join(times(v) for v in vals)}")
            verdicts.append(f"{tag}{verdict}")
        return [label, f"{'<=' if at_most else '>='} {bound}x", "; ".join(measured), "; ".join(verdicts)]

    rows.append(losses_row("`hindsight_traj` step / `imitation` step", [("hindsight_traj: step / imitation", "")], 1.5, True))
    rows.append(losses_row("`pbl` step / `imitation` step", [("pbl: step / imitation", "")], 1.3, True))
    rows.append(losses_row("`cpca` k=16 step / `imitation` step", [("cpca horizon=16: step / imitation", "")], 2.0, True))
    for name in ("cpca", "cpca_softmax"):
        rows.append(losses_row(f"`{name}` alone, AllenAct / ours", [(f"{name} horizon={k}: AllenAct / ours", f"k={k}: ") for k in (4, 16)],
                               2.0, False))
    rows.append(losses_row("`inv_dyn`, `temp_dist` alone, AllenAct / ours", [(f"{n}: AllenAct / ours", f"{n}: ")
                                                                             for n in ("inv_dyn", "temp_dist")], 2.0, False))
    others = [r["figures"].get("other_steps_x_imitation", {}) for r in losses]
    rows.append(["every other objective's step / `imitation` step", "<= 1.3x",
                 ", ".join(f"{times(o.get('low'))}-{times(o.get('high'))}" for o in others),
                 _verdict([o.get("high", UNKNOWN) for o in others], 1.3, True)])
    f = pipe["figures"]
    shares = (("in-process", f.get("fit_share_of_bench")), ("one loader worker", f.get("fit_one_worker_share_of_bench")))
    rows.append(["real `fit` / the bench step", ">= 85 %", "; ".join(f"{k}: {pct(v)}" for k, v in shares),
                 "; ".join(f"{k}: {_verdict([v], 0.85, False)}" for k, v in shares)])
    loader = f["loader_frames_per_s"] / f["fit_frames_per_s"]
    rows.append(["the loader alone / training", ">= 3x", times(loader), _verdict([loader], 3.0, False)])
    measured, verdicts = [], []
    for task, name in (("leave_and_return", "LeaveAndReturn"), ("objectnav", "ObjectNav")):
        ratios = [x["new_frames_per_s"] / x["old_frames_per_s"] for x in probe["figures"]["rounds"][task]]
        mid = statistics.median(ratios)
        measured.append(f"{name}: median {times(mid)} of {len(ratios)} rounds ({times(min(ratios))}-{times(max(ratios))})")
        verdicts.append(f"{name}: " + ("met by the median" if mid >= 2 and min(ratios) < 2 else _verdict(ratios, 2.0, False)))
    rows.append([f"probe loop / the code at {short(probe['figures']['baseline_commit'])}", ">= 2x", "; ".join(measured), "; ".join(verdicts)])
    rows.append(["GPU: 100M pretraining frames from features", "<= 1 h", "not measured (no GPU record)", "open"])
    return table(["target", "bound", "measured", "verdict"], rows) + ["", provenance([*train, *losses, pipe, probe])]


# -- the training step --------------------------------------------------------------------------------------
def block_train_ratio() -> list[str]:
    recs = latest("bench_train", 3, lambda r: any(known(row.get("ratio")) for row in r["figures"]["rows"]))
    rows = []
    for i, r in enumerate(recs, 1):
        cells = []
        for c in (128, 2048):
            row = next((x for x in r["figures"]["rows"] if x["channels"] == c and x["inputs"] == "features"), {})
            rng = f" ({times(row['round_low'])}-{times(row['round_high'])})" if known(row.get("round_low")) else ""
            cells += [times(row.get("ratio")), times(row.get("round_median")) + rng]
        rows.append([i, *cells])
    return table(["run", "C=128: project / plain", "per round: median (range)", "C=2048: project / plain", "per round"], rows,
                 ["---:", "---:", "---", "---:", "---"]) + ["", provenance(recs)]


def block_train_throughput() -> list[str]:
    recs = latest("bench_train", 3, lambda r: any(known(row.get("project_frames_per_s")) for row in r["figures"]["rows"]))
    rows = [[i, row["channels"], num(row["plain_frames_per_s"]), num(row["project_frames_per_s"]), times(row["ratio"])]
            for i, r in enumerate(recs, 1) for row in r["figures"]["rows"]]
    return table(["run", "C", "plain frames/s", "project frames/s", "project / plain"], rows,
                 ["---:", "---:", "---:", "---:", "---:"]) + ["", provenance(recs, "the newest runs that recorded frames/s: ")]


def _profile(name: str) -> list[str]:
    (r,) = latest("profile", 1, lambda r: Path(r["path"]).stem.endswith(name))
    f = r["figures"]
    key = "ms" if f["unit"].startswith("ms") else "share"
    rows = [[p["part"], num(p[key], ".0f") if key == "ms" and isinstance(p[key], (int, float)) else
             (pct(p[key]) if key == "share" else p[key])] for p in f["parts"]]
    return table([f["step"], f["unit"]], rows, ["---", "---:"]) + ["", provenance([r])]


def block_profile_pretrain() -> list[str]:
    return _profile("pretrain-step-c128")


def block_profile_probe() -> list[str]:
    return _profile("probe-step-leave_and_return")


def block_recurrence() -> list[str]:
    (r,) = latest("bench_recurrence")
    f = r["figures"]
    mm = f["matmul"]
    out = table(["rows", *[str(m["rows"]) for m in mm]],
                [["addmm (us)", *[num(m["addmm_us"]) for m in mm]], ["reordered once (us)", *[num(m["reordered_us"]) for m in mm]],
                 ["per-round ratio", *[times(m["round_median"]) for m in mm]]], ["---", *["---:" for _ in mm]])
    adamw = "; ".join(f"{a['what'].split(' (')[0]} {num(a['default_ms'], '.1f')} -> {num(a['fused_ms'], '.1f')} ms" for a in f["adamw"])
    return out + ["", f"AdamW's step, default -> fused: {adamw}.", "", provenance([r])]


# -- objectives ---------------------------------------------------------------------------------------------
def block_losses_arith() -> list[str]:
    recs = latest("bench_losses", 2, lambda r: any(known(s.get("gflop")) for s in r["figures"].get("step", []))
                  and len(r["figures"].get("targets", [])) > 3)
    first = recs[-1]["figures"]
    rows = []
    for s in first["step"]:
        shares = [next((x.get("share_of_peak") for x in r["figures"]["step"] if x["label"] == s["label"]), UNKNOWN) for r in recs]
        ratios = [next((x.get("x_imitation") for x in r["figures"]["step"] if x["label"] == s["label"]), UNKNOWN) for r in recs]
        rows.append([f"`{s['label'].replace(' horizon=', ' k=')}` step", num(s["gflop"], ".1f"), times(s["gflop_x_imitation"]), ", ".join(times(v) for v in ratios),
                     ", ".join(pct(v) for v in shares)])
    o = first.get("other_steps_x_imitation", {})
    if "gflop_x_imitation" in o:
        rows.append(["every other objective's step", "", f"{times(o['gflop_x_imitation'][0])}-{times(o['gflop_x_imitation'][1])}",
                     ", ".join(f"{times(r['figures']['other_steps_x_imitation']['low'])}-{times(r['figures']['other_steps_x_imitation']['high'])}"
                               for r in recs), f"{pct(o['running'][0])}-{pct(o['running'][1])}"])
    return table(["call (1,024 frames)", "GFLOP", "GFLOP x imitation", "measured x imitation", "% of matmul peak"], rows,
                 ["---", "---:", "---:", "---:", "---:"]) + ["", provenance(recs)]


def block_cpca_profile() -> list[str]:
    (r,) = latest("profile", 1, lambda r: Path(r["path"]).stem.endswith("cpca-alone"))
    rows = [[f"k={x['horizon']}", num(x["ours_ms"]), num(x["allenact_ms"], ".0f"), num(x["target_ms"]),
             f"{num(x['matmul_ms'])} ({num(x['matmul_gflop'], '.1f')} GFLOP, {pct(x['matmul_share_of_peak'])} of the peak)",
             num(x["rest_ms"])] for x in r["figures"]["rows"]]
    return table(["`cpca`", "ours ms", "AllenAct ms", "2x needs ms", "of which rollout matmuls ms", "the rest ms"], rows,
                 ["---", "---:", "---:", "---:", "---", "---:"]) + ["", provenance([r])]


def _anchor(recs: list[dict[str, Any]], name: str, fraction: float) -> tuple[Any, Any, Any]:
    """(full step x imitation, frames at equal CPU, GFLOP ratio) from the newest record of label ``name`` at ``fraction``."""
    for r in reversed(recs):
        f = r["figures"]
        hit = [a for a in f.get("anchors", []) if a["label"] == name and a["fraction"] == fraction]
        if hit:
            full = next((s["x_imitation"] for s in f["step"] if s["label"] == hit[0]["label"]), UNKNOWN)
            return full, hit[0]["frames_at_equal_cpu"], hit[0]["gflop_ratio"]
    return UNKNOWN, UNKNOWN, UNKNOWN


def block_anchors() -> list[str]:
    recs = latest("bench_losses", 100, lambda r: bool(r["figures"].get("anchors")))
    rows, used = [], []
    names = (("hindsight_traj", "`hindsight_traj`"), ("cpca horizon=8", "`cpca` k=8"), ("cpca_softmax horizon=8", "`cpca_softmax` k=8"),
             ("pbl", "`pbl` k=8"))
    for name, label in names:
        full, half, _ = _anchor(recs, name, 0.5)
        full4, quarter, flops = _anchor(recs, name, 0.25)
        rows.append([label, num(full4 if known(full4) else full, ".2f"), times(half), times(quarter), times(flops)])
    for r in recs:
        if any(a["label"] in dict(names) for a in r["figures"]["anchors"]):
            used.append(r)
    return table(["objective", "full step x imitation", "F = 0.5", "F = 0.25", "matmul FLOPs, full / F = 0.25"], rows,
                 ["---", "---:", "---:", "---:", "---:"]) + ["", provenance(used, "each cell from the newest run that measured it; ")]


# -- the pipeline, memory, the probe ----------------------------------------------------------------------------
def block_pipeline() -> list[str]:
    (r,) = latest("bench_pipeline")
    f = r["figures"]
    p = f["probe"]
    rows = [["loader alone (in-process)", num(f["loader_frames_per_s"]), f"{times(f['loader_frames_per_s'] / f['fit_frames_per_s'])} the fit"],
            ["bench step (before / after the fit)", num(f["bench_step_frames_per_s"]),
             f"{num(f['bench_step_before_fit'])} / {num(f['bench_step_after_fit'])}"],
            ["`fit`, in-process loading (the default on 2 cores)", num(f["fit_frames_per_s"]), f"{pct(f['fit_share_of_bench'])} of the bench step"],
            ["`fit`, one loader worker", num(f.get("fit_one_worker_frames_per_s")), f"{pct(f.get('fit_one_worker_share_of_bench'))} of the bench step"],
            ["`fit` from frames (backbone on the fly)", num(f["fit_from_frames_frames_per_s"]), f"features {times(f['features_over_frames'])}"],
            ["probe loop, ObjectNav, frames / cached features", f"{num(p['objectnav']['frames_per_s'])} / {num(p['objectnav']['features_per_s'])}",
             times(p["objectnav"]["features_per_s"] / p["objectnav"]["frames_per_s"])],
            ["probe loop, LeaveAndReturn, frames / cached features",
             f"{num(p['leave_and_return']['frames_per_s'])} / {num(p['leave_and_return']['features_per_s'])}",
             times(p["leave_and_return"]["features_per_s"] / p["leave_and_return"]["frames_per_s"])]]
    return table(["what", "frames/s", ""], rows, ["---", "---:", "---"]) + ["", provenance([r], f"data: {f['data']}; ")]


def block_memory() -> list[str]:
    (r,) = latest("bench_memory")
    modes = [("huge", "huge pages"), ("huge+heap<32M", "+ kept heap, mmap from 32 MB"), ("huge+heap", "+ kept heap, no mmap (default)")]
    by = {(x["loss"], x["mode"]): x for x in r["figures"]["rows"]}
    losses = list(dict.fromkeys(x["loss"] for x in r["figures"]["rows"]))
    rows = [[f"`{loss}`", *[f"{num(by[(loss, m)]['frames_per_s'])} / {num(by[(loss, m)]['sys_ms'])} / {num(by[(loss, m)]['faults'])} / "
                            f"{num(by[(loss, m)]['peak_mb'])}" if (loss, m) in by else UNKNOWN for m, _ in modes]] for loss in losses]
    return table(["frames/s / sys ms / faults / peak MB", *[label for _, label in modes]], rows, ["---", "---:", "---:", "---:"]) + \
        ["", provenance([r])]


def block_probe_job_memo() -> list[str]:
    """A study's probe job with and without the dataset folder's recorded check, index and modal plans."""
    cold = latest("profile", where=lambda r: str(r.get("path", "")).endswith("probe-job-30k-cold.json"))[0]
    warm = latest("profile", where=lambda r: str(r.get("path", "")).endswith("probe-job-30k-warm.json"))[0]
    c, w = cold["figures"]["cpu_s"], warm["figures"]["cpu_s"]

    def setup(ph: dict[str, float]) -> float:  # the dataset check, indexing and modal plans: whatever is not the loops or start-up
        return ph["total"] - ph["startup"] - ph["run_probe/Trainer.fit/fit_loop"] - ph["run_probe/eval:test"]

    rows = [["start-up (imports)", num(c["startup"], ".1f"), num(w["startup"], ".1f")],
            ["training loops (both tasks, 30K frames each)", num(c["run_probe/Trainer.fit/fit_loop"], ".1f"),
             num(w["run_probe/Trainer.fit/fit_loop"], ".1f")],
            ["test passes (1,000 episodes per task)", num(c["run_probe/eval:test"], ".1f"), num(w["run_probe/eval:test"], ".1f")],
            ["dataset check, episode index, modal plans, the rest", num(setup(c), ".1f"), num(setup(w), ".1f")],
            ["total", num(c["total"], ".1f"), num(w["total"], ".1f")]]
    return table(["CPU-seconds of one 30K-frame probe job (both tasks)", "first job on the data", "later jobs"], rows,
                 ["---", "---:", "---:"]) + ["", provenance([cold, warm], "the study ran on the other core; ")]


# -- the simulator, closed loop, decoding -------------------------------------------------------------------------
def block_sim() -> list[str]:
    def newest(key: str) -> dict[str, Any]:
        return latest("bench_sim", 1, lambda r: known(r["figures"].get(key)))[0]

    render, gen, plan = newest("render"), newest("generation_frames_per_s"), newest("planning_steps_per_s")
    rows = [[f"render {x['resolution']}x{x['resolution']}, batch {x['batch']}", f"{num(x['frames_per_s'])} frames/s"]
            for x in render["figures"]["render"]]
    g = gen["figures"]["generation_frames_per_s"]
    g = g.get("v2", g) if isinstance(g, dict) else g  # a record comparing simulator versions: the current one
    rate = f"{num(g[0])}-{num(g[1])}" if isinstance(g, list) else num(g)
    per_house = gen["figures"].get("generation_s_per_house")
    rows.append(["generation 64x64 (world + planning + render + encode), one process",
                 f"{rate} frames/s" + (f", {num(per_house, '.2f')} s per house of `small`" if known(per_house) else "")])
    p = plan["figures"]["planning_steps_per_s"]
    p = p.get("v2", p)  # a record comparing simulator versions: the current one
    rows.append(["expert planning, actions/s", ", ".join(f"{t} {num(v)}" for t, v in p.items())])
    used = list({id(r): r for r in (render, gen, plan)}.values())
    if any(known(r["figures"].get("bytes_per_frame")) for r in load_records("bench_sim", ROOT)):
        size = newest("bytes_per_frame")
        rows.append(["bytes per 64x64 frame on disk, shard overheads included", num(size["figures"]["bytes_per_frame"])])
        used += [size] if size not in used else []
    return table(["measure", "median"], rows, ["---", "---:"]) + ["", provenance(used, "the newest record of each measure; ")]


def block_evaluate_bench() -> list[str]:
    (r,) = latest("bench_evaluate")
    f = r["figures"]
    rows = [[x["policy"], num(x["episodes"]), num(x["frames"]), num(x["wall_s"], ".1f"), num(x["cpu_s"], ".1f")] for x in f["policies"]]
    return table(["policy", "episodes", "frames rendered", f"wall s (load {f['load_average'][0]}-{f['load_average'][1]})", "CPU-s, both threads"],
                 rows, ["---", "---:", "---:", "---:", "---:"]) + ["", provenance([r])]


def _ci(row: dict[str, str], key: str) -> str:
    return f"{float(row[key]):.3f} [{float(row[key + '_ci_low']):.3f}, {float(row[key + '_ci_high']):.3f}]"


def _demo_table(metric: str) -> list[str]:
    r = load_records("studies", ROOT)
    (demo,) = [x for x in r if Path(x["path"]).name == "demo.json"]
    rows = demo["figures"]["tables"][metric]
    return table(["model", f"objectnav {metric} [95% CI]", f"leave_and_return {metric} [95% CI]"],
                 [[row["model"].replace("|", "\\|"), _ci(row, f"objectnav_{metric}"), _ci(row, f"leave_and_return_{metric}")] for row in rows]) \
        + ["", provenance([demo], "`make demo`, seed 0; ")]


def block_demo_closed_loop() -> list[str]:
    return _demo_table("success") + [""] + _demo_table("spl")[:-2]


def block_probe_design() -> list[str]:
    r = next(x for x in load_records("studies", ROOT) if Path(x["path"]).name == "probe-design.json")
    f = r["figures"]
    return table([c.replace("|", "\\|") for c in f["columns"]], [[c.replace("|", "\\|") for c in row] for row in f["rows"]]) + \
        ["", provenance([r], f"{f['what']}; ")]


def block_decode_cost() -> list[str]:
    (r,) = latest("bench_decode")
    f = r["figures"]
    d = f["decode"]
    share = lambda v: num(v * 100 if known(v) else v, ".1f", " %")  # noqa: E731
    rows = [[f"{phase}", num(cpu, ".2f")] for phase, cpu in d["cpu_s_by_phase"].items()]
    rows += [["**decoding, whole** (`run_decode`)", num(d["cpu_s"], ".1f")],
             ["a decoding job's process start (python, torch, the package)", num(d["job_startup_cpu_s"], ".1f")],
             ["the probe's training, frames per CPU-second (measured, both tasks)", num(f["probe_frames_per_cpu_s"], ",.0f")],
             [f"the probe's training at {f['study']['probe_frames_per_task']:,} frames per task, both tasks (extrapolated)",
              num(f["extrapolated_probe_train_cpu_s_per_checkpoint"], ",.0f")],
             ["decoding job / probe training per checkpoint (extrapolated)", share(f["extrapolated_decode_share_per_checkpoint"])],
             [f"the whole study's decoding / its probes' training ({f['study']['checkpoints']} checkpoints, {f['study']['seeds']} "
              "untrained jobs; extrapolated)", share(f["extrapolated_decode_share_of_study_probe_training"])]]
    if "extrapolated_decode_share_of_whole_study_probe_training" in f:
        curves = " and ".join(f"{c:,}" for c in f["study"].get("curve_frames_per_task", [])) or "no"
        rows += [["the end-to-end probe's training, frames per CPU-second (measured, both tasks)",
                  num(sum(v["frames"] for v in f["end_to_end"].values()) / sum(v["train_cpu_s"] for v in f["end_to_end"].values()), ",.0f")],
                 [f"the whole study's probe training: every frozen and end-to-end probe, at the main budget and the curves' {curves} "
                  "frames (extrapolated)", num(f["extrapolated_probe_train_cpu_s_whole_study"], ",.0f")],
                 ["**the whole study's decoding / all its probes' training** (extrapolated)",
                  share(f["extrapolated_decode_share_of_whole_study_probe_training"])]]
    steps = sum(n for per in d["steps"].values() for n in per.values())
    data = f"the `{f['data_preset']}` preset's data" if f.get("data_preset") else "its data"
    out = table([f"one checkpoint's decoding job on {data} ({steps:,} steps decoded)", "CPU-s"], rows, ["---", "---:"]) + \
        ["", provenance([r], "contended machine; " if f.get("contended") else "")]
    # the short probe's frame rate moves between runs more than decoding does: the spread over the quiet records on this data
    same = [x for x in load_records("bench_decode", ROOT) if x["figures"].get("data_root") == f.get("data_root")
            and x["figures"].get("contended") is False and "extrapolated_decode_share_per_checkpoint" in x["figures"]]
    if len(same) > 1:
        rates = [x["figures"]["probe_frames_per_cpu_s"] for x in same]
        per = [x["figures"]["extrapolated_decode_share_per_checkpoint"] * 100 for x in same]
        jobs = [x["figures"]["decode_job_cpu_s"] for x in same]
        out += ["", f"Over the {len(same)} records on this data with the machine otherwise idle, a decoding job took "
                    f"{min(jobs):.1f}-{max(jobs):.1f} CPU-s and the short probe trained {min(rates):,.0f}-{max(rates):,.0f} frames per "
                    f"CPU-second, so the share per checkpoint (against the main probes alone) ranged {min(per):.1f}-{max(per):.1f} %."]
    return out


# -- studies ---------------------------------------------------------------------------------------------------------
def _hours(s: Any) -> str:
    if not known(s):
        return UNKNOWN
    return f"{s / 3600:.1f} h" if s >= 3600 else f"{s / 60:.0f} min"


def block_study_costs() -> list[str]:
    recs = {Path(r["path"]).stem: r for r in load_records("studies", ROOT) if r["benchmark"] == "study"}
    tiny = latest("bench_study")[0]
    rows = []
    t = tiny["figures"]["study"]["cost"]["total"]
    rows.append(["`smoke.yaml` with `imitation` only (tiny data, 1 seed)", num(t["jobs"]), num(t["frames"]), num(t["cpu_s"] / 3600, ".2f"),
                 "meaningless (contended)", "yes"])
    for stem, label in (("demo", "`demo.yaml` (`make demo`)"), ("demo-curves", "`demo.yaml` + curves 10K, 30K, 300K"),
                        ("curves", "`curves.yaml` (2 rows, curves to 1M)")):
        r = recs[stem]
        c = r["figures"]["cost"]["total"]
        wall = r["figures"].get("wall_s") if stem == "demo" else c["wall_s"]
        rows.append([label, num(c["jobs"]), num(c["frames"]), num(c["cpu_s"] / 3600, ".2f"), _hours(wall),
                     "no" if "nothing else ran" in r.get("note", "") or "idle" in r.get("note", "") else "partly"])
    r = recs["resolve"]["figures"]
    rows.append(["`resolve.yaml` (8 rows, 2 seeds) + closed loop + curves", num(sum(r["jobs"].values())), num(r["frames"]),
                 f"{r['cpu_hours']['runs']:.1f} (runs), ~{r['cpu_hours']['all']:.1f} (all)", _hours(sum(r["wall_s"].values())), "the runs"])
    s = recs["small"]["figures"]
    rows.append(["`small.yaml`, an earlier 14-row version (1 seed, 40K / 25K frames)", num(sum(s["jobs"].values())), UNKNOWN, UNKNOWN,
                 _hours(s["wall_s"]["all"]), "yes"])
    used = [tiny, *(recs[k] for k in ("demo", "demo-curves", "curves", "resolve", "small"))]
    return table(["study", "jobs", "frames trained", "CPU-hours", "wall", "shared with other work"], rows,
                 ["---", "---:", "---:", "---:", "---:", "---"]) + ["", provenance(used)]


def block_demo_time() -> list[str]:
    r = next(x for x in load_records("studies", ROOT) if Path(x["path"]).name == "demo.json")
    f = r["figures"]
    kinds = {k["kind"]: k["wall_s"] for k in f["cost"]["kinds"]}
    study = f["cost"]["total"]["wall_s"]
    train = sum(kinds.get(k, 0) for k in ("bench", "fit", "end_to_end", "baselines"))
    parts = [("install", f["wall_s"] - study), ("data", kinds["data"]), ("embedding", kinds["embed"]), ("training and probing", train),
             ("closed loop", kinds["evaluate"])]
    return [f"About {f['wall_s'] / 60:.0f} minutes on {r['machine']['cores']} idle cores from a fresh clone: "
            + ", ".join(f"{name} {s / 60:.1f}" for name, s in parts) + " min (`benchmarks/results/studies/demo.json`)."]


def block_readme_results() -> list[str]:
    import yaml

    main_budget = str(yaml.safe_load((README_STUDY / "study.yaml").read_text())["probe"]["max_frames"])
    with (README_STUDY / "results.csv").open(newline="") as fh:  # the main probes, not the learning curves' points
        runs = [row for row in csv.DictReader(fh) if row.get("probe_frames") in ("", None, main_budget)]
    best: dict[tuple[str, str], dict[str, str]] = {}
    order: list[str] = []
    for row in runs:
        key = (row["label"], row["task"])
        if row["label"] not in order:
            order.append(row["label"])
        if key not in best or float(row["acc3"]) > float(best[key]["acc3"]):
            best[key] = row
    kinds = {label: next(r["kind"] for r in runs if r["label"] == label) for label in order}
    order = [x for k in ("objective", "baseline", "end_to_end") for x in order if kinds[x] == k]
    seeds = max(len({r["seed"] for r in runs if r["label"] == x}) for x in order)
    rows = [[label.replace("|", "\\|") + (" (upper bound)" if kinds[label] == "end_to_end" else ""),
             *[_ci(best[(label, t)], m) for m in ("acc3", "acc3_nontrivial") for t in ("objectnav", "leave_and_return")]] for label in order]
    rel = README_STUDY.relative_to(REPO)
    return table(["row", "ObjectNav acc3", "LeaveAndReturn acc3", "ObjectNav acc3_nontrivial", "LeaveAndReturn acc3_nontrivial"], rows) + \
        ["", f"*Best of {seeds} seeds per row, each with its 95 % CI over the 1,000 test episodes per task; from "
             f"[`{rel}/results.csv`]({rel}/results.csv).*"]


def _findings(study: Path) -> dict[str, Any]:
    import json

    return json.loads((study / "findings.json").read_text())


def _iv(d: dict[str, Any] | None, signed: bool = False) -> str:
    if not d:
        return "—"
    f = "+.3f" if signed else ".3f"
    return f"{d['value']:{f}} [{d['low']:{f}}, {d['high']:{f}}]"


def study_results_table(study: Path) -> list[str]:
    """Every row of a study (``findings.json``): mean acc3 and acc3_nontrivial per task over its seeds,
    each with its two-level 95 % interval (seeds, then test houses), and whether it left the floor."""
    rec = _findings(study)
    rows: dict[str, dict[str, Any]] = {}
    for r in rec["rows"]:
        rows.setdefault(r["label"], {})[r["task"]] = r
    out = []
    for label, by_task in rows.items():
        kind = next(iter(by_task.values()))["kind"]
        floor = [t for t in ("objectnav", "leave_and_return") if t in by_task and by_task[t]["left_floor"] is True]
        out.append([label.replace("|", "\\|") + (" (upper bound)" if kind == "end_to_end" else ""),
                    *[_iv(by_task.get(t, {}).get(m)) for m in ("acc3", "acc3_nontrivial") for t in ("objectnav", "leave_and_return")],
                    "—" if kind == "baseline" else (", ".join("ObjectNav" if t == "objectnav" else "LeaveAndReturn" for t in floor) or "no")])
    seeds = max(r["seeds"] for r in rec["rows"])
    rel = study.relative_to(REPO) if study.is_relative_to(REPO) else study
    return table(["row", "ObjectNav acc3", "LeaveAndReturn acc3", "ObjectNav acc3_nontrivial", "LeaveAndReturn acc3_nontrivial",
                  "left the floor"], out) + \
        ["", f"*Mean of up to {seeds} seeds per row with its 95 % two-level bootstrap interval (the row's seeds, then the test "
             f"houses with all their episodes); from [`{rel}/findings.json`]({rel}/findings.json).*"]


def _p(p: float) -> str:
    from embodied_aux.stats import N_RESAMPLES
    from embodied_aux.study.tables import p_value

    return p_value(p, N_RESAMPLES)


def study_reading(study: Path) -> list[str]:
    """Each of the reference study's findings: our verdict, the comparison that decides it with its
    interval and Holm-adjusted p, and how its comparisons read (``findings.json``)."""
    rec = _findings(study)
    by_number = {c["number"]: c for c in rec["comparisons"]}
    out = []
    for f in rec["findings"]:
        c = by_number.get(f["deciding"])
        decide = "—" if c is None else (f"{c['a']} − {c['b']}, {c['task']}: {_iv(c, signed=True)}"
                                        + (f", threshold {c['threshold']:g}" if c["threshold"] else "")
                                        + ("" if c["p_holm"] is None else f", Holm p {_p(c['p_holm'])}"))
        counts = ", ".join(f"{n} {v}" for v, n in f["counts"].items() if n)
        out.append([f["finding"].replace("|", "\\|"), f"**{f['verdict']}**", decide.replace("|", "\\|"), counts or "—"])
    return table(["finding (reference study)", "ours", "deciding comparison [95 % CI]", "its comparisons"], out) + \
        ["", f"*{rec['family_size']} comparisons in one family, Holm-adjusted at {rec['alpha']:g}; every comparison in "
             "the study's report.*"]


def study_anchor_choice(study: Path) -> list[str]:
    """Anchor sampling at equal CPU time (``anchor_pairs.json``): per rollout objective, each task's
    sampled − full difference with its interval, the verdict, what it favours and the CPU ratio."""
    import json

    rec = json.loads((study / "anchor_pairs.json").read_text())
    tasks = ("objectnav", "leave_and_return")
    rows = []
    for pair in rec["pairs"]:
        on = {t["task"]: t for t in pair["tasks"]}
        rows.append([pair["full"], f"{pair['fraction']:g}",
                     *[_iv(on.get(t) if on.get(t, {}).get("value") is not None else None, signed=True) for t in tasks],
                     f"**{pair['verdict']}**", pair["favours"], "—" if pair["fit_cpu_ratio"] is None else f"{pair['fit_cpu_ratio']:.2f}"])
    rel = study.relative_to(REPO) if study.is_relative_to(REPO) else study
    return table(["objective", "anchors sampled", "ObjectNav sampled − full acc3", "LeaveAndReturn", "verdict",
                  "the evidence favours", "fit CPU-s, sampled / full"], rows) + \
        ["", f"*Not worse means the interval lies above −{rec['equivalence_margin']:g} (the study's `equivalence_margin`), "
             f"under Holm over these {rec['family_size']} comparisons; from [`{rel}/anchor_pairs.json`]({rel}/anchor_pairs.json).*"]


BLOCKS: dict[str, Callable[[], list[str]]] = {
    "targets": block_targets, "train-ratio": block_train_ratio, "train-throughput": block_train_throughput,
    "profile-pretrain": block_profile_pretrain, "profile-probe": block_profile_probe, "recurrence": block_recurrence,
    "losses-arith": block_losses_arith, "cpca-profile": block_cpca_profile, "anchors": block_anchors, "pipeline": block_pipeline,
    "memory": block_memory, "sim": block_sim, "evaluate-bench": block_evaluate_bench,
    "demo-closed-loop": block_demo_closed_loop, "decode-cost": block_decode_cost, "study-costs": block_study_costs,
    "demo-time": block_demo_time, "readme-results": block_readme_results, "probe-design": block_probe_design,
    "probe-job-memo": block_probe_job_memo,
}


def render(text: str) -> str:
    """``text`` with every generated block's body rendered afresh (an unknown block name is an error)."""
    def one(m: re.Match[str]) -> str:
        name = m["name"]
        if name not in BLOCKS:
            raise KeyError(f"unknown generated block {name!r} (known: {', '.join(sorted(BLOCKS))})")
        return m.group(1) + "\n".join(BLOCKS[name]()) + "\n" + m.group(4)

    return BLOCK.sub(one, text)


def stale(repo: Path = REPO) -> list[str]:
    """``FILE: NAME`` for every generated block whose text differs from what the records give."""
    out = []
    for name in FILES:
        text = (repo / name).read_text()
        for m in BLOCK.finditer(text):
            if m.group(0) != render(m.group(0)):
                out.append(f"{name}: {m['name']}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="change nothing; exit 1 naming the blocks that differ")
    args = ap.parse_args(argv)
    if args.check:
        bad = stale()
        for line in bad:
            print(f"stale: {line} (run python benchmarks/render_docs.py)")
        return 1 if bad else 0
    for name in FILES:
        path = REPO / name
        text = path.read_text()
        new = render(text)
        if new != text:
            path.write_text(new)
            print(f"rendered {name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
