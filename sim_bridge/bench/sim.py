"""`uds bench sim`: the simulator bridge's speed figures, printed one per line (tests never time these).

- renderer frames/s at 200×200 on one core (OpenCV limited to one thread), with `paper` disturbances;
- lock-step simulator speed with the camera rendering at 30 Hz, as a multiple of real time;
- fake PX4 telemetry rate and setpoint-to-state latency, seen by a pymavlink client over loopback UDP;
- camera stream delivery rate and publish-to-read latency;
- how much of a 20 s flight each disturbance preset disturbs.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from app.core.frames import FloatArray, euler_to_rot
from app.core.results import Result
from sim_bridge.world.disturbances import apply_disturbances, draw_schedule
from sim_bridge.world.render import CameraConfig, Renderer
from sim_bridge.world.tracks import Track, paper_track


@dataclass(frozen=True)
class SimBench(Result):
    """The simulator bridge's speed figures, one section per part (the keys its benchmark function returns)."""

    renderer: dict[str, float | int | str]
    lockstep: dict[str, float]
    lockstep_no_camera: dict[str, float]
    fake_px4: dict[str, Any]
    camera_stream: dict[str, float]
    disturbance_presets: dict[str, dict[str, float]]  # by preset
    wall_time_s: float


def run_bench_sim(seconds: float = 3.0, verbose: bool = True) -> SimBench:
    from sim_bridge.px4.camera_stream import bench_stream
    from sim_bridge.px4.sitl import bench_fake_px4

    t0 = time.perf_counter()
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # "on one core": OpenCV would otherwise use both cores for some kernels
    try:
        renderer = bench_renderer(seconds)
        lockstep = bench_lockstep(seconds, render=True)
        lockstep_no_camera = bench_lockstep(seconds, render=False)
    finally:
        cv2.setNumThreads(threads)
    from sim_bridge.world.disturbances import PRESETS, preset_stats

    presets = {name: preset_stats(name) for name in PRESETS}
    fake = bench_fake_px4(max(seconds, 3.0))
    stream = bench_stream(seconds)
    result = SimBench(renderer, lockstep, lockstep_no_camera, fake, stream, presets,
                      round(time.perf_counter() - t0, 2))
    if verbose:
        print(f"renderer 200x200, one core, paper disturbances: {renderer['fps']:.0f} frames/s "
              f"(goal >= 300)")
        print(f"lock-step simulator, camera at 30 Hz: {lockstep['realtime_factor']:.1f}x real time "
              f"(goal >= 20x); without camera {lockstep_no_camera['realtime_factor']:.0f}x")
        print(f"fake PX4 telemetry: LOCAL_POSITION_NED {fake['local_position_ned_hz']:.1f} Hz, "
              f"ATTITUDE_QUATERNION {fake['attitude_quaternion_hz']:.1f} Hz, HEARTBEAT {fake['heartbeat_hz']:.1f} Hz")
        for key in ("setpoint_to_consumed_ms", "setpoint_to_response_ms"):
            d = fake[key]
            if d.get("n"):
                print(f"fake PX4 {key}: median {d['p50']:.2f}, p95 {d['p95']:.2f}, max {d['max']:.2f} (n={d['n']})")
        for name, st in presets.items():
            print(f"noise preset {name}: disturbed {100 * st['disturbed_share']:.0f} % of a 20 s flight, "
                  f"{st['episodes_per_flight']:.1f} episodes (200 seeds)")
        print(f"camera stream 200x200: {stream['fps_delivered']:.1f} frames/s delivered, publish-to-read "
              f"median {stream['latency_median_ms']:.2f} ms, p95 {stream['latency_p95_ms']:.2f} ms")
    return result


# ------------------------------------------------------------------------ renderer


def _bench_path(track: Track, n_frames: int, fps: float) -> list[tuple[FloatArray, FloatArray, int, FloatArray,
                                                                         FloatArray]]:
    """A smooth fly-through at ~3 m/s with some roll/pitch wobble: (pos, rot, next gate, ω_body, v_body)."""
    pts = np.array([track.start.pos + np.array([0.0, 0.0, -1.5])] + [g.pos for g in track.gates])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s_cum = np.concatenate([[0.0], np.cumsum(seg)])
    out = []
    for i in range(n_frames):
        t = i / fps
        s = (3.0 * t) % s_cum[-1]
        k = int(np.searchsorted(s_cum, s, side="right") - 1)
        k = min(k, len(seg) - 1)
        d = (pts[k + 1] - pts[k]) / max(seg[k], 1e-9)
        pos = pts[k] + d * (s - s_cum[k])
        yaw = math.atan2(d[1], d[0]) + 0.3 * math.sin(0.7 * t)
        roll, pitch = 0.25 * math.sin(1.3 * t), -0.15 + 0.1 * math.sin(0.9 * t)
        omega = np.array([0.33 * math.cos(1.3 * t), 0.09 * math.cos(0.9 * t), 0.21 * math.cos(0.7 * t) + 0.5])
        out.append((pos, euler_to_rot(roll, pitch, yaw), k, omega, np.array([3.0, 0.0, 0.0])))
    return out


def bench_renderer(seconds: float = 3.0) -> dict[str, float | int | str]:
    """Frames/s at 200×200 on one thread: render (no visibility) + disturbances with preset `paper`.

    Also reports the render-only and disturbance-only costs and the rate with visibility on.
    """
    prev_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        camera = CameraConfig()
        track = paper_track()
        renderer = Renderer(track, camera, seed=0, distractors=8)
        schedule = draw_schedule("paper", seed=0, duration_s=600.0)
        rng = np.random.default_rng(0)
        path = _bench_path(track, 900, 30.0)

        def run(with_vis: bool, budget_s: float) -> tuple[int, float, float, float]:
            n, t_render, t_dist = 0, 0.0, 0.0
            t_start = time.perf_counter()
            while time.perf_counter() - t_start < budget_s:
                pos, rot, nxt, omega, vel = path[n % len(path)]
                t0 = time.perf_counter()
                out = renderer.render(pos, rot, nxt, with_visibility=with_vis)
                t1 = time.perf_counter()
                apply_disturbances(out.image_rgb, schedule.levels_at(n / 30.0), omega, vel, camera, rng)
                t2 = time.perf_counter()
                t_render += t1 - t0
                t_dist += t2 - t1
                n += 1
            return n, time.perf_counter() - t_start, t_render, t_dist

        run(False, min(0.3, seconds / 10))  # warm-up
        n, wall, t_r, t_d = run(False, seconds)
        n_v, wall_v, _, _ = run(True, max(0.5, seconds / 3))
        return {"width_px": camera.width_px, "height_px": camera.height_px, "preset": "paper", "threads": 1,
                "distractors": 8, "frames": n, "seconds": wall, "fps": n / wall,
                "ms_per_frame": 1e3 * wall / n, "render_ms": 1e3 * t_r / n, "disturb_ms": 1e3 * t_d / n,
                "fps_with_visibility": n_v / wall_v}
    finally:
        cv2.setNumThreads(prev_threads)


def bench_lockstep(seconds: float = 3.0, render: bool = True) -> dict[str, float]:
    """Sim seconds per wall second, hovering then flying the paper course, camera at 30 Hz."""
    from firmware_interface.protocol import NedSetpoint
    from sim_bridge.flights.scripted_pilot import ScriptedPilot
    from sim_bridge.world.lockstep import LockstepConfig, LockstepSim
    from sim_bridge.world.tracks import paper_track

    track = paper_track()
    sim = LockstepSim(LockstepConfig(track, seed=1_000_000, noise="paper", render=render))
    pilot = ScriptedPilot(track)
    first = pilot.setpoint(0.0)
    t_wall = time.perf_counter()
    sim.start_offboard(NedSetpoint(first.pos_ned_m, first.yaw_rad or 0.0, first.vel_ned_m_s))
    sim.arm()
    t0 = sim.t_s
    frames = 0
    while time.perf_counter() - t_wall < seconds and sim.vehicle.outcome in (None, "success"):
        sp = pilot.setpoint(sim.t_s - t0)
        sim.set_setpoint(sp)
        frames += len(sim.step(1.0 / 15.0))
    wall = time.perf_counter() - t_wall
    return {"realtime_factor": sim.t_s / wall, "sim_time_s": sim.t_s, "wall_time_s": wall,
            "frames": frames, "frames_per_sim_s": frames / max(sim.t_s, 1e-9),
            "physics_hz": sim.cfg.physics_hz, "camera_hz": sim.cfg.camera_hz if render else math.nan}
