"""`run_decode`: from a pretraining checkpoint (or the untrained architecture) to ``decode.json``.

A decoding run lives in its own folder ``out``:

- ``decode-config.json``: the settings (a rerun with other settings is refused, not mixed);
- ``beliefs.npz``: every representation's rows and every target of the chosen episodes
  (`embodied_aux.decode.beliefs`), the cache a rerun reads instead of running the agent again;
- with an episode cache folder (``episode_cache``: a study's, shared by its decoding jobs), the
  chosen episodes, where they lie in the shards and their targets are read from (or, the first
  time, written to) ``episodes-KEY.npz`` there (`embodied_aux.decode.episodes`): they do not
  depend on the checkpoint;
- ``sums.npz``: the test episodes' per-episode sums of every figure (`EpisodeSums`);
- ``decode.json`` (`DecodeResult`) and ``decode.md`` (the table), written last; a rerun of a
  finished run returns it.

Every file is written to a temporary name and renamed, so a reader never sees half of one.
"""
from __future__ import annotations

import json
import os
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np

from embodied_aux.atomic import atomic_path, atomic_write_text
from embodied_aux.wandb_mode import WandbTarget
from embodied_aux.artifacts import AgentSpec, PretrainedAgent, write_json
from embodied_aux.data import schema
from embodied_aux.decode.beliefs import EpisodeSet, agent_rows, batch_inputs, index_split, iter_batches, select_episodes, split_refs
from embodied_aux.decode.episodes import CachedEpisodes, cache_path, fingerprint, load_episodes, save_episodes
from embodied_aux.decode.result import DecodeResult, EpisodeSums, markdown_table, sums_key
from embodied_aux.decode.scores import PRIMARY, STATISTICS, episode_sums, metrics_of, predict_classes
from embodied_aux.decode.settings import CONTROLS, DECODERS, SPLITS, DecodeSettings
from embodied_aux.decode.targets import TARGETS, Target, episode_targets, house_geometry, targets_for
from embodied_aux.errors import OptionError, UserError

__all__ = ["CONTROLS", "DECODERS", "DecodeSettings", "run_decode"]

#: the phases whose CPU-seconds `DecodeResult.timings` records (``cpu_PHASE``), in run order
PHASES: tuple[str, ...] = ("read", "forward", "targets", "standardise", "ridge", "logistic", "mlp", "controls", "intervals",
                           "write")


class _Clock:
    """CPU-seconds of this process (every thread: `time.process_time`) per phase of a run; phases do not nest."""

    def __init__(self) -> None:
        self.cpu: dict[str, float] = {}
        self.start = time.process_time()

    @contextmanager
    def __call__(self, phase: str) -> Iterator[None]:
        t = time.process_time()
        try:
            yield
        finally:
            self.cpu[phase] = self.cpu.get(phase, 0.0) + time.process_time() - t

    def each(self, items: Iterable[Any], phase: str) -> Iterator[Any]:
        """``items``, the time spent producing each one (a generator's work) charged to ``phase``."""
        it = iter(items)
        while True:
            with self(phase):
                try:
                    item = next(it)
                except StopIteration:
                    return
            yield item

    def timings(self) -> dict[str, float]:
        out = {f"cpu_{k}": round(self.cpu.get(k, 0.0), 3) for k in PHASES}
        out["cpu_total"] = round(time.process_time() - self.start, 3)
        return out


def _log(msg: str) -> None:
    print(f"decode: {msg}", file=sys.stderr, flush=True)


def _random_agent(spec: AgentSpec, seed: int) -> Any:
    """The same architecture with random weights: what pretraining starts from, seeded."""
    import torch

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return spec.build_agent().eval()


def untrained_spec(data_root: str | os.PathLike[str], backbone: str | None, backbone_args: dict[str, Any] | None,
                   hidden_size: int | None, prev_action_embed: int | None, embed: bool | None) -> tuple[AgentSpec, Path]:
    """The architecture of the untrained control without a checkpoint (the end-to-end probe's, from
    the backbone's channels and the pretraining defaults), and the folder it reads."""
    from embodied_aux.backbones import resolve_backbone
    from embodied_aux.backbones.cache import resolve_data_root
    from embodied_aux.data.shards import read_dataset_info
    from embodied_aux.probe.run import probe_spec

    root = resolve_data_root(data_root, backbone, backbone_args, embed)  # validated in run_decode
    bb = resolve_backbone(read_dataset_info(root), backbone, backbone_args, option="--backbone")
    return probe_spec(bb.name, bb.args, hidden_size, prev_action_embed), root


def _checkpoint_root(pretrained: PretrainedAgent, data_root: str | os.PathLike[str], embed: bool | None) -> Path:
    """What the probe of this checkpoint reads (`embodied_aux.probe.run`): its backbone's features or the frames."""
    from embodied_aux.backbones import resolve_backbone
    from embodied_aux.backbones.cache import resolve_data_root
    from embodied_aux.data.shards import read_dataset_info

    name, args = pretrained.spec.backbone, dict(pretrained.spec.backbone_args)
    root = resolve_data_root(data_root, name, args, embed)  # validated in run_decode
    resolve_backbone(read_dataset_info(root), name, args, option=f"{pretrained.path or 'the pretrained agent'}: backbone")
    return root


# ------------------------------------------------------------------------------------------------ beliefs


@dataclass
class _Split:
    """One split of one task: its episodes, representations and targets (concatenated over steps)."""

    episodes: EpisodeSet
    values: dict[str, np.ndarray] = field(default_factory=dict)
    valid: dict[str, np.ndarray] = field(default_factory=dict)
    refs: list[Any] = field(default_factory=list)  # the episodes' `EpisodeRef` s (for the episode cache)


def _collect(root: Path, task: str, split: str, limit: int | None, agents: dict[str, Any], backbone: Any, settings: DecodeSettings,
             targets: Sequence[Target], geometry: Callable[[dict[str, Any]], Any], clock: _Clock,
             index: Callable[[str], Sequence[Any]], cached: CachedEpisodes | None = None) -> _Split:
    """One split of one task: the agents' rows of the chosen episodes and their targets. With
    ``cached`` (the episode cache), its episodes and targets; else the episodes chosen from the
    split's ``index`` and the targets computed from their metas."""
    with clock("read"):
        refs = list(cached.refs) if cached is not None else select_episodes(split_refs(root, split, task, index(split)), limit)
    keys: list[str] = []
    lengths: list[int] = []
    rows: dict[str, list[np.ndarray]] = {"belief": [], "memoryless": [], **({"untrained": []} if "untrained" in agents else {})}
    values: dict[str, list[np.ndarray]] = {t.name: [] for t in targets}
    valid: dict[str, list[np.ndarray]] = {t.name: [] for t in targets}
    for batch in clock.each(iter_batches(refs, settings.max_frames_per_batch), "read"):
        with clock("forward"):
            on_device, features = batch_inputs(backbone, batch, settings.device)
            beliefs, obs = agent_rows(agents["belief"], features, on_device)
            rows["belief"].append(beliefs)
            rows["memoryless"].append(obs)
            if "untrained" in agents:
                rows["untrained"].append(agent_rows(agents["untrained"], features, on_device)[0])
            del on_device, features
        with clock("targets"):
            for key, meta, n in zip(batch.keys, batch.meta, batch.lengths.tolist()):
                keys.append(key)
                lengths.append(n)
                if cached is not None:
                    continue
                ep = episode_targets(meta, n, geometry(meta), targets, where=key)
                for t in targets:
                    values[t.name].append(ep.values[t.name])
                    valid[t.name].append(ep.valid[t.name])
    reps = {name: np.concatenate(parts).astype(np.float32) for name, parts in rows.items() if parts}
    out = _Split(EpisodeSet(keys, np.asarray(lengths, dtype=np.int64), [], reps), refs=refs)
    if cached is not None:
        if cached.keys != keys:  # the same refs read the same episodes: anything else is a bug, not a stale cache
            raise RuntimeError(f"episode cache: {task} {split} read other episodes than it lists")
        out.values, out.valid = {t.name: cached.values[t.name] for t in targets}, {t.name: cached.valid[t.name] for t in targets}
        return out
    for t in targets:
        out.values[t.name] = np.concatenate(values[t.name])
        out.valid[t.name] = np.concatenate(valid[t.name])
    return out


def _save_cache(path: Path, config: dict[str, Any], data: dict[str, dict[str, _Split]]) -> None:
    arrays: dict[str, np.ndarray] = {"config": np.asarray(json.dumps(config, sort_keys=True))}
    for task, splits in data.items():
        for split, s in splits.items():
            p = f"{task}.{split}"
            arrays[f"{p}.keys"] = np.asarray(s.episodes.keys, dtype=np.str_)
            arrays[f"{p}.lengths"] = s.episodes.lengths
            for name, x in s.episodes.reps.items():
                arrays[f"{p}.rep.{name}"] = x
            for name in s.values:
                arrays[f"{p}.y.{name}"] = s.values[name]
                arrays[f"{p}.v.{name}"] = s.valid[name]
    with atomic_path(path, ".npz", what="decoding cache") as tmp:
        np.savez(tmp, **arrays)


def _load_cache(path: Path, config: dict[str, Any]) -> dict[str, dict[str, _Split]] | None:
    """The cached beliefs and targets when they were made with ``config`` (else None: recompute)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if json.loads(str(z["config"])) != json.loads(json.dumps(config, sort_keys=True)):
                return None
            files = set(z.files)
            out: dict[str, dict[str, _Split]] = {}
            for name in files:
                if not name.endswith(".keys"):
                    continue
                task, split = name.split(".")[:2]
                p = f"{task}.{split}"
                reps = {f.split(".", 3)[3]: z[f] for f in files if f.startswith(f"{p}.rep.")}
                s = _Split(EpisodeSet([str(k) for k in z[name]], z[f"{p}.lengths"], [], reps))
                for f in files:
                    if f.startswith(f"{p}.y."):
                        t = f.split(".", 3)[3]
                        s.values[t], s.valid[t] = z[f], z[f"{p}.v.{t}"]
                out.setdefault(task, {})[split] = s
            return out
    except (OSError, ValueError, KeyError):
        return None


# ------------------------------------------------------------------------------------------------ decoding


def _shuffled(split: _Split, targets: Sequence[Target], rng: np.random.Generator) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The control task (Hewitt & Liang 2019): each episode gets another episode's targets, step by
    step (a permutation without fixed points); steps past the other episode's end are not scored."""
    lengths = split.episodes.lengths
    n = len(lengths)
    order = rng.permutation(n)
    other = np.empty(n, dtype=np.int64)
    other[order] = np.roll(order, -1) if n > 1 else order
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    values, valid = {}, {}
    for t in targets:
        y, v = split.values[t.name], split.valid[t.name]
        ys, vs = np.zeros_like(y), np.zeros_like(v)
        for e in range(n):
            o = other[e]
            m = int(min(lengths[e], lengths[o]))
            ys[starts[e]:starts[e] + m] = y[starts[o]:starts[o] + m]
            vs[starts[e]:starts[e] + m] = v[starts[o]:starts[o] + m]
        values[t.name], valid[t.name] = ys, vs
    return values, valid


@dataclass
class _Design:
    """One representation's decoder inputs, standardised (and projected) once, and the ridge solver
    on its train rows (its Gram matrix and eigendecompositions): the belief's decoders and the
    shuffled control task (the same belief, other episodes' targets) share both."""

    xs: dict[str, np.ndarray]
    _ridge: Any = None
    _rotated: Any = None

    @property
    def ridge(self) -> Any:
        if self._ridge is None:
            from embodied_aux.decode.decoders import RidgeSolver

            self._ridge = RidgeSolver(self.xs["train"])
        return self._ridge

    @property
    def rotated(self) -> Any:
        """The train rows in the ridge solver's principal axes (float32 torch), where every logistic
        fit on this design runs (`embodied_aux.decode.decoders.rotate`): rotated once, not per target."""
        if self._rotated is None:
            from embodied_aux.decode.decoders import rotate

            self._rotated = rotate(self.xs["train"], self.ridge.basis())
        return self._rotated


def _design(x: dict[str, np.ndarray], width: int | None, clock: _Clock) -> _Design:
    """Standardised with the train rows; a representation wider than ``width`` is read through its
    top ``width`` principal components (`Projection`)."""
    from embodied_aux.decode.decoders import Projection

    with clock("standardise"):
        scale = Projection(x["train"], width)
        return _Design({s: scale(x[s]).astype(np.float64) for s in SPLITS})


def _decode_rep(name: str, design: _Design, ys: dict[str, dict[str, np.ndarray]], vs: dict[str, dict[str, np.ndarray]],
                targets: Sequence[Target], splits: dict[str, _Split], settings: DecodeSettings, task: str,
                sums: dict[str, np.ndarray], penalties: dict[str, float], clock: _Clock) -> None:
    """Fit every decoder of ``settings`` for every target on one representation (``design``); the
    test episodes' sums go into ``sums``, the chosen penalties into ``penalties``."""
    import torch

    from embodied_aux.decode.decoders import fit_logistic, fit_mlp

    xs = design.xs
    test = splits["test"].episodes
    episode, n_test = test.episode_index(), len(test.lengths)

    def record(decoder: str, t: Target, pred: np.ndarray) -> None:
        mean = ys["train"][t.name][vs["train"][t.name].astype(bool)].mean(axis=0) if t.kind == "regression" else None
        for metric, arr in episode_sums(t, pred, ys["test"][t.name], vs["test"][t.name], episode, n_test, mean).items():
            sums[sums_key(task, name, decoder, t.name, metric)] = arr

    # a target with no scored step in some split (the position 25 steps ago in short episodes) cannot be fitted
    targets = [t for t in targets if all(vs[s][t.name].any() for s in SPLITS)]
    stride = settings.logistic_stride
    # logistic regression is fitted on the steps t = 0, stride, 2 stride, ... of each train episode (`DecodeSettings`)
    every = None if stride == 1 else np.concatenate([np.arange(n) % stride == 0 for n in splits["train"].episodes.lengths])
    if "linear" in settings.decoders:
        for t in targets:
            if t.kind == "regression":
                with clock("ridge"):
                    fit = design.ridge.fit(ys["train"][t.name], vs["train"][t.name], xs["val"], ys["val"][t.name],
                                           vs["val"][t.name].astype(bool))
                    pred = fit.predict(xs["test"])
                    record("linear", t, pred)
            else:
                with clock("logistic"):
                    y, v, z = ys["train"][t.name], vs["train"][t.name], design.rotated
                    if every is not None:
                        y, v, z = y[every], v[every], z[torch.as_tensor(every)]
                    fit = fit_logistic(t, xs["train"], y, v, xs["val"], ys["val"][t.name], vs["val"][t.name], basis=design.ridge.basis(),
                                       rotated=z, max_iter=settings.logistic_max_iter)
                    record("linear", t, predict_classes(t, fit.predict(xs["test"])))
            penalties[sums_key(task, name, "linear", t.name, "penalty")] = fit.penalty
    if "mlp" in settings.decoders:
        with clock("mlp"):
            predict = fit_mlp(targets, xs["train"], ys["train"], vs["train"], xs["val"], ys["val"], vs["val"], seed=settings.seed)
            preds = predict(xs["test"])
            for t in targets:
                record("mlp", t, preds[t.name])


def _constant(targets: Sequence[Target], splits: dict[str, _Split], task: str, sums: dict[str, np.ndarray]) -> None:
    from embodied_aux.decode.decoders import constant_predictions

    test = splits["test"].episodes
    episode, n_test = test.episode_index(), len(test.lengths)
    for t in targets:
        y, v = splits["train"].values[t.name], splits["train"].valid[t.name]
        pred = constant_predictions(t, y, v, test.steps)
        mean = y[v.astype(bool)].mean(axis=0) if t.kind == "regression" else None
        for metric, arr in episode_sums(t, pred, splits["test"].values[t.name], splits["test"].valid[t.name], episode, n_test,
                                        mean).items():
            sums[sums_key(task, "constant", "constant", t.name, metric)] = arr


def _summarise(task: str, targets: Sequence[Target], keys: list[str], sums: dict[str, np.ndarray], reps: Sequence[str],
               decoders: Sequence[str], penalties: dict[str, float]) -> list[dict[str, Any]]:
    """Every figure of a task with its interval over test houses, and the paired differences."""
    from embodied_aux.stats import hierarchical_statistic_ci, hierarchical_statistic_difference_ci, house_of

    houses = [house_of(k) for k in keys]
    out: list[dict[str, Any]] = []

    def trio(d: Any) -> list[float] | None:
        return None if d is None else [d.value, d.low, d.high]

    for t in targets:
        for metric in metrics_of(t):
            stat = STATISTICS[metric]
            for rep in reps:
                for dec in (["constant"] if rep == "constant" else decoders):
                    arr = sums.get(sums_key(task, rep, dec, t.name, metric))
                    if arr is None:
                        continue
                    iv = hierarchical_statistic_ci(arr, houses, stat)
                    with np.errstate(invalid="ignore", divide="ignore"):
                        value = float(stat(arr.sum(axis=0)))
                    entry: dict[str, Any] = {
                        "task": task, "target": t.name, "kind": t.kind, "metric": metric, "unit": t.unit if metric == "error" else "",
                        "representation": rep, "decoder": dec, "value": value if np.isfinite(value) else None,
                        "ci": None if iv is None else [iv.low, iv.high],
                        "penalty": penalties.get(sums_key(task, rep, dec, t.name, "penalty")),
                    }
                    if rep == "belief":
                        for key, other in (("vs_untrained", "untrained"), ("selectivity", "shuffled")):
                            b = sums.get(sums_key(task, other, dec, t.name, metric))
                            entry[key] = None if b is None else trio(hierarchical_statistic_difference_ci(arr, b, houses, stat))
                    out.append(entry)
    return out


# ------------------------------------------------------------------------------------------------ the run


def run_decode(pretrained: PretrainedAgent | None, data_root: str | os.PathLike[str], out_dir: str | os.PathLike[str],
               settings: DecodeSettings = DecodeSettings(), *, backbone: str | None = None, backbone_args: dict[str, Any] | None = None,
               hidden_size: int | None = None, prev_action_embed: int | None = None, embed: bool | None = None,
               wandb: WandbTarget = WandbTarget(), log: Callable[[str], None] = _log,
               episode_cache: str | os.PathLike[str] | None = None) -> DecodeResult:
    """Decode what the frozen agent's beliefs encode (docs/decode.md); writes ``out_dir`` (module docstring).

    The whole run is on one torch thread: its forward pass, batches and fits are many small
    operations, and on a machine with other work a second thread spent many times one thread's
    CPU-seconds waiting on the first (measured: the forward pass 18x, reading the batches 4x).

    Args:
        pretrained: the pretrained agent (compressor + GRU as pretrained, no goal); None decodes the
            untrained architecture itself (the study's control row), built from ``backbone``,
            ``backbone_args``, ``hidden_size`` and ``prev_action_embed`` as an end-to-end probe's.
        data_root: a dataset made by ``make-data`` (or its features), with the tasks' episodes in
            train, val and test.
        out_dir: the run's folder.
        settings: `DecodeSettings`.
        embed: which storage to read, as ``embodied-aux probe --embed``.
        wandb: the W&B run the table is logged to (mode, project, group, name).
        episode_cache: a folder for the episode cache (`embodied_aux.decode.episodes`), shared by
            the runs on the same data; None: none.
    """
    import torch

    settings.check()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _run_decode(pretrained, data_root, out_dir, settings, backbone, backbone_args, hidden_size, prev_action_embed, embed,
                           wandb, log, episode_cache)
    finally:
        torch.set_num_threads(threads)


def _run_decode(pretrained: PretrainedAgent | None, data_root: str | os.PathLike[str], out_dir: str | os.PathLike[str],
                settings: DecodeSettings, backbone: str | None, backbone_args: dict[str, Any] | None, hidden_size: int | None,
                prev_action_embed: int | None, embed: bool | None, wandb: WandbTarget, log: Callable[[str], None],
                episode_cache: str | os.PathLike[str] | None) -> DecodeResult:
    from embodied_aux.data.shards import read_dataset_info
    from embodied_aux.data.validate import validate_dataset

    start, clock = time.perf_counter(), _Clock()
    out = Path(out_dir)
    if pretrained is not None:
        spec, root = pretrained.spec, _checkpoint_root(pretrained, data_root, embed)
        agents = {"belief": pretrained.agent.eval()}
        bb = pretrained.backbone
    else:
        spec, root = untrained_spec(data_root, backbone, backbone_args, hidden_size, prev_action_embed, embed)
        agents = {"belief": _random_agent(spec, settings.seed)}
        bb = spec.build_backbone()
    untrained_row = pretrained is None
    if "untrained" in settings.controls and not untrained_row:
        agents["untrained"] = _random_agent(spec, settings.seed)
    bb.eval()
    for m in (*agents.values(), bb):
        m.to(settings.device)
    info = read_dataset_info(root)
    gen = info.get("generator") if isinstance(info.get("generator"), dict) else None
    chosen = {task: [t for t in targets_for(task, gen is not None) if settings.targets is None or t.name in settings.targets]
              for task in settings.tasks}
    limits = {"train": settings.train_episodes, "val": settings.val_episodes, "test": settings.test_episodes}
    episodes_fp = episodes_path = cached = None
    if episode_cache is not None:
        with clock("read"):
            episodes_fp = fingerprint(root, settings.tasks, limits, {task: [t.name for t in chosen[task]] for task in settings.tasks})
            episodes_path = cache_path(episode_cache, episodes_fp)
            cached = load_episodes(episodes_path, episodes_fp, SPLITS) if episodes_path.is_file() else None
    if cached is None:  # a cache of this very stamp was made by a run that validated these bytes
        info = validate_dataset(root)
    for split in SPLITS:
        for task in settings.tasks:
            if not info.get("counts", {}).get(split, {}).get(task):
                raise OptionError(f"--tasks: {data_root} has no {task} episodes in split {split!r}")
    config = {"ckpt_path": None if pretrained is None or pretrained.path is None else str(Path(pretrained.path).resolve()),
              "untrained": untrained_row, "spec": spec.to_dict(), "data_root": str(Path(root).resolve()), **settings.to_dict()}
    config_path, result_path = out / "decode-config.json", out / "decode.json"
    if config_path.is_file():
        previous = json.loads(config_path.read_text())
        if previous != json.loads(json.dumps(config)):
            changed = sorted(k for k in config if previous.get(k) != json.loads(json.dumps(config)).get(k))
            raise UserError(f"--out: {out} holds a decoding run with other settings ({', '.join(changed)}); choose another --out")
        if result_path.is_file():
            return DecodeResult.from_json(result_path)
    write_json(config_path, config)
    what = "the untrained architecture" if untrained_row else f"{config['ckpt_path']}"
    log(f"{what} on {', '.join(settings.tasks)} -> {out}")

    geometries: dict[int, Any] = {}

    def geometry(meta: dict[str, Any]) -> Any:
        if gen is None:
            return None
        h = int(meta["house"])
        if h not in geometries:
            geometries[h] = house_geometry(int(gen["seed"]), h, meta.get("house_room_types"))
        return geometries[h]

    left_out = [] if gen is not None else [
        {"target": t.name, "why": f"{schema.DATASET_JSON} records no generator settings to rebuild the house"}
        for t in TARGETS.values() if t.needs_house]
    beliefs_path = out / "beliefs.npz"
    indices: dict[str, list[Any]] = {}

    def index(split: str) -> list[Any]:  # each split indexed once, for every task
        if split not in indices:
            indices[split] = index_split(root, split)
        return indices[split]

    t0 = time.perf_counter()
    with clock("read"):
        data = _load_cache(beliefs_path, config) if beliefs_path.is_file() else None
    if data is None:
        data = {task: {split: _collect(root, task, split, limits[split], agents, bb, settings, chosen[task], geometry, clock, index,
                                       None if cached is None else cached[task][split])
                       for split in SPLITS} for task in settings.tasks}
        with clock("write"):
            _save_cache(beliefs_path, config, data)
            if episodes_path is not None and cached is None:
                try:
                    save_episodes(episodes_path, episodes_fp or {}, {
                        task: {split: CachedEpisodes(s.refs, s.episodes.keys, s.values, s.valid) for split, s in splits.items()}
                        for task, splits in data.items()})
                except OSError as exc:  # a cache it cannot write costs the next run time, not this one its result
                    log(f"episode cache: not written to {episodes_path} ({exc})")
    t_beliefs = time.perf_counter() - t0

    t0 = time.perf_counter()
    # The fits are many small matrix products: with several intra-op threads torch spends more time
    # waking and spinning them than computing (measured: 4x the CPU time of one thread on 2 cores);
    # `run_decode` runs everything on one. Their linear algebra runs in torch for the same reason:
    # numpy's BLAS keeps its own threads, and on a busy machine they spun 10-60x the CPU time of one
    # thread through an eigendecomposition.
    result = _fit_all(settings, data, chosen, root, config, left_out, t_beliefs, t0, start, out, clock)
    with clock("write"):
        table = markdown_table(result)
        atomic_write_text(out / "decode.md", table + "\n")
    result.timings.update(clock.timings())
    result.to_json(result_path)
    log_to_wandb(result, out, table, wandb.mode, wandb.project, wandb.group, wandb.name)
    return result


def _fit_all(settings: DecodeSettings, data: dict[str, dict[str, _Split]], chosen: dict[str, list[Target]], root: Path,
             config: dict[str, Any], left_out: list[dict[str, str]], t_beliefs: float, t0: float, start: float,
             out: Path, clock: _Clock) -> DecodeResult:
    """Every decoder on every representation and control, the sums and the summary (`run_decode`)."""
    import torch

    sums: dict[str, np.ndarray] = {}
    penalties: dict[str, float] = {}
    keys: dict[str, list[str]] = {}
    scores: list[dict[str, Any]] = []
    reps = ["belief", *(c for c in ("memoryless", "untrained") if c in settings.controls and c in data[settings.tasks[0]]["train"].episodes.reps)]
    for task in settings.tasks:
        splits, targets = data[task], chosen[task]
        ys = {s: splits[s].values for s in SPLITS}
        vs = {s: splits[s].valid for s in SPLITS}
        width = splits["train"].episodes.reps["belief"].shape[1]
        designs: dict[str, _Design] = {}
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(settings.seed)
            for rep in reps:
                designs[rep] = _design({s: splits[s].episodes.reps[rep] for s in SPLITS}, width, clock)
                _decode_rep(rep, designs[rep], ys, vs, targets, splits, settings, task, sums, penalties, clock)
            if "shuffled" in settings.controls:
                with clock("controls"):
                    rng = np.random.default_rng([settings.seed, 0x5F1E])
                    shuffled = {s: _shuffled(splits[s], targets, rng) for s in SPLITS}
                _decode_rep("shuffled", designs["belief"], {s: shuffled[s][0] for s in SPLITS}, {s: shuffled[s][1] for s in SPLITS},
                            targets, splits, settings, task, sums, penalties, clock)
        del designs
        if "constant" in settings.controls:
            with clock("controls"):
                _constant(targets, splits, task, sums)
        keys[task] = list(splits["test"].episodes.keys)
        all_reps = [*reps, *(["shuffled"] if "shuffled" in settings.controls else []),
                    *(["constant"] if "constant" in settings.controls else [])]
        with clock("intervals"):
            scores += _summarise(task, targets, keys[task], sums, all_reps, list(settings.decoders), penalties)
    t_fit = time.perf_counter() - t0

    with clock("write"):
        sums_path = EpisodeSums(keys, sums).save(out / "sums.npz")
    result = DecodeResult(
        tasks=list(settings.tasks), seed=settings.seed, ckpt_path=config["ckpt_path"], untrained=bool(config["untrained"]),
        data_root=config["data_root"],
        representations=[*reps, *(["shuffled"] if "shuffled" in settings.controls else []),
                         *(["constant"] if "constant" in settings.controls else [])],
        decoders=list(settings.decoders),
        episodes={task: {s: len(data[task][s].episodes.keys) for s in SPLITS} for task in settings.tasks},
        steps={task: {s: data[task][s].episodes.steps for s in SPLITS} for task in settings.tasks},
        scores=scores, left_out=left_out, sums=sums_path.name, out_dir=str(out), settings=config,
        timings={"beliefs": round(t_beliefs, 3), "fit": round(t_fit, 3), "total": round(time.perf_counter() - start, 3)},
        wall_time_s=round(time.perf_counter() - start, 3),
    )
    return result


def log_to_wandb(result: DecodeResult, out: Path, table: str, mode: str | None, project: str, group: str | None = None,
                 name: str | None = None) -> str | None:
    """One short ``decode`` W&B run: the table (every figure with its interval) and the primary figures as summary."""
    from embodied_aux.wandb_mode import resolve_wandb_mode

    mode = resolve_wandb_mode(mode)
    if mode == "disabled":
        return None
    import wandb

    cols = ["task", "target", "metric", "unit", "representation", "decoder", "value", "low", "high", "penalty",
            "vs_untrained", "vs_untrained_low", "vs_untrained_high", "selectivity", "selectivity_low", "selectivity_high"]
    data = []
    for s in result.scores:
        ci = s.get("ci") or [None, None]
        vu = s.get("vs_untrained") or [None, None, None]
        se = s.get("selectivity") or [None, None, None]
        data.append([s["task"], s["target"], s["metric"], s.get("unit", ""), s["representation"], s["decoder"], s["value"], *ci,
                     s.get("penalty"), *vu, *se])
    run = wandb.init(project=project, group=group, name=name or f"decode-{Path(out).name}", job_type="decode", dir=str(out), mode=mode,
                     config={k: v for k, v in result.to_dict().items() if k not in ("scores",)}, reinit="create_new")
    try:
        payload: dict[str, Any] = {"decode/table": wandb.Table(columns=cols, data=data)}
        for s in result.scores:
            if s["representation"] == "belief" and s["decoder"] == "linear" and s["metric"] == PRIMARY[s["kind"]] and s["value"] is not None:
                payload[f"decode/{s['task']}/{s['target']}/{s['metric']}"] = s["value"]
        run.log(payload)
        return str(run.dir)
    finally:
        run.finish()
