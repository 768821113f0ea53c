"""Count baselines on a hand-written corpus give the hand-computed answers."""
from __future__ import annotations

import pytest

from embodied_aux.data.schema import DONE, SUBDONE
from embodied_aux.probe.baselines import START, fit_baselines, score_baselines
from embodied_aux.probe.vocab import KStepVocab

M, R, L = 0, 1, 3
V = KStepVocab(3)

# Exploration corpus (subdone is transparent: the third episode counts as [R, M, M, DONE]).
CORPUS = [
    [M, M, R, DONE],
    [M, M, R, DONE],
    [R, SUBDONE, M, M, DONE],
]


def test_counts_hand_computed() -> None:
    m = fit_baselines(CORPUS)
    u = V.units
    # step-0 context (START,): targets (M,M,R) x2, (R,M,M) x1
    assert u[m.by_action[(START,)]] == (M, M, R)
    # after M: (M,R,DONE) x2 [t=1 of ep 1,2], (R,DONE) x2 [t=2], (M,DONE) x1, (DONE,) x1 -> tie (M,R,DONE)=217+? vs (R,DONE)
    # (M,R,DONE) is unit 216+1=217 and (R,DONE) is 253: the tie goes to the lower index
    assert u[m.by_action[(M,)]] == (M, R, DONE)
    # after R: (DONE,) x2 [end of ep 1,2], (M,M,DONE) x1 -> (DONE,)
    assert u[m.by_action[(R,)]] == (DONE,)
    # triplet contexts
    assert u[m.by_triplet[(M, M, R)]] == (DONE,)
    assert u[m.by_triplet[(R, M, M)]] == (DONE,)
    assert u[m.by_triplet[(START, M)]] == (M, R, DONE)
    assert u[m.by_triplet[(START, R)]] == (M, M, DONE)
    assert m.steps_counted == 4 + 4 + 4 and m.episodes_counted == 3
    # the overall mode: (M,M,R) 2, (M,R,DONE) 2, (R,DONE) 2, (DONE,) 3, ... -> (DONE,)
    assert u[m.overall] == (DONE,)


def test_scores_hand_computed() -> None:
    m = fit_baselines(CORPUS)
    # one ObjectNav episode (every step) and one LeaveAndReturn episode (steps >= return_start = 2)
    eps = [([M, M, R, DONE], "objectnav", None), ([R, M, M, L, DONE], "leave_and_return", 2)]
    res = score_baselines(m, eps)
    # scored steps: ep1 t=0..3 (targets MMR, MRD, RD, D); ep2 t=2..4 (targets M L D, L D, D) -> 7 steps
    assert res["move_ahead"]["steps"] == 7
    # move_ahead predicts (M,M,M) always: never exact; first action M right at ep1 t0,t1 and ep2 t2 -> 3/7
    assert res["move_ahead"]["acc3"] == 0.0
    assert res["move_ahead"]["acc1"] == pytest.approx(3 / 7)
    # modal|A: ep1 t0 START->(M,M,R) hit; t1 after M ->(M,R,D) hit; t2 after M ->(M,R,D) vs (R,D) miss (acc1 miss);
    # t3 after R ->(D) hit. ep2 t2 after M ->(M,R,D) vs (M,L,D) miss (acc1 hit); t3 after M -> (M,R,D) vs (L,D) miss;
    # t4 after L: unseen context -> overall (D,) hit.  acc3 = 4/7; acc1 = 5/7
    assert res["modal|A"]["acc3"] == pytest.approx(4 / 7)
    assert res["modal|A"]["acc1"] == pytest.approx(5 / 7)
    # modal|T: ep1 t0 (START,)->MMR hit; t1 (START,M)->MRD hit; t2 (START,M,M): unseen in counts? ep1/2 t=2 context
    # is (START,M,M) -> targets (R,D) x2 -> hit; t3 (M,M,R)->(D) hit. ep2 t2 (START,R,M): unseen -> back off to
    # after-M (M,R,D) miss (acc1 hit); t3 (R,M,M)->(D) vs (L,D) miss; t4 (M,M,L): unseen -> after-L unseen -> (D) hit.
    assert res["modal|T"]["acc3"] == pytest.approx(5 / 7)
    assert res["modal|T"]["acc1"] == pytest.approx(6 / 7)


def test_per_episode_scores_hand_computed() -> None:
    from embodied_aux.probe.scores import EpisodeScorer

    m = fit_baselines(CORPUS)
    eps = [([M, M, R, DONE], "objectnav", None), ([R, M, M, L, DONE], "leave_and_return", 2)]
    modal = m.vocab.index((DONE,))  # leave out the lone done, as if it were the training split's modal plan
    scorers = {name: EpisodeScorer(m.vocab, modal) for name in ("move_ahead", "modal|A", "modal|T")}
    res = score_baselines(m, eps, scorers=scorers, keys=["/x/test-0.tar/a", "/x/test-0.tar/b"])
    sc = scorers["modal|A"].result()
    assert sc.keys == ["test-0.tar/a", "test-0.tar/b"]
    # modal|A (see above): ep1 hits t0, t1, t3 of 4; ep2 hits t4 of 3 scored steps (t2..t4)
    assert sc.correct["acc3"].tolist() == [3, 1] and sc.scored["acc3"].tolist() == [4, 3]
    assert sc.accuracy("acc3") == pytest.approx(res["modal|A"]["acc3"]) and sc.accuracy("acc1") == pytest.approx(res["modal|A"]["acc1"])
    # nontrivial drops the (DONE,) targets: ep1 t3 (a hit), ep2 t4 (a hit) -> ep1 2/3, ep2 0/2
    assert sc.correct["acc3_nontrivial"].tolist() == [2, 0] and sc.scored["acc3_nontrivial"].tolist() == [3, 2]
    # classes: targets MMR, MRD, RD, D | MLD, LD, D. turn: MMR, MRD, RD | MLD, LD; done: all but MMR; forward: none
    assert sc.scored["acc3_turn"].tolist() == [3, 2] and sc.correct["acc3_turn"].tolist() == [2, 0]
    assert sc.scored["acc3_done"].tolist() == [3, 3] and sc.scored["acc3_forward"].tolist() == [0, 0]
    assert sc.scored["acc3_back"].tolist() == [0, 0] and sc.accuracy("acc3_back") is None


def test_a_tasks_modal_plan_is_recorded_in_the_dataset_and_forgotten_when_a_shard_changes(tmp_path, monkeypatch) -> None:
    """The first job computes it from every episode's actions; later ones read it back while no file
    changed; a changed shard makes the next call compute it again (and the same answer on the same data)."""
    import os
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _synthetic import write_dataset

    import embodied_aux.probe.episodes as episodes
    from embodied_aux.data.memo import memo_path
    from embodied_aux.probe.scores import task_modal_plan

    root = write_dataset(tmp_path / "d", shards={"train": 2, "val": 1}, episodes_per_shard=4, tasks=("objectnav",))
    plan = task_modal_plan(root, "objectnav", V)
    assert 0 <= plan < len(V) and memo_path(root, "modal_plans").is_file()
    real = episodes.iter_episode_actions
    calls: list[str] = []

    def counted(*a, **k):
        calls.append("read")
        return real(*a, **k)

    monkeypatch.setattr(episodes, "iter_episode_actions", counted)
    assert task_modal_plan(root, "objectnav", V) == plan and calls == []  # read back, no episode read
    assert task_modal_plan(root, "objectnav", KStepVocab(1)) is not None and calls == ["read"]  # another k: its own fact
    shard = root / "train-000001.tar"
    os.utime(shard, ns=(1, 1))  # same bytes, another mtime: the folder's stamp changed
    assert task_modal_plan(root, "objectnav", V) == plan and calls == ["read", "read"]
