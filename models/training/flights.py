"""Randomised approach flights for perception data: the lock-step vehicle flown by a perturbed scripted pilot.

One flight per seed, everything drawn from it (so a frame is reproducible from (seed, frame index)):

- course `random_track(seed)` (the course id is the seed: disjoint seed ranges are disjoint course draws);
- renderer style `Renderer(seed)` (domain randomisation: sky, ground texture, gate shade, fog, distractors),
  in a style family drawn from the seed among the ones asked for (`family_of`; `classic` by default);
- disturbance preset none / paper / heavy with probability 1/3 each, schedule `draw_schedule(preset, seed)`;
- pilot speed U(1, 4) m/s and approach length U(1, 2.5) m;
- the pilot flies a *perturbed copy* of the course: every gate centre moved by U(±0.3) m sideways and
  vertically and its yaw by U(±10°), so the drone passes off-centre and at an angle (the drone is a 0.3 m
  sphere and the opening 1.6 m: a 0.5 m offset still passes; larger tracking errors end in a collision,
  which ends the flight early, as a real crash would);
- a yaw wobble A sin(2π f t + p) on the pilot's heading, A ~ U(0, 25°), f ~ U(0.15, 0.6) Hz: the
  camera sweeps, so the next gate is often partly out of view, as during a turn;
- wind: mean U(±1) m/s north/east, gusts σ ~ U(0, 0.7) m/s (attitude variety).

Frames are taken on the 15 Hz perception clock (`every` = 1) or every k-th tick of it. Capture starts once
the vehicle is airborne and stops when the referee ends the flight (all gates passed, crash, miss) or at
the pilot's duration + 5 s.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from app.core.frames import wrap_pi
from firmware_interface.camera_geometry import CameraModel, FrameMapper
from sim_bridge.flights.scripted_pilot import PilotConfig, ScriptedPilot
from sim_bridge.world.camera_sim import SimCamera
from sim_bridge.world.disturbances import PRESETS
from sim_bridge.world.render import CameraConfig
from sim_bridge.world.tracks import Gate, Track, random_track
from sim_bridge.world.vehicle import FlightMode, LandedState, SimVehicle, WindConfig

TICK_HZ = 15.0  # the perception clock
VIS_CODES = ("visible", "partial", "occluded", "not_visible")  # stored as int8 index; "no next gate" = 3
MAX_SEED = 1_000_000  # training seeds stay below the benchmark's (which start at 1,000,000)


@dataclass(frozen=True)
class FlightSpec:
    seed: int
    preset: str
    speed_m_s: float
    approach_m: float
    gate_offsets_m: tuple[tuple[float, float], ...]  # (lateral, vertical) per gate, in the gate frame
    gate_yaw_offsets_rad: tuple[float, ...]
    yaw_wobble_rad: float
    yaw_wobble_hz: float
    yaw_wobble_phase_rad: float
    wind_mean_ne_m_s: tuple[float, float]
    gust_std_m_s: float
    distractors: int


def draw_flight(seed: int) -> FlightSpec:
    if not 0 <= seed < MAX_SEED:
        raise ValueError(f"flight seed must be in [0, {MAX_SEED}), got {seed}")
    track = random_track(seed)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 31337]))  # independent of the course's stream
    n = len(track.gates)
    u = rng.uniform
    return FlightSpec(
        seed=seed,
        preset=PRESETS[int(rng.integers(len(PRESETS)))],
        speed_m_s=float(u(1.0, 4.0)),
        approach_m=float(u(1.0, 2.5)),
        gate_offsets_m=tuple((float(u(-0.3, 0.3)), float(u(-0.3, 0.3))) for _ in range(n)),
        gate_yaw_offsets_rad=tuple(float(u(-1.0, 1.0) * math.radians(10.0)) for _ in range(n)),
        yaw_wobble_rad=float(u(0.0, math.radians(25.0))),
        yaw_wobble_hz=float(u(0.15, 0.6)),
        yaw_wobble_phase_rad=float(u(-math.pi, math.pi)),
        wind_mean_ne_m_s=(float(u(-1.0, 1.0)), float(u(-1.0, 1.0))),
        gust_std_m_s=float(u(0.0, 0.7)),
        distractors=int(rng.integers(0, 11)),
    )


def pilot_track(track: Track, spec: FlightSpec) -> Track:
    """The course as the pilot aims at it: gate centres and yaws perturbed (the real gates stay put)."""
    gates = []
    for gate, (lat, vert), dyaw in zip(track.gates, spec.gate_offsets_m, spec.gate_yaw_offsets_rad, strict=True):
        offset = gate.rot_g2n @ np.array([0.0, lat, vert])
        p = gate.pos + offset
        gates.append(Gate((float(p[0]), float(p[1]), float(p[2])), float(wrap_pi(gate.yaw_rad + dyaw))))
    return Track(track.name + ":pilot", tuple(gates), track.start, track.geofence)


@dataclass(frozen=True)
class FrameRecord:
    image_rgb: NDArray[np.uint8] | None
    index: int  # perception tick index within the flight (15 Hz)
    t_s: float
    gate_index: int  # −1: no next gate
    pose: tuple[float, float, float, float]  # (r, θ, ψ, φ); zeros without a next gate
    vis_code: int
    frac_in_view: float
    frac_unoccluded: float
    pixels: int
    gate_pixels_any: int  # pixels of any gate, the next or another (0: an empty frame)
    levels: NDArray[np.float64]  # (6,) Levels.as_array()
    pos_ned_m: NDArray[np.float64]
    quat_wxyz: NDArray[np.float64]
    omega_body_rad_s: NDArray[np.float64]
    vel_body_m_s: NDArray[np.float64]


def family_of(seed: int, families: tuple[str, ...]) -> str:
    """The style family a flight of `seed` is rendered in, drawn from `families` (one stream of its own)."""
    return families[int(np.random.default_rng([seed, 0x5717E]).integers(len(families)))] if families else "classic"


def fly(seed: int, every: int = 1, camera: CameraConfig | None = None, images: bool = True,
        families: tuple[str, ...] = ("classic",)) -> Iterator[FrameRecord]:
    """The frames of one flight, every `every`-th 15 Hz tick, with ground truth and visibility labels.

    `camera`: render with another camera (size, field of view, mount tilt); its frames are mapped to the
    network's camera by the function the flight uses (`firmware_interface.camera_geometry.FrameMapper`)."""
    spec = draw_flight(seed)
    mapper = None if camera is None else FrameMapper(
        CameraModel.pinhole(camera.width_px, camera.height_px, camera.hfov_rad, camera.tilt_up_rad))
    track = random_track(seed)
    wind = WindConfig((spec.wind_mean_ne_m_s[0], spec.wind_mean_ne_m_s[1], 0.0), spec.gust_std_m_s)
    pilot = ScriptedPilot(pilot_track(track, spec), PilotConfig(speed_m_s=spec.speed_m_s, approach_m=spec.approach_m))
    limit_s = pilot.duration_s + 5.0
    vehicle = SimVehicle(track, seed=seed, wind=wind, time_limit_s=limit_s + 10.0)
    cam = SimCamera(vehicle, seed, spec.preset, camera, spec.distractors, with_visibility=True,
                    duration_s=limit_s + 10.0, family=family_of(seed, families))
    dt = 1.0 / TICK_HZ
    first = pilot.setpoint(0.0)
    for _ in range(int(1.2 / dt) + 1):  # PX4: a > 2 Hz stream alive for > 1 s before OFFBOARD
        vehicle.offboard_setpoint(first)
        vehicle.advance(dt)
    if not (vehicle.set_mode(FlightMode.OFFBOARD).accepted and vehicle.arm().accepted):
        raise RuntimeError(f"flight {seed}: the vehicle refused offboard/arm")  # pragma: no cover
    t0 = vehicle.t_s
    tick = 0
    while vehicle.outcome is None and vehicle.t_s - t0 < limit_s:
        t = vehicle.t_s - t0
        sp = pilot.setpoint(t)
        wobble = spec.yaw_wobble_rad * math.sin(2 * math.pi * spec.yaw_wobble_hz * t + spec.yaw_wobble_phase_rad)
        vehicle.offboard_setpoint(replace(sp, yaw_rad=float(wrap_pi((sp.yaw_rad or 0.0) + wobble))))
        vehicle.advance(dt)
        tick += 1
        if vehicle.landed_state is LandedState.ON_GROUND or vehicle.outcome is not None or (tick - 1) % every:
            continue
        frame = cam.capture()
        st = vehicle.state
        vis = frame.visibility
        has_gate = frame.gate_pose is not None and frame.next_gate_index is not None
        yield FrameRecord(
            image_rgb=(frame.image_rgb if mapper is None else mapper(frame.image_rgb)) if images else None,
            index=tick - 1,
            t_s=float(t + dt),
            gate_index=int(frame.next_gate_index) if has_gate else -1,  # type: ignore[arg-type]
            pose=tuple(float(v) for v in frame.gate_pose) if has_gate else (0.0, 0.0, 0.0, 0.0),  # type: ignore
            vis_code=VIS_CODES.index(vis.visibility) if (has_gate and vis is not None) else 3,
            frac_in_view=float(vis.frac_in_view) if vis is not None else 0.0,
            frac_unoccluded=float(vis.frac_unoccluded) if vis is not None else 0.0,
            pixels=int(vis.pixels) if vis is not None else 0,
            gate_pixels_any=int(frame.any_gate_px or 0),
            levels=frame.levels.as_array(),
            pos_ned_m=st.pos_ned_m.copy(),
            quat_wxyz=st.quat_wxyz.copy(),
            omega_body_rad_s=st.omega_body_rad_s.copy(),
            vel_body_m_s=vehicle.rot_b2n.T @ st.vel_ned_m_s,
        )
