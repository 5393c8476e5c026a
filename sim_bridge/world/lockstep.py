"""The lock-step link: the simulated vehicle and camera stepped in-process, as fast as the CPU allows.

It offers the operations of `firmware_interface.protocol.Autopilot` (telemetry,
arm, takeoff, offboard with position/velocity/acceleration setpoints, hold,
land) plus the camera's frames, synchronously and on the simulator's clock, so
benchmarks and data generation run many times faster than real time and are
deterministic per seed. `LockstepAutopilot` wraps it in the async Protocol.

Like MAVSDK, the link re-sends the last offboard setpoint at 20 Hz until
offboard is stopped, so a stalled planner leaves the vehicle on a stale
setpoint here exactly as it would on a real drone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.core.modes import FlightMode, LandedState
from firmware_interface.protocol import AutopilotError, FloatArray, Health, NedSetpoint, VehicleTelemetry
from sim_bridge.world.camera_sim import SimCamera, SimFrame
from sim_bridge.world.controller import Setpoint
from sim_bridge.world.race_result import SimResult
from sim_bridge.world.referee import Outcome
from sim_bridge.world.render import CameraConfig
from sim_bridge.world.tracks import Track
from sim_bridge.world.vehicle import OBL_ACTION_HOLD, CommandResult, SimVehicle, WindConfig

RESEND_PERIOD_S = 0.05  # MAVSDK re-sends the last setpoint at 20 Hz


@dataclass(frozen=True)
class LockstepConfig:
    track: Track
    seed: int = 0
    noise: str = "paper"
    camera: CameraConfig = CameraConfig()
    camera_hz: float = 30.0
    physics_hz: float = 250.0
    time_limit_s: float = 120.0
    wind: WindConfig | None = None
    distractors: int = 6
    render: bool = True
    with_visibility: bool = False
    style: str = "classic"  # the renderer's style family (`sim_bridge.world.scene.STYLE_FAMILIES`)


class LockstepSim:
    def __init__(self, cfg: LockstepConfig) -> None:
        self.cfg = cfg
        self.vehicle = SimVehicle(cfg.track, seed=cfg.seed, physics_hz=cfg.physics_hz, wind=cfg.wind,
                                  time_limit_s=cfg.time_limit_s)
        self.camera = SimCamera(self.vehicle, cfg.seed, cfg.noise, cfg.camera, cfg.distractors,
                                cfg.with_visibility, family=cfg.style) if cfg.render else None
        self._frame_period_s = 1.0 / cfg.camera_hz
        self._next_frame_t_s = 0.0
        self._latest: SimFrame | None = None
        self._setpoint: Setpoint | None = None
        self._next_resend_t_s = 0.0
        self._streaming = False

    # ------------------------------------------------------------------ clock and frames
    @property
    def t_s(self) -> float:
        return self.vehicle.t_s

    def step(self, dt_s: float) -> list[SimFrame]:
        """Advance the simulation by dt; returns the frames exposed meanwhile (at camera_hz)."""
        end = self.vehicle.t_s + dt_s
        frames: list[SimFrame] = []
        while True:
            due = [end]
            if self.camera is not None:
                due.append(self._next_frame_t_s)
            if self._streaming:
                due.append(self._next_resend_t_s)
            t_next = min(due)
            if t_next > end:
                break
            self.vehicle.advance_to(t_next)
            # Physics moves in whole ticks: an event fires on the last tick before it is due
            # (advance_to stops where one more tick would pass t_next, so this always makes progress).
            horizon = self.vehicle.t_s + self.vehicle.dt_s + 1e-12
            if self._streaming and horizon >= self._next_resend_t_s:
                self._resend()
            if self.camera is not None and horizon >= self._next_frame_t_s:
                self._latest = self.camera.capture()
                frames.append(self._latest)
                self._next_frame_t_s += self._frame_period_s
            if t_next >= end:
                break
        return frames

    def latest_frame(self) -> SimFrame | None:
        return self._latest

    # ------------------------------------------------------------------ the Autopilot operations
    def telemetry(self) -> VehicleTelemetry:
        v, st = self.vehicle, self.vehicle.state
        return VehicleTelemetry(
            t_s=v.t_s, pos_ned_m=st.pos_ned_m, vel_ned_m_s=st.vel_ned_m_s, quat_wxyz=st.quat_wxyz,
            omega_body_rad_s=st.omega_body_rad_s, armed=v.armed, flight_mode=v.mode,
            landed_state=v.landed_state, in_air=v.landed_state is not LandedState.ON_GROUND,
            battery_pct=100.0 * v.battery_remaining, autopilot_t_s=v.t_s, clock_offset_s=0.0, link_rtt_s=0.0)

    def get_param(self, name: str) -> float | None:
        """A PX4 parameter of the simulated vehicle, as the fake PX4 serves it (None if it has none)."""
        if name == "COM_OBL_RC_ACT":
            return float(OBL_ACTION_HOLD)
        return self.vehicle.px4_params.get(name)

    def health(self) -> Health:
        return Health(True, True, True, armable=not self.vehicle.armed)

    def arm(self) -> None:
        _check(self.vehicle.arm(), "arm")

    def disarm(self) -> None:
        _check(self.vehicle.disarm(), "disarm")

    def takeoff(self, alt_m: float) -> None:
        _check(self.vehicle.takeoff(alt_m), "takeoff")

    def hold(self) -> None:
        self._streaming = False
        _check(self.vehicle.hold(), "hold")

    def land(self) -> None:
        self._streaming = False
        _check(self.vehicle.land(), "land")

    def set_position_velocity_ned(self, pos_ned_m: FloatArray, vel_ned_m_s: FloatArray, yaw_rad: float) -> None:
        self._send(Setpoint(pos_ned_m=np.array(pos_ned_m, float), vel_ned_m_s=np.array(vel_ned_m_s, float),
                            yaw_rad=float(yaw_rad)))

    def set_position_velocity_acceleration_ned(self, pos_ned_m: FloatArray, vel_ned_m_s: FloatArray,
                                               acc_ned_m_s2: FloatArray, yaw_rad: float) -> None:
        self._send(Setpoint(pos_ned_m=np.array(pos_ned_m, float), vel_ned_m_s=np.array(vel_ned_m_s, float),
                            acc_ned_m_s2=np.array(acc_ned_m_s2, float), yaw_rad=float(yaw_rad)))

    def set_setpoint(self, sp: Setpoint) -> None:
        """Any PX4 setpoint combination (the simulator's own type)."""
        self._send(sp)

    def start_offboard(self, initial: NedSetpoint) -> list[SimFrame]:
        """Stream `initial` for 1.1 s of sim time (PX4's rule), then switch to OFFBOARD."""
        self.set_position_velocity_acceleration_ned(
            initial.pos_ned_m, initial.vel_ned_m_s,
            initial.acc_ned_m_s2 if initial.acc_ned_m_s2 is not None else np.zeros(3), initial.yaw_rad)
        frames = self.step(1.1)
        _check(self.vehicle.set_mode(FlightMode.OFFBOARD), "start_offboard")
        return frames

    def stop_offboard(self) -> None:
        self._streaming = False
        if self.vehicle.mode is FlightMode.OFFBOARD:
            _check(self.vehicle.set_mode(FlightMode.HOLD), "stop_offboard")

    def _send(self, sp: Setpoint) -> None:
        self._setpoint = sp
        self._streaming = True
        self.vehicle.offboard_setpoint(sp)
        self._next_resend_t_s = self.vehicle.t_s + RESEND_PERIOD_S

    def _resend(self) -> None:
        if self._setpoint is not None:
            self.vehicle.offboard_setpoint(self._setpoint)
        self._next_resend_t_s += RESEND_PERIOD_S

    # ------------------------------------------------------------------ result
    def result(self, wall_time_s: float, planner_share: dict[str, float]) -> SimResult:
        v = self.vehicle
        outcome = v.outcome
        return SimResult(success=outcome is Outcome.SUCCESS, lap_time_s=v.lap_time_s, gates_passed=v.gates_passed,
                         gates_total=v.gates_total,
                         crash=None if outcome in (None, Outcome.SUCCESS) else str(outcome),
                         planner_share=planner_share, sim_time_s=v.t_s, wall_time_s=wall_time_s)


def _check(res: CommandResult, what: str) -> None:
    if not res.accepted:
        raise AutopilotError("COMMAND_DENIED", f"lockstep {what}", res.reason)


class LockstepAutopilot:
    """`firmware_interface.protocol.Autopilot` over a LockstepSim: every call completes at once on sim time."""

    def __init__(self, sim: LockstepSim) -> None:
        self.sim = sim

    async def connect(self, url: str = "lockstep://", timeout_s: float = 10.0) -> None:
        return None

    async def wait_healthy(self, timeout_s: float = 10.0) -> Health:
        return self.sim.health()

    async def get_param(self, name: str) -> float | None:
        return self.sim.get_param(name)

    async def arm(self) -> None:
        self.sim.arm()

    async def disarm(self) -> None:
        self.sim.disarm()

    async def takeoff(self, alt_m: float) -> None:
        self.sim.takeoff(alt_m)

    async def start_offboard(self, initial: NedSetpoint) -> None:
        self.sim.start_offboard(initial)

    async def stop_offboard(self) -> None:
        self.sim.stop_offboard()

    def set_position_velocity_ned(self, pos_ned_m: FloatArray, vel_ned_m_s: FloatArray, yaw_rad: float) -> None:
        self.sim.set_position_velocity_ned(pos_ned_m, vel_ned_m_s, yaw_rad)

    def set_position_velocity_acceleration_ned(self, pos_ned_m: FloatArray, vel_ned_m_s: FloatArray,
                                               acc_ned_m_s2: FloatArray, yaw_rad: float) -> None:
        self.sim.set_position_velocity_acceleration_ned(pos_ned_m, vel_ned_m_s, acc_ned_m_s2, yaw_rad)

    async def hold(self) -> None:
        self.sim.hold()

    async def land(self) -> None:
        self.sim.land()

    def request_hold(self) -> None:
        self.sim.hold()

    def telemetry(self) -> VehicleTelemetry:
        return self.sim.telemetry()

    async def close(self) -> None:
        return None
