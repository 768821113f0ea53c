"""Choose the probe's optimiser settings on the **val** split: a grid of learning rates and batch
sizes, for a frozen pretrained checkpoint and for the end-to-end model, written as a record.

    python benchmarks/sweep_probe.py --data_root=FEATURES --ckpt_path=RUN/checkpoints/best.ckpt \\
        --lrs 0.0003 0.001 0.003 --batches 512 --max_frames=100000 --out=benchmarks/results/studies/probe-sweep.json

Every point is one ``embodied-aux probe`` per task (``--eval_split=val``: the test split is never
looked at while choosing), run one after another so that each has the cores to itself; the
record holds each point's val acc3 and acc3_nontrivial, its training seconds and the best
setting by the mean of the tasks' val acc3.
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
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from records import default_path, make_record, write_record  # noqa: E402


def _probe(model: str, args: argparse.Namespace, task: str, lr: float, batch: int, out: Path) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "embodied_aux", "probe", f"--data.root={args.data_root}", f"--task={task}",
           f"--seed={args.seed}", f"--max_frames={args.max_frames}", f"--lr={lr}", f"--data.max_frames_per_batch={batch}",
           "--eval_split=val", "--progress=false", f"--out={out}"]
    cmd += ["--end_to_end=true"] if model == "end_to_end" else [f"--ckpt_path={args.ckpt_path}"]
    t0 = time.monotonic()
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"sweep: {' '.join(cmd)} failed (exit {done.returncode}): {done.stderr.strip().splitlines()[-1:]}")
    result = json.loads((out / "result.json").read_text())
    return {"model": model, "task": task, "lr": lr, "batch": batch, "frames": result.get("frames"),
            "steps": result.get("steps"), "val_acc3": result.get("acc3"), "val_acc3_nontrivial": result.get("acc3_nontrivial"),
            "wall_s": round(time.monotonic() - t0, 1), "training_s": result.get("wall_time_s")}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data_root", required=True, help="the (feature) dataset the study probes on")
    p.add_argument("--ckpt_path", required=True, help="a pretrained checkpoint (the frozen row)")
    p.add_argument("--models", nargs="+", default=["pretrained", "end_to_end"], choices=["pretrained", "end_to_end"])
    p.add_argument("--tasks", nargs="+", default=["objectnav", "leave_and_return"])
    p.add_argument("--lrs", nargs="+", type=float, default=[3e-4, 1e-3, 3e-3])
    p.add_argument("--batches", nargs="+", type=int, default=[512])
    p.add_argument("--max_frames", type=int, default=100_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--work", type=Path, default=Path("sweep-probe"), help="folder of the probe runs")
    p.add_argument("--out", type=Path, default=None,
                   help="the record to write, rewritten after every point (default: under benchmarks/results/sweep_probe/)")
    args = p.parse_args(argv)
    points: list[dict[str, Any]] = []
    record = make_record("sweep_probe", sys.argv[1:] if argv is None else argv, {"points": points})
    args.out = args.out or default_path(record)
    for model in args.models:
        for batch in args.batches:
            for lr in args.lrs:
                for task in args.tasks:
                    point = _probe(model, args, task, lr, batch, args.work / f"{model}-lr{lr:g}-b{batch}" / task)
                    points.append(point)
                    print(json.dumps(point), flush=True)
                    write_record(record, args.out)
    best: dict[str, Any] = {}
    for model in args.models:
        scores: dict[tuple[float, int], list[float]] = {}
        for pt in points:
            if pt["model"] == model and pt["val_acc3"] is not None:
                scores.setdefault((pt["lr"], pt["batch"]), []).append(pt["val_acc3"])
        full = {k: sum(v) / len(v) for k, v in scores.items() if len(v) == len(args.tasks)}
        if full:
            (lr, batch), value = max(full.items(), key=lambda kv: kv[1])
            best[model] = {"lr": lr, "batch": batch, "mean_val_acc3": value}
    record["figures"]["best"] = best
    write_record(record, args.out)
    print(f"best on val: {json.dumps(best)}; record: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
