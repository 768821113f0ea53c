"""`benchmarks/bench_losses.py`'s targets: every ratio issue #14 item 2 names, judged the right way round."""
from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("bench_losses")


def test_targets_name_every_ratio_and_judge_it(bench) -> None:
    Config = bench.Config
    configs = [Config("imitation"), Config("hindsight_traj"), Config("cpca", {"horizon": 4}), Config("cpca", {"horizon": 16}),
               Config("cpca_softmax", {"horizon": 16}), Config("inv_dyn"), Config("hindsight_obs")]
    alone = {"cpca horizon=4": 1.0, "cpca horizon=16": 4.0, "cpca_softmax horizon=16": 5.0, "inv_dyn": 0.1}
    allenact = {"cpca horizon=4": 1.9, "cpca horizon=16": 8.0, "cpca_softmax horizon=16": 9.0, "inv_dyn": 0.5}
    step = {"imitation": 1.0, "hindsight_traj": 1.5, "cpca horizon=4": 1.8, "cpca horizon=16": 2.1,
            "cpca_softmax horizon=16": 4.0, "inv_dyn": 1.31, "hindsight_obs": 1.3}
    rows = {row.what: row for row in bench.targets(configs, alone, allenact, step)}
    assert {what: row.met for what, row in rows.items()} == {
        "hindsight_traj: step / imitation": True,  # 1.5 <= 1.5
        "cpca horizon=4: AllenAct / ours": False,  # 1.9 < 2
        "cpca horizon=16: AllenAct / ours": True,
        "cpca horizon=16: step / imitation": False,  # 2.1 > 2
        "cpca_softmax horizon=16: AllenAct / ours": False,  # 1.8 < 2
        "inv_dyn: step / imitation": False,  # 1.31 > 1.3
        "inv_dyn: AllenAct / ours": True,
        "hindsight_obs: step / imitation": True,
    }
    assert rows["cpca horizon=16: AllenAct / ours"].value == pytest.approx(2.0)
    assert "NOT MET" in rows["inv_dyn: step / imitation"].line()


def test_unmeasured_ratios_are_skipped_not_judged(bench) -> None:
    """Without AllenAct (or without the step table) a ratio is reported as not measured."""
    rows = bench.targets([bench.Config("temp_dist")], {"temp_dist": 0.1}, {}, {})
    assert [(row.what, row.value, row.met) for row in rows] == [
        ("temp_dist: step / imitation", None, None), ("temp_dist: AllenAct / ours", None, None)]
    assert all("skipped" in row.line() for row in rows)


def test_needed_share_of_the_matmul_peak_follows_from_floor_and_bound(bench) -> None:
    """A step target allows bound x imitation's step; an AllenAct target 1 / bound of AllenAct's time."""
    Config = bench.Config
    configs = [Config("hindsight_traj"), Config("cpca", {"horizon": 4}), Config("inv_dyn")]
    rows = {row.what: row for row in bench.targets(
        configs, alone={"cpca horizon=4": 0.2, "inv_dyn": 0.01}, allenact={"cpca horizon=4": 0.3, "inv_dyn": 0.04},
        step={"imitation": 0.25, "hindsight_traj": 0.75, "inv_dyn": 0.26},
        alone_floor={"cpca horizon=4": 0.12, "inv_dyn": 0.002}, step_floor={"hindsight_traj": 0.5, "inv_dyn": 0.15})}
    traj = rows["hindsight_traj: step / imitation"]
    assert traj.needed == pytest.approx(0.5 / (1.5 * 0.25)) and traj.running == pytest.approx(0.5 / 0.75)
    assert "OUT OF REACH" in traj.line()
    cpca = rows["cpca horizon=4: AllenAct / ours"]
    assert cpca.needed == pytest.approx(0.12 / (0.3 / 2)) and cpca.running == pytest.approx(0.6)
    assert not cpca.met and "needs 80% of the matmul peak, runs at 60%" in cpca.line() and "OUT OF REACH" not in cpca.line()
    assert rows["inv_dyn: AllenAct / ours"].needed == pytest.approx(0.002 / 0.02)
    assert rows["inv_dyn: step / imitation"].needed == pytest.approx(0.15 / (1.3 * 0.25))
    # without floors a target says nothing about the peak
    assert "matmul peak" not in bench.targets([Config("inv_dyn")], {}, {}, {"imitation": 1.0, "inv_dyn": 1.0})[0].line()


def test_anchor_fractions_apply_to_every_objective_with_the_option(bench) -> None:
    """The sampled copies come from the constructor's signature: the four rollout objectives, nothing else."""
    from embodied_aux.losses.registry import load_all

    loaded, _ = load_all()
    Config = bench.Config
    configs = [Config(n) for n in ("imitation", "inv_dyn", "hindsight_traj", "pbl")] + [Config("cpca", {"horizon": 8}),
                                                                                         Config("cpca_softmax", {"horizon": 8})]
    pairs = bench.with_anchor_fractions(configs, [0.5, 0.25, 1.0], loaded)
    assert [full.label for full, _ in pairs] == ["hindsight_traj", "pbl", "cpca horizon=8", "cpca_softmax horizon=8"]
    assert all([c.kwargs["anchor_fraction"] for c in sampled] == [0.5, 0.25] for _, sampled in pairs)
    assert pairs[2][1][0].label == "cpca horizon=8 anchor_fraction=0.5"
    for _, sampled in pairs:  # each sampled copy builds (the option is real, not a label)
        assert loaded[sampled[0].name](**sampled[0].kwargs).anchor_fraction == 0.5


def test_anchor_rows_are_same_run_ratios_full_over_sampled(bench) -> None:
    Config = bench.Config
    full, half, quarter = Config("pbl"), Config("pbl", {"anchor_fraction": 0.5}), Config("pbl", {"anchor_fraction": 0.25})
    times = {"pbl": [3.0, 3.3, 2.9], half.label: [2.0, 2.0, 2.0], quarter.label: [1.5, 1.1, 1.45]}
    rows = bench.anchor_rows([(full, [half, quarter])], times, {"pbl": 60, half.label: 40})
    assert [(r.fraction, r.ratio, r.low, r.high) for r in rows] == [
        (0.5, pytest.approx(1.5), pytest.approx(1.45), pytest.approx(1.65)), (0.25, pytest.approx(2.0), pytest.approx(2.0), pytest.approx(3.0))]
    assert rows[0].medians == pytest.approx(1.5) and rows[1].medians == pytest.approx(3.0 / 1.45)
    assert rows[0].flops == pytest.approx(1.5) and rows[1].flops is None  # not counted: not made up
    assert "1.50x" in rows[0].line() and rows[1].line().rstrip().endswith("-")
    assert bench.anchor_rows([(full, [half])], {"pbl": [1.0]}) == []  # not measured: no row


@pytest.mark.parametrize("bad", ["0", "0.5,1.5", "half"])
def test_bad_anchor_fractions_are_refused_by_name(bench, bad: str, capsys) -> None:
    with pytest.raises(SystemExit) as info:
        bench.main(["--anchor-fractions", bad, "--skip-step", "--skip-alone"])
    assert info.value.code == 2 and "--anchor-fractions" in capsys.readouterr().err
