"""The mission and its safety rules as one pure state machine: inputs in, one command out, no I/O, no clock.

    CLIMB ──reached (or climb timeout)──► RACE ──last gate──► FINISH ──hover──► LANDING ──disarmed──► LANDED
      │                                    │                                       ▲
      └──── fault / shutdown ──────────────┴──► HOLD ──hold_before_land_s──────────┘
    any phase ── link lost, pilot took over, disarmed in the air ──► ABORTED (stop commanding)

The asyncio shell calls `update()` at the setpoint rate on the monotonic clock; the lock-step race calls
it on the simulator's clock. The command it returns is what the caller does this step:

- STREAM: send this step's setpoint (CLIMB, RACE, FINISH; and HOLD or LANDING while the autopilot is
  still in OFFBOARD, so a lost HOLD or LAND command never leaves the vehicle on a stale target);
- HOLD / LAND: send that command once (again if it did not take effect within `retry_s`);
- DISARM: landed but still armed (PX4 normally disarms itself): disarm (again after `retry_s`);
- STOP: stop commanding (leave offboard if the link still carries it) and never re-engage;
- NONE: nothing.

Rules, checked in this order every step (the first that fires wins):
1. link: no telemetry for `link_loss_s` or the autopilot reports the link down → ABORTED (LINK_LOST);
2. disarmed while the app flies it → ABORTED (DISARMED); landed and disarmed while LANDING → LANDED;
3. a pilot mode, in any phase → ABORTED (TAKEOVER): the app stays out, whatever else is wrong; the
   watchdog tripped (it already asked for HOLD from its own thread) → HOLD (WATCHDOG);
4. any other flight mode the app did not ask for while it streams (anything but OFFBOARD) → ABORTED
   (TAKEOVER); a task or thread of the program failed → HOLD (INTERNAL_FAULT); the flight log cannot be
   written (it goes to stderr instead) → HOLD (LOG_FAILED);
5. shutdown requested (SIGTERM/SIGINT) → HOLD (SHUTDOWN), then land;
6. telemetry not finite for `link_loss_s` → HOLD (TELEMETRY_INVALID); telemetry stale (frozen values or
   timestamps, or older than allowed: `app.core.freshness`) → HOLD (TELEMETRY_STALE);
7. battery below `battery_land_pct` → LANDING (LOW_BATTERY);
8. the vehicle outside the geofence → HOLD (GEOFENCE);
9. racing without a camera frame, or without a valid perception output, for `land_after_loss_s`
   → HOLD (CAMERA_LOST / PERCEPTION_LOST) (shorter losses fly `safe`: the pipeline brakes and hovers);
10. racing longer than `time_limit_s` → HOLD (TIME_LIMIT);
11. progress: CLIMB → RACE when the climb target is reached, RACE → FINISH after the last gate,
    FINISH → LANDING after `finish_hover_s`, HOLD → LANDING after `hold_before_land_s`;
    while LANDING: DISARM once on the ground for `disarm_after_s` and still armed; past `land_timeout_s`
    the landing is `overdue` (the shell says so once) and LAND is kept up: the program never walks away
    from an armed vehicle while it still has the link.

Exit code: 0 when LANDED after the course or a shutdown, 3 for every other ending.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from app.core.modes import PILOT_MODES, FlightMode, NamedEnum


class Phase(NamedEnum):
    PREFLIGHT = "preflight"
    CLIMB = "climb"
    RACE = "race"
    FINISH = "finish"
    HOLD = "hold"
    LANDING = "landing"
    LANDED = "landed"
    ABORTED = "aborted"


class Command(NamedEnum):
    NONE = "none"
    STREAM = "stream"
    HOLD = "hold"
    LAND = "land"
    DISARM = "disarm"
    STOP = "stop"


class Reason(NamedEnum):
    STARTED = "started"
    CLIMBED = "climbed"
    CLIMB_TIMEOUT = "climb_timeout"
    COURSE_DONE = "course_done"
    FINISHED = "finished"
    HELD = "held"
    DISARMED_ON_GROUND = "disarmed_on_ground"
    SHUTDOWN = "shutdown"
    WATCHDOG = "watchdog"
    TAKEOVER = "takeover"
    LINK_LOST = "link_lost"
    DISARMED = "disarmed"
    TELEMETRY_INVALID = "telemetry_invalid"
    LOW_BATTERY = "low_battery"
    GEOFENCE = "geofence"
    CAMERA_LOST = "camera_lost"
    PERCEPTION_LOST = "perception_lost"
    TIME_LIMIT = "time_limit"
    LAND_TIMEOUT = "land_timeout"
    COMMAND_FAILED = "command_failed"
    TELEMETRY_STALE = "telemetry_stale"
    INTERNAL_FAULT = "internal_fault"
    LOG_FAILED = "log_failed"
    PREFLIGHT_REFUSED = "preflight_refused"
    PILOT_ABORT = "pilot_abort"


STREAMING = (Phase.CLIMB, Phase.RACE, Phase.FINISH)
FLYING = STREAMING + (Phase.HOLD, Phase.LANDING)
TERMINAL = (Phase.LANDED, Phase.ABORTED)
# Modes only a pilot (RC or ground station) or the autopilot's own failsafe selects.
CLEAN_ENDINGS = (Reason.COURSE_DONE, Reason.SHUTDOWN, Reason.PILOT_ABORT)


@dataclass(frozen=True)
class MissionRules:
    """The configured values come from `app.flight.assemble.mission_rules` (their defaults are the config's)."""

    climb_timeout_s: float
    time_limit_s: float
    finish_hover_s: float
    land_timeout_s: float
    hold_before_land_s: float
    link_loss_s: float
    land_after_loss_s: float
    battery_land_pct: float
    disarm_after_s: float
    retry_s: float = 1.5  # a HOLD or LAND that has not shown in the flight mode by then is sent again
    ground_speed_m_s: float = 0.3  # "on the ground" also needs the vehicle at rest


@dataclass(frozen=True)
class MissionInputs:
    """What the machine sees each step (the core fills it from telemetry and its own bookkeeping)."""

    t_s: float
    connected: bool
    telemetry_age_s: float  # since the newest position sample (inf before the first)
    telemetry_finite: bool
    armed: bool
    flight_mode: FlightMode
    battery_pct: float  # NaN when unknown
    in_fence: bool
    climb_reached: bool
    course_done: bool
    frame_age_s: float  # since the newest camera frame (inf before the first)
    perception_age_s: float  # since the newest valid perception output (inf before the first)
    watchdog_tripped: bool = False
    shutdown: bool = False
    on_ground: bool = False  # the autopilot's landed state says ON_GROUND and the vehicle is at rest
    telemetry_stale: str = ""  # why telemetry is stale ("" when fresh)
    internal_fault: str = ""  # a task or thread that failed ("" when none)
    log_failed: bool = False
    pilot_abort: str = ""  # the pilot's start switch went off, or its RC signal was lost ("" when neither)


@dataclass(frozen=True)
class MissionEvent:
    t_s: float
    phase_from: Phase
    phase_to: Phase
    reason: Reason
    detail: str = ""


class Mission:
    """One flight's phase and the command for each step. `start()` once the vehicle is armed in offboard."""

    def __init__(self, rules: MissionRules) -> None:
        self.rules = rules
        self.phase = Phase.PREFLIGHT
        self.reason: Reason | None = None  # why the flight ended (or is ending)
        self.detail = ""
        self.events: list[MissionEvent] = []
        self._entered_t_s = math.nan
        self._race_t0_s = math.nan
        self._last_command_t_s = -math.inf
        self._bad_telemetry_since: float | None = None
        self._ground_since: float | None = None
        self.overdue = False  # still armed `land_timeout_s` after LAND

    @property
    def done(self) -> bool:
        return self.phase in TERMINAL

    @property
    def exit_code(self) -> int:
        return 0 if self.phase is Phase.LANDED and self.reason in CLEAN_ENDINGS else 3

    def start(self, t_s: float) -> None:
        self._go(t_s, Phase.CLIMB, Reason.STARTED)

    def _go(self, t_s: float, phase: Phase, reason: Reason, detail: str = "") -> None:
        self.events.append(MissionEvent(t_s, self.phase, phase, reason, detail))
        if phase is Phase.RACE:
            self._race_t0_s = t_s
        # The first cause of the ending is kept (a shutdown stays a shutdown through HOLD and LANDING);
        # an abort always names its own.
        if phase is Phase.ABORTED or (phase in (Phase.FINISH, Phase.HOLD, Phase.LANDING, Phase.LANDED)
                                      and self.reason is None):
            self.reason, self.detail = reason, detail
        self.phase = phase
        self._entered_t_s = t_s
        self._last_command_t_s = -math.inf

    def _fault(self, t_s: float, reason: Reason, detail: str = "") -> Command:
        if self.phase in STREAMING:
            self._go(t_s, Phase.HOLD, reason, detail)
            self._last_command_t_s = t_s
            return Command.HOLD
        return Command.NONE  # already holding or landing: the fault changes nothing

    def _abort(self, t_s: float, reason: Reason, detail: str = "") -> Command:
        self._go(t_s, Phase.ABORTED, reason, detail)
        return Command.STOP

    def force(self, t_s: float, phase: Phase, reason: Reason, detail: str = "") -> None:
        """Set the phase from outside the machine: the shell's emergency landing, flown when the streamer
        that drives `update` is gone."""
        if self.phase is not phase:
            self._go(t_s, phase, reason, detail)

    def command_failed(self, t_s: float, command: Command, detail: str) -> None:
        """A HOLD or LAND the autopilot refused: a refused HOLD goes straight to landing."""
        if command is Command.HOLD and self.phase is Phase.HOLD:
            self._go(t_s, Phase.LANDING, Reason.COMMAND_FAILED, detail)

    def update(self, x: MissionInputs) -> Command:
        r, t = self.rules, x.t_s
        if self.phase is Phase.PREFLIGHT or self.done:
            return Command.NONE
        # 1. link
        if not x.connected or x.telemetry_age_s > r.link_loss_s:
            detail = "autopilot reports the link down" if not x.connected else \
                f"no telemetry for {x.telemetry_age_s:.1f} s"
            return self._abort(t, Reason.LINK_LOST, detail)
        # 2. armed state
        if not x.armed:
            if self.phase is Phase.LANDING:
                self._go(t, Phase.LANDED, Reason.DISARMED_ON_GROUND)
                return Command.NONE
            return self._abort(t, Reason.DISARMED, f"disarmed in phase {self.phase.value}")
        # 3. a pilot's mode is never overridden, whatever else is wrong
        mode = x.flight_mode
        if mode in PILOT_MODES:
            return self._abort(t, Reason.TAKEOVER, f"flight mode {mode} in phase {self.phase.value}")
        # the watchdog (it has already asked for HOLD itself, so HOLD may show next: not a takeover)
        if x.watchdog_tripped and self.phase in STREAMING:
            return self._fault(t, Reason.WATCHDOG, "streamer or perception stalled")
        # 4. any other mode the app did not ask for while it streams
        if self.phase in STREAMING and mode is not FlightMode.OFFBOARD:
            return self._abort(t, Reason.TAKEOVER, f"flight mode {mode} in phase {self.phase.value}")
        if x.internal_fault and self.phase in STREAMING:
            return self._fault(t, Reason.INTERNAL_FAULT, x.internal_fault)
        if x.log_failed and self.phase in STREAMING:
            return self._fault(t, Reason.LOG_FAILED, "the flight log cannot be written")
        # 5. shutdown, or the pilot's abort switch
        if x.shutdown and self.phase in STREAMING:
            return self._fault(t, Reason.SHUTDOWN, "stop requested")
        if x.pilot_abort and self.phase in STREAMING:
            return self._fault(t, Reason.PILOT_ABORT, x.pilot_abort)
        # 6. telemetry values
        if not x.telemetry_finite:
            if self._bad_telemetry_since is None:
                self._bad_telemetry_since = t
            if t - self._bad_telemetry_since > r.link_loss_s:
                return self._fault(t, Reason.TELEMETRY_INVALID, "non-finite telemetry")
        else:
            self._bad_telemetry_since = None
        if x.telemetry_stale and self.phase in STREAMING:
            return self._fault(t, Reason.TELEMETRY_STALE, x.telemetry_stale)
        # 7. battery
        if self.phase in STREAMING + (Phase.HOLD,) and math.isfinite(x.battery_pct) and \
                x.battery_pct < r.battery_land_pct:
            self._go(t, Phase.LANDING, Reason.LOW_BATTERY, f"battery {x.battery_pct:.0f} %")
            self._last_command_t_s = t
            return Command.LAND
        # 8. geofence
        if not x.in_fence and self.phase in STREAMING:
            return self._fault(t, Reason.GEOFENCE, "vehicle outside the geofence")
        # 9, 10. racing rules
        if self.phase is Phase.RACE:
            if x.frame_age_s > r.land_after_loss_s:
                return self._fault(t, Reason.CAMERA_LOST, f"no camera frame for {x.frame_age_s:.1f} s")
            if x.perception_age_s > r.land_after_loss_s:
                return self._fault(t, Reason.PERCEPTION_LOST,
                                   f"no valid perception output for {x.perception_age_s:.1f} s")
            if t - self._race_t0_s > r.time_limit_s:
                return self._fault(t, Reason.TIME_LIMIT, f"racing for {r.time_limit_s:.0f} s")
        return self._progress(x)

    def _progress(self, x: MissionInputs) -> Command:
        r, t = self.rules, x.t_s
        since = t - self._entered_t_s
        if self.phase is Phase.CLIMB:
            if x.climb_reached:
                self._go(t, Phase.RACE, Reason.CLIMBED)
            elif since > r.climb_timeout_s:
                self._go(t, Phase.RACE, Reason.CLIMB_TIMEOUT)
        elif self.phase is Phase.RACE and x.course_done:
            self._go(t, Phase.FINISH, Reason.COURSE_DONE)
        elif self.phase is Phase.FINISH and since >= r.finish_hover_s:
            self._go(t, Phase.LANDING, Reason.FINISHED)
            self._last_command_t_s = t
            return Command.LAND
        elif self.phase is Phase.HOLD:
            if since >= r.hold_before_land_s:
                self._go(t, Phase.LANDING, Reason.HELD)
                self._last_command_t_s = t
                return Command.LAND
            if x.flight_mode is FlightMode.OFFBOARD:
                if t - self._last_command_t_s > r.retry_s:
                    self._last_command_t_s = t
                    return Command.HOLD
                return Command.STREAM  # until HOLD shows: a fresh hover target, never a stale one
            return Command.NONE
        elif self.phase is Phase.LANDING:
            self.overdue = since > r.land_timeout_s
            if x.on_ground:
                self._ground_since = t if self._ground_since is None else self._ground_since
                if t - self._ground_since >= r.disarm_after_s:
                    if t - self._last_command_t_s > r.retry_s:
                        self._last_command_t_s = t
                        return Command.DISARM
                    return Command.NONE
            else:
                self._ground_since = None
            if x.flight_mode is not FlightMode.LAND and t - self._last_command_t_s > r.retry_s:
                self._last_command_t_s = t
                return Command.LAND
            if x.flight_mode is FlightMode.OFFBOARD:
                return Command.STREAM  # until LAND shows, as for HOLD: a fresh hover target, never a stale one
            return Command.NONE
        return Command.STREAM if self.phase in STREAMING else Command.NONE
