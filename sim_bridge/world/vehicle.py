"""A simulated PX4 vehicle: commander (arming, modes, offboard rules, failsafe) over the rigid body.

Both the fake PX4 MAVLink endpoint and the in-process lock-step link drive this
same object, so the two transports behave alike. Time is the simulator's own
clock (`t_s`), advanced explicitly with `advance_to`.

PX4 behaviours reproduced (v1.14 semantics):
- OFFBOARD is refused unless a setpoint stream faster than 2 Hz has been alive
  for more than 1 s; arming in OFFBOARD needs the same.
- Offboard loss: no setpoint for COM_OF_LOSS_T s → HOLD, then after
  COM_FAIL_ACT_T s of hold → LAND. PX4's default hold delay is 5 s.
- LAND descends at MPC_LAND_SPEED and disarms on touchdown.
- TAKEOFF climbs to MIS_TAKEOFF_ALT at MPC_TKO_SPEED, then HOLD.
- A crash (frame bar, ground impact) cuts the motors and disarms.
Not reproduced: pre-flight auto-disarm (COM_DISARM_PRFLT), RC, geofence actions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from app.core.frames import FloatArray, quat_to_rot
from app.core.modes import FlightMode, LandedState
from sim_bridge.world.controller import ControllerGains, ControllerState, Setpoint, control
from sim_bridge.world.dynamics import QuadParams, QuadState, initial_state, step
from sim_bridge.world.referee import Outcome, Referee
from sim_bridge.world.tracks import Track

# PX4's custom modes (main, sub) of the modes the simulator flies.
PX4_MODES: dict[FlightMode, tuple[int, int]] = {
    FlightMode.MANUAL: (1, 0),
    FlightMode.HOLD: (4, 3),
    FlightMode.TAKEOFF: (4, 2),
    FlightMode.LAND: (4, 6),
    FlightMode.RTL: (4, 5),
    FlightMode.OFFBOARD: (6, 0),
    FlightMode.POSCTL: (3, 0),  # a pilot on the RC sticks (centred: hold position)
}


def mode_from_px4(main: int, sub: int) -> FlightMode | None:
    for mode, (m, s) in PX4_MODES.items():
        if m == main and (s == sub or (main in (1, 6) and sub == 0)):
            return mode
    return None


@dataclass(frozen=True)
class CommandResult:
    accepted: bool
    reason: str = ""


@dataclass(frozen=True)
class VehicleEvent:
    t_s: float
    kind: str
    detail: str = ""


@dataclass(frozen=True)
class WindConfig:
    """Ornstein–Uhlenbeck gusts around a mean wind, seeded per flight."""

    mean_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_m_s: float = 0.0
    gust_tau_s: float = 2.0


DEFAULT_PARAMS: dict[str, float] = {
    "COM_OF_LOSS_T": 1.0,
    "COM_FAIL_ACT_T": 5.0,
    "MIS_TAKEOFF_ALT": 2.5,
    "MPC_TKO_SPEED": 1.5,
    "MPC_LAND_SPEED": 0.7,
    "RTL_RETURN_ALT": 5.0,
    "MPC_XY_CRUISE": 5.0,
}

# Offboard-loss action, PX4 v1.14 `COM_OBL_RC_ACT` (0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land,
# 5 Hold, 6 Terminate, 7 Disarm). The vehicle holds, then lands after COM_FAIL_ACT_T: it says Hold.
OBL_ACTION_HOLD = 5

_STREAM_GAP_S = 0.5  # a gap above this restarts the ">2 Hz for >1 s" stream clock
_LAND_IMPACT_OK_M_S = 1.5
_CRASH_IMPACT_M_S = 1.0


@dataclass
class _Stream:
    start_t_s: float = -math.inf
    last_t_s: float = -math.inf
    setpoint: Setpoint | None = None

    def alive(self, t_s: float) -> bool:
        return t_s - self.last_t_s < _STREAM_GAP_S

    def ready(self, t_s: float) -> bool:
        return self.alive(t_s) and t_s - self.start_t_s > 1.0


@dataclass
class _ModeTarget:
    pos_ned_m: FloatArray = field(default_factory=lambda: np.zeros(3))
    entered_t_s: float = 0.0
    phase: int = 0


class SimVehicle:
    def __init__(
        self,
        track: Track,
        seed: int = 0,
        physics_hz: float = 250.0,
        params: QuadParams | None = None,
        gains: ControllerGains | None = None,
        wind: WindConfig | None = None,
        time_limit_s: float = 120.0,
        home_lat_deg: float = 41.1050,
        home_lon_deg: float = 29.0230,
        home_alt_m: float = 60.0,
    ) -> None:
        if physics_hz < 200.0:
            raise ValueError(f"physics_hz must be ≥ 200, got {physics_hz}")
        self.track = track
        self.params = params or QuadParams()
        self.gains = gains or ControllerGains()
        self.dt_s = 1.0 / physics_hz
        self.t_s = 0.0
        self.state: QuadState = initial_state(track.start.pos, track.start.yaw_rad)
        self.cstate = ControllerState()
        self.armed = False
        self.mode = FlightMode.HOLD
        self.landed_state = LandedState.ON_GROUND
        self.px4_params = dict(DEFAULT_PARAMS)
        self.auto_disarm = True  # PX4 disarms itself on touchdown in LAND/RTL (a fault can turn it off)
        self.events: list[VehicleEvent] = []
        self.referee = Referee(track.gates, track.geofence.contains, time_limit_s)
        self.home_lat_deg, self.home_lon_deg, self.home_alt_m = home_lat_deg, home_lon_deg, home_alt_m
        self.home_ned_m = track.start.pos.copy()
        self._stream = _Stream()
        self._target = _ModeTarget()
        self._failsafe_hold = False
        self._race_start_t_s: float | None = None
        self._ground_since_t_s: float | None = None
        self._crashed = False
        self._wind = wind or WindConfig()
        self._wind_rng = np.random.default_rng(seed)
        self._gust = np.zeros(3)

    # ------------------------------------------------------------------ read-outs
    @property
    def outcome(self) -> Outcome | None:
        return self.referee.outcome

    @property
    def gates_passed(self) -> int:
        return self.referee.next_gate

    @property
    def gates_total(self) -> int:
        return len(self.track.gates)

    @property
    def next_gate_index(self) -> int | None:
        return self.referee.next_gate if self.referee.next_gate < self.gates_total else None

    @property
    def lap_time_s(self) -> float | None:
        return self.referee.lap_time_s

    @property
    def crashed(self) -> bool:
        """A crash cut the motors: arming is refused for good (the fake PX4 reports prearm unhealthy)."""
        return self._crashed

    @property
    def battery_remaining(self) -> float:
        return max(0.0, 1.0 - self.state.battery_used_ah / self.params.battery_capacity_ah)

    @property
    def battery_voltage_v(self) -> float:
        # 4S LiPo: ~16.8 V full, ~14.0 V empty, roughly linear in between.
        return 14.0 + 2.8 * self.battery_remaining

    @property
    def rot_b2n(self) -> FloatArray:
        return quat_to_rot(self.state.quat_wxyz)

    def _event(self, kind: str, detail: str = "") -> None:
        self.events.append(VehicleEvent(self.t_s, kind, detail))

    def _set_mode(self, mode: FlightMode, why: str = "") -> None:
        if mode is not self.mode:
            self.mode = mode
            self._target = _ModeTarget(self.state.pos_ned_m.copy(), self.t_s)
            if mode is FlightMode.HOLD:
                self._target.pos_ned_m = self._braking_point()
            self._event("mode", f"{mode.name}{' (' + why + ')' if why else ''}")

    def _braking_point(self) -> FloatArray:
        # Stop where a 3 m/s² deceleration would: p + v|v| / (2 a).
        v = self.state.vel_ned_m_s
        return self.state.pos_ned_m + v * float(np.linalg.norm(v)) / (2 * 3.0)

    # ------------------------------------------------------------------ commands
    def arm(self) -> CommandResult:
        if self._crashed:
            return CommandResult(False, "vehicle crashed")
        if self.armed:
            return CommandResult(True, "already armed")
        if not self.state.on_ground:
            return CommandResult(False, "not landed")
        if self.mode is FlightMode.OFFBOARD and not self._stream.ready(self.t_s):
            return CommandResult(False, "no offboard signal")
        self.armed = True
        self._ground_since_t_s = self.t_s
        self.cstate.reset()
        self.cstate.yaw_sp_rad = None
        self._target = _ModeTarget(self.state.pos_ned_m.copy(), self.t_s)
        self._event("armed")
        return CommandResult(True)

    def disarm(self, force: bool = False) -> CommandResult:
        if not self.armed:
            return CommandResult(True, "already disarmed")
        if not force and self.landed_state is not LandedState.ON_GROUND:
            return CommandResult(False, "not landed")
        self._disarm("commanded")
        return CommandResult(True)

    def _disarm(self, why: str) -> None:
        self.armed = False
        self._event("disarmed", why)

    def set_mode(self, mode: FlightMode) -> CommandResult:
        if mode is FlightMode.POSCTL:  # PX4 refuses a manual mode without manual control input (no RC here)
            return CommandResult(False, "position control needs the RC sticks")
        if mode is FlightMode.OFFBOARD and not self._stream.ready(self.t_s):
            return CommandResult(False, "no offboard signal: stream setpoints > 2 Hz for > 1 s first")
        if mode is FlightMode.TAKEOFF:
            return self.takeoff()
        if mode is FlightMode.LAND:
            return self.land()
        if mode is FlightMode.RTL:
            return self.rtl()
        self._failsafe_hold = False
        self._set_mode(mode)
        return CommandResult(True)

    def takeoff(self, alt_m: float | None = None) -> CommandResult:
        if not self.armed:
            return CommandResult(False, "not armed")
        if alt_m is not None and math.isfinite(alt_m) and alt_m > 0:
            self.px4_params["MIS_TAKEOFF_ALT"] = float(alt_m)
        self._set_mode(FlightMode.TAKEOFF)
        self._target.pos_ned_m[2] = self.home_ned_m[2] - self.px4_params["MIS_TAKEOFF_ALT"]
        return CommandResult(True)

    def land(self) -> CommandResult:
        self._set_mode(FlightMode.LAND)
        return CommandResult(True)

    def rtl(self) -> CommandResult:
        self._set_mode(FlightMode.RTL)
        return CommandResult(True)

    def hold(self) -> CommandResult:
        return self.set_mode(FlightMode.HOLD)

    def pilot_takeover(self) -> None:
        """The pilot flips the RC mode switch to position control (sticks centred: the vehicle brakes and holds)."""
        self._failsafe_hold = False
        self._set_mode(FlightMode.POSCTL, "pilot took over")
        self._target.pos_ned_m = self._braking_point()

    def offboard_setpoint(self, sp: Setpoint) -> None:
        if not self._stream.alive(self.t_s):
            self._stream.start_t_s = self.t_s
        self._stream.last_t_s = self.t_s
        self._stream.setpoint = sp

    def get_param(self, name: str) -> float:
        return self.px4_params[name]

    def set_param(self, name: str, value: float) -> bool:
        if name not in self.px4_params or not math.isfinite(value):
            return False
        self.px4_params[name] = float(value)
        return True

    def param_names(self) -> list[str]:
        return list(self.px4_params)

    # ------------------------------------------------------------------ time
    def advance_to(self, t_s: float) -> None:
        while self.t_s + self.dt_s <= t_s + 1e-12:
            self._tick(self.dt_s)

    def advance(self, dt_s: float) -> None:
        self.advance_to(self.t_s + dt_s)

    def _mode_setpoint(self) -> Setpoint | None:
        """The setpoint the current mode flies, or None for motors idle."""
        tgt = self._target
        if self.mode is FlightMode.OFFBOARD:
            return self._stream.setpoint
        if self.mode is FlightMode.TAKEOFF:
            goal = tgt.pos_ned_m.copy()
            to_go = self.state.pos_ned_m[2] - goal[2]
            if to_go < 0.1:
                self._set_mode(FlightMode.HOLD, "takeoff done")
                self._target.pos_ned_m = goal
                return Setpoint(pos_ned_m=goal)
            # Climb at MPC_TKO_SPEED, slowing down over the last metre (v = min(v_tko, 1.0·Δd)).
            climb = min(self.px4_params["MPC_TKO_SPEED"], 1.0 * to_go)
            return Setpoint(pos_ned_m=np.array([goal[0], goal[1], np.nan]),
                            vel_ned_m_s=np.array([0.0, 0.0, -climb]))
        if self.mode is FlightMode.LAND:
            return Setpoint(pos_ned_m=np.array([tgt.pos_ned_m[0], tgt.pos_ned_m[1], np.nan]),
                            vel_ned_m_s=np.array([0.0, 0.0, self.px4_params["MPC_LAND_SPEED"]]))
        if self.mode is FlightMode.RTL:
            return self._rtl_setpoint()
        if self.mode in (FlightMode.HOLD, FlightMode.POSCTL):
            if self.landed_state is LandedState.ON_GROUND:
                return None
            return Setpoint(pos_ned_m=tgt.pos_ned_m)
        return None

    def _rtl_setpoint(self) -> Setpoint:
        tgt = self._target
        alt_d = self.home_ned_m[2] - self.px4_params["RTL_RETURN_ALT"]
        if tgt.phase == 0:  # climb
            if self.state.pos_ned_m[2] <= min(alt_d, tgt.pos_ned_m[2]) + 0.2:
                tgt.phase = 1
            return Setpoint(pos_ned_m=np.array([tgt.pos_ned_m[0], tgt.pos_ned_m[1],
                                                min(alt_d, tgt.pos_ned_m[2])]))
        home_alt = np.array([self.home_ned_m[0], self.home_ned_m[1], min(alt_d, tgt.pos_ned_m[2])])
        if tgt.phase == 1:  # fly home at cruise speed
            delta = home_alt - self.state.pos_ned_m
            dist = float(np.linalg.norm(delta))
            if dist < 0.3:
                tgt.phase = 2
            cruise = self.px4_params["MPC_XY_CRUISE"]
            vel = delta / dist * min(cruise, dist) if dist > 1e-6 else np.zeros(3)
            return Setpoint(vel_ned_m_s=vel)
        return Setpoint(pos_ned_m=np.array([self.home_ned_m[0], self.home_ned_m[1], np.nan]),
                        vel_ned_m_s=np.array([0.0, 0.0, self.px4_params["MPC_LAND_SPEED"]]))

    def _commander(self) -> None:
        t = self.t_s
        if self.mode is FlightMode.OFFBOARD and t - self._stream.last_t_s > self.px4_params["COM_OF_LOSS_T"]:
            self._set_mode(FlightMode.HOLD, "failsafe: offboard signal lost")
            self._failsafe_hold = True
            self._event("failsafe", "offboard signal lost")
            if self._race_start_t_s is not None:
                ev = self.referee.fail(Outcome.FAILSAFE, t)
                if ev is not None:
                    self._event(ev.kind)
        if (self._failsafe_hold and self.mode is FlightMode.HOLD
                and t - self._target.entered_t_s > self.px4_params["COM_FAIL_ACT_T"]):
            self._failsafe_hold = False
            self._set_mode(FlightMode.LAND, "failsafe")

    def _tick(self, dt: float) -> None:
        self._commander()
        prev_pos = self.state.pos_ned_m.copy()
        sp = self._mode_setpoint() if self.armed else None
        if sp is not None and sp.pos_ned_m is not None and np.isnan(sp.pos_ned_m).any():
            # NaN components mean "uncontrolled on this axis" (PX4 semantics): fill with the current state.
            pos = np.where(np.isnan(sp.pos_ned_m), self.state.pos_ned_m, sp.pos_ned_m)
            sp = Setpoint(pos_ned_m=pos, vel_ned_m_s=sp.vel_ned_m_s, acc_ned_m_s2=sp.acc_ned_m_s2,
                          yaw_rad=sp.yaw_rad, yaw_rate_rad_s=sp.yaw_rate_rad_s)
        if sp is None:
            thrust = self.params.min_thrust_n if self.armed else 0.0
            torque = np.zeros(3)
            self.cstate.reset()
        else:
            out = control(sp, self.state, self.cstate, self.params, self.gains, dt)
            thrust, torque = out.thrust_n, out.torque_nm
        wind = self._wind_step(dt)
        contact = step(self.state, self.params, thrust, torque, dt, wind)
        self.t_s += dt
        self._update_landed(contact.touched_ground, contact.impact_speed_m_s)
        if self._race_start_t_s is not None and not self._crashed:
            for ev in self.referee.update(prev_pos, self.state.pos_ned_m, self.t_s,
                                          self.t_s - self._race_start_t_s):
                self._event(ev.kind, "" if ev.gate_index is None else f"gate {ev.gate_index}")
                if ev.kind == Outcome.GATE_COLLISION.value:
                    self._crash("hit a gate frame")

    def _wind_step(self, dt: float) -> FloatArray | None:
        w = self._wind
        if w.gust_std_m_s <= 0 and not any(w.mean_ned_m_s):
            return None
        # dg = −g/τ dt + σ √(2/τ) dW
        self._gust += -self._gust / w.gust_tau_s * dt + w.gust_std_m_s * math.sqrt(2 * dt / w.gust_tau_s) * \
            self._wind_rng.standard_normal(3)
        return np.asarray(w.mean_ned_m_s) + self._gust

    def _update_landed(self, touched: bool, impact_m_s: float) -> None:
        on_ground = self.state.on_ground or self.state.pos_ned_m[2] >= -0.02
        if touched and self._race_start_t_s is not None and not self.referee.finished:
            commanded_landing = self.mode in (FlightMode.LAND, FlightMode.RTL)
            if impact_m_s > (_LAND_IMPACT_OK_M_S if commanded_landing else _CRASH_IMPACT_M_S) or \
                    not commanded_landing:
                ev = self.referee.fail(Outcome.GROUND, self.t_s)
                if ev is not None:
                    self._event(ev.kind, f"impact {impact_m_s:.2f} m/s")
                if impact_m_s > _CRASH_IMPACT_M_S:
                    self._crash("ground impact")
        if not on_ground:
            self._ground_since_t_s = None
            if self.landed_state is LandedState.ON_GROUND:
                self.landed_state = LandedState.TAKING_OFF
                if self._race_start_t_s is None and self.armed:
                    self._race_start_t_s = self.t_s
            elif self.landed_state is LandedState.TAKING_OFF and self.state.pos_ned_m[2] < -0.5:
                self.landed_state = LandedState.IN_AIR
            elif self.landed_state is LandedState.IN_AIR and self.mode is FlightMode.LAND:
                self.landed_state = LandedState.LANDING
            return
        if self._ground_since_t_s is None:
            self._ground_since_t_s = self.t_s
        if self.landed_state is not LandedState.ON_GROUND and self.t_s - self._ground_since_t_s > 0.3:
            self.landed_state = LandedState.ON_GROUND
            self._event("landed")
            if self.armed and self.auto_disarm and self.mode in (FlightMode.LAND, FlightMode.RTL):
                self._disarm("auto-disarm on touchdown")
                self._set_mode(FlightMode.HOLD, "landed")

    def _crash(self, why: str) -> None:
        self._crashed = True
        if self.armed:
            self._disarm(f"crash: {why}")
