"""What decoding costs beside the probe it accompanies: CPU-seconds per phase, on one dataset.

    python benchmarks/bench_decode.py --data.root=DATA --probe_frames=2000 --record
    python benchmarks/bench_decode.py --data.root=STUDY/data --fit_run=STUDY/runs/imitation-s0 --probe_frames=20000 --record

Decodes one checkpoint as a study's decoding job does, and trains its probe for a short while:

1. the checkpoint: ``--fit_run`` (a finished fit run of a study: the checkpoint its probe froze),
   ``--ckpt_path``, or else one built here with the small study's architecture (``random_conv`` 128
   channels, GRU 512, previous-action embedding 6; weights as initialised: cost does not depend on
   them);
2. the probe on each task for ``--probe_frames`` frames at the study's probe batch and learning
   rate (``--probe_max_frames_per_batch``, ``--probe_lr``), timing only its training loop; it reads
   what the study reads (the backbone's features, ``--embed``; a missing cache is built here, before
   anything is timed);
3. ``decode`` with the study job's settings (`embodied_aux.study.decode.JOB_CONTROLS`, the
   default episode caps; ``--controls`` to change them), twice, as a study's jobs run: the first
   with an empty episode cache (it validates the dataset, indexes the splits, computes the targets
   and writes the cache: ``decode_cold``), the second reading that cache (what every later job of
   the study pays: ``decode``, the record's CPU-seconds per phase: reading, forward pass, targets,
   standardising, ridge, logistic, MLP, controls, intervals, writing). Both start without the
   dataset's validation cached in the process, as a job's fresh process does;
4. the cost of starting a decoding job's process (python, torch and the package imported);
5. with ``--compare=true``, the belief's logistic and MLP decoders refitted with the previous
   solvers (`_compare`): what the current ones save and whether the figures moved.

A probe of the study's budget (``--study_probe_frames``, 300,000 per task) takes too long to run
beside other work, so the record states the probe's frames per CPU-second measured on the short
probe and the training CPU-seconds that rate gives at the study's budget, labelled as extrapolated
(the probe's training loop costs the same per frame throughout: one batch after another). The
decoding job is measured whole. The ratio is per checkpoint (decoding against the two probes at the
study's budget); a study also decodes the untrained architecture once per seed (``--checkpoints``,
``--seeds``), counted in the whole-study share, while the probes at smaller budgets and the
end-to-end probes are left out of its denominator (the share is an upper bound).

CPU-seconds are this process's (user + system, every thread); on a machine shared with other work,
wall time is not a measure of cost, so the record states the load average seen before and after.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from records import add_record_option, make_record, write_record  # noqa: E402


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _checkpoint(path: Path) -> Path:
    import torch

    from embodied_aux.losses.registry import get_entry
    from embodied_aux.pretrain import PretrainModule

    torch.manual_seed(1)  # with seed 0 its weights would be exactly the untrained control's (``--seed=0``)
    module = PretrainModule(loss_name="imitation", backbone="random_conv", backbone_args={"channels": 128, "seed": 0},
                            hidden_size=512, loss=get_entry("imitation").load()())
    torch.save({"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams)}, path)
    return path


def _startup_cpu() -> float:
    """CPU-seconds of a fresh process that imports what a decoding job imports before it decodes."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run([sys.executable, "-c", "import torch, embodied_aux.decode.run, embodied_aux.decode.cli"], check=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)


def _compare(cache: Path, tasks: list[str], seed: int, stride: int) -> dict[str, Any]:
    """The belief's decoders refitted with the previous solvers beside the current ones, on the cached
    rows of the run (``beliefs.npz``): CPU-seconds, the penalty chosen and the test figure of each.

    previous logistic: L-BFGS in the raw standardised coordinates, float64, 50 iterations per penalty
    (history 100, gradient tolerance 1e-6); previous MLP: weight decay chosen between 1e-4 and 1e-2.
    Beside them, the current logistic fit on every train step (``logistic_stride=1``): what fitting
    on every ``stride``-th step (``decode``'s default) saves and moves.
    """
    import numpy as np
    import torch

    from embodied_aux.decode.decoders import MLPHyper, Projection, RidgeSolver, fit_logistic, fit_mlp, logistic_path, rotate
    from embodied_aux.decode.scores import PRIMARY, STATISTICS, episode_sums, predict_classes
    from embodied_aux.decode.targets import TARGETS

    def previous_logistic(t: Any, x: Any, y: Any, v: Any, xv: Any, yv: Any, vv: Any) -> Any:
        best = None
        for fit in logistic_path(t, x, y, v, precondition=False, dtype=torch.float64, max_iter=50, tolerance=1e-6, history_size=100):
            s_ = episode_sums(t, predict_classes(t, fit.predict(xv)), yv, vv, np.zeros(len(xv), dtype=np.int64), 1)
            score = float(STATISTICS[PRIMARY[t.kind]](s_[PRIMARY[t.kind]][0]))
            if best is None or score > best[0] + 1e-12:
                best = (score, fit)
        return best[1]

    def figure(t: Any, pred: Any, y: Any, v: Any, mean: Any = None) -> float:
        s_ = episode_sums(t, pred, y, v, np.zeros(len(y), dtype=np.int64), 1, mean)
        return round(float(STATISTICS[PRIMARY[t.kind]](s_[PRIMARY[t.kind]][0])), 4)

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    out: dict[str, Any] = {}
    try:
        with np.load(cache, allow_pickle=False) as z:
            for task in tasks:
                get = lambda kind, split, name: z[f"{task}.{split}.{kind}.{name}"]  # noqa: E731
                names = sorted({f.split(".", 3)[3] for f in z.files if f.startswith(f"{task}.train.y.")})
                targets = [TARGETS[n] for n in TARGETS if n in names and all(get("v", s, n).any() for s in ("train", "val", "test"))]
                scale = Projection(get("rep", "train", "belief"), get("rep", "train", "belief").shape[1])
                xs = {s: scale(get("rep", s, "belief")).astype(np.float64) for s in ("train", "val", "test")}
                basis = RidgeSolver(xs["train"]).basis()
                rotated = rotate(xs["train"], basis)
                every = torch.as_tensor(np.concatenate([np.arange(n) % stride == 0 for n in z[f"{task}.train.lengths"]]))
                rows: list[dict[str, Any]] = []
                for t in targets:
                    if t.kind == "regression":
                        continue
                    args = (t, xs["train"], get("y", "train", t.name), get("v", "train", t.name), xs["val"], get("y", "val", t.name),
                            get("v", "val", t.name))
                    entry: dict[str, Any] = {"target": t.name, "decoder": "linear", "metric": PRIMARY[t.kind]}
                    strided = (t, xs["train"], get("y", "train", t.name)[every.numpy()], get("v", "train", t.name)[every.numpy()], *args[4:])
                    for label, fit_of in (("previous", lambda: previous_logistic(*args)),
                                          ("current", lambda: fit_logistic(*strided, basis=basis, rotated=rotated[every])),
                                          ("current_every_step", lambda: fit_logistic(*args, basis=basis, rotated=rotated))):
                        c0 = _cpu()
                        fit = fit_of()
                        entry[label] = {"cpu_s": round(_cpu() - c0, 2), "penalty": fit.penalty,
                                        "test": figure(t, predict_classes(t, fit.predict(xs["test"])), get("y", "test", t.name),
                                                       get("v", "test", t.name))}
                    rows.append(entry)
                ys = {s: {t.name: get("y", s, t.name) for t in targets} for s in ("train", "val", "test")}
                vs = {s: {t.name: get("v", s, t.name) for t in targets} for s in ("train", "val", "test")}
                mlp: dict[str, Any] = {}
                for label, decays in (("previous", (1e-4, 1e-2)), ("current", None)):
                    c0 = _cpu()
                    with torch.random.fork_rng(devices=[]):
                        torch.manual_seed(seed)
                        hyper = MLPHyper() if decays is None else MLPHyper(weight_decays=decays)
                        predict = fit_mlp(targets, xs["train"], ys["train"], vs["train"], xs["val"], ys["val"], vs["val"], seed=seed, hyper=hyper)
                    preds = predict(xs["test"])
                    mlp[label] = {"cpu_s": round(_cpu() - c0, 2), "test": {
                        t.name: figure(t, preds[t.name], ys["test"][t.name], vs["test"][t.name],
                                       ys["train"][t.name][vs["train"][t.name].astype(bool)].mean(axis=0) if t.kind == "regression" else None)
                        for t in targets}}
                out[task] = {"logistic": rows, "mlp": mlp}
    finally:
        torch.set_num_threads(threads)
    return out


def _preset(root: Path) -> str | None:
    """The ``make-data`` preset the dataset was generated with (None when it does not say)."""
    try:
        gen = json.loads((root / "dataset.json").read_text()).get("generator") or {}
    except (OSError, ValueError):
        return None
    return gen.get("preset") if isinstance(gen, dict) else None


def _flag(text: str) -> bool:
    if text.lower() in ("true", "1", "yes"):
        return True
    if text.lower() in ("false", "0", "no"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def main(argv: list[str] | None = None) -> int:
    from embodied_aux.study.decode import JOB_CONTROLS

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data.root", dest="data_root", type=Path, required=True)
    p.add_argument("--fit_run", type=Path, default=None, help="a finished fit run of a study: decode the checkpoint its probe froze")
    p.add_argument("--ckpt_path", type=Path, default=None, help="a pretraining checkpoint (default: one built here)")
    p.add_argument("--embed", type=_flag, default=True, help="read the backbone's features, as the study does (default true)")
    p.add_argument("--controls", type=str, default=",".join(JOB_CONTROLS), help="decode's controls (default: a study job's)")
    p.add_argument("--probe_frames", type=int, default=2000, help="frames of each timed probe (per task)")
    p.add_argument("--probe_max_frames_per_batch", type=int, default=512, help="the study's probe batch (reference: 512)")
    p.add_argument("--probe_lr", type=float, default=3e-3, help="the study's probe learning rate (reference: 3e-3)")
    p.add_argument("--study_probe_frames", type=int, default=300_000, help="the study's probe budget per task (reference: 300,000)")
    p.add_argument("--study_curve_frames", type=str, default="30000,100000",
                   help="the study's learning-curve budgets per task, comma-separated (reference: 30,000 and 100,000; '' for none)")
    p.add_argument("--end_to_end", type=_flag, default=True,
                   help="also time a short end-to-end probe per task: the study's upper-bound probes, counted in the whole-study share")
    p.add_argument("--checkpoints", type=int, default=61, help="pretrained checkpoints the study decodes (reference: 61)")
    p.add_argument("--seeds", type=int, default=3, help="seeds: one untrained-architecture decoding job each (reference: 3)")
    p.add_argument("--compare", type=_flag, default=False,
                   help="also refit the belief's logistic and MLP decoders with the previous solvers (CPU-s, test figures)")
    p.add_argument("--work", type=Path, default=Path("/tmp/bench-decode"))
    add_record_option(p)
    a = p.parse_args(argv)
    if a.fit_run is not None and a.ckpt_path is not None:
        p.error("--fit_run and --ckpt_path: give one")

    import shutil

    import lightning.pytorch as pl

    from embodied_aux.artifacts import PROBE_TASKS, PretrainedAgent
    from embodied_aux.decode.run import PHASES, run_decode
    from embodied_aux.decode.settings import DecodeSettings
    from embodied_aux.probe.run import ProbeSettings, run_probe
    from embodied_aux.wandb_mode import WandbTarget

    load_before = os.getloadavg()
    a.work.mkdir(parents=True, exist_ok=True)
    if a.fit_run is not None:
        from embodied_aux.probe.recorded import fit_run_checkpoint

        ckpt = fit_run_checkpoint(a.fit_run).resolve()
    else:
        ckpt = a.ckpt_path if a.ckpt_path is not None else _checkpoint(a.work / "model.ckpt")
    embed = True if a.embed else None

    class Clock(pl.Callback):
        def on_train_start(self, trainer: Any, module: Any) -> None:
            self.t0, self.c0 = time.perf_counter(), _cpu()

        def on_train_end(self, trainer: Any, module: Any) -> None:
            self.wall, self.cpu = time.perf_counter() - self.t0, _cpu() - self.c0

    curve_frames = [int(f) for f in a.study_curve_frames.split(",") if f.strip()]
    study_frames = a.study_probe_frames + sum(curve_frames)  # per task: the main probe and the curve points

    def timed_probe(task: str, end_to_end: bool) -> dict[str, Any]:
        clock = Clock()
        name = f"{'end_to_end' if end_to_end else 'probe'}-{task}"
        shutil.rmtree(a.work / name, ignore_errors=True)
        res = run_probe(None if end_to_end else PretrainedAgent.load(ckpt), a.data_root,
                        ProbeSettings(task=task, seed=0, max_frames=a.probe_frames, lr=a.probe_lr, max_frames_per_batch=a.probe_max_frames_per_batch,
                                      val_split=None, num_workers=0, accelerator="cpu", embed=embed, end_to_end=end_to_end),
                        out_dir=a.work / name, resume=False, callbacks=[clock], progress_bar=False)
        rate = res.frames / clock.cpu
        return {"frames": res.frames, "steps": res.steps, "train_cpu_s": round(clock.cpu, 2), "train_wall_s": round(clock.wall, 2),
                "frames_per_cpu_s": round(rate, 1),
                "extrapolated_train_cpu_s_at_study_budget": round(a.study_probe_frames / rate, 1),
                "extrapolated_train_cpu_s_with_curves": round(study_frames / rate, 1)}

    probe = {task: timed_probe(task, False) for task in PROBE_TASKS}
    end_to_end = {task: timed_probe(task, True) for task in PROBE_TASKS} if a.end_to_end else None

    # after the probes: the feature cache they read exists, so decoding is timed without building it
    from embodied_aux.data import validate

    settings = DecodeSettings(controls=tuple(c for c in a.controls.split(",") if c)).check()
    shutil.rmtree(a.work / "episodes", ignore_errors=True)  # the study's first job finds no episode cache

    def timed(name: str) -> tuple[Any, float, float]:
        shutil.rmtree(a.work / name, ignore_errors=True)  # a rerun must decode, not read the last run's result
        validate._CACHE.clear()  # a job's fresh process validates the dataset (unless the episode cache stands for it)
        c0, t0 = _cpu(), time.perf_counter()
        res = run_decode(PretrainedAgent.load(ckpt), a.data_root, a.work / name, settings, embed=embed, wandb=WandbTarget("disabled"),
                         log=lambda m: None, episode_cache=a.work / "episodes")
        return res, _cpu() - c0, time.perf_counter() - t0

    cold, cold_cpu, cold_wall = timed("decode-cold")
    dec, decode_cpu, decode_wall = timed("decode")
    phases = {k: dec.timings.get(f"cpu_{k}", 0.0) for k in PHASES}
    cold_phases = {k: cold.timings.get(f"cpu_{k}", 0.0) for k in PHASES}
    startup = _startup_cpu()
    compare = _compare(a.work / "decode" / "beliefs.npz", list(settings.tasks), settings.seed, settings.logistic_stride) if a.compare else None

    load_after = os.getloadavg()

    job_cpu = decode_cpu + startup
    probe_cpu_study = sum(v["extrapolated_train_cpu_s_at_study_budget"] for v in probe.values())
    decoded_steps = sum(n for per in dec.steps.values() for n in per.values())
    figures = {
        "decode_cpu_s": round(decode_cpu, 2),
        "decode_job_cpu_s": round(job_cpu, 2),
        "decode_cpu_s_per_step": round(decode_cpu / max(decoded_steps, 1), 6),
        "probe_frames_per_cpu_s": round(sum(v["frames"] for v in probe.values()) / sum(v["train_cpu_s"] for v in probe.values()), 1),
        "measured_here_decode_over_probe_train_cpu": round(decode_cpu / sum(v["train_cpu_s"] for v in probe.values()), 3),
        "extrapolated_probe_train_cpu_s_per_checkpoint": round(probe_cpu_study, 1),
        "extrapolated_decode_share_per_checkpoint": round(job_cpu / probe_cpu_study, 4),
        # the study's first job builds the episode cache (cold), every other one reads it
        "extrapolated_decode_share_of_study_probe_training": round(
            (cold_cpu + startup + job_cpu * (a.checkpoints + a.seeds - 1)) / (probe_cpu_study * a.checkpoints), 4),
    }
    if end_to_end is not None:
        # the whole study's probe training: every checkpoint's frozen probes at the main budget and at each curve
        # budget, and each seed's end-to-end probes at the same budgets (the study's upper-bound row)
        whole = (a.checkpoints * sum(v["extrapolated_train_cpu_s_with_curves"] for v in probe.values())
                 + a.seeds * sum(v["extrapolated_train_cpu_s_with_curves"] for v in end_to_end.values()))
        figures["extrapolated_probe_train_cpu_s_whole_study"] = round(whole, 1)
        figures["extrapolated_decode_share_of_whole_study_probe_training"] = round(
            (cold_cpu + startup + job_cpu * (a.checkpoints + a.seeds - 1)) / whole, 4)
    contended = max(load_before[0], load_after[0]) > (os.cpu_count() or 1)
    note = ("measured while other work ran on this machine (load average above its cores): wall times are inflated, "
            "CPU-seconds less so (shared caches)") if contended else ""
    record = make_record("bench_decode", sys.argv[1:] if argv is None else argv, {
        **figures,
        "load_average": {"before": [round(x, 2) for x in load_before], "after": [round(x, 2) for x in load_after]},
        "contended": contended, "data_root": str(a.data_root), "data_preset": _preset(a.data_root), "checkpoint": str(ckpt),
        "embed": a.embed,
        "study": {"probe_frames_per_task": a.study_probe_frames, "curve_frames_per_task": curve_frames, "checkpoints": a.checkpoints,
                  "seeds": a.seeds},
        "decode_cold": {"cpu_s": round(cold_cpu, 2), "wall_s": round(cold_wall, 2), "cpu_s_by_phase": cold_phases},
        "decode": {"cpu_s": round(decode_cpu, 2), "wall_s": round(decode_wall, 2), "cpu_s_by_phase": phases,
                   "job_startup_cpu_s": round(startup, 2), "timings": dec.timings, "controls": list(settings.controls),
                   "decoders": list(settings.decoders), "logistic_stride": settings.logistic_stride, "episodes": dec.episodes,
                   "steps": dec.steps},
        "probe": probe, **({"end_to_end": end_to_end} if end_to_end is not None else {}),
        **({"previous_solvers": compare} if compare is not None else {}),
        "extrapolated": ["probe.*.extrapolated_train_cpu_s_at_study_budget", "extrapolated_*: the probe's training CPU at the "
                         "study's budget from its frames per CPU-second on the short probe"]}, note=note)
    print(json.dumps({"decode_cpu_s_by_phase": phases, "decode_cold_cpu_s_by_phase": cold_phases, "decode_cold_cpu_s": round(cold_cpu, 2),
                      **figures, **({"previous_solvers": compare} if compare is not None else {})}, indent=1))
    if a.record is not None:
        print(f"record: {write_record(record, a.record or None)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
