"""The per-tick pipeline core: frame + vehicle state → the trajectory to follow.

    perception (DroNet → ring buffer → CovNet) → gate estimate in NED (Kalman filter with CovNet's R)
    → 17 features → selector (switcher MLP, a fixed strategy, or the threshold rule) → planner

No I/O and no clocks: the caller passes each tick's time, frame and state, and samples the returned
trajectory at its own setpoint rate. The lock-step runner, label generation and (later) the asyncio flight
runtime all drive this one class.

Rules the paper leaves open (decided as a user flying a real drone would expect):

- **Target gate.** The core keeps its own index of the gate it is flying to. It advances when the drone
  crosses the estimated gate plane (forward, within `pass_radius_m` of the estimated centre); then the
  filter restarts from the track file's approximate position of the next gate, used only as a prior.
  It also advances when the drone stands in the target's opening (within `at_gate_m` of its estimated
  centre) and sees the next gate ahead: a drone that braked blind can come to rest in the opening short
  of the estimated plane, and the next gate's sightings would otherwise be taken for the target's.
- **The last gate is passed, not assumed.** Crossing the last gate's *estimated* plane does not end the
  course: the drone flies on to a point `confirm_beyond_m` beyond it, and the course is done when it
  crosses that point's plane. Should the gate be seen ahead of the drone meanwhile (within
  `revert_within_m` of the estimate, facing the same way, and at least `commit_within_m` ahead, where DroNet
  is still to be believed), the estimate was short: the target goes back to the gate, re-estimated from that
  sighting. This happens once: a false sighting after the real gate would otherwise lead the drone on from
  one phantom to the next. Without it a short estimate of the last gate ends the course in front of it.
- **Commit.** Closer than `commit_within_m` to the estimated centre the gate overflows the view and DroNet's
  errors grow, so the estimate is frozen and the current trajectory flown through the gate unchanged.
  After a pass, a measurement within `previous_gate_m` of the gate just passed is that gate seen again,
  not the next one, and is dropped; so is a first sighting closer than `first_range_min_m` (the next gate
  is never that close after a pass, and DroNet's range is at its worst there). If the gate just passed is
  seen again *ahead* of the drone (within `previous_gate_m` of its estimate, or, an estimate short by more,
  a close sighting nearer its approximate position on the course than any other gate's), the pass was
  counted too early: the target goes back to it. Only that gate does this: a close first sighting of the
  next gate is dropped but never sends the target back. And "ahead" is judged along the passed gate's own
  facing, not the sighting's: a gate looks the same from behind, so a drone that has turned round beyond it
  would otherwise read it as still to pass and fly back through the course.
- **No gate in view.** When DroNet's visibility output is below 0.5, the frame is blank (washed out: it
  shows nothing, and DroNet's answer to it is a fixed pose; `PerceptionEstimate.blank`) or missing, the last
  estimate is flown for `coast_s`; after that, or when the target has never been seen, the strategy is
  `safe` (brake to a hover) with yaw toward the filter's estimate (the prior until a measurement arrives),
  so the camera turns to find the gate. A perception fault (NaN) is treated the same way.
- **Coasting through, not braking into the gate.** When the `coast_s` run out while the drone is coasting
  toward a gate it has seen and is too fast to stop short of it (v²/2a at `safe`'s deceleration reaches past
  `commit_within_m` from the estimate), braking would end the flight in the gate's frame or opening. It
  flies the last estimate on instead, through the gate: the ticks stay coasts, re-planned each tick with the
  chosen strategy, blind until the gate is seen again or passed. At the last gate it does so only
  when the last two sightings came within `coast_s` of each other (both since its estimate was last reset): a
  single sighting of the last gate may be a false one, and flying through it would end the course on a phantom.
- **Searching sweeps.** A drone hovering still sees the same frame tick after tick, so a gate DroNet misses
  from there stays missed for good (it happens: a gate in plain view, P(gate) 0.2–0.4). While searching, the
  yaw setpoint swings `search_sweep_deg` either side of the bearing to the estimate, one swing per
  `search_period_s`, starting on the bearing itself: the gate moves across the image and is looked at anew.
  If a whole swing finds nothing, the drone also creeps toward the estimate at `creep_speed_m_s` (at the
  estimate's height), stopping `creep_stop_m` short of it, so the gate is seen from nearer as well. It never
  closes in further on a gate it has not seen. A drone that has come to rest closer than `first_range_min_m`
  to the estimate backs away to `back_off_m` from it at once, along the gate's axis on its own side of the
  plane (not along the line through the drone, which from beside the opening runs past the side bar),
  without waiting for a swing:
  braking blind through a disturbance can leave it a metre from the next gate, where its sightings do not
  count, and beside the gate's post, which a hover's drift can touch.
- **An unfamiliar scene flies safe.** DroNet's unfamiliarity score ν_all (1 = the 99th percentile of all
  training frames, disturbed ones included) at or above `unfamiliar_nu` says the frame looks like nothing it
  was trained on, so its pose is likely wrong however confident CovNet is: the pose is not used, and the
  strategy is `safe` (brake to a hover, yaw toward the estimate) until the frames look familiar again.
  Outside the committed last metres; without novelty statistics the score is absent and the rule is off.
- **A measurement CovNet calls hopeless is not used.** When the four variances the flight uses (CovNet's,
  raised by novelty) sum to more than `max_var_sum`, the pose is not fused into the gate estimate: a
  disturbance that freezes DroNet's output on one wrong pose for a second would otherwise pull the
  estimate, tick after tick, to that pose however large its variance (the filter takes each measurement
  as independent noise). The tick counts as not seeing the gate: the last estimate is flown for `coast_s`,
  then the drone searches. Not during warm-up, when there are no variances yet.
- **Warming up.** Until CovNet has 12 predictions the features carry `WARMUP_VARIANCE` (maximal uncertainty).
- **Continuity.** Each plan starts from the previous plan's commanded (p, v, a) at the tick's time, so the
  setpoint stream stays continuous (the first plan starts from the measured state).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import TYPE_CHECKING, Protocol

import numpy as np

from app.core.features import WARMUP_VARIANCE, features
from app.core.frames import FloatArray, quat_to_rot, rot_z, wrap_pi
from app.core.gate_filter import FilterConfig, GateEstimator, GateMeasurement, measurement
from app.core.planners import TIME_ALLOCATION, KinematicState, Strategy, Trajectory, approach, plan

if TYPE_CHECKING:  # types only: the core never imports the run-time models
    from models.runtime.perception import Perception, PerceptionEstimate


class TickReason(str, Enum):
    """Why a tick flies what it flies (`TickOutput.reason`); the value is what logs and JSON carry."""

    TRACK = "track"  # the target was measured this tick: the selector's strategy
    COAST = "coast"  # not seen this tick, but within `coast_s` of the last sighting (or too fast to stop short
    # of the gate: coasting through): the last estimate flown on
    COMMIT = "commit"  # inside `commit_within_m`: the current trajectory flown through the gate unchanged
    SEARCH = "search"  # not seen for `coast_s` (or never), and able to stop short: `safe`, yawing to the estimate
    FAULT = "fault"  # perception reported a fault (non-finite output): `safe`
    UNFAMILIAR = "unfamiliar"  # the frame is unlike the training frames (ν_all ≥ `unfamiliar_nu`): `safe`
    DONE = "done"  # every gate passed: `safe` (hover)


CONFIRM_TOL_M = 0.3
# ν_all at or above this holds (chosen on the validation split: the smallest of 1.5, 2, 3, 4 at which none
# of its frames, clean or disturbed, is held; the novelty card gives each)
UNFAMILIAR_NU = 2.0
# σ²_sum above this: the measurement is not used (chosen on the validation races: of 2, 4, 8 and never, the
# highest `heavy` + `paper` success of UDS; the race card gives each)
MAX_VAR_SUM = 4.0


def passage_dir(gate_yaw_rad: float) -> FloatArray:
    """The direction of passage through a gate (its frame's x axis), horizontal, in NED."""
    return rot_z(gate_yaw_rad)[:, 0]
# The reasons after which a close gate is committed to: the drone was flying toward a measured gate.
_COMMITTABLE = (TickReason.TRACK, TickReason.COAST, TickReason.COMMIT)


@dataclass(frozen=True)
class VehicleState:
    pos_ned_m: FloatArray
    vel_ned_m_s: FloatArray
    quat_wxyz: FloatArray
    omega_body_rad_s: FloatArray


@dataclass(frozen=True)
class PipelineConfig:
    use_filter: bool = True
    gate_prob_min: float = 0.5
    coast_s: float = 0.6  # keep flying the last estimate this long after the gate leaves the view
    pass_radius_m: float = 1.5  # a plane crossing this close to the estimated centre counts as a pass
    commit_within_m: float = 1.5  # closer than this the gate fills the view: stop updating its estimate
    previous_gate_m: float = 2.0  # a measurement this close to the gate just passed is that gate, not the next
    first_range_min_m: float = 2.5  # a target not yet seen is never this close (gates stand ≥ 3.5 m apart)
    revert_margin_m: float = 0.5  # the passed gate seen this far ahead of the drone: the pass did not happen
    confirm_beyond_m: float = 1.5  # the last gate counts once the drone is this far beyond its estimated plane
    revert_within_m: float = 4.0  # while confirming, a gate seen ahead this close to the estimate is that gate
    unfamiliar_nu: float = UNFAMILIAR_NU  # ν_all at or above this: the pose is unused, the drone holds (docstring)
    max_var_sum: float = MAX_VAR_SUM  # σ²_sum above this: the measurement is not used (docstring)
    search_sweep_deg: float = 20.0  # searching: the yaw swings this far either side of the estimate's bearing
    search_period_s: float = 6.0  # ... once per this period (peak rate 2π·A/T ≈ 21 °/s)
    creep_speed_m_s: float = 0.5  # after a whole swing with nothing seen: creep toward the estimate this fast
    creep_stop_m: float = 4.0  # ... stopping this far from it (beyond `first_range_min_m`, where sightings count)
    back_off_m: float = 3.0  # closer than `first_range_min_m`: back away to this far (under the 3.5 m between gates)
    rest_speed_m_s: float = 0.3  # searching: commanded slower than this, the drone has come to rest
    at_gate_m: float = 0.75  # this close to the target's estimated centre the drone stands in its opening
    filter: FilterConfig = field(default_factory=FilterConfig)


class Selector(Protocol):
    @property
    def name(self) -> str: ...

    def select(self, feats: FloatArray, est: PerceptionEstimate | None) -> tuple[Strategy, FloatArray | None]:
        """The strategy for this tick, and class probabilities when the selector has them."""
        ...


@dataclass(frozen=True)
class FixedSelector:
    strategy: Strategy

    @property
    def name(self) -> str:
        return self.strategy.value

    def select(self, feats: FloatArray, est: PerceptionEstimate | None) -> tuple[Strategy, FloatArray | None]:
        return self.strategy, None


@dataclass(frozen=True)
class TickOutput:
    trajectory: Trajectory
    t0_s: float  # the trajectory's time origin: sample it at (now − t0_s)
    strategy: Strategy  # what flies (safe when the gate is lost)
    chosen: Strategy | None  # what the selector chose (None when the no-gate rule overrode it)
    probs: FloatArray | None
    estimate: PerceptionEstimate | None
    features: FloatArray
    target_gate: int
    gate_pos_ned_m: FloatArray
    gate_yaw_rad: float
    reason: TickReason

    def setpoint(self, t_s: float) -> KinematicState:
        return self.trajectory.sample(t_s - self.t0_s)


class Pipeline:
    """One instance per flight. `tick(t, frame, state)` at 15 Hz."""

    def __init__(self, perception: Perception, selector: Selector, gate_priors: list[tuple[FloatArray, float]],
                 config: PipelineConfig = PipelineConfig()) -> None:
        if not gate_priors:
            raise ValueError("pipeline: the course has no gates")
        self.perception = perception
        self.selector = selector
        self.priors = [(np.asarray(p, float), float(y)) for p, y in gate_priors]
        self.config = config
        self.target = 0
        self.filter = GateEstimator(config.filter)
        self.filter.reset(*self.priors[0])
        self._seen_target = False
        self._last_seen_t: float | None = None
        self._prev_seen_t: float | None = None  # the accepted sighting before the last one
        self._last_t: float | None = None
        self._last_raw: tuple[FloatArray, float] | None = None
        self._out: TickOutput | None = None
        self._prev_side: float | None = None
        self._passed: tuple[FloatArray, float] | None = None  # estimated centre and yaw of the gate passed last
        self._confirming: tuple[FloatArray, float] | None = None  # the last gate's estimate, plane crossed
        self._search_since_t: float | None = None  # when the current search began
        self._back_off_to: FloatArray | None = None  # where this search backs away to, once it has begun to
        self._last_gate_reverted = False  # the last gate's pass has been taken back once already
        self.reverts = 0

    @property
    def done(self) -> bool:
        return self.target >= len(self.priors)

    def _gate(self) -> tuple[FloatArray, float]:
        if self._confirming is not None:  # the point beyond the last gate that confirms its pass
            pos, yaw = self._confirming
            return pos + self.config.confirm_beyond_m * passage_dir(yaw), yaw
        if self.config.use_filter or self._last_raw is None:
            return self.filter.pos_ned_m, self.filter.yaw_rad
        return self._last_raw

    @property
    def confirming(self) -> bool:
        """The last gate's estimated plane is crossed; the pass is not confirmed yet."""
        return self._confirming is not None

    def _advance_if_passed(self, pos_ned_m: FloatArray) -> None:
        gate_pos, gate_yaw = self._gate()
        normal = passage_dir(gate_yaw)
        rel = np.asarray(pos_ned_m) - gate_pos
        side = float(rel @ normal)
        lateral = float(np.linalg.norm(rel - side * normal))
        if self._confirming is not None:
            # The confirming point is a place to reach, not a plane to fly through (a strategy that stops
            # there, min-jerk-stop, ends on it): within `CONFIRM_TOL_M` of its plane counts, however late the
            # tick that sees it.
            if side >= -CONFIRM_TOL_M:
                self._confirming = None
                self._advance(gate_pos, gate_yaw)
            return
        crossed = self._prev_side is not None and self._prev_side < 0.0 <= side
        self._prev_side = side
        if crossed and lateral <= self.config.pass_radius_m and self._seen_target:
            if self.target == len(self.priors) - 1:
                self._confirming = (np.array(gate_pos, float), float(gate_yaw))
                return
            self._advance(gate_pos, gate_yaw)

    def _advance(self, gate_pos: FloatArray, gate_yaw_rad: float) -> None:
        self._passed = (np.array(gate_pos, float), float(gate_yaw_rad))
        self.target += 1
        self._prev_side = None
        self._seen_target = False
        self._last_seen_t = None
        self._prev_seen_t = None
        self._last_raw = None
        self._search_since_t = None  # a search for the gate passed is over; the next one starts afresh
        self._back_off_to = None
        if not self.done:
            self.filter.reset(*self.priors[self.target])

    def _seen_again(self, m: GateMeasurement) -> bool:
        """`m` lies within `previous_gate_m` of the gate passed last: that gate, not the next."""
        return self._passed is not None and \
            float(np.linalg.norm(m.pos_ned_m - self._passed[0])) < self.config.previous_gate_m

    def _nearest_gate(self, m: GateMeasurement) -> int:
        """The index of the gate whose approximate position on the course lies nearest the sighting."""
        return int(np.argmin([float(np.linalg.norm(m.pos_ned_m - p)) for p, _ in self.priors]))

    def _still_ahead(self, m: GateMeasurement, pos_ned_m: FloatArray) -> bool:
        """The gate counted as passed is seen again ahead of the drone: the pass was counted too early.

        That gate: within `previous_gate_m` of its estimate, or (an estimate short by more than that) nearer
        its approximate position on the course than any other gate's. Ahead along the passed gate's passage
        direction, not the sighting's (seen from behind, a gate looks as it does from the front)."""
        if self._passed is None or self.target == 0:
            return False
        if not (self._seen_again(m) or self._nearest_gate(m) == self.target - 1):
            return False
        normal = passage_dir(self._passed[1])
        return float((np.asarray(pos_ned_m) - m.pos_ned_m) @ normal) < -self.config.revert_margin_m

    def _next_seen_from_target(self, m: GateMeasurement, pos_ned_m: FloatArray) -> bool:
        """The drone stands in the target's opening (within `at_gate_m` of its estimated centre) and `m` is the
        next gate, ahead: nearer the next gate's approximate position on the course than any other's, beyond
        `previous_gate_m` of the target's estimate, in front of the drone along the target's facing."""
        if self._confirming is not None or not self._seen_target or self.target >= len(self.priors) - 1:
            return False
        gate_pos, gate_yaw = self._gate()
        pos = np.asarray(pos_ned_m, float)
        if float(np.linalg.norm(pos - gate_pos)) > self.config.at_gate_m:
            return False
        if self._nearest_gate(m) != self.target + 1 or \
                float(np.linalg.norm(m.pos_ned_m - gate_pos)) < self.config.previous_gate_m:
            return False
        return float((m.pos_ned_m - pos) @ passage_dir(gate_yaw)) > self.config.revert_margin_m

    def _last_gate_ahead(self, m: GateMeasurement, pos_ned_m: FloatArray) -> bool:
        """While confirming: `m` is the last gate, still ahead of the drone (its estimate was short)."""
        assert self._confirming is not None
        est_pos, est_yaw = self._confirming
        normal = passage_dir(m.yaw_rad)
        facing = abs(float(wrap_pi(m.yaw_rad - est_yaw))) < math.radians(45.0)
        near = float(np.linalg.norm(m.pos_ned_m - est_pos)) <= self.config.revert_within_m
        # ... and not another gate of the course (the first of a circuit may stand just past the last):
        # of all the course's approximate positions, the last gate's is the nearest to the sighting.
        ours = self._nearest_gate(m) == self.target
        ahead = float((np.asarray(pos_ned_m) - m.pos_ned_m) @ normal) < -self.config.revert_margin_m
        believable = float(np.linalg.norm(m.pos_ned_m - np.asarray(pos_ned_m))) >= self.config.commit_within_m
        return facing and near and ours and ahead and believable and not self._last_gate_reverted

    def _revert(self, m: GateMeasurement, t_s: float) -> None:
        self.target -= 1
        self._restart_estimate(m, t_s)
        self._passed = None
        self._seen_target = True

    def _restart_estimate(self, m: GateMeasurement, t_s: float) -> None:
        """The target's estimate starts afresh from `m`, its one sighting so far (the sightings before were of
        an estimate given up)."""
        self.filter.reset(*self.priors[self.target])
        self.filter.update(m)
        self._last_raw = (m.pos_ned_m, m.yaw_rad)
        self._prev_side = None
        self._prev_seen_t = None
        self._last_seen_t = t_s
        self.reverts += 1

    def _start(self, t_s: float, state: VehicleState) -> KinematicState:
        if self._out is None:
            return KinematicState(np.asarray(state.pos_ned_m, float), np.asarray(state.vel_ned_m_s, float),
                                  np.zeros(3))
        return self._out.setpoint(t_s)

    def tick(self, t_s: float, image_rgb: np.ndarray | None, state: VehicleState) -> TickOutput:
        rot = quat_to_rot(np.asarray(state.quat_wxyz, float))
        start = self._start(t_s, state)
        self._advance_if_passed(state.pos_ned_m)
        est = self.perception.step(image_rgb) if image_rgb is not None else None
        if self._last_t is not None:
            self.filter.predict(max(0.0, t_s - self._last_t))
        self._last_t = t_s
        fault = est is not None and est.fault is not None
        unfamiliar = est is not None and est.unfamiliarity is not None \
            and est.unfamiliarity >= self.config.unfamiliar_nu
        if self.done:
            return self._emit(t_s, start, Strategy.SAFE, None, None, est, self._feats(state, rot, est),
                              TickReason.DONE)
        # While confirming the last gate every sighting counts (it may show the gate still ahead).
        committed = self._confirming is None and self._seen_target and \
            float(np.linalg.norm(self._gate()[0] - state.pos_ned_m)) \
            < self.config.commit_within_m
        if committed and not fault and self._out is not None and self._out.reason in _COMMITTABLE:
            # Close to the gate: fly the current trajectory through it; re-timing it here only adds jitter.
            self._out = replace(self._out, estimate=est, features=self._feats(state, rot, est),
                                reason=TickReason.COMMIT)
            return self._out
        var_sum = est.var_sum if est is not None else None
        hopeless = var_sum is not None and var_sum > self.config.max_var_sum
        if est is not None and est.gate_visible and not unfamiliar and not hopeless:
            var = est.var if est.var is not None else WARMUP_VARIANCE
            m = measurement(est.pose, var, state.pos_ned_m, rot, self.config.filter.min_var)
            if self._next_seen_from_target(m, state.pos_ned_m):
                self._advance(*self._gate())  # it stands in the target's opening: that gate is reached
            stale = self._seen_again(m) or (not self._seen_target and est.pose[0] < self.config.first_range_min_m)
            if self._confirming is not None:
                if self._last_gate_ahead(m, state.pos_ned_m):
                    self._confirming = None
                    self._restart_estimate(m, t_s)
                    self._last_gate_reverted = True
            elif stale and self._still_ahead(m, state.pos_ned_m):
                self._revert(m, t_s)
            elif not stale and self.filter.update(m):
                self._last_raw = (m.pos_ned_m, m.yaw_rad)
                self._seen_target = True
                self._prev_seen_t = self._last_seen_t
                self._last_seen_t = t_s
        feats = self._feats(state, rot, est)
        chosen, probs = self.selector.select(feats, est)
        visible_recently = self._last_seen_t is not None and t_s - self._last_seen_t <= self.config.coast_s
        # the gate is behind (confirming the last one), or braking now would end in it: fly the estimate on
        fly_on = visible_recently or self._confirming is not None or self._coasts_through(start)
        if fault:
            return self._emit(t_s, start, Strategy.SAFE, None, probs, est, feats, TickReason.FAULT)
        if unfamiliar:
            return self._emit(t_s, start, Strategy.SAFE, None, probs, est, feats, TickReason.UNFAMILIAR)
        if not fly_on:
            return self._emit(t_s, start, Strategy.SAFE, None, probs, est, feats, TickReason.SEARCH)
        reason = TickReason.TRACK if self._last_seen_t == t_s else TickReason.COAST
        return self._emit(t_s, start, chosen, chosen, probs, est, feats, reason)

    def _coasts_through(self, start: KinematicState) -> bool:
        """The coast has run out on a gate seen, and a brake would not stop short of it; at the last gate only
        when its last two sightings came within `coast_s` of each other (one may be false)."""
        if not self._seen_target or self._out is None or self._out.reason is not TickReason.COAST:
            return False
        if self.target == len(self.priors) - 1 and (
                self._prev_seen_t is None or self._last_seen_t is None
                or self._last_seen_t - self._prev_seen_t > self.config.coast_s):
            return False
        return self._cannot_stop_short(start)

    def _cannot_stop_short(self, start: KinematicState) -> bool:
        """At the commanded speed toward the estimate, a brake at `safe`'s rate would not stop the drone short
        of `commit_within_m` from it: v² / 2a ≥ d − commit_within_m."""
        d = self._gate()[0] - start.pos_ned_m
        dist = float(np.linalg.norm(d))
        if dist <= 1e-6:
            return False
        v_toward = float(start.vel_ned_m_s @ d) / dist
        a = TIME_ALLOCATION[Strategy.SAFE].accel_m_s2
        return v_toward > 0.0 and v_toward**2 / (2.0 * a) >= dist - self.config.commit_within_m

    def _sweep_rad(self, searching_s: float) -> float:
        """The yaw offset after searching this long: A·sin(2π·t/T)."""
        period = self.config.search_period_s
        if period <= 0.0:
            return 0.0
        return math.radians(self.config.search_sweep_deg) * math.sin(2.0 * math.pi * searching_s / period)

    def _search_goal(self, start: KinematicState, gate_pos_ned_m: FloatArray, gate_yaw_rad: float,
                     searching_s: float) -> FloatArray | None:
        """Where the search moves to, or None to hold position. Come to rest (commanded slower than
        `rest_speed_m_s`) nearer than `first_range_min_m` to the estimate, horizontally, it backs away at once
        to `back_off_m` from it along the gate's axis, on the side of the plane it stands on, and keeps going
        there for the rest of the search (the range that counts is the gate's, which can lie a prior's error
        beyond the estimate; and a drone hovering that near a gate may be beside its post). Otherwise, after a
        whole swing, it creeps to `creep_stop_m` short of the estimate, at its height; None when it is that close
        already."""
        d = np.asarray(gate_pos_ned_m, float) - start.pos_ned_m
        horiz = math.hypot(float(d[0]), float(d[1]))
        at_rest = float(np.linalg.norm(start.vel_ned_m_s)) < self.config.rest_speed_m_s
        if self._back_off_to is None and at_rest and self.config.first_range_min_m > horiz > 1e-3:
            # Along the gate's axis, on the drone's side of its plane: from beside the opening the line from
            # the estimate through the drone would run past the side bar.
            normal = passage_dir(gate_yaw_rad)
            side = -1.0 if float(-d @ normal) <= 0.0 else 1.0
            goal = np.asarray(gate_pos_ned_m, float).copy()
            goal[:2] += side * self.config.back_off_m * normal[:2]
            self._back_off_to = goal
        if self._back_off_to is not None:
            return self._back_off_to
        if searching_s < self.config.search_period_s or horiz <= self.config.creep_stop_m:
            return None
        return self._short_of(gate_pos_ned_m, d, horiz, self.config.creep_stop_m)

    @staticmethod
    def _short_of(gate_pos_ned_m: FloatArray, d: FloatArray, horiz: float, stop_m: float) -> FloatArray:
        """The point `stop_m` short of the gate (horizontally) on the line `d` toward it, at its height."""
        goal = np.asarray(gate_pos_ned_m, float).copy()
        goal[:2] -= d[:2] / horiz * stop_m
        return goal

    def _feats(self, state: VehicleState, rot: FloatArray, est: PerceptionEstimate | None) -> FloatArray:
        gate_pos, gate_yaw = self._gate()
        var = None if est is None or est.var is None or est.fault is not None else est.var
        return features(state.pos_ned_m, rot, state.vel_ned_m_s, state.omega_body_rad_s, gate_pos, gate_yaw, var)

    def _emit(self, t_s: float, start: KinematicState, strategy: Strategy, chosen: Strategy | None,
              probs: FloatArray | None, est: PerceptionEstimate | None, feats: FloatArray,
              reason: TickReason) -> TickOutput:
        gate_pos, gate_yaw = self._gate()
        traj = plan(strategy, start, gate_pos, gate_yaw)  # safe: brake and hover, yaw toward the estimate
        if reason is TickReason.SEARCH:
            if self._search_since_t is None:
                self._search_since_t = t_s
            searching_s = t_s - self._search_since_t
            yaw = float(wrap_pi(traj.yaw_rad + self._sweep_rad(searching_s)))
            goal = self._search_goal(start, gate_pos, gate_yaw, searching_s)
            traj = replace(traj, yaw_rad=yaw) if goal is None else \
                approach(start, goal, self.config.creep_speed_m_s, TIME_ALLOCATION[Strategy.SAFE].accel_m_s2, yaw)
        else:
            self._search_since_t = None
            self._back_off_to = None
        self._out = TickOutput(traj, t_s, strategy, chosen, probs, est, feats, self.target, gate_pos, gate_yaw,
                               reason)
        return self._out

