"""What a finished run recorded about its probes, read by the commands that start from it.

``embodied-aux probe --fit_run=RUN`` and ``embodied-aux decode --fit_run=RUN`` read the
checkpoint a finished ``fit`` run's main probe froze (`fit_run_checkpoint`), so every point of a
learning curve and every decoding probe reads the same weights; ``embodied-aux evaluate
--source=RUN/run.json`` reads the final weights of one of the probes a run recorded
(`probe_checkpoint`), in a ``fit`` run's ``run.json`` (its ``probe`` summary) or an end-to-end
probe's ``probe.json``, so that a study plans the evaluation before the checkpoint exists.
Importable without torch or Lightning; every mistake is a one-line `UserError` naming the option.
"""
from __future__ import annotations

from pathlib import Path

from embodied_aux.artifacts import ProbeResult, ProbeSummary, read_json
from embodied_aux.errors import UserError

__all__ = ["fit_run_checkpoint", "probe_checkpoint", "probe_result", "recorded_summary"]


def fit_run_checkpoint(fit_run: str | Path) -> Path:
    """The checkpoint a finished ``fit`` run's main probe froze (``run.json``: its probe's
    ``checkpoint``, else ``best_checkpoint``), so every point of a curve probes the same weights."""
    run_json = Path(fit_run) / "run.json"
    data = read_json(run_json) if run_json.is_file() else None
    if not isinstance(data, dict) or data.get("status") != "finished":
        raise UserError(f"--fit_run: {run_json} does not say the fit run finished; run it first")
    probe = None if data.get("probe") is None else ProbeSummary.from_dict(data["probe"], where=f"{run_json} (probe)")
    probed, best = (probe.checkpoint if probe is not None else None), data.get("best_checkpoint")
    for path in (probed, best):
        if path and Path(path).is_file():
            return Path(path)
    raise UserError(f"--fit_run: {run_json} names no checkpoint on disk (probe checkpoint {probed!r}, best_checkpoint {best!r})")


def recorded_summary(source: str | Path) -> ProbeSummary:
    """Every probe a finished run recorded: ``run.json`` of a ``fit`` run (its ``probe`` summary) or
    ``probe.json`` of a probe job (a `ProbeSummary`)."""
    path = Path(source)
    if not path.is_file():
        raise UserError(f"--source: {path} does not exist (the run it belongs to has not finished)")
    data = read_json(path)
    if isinstance(data, dict) and data.get("schema") != ProbeSummary.SCHEMA and "probe" in data:  # run.json
        if data.get("probe") is None:
            raise UserError(f"--source: {path} records no probe results (the run was not probed)")
        return ProbeSummary.from_dict(data["probe"], where=f"{path} (probe)")
    return ProbeSummary.from_dict(data, where=str(path))


def probe_result(source: str | Path, task: str, seed: int) -> ProbeResult:
    """The (task, seed) probe result a finished run recorded (`recorded_summary`)."""
    summary = recorded_summary(source)
    for r in summary.results:
        if r.task == task and r.seed == seed:
            return r
    have = ", ".join(f"{r.task}/{r.seed}" for r in summary.results) or "none"
    raise UserError(f"--source: {source} has no {task} probe of seed {seed} (it has: {have})")


def probe_checkpoint(source: str | Path, task: str, seed: int) -> str:
    """The final weights (the ones its ``result.json`` reports) of the (task, seed) probe a
    finished run recorded (`probe_result`)."""
    r = probe_result(source, task, seed)
    if not r.checkpoint:
        raise UserError(f"--source: {source}: the {task} probe of seed {seed} records no checkpoint")
    return r.checkpoint
