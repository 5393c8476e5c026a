"""How a choice is applied: the minimum dwell holds a strategy, never delays a stop."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from app.core.planners import SWITCHER_CLASSES, Strategy
from app.core.switching import DwellSelector


class Script:
    """Answers a fixed sequence of strategies."""

    name = "script"

    def __init__(self, seq: list[Strategy]) -> None:
        self.seq = list(seq)

    def select(self, feats: np.ndarray, est: object) -> tuple[Strategy, None]:
        return self.seq.pop(0), None


def run(seq: list[Strategy], dwell: int) -> list[Strategy]:
    sel = DwellSelector(Script(seq), dwell)
    return [sel.select(np.zeros(17), None)[0] for _ in seq]


def test_one_noisy_tick_does_not_switch() -> None:
    A, J = Strategy.MIN_ACC, Strategy.MIN_JERK
    assert run([A, A, J, A, A, A, A, A], 5) == [A] * 8
    assert run([A, A, A, A, A, J, J], 5) == [A] * 5 + [J, J]  # held 5 ticks: the change is taken


def test_safe_is_taken_at_once() -> None:
    A, S = Strategy.MIN_ACC, Strategy.SAFE
    assert run([A, S, A], 5)[1] is S


@given(st.lists(st.sampled_from(SWITCHER_CLASSES), min_size=1, max_size=60), st.integers(1, 8))
def test_dwell_invariants(seq: list[Strategy], dwell: int) -> None:
    out = run(seq, dwell)
    assert out[0] is seq[0]
    assert all(o is Strategy.SAFE for o, s in zip(out, seq, strict=True) if s is Strategy.SAFE)
    # Every run of a non-safe strategy that follows a change lasts ≥ dwell ticks (or to the end, or to a stop).
    k = 0
    while k < len(out):
        j = k
        while j < len(out) and out[j] is out[k]:
            j += 1
        if out[k] is not Strategy.SAFE and j < len(out) and seq[j] is not Strategy.SAFE and k > 0:
            assert j - k >= dwell
        k = j
    assert run(seq, 1) == seq  # a dwell of one tick is the paper's per-tick switching


def test_dwell_must_be_positive() -> None:
    with pytest.raises(ValueError):
        DwellSelector(Script([]), 0)


class Scored:
    """Answers fixed class probabilities, one row per tick."""

    name = "scored"

    def __init__(self, rows: list[list[float]]) -> None:
        self.rows = [np.asarray(r, float) for r in rows]

    def select(self, feats: np.ndarray, est: object) -> tuple[Strategy, np.ndarray]:
        p = self.rows.pop(0)
        return SWITCHER_CLASSES[int(np.argmax(p))], p


def test_hysteresis_needs_a_clear_margin() -> None:
    from app.core.switching import HysteresisSelector

    acc, jerk = [0.0, 0.52, 0.48, 0.0, 0.0], [0.0, 0.49, 0.51, 0.0, 0.0]
    clear_jerk, stop = [0.0, 0.3, 0.7, 0.0, 0.0], [0.0, 0.1, 0.1, 0.0, 0.8]
    sel = HysteresisSelector(Scored([acc, jerk, acc, clear_jerk, stop, acc]), margin=0.1)
    out = [sel.select(np.zeros(17), None)[0] for _ in range(6)]
    assert out == [Strategy.MIN_ACC, Strategy.MIN_ACC, Strategy.MIN_ACC, Strategy.MIN_JERK, Strategy.SAFE,
                   Strategy.MIN_ACC]
    plain = HysteresisSelector(Scored([acc, jerk, acc]), margin=0.0)  # no margin: the paper's per-tick argmax
    assert [plain.select(np.zeros(17), None)[0] for _ in range(3)] == [Strategy.MIN_ACC, Strategy.MIN_JERK,
                                                                       Strategy.MIN_ACC]
