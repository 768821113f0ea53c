"""What decoding costs beside the probe it accompanies: CPU-seconds and wall time, on one dataset.

    python benchmarks/bench_decode.py --data.root=DATA --probe_frames=2000 --record

Builds a pretraining checkpoint of the small study's architecture (``random_conv`` 128 channels,
GRU 512, previous-action embedding 6; weights as initialised: cost does not depend on them), then

1. trains the frozen probe on each task for ``--probe_frames`` frames at the small study's batch
   (128 frames), timing only its training loop (a callback from train start to train end);
2. runs ``decode`` with its defaults on the same data (beliefs, targets, every decoder and control).

The record holds both measurements and the ratio for a whole study's checkpoint: the probe's CPU-s
per frame times the study's probe budget (``--study_probe_frames`` per task, the small study's
25,000, both tasks), against decoding's CPU-s per decoded step times the steps its default episode
caps give on this data's episode lengths. Both are linear extrapolations; decoding's is an
overestimate (its fixed costs are counted per step). CPU-seconds are this process's (user + system);
on a machine shared with other work, wall time is not a measure of cost, so the record states the
load average seen before and after.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from records import add_record_option, make_record, write_record  # noqa: E402

from embodied_aux.wandb_mode import WandbTarget  # noqa: E402


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _checkpoint(path: Path) -> Path:
    import torch

    from embodied_aux.losses.registry import get_entry
    from embodied_aux.pretrain import PretrainModule

    torch.manual_seed(0)
    module = PretrainModule(loss_name="imitation", backbone="random_conv", backbone_args={"channels": 128, "seed": 0},
                            hidden_size=512, loss=get_entry("imitation").load()())
    torch.save({"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams)}, path)
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data.root", dest="data_root", type=Path, required=True)
    p.add_argument("--probe_frames", type=int, default=2000, help="frames of each timed probe (per task)")
    p.add_argument("--study_probe_frames", type=int, default=25_000, help="the study's probe budget per task (small: 25,000)")
    p.add_argument("--work", type=Path, default=Path("/tmp/bench-decode"))
    add_record_option(p)
    a = p.parse_args(argv)

    import lightning.pytorch as pl

    from embodied_aux.artifacts import PROBE_TASKS, PretrainedAgent
    from embodied_aux.decode.run import run_decode
    from embodied_aux.decode.settings import DecodeSettings
    from embodied_aux.probe.run import ProbeSettings, run_probe

    load_before = os.getloadavg()
    a.work.mkdir(parents=True, exist_ok=True)
    ckpt = _checkpoint(a.work / "model.ckpt")

    class Clock(pl.Callback):
        def on_train_start(self, trainer: Any, module: Any) -> None:
            self.t0, self.c0 = time.perf_counter(), _cpu()

        def on_train_end(self, trainer: Any, module: Any) -> None:
            self.wall, self.cpu = time.perf_counter() - self.t0, _cpu() - self.c0

    probe: dict[str, Any] = {}
    for task in PROBE_TASKS:
        clock = Clock()
        res = run_probe(PretrainedAgent.load(ckpt), a.data_root, ProbeSettings(task=task, seed=0, max_frames=a.probe_frames, lr=2e-3, max_frames_per_batch=128, num_workers=0, accelerator="cpu"), out_dir=a.work / f"probe-{task}", resume=False, callbacks=[clock], progress_bar=False)
        probe[task] = {"frames": res.frames, "steps": res.steps, "train_cpu_s": round(clock.cpu, 2), "train_wall_s": round(clock.wall, 2)}
    c0, t0 = _cpu(), time.perf_counter()
    dec = run_decode(PretrainedAgent.load(ckpt), a.data_root, a.work / "decode", DecodeSettings(), wandb=WandbTarget("disabled"),
                     log=lambda m: None)
    decode = {"cpu_s": round(_cpu() - c0, 2), "wall_s": round(time.perf_counter() - t0, 2), "timings_wall_s": dec.timings,
              "episodes": dec.episodes, "steps": dec.steps}
    load_after = os.getloadavg()

    settings = DecodeSettings()
    caps = {"train": settings.train_episodes, "val": settings.val_episodes, "test": settings.test_episodes}
    decoded_steps = sum(n for per in dec.steps.values() for n in per.values())
    default_steps = sum(caps[s] * dec.steps[t][s] / max(dec.episodes[t][s], 1) for t in dec.steps for s in caps)  # type: ignore[operator]
    probe_cpu_per_frame = sum(v["train_cpu_s"] for v in probe.values()) / sum(v["frames"] for v in probe.values())
    study_probe_cpu = probe_cpu_per_frame * a.study_probe_frames * len(PROBE_TASKS)
    study_decode_cpu = decode["cpu_s"] / decoded_steps * default_steps
    figures = {
        "probe_train_cpu_s_per_frame": round(probe_cpu_per_frame, 6),
        "decode_cpu_s_per_step": round(decode["cpu_s"] / decoded_steps, 6),
        "per_checkpoint_probe_train_cpu_s": round(study_probe_cpu, 1),
        "per_checkpoint_decode_cpu_s": round(study_decode_cpu, 1),
        "decode_share_of_probe_training": round(study_decode_cpu / study_probe_cpu, 3),
        "measured_here_decode_over_probe_train_cpu": round(decode["cpu_s"] / sum(v["train_cpu_s"] for v in probe.values()), 3),
    }
    contended = max(load_before[0], load_after[0]) > (os.cpu_count() or 1)
    note = ("measured while other work ran on this machine (load average above its cores): wall times are inflated, "
            "CPU-seconds less so (shared caches)") if contended else ""
    record = make_record("bench_decode", sys.argv[1:] if argv is None else argv,
                         {"load_average": {"before": [round(x, 2) for x in load_before], "after": [round(x, 2) for x in load_after]},
                          "contended": contended, "probe": probe, "decode": decode, **figures}, note=note)
    print(json.dumps(figures, indent=1))
    if a.record is not None:
        print(f"record: {write_record(record, a.record or None)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
