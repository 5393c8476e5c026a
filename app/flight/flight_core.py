"""The flight program's core: the pipeline, the mission machine and the setpoint limits. It owns no clock and
does no I/O of its own: the driver passes the time in, and the core's records go to the `FlightLog` it is
given (the drone's log file, or memory). It does measure its own inference and pipeline time with
`time.perf_counter` for the log's `latency_ms`; nothing it decides depends on those figures.

Two entry points, called by a driver that owns the clock and the autopilot:

- `perception_tick(t, image, frame_t, frame_seq, telemetry)` at the tick rate (15 Hz), from a worker
  thread in flight: one pipeline tick on the newest frame (a frame older than `camera_loss_s` counts as no
  frame, so the pipeline flies `safe`; so does one that is not a new frame: `app.core.freshness`); it swaps in
  the new trajectory and logs one `tick` record;
- `control(t, telemetry, watchdog_tripped, shutdown)` at the setpoint rate (50 Hz), on the event loop:
  the mission machine's command for this step and, when it streams, the setpoint sampled from the newest
  trajectory at `t`, passed through `app.core.safety.limit_setpoint`. Telemetry freshness is checked here.

`report_fault(detail)` (any thread) tells the mission that a task or thread of the program failed.

The asyncio shell (`app.flight.program.Flight`) drives it, on the monotonic clock on the drone and on the simulator's
clock in lock-step. Only the trajectory reference crosses threads (one assignment, atomic in Python).
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.core.frames import FloatArray
from app.core.freshness import FrameFreshness, FreshnessRules, TelemetryFreshness
from app.core.mission import Command, Mission, MissionInputs, MissionRules, Phase
from app.core.modes import LandedState
from app.core.pipeline import Pipeline, TickOutput, VehicleState
from app.core.safety import LimitedSetpoint, Limits, limit_setpoint
from app.flight.flight_log import FlightLog
from app.flight.signals import RC_LOSS_S, StartKind, StartTrigger
from firmware_interface.protocol import VehicleTelemetry

CLIMB_TOL_M = 0.15
CLIMB_TOL_M_S = 0.3
STOPPING = (Phase.HOLD, Phase.LANDING)  # phases that stream a fixed hover target while still OFFBOARD
HOLD_DECEL_M_S2 = 3.0  # the hover target after a fault: where a 3 m/s² brake stops the drone


@dataclass(frozen=True)
class Control:
    command: Command
    setpoint: LimitedSetpoint | None = None


class _TimedPerception:
    """Wraps the pipeline's perception to time each call (the log's `latency_ms.perception`)."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.last_s = 0.0

    def step(self, image_rgb: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return self.inner.step(image_rgb)
        finally:
            self.last_s = time.perf_counter() - t0

    def __getattr__(self, name: str) -> Any:
        if name == "inner" or name.startswith("__"):  # not set yet (a copy being built): no recursion
            raise AttributeError(name)
        return getattr(self.inner, name)


def _finite(*arrays: FloatArray) -> bool:
    # Plain floats: a dozen values at the setpoint rate, where numpy's per-call cost dominates.
    return all(math.isfinite(x) for a in arrays for x in np.ravel(a).tolist())


def _norm(v: FloatArray) -> float:
    """np.linalg.norm of a float vector, bit for bit (it is √(v·v)), without its per-call checks."""
    return math.sqrt(float(v.dot(v)))


def vehicle_state(tel: VehicleTelemetry) -> VehicleState:
    return VehicleState(np.array(tel.pos_ned_m), np.array(tel.vel_ned_m_s), np.array(tel.quat_wxyz),
                        np.array(tel.omega_body_rad_s))


class FlightCore:
    def __init__(self, pipeline: Pipeline, rules: MissionRules, limits: Limits, log: FlightLog,
                 camera_loss_s: float, freshness: FreshnessRules, abort_switch: StartTrigger | None = None) -> None:
        self.pipeline = pipeline
        self._perception = _TimedPerception(pipeline.perception)
        pipeline.perception = self._perception  # type: ignore[assignment]
        self.mission = Mission(rules)
        self.limits = limits
        self.log = log
        self.camera_loss_s = camera_loss_s
        self._out: TickOutput | None = None
        self._climb_target = np.zeros(3)
        self._climb_yaw = 0.0
        self._hold_target: FloatArray | None = None
        self._last_sp: LimitedSetpoint | None = None
        self._last_frame_t = -math.inf
        self._last_perception_t = -math.inf
        self._race_t0 = math.nan
        self._events_logged = 0
        self._last_flags: tuple[str, ...] = ()
        self._sent_out: TickOutput | None = None
        self._out_frame_t = math.nan
        self.frame_to_setpoint_s: deque[float] = deque(maxlen=10_000)  # for `uds bench runtime`
        self.ticks = 0
        self._tel_fresh = TelemetryFreshness(freshness)
        self._frame_fresh = FrameFreshness(freshness)
        self._frame_problem: str | None = None
        self._stale: str = ""
        self._fault_detail = ""
        self._overdue_logged = False
        # The RC start switch is also the abort switch: off, or its signal lost, in the air: hold, then land.
        self.abort_switch = abort_switch if abort_switch is not None and abort_switch.kind is StartKind.RC else None

    @property
    def phase(self) -> Phase:
        return self.mission.phase

    @property
    def last_output(self) -> TickOutput | None:
        """The newest pipeline tick's output (None before the first race tick)."""
        return self._out

    # ------------------------------------------------------------------ start
    def start(self, t_s: float, tel: VehicleTelemetry) -> None:
        """Armed in offboard: climb over where the drone stands to the first gate's height, facing it."""
        pos = np.asarray(tel.pos_ned_m, float)
        gate, _ = self.pipeline.priors[0]
        self._climb_target = np.array([pos[0], pos[1], gate[2]])
        self._climb_yaw = math.atan2(gate[1] - pos[1], gate[0] - pos[0])
        self.mission.start(t_s)
        self._log_events()

    def climb_setpoint(self) -> tuple[FloatArray, float]:
        return self._climb_target.copy(), self._climb_yaw

    def report_fault(self, detail: str) -> None:
        """A task or thread of the program failed: the mission holds, then lands (safe from any thread)."""
        if not self._fault_detail:
            self._fault_detail = detail or "internal fault"

    # ------------------------------------------------------------------ 15 Hz
    def perception_tick(self, t_s: float, image_rgb: np.ndarray | None, frame_t_s: float, frame_seq: int,
                        tel: VehicleTelemetry, native_hw: tuple[int, int] | None = None) -> TickOutput | None:
        if self.mission.phase not in (Phase.RACE, Phase.FINISH):
            return None
        if not _finite(tel.pos_ned_m, tel.vel_ned_m_s, tel.quat_wxyz, tel.omega_body_rad_s):
            return None  # the streamer keeps the last trajectory; the mission holds if this persists
        if image_rgb is not None:
            problem, content_t_s = self._frame_fresh.check(image_rgb, frame_t_s, frame_seq, native_hw)
            if problem != self._frame_problem:
                if problem is not None:
                    self.log.write("safety", t_s, event="frame_rejected", detail=problem)
                self._frame_problem = problem
            if problem is not None:
                image_rgb = None  # not a frame: the camera-loss rules act on it as on a missing frame
            else:
                frame_t_s = content_t_s  # a repeated frame is as old as its first appearance
        t0 = time.perf_counter()
        frame_age = t_s - frame_t_s if image_rgb is not None else math.inf
        fresh = image_rgb is not None and frame_age <= self.camera_loss_s
        out = self.pipeline.tick(t_s, image_rgb if fresh else None, vehicle_state(tel))
        pipe_s = time.perf_counter() - t0
        if fresh:
            self._last_frame_t = max(self._last_frame_t, frame_t_s)
            if out.estimate is not None and out.estimate.fault is None:
                self._last_perception_t = t_s
        self._out_frame_t = frame_t_s if fresh else math.nan
        self._out = out
        self.ticks += 1
        est = out.estimate
        sp = out.setpoint(t_s)
        self.log.write(
            "tick", t_s, phase=self.mission.phase, frame_seq=frame_seq if fresh else None,
            frame_age_s=frame_age, pose=None if est is None else est.pose,
            gate_prob=None if est is None else est.gate_prob, var=None if est is None else est.var,
            novelty=None if est is None else est.novelty,
            unfamiliarity=None if est is None else est.unfamiliarity,
            contrast=None if est is None or est.contrast is None else round(est.contrast, 2),
            fault=None if est is None else est.fault, features=out.features, strategy=out.strategy,
            chosen=out.chosen, probs=out.probs, reason=out.reason, target_gate=out.target_gate,
            gate_pos_ned_m=out.gate_pos_ned_m,
            setpoint={"pos": sp.pos_ned_m, "vel": sp.vel_ned_m_s, "acc": sp.acc_ned_m_s2,
                      "yaw": out.trajectory.yaw_rad},
            latency_ms={"perception": 1e3 * self._perception.last_s if fresh else None,
                        "pipeline": 1e3 * pipe_s})
        return out

    # ------------------------------------------------------------------ 50 Hz
    def _inputs(self, t_s: float, tel: VehicleTelemetry, watchdog_tripped: bool, shutdown: bool) -> MissionInputs:
        pos = np.asarray(tel.pos_ned_m, float)
        vel = np.asarray(tel.vel_ned_m_s, float)
        finite = _finite(pos, vel, tel.quat_wxyz, tel.omega_body_rad_s)
        age = t_s - tel.t_s if math.isfinite(tel.t_s) else math.inf
        speed = _norm(vel)
        reached = finite and abs(pos[2] - self._climb_target[2]) < CLIMB_TOL_M and speed < CLIMB_TOL_M_S
        race_t0 = self._race_t0 if math.isfinite(self._race_t0) else t_s
        cmd = self._last_sp
        # not TAKING_OFF: still on the ground, spinning up
        in_air = tel.landed_state in (LandedState.IN_AIR, LandedState.LANDING)
        stale = self._tel_fresh.check(t_s, pos, vel, in_air, tel.autopilot_t_s, tel.sample_age_s(t_s),
                                      None if cmd is None else cmd.pos_ned_m,
                                      None if cmd is None else cmd.vel_ned_m_s, tel.t_s) or ""
        if stale and not self._stale:
            self.log.write("safety", t_s, event="telemetry_stale", detail=stale)
        self._stale = stale
        on_ground = finite and tel.landed_state is LandedState.ON_GROUND and \
            speed < self.mission.rules.ground_speed_m_s
        return MissionInputs(
            t_s=t_s, connected=tel.connected, telemetry_age_s=max(0.0, age), telemetry_finite=finite,
            armed=tel.armed, flight_mode=tel.flight_mode, battery_pct=tel.battery_pct,
            in_fence=not finite or self.limits.fence.contains(pos, margin_m=1.0), climb_reached=reached,
            course_done=self.pipeline.done, frame_age_s=t_s - max(self._last_frame_t, race_t0),
            perception_age_s=t_s - max(self._last_perception_t, race_t0),
            watchdog_tripped=watchdog_tripped, shutdown=shutdown, on_ground=on_ground, telemetry_stale=stale,
            internal_fault=self._fault_detail, log_failed=self.log.failed, pilot_abort=self._pilot_abort(t_s, tel))

    def _pilot_abort(self, t_s: float, tel: VehicleTelemetry) -> str:
        sw = self.abort_switch
        if sw is None:
            return ""
        on = sw.rc_on(tel, t_s)
        if on is None:
            return f"RC channel {sw.rc_channel} not received for {RC_LOSS_S:.0f} s"
        return "" if on else f"RC channel {sw.rc_channel} switched off"

    def control(self, t_s: float, tel: VehicleTelemetry, watchdog_tripped: bool = False,
                shutdown: bool = False) -> Control:
        before = self.mission.phase
        cmd = self.mission.update(self._inputs(t_s, tel, watchdog_tripped, shutdown))
        if self.mission.phase is Phase.RACE and before is not Phase.RACE:
            self._race_t0 = t_s
        if self.mission.phase in STOPPING and before not in STOPPING:
            self._hold_target = self.hover_target(tel)  # kept from HOLD on into LANDING
        self._log_events()
        if self.mission.overdue and not self._overdue_logged:
            self._overdue_logged = True
            self.log.write("safety", t_s, event="land_timeout",
                           detail=f"still armed {self.mission.rules.land_timeout_s:.0f} s after LAND: "
                                  "landing kept up, disarm once on the ground")
        if cmd is not Command.STREAM:
            return Control(cmd)
        sp = self._setpoint(t_s)
        if sp.limited != self._last_flags and sp.limited:
            self.log.write("safety", t_s, event="setpoint_limited", limits=sp.limited)
        self._last_flags = sp.limited
        self._last_sp = sp
        out = self._out
        if out is not None and out is not self._sent_out:
            self._sent_out = out
            if math.isfinite(self._out_frame_t):
                self.frame_to_setpoint_s.append(t_s - self._out_frame_t)
        return Control(cmd, sp)

    def hover_target(self, tel: VehicleTelemetry) -> FloatArray:
        """Where a 3 m/s² brake stops the drone from its reported state (the hold target after a fault)."""
        p, v = np.asarray(tel.pos_ned_m, float), np.asarray(tel.vel_ned_m_s, float)
        if not _finite(p, v):
            return self._last_sp.pos_ned_m.copy() if self._last_sp is not None else self._climb_target.copy()
        return p + v * float(np.linalg.norm(v)) / (2.0 * HOLD_DECEL_M_S2)  # stop at p + v|v| / (2a)

    def _setpoint(self, t_s: float) -> LimitedSetpoint:
        zero = np.zeros(3)
        phase = self.mission.phase
        out = self._out
        if phase in STOPPING and self._hold_target is not None:
            pos, vel, acc, yaw = self._hold_target, zero, zero, self.last_yaw()
        elif phase in (Phase.RACE, Phase.FINISH) and out is not None:
            k = out.setpoint(t_s)
            pos, vel, acc, yaw = k.pos_ned_m, k.vel_ned_m_s, k.acc_ned_m_s2, out.trajectory.yaw_rad
        else:
            pos, vel, acc, yaw = self._climb_target, zero, zero, self._climb_yaw
        fallback = self._last_sp.pos_ned_m if self._last_sp is not None else self._climb_target
        return limit_setpoint(pos, vel, acc, yaw, self.limits, fallback, self.last_yaw())

    def last_yaw(self) -> float:
        return self._last_sp.yaw_rad if self._last_sp is not None else self._climb_yaw

    def log_events(self) -> None:
        """Log the mission's phase changes not logged yet (the shell calls it after `Mission.force`)."""
        self._log_events()

    def _log_events(self) -> None:
        for ev in self.mission.events[self._events_logged:]:
            self.log.write("mission", ev.t_s, **{"from": ev.phase_from, "to": ev.phase_to, "reason": ev.reason,
                                                 "detail": ev.detail})
        self._events_logged = len(self.mission.events)

    def end_record(self, t_s: float) -> None:
        m = self.mission
        self.log.write("end", t_s, phase=m.phase, reason=m.reason, detail=m.detail, exit_code=m.exit_code,
                       ticks=self.ticks)
