"""Speed of every installed pretraining objective: alone against AllenAct's, and as a training step against imitation's.

Two tables, both measured in this one run (only same-run ratios mean anything on a shared machine),
and the ratios the issue sets targets for:

1. *Objective alone*: the objective's forward + backward on fixed leaf tensors O [N, 1568] and
   B [N, 512] (N = ``--frames`` real steps in episodes of ~``--episode-len`` steps), beside
   AllenAct 0.5.4's counterpart (``InverseDynamicsLoss``, ``TemporalDistanceLoss``,
   ``CPCA{k}Loss``, ``CPCA{k}SoftMaxLoss``) on the same sizes (T x N envs = ``--frames``, masks
   giving ~``--episode-len``-step episodes), when ``allenact`` is importable. A goal-supplying
   objective's ``goal()`` is included: its goal is back-propagated with a fixed random gradient,
   as the agent's goal fusion would.
2. *Training step*: one full ``PretrainModule`` step from precomputed features (C = ``--channels``):
   agent forward, objective, backward, AdamW step; the median relative to ``imitation``'s step on
   the same batch, and frames per second.

3. *Anchor sampling* (``--anchor-fractions 0.5,0.25``): every objective with an
   ``anchor_fraction`` argument also runs its training step at each fraction, in the same rounds;
   the table gives full / sampled per round (median and range), the FLOP ratio, and how many times
   the full objective's frames the sampled one trains in the same CPU time (the ratio of medians):
   the figure a study uses to compare the two at equal CPU time.

4. *Targets*, from the two tables: ``hindsight_traj``'s step <= 1.5x
   imitation's; ``cpca`` and ``cpca_softmax`` at every horizon >= 2x faster than AllenAct's
   counterpart, and ``cpca`` at horizon 16 <= 2x imitation's step; every other objective >= 2x
   AllenAct's counterpart where one exists and <= 1.3x imitation's step. Each line says
   whether it is met; a ratio whose inputs were not measured is skipped.

Every call's matmul FLOPs are counted too (one untimed call after the rounds) against the best
matmul rate of the run (``embodied_aux.benchmarking``, sampled every round): "%peak" is how near that rate a
call runs, "GFLOP x imitation" the step ratio two equally efficient steps would have, and each
target line says how near the peak our call would have to run to meet it. Over 100 % means no
implementation of the same arithmetic meets it on this machine: the figure to read before tuning.

Repeats are interleaved (every configuration once, then again), so load on the machine spreads
over all of them alike; beside each AllenAct ratio of medians, the median and range of the
per-round ratios (ours and AllenAct's ran back to back in each round) show how far the machine
moved it within the run. AllenAct is never a dependency: install it into a folder of its own
without its pins and put it on the path (``../shared/bench/allenact/README.md``)::

    .venv/bin/python -m pip install --no-deps --target /tmp/allenact-pkgs allenact==0.5.4
    PYTHONPATH=/tmp/allenact-pkgs .venv/bin/python benchmarks/bench_losses.py

Its model code imports ``gym`` (and ``attr``/``scipy`` names it never uses on these paths); the
stand-ins in ``fake_gym.py`` (``--allenact-shim``, default ``$EMBODIED_AUX_ALLENACT_SHIM`` or
``../shared/bench/allenact/fake_gym.py``) are installed only while AllenAct is imported.

    python benchmarks/bench_losses.py [--frames 1024] [--episode-len 50] [--channels 128] [--repeats 5]
        [--horizons 4,16] [--only cpca,hindsight_traj] [--skip-step] [--skip-alone] [--threads N] [--clock wall|cpu]
        [--anchor-fractions 0.5,0.25]

On a machine shared with other jobs, ``--threads 1 --clock cpu`` times this process's CPU seconds,
which time spent waiting for a core does not inflate (memory-bandwidth contention still does).

``--record [PATH]`` writes the run's record (`records`); its ``figures`` hold ``peak_gflops``,
``alone`` (per objective ``label``, ``ours_ms``, ``gflop``, ``allenact_ms``, ``allenact_gflop``),
``step`` (``label``, ``ms``, ``x_imitation``, ``frames_per_s``, ``gflop``, ``share_of_peak``,
``gflop_x_imitation``), ``anchors`` (the anchor-sampling rows), ``targets`` (``what``, ``value``,
``bound``, ``at_most``, ``met``, ``needed``, ``running``) and ``other_steps_x_imitation`` (the range
of the step ratios whose target is the common <= 1.3x, ``pbl``'s aside).
"""
from __future__ import annotations

import argparse
import importlib.util
import inspect
import os
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import torch

from embodied_aux.benchmarking import MatmulPeak, format_ratios, interleaved_times, matmul_flops, round_ratios
from embodied_aux.cpu_memory import configure_cpu_memory
from embodied_aux.data.batch import PAD_ACTION, TrajectoryBatch
from embodied_aux.data.schema import DONE
from embodied_aux.losses import AgentDims
from embodied_aux.losses.registry import load_all
from embodied_aux.models import PREV_ACTION_EMBED, AgentOutput
from embodied_aux.pretrain import PretrainModule

sys.path.insert(0, str(Path(__file__).resolve().parent))
from records import Recording, add_record_option, recording  # noqa: E402

OBS_DIM, HIDDEN = 1568, 512
#: objectives that take a horizon; each runs at every ``--horizons`` value
HORIZON_OBJECTIVES = ("cpca", "cpca_softmax")
#: AllenAct's action space in its own benchmark (``time_allenact.py``): the six move actions
ALLENACT_ACTIONS = 6
SKIPPED = "AllenAct not importable: ratios vs AllenAct skipped"


def fixed_batch(frames: int, episode_len: int, channels: int, seed: int = 0) -> TrajectoryBatch:
    """Episodes of lengths uniform in [L/2, 3L/2] (one of length 1) totalling ``frames`` frames."""
    gen = torch.Generator().manual_seed(seed)
    lengths = [1]
    while sum(lengths) < frames:
        n = int(torch.randint(episode_len // 2, episode_len * 3 // 2 + 1, (1,), generator=gen))
        lengths.append(min(n, frames - sum(lengths)))
    lengths_t = torch.tensor(lengths)
    b, t = len(lengths), int(lengths_t.max())
    mask = torch.arange(t)[None, :] < lengths_t[:, None]
    actions = torch.randint(0, DONE, (b, t), generator=gen)
    actions[torch.arange(b), lengths_t - 1] = DONE
    features = torch.relu(torch.randn(b, t, channels, 7, 7, generator=gen)) * mask[:, :, None, None, None]
    return TrajectoryBatch(actions=actions.masked_fill(~mask, PAD_ACTION), lengths=lengths_t, mask=mask, features=features)


@dataclass
class Config:
    """One objective with its arguments, and what to call it in the tables."""

    name: str
    kwargs: dict[str, Any] = field(default_factory=dict)

    @property
    def label(self) -> str:
        return self.name + "".join(f" {k}={v}" for k, v in self.kwargs.items())


# -- the objective alone --------------------------------------------------------------------------------
def alone_fn(cls: type, cfg: Config, batch: TrajectoryBatch) -> Callable[[int], None]:
    """Forward + backward of the objective on leaf O and B (and its goal, when it supplies one)."""
    torch.manual_seed(0)
    loss = cls(**cfg.kwargs)
    loss.build(AgentDims(feature_channels=batch.features.shape[2], obs_dim=OBS_DIM, belief_dim=HIDDEN))
    gen = torch.Generator().manual_seed(1)
    mask = batch.mask[:, :, None]
    obs0 = torch.relu(torch.randn(*batch.mask.shape, 32, 7, 7, generator=gen)) * mask[..., None, None]
    beliefs0 = torch.tanh(torch.randn(*batch.mask.shape, HIDDEN, generator=gen)) * mask
    goal_grad = torch.randn(*batch.mask.shape, max(loss.goal_dim, 1), generator=gen)

    def run(i: int) -> None:
        loss.zero_grad(set_to_none=True)
        generator = torch.Generator().manual_seed(i)
        obs, beliefs = obs0.clone().requires_grad_(), beliefs0.clone().requires_grad_()
        goal, info = (loss.goal(obs, batch.mask, batch, generator) if loss.goal_dim else (None, {}))
        out = AgentOutput(features=batch.features, obs=obs, fused_obs=obs, beliefs=beliefs, lengths=batch.lengths,
                          mask=batch.mask, goal=goal, goal_info=info)
        total = loss(out, batch, generator)["loss"]
        if goal is not None:
            total = total + (goal * goal_grad).sum()
        total.backward()

    return run


def import_allenact(shim: Path | None) -> tuple[Any, Any] | None:
    """AllenAct's ``losses`` module and ``AuxiliaryModel``, or None when ``allenact`` is not importable.

    The shim's stand-ins for gym/attr/scipy live in ``sys.modules`` only during the import, so no
    other code in this process ever sees them.
    """
    if importlib.util.find_spec("allenact") is None:
        return None
    stubbed = ("gym", "gym.spaces", "gym.spaces.dict", "attr", "scipy", "scipy.special")
    saved = {name: sys.modules.get(name) for name in stubbed}
    try:
        if shim is not None and shim.is_file() and importlib.util.find_spec("gym") is None:
            spec = importlib.util.spec_from_file_location("_allenact_shim", shim)
            assert spec is not None and spec.loader is not None
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
            module.install()
        from allenact.embodiedai.aux_losses import losses as allenact_losses
        from allenact.embodiedai.models.aux_models import AuxiliaryModel
    except Exception as exc:  # a broken or partial install: say so, measure the rest
        print(f"# allenact found but not importable ({type(exc).__name__}: {exc}); pass --allenact-shim", file=sys.stderr)
        return None
    finally:
        for name, module in saved.items():
            if module is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = module
    return allenact_losses, AuxiliaryModel


def allenact_spec(cfg: Config) -> tuple[str, dict[str, int]] | None:
    """AllenAct's loss class name and arguments for one of our objectives, or None when it has none."""
    k = int(cfg.kwargs.get("horizon", 4))
    return {"inv_dyn": ("InverseDynamicsLoss", {}), "temp_dist": ("TemporalDistanceLoss", {}),
            "cpca": ("CPCALoss", {"planning_steps": k}), "cpca_softmax": ("CPCASoftMaxLoss", {"planning_steps": k})}.get(cfg.name)


def allenact_counterpart(losses: Any, cfg: Config) -> Any | None:
    """AllenAct's loss for one of our objectives, or None when it has none."""
    spec = allenact_spec(cfg)
    return None if spec is None else getattr(losses, spec[0])(**spec[1])


def allenact_fn(losses: Any, aux_model_cls: Any, cfg: Config, frames: int, episode_len: int) -> Callable[[int], None] | None:
    """AllenAct's counterpart, forward + backward on T x N = ``frames`` synthetic steps (its benchmark's inputs)."""
    loss = allenact_counterpart(losses, cfg)
    if loss is None:
        return None
    envs = 8
    steps = frames // envs
    gen = torch.Generator().manual_seed(0)
    obs0 = torch.randn(steps, envs, OBS_DIM, generator=gen)
    beliefs0 = torch.randn(steps, envs, HIDDEN, generator=gen)
    actions = torch.randint(0, ALLENACT_ACTIONS, (steps, envs), generator=gen)
    masks = (torch.rand(steps, envs, 1, generator=gen) > 1 / episode_len).float()
    masks[0] = 0
    torch.manual_seed(0)
    aux = aux_model_cls(loss.UUID, ALLENACT_ACTIONS, OBS_DIM, HIDDEN, action_embed_size=6)

    def run(i: int) -> None:
        aux.zero_grad(set_to_none=True)
        obs, beliefs = obs0.clone().requires_grad_(), beliefs0.clone().requires_grad_()
        value, _ = loss.get_aux_loss(aux_model=aux, observations={}, obs_embeds=obs, actions=actions, beliefs=beliefs, masks=masks)
        value.backward()

    return run


# -- the targets -----------------------------------------------------------------------------------------
#: the step that every other step is measured against
BASELINE = "imitation"
#: objectives with targets of their own (every other objective: <= OTHER_STEP x imitation, >= 2x AllenAct)
TRAJ_STEP, CPCA16_STEP, OTHER_STEP, VS_ALLENACT = 1.5, 2.0, 1.3, 2.0


@dataclass
class Target:
    """One ratio the issue names: its value (None when not measured), the bound, which way it points,
    and how close to the matmul peak our side would have to run to meet it.

    ``needed``: our side's matmul floor (``embodied_aux.benchmarking``) over the time the bound
    allows it; above 1 no implementation of the same arithmetic meets the target on this machine.
    ``running``: the floor over our side's measured time, the fraction of the peak it runs at now.
    """

    what: str
    value: float | None
    bound: float
    at_most: bool
    needed: float | None = None
    running: float | None = None

    @property
    def met(self) -> bool | None:
        if self.value is None:
            return None
        return self.value <= self.bound if self.at_most else self.value >= self.bound

    def line(self) -> str:
        sign = "<=" if self.at_most else ">="
        value = "not measured" if self.value is None else f"{self.value:.2f}x"
        verdict = {True: "met", False: "NOT MET", None: "skipped"}[self.met]
        reach = ""
        if self.needed is not None:
            now = "" if self.running is None else f", runs at {self.running:.0%}"
            reach = f"  needs {self.needed:.0%} of the matmul peak{now}" + ("  OUT OF REACH" if self.needed > 1 else "")
        bound = f"(target {sign} {self.bound:g}x)"
        return f"{self.what:<40} {value:>13}  {bound:<17} {verdict:<7}{reach}"


def targets(configs: list[Config], alone: dict[str, float], allenact: dict[str, float], step: dict[str, float],
            alone_floor: dict[str, float] | None = None, step_floor: dict[str, float] | None = None) -> list[Target]:
    """The ratios of issue #14 item 2 from the measured medians (seconds, keyed by ``Config.label``).

    ``alone``/``allenact``: the objective alone, ours and AllenAct's counterpart; ``step``: the
    training steps, ``BASELINE``'s included. A ratio whose inputs are missing is None.
    ``alone_floor``/``step_floor``: our side's matmul floors (seconds at the matmul peak), from
    which each target's ``needed`` fraction of the peak follows: a step bound allows ``bound x``
    imitation's measured step, an AllenAct bound ``1 / bound`` of AllenAct's measured time.

    >>> cfgs = [Config("cpca", {"horizon": 16}), Config("inv_dyn")]
    >>> rows = targets(cfgs, {"cpca horizon=16": 1.0, "inv_dyn": 0.1}, {"cpca horizon=16": 2.5},
    ...                {"imitation": 1.0, "cpca horizon=16": 2.2, "inv_dyn": 1.1}, step_floor={"cpca horizon=16": 2.4})
    >>> [(r.what, r.met) for r in rows]  # doctest: +NORMALIZE_WHITESPACE
    [('cpca horizon=16: AllenAct / ours', True), ('cpca horizon=16: step / imitation', False),
     ('inv_dyn: step / imitation', True), ('inv_dyn: AllenAct / ours', None)]
    >>> rows[1].needed, rows[1].line().endswith("OUT OF REACH")  # 2.4 s at the peak, 2 x 1.0 s allowed
    (1.2, True)
    """
    base = step.get(BASELINE)
    alone_floor, step_floor = alone_floor or {}, step_floor or {}

    def step_target(label: str, bound: float) -> Target:
        value = step[label] / base if base and label in step else None
        floor = step_floor.get(label)
        needed = floor / (bound * base) if floor is not None and base else None
        running = floor / step[label] if floor is not None and label in step else None
        return Target(f"{label}: step / {BASELINE}", value, bound, at_most=True, needed=needed, running=running)

    def allenact_target(label: str) -> Target:
        value = allenact[label] / alone[label] if label in allenact and label in alone else None
        floor = alone_floor.get(label)
        needed = floor / (allenact[label] / VS_ALLENACT) if floor is not None and label in allenact else None
        running = floor / alone[label] if floor is not None and label in alone else None
        return Target(f"{label}: AllenAct / ours", value, VS_ALLENACT, at_most=False, needed=needed, running=running)

    rows: list[Target] = []
    for cfg in configs:
        if cfg.name == BASELINE:
            continue
        label = cfg.label
        if cfg.name == "hindsight_traj":
            rows.append(step_target(label, TRAJ_STEP))
        elif cfg.name in HORIZON_OBJECTIVES:
            rows.append(allenact_target(label))
            if cfg.name == "cpca" and cfg.kwargs.get("horizon") == 16:
                rows.append(step_target(label, CPCA16_STEP))
        else:
            rows.append(step_target(label, OTHER_STEP))
            if allenact_spec(cfg) is not None:
                rows.append(allenact_target(label))
    return rows


# -- anchor sampling -------------------------------------------------------------------------------------
def takes_anchor_fraction(cls: type) -> bool:
    """Whether an objective's constructor has the ``anchor_fraction`` option (`embodied_aux.losses.sample_anchors`)."""
    return "anchor_fraction" in inspect.signature(cls).parameters


def with_anchor_fractions(configs: list[Config], fractions: list[float], loaded: dict[str, type]) -> list[tuple[Config, list[Config]]]:
    """Each config whose objective samples anchors, with one copy per fraction (< 1) beside it.

    >>> class Rollout:
    ...     def __init__(self, *, horizon: int = 4, anchor_fraction: float = 1.0): ...
    >>> pairs = with_anchor_fractions([Config("cpca", {"horizon": 8}), Config("imitation")], [0.5, 1.0], {"cpca": Rollout, "imitation": object})
    >>> [(full.label, [c.label for c in sampled]) for full, sampled in pairs]
    [('cpca horizon=8', ['cpca horizon=8 anchor_fraction=0.5'])]
    """
    out = []
    for cfg in configs:
        if cfg.name in loaded and takes_anchor_fraction(loaded[cfg.name]) and cfg.kwargs.get("anchor_fraction", 1.0) == 1.0:
            sampled = [Config(cfg.name, {**cfg.kwargs, "anchor_fraction": f}) for f in fractions if f < 1.0]
            if sampled:
                out.append((cfg, sampled))
    return out


@dataclass
class AnchorRow:
    """One sampled objective against its full self, from the same run's training steps.

    ``ratio``/``low``/``high``: full / sampled step time per round (median, min, max);
    ``medians``: the ratio of the medians, i.e. how many times the full objective's frames the
    sampled one trains in the same CPU time; ``flops``: the full / sampled matmul FLOP ratio.
    """

    full: str
    sampled: str
    fraction: float
    ratio: float
    low: float
    high: float
    medians: float
    flops: float | None

    def line(self) -> str:
        flops = "-" if self.flops is None else f"{self.flops:.2f}x"
        return (f"{self.full:<26} {self.fraction:>8g} {self.ratio:>7.2f}x ({self.low:.2f}-{self.high:.2f}x) "
                f"{self.medians:>16.2f}x {flops:>13}")


def anchor_rows(pairs: list[tuple[Config, list[Config]]], times: dict[str, list[float]],
                flops: dict[str, int] | None = None) -> list[AnchorRow]:
    """Full / sampled step ratios for every pair measured in this run (``times``: seconds per round).

    >>> full, half = Config("pbl"), Config("pbl", {"anchor_fraction": 0.5})
    >>> row = anchor_rows([(full, [half])], {"pbl": [2.0, 3.0, 2.0], half.label: [1.0, 2.0, 1.0]}, {"pbl": 30, half.label: 20})[0]
    >>> row.ratio, (row.low, row.high), row.medians, row.flops
    (2.0, (1.5, 2.0), 2.0, 1.5)
    """
    rows = []
    flops = flops or {}
    for full, sampled in pairs:
        if full.label not in times:
            continue
        for cfg in sampled:
            if cfg.label not in times:
                continue
            mid, low, high = round_ratios(times[full.label], times[cfg.label])
            medians = statistics.median(times[full.label]) / statistics.median(times[cfg.label])
            flop = flops[full.label] / flops[cfg.label] if full.label in flops and flops.get(cfg.label) else None
            rows.append(AnchorRow(full.label, cfg.label, float(cfg.kwargs["anchor_fraction"]), mid, low, high, medians, flop))
    return rows


# -- the training step -----------------------------------------------------------------------------------
def step_fn(cfg: Config, batch: TrajectoryBatch, channels: int) -> Callable[[int], None]:
    """One PretrainModule step from precomputed features: forward, objective, backward, AdamW."""
    torch.manual_seed(0)
    module = PretrainModule(loss_name=cfg.name, loss_args=cfg.kwargs, backbone="precomputed", backbone_args={"channels": channels},
                            in_channels=channels, prev_action_embed=PREV_ACTION_EMBED).train()
    opt = module.configure_optimizers()

    def run(i: int) -> None:
        _, result = module(batch, torch.Generator().manual_seed(i))
        result["loss"].backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
        module.loss.after_optimizer_step(module.agent)  # part of a training step (pbl's EMA update; a no-op for most)

    return run


#: what a timing reads: wall-clock seconds, or this process's CPU seconds (user + system, all threads)
CLOCKS: dict[str, Callable[[], float]] = {"wall": time.perf_counter, "cpu": time.process_time}


def parse_loss_args(items: list[str]) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for item in items:
        name, _, assignments = item.partition(":")
        for pair in filter(None, assignments.split(",")):
            key, _, value = pair.partition("=")
            out.setdefault(name, {})[key] = int(value) if value.lstrip("-").isdigit() else float(value) if "." in value else value
    return out


def default_shim() -> Path:
    env = os.environ.get("EMBODIED_AUX_ALLENACT_SHIM")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "bench" / "allenact" / "fake_gym.py"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1024, help="real frames in the batch")
    parser.add_argument("--episode-len", type=int, default=50, help="typical episode length")
    parser.add_argument("--channels", type=int, default=128, help="precomputed feature channels C (2048 for CLIP RN50)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--horizons", default="4,16", help="horizons k for cpca and cpca_softmax")
    parser.add_argument("--only", default="", help="comma-separated objective names (default: every installed one)")
    parser.add_argument("--loss-args", nargs="*", default=[], help="NAME:key=value,key=value")
    parser.add_argument("--skip-alone", action="store_true", help="skip the objective-alone / AllenAct table")
    parser.add_argument("--skip-step", action="store_true", help="skip the training-step table")
    parser.add_argument("--threads", type=int, default=0, help="torch intra-op threads (default: torch's)")
    parser.add_argument("--clock", choices=sorted(CLOCKS), default="wall",
                        help="wall: elapsed time (an idle machine); cpu: this process's CPU time, which time spent "
                             "descheduled does not inflate (a shared machine, with --threads 1)")
    parser.add_argument("--allenact-shim", type=Path, default=default_shim(), help="fake_gym.py standing in for gym")
    parser.add_argument("--anchor-fractions", default="",
                        help="comma-separated anchor_fraction values (< 1): objectives with that option also run their "
                             "training step sampled, and a table gives full / sampled from the same rounds")
    add_record_option(parser)
    args = parser.parse_args(argv)
    try:
        fractions = [float(f) for f in args.anchor_fractions.split(",") if f.strip()]
    except ValueError:
        parser.error(f"--anchor-fractions: expected numbers in (0, 1], e.g. 0.5,0.25, got {args.anchor_fractions!r}")
    if any(not 0.0 < f <= 1.0 for f in fractions):
        parser.error(f"--anchor-fractions: every fraction must be in (0, 1], got {args.anchor_fractions!r}")
    memory = configure_cpu_memory()  # as the embodied-aux command does (embodied_aux.cpu_memory)
    sys.stdout.reconfigure(line_buffering=True)  # type: ignore[attr-defined]
    if args.threads:
        torch.set_num_threads(args.threads)
    with recording("bench_losses", argv, args.record) as rec:
        return _run(args, parser, fractions, memory, rec)


def _run(args: argparse.Namespace, parser: argparse.ArgumentParser, fractions: list[float], memory: Any, rec: Recording) -> int:
    figures = rec.figures
    loaded, errors = load_all()
    for name, err in errors.items():
        print(f"skipping broken plugin {name}: {err}", file=sys.stderr)
    names = [n for n in (args.only.split(",") if args.only else sorted(loaded)) if n]
    unknown = sorted(set(names) - set(loaded))
    if unknown:
        parser.error(f"--only: not installed: {', '.join(unknown)} (installed: {', '.join(sorted(loaded))})")
    extra = parse_loss_args(args.loss_args)
    configs: list[Config] = []
    for name in names:
        if name in HORIZON_OBJECTIVES and "horizon" not in extra.get(name, {}):
            configs += [Config(name, {**extra.get(name, {}), "horizon": int(k)}) for k in args.horizons.split(",")]
        else:
            configs.append(Config(name, extra.get(name, {})))
    batch = fixed_batch(args.frames, args.episode_len, args.channels)
    peak = MatmulPeak()  # sampled once now and once in every round of both tables; floors use the best
    peak()
    print(f"# torch={torch.__version__} threads={torch.get_num_threads()} {memory} frames={batch.num_frames} episodes={batch.batch_size} "
          f"(~{args.episode_len} steps) T={batch.max_len} O={OBS_DIM} B={HIDDEN} C={args.channels} repeats={args.repeats} (interleaved medians, {args.clock} clock)")
    print("# GFLOP: the matmuls a call runs, forward and backward; %peak: how near the best float32 matmul rate of this run "
          "(sampled every round) the whole call runs (embodied_aux.benchmarking)")

    # Measure both tables first and print them after: every %peak and every target line then uses
    # the same peak, the best of the whole run (the most conservative floor).
    alone: dict[str, float] = {}
    theirs_alone: dict[str, float] = {}
    alone_times: dict[str, list[float]] = {}
    alone_flops: dict[str, int] = {}
    allenact = None
    if not args.skip_alone:
        allenact = import_allenact(args.allenact_shim)
        fns: dict[str, Callable[[int], None]] = {}
        for cfg in configs:
            fns[cfg.label] = alone_fn(loaded[cfg.name], cfg, batch)
            if allenact is not None:
                theirs = allenact_fn(*allenact, cfg, args.frames, args.episode_len)
                if theirs is not None:
                    fns["allenact " + cfg.label] = theirs
        print(f"# timing {len(fns)} objectives alone, {args.repeats} rounds ...", file=sys.stderr)
        alone_times = interleaved_times({**fns, "matmul peak": peak}, args.repeats, CLOCKS[args.clock])
        medians = {key: statistics.median(alone_times[key]) for key in fns}
        alone = {cfg.label: medians[cfg.label] for cfg in configs}
        theirs_alone = {cfg.label: medians["allenact " + cfg.label] for cfg in configs if "allenact " + cfg.label in medians}
        alone_flops = {key: matmul_flops(lambda fn=fn: fn(0)) for key, fn in fns.items()}  # untimed, after the rounds

    step: dict[str, float] = {}
    step_flops: dict[str, int] = {}
    base_cfg = Config(BASELINE, extra.get(BASELINE, {}))
    anchor_pairs = with_anchor_fractions(configs, fractions, loaded)
    step_configs = configs + ([base_cfg] if BASELINE in loaded and BASELINE not in names else [])
    step_configs += [cfg for _, sampled in anchor_pairs for cfg in sampled]
    step_times: dict[str, list[float]] = {}
    if not args.skip_step:
        steps = {cfg.label: step_fn(cfg, batch, args.channels) for cfg in step_configs}
        print(f"# timing {len(steps)} training steps, {args.repeats} rounds ...", file=sys.stderr)
        step_times = interleaved_times({**steps, "matmul peak": peak}, args.repeats, CLOCKS[args.clock])
        step = {key: statistics.median(step_times[key]) for key in steps}
        step_flops = {key: matmul_flops(lambda fn=fn: fn(0)) for key, fn in steps.items()}  # untimed, after the rounds

    rate = peak.best
    print(f"# matmul peak: {rate / 1e9:.0f} GFLOP/s, the best sample of the run (every %peak and target line below uses it)")
    figures["peak_gflops"] = round(rate / 1e9, 1)
    if not args.skip_alone:
        print("\n## objective alone: forward + backward on fixed O and B" + ("" if allenact else f"  ({SKIPPED})"))
        print(f"{'objective':<26} {'ours ms':>9} {'GFLOP':>6} {'%peak':>6} {'AllenAct ms':>12} {'GFLOP':>6} {'%peak':>6} "
              f"{'AllenAct/ours':>14}  per round (median, range)")
        for cfg in configs:
            ours, key = alone[cfg.label], "allenact " + cfg.label
            theirs = theirs_alone.get(cfg.label)
            cols = (f"{theirs * 1e3:>12.1f} {alone_flops[key] / 1e9:>6.1f} {alone_flops[key] / rate / theirs:>6.0%} {theirs / ours:>13.2f}x  "
                    f"{format_ratios(alone_times[key], alone_times[cfg.label])}" if theirs is not None
                    else f"{'-':>12} {'-':>6} {'-':>6} {'-':>14}")
            print(f"{cfg.label:<26} {ours * 1e3:>9.1f} {alone_flops[cfg.label] / 1e9:>6.1f} {alone_flops[cfg.label] / rate / ours:>6.0%} {cols}")
            figures.setdefault("alone", []).append(
                {"label": cfg.label, "ours_ms": round(ours * 1e3, 2), "gflop": round(alone_flops[cfg.label] / 1e9, 2),
                 "allenact_ms": round(theirs * 1e3, 2) if theirs is not None else None,
                 "allenact_gflop": round(alone_flops[key] / 1e9, 2) if theirs is not None else None})
        if allenact is None:
            print(SKIPPED)
    if not args.skip_step:
        base = step.get(base_cfg.label)
        print(f"\n## training step: PretrainModule from precomputed C={args.channels} features, forward + backward + AdamW")
        print(f"{'objective':<38} {'step ms':>9} {'x imitation':>12} {'frames/s':>10} {'GFLOP':>6} {'%peak':>6} {'GFLOP x imitation':>18}")
        for cfg in step_configs:
            m, flops = step[cfg.label], step_flops[cfg.label]
            rel = f"{m / base:.2f}" if base else "-"
            flop_rel = f"{flops / step_flops[base_cfg.label]:.2f}" if base else "-"  # the step ratio at equal efficiency
            print(f"{cfg.label:<38} {m * 1e3:>9.1f} {rel:>12} {batch.num_frames / m:>10.0f} {flops / 1e9:>6.1f} {flops / rate / m:>6.0%} {flop_rel:>18}")
            figures.setdefault("step", []).append(
                {"label": cfg.label, "ms": round(m * 1e3, 2), "x_imitation": round(m / base, 3) if base else None,
                 "frames_per_s": round(batch.num_frames / m), "gflop": round(flops / 1e9, 2), "share_of_peak": round(flops / rate / m, 3),
                 "gflop_x_imitation": round(flops / step_flops[base_cfg.label], 3) if base else None})

    if anchor_pairs and not args.skip_step:
        print(f"\n## anchor sampling: training step, full / sampled (same rounds; {args.clock} clock)")
        print("# frames at equal CPU: how many times the full objective's pretraining frames the sampled one trains in the "
              "same CPU time (ratio of the medians)")
        print(f"{'objective':<26} {'fraction':>8} {'full/sampled per round':>26} {'frames at equal CPU':>18} {'GFLOP ratio':>13}")
        for row in anchor_rows(anchor_pairs, step_times, step_flops):
            print(row.line())
            figures.setdefault("anchors", []).append(
                {"label": row.full, "fraction": row.fraction, "round_median": round(row.ratio, 3), "round_low": round(row.low, 3),
                 "round_high": round(row.high, 3), "frames_at_equal_cpu": round(row.medians, 3),
                 "gflop_ratio": round(row.flops, 3) if row.flops is not None else None})
    rows = targets(configs, alone, theirs_alone, step, {k: v / rate for k, v in alone_flops.items()},
                   {k: v / rate for k, v in step_flops.items()})
    if rows:
        print("\n## targets: ratios of the medians above, this run only; 'needs': how near the matmul peak "
              "our whole call would have to run to meet the target (over 100 %: no implementation of this arithmetic can)")
        for row in rows:
            print(row.line())
        def r3(v: float | None) -> float | None:
            return None if v is None else round(v, 3)

        figures["targets"] = [{"what": r.what, "value": r3(r.value), "bound": r.bound, "at_most": r.at_most, "met": r.met,
                               "needed": r3(r.needed), "running": r3(r.running)} for r in rows]
        common = [r.value for r in rows if r.at_most and r.bound == OTHER_STEP and r.value is not None and not r.what.startswith("pbl")]
        if common:
            figures["other_steps_x_imitation"] = {"low": round(min(common), 3), "high": round(max(common), 3)}
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
