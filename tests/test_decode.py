"""Decoding probes (`embodied_aux.decode`): known answers on the tiny simulator dataset, the cached
beliefs against the agent's own forward pass, the intervals, and bad options.

The known-answer tests replace the agent by a representation made from the episode's poses (a
linear function of the position, or noise), so what the decoders must find is known exactly; the
houses of the test split are never seen in training.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from embodied_aux.cli import main
from embodied_aux.decode.result import DecodeResult, EpisodeSums
from embodied_aux.decode.settings import DecodeSettings
from embodied_aux.decode.targets import TARGETS, episode_targets, house_geometry
from embodied_aux.wandb_mode import WandbTarget

HIDDEN = 16


def _checkpoint(path: Path) -> Path:
    """A pretraining checkpoint on frames (random_conv, 8 channels): weights as initialised with seed 1
    (with seed 0 they would be exactly the untrained control's of ``--seed=0``)."""
    from embodied_aux.losses.registry import get_entry
    from embodied_aux.pretrain import PretrainModule

    torch.manual_seed(1)
    loss = get_entry("imitation").load()()
    module = PretrainModule(loss_name="imitation", backbone="random_conv", backbone_args={"channels": 8}, hidden_size=HIDDEN, loss=loss)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams)}, path)
    return path


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _checkpoint(tmp_path_factory.mktemp("decode") / "model.ckpt")


def _pose_rows(kind: str, seed: int = 0):  # type: ignore[no-untyped-def]
    """A stand-in for `agent_rows`: beliefs that are a fixed linear function of the position relative
    to the start (``kind="position"``) or noise (``"random"``), 16 wide; observations: noise."""
    mix = np.random.default_rng(seed).standard_normal((2, HIDDEN))
    rng = np.random.default_rng(seed + 1)

    def rows(agent: Any, features: Any, batch: Any) -> tuple[np.ndarray, np.ndarray]:
        out = []
        for meta, n in zip(batch.meta, batch.lengths.tolist()):
            pos = episode_targets(meta, n, None, [TARGETS["position"]]).values["position"]
            out.append(pos @ mix if kind == "position" else rng.standard_normal((n, HIDDEN)))
        beliefs = np.concatenate(out).astype(np.float32)
        return beliefs, rng.standard_normal((len(beliefs), 8)).astype(np.float32)

    return rows


def _decode(monkeypatch: pytest.MonkeyPatch, kind: str, ckpt: Path, data: Path, out: Path, **settings: Any) -> DecodeResult:
    from embodied_aux.artifacts import PretrainedAgent
    from embodied_aux.decode import run as run_module

    monkeypatch.setattr(run_module, "agent_rows", _pose_rows(kind))
    base = dict(tasks=("objectnav",), train_episodes=None, val_episodes=None, test_episodes=None, controls=("constant", "shuffled"),
                decoders=("linear",), targets=("position", "room_type"))
    return run_module.run_decode(PretrainedAgent.load(ckpt), data, out, DecodeSettings(**{**base, **settings}), wandb=WandbTarget("disabled"),
                                 log=lambda m: None)


def test_a_belief_linear_in_position_decodes_it_and_noise_does_not(tiny_data: Path, ckpt: Path, tmp_path: Path,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    linear = _decode(monkeypatch, "position", ckpt, tiny_data, tmp_path / "linear")
    noise = _decode(monkeypatch, "random", ckpt, tiny_data, tmp_path / "noise")
    from embodied_aux.stats import house_of

    with np.load(tmp_path / "linear" / "beliefs.npz", allow_pickle=False) as z:  # held-out houses
        train, test = ({house_of(str(k)) for k in z[f"objectnav.{s}.keys"]} for s in ("train", "test"))
    assert train and test and not train & test
    sums = linear.load_sums()
    r2 = linear.score("objectnav", "position", "r2")
    assert r2 is not None and r2["value"] > 0.99 and r2["ci"][0] > 0.98, r2
    err = linear.score("objectnav", "position", "error")
    assert err is not None and err["value"] < 0.05 and err["unit"] == "m"
    r2_noise = noise.score("objectnav", "position", "r2")
    assert r2_noise is not None and abs(r2_noise["value"]) < 0.15, r2_noise
    # the constant predictor is the reference of R²: exactly 0
    const = linear.score("objectnav", "position", "r2", "constant", "constant")
    assert const is not None and const["value"] == pytest.approx(0.0, abs=1e-12)
    # shuffled across episodes, the position is another episode's: ~ chance, and the selectivity ~ 1
    shuffled = linear.score("objectnav", "position", "r2", "shuffled", "linear")
    assert shuffled is not None and shuffled["value"] < 0.2, shuffled
    assert r2["selectivity"][0] > 0.7 and r2["selectivity"][1] > 0.5
    assert set(sums.keys) == {"objectnav"} and len(sums.keys["objectnav"]) == linear.episodes["objectnav"]["test"]
    table = (tmp_path / "linear" / "decode.md").read_text()
    assert "| objectnav | position | r2 |" in table


def test_cached_beliefs_are_the_agents_forward_pass(tiny_data: Path, ckpt: Path, tmp_path: Path) -> None:
    from embodied_aux.artifacts import PretrainedAgent
    from embodied_aux.backbones import batch_features
    from embodied_aux.decode.beliefs import iter_batches, select_episodes, split_refs
    from embodied_aux.decode.run import run_decode

    settings = DecodeSettings(tasks=("leave_and_return",), train_episodes=4, val_episodes=2, test_episodes=2, targets=("steps",),
                              controls=("untrained",), decoders=("linear",), max_frames_per_batch=64)
    res = run_decode(PretrainedAgent.load(ckpt), tiny_data, tmp_path / "d", settings, wandb=WandbTarget("disabled"), log=lambda m: None)
    assert res.episodes["leave_and_return"] == {"train": 4, "val": 2, "test": 2}
    with np.load(tmp_path / "d" / "beliefs.npz", allow_pickle=False) as z:
        cached, keys = z["leave_and_return.test.rep.belief"], [str(k) for k in z["leave_and_return.test.keys"]]
        untrained = z["leave_and_return.test.rep.untrained"]
    agent = PretrainedAgent.load(ckpt)
    refs = select_episodes(split_refs(tiny_data, "test", "leave_and_return"), 2)
    rows = []
    for batch in iter_batches(refs, 10_000):  # one episode at a time would do too: the GRU reads each episode alone
        for i in range(batch.batch_size):
            n = int(batch.lengths[i])
            with torch.no_grad():
                feats = batch_features(agent.backbone.eval(), batch)[i:i + 1, :n]
                out = agent.agent.eval()(feats, batch.lengths[i:i + 1], None, None, actions=batch.actions[i:i + 1, :n])
            rows.append(out.beliefs[0].numpy())
        assert list(batch.keys) == keys
    expected = np.concatenate(rows)
    assert cached.shape == expected.shape == (int(sum(r.length for r in refs)), HIDDEN)
    np.testing.assert_allclose(cached, expected, rtol=0, atol=1e-5)
    assert not np.allclose(untrained, cached)  # the untrained control has its own (random) weights
    # a rerun of the finished run reads it back instead of recomputing
    again = run_decode(PretrainedAgent.load(ckpt), tiny_data, tmp_path / "d", settings, wandb=WandbTarget("disabled"), log=lambda m: None)
    assert again == res


def _same_run(a: Path, b: Path) -> None:
    """Two decoding runs' results are byte-identical: every figure and every per-episode sum and cached row."""
    ra, rb = DecodeResult.from_json(a / "decode.json"), DecodeResult.from_json(b / "decode.json")
    assert ra.scores == rb.scores and ra.episodes == rb.episodes and ra.steps == rb.steps
    for name in ("sums.npz", "beliefs.npz"):
        with np.load(a / name, allow_pickle=False) as za, np.load(b / name, allow_pickle=False) as zb:
            assert sorted(za.files) == sorted(zb.files)
            for f in za.files:
                if f != "config":
                    assert za[f].dtype == zb[f].dtype and za[f].tobytes() == zb[f].tobytes(), f


def test_the_episode_cache_built_and_reused_gives_identical_results(tiny_data: Path, ckpt: Path, tmp_path: Path,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """The episodes and targets a first run writes to the episode cache are what a second run reads
    (without indexing a split or computing a target), and the results are byte-identical to a run
    without the cache; a cache of other settings, data or version is rebuilt, never read."""
    from embodied_aux.artifacts import PretrainedAgent
    from embodied_aux.decode import run as run_module
    from embodied_aux.decode.episodes import fingerprint

    settings = DecodeSettings(tasks=("objectnav", "leave_and_return"), train_episodes=6, val_episodes=3, test_episodes=3,
                              targets=("position", "past_position_5", "room_type", "visited_map", "reachability"),
                              controls=("memoryless", "constant", "shuffled"), decoders=("linear",))
    cache = tmp_path / "episodes"

    def decode(out: str, episode_cache: Path | None = cache) -> DecodeResult:
        return run_module.run_decode(PretrainedAgent.load(ckpt), tiny_data, tmp_path / out, settings, wandb=WandbTarget("disabled"),
                                     log=lambda m: None, episode_cache=episode_cache)

    decode("plain", None)
    decode("first")
    (made,) = cache.glob("episodes-*.npz")
    calls: list[str] = []
    real_index = run_module.index_split
    monkeypatch.setattr(run_module, "index_split", lambda *a: calls.append("index") or real_index(*a))
    real_targets = run_module.episode_targets
    monkeypatch.setattr(run_module, "episode_targets", lambda *a, **k: calls.append("targets") or real_targets(*a, **k))
    decode("second")
    assert calls == []  # read from the cache: no split indexed, no target computed
    _same_run(tmp_path / "plain", tmp_path / "first")
    _same_run(tmp_path / "plain", tmp_path / "second")
    assert list(cache.glob("episodes-*.npz")) == [made]

    # a file at the key's path made for something else (another version, a foreign copy) is rebuilt and rewritten
    with np.load(made, allow_pickle=False) as z:
        arrays = {f: z[f] for f in z.files}
    fp = json.loads(str(arrays["fingerprint"]))
    arrays["fingerprint"] = np.asarray(json.dumps({**fp, "version": -1}, sort_keys=True))
    with open(made, "wb") as f:
        np.savez(f, **arrays)
    decode("stale")
    assert calls.count("index") == 3 and calls.count("targets") > 0  # every split indexed once, for both tasks
    with np.load(made, allow_pickle=False) as z:
        assert json.loads(str(z["fingerprint"])) == fp
    _same_run(tmp_path / "plain", tmp_path / "stale")
    # the key changes with the data (a shard touched), the caps and the targets
    limits = {"train": 6, "val": 3, "test": 3}
    base = fingerprint(tiny_data, ["objectnav"], limits, {"objectnav": ["position"]})
    assert fingerprint(tiny_data, ["objectnav"], {**limits, "test": 4}, {"objectnav": ["position"]}) != base
    assert fingerprint(tiny_data, ["objectnav"], limits, {"objectnav": ["position", "steps"]}) != base
    shard = sorted(tiny_data.glob("*.tar"))[0]
    st = shard.stat()
    try:
        os.utime(shard, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))
        assert fingerprint(tiny_data, ["objectnav"], limits, {"objectnav": ["position"]}) != base
    finally:
        os.utime(shard, ns=(st.st_atime_ns, st.st_mtime_ns))


def test_house_targets_from_the_rebuilt_house(tiny_data: Path) -> None:
    """Reachability and the visited map from the house the dataset was generated with."""
    from embodied_aux.decode.beliefs import iter_batches, select_episodes, split_refs
    from embodied_aux.sim.experts import build_world

    info = json.loads((tiny_data / "dataset.json").read_text())
    batch = next(iter_batches(select_episodes(split_refs(tiny_data, "train", "objectnav"), 1), 10_000))
    meta, n = batch.meta[0], int(batch.lengths[0])
    geo = house_geometry(info["generator"]["seed"], meta["house"], meta["house_room_types"])
    house, nav = build_world(info["generator"]["seed"], meta["house"])
    assert np.array_equal(geo.free, nav.free) and geo.house.wall.tobytes() == house.wall.tobytes()
    t = episode_targets(meta, n, geo)
    reach = t.values["reachability"]
    # where the expert moved ahead and was not blocked, one step ahead is free; the visited map holds the path
    assert reach.shape == (n, 12) and t.values["visited_map"].shape == (n, 81)
    assert t.valid["visited_map"][:, 40].sum() == 0  # the agent's own cell is never scored
    assert t.values["steps"][:, 0].tolist() == list(range(n))
    assert t.valid["past_position_5"].sum() == max(0, n - 5)
    assert set(np.unique(t.values["target_in_view"])) <= {0.0, 1.0} and t.values["target_in_view"][-1, 0] == 1.0  # done: in view


def test_statistic_interval_is_the_accuracy_interval_for_a_ratio() -> None:
    from embodied_aux.decode.scores import STATISTICS
    from embodied_aux.stats import hierarchical_accuracy_ci, hierarchical_statistic_ci, hierarchical_statistic_difference_ci

    rng = np.random.default_rng(0)
    scored = rng.integers(5, 20, size=(3, 40))
    correct = rng.binomial(scored, 0.6)
    houses = [f"h{i // 4}" for i in range(40)]
    ratio = lambda s: s[..., 0] / s[..., 1]  # noqa: E731
    assert hierarchical_statistic_ci(np.stack([correct, scored], -1), houses, ratio) == hierarchical_accuracy_ci(correct, scored, houses)
    # R² of a perfect predictor is 1 in every resample; against itself a difference is exactly 0
    perfect = np.stack([np.zeros(40), rng.random(40) + 0.1], -1)
    iv = hierarchical_statistic_ci(perfect, houses, STATISTICS["r2"])
    assert (iv.value, iv.low, iv.high) == (1.0, 1.0, 1.0)
    d = hierarchical_statistic_difference_ci(perfect, perfect, houses, STATISTICS["r2"])
    assert (d.value, d.low, d.high) == (0.0, 0.0, 0.0)


def test_episode_sums_roundtrip(tmp_path: Path) -> None:
    sums = EpisodeSums({"objectnav": ["a/h000001-e0000-objectnav"]}, {"objectnav.belief.linear.steps.r2": np.array([[1.0, 2.0]])})
    back = EpisodeSums.load(sums.save(tmp_path / "sums.npz"))
    assert back.keys == sums.keys and np.array_equal(back.get("objectnav", "belief", "linear", "steps", "r2"), [[1.0, 2.0]])


@pytest.mark.parametrize("args, needle", [
    (["--out=OUT"], "--data.root"),
    (["--data.root=DATA"], "--out"),
    (["--data.root=DATA", "--out=OUT"], "--ckpt_path"),
    (["--data.root=DATA", "--out=OUT", "--ckpt_path=CKPT", "--untrained=true"], "--ckpt_path"),
    (["--data.root=DATA", "--out=OUT", "--ckpt_path=CKPT", "--tasks=[explore]"], "--tasks"),
    (["--data.root=DATA", "--out=OUT", "--ckpt_path=CKPT", "--train_episodes=1"], "--train_episodes"),
    (["--data.root=DATA", "--out=OUT", "--ckpt_path=CKPT", "--controls=[memory]"], "--controls"),
    (["--data.root=DATA", "--out=OUT", "--ckpt_path=CKPT", "--decoders=[]"], "--decoders"),
    (["--data.root=DATA", "--out=OUT", "--ckpt_path=CKPT", "--logistic_stride=0"], "--logistic_stride"),
    (["--data.root=DATA", "--out=OUT", "--ckpt_path=CKPT", "--targets=[altitude]"], "--targets"),
    (["--data.root=DATA", "--out=OUT", "--ckpt_path=MISSING"], "--ckpt_path"),
    (["--data.root=NODATA", "--out=OUT", "--ckpt_path=CKPT"], "dataset.json"),
])
def test_bad_options_are_one_line_errors(args: list[str], needle: str, tiny_data: Path, ckpt: Path, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    subs = {"DATA": str(tiny_data), "NODATA": str(tmp_path / "nothing"), "OUT": str(tmp_path / "out"), "CKPT": str(ckpt),
            "MISSING": str(tmp_path / "missing.ckpt")}
    argv = ["decode"] + [f"{a.partition('=')[0]}={subs.get(a.partition('=')[2], a.partition('=')[2])}" for a in args]
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("embodied-aux decode: error:") and needle in err, err
    assert "Traceback" not in err and not (tmp_path / "out").exists()


# ------------------------------------------------------------------------------------------------ the fits' numerics


def _correlated(n: int, d: int, seed: int = 0) -> np.ndarray:
    """Rows with a decaying spectrum, like a GRU's belief (some directions carry little variance)."""
    rng = np.random.default_rng(seed)
    return (rng.standard_normal((n, d)) * np.geomspace(3.0, 0.01, d)[None, :]) @ np.linalg.qr(rng.standard_normal((d, d)))[0]


def test_the_closed_form_ridge_path_is_ridge_at_each_penalty() -> None:
    """Every penalty of `RidgeSolver`'s path is ridge regression with an unpenalised intercept on the
    rows it is given (scikit-learn's ``Ridge(alpha=penalty * n)``), solved directly."""
    from embodied_aux.decode.decoders import RIDGE_PENALTIES, RidgeSolver

    rng = np.random.default_rng(1)
    x = _correlated(300, 12)
    y = x @ rng.standard_normal((12, 2)) + 0.5 * rng.standard_normal((300, 2)) + 3.0
    solver = RidgeSolver(x)
    sklearn = None
    try:
        import sklearn.linear_model as sklearn  # type: ignore[no-redef]
    except ImportError:
        pass
    for rows in (np.ones(300, bool), np.arange(300) % 7 != 0):  # all rows, and a subset (a past position's)
        n = int(rows.sum())
        xc, yc = x[rows] - x[rows].mean(0), y[rows] - y[rows].mean(0)
        for p in RIDGE_PENALTIES:
            fit = solver.fit(y, rows, x, y, np.ones(300, bool), penalties=(p,))
            direct = np.linalg.solve(xc.T @ xc + p * n * np.eye(12), xc.T @ yc)
            np.testing.assert_allclose(fit.weight, direct, rtol=1e-8, atol=1e-10)
            np.testing.assert_allclose(fit.bias, y[rows].mean(0) - x[rows].mean(0) @ direct, rtol=1e-8, atol=1e-10)
            if sklearn is not None:
                ref = sklearn.Ridge(alpha=p * n, solver="cholesky").fit(x[rows], y[rows])
                np.testing.assert_allclose(fit.weight, ref.coef_.T, rtol=1e-6, atol=1e-9)
    # all the rows are solved through one eigendecomposition (logistic regression's basis), the subset
    # through its Cholesky factors, one per penalty, each kept: nothing else was decomposed
    assert len(solver._eig) == 1 and len(solver._subsets) == 1
    subset_n = int((np.arange(300) % 7 != 0).sum())
    assert sorted(next(iter(solver._subsets.values()))[3]) == sorted(p * subset_n for p in RIDGE_PENALTIES)


def test_the_preconditioned_logistic_path_reaches_each_penalty_s_optimum() -> None:
    """`logistic_path` (float32 L-BFGS in the scaled principal axes, warm-started down the path, the
    gradient by hand) ends where a float64 reference solver of the same objective does, for a
    softmax with class weights and for map cells with unscored cells; with the default iteration
    cap, within a hundredth of each probability."""
    import scipy.optimize

    from embodied_aux.decode.decoders import LOGISTIC_PENALTIES, _class_weights, logistic_path
    from embodied_aux.decode.targets import Target

    rng = np.random.default_rng(2)
    n, d = 600, 16
    x = _correlated(n, d, 3)
    x = (x - x.mean(0)) / x.std(0)
    logits = x @ rng.standard_normal((d, 3))
    classes = np.argmax(logits + rng.gumbel(size=logits.shape), axis=1)
    cells = (x @ rng.standard_normal((d, 4)) + rng.logistic(size=(n, 4)) > 0.8).astype(np.float64)
    scored = rng.random((n, 4)) > 0.2
    softmax = Target("c", "classification", ("objectnav",), classes=4)  # class 3 never occurs
    cell_map = Target("m", "map", ("objectnav",))

    def reference(kind: str, p: float, k: int) -> np.ndarray:
        def f(theta: np.ndarray) -> tuple[float, np.ndarray]:
            w, b = theta[:-k].reshape(d, k), theta[-k:]
            z = x @ w + b
            if kind == "classification":
                cw = _class_weights(classes, k)[classes]
                z = z - z.max(1, keepdims=True)
                prob = np.exp(z) / np.exp(z).sum(1, keepdims=True)
                loss = -(cw * np.log(prob[np.arange(n), classes])).sum() / cw.sum()
                g = prob.copy()
                g[np.arange(n), classes] -= 1.0
                g *= (cw / cw.sum())[:, None]
            else:
                loss = ((np.logaddexp(0.0, z) - cells * z) * scored).sum() / scored.sum()
                g = (1.0 / (1.0 + np.exp(-z)) - cells) * scored / scored.sum()
            return loss + 0.5 * p * (w * w).sum(), np.concatenate([(x.T @ g + p * w).ravel(), g.sum(0)])

        res = scipy.optimize.minimize(f, np.zeros(d * k + k), jac=True, method="L-BFGS-B",
                                      options={"maxiter": 10_000, "gtol": 1e-12, "ftol": 1e-15})
        w, b = res.x[:-k].reshape(d, k), res.x[-k:]
        z = x @ w + b
        if kind == "classification":
            e = np.exp(z - z.max(1, keepdims=True))
            return e / e.sum(1, keepdims=True)
        return 1.0 / (1.0 + np.exp(-z))

    for target, y, valid, k in ((softmax, classes[:, None].astype(np.float64), np.ones(n, bool), 4),
                                (cell_map, cells, scored, 4)):
        fits = list(logistic_path(target, x, y, valid, max_iter=500))
        capped = list(logistic_path(target, x, y, valid))
        assert [f.penalty for f in fits] == [f.penalty for f in capped] == list(LOGISTIC_PENALTIES)
        for fit, fast in zip(fits, capped):
            ref = reference(target.kind, fit.penalty, k)
            np.testing.assert_allclose(fit.predict(x), ref, atol=2e-3)
            np.testing.assert_allclose(fast.predict(x), ref, atol=1e-2)


def test_logistic_on_rows_rotated_once_is_the_same_fit() -> None:
    """A design's train rows rotated once into the principal axes (`rotate`, shared by every target
    on them) give exactly the fit `fit_logistic` makes rotating them itself; a subset of the rotated
    rows (``logistic_stride``) is the fit on those rows."""
    from embodied_aux.decode.decoders import RidgeSolver, fit_logistic, rotate
    from embodied_aux.decode.targets import Target

    rng = np.random.default_rng(5)
    x = _correlated(400, 12, 1)
    cells = (x[:, :3] + rng.logistic(size=(400, 3)) > 0.5).astype(np.float64)
    classes = np.argmax(x[:, :4] + rng.gumbel(size=(400, 4)), axis=1)[:, None].astype(np.float64)
    basis = RidgeSolver(x).basis()
    z = rotate(x, basis)
    for t, y in ((Target("m", "map", ("objectnav",)), cells), (Target("c", "classification", ("objectnav",), classes=4), classes)):
        v = np.ones_like(y, dtype=bool) if t.kind == "map" else np.ones(400, dtype=bool)
        a = fit_logistic(t, x, y, v, x[:100], y[:100], v[:100], basis=basis)
        b = fit_logistic(t, x, y, v, x[:100], y[:100], v[:100], basis=basis, rotated=z)
        assert a.penalty == b.penalty and a.weight.tobytes() == b.weight.tobytes() and a.bias.tobytes() == b.bias.tobytes()
        even = np.arange(400) % 2 == 0
        c = fit_logistic(t, x[even], y[even], v[even], x[:100], y[:100], v[:100], basis=basis)
        d = fit_logistic(t, x, y[even], v[even], x[:100], y[:100], v[:100], basis=basis, rotated=z[torch.as_tensor(even)])
        np.testing.assert_allclose(c.weight, d.weight, rtol=0, atol=1e-6)


def test_the_float32_projection_keeps_the_top_components() -> None:
    """The memoryless control's principal components in float32 span what float64 finds."""
    from embodied_aux.decode.decoders import Projection

    rng = np.random.default_rng(4)
    x = (rng.standard_normal((500, 40)) * np.geomspace(10.0, 0.1, 40)[None, :]) @ np.linalg.qr(rng.standard_normal((40, 40)))[0]
    proj = Projection(x, 10)
    z = proj(x)
    assert z.shape == (500, 10)
    s = proj.scale(x)
    _, vecs = np.linalg.eigh(s.T @ s)
    top = vecs[:, ::-1][:, :10]
    cosines = np.linalg.svd(top.T @ np.asarray(proj.basis, dtype=np.float64), compute_uv=False)
    assert cosines.min() > 1 - 1e-5
    narrow = Projection(x[:20], 30)  # fewer rows than columns: the rows' Gram matrix, at most rows-1 components
    assert narrow(x).shape[1] <= 19


def test_the_mlp_decodes_a_nonlinear_target() -> None:
    """The MLP's shared trunk and sliced heads fit a regression, a class and a map target at once."""
    from embodied_aux.decode.decoders import fit_mlp
    from embodied_aux.decode.targets import TARGETS

    rng = np.random.default_rng(5)
    n = 3000
    x = rng.standard_normal((n, 8)).astype(np.float32)
    ys = {"steps": (x[:, :1] ** 2) * 3.0 + x[:, 1:2], "room_type": (x[:, 1:2] > 0).astype(np.float64) + 2 * (x[:, 2:3] > 0),
          "reachability": (np.abs(x[:, 3:4] + x[:, 4:5] * np.arange(12)[None, :] / 6) < 1).astype(np.float64)}
    valids = {"steps": np.ones(n, bool), "room_type": np.ones(n, bool), "reachability": rng.random((n, 12)) > 0.1}
    targets = [TARGETS[k] for k in ys]
    tr, va = slice(0, 2400), slice(2400, n)
    predict = fit_mlp(targets, x[tr], {k: v[tr] for k, v in ys.items()}, {k: v[tr] for k, v in valids.items()}, x[va],
                      {k: v[va] for k, v in ys.items()}, {k: v[va] for k, v in valids.items()})
    pred = predict(x[va])
    y = ys["steps"][va]
    assert 1 - ((pred["steps"] - y) ** 2).sum() / ((y - y.mean()) ** 2).sum() > 0.8
    assert (pred["room_type"] == ys["room_type"][va, 0]).mean() > 0.85
    assert (pred["reachability"] == ys["reachability"][va].astype(bool))[valids["reachability"][va]].mean() > 0.75
