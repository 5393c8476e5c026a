"""Crash anatomy: one synthetic flight log per cause, and the order the rules are checked in."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from sim_bridge.flights.crash_anatomy import crash_anatomy

GATES = [np.array([6.0, 0.0, -2.0]), np.array([12.0, 0.0, -2.0])]


Vec = tuple[float, float, float]


def tick(t: float, reason: str = "track", strategy: str = "min-acc", target: int = 0,
         est: Vec = (6.0, 0.0, -2.0), sp: Vec = (5.0, 0.0, -2.0)) -> dict[str, Any]:
    return {"t_s": t, "reason": reason, "strategy": strategy, "target_gate": target, "gate_pos_ned_m": list(est),
            "setpoint": {"pos": list(sp)}}


def flight(**change: Any) -> list[dict[str, Any]]:
    return [tick(t, **change) for t in np.arange(0.0, 2.0, 1 / 15)]


def truth(n: int, offset: float = 0.0) -> list[np.ndarray]:
    return [np.array([5.0 + offset, 0.0, -2.0]) for _ in range(n)]


CASES = [
    ("lost_gate", flight(reason="search"), 0.0, [], "lost_gate"),
    ("exit_turn", flight(), 0.0, [1.6], "exit_turn"),
    ("perception", flight(est=(6.0, 0.7, -2.0)), 0.0, [], "perception"),
    ("tracking", flight(), 0.8, [], "tracking"),
    ("other", flight(), 0.1, [], "other"),
    ("lost gate wins over exit turn", flight(reason="search"), 0.0, [1.6], "lost_gate"),
    ("old pass is not an exit turn", flight(), 0.0, [0.2], "other"),
]


@pytest.mark.parametrize(("name", "ticks", "offset", "passes", "cause"), CASES, ids=[c[0] for c in CASES])
def test_causes(name: str, ticks: list[dict[str, Any]], offset: float, passes: list[float], cause: str) -> None:
    a = crash_anatomy(ticks, truth(len(ticks), offset), GATES, passes, crash_t_s=1.95)
    assert a.cause == cause, name
    assert a.target_gate == 0


def test_switching_and_commit_estimate() -> None:
    ticks = flight()
    for r in ticks[-5:]:
        r["strategy"] = "min-jerk"
    assert crash_anatomy(ticks, truth(len(ticks)), GATES, [], 1.95).cause == "switching"
    for r in ticks:  # an estimate off by more than the opening allows is a miss whatever flew
        r["gate_pos_ned_m"] = [6.0, 0.7, -2.0]
    assert crash_anatomy(ticks, truth(len(ticks)), GATES, [], 1.95).cause == "perception"
    ticks = flight(est=(6.0, 0.1, -2.0))
    ticks[10]["reason"] = "commit"
    ticks[10]["gate_pos_ned_m"] = [6.0, 0.9, -2.0]  # the estimate it committed to was off, later ones were not
    a = crash_anatomy(ticks, truth(len(ticks)), GATES, [], 1.95)
    assert a.cause == "perception" and a.estimate_error_m == pytest.approx(0.9)
