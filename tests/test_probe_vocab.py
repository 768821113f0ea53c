"""k-step vocabulary sizes and ordering, and targets on hand-written action sequences."""
from __future__ import annotations

import itertools

import pytest

from embodied_aux.data.schema import DONE, SUBDONE
from embodied_aux.probe.vocab import IGNORE, KStepVocab, step_targets, vocab_size

M, R, SR, L, SL, B = range(6)


@pytest.mark.parametrize("k, size", [(1, 7), (2, 43), (3, 259)])
def test_vocab_size(k: int, size: int) -> None:
    assert vocab_size(k) == size == len(KStepVocab(k))
    assert len(set(KStepVocab(k).units)) == size


def test_vocab_ordering_k1() -> None:
    assert KStepVocab(1).units == ((0,), (1,), (2,), (3,), (4,), (5,), (DONE,))


def test_vocab_ordering_k2() -> None:
    units = KStepVocab(2).units
    assert units[:36] == tuple(itertools.product(range(6), repeat=2))
    assert units[36:42] == tuple((a, DONE) for a in range(6))
    assert units[42] == (DONE,)


def test_vocab_ordering_k3() -> None:
    v = KStepVocab(3)
    assert v.units[:216] == tuple(itertools.product(range(6), repeat=3))
    assert v.units[216:252] == tuple((a, b, DONE) for a, b in itertools.product(range(6), repeat=2))
    assert v.units[252:258] == tuple((a, DONE) for a in range(6))
    assert v.units[258] == (DONE,)
    assert v.index((M, M, M)) == 0 and v.index((B, B, B)) == 215 and v.index((R, L, SR)) == 36 + 18 + 2
    assert v.index((M, DONE)) == 252 and v.index((DONE,)) == 258
    assert v.index((M, DONE, M)) == IGNORE and v.index((SUBDONE,)) == IGNORE
    assert v.first_action.tolist()[:1] == [0] and v.first_action[258] == DONE
    assert v.name(v.index((M, R, DONE))) == "move_ahead,rotate_right,done"


def test_vocab_rejects_bad_k() -> None:
    with pytest.raises(ValueError, match="0"):
        KStepVocab(0)


def units(actions: list[int], k: int = 3, subdone: str = "ignore") -> list[tuple[int, ...] | None]:
    v = KStepVocab(k)
    return [None if u == IGNORE else v.units[u] for u in step_targets(actions, v, subdone=subdone)]  # type: ignore[arg-type]


def test_targets_hand_written() -> None:
    assert units([M, M, R, L, M, DONE]) == [(M, M, R), (M, R, L), (R, L, M), (L, M, DONE), (M, DONE), (DONE,)]


@pytest.mark.parametrize("actions, expected", [
    ([DONE], [(DONE,)]),
    ([SL, DONE], [(SL, DONE), (DONE,)]),
    ([B, M, DONE], [(B, M, DONE), (M, DONE), (DONE,)]),
])
def test_targets_episodes_shorter_than_or_equal_to_k(actions: list[int], expected: list[tuple[int, ...]]) -> None:
    assert units(actions) == expected


def test_targets_other_k() -> None:
    assert units([M, R, L, DONE], k=1) == [(M,), (R,), (L,), (DONE,)]
    assert units([M, R, L, DONE], k=2) == [(M, R), (R, L), (L, DONE), (DONE,)]
    assert units([M, R, L, SR, SL, DONE], k=5) == [(M, R, L, SR, SL), (R, L, SR, SL, DONE), (L, SR, SL, DONE), (SR, SL, DONE), (SL, DONE), (DONE,)]


def test_targets_without_done_are_unscorable_at_the_cut() -> None:
    assert units([M, R, L, M]) == [(M, R, L), (R, L, M), None, None]


def test_targets_subdone() -> None:
    seq = [M, SUBDONE, R, L, DONE]
    assert units(seq) == [None, None, (R, L, DONE), (L, DONE), (DONE,)]
    # drop: subdone is transparent; at the subdone step the plan starts with the next real action
    assert units(seq, subdone="drop") == [(M, R, L), (R, L, DONE), (R, L, DONE), (L, DONE), (DONE,)]
