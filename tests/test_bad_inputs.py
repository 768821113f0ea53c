"""A corpus of user mistakes: each is one line on stderr naming the file, key or option, exit 2,
no traceback, and nothing new written (neither under the output folder nor in the dataset).

Most cases run the CLI in-process (`main(argv)`); the loader-worker case runs a subprocess, as a
user would. Bad datasets are small copies of the tests' synthetic datasets with one thing broken.
"""
from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
import sys
import tarfile
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _synthetic import write_dataset  # noqa: E402
from test_probe_run import write_pretrain_checkpoint, write_probe_dataset  # noqa: E402

from embodied_aux.cli import main  # noqa: E402
from embodied_aux.data import schema  # noqa: E402
from embodied_aux.data.index import read_raw_samples  # noqa: E402
from embodied_aux.data.shards import write_shard  # noqa: E402

FIT = ["--model.hidden_size=16", "--budget.max_frames=50", "--data.max_frames_per_batch=64", "--trainer.logger=false",
       "--trainer.enable_progress_bar=false", "--trainer.enable_model_summary=false", "--probe.enabled=false",
       "--data.num_workers=0"]


@pytest.fixture(scope="module")
def features(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A feature dataset (8 channels) with explore, objectnav and leave_and_return in every split."""
    return write_probe_dataset(tmp_path_factory.mktemp("bad") / "features", episodes_per_split=2)


@pytest.fixture(scope="module")
def frames(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A frame dataset (32x32, compressed frames)."""
    return write_dataset(tmp_path_factory.mktemp("bad") / "frames", shards={"train": 2, "val": 1, "test": 1},
                         episodes_per_shard=2, lengths=(3, 6))


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_pretrain_checkpoint(tmp_path_factory.mktemp("bad") / "model.ckpt")


# -- ways to break a dataset ------------------------------------------------------------------
def npy(array: np.ndarray, allow_pickle: bool = False) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=allow_pickle)
    return buf.getvalue()


def rewrite(shard: Path, change: Callable[[list[dict]], list[dict]]) -> None:
    samples = [{k: v for k, v in s.items() if k != "__url__"} for s in read_raw_samples(shard)]
    shard.unlink()
    write_shard(shard, change(samples))


def set_member(shard: Path, ext: str, value: bytes | None, index: int = 0) -> None:
    def change(samples: list[dict]) -> list[dict]:
        if value is None:
            samples[index].pop(ext)
        else:
            samples[index][ext] = value
        return samples
    rewrite(shard, change)


def edit_info(root: Path, change: Callable[[dict], None]) -> None:
    path = root / schema.DATASET_JSON
    info = json.loads(path.read_text())
    change(info)
    path.write_text(json.dumps(info))


def raw_tar(shard: Path, members: dict[str, bytes]) -> None:
    shard.unlink()
    with tarfile.open(shard, "w") as tar:
        for name, data in members.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))


def first_sample(shard: Path) -> dict[str, bytes]:
    return next(iter(read_raw_samples(shard)))


def actions(value: np.ndarray) -> Callable[[Path], None]:
    return lambda root: set_member(root / "train-000000.tar", schema.ACTIONS_KEY, npy(value))


def pickled_npz() -> bytes:
    buf = io.BytesIO()
    np.savez(buf, frames=np.array([{"payload": 1}], dtype=object))
    return buf.getvalue()


def bad_key(name: str) -> Callable[[Path], None]:
    def make(root: Path) -> None:
        s = first_sample(root / "train-000000.tar")
        raw_tar(root / "train-000000.tar", {f"{name}.{ext}": v for ext, v in s.items() if not ext.startswith("__")})
    return make


class Payload:
    """A pickled object whose unpickling would call print: loading it must be refused."""

    def __reduce__(self) -> tuple:
        return (print, ("PAYLOAD RAN",))


def pickled_checkpoint(path: Path) -> Path:
    torch.save({"state_dict": {}, "hyper_parameters": {"loss_name": "imitation"}, "payload": Payload()}, path)
    return path


# -- the corpus: name -> (base dataset, how to break it, argv after the command, text the line names)
TRAIN0 = "train-000000.tar"
DATA_CASES: dict[str, tuple[str, Callable[[Path], None], str]] = {
    "float actions": ("features", actions(np.array([0, 1, 7], np.float32)), "actions.npy"),
    "action id 9": ("features", actions(np.array([0, 9, 7], np.int8)), "actions.npy"),
    "action id -5": ("features", actions(np.array([0, -5, 7], np.int8)), "actions.npy"),
    "frames/actions length mismatch": ("features", actions(np.array([0, 7], np.int8)), "steps"),
    "missing frames member": ("frames", lambda r: set_member(r / TRAIN0, schema.FRAMES_COMPRESSED_KEY, None), "frames.npy"),
    "pickled npz": ("frames", lambda r: set_member(r / TRAIN0, schema.FRAMES_COMPRESSED_KEY, pickled_npz()), "frames.npz"),
    "pickled actions": ("features", lambda r: set_member(r / TRAIN0, schema.ACTIONS_KEY,
                                                         npy(np.array([{}], dtype=object), allow_pickle=True)), "actions.npy"),
    "32x32 frames, dataset.json says 64x64": ("frames", lambda r: edit_info(r, lambda i: i.update(frame_shape=[64, 64, 3])),
                                              "frame_shape"),
    "zero-episode tar": ("features", lambda r: raw_tar(r / TRAIN0, {}), "no episodes"),
    "listed shard missing": ("features", lambda r: (r / "val-000000.tar").unlink(), "val-000000.tar"),
    "unlisted shard on disk": ("features", lambda r: shutil.copy(r / TRAIN0, r / "train-000007.tar"), "train-000007.tar"),
    "random bytes named .tar": ("features", lambda r: (r / TRAIN0).write_bytes(os.urandom(3000)), TRAIN0),
    "empty file named .tar": ("features", lambda r: (r / TRAIN0).write_bytes(b""), TRAIN0),
    "key with ../": ("features", bad_key("../../evil/ep"), "evil"),
    "absolute key": ("features", bad_key("/tmp/abs/ep"), "abs"),
    "key with spaces": ("features", bad_key("ep 1"), "ep 1"),
    "storage frames but features.npy": ("features", lambda r: edit_info(r, lambda i: i.update(storage="frames", frame_shape=[8, 8, 3])),
                                        "features.npy"),
    "feature_shape channels disagree": ("features", lambda r: edit_info(r, lambda i: i.update(feature_shape=[16, 7, 7])),
                                        "feature_shape"),
    "feature_shape not [C, 7, 7]": ("features", lambda r: edit_info(r, lambda i: i.update(feature_shape=[8, 5, 5])), "feature_shape"),
    "counts disagree": ("features", lambda r: edit_info(r, lambda i: i["counts"]["train"].update(explore=99)), "counts.train.explore"),
    "format_version 2": ("features", lambda r: edit_info(r, lambda i: i.update(format_version=2)), "format_version"),
    "dataset.json not JSON": ("features", lambda r: (r / schema.DATASET_JSON).write_text("{nope"), "dataset.json"),
    "dataset.json missing": ("features", lambda r: (r / schema.DATASET_JSON).unlink(), "dataset.json"),
    "unknown storage": ("features", lambda r: edit_info(r, lambda i: i.update(storage="pixels")), "storage"),
    "meta.json not JSON": ("features", lambda r: set_member(r / TRAIN0, schema.META_KEY, b"{nope"), "meta.json"),
    "meta task not in tasks": ("features", lambda r: set_member(r / TRAIN0, schema.META_KEY, b'{"task": "dance"}'), "dance"),
    "unknown member": ("features", lambda r: set_member(r / TRAIN0, "evil.pyd", b"x"), "evil.pyd"),
    "features wrong dtype": ("features", lambda r: set_member(r / TRAIN0, schema.FEATURES_KEY,
                                                              npy(np.zeros((3, 8, 7, 7), np.float32))), "features.npy"),
}


def _files(*roots: Path) -> set[Path]:
    return {p for root in roots if root.exists() for p in root.rglob("*")}


def check_one_line(code: object, err: str, names: str) -> str:
    assert code not in (0, None), err
    assert "Traceback" not in err and "Caught " not in err, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, lines
    assert names in lines[0], lines[0]
    return lines[0]


def run_main(argv: list[str], capfd: pytest.CaptureFixture[str]) -> tuple[object, str]:
    capfd.readouterr()
    with pytest.raises(SystemExit) as exc:
        main(argv)
    out, err = capfd.readouterr()
    assert "PAYLOAD RAN" not in out + err
    return exc.value.code, err


def broken_copy(request: pytest.FixtureRequest, base: str, tmp_path: Path, breaker: Callable[[Path], None]) -> Path:
    root = tmp_path / "data"
    shutil.copytree(request.getfixturevalue(base), root)
    breaker(root)
    return root


@pytest.mark.parametrize("case", sorted(DATA_CASES))
def test_bad_dataset_fit(case: str, request: pytest.FixtureRequest, tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    base, breaker, names = DATA_CASES[case]
    root = broken_copy(request, base, tmp_path, breaker)
    before = _files(tmp_path)
    run = tmp_path / "run"
    code, err = run_main(["fit", f"--data.root={root}", f"--trainer.default_root_dir={run}", *FIT], capfd)
    check_one_line(code, err, names)
    assert _files(tmp_path) == before  # no run folder, nothing added to the dataset


@pytest.mark.parametrize("command", ["baselines", "probe", "embed"])
@pytest.mark.parametrize("case", ["float actions", "random bytes named .tar", "listed shard missing"])
def test_bad_dataset_other_commands(command: str, case: str, request: pytest.FixtureRequest, tmp_path: Path, ckpt: Path,
                                    capfd: pytest.CaptureFixture[str]) -> None:
    base, breaker, names = DATA_CASES[case]
    root = broken_copy(request, "frames" if command == "embed" else base, tmp_path, breaker)
    before = _files(tmp_path)
    out = tmp_path / "out"
    argv = {
        "baselines": ["baselines", f"--data.root={root}", "--out", str(out / "b.json")],
        "probe": ["probe", f"--ckpt_path={ckpt}", f"--data.root={root}", "--task=objectnav", "--max_frames=20", f"--out={out}"],
        "embed": ["embed", f"--data.root={root}", "--out", str(out), "--no_progress"],
    }[command]
    code, err = run_main(argv, capfd)
    check_one_line(code, err, names)
    assert _files(tmp_path) == before


OPTION_CASES: dict[str, tuple[list[str], str]] = {
    "unknown --loss": (["--loss=imitatoin"], "--loss"),
    "--loss_args.horizon=abc": (["--loss=cpca", "--loss_args.horizon=abc"], "--loss_args.horizon"),
    "--loss_args unknown key": (["--loss=cpca", "--loss_args.horizn=8"], "horizn"),
    "--loss_args bad value": (["--loss=cpca", "--loss_args.horizon=-3"], "horizon"),
    "--trainer.max_steps=-5": (["--trainer.max_steps=-5"], "--trainer.max_steps"),
    "--trainer.max_steps=0": (["--trainer.max_steps=0"], "--trainer.max_steps"),
    "--trainer.max_epochs=0": (["--trainer.max_epochs=0"], "--trainer.max_epochs"),
    "--trainer.max_steps=abc": (["--trainer.max_steps=abc"], "--trainer.max_steps"),
    "--trainer.precision=13": (["--trainer.precision=13"], "--trainer.precision"),
    "--trainer.callbacks=no.such.Class": (["--trainer.callbacks=no.such.Class"], "--trainer.callbacks"),
    "unknown option": (["--nonsense=1"], "--nonsense"),
    "--model.hidden_size=1.5": (["--model.hidden_size=1.5"], "--model.hidden_size"),
    "--data.num_workers=x": (["--data.num_workers=x"], "--data.num_workers"),
    "--data.max_frames_per_batch=0": (["--data.max_frames_per_batch=0"], "--data.max_frames_per_batch"),
    "--budget.max_frames=0": (["--budget.max_frames=0"], "max_frames"),
    "--data.tasks unknown": (["--data.tasks=dance"], "--data.tasks"),
    "--probe.tasks unknown": (["--probe.enabled=true", "--probe.tasks=[dance]"], "--probe.tasks"),
    "--model.backbone unknown": (["--model.backbone=nope"], "nope"),
    "--ckpt_path missing": (["--ckpt_path=/no/such.ckpt"], "--ckpt_path"),
}


@pytest.mark.parametrize("case", sorted(OPTION_CASES))
def test_bad_fit_option(case: str, features: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    extra, names = OPTION_CASES[case]
    run = tmp_path / "run"
    code, err = run_main(["fit", f"--data.root={features}", f"--trainer.default_root_dir={run}", *FIT, *extra], capfd)
    line = check_one_line(code, err, names)
    assert not run.exists()
    if case == "unknown --loss":
        assert "imitatoin" in line and "imitation" in line and "cpca" in line  # the value and the accepted ones


@pytest.mark.parametrize(("command", "kind"), [("fit", "text file"), ("fit", "pickled payload"), ("fit", "weights only (fit)"),
                                               ("validate", "text file"), ("validate", "pickled payload")])
def test_bad_ckpt_path(command: str, kind: str, features: Path, ckpt: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    path = {"text file": lambda: (tmp_path / "x.ckpt").write_text("not a checkpoint") and tmp_path / "x.ckpt",
            "pickled payload": lambda: pickled_checkpoint(tmp_path / "x.ckpt"),
            "weights only (fit)": lambda: ckpt}[kind]()
    run = tmp_path / "run"
    code, err = run_main([command, f"--data.root={features}", f"--trainer.default_root_dir={run}", *FIT, f"--ckpt_path={path}"], capfd)
    check_one_line(code, err, "--ckpt_path")
    assert not run.exists()


@pytest.mark.parametrize("kind", ["missing", "text file", "pickled payload", "not ours"])
def test_fit_and_probe_read_a_bad_checkpoint_alike(kind: str, features: Path, tmp_path: Path,
                                                   capfd: pytest.CaptureFixture[str]) -> None:
    """Both open ``--ckpt_path`` with the artifacts layer's one reader: the same file, the same line."""
    path = tmp_path / "x.ckpt"
    if kind == "text file":
        path.write_text("not a checkpoint")
    elif kind == "pickled payload":
        pickled_checkpoint(path)
    elif kind == "not ours":
        torch.save({"state_dict": {}, "hyper_parameters": {}}, path)
    fit_code, fit_err = run_main(["fit", f"--data.root={features}", f"--trainer.default_root_dir={tmp_path / 'run'}", *FIT,
                           f"--ckpt_path={path}"], capfd)
    probe_code, probe_err = run_main(["probe", f"--data.root={features}", f"--ckpt_path={path}", "--max_frames=20",
                             f"--out={tmp_path / 'out'}"], capfd)
    fit_line = check_one_line(fit_code, fit_err, f"--ckpt_path: {path}: ").split("error: ", 1)[1]
    probe_line = check_one_line(probe_code, probe_err, f"--ckpt_path: {path}: ").split("error: ", 1)[1]
    reason = {"missing": "pretraining checkpoint not found", "text file": "not a loadable checkpoint (",
              "pickled payload": "not a loadable checkpoint (it holds pickled Python objects",
              "not ours": "not an embodied-aux pretraining checkpoint"}[kind]
    assert reason in fit_line and reason in probe_line
    if kind != "not ours":  # the reader's own lines; the checks after it name what each command needs
        assert fit_line == probe_line


PROBE_CASES: dict[str, tuple[list[str], str]] = {
    "--task=nonexistent": (["--task=nonexistent"], "--task"),
    "--k=x": (["--k=x"], "--k"),
    "--max_frames=0": (["--max_frames=0"], "--max_frames"),
    "no checkpoint, not end-to-end": (["--ckpt_path=null"], "--ckpt_path"),
    "text checkpoint": (["--ckpt_path=TEXT"], "x.ckpt"),
    "pickled checkpoint": (["--ckpt_path=PICKLED"], "x.ckpt"),
}


@pytest.mark.parametrize("case", sorted(PROBE_CASES))
def test_bad_probe_input(case: str, features: Path, ckpt: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    extra, names = PROBE_CASES[case]
    if "TEXT" in extra[0]:
        (tmp_path / "x.ckpt").write_text("not a checkpoint")
    if "PICKLED" in extra[0]:
        pickled_checkpoint(tmp_path / "x.ckpt")
    extra = [e.replace("TEXT", str(tmp_path / "x.ckpt")).replace("PICKLED", str(tmp_path / "x.ckpt")) for e in extra]
    out = tmp_path / "out"
    before = _files(tmp_path)
    code, err = run_main(["probe", f"--data.root={features}", f"--ckpt_path={ckpt}", "--max_frames=20", f"--out={out}", *extra], capfd)
    check_one_line(code, err, names)
    assert _files(tmp_path) == before


OTHER_CASES: dict[str, tuple[list[str], str]] = {
    "embed --batch_size=0": (["embed", "--data.root=DATA", "--out", "OUT", "--batch_size", "0"], "--batch_size"),
    "embed unknown backbone": (["embed", "DATA", "--out", "OUT", "--backbone", "nope"], "nope"),
    "embed a feature dataset": (["embed", "FEATURES", "--out", "OUT"], "feature dataset"),
    "baselines --k=x": (["baselines", "--data.root=DATA", "--k=x"], "--k"),
    "baselines missing --data.root": (["baselines"], "--data.root"),
    "make-data unknown preset": (["make-data", "--preset", "huge", "--out", "OUT"], "huge"),
    "unknown command": (["fitt"], "fitt"),
    "embed --batch_size=x": (["embed", "--data.root=DATA", "--out", "OUT", "--batch_size=x"], "--batch_size"),
    "embed --batch-size=x (old spelling)": (["embed", "DATA", "--out", "OUT", "--batch-size=x"], "--batch_size"),
    "study unknown option": (["study", "--nonsense", "--out=OUT"], "--nonsense"),
    "study --config missing": (["study", "--config=/no/such.yaml"], "--config"),
    "losses unknown option": (["losses", "--nonsense"], "--nonsense"),
    "new-plugin without a name": (["new-plugin"], "NAME is required"),
    "validate without --ckpt_path": (["validate", "--data.root=FEATURES", "--trainer.logger=false"], "--ckpt_path"),
    "probe task missing from the data": (["probe", "--data.root=DATA", "--end_to_end=true", "--task=leave_and_return",
                                          "--out=OUT"], "leave_and_return"),
}


@pytest.mark.parametrize("case", sorted(OTHER_CASES))
def test_bad_other_command(case: str, frames: Path, features: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    argv, names = OTHER_CASES[case]
    out = tmp_path / "out"
    argv = [a.replace("FEATURES", str(features)).replace("DATA", str(frames)).replace("OUT", str(out)) for a in argv]
    if case == "unknown command":  # prints the usage after its one error line (the list of commands)
        code, err = run_main(argv, capfd)
        assert code == 2 and names in err.splitlines()[0] and "Traceback" not in err
        return
    code, err = run_main(argv, capfd)
    check_one_line(code, err, names)
    assert not out.exists()


def test_probe_rerun_after_a_bad_checkpoint_works(features: Path, ckpt: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    """A failed probe leaves no probe-config.json behind that would refuse the corrected rerun."""
    out = tmp_path / "probe"
    argv = ["probe", f"--data.root={features}", "--task=objectnav", "--max_frames=20", f"--out={out}", "--accelerator=cpu"]
    code, err = run_main([*argv, f"--ckpt_path={pickled_checkpoint(tmp_path / 'bad.ckpt')}"], capfd)
    check_one_line(code, err, "bad.ckpt")
    assert not out.exists()
    capfd.readouterr()
    with pytest.raises(SystemExit) as exc:
        main([*argv, f"--ckpt_path={ckpt}"])
    assert exc.value.code == 0
    err = capfd.readouterr().err
    assert "probe: task objectnav, seed 0, budget 20 frames" in err  # the line per probe
    assert (out / "result.json").is_file()


def test_loader_worker_error_is_one_line(features: Path, tmp_path: Path) -> None:
    """NaN features are found when a loader worker decodes the sample (not at startup): still one line."""
    root = tmp_path / "data"
    shutil.copytree(features, root)
    shard = root / TRAIN0
    shape = np.load(io.BytesIO(first_sample(shard)[schema.FEATURES_KEY])).shape
    set_member(shard, schema.FEATURES_KEY, npy(np.full(shape, np.nan, np.float16)))
    run = tmp_path / "run"
    env = {**os.environ, "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    args = [a for a in FIT if not a.startswith("--data.num_workers")]
    proc = subprocess.run([sys.executable, "-m", "embodied_aux", "fit", f"--data.root={root}", f"--trainer.default_root_dir={run}",
                           *args, "--data.num_workers=1", "--data.tasks=explore,objectnav,leave_and_return",
                           "--budget.max_frames=100000", "--trainer.max_epochs=3"],
                          env=env, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr and "Caught" not in proc.stderr and "worker process" not in proc.stderr, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if "error" in line.lower()]
    assert len(errors) == 1 and TRAIN0 in errors[0] and "non-finite" in errors[0], proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == errors[0]
    assert not run.exists() or not list(run.rglob("*.ckpt"))


def corrupt_pixels(root: Path) -> None:
    """Damage the deflate stream of one sample's frames.npz past its .npy header: only decoding finds it."""
    def change(samples: list[dict]) -> list[dict]:
        data = bytearray(samples[1][schema.FRAMES_COMPRESSED_KEY])
        for i in range(len(data) // 2, len(data) - 200):  # the zip directory (the last ~100 bytes) stays intact
            data[i] ^= 0x5A
        samples[1][schema.FRAMES_COMPRESSED_KEY] = bytes(data)
        return samples
    rewrite(root / TRAIN0, change)


def test_embed_failing_mid_shard_is_one_line_and_leaves_nothing(frames: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    root = broken_copy_of(frames, tmp_path, corrupt_pixels)
    out = tmp_path / "out"
    code, err = run_main(["embed", f"--data.root={root}", "--out", str(out), "--no_progress"], capfd)
    check_one_line(code, err, "sample 'ep_000001'")
    assert "Exception ignored" not in err and not out.exists()
    import gc

    gc.collect()  # a TarWriter left to the garbage collector would complain now
    assert "Exception ignored" not in capfd.readouterr().err


def broken_copy_of(base: Path, tmp_path: Path, breaker: Callable[[Path], None]) -> Path:
    root = tmp_path / "data"
    shutil.copytree(base, root)
    breaker(root)
    return root


SUBPROCESS_CASES: dict[str, tuple[list[str], str]] = {
    "constructor rejects --data.max_frames_per_batch=0": (["--data.max_frames_per_batch=0"], "--data.max_frames_per_batch"),
    "constructor rejects --budget.max_frames=0": (["--budget.max_frames=0"], "max_frames"),
    "Trainer rejects --trainer.accelerator=tpu": (["--trainer.accelerator=tpu"], "--trainer"),
    "--loss_args.horizon=abc": (["--loss=cpca", "--loss_args.horizon=abc"], "--loss_args.horizon"),
}


# one case runs by default (a subprocess costs seconds); the others with the slow tests
@pytest.mark.parametrize("case", [c if c.startswith("constructor rejects --data") else pytest.param(c, marks=pytest.mark.slow)
                                  for c in sorted(SUBPROCESS_CASES)])
def test_bad_fit_option_in_a_real_process(case: str, features: Path, tmp_path: Path) -> None:
    """As a user runs it: Lightning's own log lines (its "Seed set to N") must not precede the error."""
    extra, names = SUBPROCESS_CASES[case]
    run = tmp_path / "run"
    env = {**os.environ, "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    proc = subprocess.run([sys.executable, "-m", "embodied_aux", "fit", f"--data.root={features}",
                           f"--trainer.default_root_dir={run}", *FIT, *extra], env=env, capture_output=True, text=True, timeout=120)
    check_one_line(proc.returncode, proc.stderr, names)
    assert not run.exists()
