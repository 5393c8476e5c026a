"""`uds bench sim`: the simulator bridge's speed figures, printed one per line (tests never time these).

- renderer frames/s at 200×200 on one core (OpenCV limited to one thread), with `paper` disturbances;
- lock-step simulator speed with the camera rendering at 30 Hz, as a multiple of real time;
- fake PX4 telemetry rate and setpoint-to-state latency, seen by a pymavlink client over loopback UDP;
- camera stream delivery rate and publish-to-read latency;
- how much of a 20 s flight each disturbance preset disturbs.
"""

from __future__ import annotations

import time
from typing import Any

import cv2


def run_bench_sim(seconds: float = 3.0, verbose: bool = True) -> dict[str, Any]:
    from sim_bridge.camera_stream import bench_stream
    from sim_bridge.fake_px4 import bench_fake_px4
    from sim_bridge.lockstep import bench_lockstep
    from sim_bridge.render import bench_renderer

    t0 = time.perf_counter()
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # "on one core": OpenCV would otherwise use both cores for some kernels
    try:
        renderer = bench_renderer(seconds)
        lockstep = bench_lockstep(seconds, render=True)
        lockstep_no_camera = bench_lockstep(seconds, render=False)
    finally:
        cv2.setNumThreads(threads)
    from sim_bridge.disturbances import PRESETS, preset_stats

    presets = {name: preset_stats(name) for name in PRESETS}
    fake = bench_fake_px4(max(seconds, 3.0))
    stream = bench_stream(seconds)
    result = {
        "renderer": renderer,
        "lockstep": lockstep,
        "lockstep_no_camera": lockstep_no_camera,
        "fake_px4": fake,
        "camera_stream": stream,
        "disturbance_presets": presets,
        "wall_time_s": round(time.perf_counter() - t0, 2),
    }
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
