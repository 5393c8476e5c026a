"""How a switcher's choice is applied: every tick (the paper), or with a minimum dwell.

The paper's switcher picks a strategy on every 15 Hz tick and the pipeline re-plans with it at once.
`DwellSelector` wraps any selector and keeps a strategy for at least `dwell_ticks` ticks before it takes
another one, so that one noisy tick cannot flip the trajectory's timing back and forth. `HysteresisSelector`
changes only when the new strategy is clearly better by the switcher's own scores. A change to `safe`
(hover) is always taken at once by both: neither may delay a stop.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from app.core.frames import FloatArray
from app.core.pipeline import Selector
from app.core.planners import SWITCHER_CLASSES, Strategy

if TYPE_CHECKING:  # types only: the core never imports the run-time models
    from models.runtime.perception import PerceptionEstimate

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


HYSTERESIS_LOGIT = 0.02  # for the shipped switcher (costs in units of 10 s): 0.2 s of predicted cost


class HysteresisSelector:
    """`inner`'s choice, but a change needs the new class to beat the current one by `margin` in log class
    probability (= logit difference; for a cost-regression switcher, predicted cost over its cost scale), so
    two near-equal strategies do not alternate every tick. `safe` is taken at once; selectors without class
    probabilities pass through."""

    def __init__(self, inner: Selector, margin: float = HYSTERESIS_LOGIT, name: str | None = None) -> None:
        if not margin >= 0.0:
            raise ValueError("margin must be ≥ 0")
        self.inner = inner
        self.margin = margin
        self._name = name or f"{inner.name}-hyst"
        self._current: Strategy | None = None

    @property
    def name(self) -> str:
        return self._name

    def select(self, feats: FloatArray, est: PerceptionEstimate | None) -> tuple[Strategy, FloatArray | None]:
        choice, probs = self.inner.select(feats, est)
        cur = self._current
        if probs is None or cur is None or choice is Strategy.SAFE or cur not in SWITCHER_CLASSES:
            self._current = choice
            return choice, probs
        k_new, k_cur = SWITCHER_CLASSES.index(choice), SWITCHER_CLASSES.index(cur)
        with np.errstate(divide="ignore"):
            gain = float(np.log(probs[k_new]) - np.log(probs[k_cur]))
        if gain > self.margin or not np.isfinite(gain):
            self._current = cur = choice
        return cur, probs
