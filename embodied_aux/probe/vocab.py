"""The k-step action vocabulary of the planning probe, and the per-step targets.

One output unit per possible k-step plan (DESIGN.md, "Probe"): every sequence of k move actions,
plus every shorter sequence of move actions followed by ``done`` (the expert stops inside the
horizon). For k = 3: 6**3 + 6**2 + 6 + 1 = 216 + 36 + 6 + 1 = 259 units.

Fixed ordering (part of a trained readout's meaning, so never change it):

1. the ``6**k`` full move sequences, in lexicographic order of their action indices
   (``(0,0,0), (0,0,1), ..., (5,5,5)``: the first action is the most significant digit);
2. then the ``6**(k-1)`` sequences of ``k-1`` moves + ``done``, lexicographic;
3. ... down to the ``6`` single moves + ``done``;
4. the lone ``done`` last.

``subdone`` (exploration trajectories only) is not in the vocabulary. Where a target would contain
it, :func:`step_targets` either skips it (``subdone="drop"``: subdone does not move the agent, so
the plan is the next k *non-subdone* actions; used for the baselines' counts on exploration data)
or marks the step unscorable (``subdone="ignore"``: target ``-1``).
"""
from __future__ import annotations

import itertools
from functools import cached_property
from typing import Iterable, Literal, Sequence

import numpy as np

from embodied_aux.data.schema import ACTION_NAMES, DONE, MOVE_ACTIONS, SUBDONE

IGNORE = -1  # target of a step that is not scored (padding, a truncated plan, a plan with subdone)

__all__ = ["IGNORE", "KStepVocab", "step_targets", "vocab_size"]


def vocab_size(k: int = 3) -> int:
    """Number of units of the k-step vocabulary: sum of 6**j for j = 0..k.

    >>> [vocab_size(k) for k in (1, 2, 3)]
    [7, 43, 259]
    """
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k!r}")
    return sum(len(MOVE_ACTIONS) ** j for j in range(k + 1))


class KStepVocab:
    """The units of the k-step readout (see the module docstring for the ordering).

    Args:
        k: plan horizon (3 in the reference study).

    >>> v = KStepVocab(3)
    >>> len(v), v.units[0], v.units[215], v.units[216], v.units[-1]
    (259, (0, 0, 0), (5, 5, 5), (0, 0, 7), (7,))
    >>> v.index((1, 7)), v.name(v.index((1, 7)))
    (253, 'rotate_right,done')
    >>> KStepVocab(1).units
    ((0,), (1,), (2,), (3,), (4,), (5,), (7,))
    """

    def __init__(self, k: int = 3) -> None:
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k!r}")
        self.k = k
        units: list[tuple[int, ...]] = []
        for moves in range(k, -1, -1):  # k moves, then k-1 moves + done, ..., lone done
            for seq in itertools.product(MOVE_ACTIONS, repeat=moves):
                units.append(tuple(seq) if moves == k else (*seq, DONE))
        self.units: tuple[tuple[int, ...], ...] = tuple(units)
        self._index = {u: i for i, u in enumerate(self.units)}

    def __len__(self) -> int:
        return len(self.units)

    @property
    def size(self) -> int:
        return len(self.units)

    def index(self, seq: Sequence[int]) -> int:
        """Unit of a plan, or :data:`IGNORE` if the plan is not in the vocabulary."""
        return self._index.get(tuple(int(a) for a in seq), IGNORE)

    def name(self, unit: int) -> str:
        """Human-readable plan of a unit, e.g. ``'move_ahead,move_ahead,done'``."""
        return ",".join(ACTION_NAMES[a] for a in self.units[unit])

    @cached_property
    def first_action(self) -> np.ndarray:
        """int64 [size]: the first action of each unit (for single-step accuracy, ``acc1``)."""
        return np.array([u[0] for u in self.units], dtype=np.int64)

    def __repr__(self) -> str:
        return f"KStepVocab(k={self.k}, size={self.size})"


def step_targets(actions: Iterable[int], vocab: KStepVocab, subdone: Literal["drop", "ignore"] = "ignore") -> np.ndarray:
    """Target unit at every step of one episode: the expert's next k actions, cut after ``done``.

    At step t the plan is ``actions[t : t + k]``, truncated just after the first ``done``. A plan
    shorter than k that does not end in ``done`` (an episode cut off without ``done``) is not in
    the vocabulary and gets :data:`IGNORE`. Episodes shorter than k are fine: their plans end in
    ``done``.

    Args:
        actions: the episode's expert actions (indices of ``ACTION_NAMES``).
        vocab: the vocabulary (its k is the horizon).
        subdone: ``"ignore"``: a plan containing ``subdone`` gets :data:`IGNORE`; ``"drop"``: the
            plan skips ``subdone`` (it is the next k non-subdone actions from t on).

    Returns:
        int64 [T] of unit indices (or :data:`IGNORE`).

    >>> v = KStepVocab(3)
    >>> [v.units[u] for u in step_targets([0, 1, 2, 3, 7], v)]
    [(0, 1, 2), (1, 2, 3), (2, 3, 7), (3, 7), (7,)]
    >>> [v.units[u] for u in step_targets([5, 7], v)]
    [(5, 7), (7,)]
    >>> step_targets([0, 6, 1, 7], v).tolist()  # subdone ignored
    [-1, -1, 253, 258]
    >>> [v.units[u] for u in step_targets([0, 6, 1, 7], v, subdone="drop")]
    [(0, 1, 7), (1, 7), (1, 7), (7,)]
    >>> step_targets([0, 0], v).tolist()  # no done: plans shorter than k are unscorable
    [-1, -1]
    """
    acts = [int(a) for a in actions]
    if subdone not in ("drop", "ignore"):
        raise ValueError(f"subdone must be 'drop' or 'ignore', got {subdone!r}")
    k = vocab.k
    out = np.full(len(acts), IGNORE, dtype=np.int64)
    if subdone == "drop":
        # Position of each step in the subdone-free stream; a subdone step plans from the next action.
        stream = [a for a in acts if a != SUBDONE]
        pos = np.cumsum([a != SUBDONE for a in acts]) - np.array([a != SUBDONE for a in acts], dtype=np.int64)
        for t in range(len(acts)):
            out[t] = _plan_unit(stream, int(pos[t]), k, vocab)
        return out
    for t in range(len(acts)):
        out[t] = _plan_unit(acts, t, k, vocab)
    return out


def _plan_unit(acts: Sequence[int], t: int, k: int, vocab: KStepVocab) -> int:
    plan: list[int] = []
    for a in acts[t : t + k]:
        plan.append(a)
        if a == DONE:
            break
    if not plan:
        return IGNORE
    return vocab.index(plan)  # IGNORE for a truncated plan or one containing subdone
