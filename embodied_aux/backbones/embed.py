"""``embodied-aux embed --data.root=DATASET --backbone=NAME --out=DIR``: pay for a frozen backbone once.

Runs the backbone over every frame of a frame dataset and writes a feature dataset with the same
splits, shard names and sample keys, ``features.npy`` float16 [T, C, 7, 7] in place of the frames,
and a ``dataset.json`` saying ``storage: features``, ``feature_shape`` and ``backbone``
(``{name, args}``). Each shard is written atomically, so an interrupted run resumes where it
stopped: complete shards are skipped. ``dataset.json`` is written last, so a half-made feature
dataset is never mistaken for a finished one.
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Iterator, Sequence

from typing import TYPE_CHECKING

import numpy as np

from embodied_aux.atomic import atomic_write_json, sweep_temporaries
from embodied_aux.data import schema
from embodied_aux.errors import DataError, OptionError, UserError
from embodied_aux.options import OptionParser, add_accelerator, add_option, add_progress, as_name_list, dataset_root

if TYPE_CHECKING:  # torch and the backbones are imported where they run, so a mistyped option fails before them
    import torch

    from embodied_aux.backbones import FrozenBackbone

STATE_FILE = ".embed-state.json"


def parser() -> OptionParser:
    p = OptionParser(
        prog="embodied-aux embed",
        description="Run a frozen backbone over a frame dataset once and write a float16 feature dataset.",
        epilog="Backbone arguments: --backbone_args='{\"channels\": 64}' or --backbone_args.channels=64 (repeatable).",
    )
    add_option(p, "dataset", metavar="DATASET", type=str | None, nargs="?", default=None,
               help="frame dataset folder (holds dataset.json); or --data.root")
    add_option(p, "--data.root", type=str | None, default=None, help="frame dataset folder (holds dataset.json)")
    add_option(p, "--backbone", type=str, default="random_conv", help="random_conv or clip_rn50")
    add_option(p, "--out", type=str, required=True, help="folder for the feature dataset (created; resumed if partial)")
    add_option(p, "--backbone_args", "--backbone-args", type=dict[str, Any] | None, default=None, help="the backbone's arguments")
    add_option(p, "--batch_size", "--batch-size", type=int, default=256, help="frames per backbone forward pass")
    add_accelerator(p, help="the backbone's forward pass")
    add_option(p, "--device", type=str | None, default=None, help="a torch device instead (cuda:1, ...): wins over --accelerator")
    add_option(p, "--splits", type=list[str] | str | None, default=None,
               help="splits to embed, [a,b] or comma-separated (default: every split with shards)")
    add_progress(p, help="show a progress bar of the shards")
    return p


def parse_args(argv: Sequence[str]) -> Any:
    """The options of ``embodied-aux embed``; ``dataset`` is the folder however it was given."""
    ns = parser().parse_args(list(argv))
    ns.dataset = dataset_root(ns.data.root, ns.dataset, "embodied-aux embed")
    ns.backbone_args = dict(ns.backbone_args or {})
    ns.splits = as_name_list(ns.splits, "--splits")
    ns.device = ns.device or {"gpu": "cuda"}.get(ns.accelerator, ns.accelerator)
    if ns.batch_size < 1:
        raise OptionError(f"--batch_size: must be >= 1, got {ns.batch_size}")
    return ns


def _device(name: str) -> torch.device:
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(name)
    except RuntimeError:
        raise UserError(f"--device={name}: not a device (cpu, cuda, cuda:N, auto)") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise UserError(f"--device={name}: CUDA is not available here")
    return dev


def embed_frames(backbone: FrozenBackbone, frames: np.ndarray, batch_size: int) -> np.ndarray:
    """uint8 frames [T, H, W, 3] -> float16 features [T, C, 7, 7], ``batch_size`` frames at a time."""
    import torch

    out = []
    for start in range(0, len(frames), batch_size):
        chunk = torch.from_numpy(np.ascontiguousarray(frames[start:start + batch_size]))
        out.append(backbone(chunk).to("cpu", torch.float16).numpy())
    return np.concatenate(out, axis=0)


def _write_json(path: Path, data: dict[str, Any]) -> None:
    atomic_write_json(path, data, newline=True)


def embed_dataset(dataset: str | Path, out: str | Path, backbone: str = "random_conv", backbone_args: dict[str, Any] | None = None,
                  batch_size: int = 256, device: str = "auto", splits: Sequence[str] | None = None,
                  progress: bool = True, extra_info: dict[str, Any] | None = None) -> dict[str, Any]:
    """Write the feature dataset of ``dataset`` to ``out``; returns a summary (shards written/skipped, frames/s).

    ``extra_info`` is merged into the new ``dataset.json`` (the feature cache records its key there).
    """
    from embodied_aux.backbones import resolve_backbone
    from embodied_aux.data.shards import read_dataset_info
    from embodied_aux.data.validate import validate_dataset

    src, dst = Path(dataset), Path(out)
    if not src.is_dir():
        raise UserError(f"{src}: no such dataset folder")
    info = validate_dataset(src)
    if info.get("storage", "frames") != "frames":
        raise UserError(f"{src}: already a feature dataset (storage={info.get('storage')!r}); embed needs frames")
    spec = resolve_backbone(info, backbone, backbone_args, option="--backbone")
    if dst.resolve() == src.resolve():
        raise UserError("--out must differ from the input dataset")
    dev = _device(device)
    model = spec.build()  # early: bad arguments fail before anything is written
    wanted = {"name": spec.name, "args": model.args, "source": str(src.resolve())}
    if dst.exists():
        state_path, info_path = dst / STATE_FILE, dst / schema.DATASET_JSON
        if state_path.is_file():
            try:
                previous = json.loads(state_path.read_text())
            except (OSError, ValueError):
                previous = None
            if not isinstance(previous, dict):
                raise UserError(f"{state_path}: unreadable (not a JSON object); remove {dst} or choose another --out")
        elif info_path.is_file():
            done = read_dataset_info(dst)
            backbone_rec = done.get("backbone") if isinstance(done.get("backbone"), dict) else {}
            source_rec = done.get("source") if isinstance(done.get("source"), dict) else {}
            previous = {"name": backbone_rec.get("name"), "args": backbone_rec.get("args"), "source": source_rec.get("root")}
        elif any(dst.iterdir()):
            raise UserError(f"--out={dst}: exists, is not empty and is not a feature dataset being made; choose another folder")
        else:
            previous = wanted
        if previous != wanted:
            raise UserError(f"--out={dst}: holds features of {previous.get('name')} {previous.get('args')} from "
                            f"{previous.get('source')}; choose another folder to embed with {spec.name} {model.args}")
    created = not dst.exists()
    dst.mkdir(parents=True, exist_ok=True)
    sweep_temporaries(dst)  # half-written shards of a killed earlier run (never a final name)
    _write_json(dst / STATE_FILE, wanted)
    try:
        return _embed_shards(src, dst, info, spec, model, dev, batch_size, splits, progress, extra_info)
    except BaseException:
        if created and not any(dst.glob("*.tar")):  # nothing to resume: leave no folder behind
            import shutil

            shutil.rmtree(dst, ignore_errors=True)
        raise


def _embed_shards(src: Path, dst: Path, info: dict[str, Any], spec: Any, model: Any, dev: torch.device, batch_size: int,
                  splits: Sequence[str] | None, progress: bool, extra_info: dict[str, Any] | None) -> dict[str, Any]:
    from embodied_aux.data.index import index_shards, read_raw_samples
    from embodied_aux.data.shards import decode_sample, encode_episode, is_complete_shard, list_shards, write_shard

    model = model.to(dev)
    all_splits = [s for s in schema.SPLITS if list_shards(src, s)] if splits is None else list(splits)
    if not all_splits:
        raise UserError(f"{src}: no shards found")
    jobs = []
    for split in all_splits:
        shards = list_shards(src, split)
        if not shards:
            raise UserError(f"{src}: no shards for split {split!r}")
        jobs += shards
    from embodied_aux.progress import progress_bar

    written = skipped = frames = 0
    seconds = 0.0
    feature_shape: list[int] | None = None
    total = sum(int(info.get("counts", {}).get(s, {}).get("frames", 0)) for s in all_splits) or None
    bar = progress_bar(total=total, unit="frame", unit_scale=True, desc=f"embed {spec.name}", enabled=progress)
    for shard in jobs:
        target = dst / shard.name
        if target.is_file() and is_complete_shard(target):
            skipped += 1
            bar.update(sum(r.length for r in index_shards([target])))
            continue
        t0 = time.perf_counter()
        count = [0]

        def samples(shard: Path = shard) -> Iterator[dict[str, Any]]:
            nonlocal feature_shape
            prefix = f"{shard}/"
            for ep in map(decode_sample, read_raw_samples(shard)):
                feats = embed_frames(model, ep["frames"], batch_size)
                key = ep["key"][len(prefix):] if ep["key"].startswith(prefix) else ep["key"]
                if not np.isfinite(feats).all():
                    raise DataError(f"{shard} sample {key!r}: backbone {spec.name} gave non-finite features in float16")
                feature_shape = list(feats.shape[1:])
                count[0] += len(feats)
                bar.update(len(feats))
                yield encode_episode(key, ep["actions"], ep["meta"], features=feats)

        write_shard(target, samples())
        written += 1
        frames += count[0]
        seconds += time.perf_counter() - t0
        if seconds > 0:
            bar.set_postfix(frames_per_s=f"{frames / seconds:.0f}", refresh=False)  # the next update shows it
    bar.close()
    if feature_shape is None:
        feature_shape = [int(spec.out_channels or 0), schema.FEATURE_GRID, schema.FEATURE_GRID]
    new_info = {k: v for k, v in info.items() if k != "frame_shape"}
    new_info.update({
        "storage": "features",
        "feature_shape": feature_shape,
        "backbone": {"name": spec.name, "args": model.args},
        "source": {"root": str(src.resolve()), "storage": "frames", "frame_shape": info.get("frame_shape")},
        "shards": {s: [p.name for p in list_shards(dst, s)] for s in all_splits},
        "counts": {s: info.get("counts", {}).get(s, {}) for s in all_splits},
        **(extra_info or {}),
    })
    _write_json(dst / schema.DATASET_JSON, new_info)
    (dst / STATE_FILE).unlink(missing_ok=True)
    return {"written": written, "skipped": skipped, "frames": frames, "frames_per_s": frames / seconds if seconds else None,
            "feature_shape": feature_shape, "out": str(dst)}


def main(argv: Sequence[str]) -> int:
    """``embodied-aux embed``: returns the exit code; mistakes raise `UserError` (one line)."""
    ns = parse_args(argv)
    summary = embed_dataset(ns.dataset, ns.out, ns.backbone, ns.backbone_args, ns.batch_size, ns.device, ns.splits,
                            progress=ns.progress)
    rate = f", {summary['frames_per_s']:.0f} frames/s" if summary["frames_per_s"] else ""
    print(f"embed: {summary['written']} shard(s) written, {summary['skipped']} already complete{rate}; "
          f"features {summary['feature_shape']} float16 in {summary['out']}")
    return 0
