"""Is what the program acts on still new? Telemetry and camera frames, checked every step.

A link that keeps delivering messages is not proof that they say anything new. An autopilot whose
estimator is stuck streams the same position with fresh arrival times; a camera driver can hand over the
same buffer again and again, or frames of the wrong size; a slow link delivers samples that were true
some hundreds of milliseconds ago. Each of these looks alive to a check of arrival times alone.

Telemetry (`TelemetryFreshness.check`) is stale when
1. its values (position and velocity, bit for bit) have not changed for `frozen_s` while the vehicle is
   expected to move (its reported speed, the commanded speed, or in the air its distance from the
   commanded position): a real estimator's output changes with every sample while the vehicle moves;
2. messages kept arriving for `frozen_s` while their autopilot timestamps did not advance, or the
   timestamps jumped back by more than `reboot_jump_s` (the autopilot rebooted; a reordered or duplicated
   message is a few milliseconds back and is ignored);
3. the newest sample is older than `max_age_s` on the local clock, measured from the autopilot's own
   timestamp and the TIMESYNC clock offset (link latency included).
Checks 2 and 3 need the autopilot's timestamps; where the link cannot provide them they do not apply,
and the arrival-time rule (no telemetry for `link_loss_s`) is all that is left.

A camera frame (`FrameFreshness.check`) is not a new frame when its pixels are the same as the frame
before (bit for bit: a real sensor's noise never repeats), its timestamp does not advance, or it is not
the size perception takes (or it came from a capture smaller than `min_native_px` a side, stretched).
A repeated frame keeps the age of its first appearance, so the camera-loss rules act as if no frame came.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np

from app.core.frames import FloatArray

FRAME_SHAPE = (200, 200, 3)  # DroNet's input, RGB uint8


@dataclass(frozen=True)
class FreshnessRules:
    frozen_s: float  # values or timestamps unchanged this long: stale (safety.telemetry_frozen_s)
    max_age_s: float  # a telemetry sample older than this (autopilot clock, latency included): stale
    moving_m_s: float = 0.3  # "expected to move": faster than this, reported or commanded
    away_m: float = 0.5  # or, in the air, farther than this from the commanded position
    min_native_px: int = 32  # a capture smaller than this a side is not a camera frame
    reboot_jump_s: float = 1.0  # autopilot timestamps this far back: it rebooted


def _norm(v: FloatArray) -> float:
    a = np.asarray(v, float).ravel()
    return math.sqrt(float(a.dot(a)))  # np.linalg.norm, bit for bit, without its per-call checks


def _all_finite(*arrays: FloatArray) -> bool:
    return all(math.isfinite(x) for a in arrays for x in a.ravel().tolist())


class TelemetryFreshness:
    """One flight's telemetry freshness; `check` at every control step, returns a reason or None."""

    def __init__(self, rules: FreshnessRules) -> None:
        self.rules = rules
        self._values: bytes | None = None
        self._values_since_s = math.nan
        self._stamp = math.nan
        self._stamp_arrival_s = math.nan  # when the newest timestamp first arrived

    def check(self, t_s: float, pos_ned_m: FloatArray, vel_ned_m_s: FloatArray, in_air: bool,
              autopilot_t_s: float, sample_age_s: float, cmd_pos_ned_m: FloatArray | None,
              cmd_vel_ned_m_s: FloatArray | None, arrival_t_s: float = math.nan) -> str | None:
        """`arrival_t_s`: when the newest sample arrived (local clock; `t_s` when not given)."""
        r = self.rules
        pos, vel = np.asarray(pos_ned_m, float), np.asarray(vel_ned_m_s, float)
        if not _all_finite(pos, vel):
            return None  # non-finite telemetry has its own rule
        values = pos.tobytes() + vel.tobytes()
        if values != self._values:
            self._values, self._values_since_s = values, t_s
        arrival = arrival_t_s if math.isfinite(arrival_t_s) else t_s
        if math.isfinite(autopilot_t_s):
            if math.isfinite(self._stamp) and autopilot_t_s < self._stamp - r.reboot_jump_s:
                return f"autopilot timestamps went backwards ({self._stamp:.3f} s → {autopilot_t_s:.3f} s)"
            if not autopilot_t_s <= self._stamp:  # newer (or the first): a reordered older one is ignored
                self._stamp, self._stamp_arrival_s = autopilot_t_s, arrival
            if arrival - self._stamp_arrival_s > r.frozen_s:  # messages arrive, their time stands still
                return f"autopilot timestamps stopped advancing {arrival - self._stamp_arrival_s:.1f} s ago"
        if math.isfinite(sample_age_s) and sample_age_s > r.max_age_s:
            return f"telemetry {1e3 * sample_age_s:.0f} ms old (limit {1e3 * r.max_age_s:.0f} ms)"
        if t_s - self._values_since_s > r.frozen_s and self._expected_to_move(pos, vel, in_air, cmd_pos_ned_m,
                                                                           cmd_vel_ned_m_s):
            return f"position and velocity frozen for {t_s - self._values_since_s:.1f} s while the vehicle moves"
        return None

    def _expected_to_move(self, pos: FloatArray, vel: FloatArray, in_air: bool, cmd_pos: FloatArray | None,
                          cmd_vel: FloatArray | None) -> bool:
        r = self.rules
        if _norm(vel) > r.moving_m_s:
            return True
        if cmd_vel is not None and _norm(cmd_vel) > r.moving_m_s:
            return True
        return in_air and cmd_pos is not None and _norm(np.asarray(cmd_pos, float) - pos) > r.away_m


class FrameFreshness:
    """One flight's camera frames; `check` on each frame perception is about to use."""

    def __init__(self, rules: FreshnessRules) -> None:
        self.rules = rules
        self._digest: bytes | None = None
        self._first_t_s = math.nan
        self._last_t_s = -math.inf
        self._last_seq: int | None = None

    def check(self, image_rgb: np.ndarray, t_s: float, seq: int,
              native_hw: tuple[int, int] | None = None) -> tuple[str | None, float]:
        """(reason it is not a new frame, or None; the time its content first appeared)."""
        if not isinstance(image_rgb, np.ndarray) or image_rgb.shape != FRAME_SHAPE or image_rgb.dtype != np.uint8:
            shape = getattr(image_rgb, "shape", None)
            return f"frame of shape {shape}, expected {FRAME_SHAPE} uint8", self._first_t_s
        if native_hw is not None and min(native_hw) < self.rules.min_native_px:
            return f"camera delivered {native_hw[1]}×{native_hw[0]} px frames", self._first_t_s
        if not math.isfinite(t_s):
            return "frame without a timestamp", self._first_t_s
        if seq == self._last_seq and t_s == self._last_t_s:
            return None, self._first_t_s  # the same frame again (no newer one came): its age tells
        if t_s <= self._last_t_s:
            return "frame timestamp did not advance", self._first_t_s
        self._last_seq, self._last_t_s = seq, t_s
        digest = hashlib.blake2b(np.ascontiguousarray(image_rgb).data, digest_size=16).digest()
        if digest == self._digest:
            return "frame repeats the previous one pixel for pixel", self._first_t_s
        self._digest, self._first_t_s = digest, t_s
        return None, t_s
