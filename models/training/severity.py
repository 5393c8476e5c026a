"""Severity of a frame's disturbance, shared by `uds eval perception` and its noise-level figure.

Severity = the largest of the frame's levels, each divided by the `paper` preset's maximum (brightness 4,
contrast 4, saturation 0.04, |exposure| 2.5, blur 4, noise above baseline 3); 0 is clean (no episode
active), (0, 0.5] mild, (0.5, 1] moderate, > 1 severe (only `heavy` goes there). The dominant kind is the
level with the largest such ratio.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from models.training.train_dronet import BASELINE_NOISE_MAX, clean_mask

LEVEL_NAMES = ("brightness", "contrast", "saturation", "exposure", "blur", "noise")
PAPER_MAX = np.array([4.0, 4.0, 0.04, 2.5, 4.0, 3.0])
SEVERITY_BINS = (("clean", 0.0, 0.0), ("mild", 0.0, 0.5), ("moderate", 0.5, 1.0), ("severe", 1.0, math.inf))


def _relative_levels(levels: NDArray[np.float32]) -> NDArray[np.float64]:
    """|levels| / the `paper` preset's maxima; the always-on sensor noise is not an episode."""
    lv = np.abs(np.asarray(levels, np.float64)).copy()
    lv[:, 5] = np.maximum(0.0, lv[:, 5] - BASELINE_NOISE_MAX)
    return lv / PAPER_MAX


def severity(levels: NDArray[np.float32]) -> NDArray[np.float64]:
    s = _relative_levels(levels).max(axis=1)
    s[clean_mask(levels)] = 0.0
    return s


def severity_bin(sev: NDArray[np.float64]) -> NDArray[np.int64]:
    out = np.zeros(len(sev), np.int64)
    for k, (_, lo, hi) in enumerate(SEVERITY_BINS[1:], start=1):
        out[(sev > lo) & (sev <= hi)] = k
    return out


def dominant_kind(levels: NDArray[np.float32]) -> NDArray[np.int64]:
    return np.argmax(_relative_levels(levels), axis=1)
