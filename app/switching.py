"""How a switcher's choice is applied: every tick (the paper), or with a minimum dwell.

The paper's switcher picks a strategy on every 15 Hz tick and the pipeline re-plans with it at once.
`DwellSelector` wraps any selector and keeps a strategy for at least `dwell_ticks` ticks before it takes
another one, so that one noisy tick cannot flip the trajectory's timing back and forth. A change to
`safe` (hover) is always taken at once: dwelling must never delay a stop.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from app.frames import FloatArray
from app.pipeline import Selector
from app.planners import Strategy

if TYPE_CHECKING:  # types only: the core never imports the run-time models
    from models.perception import PerceptionEstimate

DWELL_TICKS = 5  # 1/3 s at 15 Hz


class DwellSelector:
    """`inner`'s choice, held for at least `dwell_ticks` ticks (`safe` is taken at once)."""

    def __init__(self, inner: Selector, dwell_ticks: int = DWELL_TICKS, name: str | None = None) -> None:
        if dwell_ticks < 1:
            raise ValueError("dwell_ticks must be ≥ 1")
        self.inner = inner
        self.dwell_ticks = dwell_ticks
        self._name = name or f"{inner.name}-dwell"
        self._current: Strategy | None = None
        self._held = 0

    @property
    def name(self) -> str:
        return self._name

    def select(self, feats: FloatArray, est: PerceptionEstimate | None) -> tuple[Strategy, FloatArray | None]:
        choice, probs = self.inner.select(feats, est)
        self._held += 1
        if self._current is None or choice is Strategy.SAFE or (choice is not self._current
                                                                 and self._held >= self.dwell_ticks):
            if choice is not self._current:
                self._held = 0
            self._current = choice
        return self._current, probs
