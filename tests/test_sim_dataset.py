"""make-data: episodes, termination criteria, splits, determinism, resumption, errors, preview."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from embodied_aux.data import schema
from embodied_aux.data.shards import iter_shard, list_shards, read_dataset_info
from embodied_aux.errors import UserError
from embodied_aux.sim.cli import make_data_main, preview_main
from embodied_aux.sim.experts import CENTRE_RADIUS, build_world, object_visible
from embodied_aux.sim.world import _rect_distance


def _episodes(root: Path) -> list[dict]:  # type: ignore[type-arg]
    return [ep for split in schema.SPLITS for shard in list_shards(root, split) for ep in iter_shard(shard)]


def test_dataset_json_and_shards(tiny_data: Path) -> None:
    info = read_dataset_info(tiny_data)
    assert info["storage"] == "frames" and info["frame_shape"] == [64, 64, 3]
    assert info["tasks"] == ["explore", "objectnav", "leave_and_return"]
    assert len(info["object_types"]) >= 30 and info["room_types"]
    assert len(info["shards"]["train"]) % 2 == 1 and len(info["shards"]["val"]) >= 2
    eps = _episodes(tiny_data)
    for split in schema.SPLITS:
        names = [p.name for p in list_shards(tiny_data, split)]
        assert names == info["shards"][split]
        mine = [e for e in eps if e["meta"]["split"] == split]
        assert info["counts"][split]["frames"] == sum(len(e["actions"]) for e in mine)
        for task in info["tasks"]:
            assert info["counts"][split][task] == sum(e["meta"]["task"] == task for e in mine) > 0
    keys = [e["key"].rsplit("/", 1)[-1] for e in eps]
    assert len(set(keys)) == len(keys)
    for e in eps:
        m = e["meta"]
        assert e["frames"].shape == (len(e["actions"]), 64, 64, 3)
        assert len(m["poses"]) == len(m["rooms"]) == len(e["actions"]) == m["length"]
        assert e["actions"][-1] == schema.DONE and (e["actions"][:-1] != schema.DONE).all()
        assert m["task"] == "explore" or (e["actions"] != schema.SUBDONE).all()
        assert e["key"].rsplit("/", 1)[-1] == f"h{m['house']:06d}-e{m['episode']:04d}-{m['task']}"
    size = sum(p.stat().st_size for p in tiny_data.glob("*.tar"))
    assert size / sum(len(e["actions"]) for e in eps) < 4096  # bytes per 64x64 frame, all overheads included


def test_splits_are_disjoint_by_house(tiny_data: Path) -> None:
    houses: dict[str, set[int]] = {s: set() for s in schema.SPLITS}
    for split in schema.SPLITS:
        for shard in list_shards(tiny_data, split):
            for e in iter_shard(shard):
                assert e["meta"]["split"] == split
                houses[split].add(e["meta"]["house"])
    assert all(houses.values())
    assert not (houses["train"] & houses["val"] or houses["train"] & houses["test"] or houses["val"] & houses["test"])


def _replay(nav, meta, actions) -> None:  # type: ignore[no-untyped-def]
    """Poses in meta are what the simulator gives when it replays the actions."""
    x, z, h = meta["poses"][0]
    pose = (round(x / 0.125), round(z / 0.125), round(h / 30) % 12)
    for t, a in enumerate(actions):
        assert np.allclose(nav.world(pose), meta["poses"][t])
        assert nav.room_at(pose) == meta["rooms"][t]
        pose = nav.step_pose(pose, int(a))


def test_termination_criteria_hold_on_every_episode(tiny_data: Path) -> None:
    info = read_dataset_info(tiny_data)
    seed = info["generator"]["seed"]
    worlds: dict[int, tuple] = {}  # type: ignore[type-arg]
    for e in _episodes(tiny_data):
        m, actions = e["meta"], e["actions"]
        if m["house"] not in worlds:
            worlds[m["house"]] = build_world(seed, m["house"])
        house, nav = worlds[m["house"]]
        _replay(nav, m, actions)
        x, z, hd = m["poses"][-1]
        if m["task"] == "objectnav":
            assert info["object_types"][m["goal_object"]] == m["goal_object_name"]
            ok = [k for k, o in enumerate(house.objects) if o.type == m["goal_object"]
                  and _rect_distance(np.array(x), np.array(z), o.x - o.w / 2, o.z - o.d / 2, o.x + o.w / 2, o.z + o.d / 2) <= 1.0
                  and object_visible(house, np.array([x]), np.array([z]), np.array([hd]), k)[0]]
            assert ok, m
            assert m["return_start"] is None
        elif m["task"] == "leave_and_return":
            rs = m["return_start"]
            assert 0 < rs < len(actions) - 1 and m["goal_object"] is None
            ax, az = m["a_position"]
            bx, bz = m["b_position"]
            assert np.hypot(x - ax, z - az) <= 1.0 + 1e-9
            assert np.hypot(m["poses"][rs][0] - bx, m["poses"][rs][1] - bz) <= 0.2 + 1e-9
            assert np.hypot(bx - ax, bz - az) >= 2.0
        elif m["task"] == "explore":
            centres = np.asarray(m["room_centres"])
            poses = np.asarray(m["poses"])[:, :2]
            assert len(centres) == len(house.rooms)
            d = np.hypot(poses[:, None, 0] - centres[None, :, 0], poses[:, None, 1] - centres[None, :, 1])
            assert (d.min(axis=0) <= CENTRE_RADIUS + 1e-9).all()  # every room centre visited
            subdones = np.flatnonzero(actions == schema.SUBDONE).tolist()
            assert subdones == m["subdone_steps"] and len(subdones) == len(house.rooms) - 1
            for t, room in zip(subdones + [len(actions) - 1], m["room_order"]):
                assert d[t, room] <= CENTRE_RADIUS + 1e-9  # subdone / done emitted at the centre
            assert sorted(m["room_order"]) == list(range(len(house.rooms)))


def _dead_pid() -> int:
    """The pid of a process that has exited and been reaped (a killed writer's)."""
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def _build(out: Path, *extra: str) -> int | None:
    return make_data_main(["--preset", "tiny", "--out", str(out), "--houses", "3", "--episodes_per_house", "1",
                           "--no_progress", *extra])


def _bytes(root: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(root.iterdir()) if p.is_file()}


def test_same_seed_same_bytes_across_runs_and_workers(tmp_path: Path) -> None:
    _build(tmp_path / "a", "--workers", "1", "--tasks", "explore,objectnav,leave_and_return,random_walk")
    time.sleep(1.1)  # a different wall-clock second: timestamps must not leak into the bytes
    _build(tmp_path / "b", "--workers", "2", "--tasks", "explore,objectnav,leave_and_return,random_walk")
    a, b = _bytes(tmp_path / "a"), _bytes(tmp_path / "b")
    assert a.keys() == b.keys() and "dataset.json" in a
    assert all(a[k] == b[k] for k in a)
    _build(tmp_path / "c", "--workers", "1", "--seed", "1")
    assert _bytes(tmp_path / "c")["train-000000.tar"] != a["train-000000.tar"]
    rw = [e for e in _episodes(tmp_path / "a") if e["meta"]["task"] == "random_walk"]
    assert rw and all(len(e["actions"]) == 64 and (e["actions"][:-1] < 6).all() for e in rw)


def test_interrupted_generation_resumes(tmp_path: Path) -> None:
    out = tmp_path / "d"
    _build(out, "--workers", "1")
    before = _bytes(out)
    stamps = {p.name: p.stat().st_mtime_ns for p in out.glob("*.tar")}
    # simulate a run killed mid-way: one shard never finished (only its temporary file exists),
    # dataset.json not yet written, the progress record still there
    (out / "val-000000.tar").unlink()
    (out / f".val-000000.tar.tmp-{_dead_pid()}").write_bytes(b"half a tar")  # its writer is gone
    (out / "dataset.json").unlink()
    (out / ".make-data.json").write_text(json.dumps(json.loads(before["dataset.json"])["generator"], indent=1, sort_keys=True))
    _build(out, "--workers", "1")
    after = _bytes(out)
    assert after == before
    assert not list(out.glob(".*tmp*"))
    for name, ns in stamps.items():
        if name != "val-000000.tar":
            assert (out / name).stat().st_mtime_ns == ns  # complete shards were not rewritten
    # a truncated shard under a final name (e.g. copied partially) is detected and rebuilt
    (out / "test-000000.tar").write_bytes(before["test-000000.tar"][:1000])
    (out / "dataset.json").unlink()
    _build(out, "--workers", "1")
    assert _bytes(out) == before


def test_other_settings_in_existing_dataset_is_one_clear_error(tmp_path: Path) -> None:
    out = tmp_path / "e"
    _build(out, "--workers", "1")
    with pytest.raises(UserError, match="other settings.*seed"):
        _build(out, "--workers", "1", "--seed", "5")


@pytest.mark.parametrize("args, message", [
    (["--preset", "huge"], "--preset: 'huge' is not accepted"),
    (["--tasks", "explore,fly"], "'fly' is not accepted"),
    (["--houses", "0"], "at least 3 houses"),
    (["--episodes_per_house", "0"], "--episodes_per_house: must be at least 1"),
    (["--episodes-per-house", "0"], "--episodes_per_house: must be at least 1"),  # the old spelling, same option
    (["--resolution", "4"], "between 16 and 512"),
    (["--workers", "-1"], "--workers"),
    (["--bogus"], "unknown option.*--bogus"),
])
def test_bad_options_are_user_errors(tmp_path: Path, args: list[str], message: str) -> None:
    with pytest.raises(UserError, match=message):
        make_data_main(["--out", str(tmp_path / "x"), *args])


def test_unwritable_or_foreign_output_is_a_user_error(tmp_path: Path) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(UserError, match="--out"):
        _build(f / "sub")
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(UserError, match="not an embodied-aux dataset"):
        _build(foreign)
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        with pytest.raises(UserError, match="not writable"):
            _build(ro)


def test_cli_prints_one_line_and_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from embodied_aux.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["make-data", "--preset", "nope", "--out", str(tmp_path / "y")])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--preset: 'nope' is not accepted" in err[0]


def test_preview_writes_a_png(tiny_data: Path, tmp_path: Path) -> None:
    for key in (None, "h000000-e0000-leave_and_return", "h000000-e0001-objectnav"):
        out = tmp_path / f"{key}.png"
        assert preview_main([f"--data.root={tiny_data}", "--out", str(out)] + (["--episode", key] if key else [])) == 0
        assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
    with pytest.raises(UserError, match="no episode"):
        preview_main([str(tiny_data), "--out", str(tmp_path / "z.png"), "--episode", "h999999-e0000-explore"])  # positional DATASET too
