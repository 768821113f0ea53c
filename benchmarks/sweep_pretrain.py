"""Choose pretraining's learning rate and budget by what they do downstream, on the **val** split:
for each learning rate and pretraining budget, one ``embodied-aux fit`` of an objective whose
probes (``--probe.eval_split=val``) report val acc3 per task; written as a record.

    python benchmarks/sweep_pretrain.py --data_root=FEATURES --loss=imitation --lrs 0.0001 0.0003 0.001 \\
        --max_frames 300000 --probe_frames=100000 --out=benchmarks/results/studies/pretrain-sweep.json

Each point runs alone (one after another, so each has the cores to itself). The test split is
never looked at. The record holds each point's val acc3 and acc3_nontrivial per task, the
pretraining loss on val, its seconds, and the best learning rate by the mean of the tasks' val acc3.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from records import default_path, make_record, write_record  # noqa: E402


def _fit(args: argparse.Namespace, lr: float, frames: int, run_dir: Path) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "embodied_aux", "fit", f"--loss={args.loss}", f"--data.root={args.data_root}",
           f"--data.tasks=[{args.pretrain_task}]", f"--model.lr={lr}", f"--budget.max_frames={frames}",
           f"--seed_everything={args.seed}", f"--probe.tasks=[{', '.join(args.tasks)}]", f"--probe.seeds=[{args.seed}]",
           f"--probe.max_frames={args.probe_frames}", f"--probe.lr={args.probe_lr}",
           f"--probe.max_frames_per_batch={args.probe_batch}", "--probe.eval_split=val",
           f"--trainer.default_root_dir={run_dir}", "--trainer.logger=false", "--trainer.enable_progress_bar=false"]
    t0 = time.monotonic()
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"sweep: {' '.join(cmd)} failed (exit {done.returncode}): {done.stderr.strip().splitlines()[-1:]}")
    run = json.loads((run_dir / "run.json").read_text())
    probes = {r["task"]: r for r in (run.get("probe") or {}).get("results", [])}
    return {"lr": lr, "max_frames": frames, "frames": run.get("frames"), "val_loss": (run.get("pretrain_metrics") or {}).get("val/loss"),
            "wall_s": round(time.monotonic() - t0, 1), "pretrain_s": run.get("wall_time_s"),
            "val_acc3": {t: probes[t].get("acc3") for t in args.tasks if t in probes},
            "val_acc3_nontrivial": {t: probes[t].get("acc3_nontrivial") for t in args.tasks if t in probes}}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data_root", required=True, help="the (feature) dataset the study trains on")
    p.add_argument("--loss", default="imitation")
    p.add_argument("--pretrain_task", default="explore")
    p.add_argument("--tasks", nargs="+", default=["objectnav", "leave_and_return"])
    p.add_argument("--lrs", nargs="+", type=float, default=[1e-4, 3e-4, 1e-3])
    p.add_argument("--max_frames", nargs="+", type=int, default=[300_000], help="pretraining budgets (frames)")
    p.add_argument("--probe_frames", type=int, default=100_000, help="probe frames per task")
    p.add_argument("--probe_lr", type=float, default=3e-3)
    p.add_argument("--probe_batch", type=int, default=512)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--work", type=Path, default=Path("sweep-pretrain"), help="folder of the fit runs")
    p.add_argument("--out", type=Path, default=None,
                   help="the record to write, rewritten after every point (default: under benchmarks/results/sweep_pretrain/)")
    args = p.parse_args(argv)
    points: list[dict[str, Any]] = []
    record = make_record("sweep_pretrain", sys.argv[1:] if argv is None else argv, {"points": points})
    args.out = args.out or default_path(record)
    for frames in args.max_frames:
        for lr in args.lrs:
            point = _fit(args, lr, frames, args.work / f"{args.loss}-lr{lr:g}-f{frames}")
            points.append(point)
            print(json.dumps(point), flush=True)
            write_record(record, args.out)
    full = {(pt["lr"], pt["max_frames"]): sum(pt["val_acc3"].values()) / len(pt["val_acc3"]) for pt in points if len(pt["val_acc3"]) == len(args.tasks)}
    if full:
        (lr, frames), value = max(full.items(), key=lambda kv: kv[1])
        record["figures"]["best"] = {"lr": lr, "max_frames": frames, "mean_val_acc3": value}
    write_record(record, args.out)
    print(f"best on val: {json.dumps(record['figures'].get('best'))}; record: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
