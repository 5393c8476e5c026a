"""The pipeline core flown on the lock-step simulator, one piece at a time: the 15 Hz tick with its 60 Hz
setpoints, the climb to the first gate's height, the landing, and the course as the pipeline knows it.

The race runner (`sim_bridge.lockstep_runner`) and the simulator branching (`sim_bridge.branching`) are both
built from these pieces.

Flight: arm and climb in offboard to the first gate's height above the start (takeoff is not timed; the lap
is first gate → last gate), then a 15 Hz perception tick drives `app.pipeline.Pipeline` and its trajectory
is sampled at 60 Hz as position + velocity + acceleration + yaw setpoints. After the last gate (or any end of
the flight) the drone lands. The pipeline knows the course only as the organisers' approximate gate
positions (`approximate_gates`: the truth perturbed per seed), used as a prior.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable

import numpy as np

from app.frames import FloatArray
from app.pipeline import Pipeline, TickOutput, VehicleState
from firmware_interface.protocol import NedSetpoint
from sim_bridge.lockstep import LockstepSim
from sim_bridge.tracks import Track

TICK_HZ = 15.0
SETPOINT_PER_TICK = 4  # 60 Hz setpoints
CLIMB_TIMEOUT_S = 8.0
PRIOR_SIGMA_NE_M = 0.5
PRIOR_SIGMA_D_M = 0.2
PRIOR_SIGMA_YAW_RAD = math.radians(5.0)


def vehicle_state(sim: LockstepSim) -> VehicleState:
    """The simulated vehicle's true state, as the pipeline takes it."""
    st = sim.vehicle.state
    return VehicleState(st.pos_ned_m.copy(), st.vel_ned_m_s.copy(), st.quat_wxyz.copy(), st.omega_body_rad_s.copy())


def climb(sim: LockstepSim, track: Track) -> None:
    """Offboard climb to the first gate's height over the start point, facing the course."""
    start = track.start.pos
    first = track.gates[0].pos
    target = np.array([start[0], start[1], first[2]])
    yaw = math.atan2(first[1] - start[1], first[0] - start[0])
    sim.start_offboard(NedSetpoint(target, yaw, np.zeros(3), np.zeros(3)))
    sim.arm()
    t_end = sim.t_s + CLIMB_TIMEOUT_S
    while sim.t_s < t_end and sim.vehicle.outcome is None:
        sim.set_position_velocity_acceleration_ned(target, np.zeros(3), np.zeros(3), yaw)
        sim.step(0.1)
        st = sim.vehicle.state
        if abs(st.pos_ned_m[2] - target[2]) < 0.15 and float(np.linalg.norm(st.vel_ned_m_s)) < 0.3:
            break


def fly_pipeline(sim: LockstepSim, pipe: Pipeline, time_limit_s: float,
                 on_tick: Callable[[TickOutput], None] | None = None) -> Counter[str]:
    """Tick the pipeline until the referee ends the flight or the pipeline passed every gate."""
    shares: Counter[str] = Counter()
    dt_tick = 1.0 / TICK_HZ
    t_end = sim.t_s + time_limit_s
    sim.step(dt_tick)
    while sim.vehicle.outcome is None and not pipe.done and sim.t_s < t_end:
        out = step_tick(sim, pipe)
        shares[out.strategy.value] += 1
        if on_tick is not None:
            on_tick(out)
    return shares


def step_tick(sim: LockstepSim, pipe: Pipeline, stop_gate: int | None = None) -> TickOutput:
    """One 15 Hz tick: the pipeline on the newest frame, then its trajectory streamed at 60 Hz for one tick
    (stopping early when the flight ends or the referee counts gate `stop_gate` passed)."""
    dt_tick = 1.0 / TICK_HZ
    frame = sim.latest_frame()
    out = pipe.tick(sim.t_s, None if frame is None else frame.image_rgb, vehicle_state(sim))
    for _ in range(SETPOINT_PER_TICK):
        sp = out.setpoint(sim.t_s)
        sim.set_position_velocity_acceleration_ned(sp.pos_ned_m, sp.vel_ned_m_s, sp.acc_ned_m_s2,
                                                   out.trajectory.yaw_rad)
        sim.step(dt_tick / SETPOINT_PER_TICK)
        if sim.vehicle.outcome is not None or (stop_gate is not None and sim.vehicle.gates_passed > stop_gate):
            break
    return out


def land(sim: LockstepSim) -> None:
    if sim.vehicle.armed and sim.vehicle.outcome in (None, "success"):
        sim.land()
        for _ in range(300):
            if not sim.vehicle.armed:
                break
            sim.step(0.1)


def approximate_gates(track: Track, seed: int) -> list[tuple[FloatArray, float]]:
    """The organisers' approximate gate positions: truth + N(0, 0.5 m) north/east, N(0, 0.2 m) down, N(0, 5°) yaw.

    The pipeline uses them only as the filter's prior and to turn toward an unseen gate.
    """
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7]))
    out = []
    for g in track.gates:
        off = rng.normal(0.0, [PRIOR_SIGMA_NE_M, PRIOR_SIGMA_NE_M, PRIOR_SIGMA_D_M])
        out.append((g.pos + off, float(g.yaw_rad + rng.normal(0.0, PRIOR_SIGMA_YAW_RAD))))
    return out
