"""Where one study job's CPU time goes: start-up, training loops, evaluation passes, checkpoints, loading.

    OMP_NUM_THREADS=1 python benchmarks/profile_job.py embodied_aux fit --config=RUN/run.yaml
    OMP_NUM_THREADS=1 python benchmarks/profile_job.py embodied_aux probe --config=RUN/end_to_end.yaml --end_to_end=true ...
    OMP_NUM_THREADS=1 python benchmarks/profile_job.py --record[=PATH] embodied_aux fit ...

Runs the job's command in this process with Lightning's loops and the project's loaders wrapped,
and prints at exit one ``PHASES`` line per phase: CPU-seconds of this process (every thread;
``time.process_time``), nested phases under their parents (``Trainer.fit/fit_loop/eval:validate``:
pretraining's val pass each epoch). ``startup`` is everything before the command's ``main`` (the
imports). One thread keeps the figures about work: two threads of a busy machine spin-wait for
each other and inflate every phase alike. cProfile would multiply the imports' cost several times.
``--record`` (before the module; ``--record=PATH`` to choose the file) also writes the phases as a
record (`records`): ``figures.cpu_s`` maps each phase (and ``total``) to its CPU-seconds.
"""
from __future__ import annotations

import atexit
import collections
import functools
import resource
import runpy
import sys
import time
from pathlib import Path
from typing import Any, Callable

sys.path.insert(0, str(Path(__file__).resolve().parent))
from records import make_record, write_record  # noqa: E402

T: dict[str, float] = collections.defaultdict(float)
N: collections.Counter[str] = collections.Counter()
STACK: list[str] = []
START = time.process_time()
RECORD: list[str] = []  # the --record target ("" for the default place), when asked for


def wrap(obj: Any, name: str, label: str | Callable[[Any], str], gen: bool = False) -> None:
    """Time ``obj.name`` (a method; ``gen``: a generator method, timed while it runs) under ``label``."""
    f = getattr(obj, name)

    def key(self: Any) -> str:
        return "/".join([*STACK, label(self) if callable(label) else label])

    if gen:
        @functools.wraps(f)
        def timed_gen(self: Any, *a: Any, **k: Any) -> Any:
            g, kk = f(self, *a, **k), key(self)
            while True:
                c = time.process_time()
                try:
                    x = next(g)
                except StopIteration:
                    T[kk] += time.process_time() - c
                    return
                T[kk] += time.process_time() - c
                N[kk] += 1
                yield x

        setattr(obj, name, timed_gen)
        return

    @functools.wraps(f)
    def timed(self: Any, *a: Any, **k: Any) -> Any:
        kk = key(self)
        STACK.append(kk.rsplit("/", 1)[-1])
        c = time.process_time()
        try:
            return f(self, *a, **k)
        finally:
            STACK.pop()
            T[kk] += time.process_time() - c
            N[kk] += 1

    setattr(obj, name, timed)


def report() -> None:
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    print(f"PHASES total {me.ru_utime + me.ru_stime:.1f} CPU-s (children reaped {kids.ru_utime + kids.ru_stime:.1f})", file=sys.stderr)
    for k in sorted(T):
        print(f"PHASES {k:<70} {T[k]:8.2f}  x{N[k]}", file=sys.stderr)
    if RECORD:
        cpu = {"total": round(me.ru_utime + me.ru_stime, 2), **{k: round(T[k], 2) for k in sorted(T)}}
        record = make_record("profile_job", RECORD[1:], {"cpu_s": cpu, "calls": dict(N)})
        print(f"record: {write_record(record, RECORD[0] or None)}", file=sys.stderr)


def main() -> None:
    if len(sys.argv) > 1 and (sys.argv[1] == "--record" or sys.argv[1].startswith("--record=")):
        target = sys.argv.pop(1).partition("=")[2]
        RECORD[:] = [target, *sys.argv[1:]]
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    import embodied_aux.cli as cli

    atexit.register(report)
    run_main = cli.main

    def started(*a: Any, **k: Any) -> Any:
        T["startup"] = time.process_time() - START
        return run_main(*a, **k)

    cli.main = started
    from lightning.pytorch.loops import evaluation_loop, fit_loop
    from lightning.pytorch.trainer import trainer

    import embodied_aux.data.datamodule as dm
    import embodied_aux.probe.callback as callback
    import embodied_aux.probe.run as probe_run

    wrap(evaluation_loop._EvaluationLoop, "run", lambda loop: f"eval:{loop.trainer.state.stage.value}")
    wrap(fit_loop._FitLoop, "run", "fit_loop")
    wrap(trainer.Trainer, "save_checkpoint", "save_checkpoint")
    wrap(trainer.Trainer, "fit", "Trainer.fit")
    wrap(dm.TrajectoryDataModule, "setup", "dm.setup")
    wrap(dm.TrainStream, "__iter__", "load:train", gen=True)
    wrap(dm.PlannedStream, "__iter__", "load:planned", gen=True)
    wrap(callback.FreezeAndProbe, "on_fit_end", "FreezeAndProbe")
    run_probe = probe_run.run_probe

    def timed_probe(*a: Any, **k: Any) -> Any:
        kk = "/".join([*STACK, "run_probe"])
        STACK.append("run_probe")
        c = time.process_time()
        try:
            return run_probe(*a, **k)
        finally:
            STACK.pop()
            T[kk] += time.process_time() - c

    probe_run.run_probe = callback.run_probe = timed_probe  # type: ignore[assignment]
    mod, *args = sys.argv[1:]
    sys.argv = [mod, *args]
    runpy.run_module(mod, run_name="__main__")


if __name__ == "__main__":
    main()
