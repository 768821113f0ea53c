"""The report's anchor-sampling pairs: which rows pair, their own Holm family, verdicts and costs."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from embodied_aux.artifacts import BaselineResult, BaselineScore, ProbeResult, ProbeSummary
from embodied_aux.study.anchor_pairs import anchor_pairs, pair_comparisons, side_cost
from embodied_aux.study.collect import collect
from embodied_aux.study.findings import comparisons
from embodied_aux.study.report import build_report

TASKS = ("objectnav", "leave_and_return")


def _scores(path: Path, acc: float, salt: int) -> dict:
    """Per-episode scores of one probe: 30 houses x 10 episodes sharing their difficulty across rows."""
    import numpy as np

    from embodied_aux.artifacts import ACCURACIES
    from embodied_aux.probe.scores import EpisodeScores

    shared = np.random.default_rng(0)
    scored = shared.integers(10, 30, size=300)
    hard = shared.normal(0.0, 0.1, size=300)
    correct = np.random.default_rng(salt).binomial(scored, np.clip(acc + hard, 0.0, 1.0))
    keys = [f"test-000000.tar/h{i // 10:06d}-e{i % 10:04d}-objectnav" for i in range(300)]
    scores = EpisodeScores(keys, {n: correct for n in ACCURACIES}, {n: scored for n in ACCURACIES}, modal_unit=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    scores.save(path)
    values, cis = scores.summary()
    return {"acc3_nontrivial": values["acc3_nontrivial"], "ci": cis}


def _study(out: Path, acc: dict[str, tuple[float, float]]) -> None:
    """Rows ``label -> (objectnav acc, leave_and_return acc)``, 3 seeds each, plus the baselines."""
    objectives = [{"loss": "imitation"},
                  {"loss": "pbl", "loss_args": {"horizon": 8}},
                  {"loss": "pbl", "loss_args": {"horizon": 8, "anchor_fraction": 0.25}, "pretrain_frames": 5000},
                  {"loss": "cpca", "loss_args": {"horizon": 8, "anchor_fraction": 0.25}, "pretrain_tasks": ["objectnav"]}]
    (out / "runs").mkdir(parents=True)
    (out / "study.yaml").write_text(yaml.safe_dump({"name": "pairs", "objectives": objectives, "seeds": [0, 1, 2],
                                                    "tasks": list(TASKS), "baselines": ["move_ahead", "modal|A", "modal|T"],
                                                    "equivalence_margin": 0.01}))
    salt = 0
    for label, accs in acc.items():
        for seed in range(3):
            d = out / "runs" / f"{label}-s{seed}"
            results = []
            for task, a in zip(TASKS, accs):
                salt += 1
                ep = d / "probe" / f"{task}-seed{seed}" / "episodes.npz"
                results.append(ProbeResult(task, seed, acc3=a, acc1=a, episodes=str(ep), wall_time_s=10.0,
                                           **_scores(ep, a, salt)))
            frames = 5000 if label == "pbl-k8-a0.25" else 3000
            (d / "run.json").write_text(json.dumps({"status": "finished", "loss_name": label.split("-")[0], "loss_args": {},
                                                    "seed": seed, "frames": frames, "wall_time_s": 100.0 + seed,
                                                    "probe": ProbeSummary(results).to_dict()}))
            (d / "job.json").write_text(json.dumps({"status": "finished", "kind": "fit", "cpu_s": 200.0 + 10 * seed}))
    b = out / "runs" / "baselines"
    b.mkdir()
    BaselineResult(3, "test", {}, {
        t: {name: BaselineScore(a, 0.1, 9, 1, episode_scores=str(b / t / f"{i}.npz"), **_scores(b / t / f"{i}.npz", a, 900 + i))
            for i, (name, a) in enumerate((("move_ahead", 0.10), ("modal|A", 0.12), ("modal|T", 0.15)))}
        for t in TASKS}).to_json(b / "baselines.json")


def test_pairs_match_objective_arguments_and_trajectories(tmp_path: Path) -> None:
    """pbl-k8-a0.25 pairs with pbl-k8; cpca-k8-a0.25@objectnav has no full row, so no pair."""
    _study(tmp_path, {"imitation": (0.6, 0.6), "pbl-k8": (0.5, 0.5), "pbl-k8-a0.25": (0.5, 0.5),
                      "cpca-k8-a0.25@objectnav": (0.5, 0.5)})
    pairs = anchor_pairs(collect(tmp_path))
    assert [(p.sampled, p.full, p.fraction) for p in pairs] == [("pbl-k8-a0.25", "pbl-k8", 0.25)]


@pytest.mark.parametrize(("sampled", "verdict"), [((0.50, 0.50), "agrees"), ((0.40, 0.50), "disagrees")])
def test_verdicts_own_family_and_costs(tmp_path: Path, sampled: tuple[float, float], verdict: str) -> None:
    """Equal accuracy reads "not worse" (agrees) on both tasks; 0.10 lower on ObjectNav disagrees there.
    The pairs make their own Holm family: the findings' family is the same with or without them."""
    _study(tmp_path, {"imitation": (0.6, 0.6), "pbl-k8": (0.5, 0.5), "pbl-k8-a0.25": sampled})
    res = collect(tmp_path)
    fam = pair_comparisons(res, anchor_pairs(res))
    assert [(c.a, c.b, c.task) for c in fam] == [("pbl-k8-a0.25", "pbl-k8", t) for t in TASKS]
    assert all(c.threshold == -0.01 and c.p_holm is not None and c.p_holm >= c.p for c in fam)  # type: ignore[operator]
    by_task = {c.task: c for c in fam}
    assert by_task["objectnav"].verdict == verdict
    assert by_task["objectnav"].diff.value == pytest.approx(sampled[0] - 0.5, abs=0.03)  # type: ignore[union-attr]
    assert all(c.used_by != ["anchor sampling"] for c in comparisons(res))  # not in the findings' family

    cost = side_cost(res, "pbl-k8-a0.25")
    assert (cost.seeds, cost.frames, cost.fit_cpu_s) == (3, 5000, 210.0)
    assert cost.pretrain_wall_s == pytest.approx(101.0 - 20.0)  # the run's wall less its two probes'

    md = (build_report(tmp_path), (tmp_path / "report.md").read_text())[1]
    section = md.split("## Anchor sampling at equal CPU time")[1].split("\n## ")[0]
    assert "| pbl-k8-a0.25 − pbl-k8 | objectnav |" in section and "above −0.01" in section
    assert "| pbl-k8-a0.25 | 0.25 | 3 | 5,000 | 210 | 81 |" in section
    # a p below the bootstrap's resolution reads as in the comparisons' table, never as an exact 0
    assert "| 0.0000 |" not in section
    if verdict == "disagrees":
        assert "< 0.0005" in section.split("| pbl-k8-a0.25 − pbl-k8 | objectnav |")[1].split("\n")[0]
    favours = "sampling: not worse" if verdict == "agrees" else "the full objective: sampling is worse"
    assert f"| pbl-k8 | 0.25 | {verdict} | {favours}" in section
    # the same figures as a record beside the report, for docs generated from it
    record = json.loads((tmp_path / "anchor_pairs.json").read_text())
    (pair,) = record["pairs"]
    assert (pair["sampled"], pair["full"], pair["fraction"], pair["verdict"]) == ("pbl-k8-a0.25", "pbl-k8", 0.25, verdict)
    assert pair["favours"].startswith(favours) and record["equivalence_margin"] == 0.01 and record["family_size"] == 2
    on = {t["task"]: t for t in pair["tasks"]}
    assert on["objectnav"]["verdict"] == verdict and on["objectnav"]["value"] == pytest.approx(by_task["objectnav"].diff.value)
    assert pair["cost"]["pbl-k8-a0.25"] == {"seeds": 3, "frames": 5000.0, "fit_cpu_s": 210.0, "pretrain_wall_s": pytest.approx(81.0)}


def test_no_section_without_a_pair(tmp_path: Path) -> None:
    _study(tmp_path, {"imitation": (0.6, 0.6), "pbl-k8": (0.5, 0.5)})
    build_report(tmp_path)
    assert "Anchor sampling" not in (tmp_path / "report.md").read_text()
    assert not (tmp_path / "anchor_pairs.json").exists()


def test_findings_use_the_reference_studys_rows_only(tmp_path: Path) -> None:
    """Ye et al.'s pbl and the anchor-sampled variants are in the tables, not in the findings' verdicts:
    a sampled variant at the floor cannot make finding 1 uninformative, nor join finding 3's rivals."""
    from embodied_aux.study.findings import finding_rows, findings
    from embodied_aux.study.reference import load_reference

    _study(tmp_path, {"imitation": (0.6, 0.6), "pbl-k8": (0.15, 0.15), "pbl-k8-a0.25": (0.15, 0.15),
                      "cpca-k8-a0.25@objectnav": (0.7, 0.7)})
    res = collect(tmp_path)
    assert finding_rows(res) == ["imitation"]
    fam = comparisons(res)
    assert {c.a for c in fam if "finding 1" in c.used_by} == {"imitation"}
    verdict = {f[:10]: v for f, v, _ in findings(res, load_reference(None), fam)}
    assert verdict["All pretra"] == "agrees"  # pbl's floor rows would have made it uninformative
    assert verdict["Imitation "] == "not measured"  # no other reference row: cpca-k8-a0.25 (0.7) is not a rival
    md = (build_report(tmp_path), (tmp_path / "report.md").read_text())[1]
    assert "checked on its objectives pretrained as it pretrained them, from every anchor (1 row); pbl-k8, pbl-k8-a0.25, " \
           "cpca-k8-a0.25@objectnav are in the tables" in md
