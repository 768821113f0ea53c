"""Pipeline throughput from precomputed features: real ``fit`` vs the bench step, the loader alone, the probe.

One run, same data, same settings (``configs/pretrain_small.yaml``: imitation, 2,048-frame batches,
the config's loader workers (auto: in-process on two cores), W&B offline, logging every 10 steps), and prints:

1. the feature cache: embedding rate and bytes per frame on disk (frames vs float16 features);
2. the loader alone (``TrajectoryDataModule.train_dataloader``, the fit's workers): frames/s;
3. the bench step: `PretrainModule` forward + backward + AdamW over the fit's own first batches
   (the loader's epoch 0, held in memory), timed right before and right after the fit;
4. real ``fit`` through the CLI (Lightning loop, loader, logging) from the features, and from the
   frames (the backbone on the fly) for comparison: frames/s between the end of a warm-up step and
   the end of the last step, so loader waits and logging count;
5. the probe's training loop (``run_probe``, in-process loading as the study runs it) on both
   tasks, from the frames and from the checkpoint's cached features (the default).

The data is a subset of ``small`` (``make-data --preset small --houses 10``, made once in --workdir)
unless --data points at a frame dataset. Nothing under --workdir is deleted unless --clean.

    python benchmarks/bench_pipeline.py [--data DIR] [--steps 30] [--channels 128] [--workdir /tmp/bench-pipeline] [--clean]
        [--record [PATH]]

``--record`` writes the run's record (`records`): ``figures`` holds ``loader_frames_per_s``,
``bench_step_frames_per_s`` (and ``_before_fit``/``_after_fit``), ``fit_frames_per_s`` and
``fit_share_of_bench``, ``fit_one_worker_frames_per_s`` and its share (two cores or fewer),
``fit_from_frames_frames_per_s``, ``features_over_frames`` and ``probe.TASK.frames_per_s`` /
``features_per_s``, what docs/performance.md renders.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

import torch
from lightning.pytorch.callbacks import Callback

from embodied_aux.cpu_memory import configure_cpu_memory
from embodied_aux.cpus import usable_cpus
from embodied_aux.data.datamodule import auto_workers

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from records import Recording, add_record_option, recording  # noqa: E402

#: untimed steps at the start of every timed loop (fit, bench step, probe): the allocator and caches warm up
WARMUP = 3


class StepTimer(Callback):
    """Wall time and real frames from the end of step ``warmup`` to the end of the last step."""

    def __init__(self, warmup: int = WARMUP) -> None:
        self.warmup = warmup
        self.t0: float | None = None
        self.t1: float | None = None
        self.cpu0 = self.cpu1 = 0.0
        self.frames = 0
        self.steps = 0
        self._seen = 0
        self.keys: list[list[str]] = []  # the episodes of every timed batch, to check what was timed

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:  # type: ignore[no-untyped-def]
        self._seen += 1
        now = time.perf_counter()
        if self._seen == self.warmup:
            self.t0, self.cpu0 = now, time.process_time()
        elif self._seen > self.warmup:
            self.frames += int(batch.num_frames)
            self.steps += 1
            self.keys.append(list(batch.keys))
            self.t1, self.cpu1 = now, time.process_time()

    @property
    def rate(self) -> float:
        return self.frames / (self.t1 - self.t0) if self.t0 and self.t1 else float("nan")

    @property
    def cpu_rate(self) -> float:
        """Frames per CPU-second of the training process (all its threads; loader workers excluded)."""
        return self.frames / (self.cpu1 - self.cpu0) if self.cpu1 > self.cpu0 else float("nan")


def cpu_seconds() -> float:
    """CPU time of this process and its reaped children (loader workers are reaped after each epoch)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def du(path: Path, pattern: str = "*.tar") -> int:
    return sum(p.stat().st_size for p in path.glob(pattern))


def frames_in(root: Path) -> int:
    info = json.loads((root / "dataset.json").read_text())
    return sum(int(c.get("frames", 0)) for c in info["counts"].values())


def loader_rate(root: Path, frames_per_batch: int, workers: int, batches: int) -> tuple[float, float, list]:
    """The loader alone (the fit's data module: same tasks, batch size, seed and epoch length) and
    the batches of its first epoch: the very batches ``fit`` trains on first, in its order.

    Two passes over that epoch, each from a fresh data module: the first reads the shards into the
    page cache (and keeps the batches), the second is timed, so the loader is measured on the data
    the fit then reads, warm as the fit finds it (a later epoch would read other, colder episodes).
    """
    from embodied_aux.data.datamodule import TrajectoryDataModule

    kept: list = []
    for timed in (False, True):
        dm = TrajectoryDataModule(str(root), tasks="explore", max_frames_per_batch=frames_per_batch, num_workers=workers,
                                  batches_per_epoch=batches)
        dm.setup("fit")
        n, t, cpu = 0, time.perf_counter(), cpu_seconds()
        for b in dm.train_dataloader():
            n += b.num_frames
            if not timed:
                kept.append(b)
        rate, cpu_rate = n / (time.perf_counter() - t), n / (cpu_seconds() - cpu)
    return rate, cpu_rate, kept


def bench_step_rate(batches: list, backbone: str, backbone_args: dict, warmup: int = WARMUP) -> tuple[float, float]:
    """The bench step over ``batches`` in order, held in memory: ``warmup`` untimed steps, then all
    real frames of the rest over their time (wall and this process's CPU), as `StepTimer` counts a fit.

    On the fit's own batches, so "fit / bench step" compares the same work: batches differ by up
    to a third in frames/s (episode count, padding), and one batch would set the bar by its shape.
    """
    from embodied_aux.benchmarking import pretrain_step, time_steps
    from embodied_aux.pretrain import PretrainModule

    if len(batches) <= warmup:
        raise ValueError(f"bench_step_rate: {len(batches)} batches, need more than warmup={warmup}")
    torch.manual_seed(0)
    module = PretrainModule(loss_name="imitation", backbone=backbone, backbone_args=backbone_args, lr=5e-4).train()
    timing = time_steps(pretrain_step(module), batches, warmup=warmup)
    return timing.frames_per_s, timing.frames_per_cpu_s


def fit_rate(root: Path, run: Path, steps: int, backbone: str | None, channels: int,
             extra: tuple[str, ...] = ()) -> tuple[float, float, Path, list[list[str]]]:
    from embodied_aux.training_cli import run_lightning_cli

    argv = ["fit", f"--config={REPO / 'configs' / 'pretrain_small.yaml'}", f"--data.root={root}",
            f"--trainer.default_root_dir={run}", f"--trainer.max_steps={steps + WARMUP}", "--probe.enabled=false",
            "--trainer.limit_val_batches=0", "--trainer.enable_progress_bar=false", "--trainer.enable_model_summary=false",
            "--budget.max_frames=1000000000", "--trainer.callbacks+=__main__.StepTimer",
            # one epoch holds every timed step, as on `small` (~110 batches an epoch): on a subset an
            # epoch is a few batches, and each restart of the loader worker would be timed with them
            f"--data.batches_per_epoch={steps + WARMUP}",
            "--model.backbone=null" if backbone is None else f"--model.backbone={backbone}"]
    if backbone is not None:
        argv.append(f"--model.backbone_args={{channels: {channels}, seed: 0}}")
    cli = run_lightning_cli([*argv, *extra])
    timer = next(c for c in cli.trainer.callbacks if type(c).__name__ == "StepTimer")
    return timer.rate, timer.cpu_rate, Path(cli.trainer.checkpoint_callback.last_model_path), timer.keys


def probe_rate(ckpt: Path, root: Path, out: Path, frames: int, workers: int, embed: bool | None, task: str = "objectnav") -> float:
    from embodied_aux.artifacts import PretrainedAgent
    from embodied_aux.probe.run import ProbeSettings, run_probe

    timer = StepTimer()
    run_probe(PretrainedAgent.load(ckpt), root, ProbeSettings(task=task, seed=0, max_frames=frames, num_workers=workers, val_split=None, accelerator="cpu", embed=embed), out_dir=out, callbacks=[timer], resume=False, progress_bar=False)
    return timer.rate


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=None, help="a frame dataset (default: a small subset made in --workdir)")
    ap.add_argument("--workdir", type=Path, default=Path(tempfile.gettempdir()) / "bench-pipeline")
    ap.add_argument("--houses", type=int, default=10, help="houses of the generated subset of 'small'")
    ap.add_argument("--steps", type=int, default=30, help="timed steps of each fit")
    ap.add_argument("--channels", type=int, default=128)
    ap.add_argument("--frames", type=int, default=2048, help="frames per batch (the config's)")
    ap.add_argument("--workers", type=int, default=None, help="loader workers (default: the config's, auto_workers)")
    ap.add_argument("--probe-frames", type=int, default=30_000)
    ap.add_argument("--clean", action="store_true", help="delete --workdir at the end")
    add_record_option(ap)
    args = ap.parse_args(argv)
    memory = configure_cpu_memory()  # as the embodied-aux command does (embodied_aux.cpu_memory)
    os.environ.setdefault("WANDB_MODE", "offline")
    os.environ.setdefault("WANDB_SILENT", "true")
    with recording("bench_pipeline", argv, args.record) as rec:
        _run(args, memory, rec)
    return 0


def _run(args: argparse.Namespace, memory: object, rec: Recording) -> None:
    f = rec.figures

    args.workdir.mkdir(parents=True, exist_ok=True)
    data = args.data
    if data is None:
        data = args.workdir / "data"
        if not (data / "dataset.json").exists():
            from embodied_aux.sim.cli import make_data_main

            make_data_main(["--preset", "small", "--houses", str(args.houses), "--out", str(data), "--workers", "1", "--progress=false"])
    from embodied_aux.backbones.cache import ensure_feature_cache, feature_cache_path, is_finished_cache

    bb_args = {"channels": args.channels, "seed": 0}
    built = not is_finished_cache(feature_cache_path(data, "random_conv", bb_args))
    t = time.perf_counter()
    feats = ensure_feature_cache(data, "random_conv", bb_args, progress=False, log=None)
    embed_s = time.perf_counter() - t
    n_frames = frames_in(data)
    print(f"threads={torch.get_num_threads()} {memory} cpus={os.cpu_count()} data={data} ({n_frames:,} frames, all splits)")
    print(f"cache: frames {du(data) / n_frames / 1e3:.2f} KB/frame on disk, features {du(feats) / n_frames / 1e3:.2f} KB/frame "
          f"(C={args.channels}, float16); " + (f"embedded at {n_frames / embed_s:,.0f} frames/s ({embed_s:.0f} s)" if built else "reused"))

    workers = auto_workers() if args.workers is None else args.workers
    loader, loader_cpu, batches = loader_rate(feats, args.frames, workers, batches=args.steps + WARMUP)
    print(f"loader alone (features, {workers} worker(s)): {loader:,.0f} frames/s; {loader_cpu:,.0f} frames per CPU-second")
    f.update({"data": str(data), "frames": n_frames, "workers": workers, "loader_frames_per_s": round(loader),
              "loader_frames_per_cpu_s": round(loader_cpu)})
    runs = args.workdir / "runs"
    shutil.rmtree(runs, ignore_errors=True)
    # the bench step on the fit's own batches, right before and right after the fit: the machine's
    # speed drifts by a third within minutes, so the fit is compared with the mean of the two
    before, before_cpu = bench_step_rate(batches, "precomputed", {"channels": args.channels})
    fit_feat, fit_cpu, ckpt_feat, fit_keys = fit_rate(feats, runs / "features", args.steps, None, args.channels, (f"--data.num_workers={workers}",))
    after, after_cpu = bench_step_rate(batches, "precomputed", {"channels": args.channels})
    step_feat, step_cpu = (before + after) / 2, (before_cpu + after_cpu) / 2
    same = "the fit's" if fit_keys == [list(b.keys) for b in batches[WARMUP:]] else "NOT the fit's (its data module differs)"
    print(f"bench step (features, imitation, {len(batches) - WARMUP} batches held in memory, {same} timed ones): {step_feat:,.0f} frames/s "
          f"(before the fit {before:,.0f}, after it {after:,.0f}); {step_cpu:,.0f} frames per CPU-second")
    print(f"fit (features, --model.backbone=null, {workers} loader worker(s)): {fit_feat:,.0f} frames/s = {fit_feat / step_feat:.0%} of the bench step "
          f"({fit_feat / max(before, after):.0%} of the faster of the two; {fit_cpu / step_cpu:.0%} in frames per CPU-second of the training "
          f"process); loader alone = {loader / fit_feat:.1f}x the fit in frames/s, {loader_cpu / fit_cpu:.1f}x in frames per CPU-second "
          f"({fit_cpu:,.0f} for the training process)")
    f.update({"bench_step_frames_per_s": round(step_feat), "bench_step_before_fit": round(before), "bench_step_after_fit": round(after),
              "fit_frames_per_s": round(fit_feat), "fit_share_of_bench": round(fit_feat / step_feat, 3),
              "fit_share_of_faster_bench": round(fit_feat / max(before, after), 3), "fit_cpu_share_of_bench": round(fit_cpu / step_cpu, 3)})
    if workers == 0:  # the other choice, for comparison
        fit_w1, *_ = fit_rate(feats, runs / "features-1worker", args.steps, None, args.channels, ("--data.num_workers=1",))
        print(f"fit with one loader worker instead: {fit_w1:,.0f} frames/s = {fit_w1 / step_feat:.0%} of the bench step")
        f.update({"fit_one_worker_frames_per_s": round(fit_w1), "fit_one_worker_share_of_bench": round(fit_w1 / step_feat, 3)})
    elif usable_cpus() <= 2 * workers:
        # On a machine with no core to spare, the loader worker and the training threads share the
        # cores, and the ratio above measures that contention as much as the loop. With one
        # training thread the worker has a core of its own: the ratio is then the loop's overhead.
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        step1, _ = bench_step_rate(batches, "precomputed", {"channels": args.channels})
        fit1, *_ = fit_rate(feats, runs / "features-1thread", args.steps, None, args.channels, (f"--data.num_workers={workers}",))
        torch.set_num_threads(threads)
        print(f"with one training thread (a core left for the loader worker): bench step {step1:,.0f} frames/s, "
              f"fit {fit1:,.0f} frames/s = {fit1 / step1:.0%} of the bench step")
        f.update({"one_thread_bench_step_frames_per_s": round(step1), "one_thread_fit_frames_per_s": round(fit1)})
    fit_frames, _, ckpt_frames, _ = fit_rate(data, runs / "frames", args.steps, "random_conv", args.channels)
    print(f"fit (frames, random_conv on the fly): {fit_frames:,.0f} frames/s; features are {fit_feat / fit_frames:.2f}x")
    f.update({"fit_from_frames_frames_per_s": round(fit_frames), "features_over_frames": round(fit_feat / fit_frames, 3)})
    saved = 1 / fit_frames - 1 / fit_feat
    if built and saved > 0:
        print(f"embedding once pays for itself after {embed_s / saved:,.0f} training frames "
              f"({embed_s / saved / n_frames:.1f} passes over every frame of every split)")

    for task in ("objectnav", "leave_and_return"):
        p_frames = probe_rate(ckpt_frames, data, runs / f"probe-{task}-frames", args.probe_frames, 0, False, task)
        print(f"probe train ({task}, frames, num_workers=0): {p_frames:,.0f} frames/s")
        p_feat = probe_rate(ckpt_feat, data, runs / f"probe-{task}-features", args.probe_frames, 0, None, task)
        print(f"probe train ({task}, the checkpoint's cached features, num_workers=0): {p_feat:,.0f} frames/s = {p_feat / p_frames:.2f}x")
        f.setdefault("probe", {})[task] = {"frames_per_s": round(p_frames), "features_per_s": round(p_feat)}
    if args.clean:
        shutil.rmtree(args.workdir, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main())
