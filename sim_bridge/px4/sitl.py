"""`uds sitl`: the fake PX4 served on its own, for any MAVLink client, until SIGINT or SIGTERM; and the
benchmark of its MAVLink rates (`uds bench sim`)."""

from __future__ import annotations

import collections
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any, TextIO

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.px4.fake_px4 import FakePx4
from sim_bridge.px4.mavlink_io import NO_FAULTS, FaultConfig
from sim_bridge.world.vehicle import SimVehicle

NOISE_LEVELS = ("none", "paper", "heavy")


def run_sitl(
    track: str = "paper",
    seed: int = 0,
    mavlink_url: str = "udpout://127.0.0.1:14540",
    noise: str = "none",
    faults: FaultConfig = NO_FAULTS,
    ready_callback: Callable[[FakePx4], None] | None = None,
    stop_event: threading.Event | None = None,
    out: TextIO | None = None,
    err: TextIO | None = None,
    camera_port: int = -1,
    camera_factory: Callable[[FakePx4, int, str, int], Any] | None = None,
    params: dict[str, float] | None = None,
) -> int:
    """`uds sitl`: serve one simulated vehicle until SIGINT/SIGTERM (or stop_event). Returns the exit code.

    Prints `uds sitl: listening on udpin://IP:PORT` (or `sending to udpout://…`) once
    bound. User mistakes (bad URL or track, port in use) print one line on err
    and return 2. The camera is the renderer's: with camera_port ≥ 0,
    `camera_factory(fake, camera_port, noise, seed)` must start it (typically
    `fake.on_tick(render_and_publish, 1 / 30)` plus an MJPEG server) and return
    something with close(); `noise` is only validated here.
    """
    from sim_bridge.world.tracks import TrackError, load_track  # noqa: PLC0415 - keep import time of the module low

    out = out or sys.stdout
    err = err or sys.stderr
    try:
        if noise not in NOISE_LEVELS:
            raise ValueError(f"noise {noise!r}: expected one of {', '.join(NOISE_LEVELS)}")
        if isinstance(camera_port, bool) or not isinstance(camera_port, int) or not -1 <= camera_port <= 65535:
            raise ValueError(f"camera port {camera_port!r}: expected -1 (off), 0 (ephemeral) or 1..65535")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"seed {seed!r}: expected a non-negative integer")
        vehicle = SimVehicle(load_track(track), seed=seed)
        fake = FakePx4(vehicle, mavlink_url, faults)
        for name, value in (params or {}).items():
            fake.set_param(name, value)
        fake.open()
    except (ValueError, TrackError, OSError) as exc:  # PortInUseError is an OSError
        print(f"uds sitl: error: {exc}", file=err)
        return 2
    stop = stop_event or threading.Event()
    previous: dict[int, Any] = {}
    camera: Any | None = None
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda *_: stop.set())
    try:
        if fake.url.mode == "udpin":
            print(f"uds sitl: listening on {fake.bound_url}", file=out, flush=True)
        else:
            print(f"uds sitl: sending to {fake.url} from udp port {fake.bound_port}", file=out, flush=True)
        if camera_port >= 0 and camera_factory is not None:
            camera = camera_factory(fake, camera_port, noise, seed)
        elif camera_port >= 0:
            print("uds sitl: camera off (no renderer wired in)", file=out, flush=True)
        if ready_callback is not None:
            ready_callback(fake)
        fake.run_forever(stop)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        fake.close()
        if camera is not None:
            camera.close()
    snap = fake.snapshot()
    print(f"uds sitl: stopped at t={snap.t_s:.1f} s, gates {snap.gates_passed}/{snap.gates_total}, "
          f"outcome {snap.outcome or 'none'}, mode {snap.mode.name}, {'ARMED' if snap.armed else 'disarmed'}",
          file=out, flush=True)
    return 0


# ---------------------------------------------------------------------------- benchmark


def bench_fake_px4(seconds: float = 5.0) -> dict[str, Any]:
    """Telemetry rates and setpoint latency seen by a pymavlink client on loopback, in real time.

    - `*_hz`: messages received per second over the measuring window, while hovering in OFFBOARD.
    - `setpoint_to_consumed_ms`: from the client's sendto() of a new position setpoint to the end
      of the first physics step that flew it (the fake's clock, same process, same monotonic clock).
    - `setpoint_to_response_ms`: from that sendto() to the first LOCAL_POSITION_NED the client
      receives whose north velocity has changed by 0.05 m/s toward the new target: link + loop +
      the vehicle's own dynamics (motor lag, tilt-up), so mostly physics.
    Steps of ±0.25 m north about the hover point every 1 s, setpoints streamed at 50 Hz.
    """
    from sim_bridge.px4.mavlink_io import UdpMavClient  # noqa: PLC0415
    from sim_bridge.world.tracks import paper_track  # noqa: PLC0415

    hover = np.array([0.0, 0.0, -2.0])
    fake = FakePx4(SimVehicle(paper_track(), seed=0), "udpin://127.0.0.1:0").start()
    client = UdpMavClient(("127.0.0.1", fake.bound_port))
    target = hover.copy()
    last_send = [0.0]

    def pump(duration_s: float, until: Callable[[Any], bool] | None = None) -> Any | None:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            if time.monotonic() - last_send[0] >= 0.02:
                client.send_position_target(target)
                last_send[0] = time.monotonic()
            for msg in client.receive(0.005):
                if until is not None and until(msg):
                    return msg
        return None

    try:
        client.heartbeat()
        pump(1.3)
        for cmd, params in ((400, (1.0,)), (176, (1.0, 6.0, 0.0))):
            ack = client.command(cmd, *params)
            if ack is None or ack.result != mavlink2.MAV_RESULT_ACCEPTED:
                raise RuntimeError(f"bench: command {cmd} not accepted: {ack}")
        pump(15.0, lambda m: m.get_type() == "LOCAL_POSITION_NED" and abs(m.z - hover[2]) < 0.05
             and abs(m.vz) < 0.05)
        counts: collections.Counter[str] = collections.Counter()
        last_vx = [0.0]
        consumed_ms: list[float] = []
        response_ms: list[float] = []
        t_start = time.monotonic()
        step = 0
        while time.monotonic() - t_start < seconds:
            step += 1
            direction = 1.0 if step % 2 else -1.0
            target = hover + np.array([0.25 * direction, 0.0, 0.0])
            sent_mono = time.monotonic()
            client.send_position_target(target)
            last_send[0] = sent_mono
            state = {"responded": False, "vx0": last_vx[0]}

            def watch(msg: Any, direction: float = direction, sent_mono: float = sent_mono,
                      state: dict[str, Any] = state) -> bool:
                counts[msg.get_type()] += 1
                if msg.get_type() != "LOCAL_POSITION_NED":
                    return False
                last_vx[0] = msg.vx
                if not state["responded"] and (msg.vx - state["vx0"]) * direction > 0.05:
                    state["responded"] = True
                    response_ms.append((msg.recv_mono_s - sent_mono) * 1000.0)
                return False

            pump(1.0, watch)
            for receipt in list(fake.recent_setpoints):
                sp = receipt.setpoint
                fresh = receipt.received_s + fake.t0_mono_s >= sent_mono - 0.001
                if (fresh and sp.pos_ned_m is not None and abs(sp.pos_ned_m[0] - target[0]) < 1e-6
                        and receipt.consumed_s is not None):
                    consumed_ms.append((receipt.consumed_s + fake.t0_mono_s - sent_mono) * 1000.0)
                    break
        window_s = time.monotonic() - t_start

        def summary(values: list[float]) -> dict[str, float]:
            if not values:
                return {"n": 0}
            arr = np.asarray(values)
            return {"n": len(values), "p50": float(np.percentile(arr, 50)),
                    "p95": float(np.percentile(arr, 95)), "max": float(arr.max())}

        return {
            "seconds": window_s,
            "local_position_ned_hz": counts["LOCAL_POSITION_NED"] / window_s,
            "attitude_quaternion_hz": counts["ATTITUDE_QUATERNION"] / window_s,
            "heartbeat_hz": counts["HEARTBEAT"] / window_s,
            "setpoint_to_consumed_ms": summary(consumed_ms),
            "setpoint_to_response_ms": summary(response_ms),
            "fake_loop_hz": fake.iterations / max(fake.now_s(), 1e-9),
        }
    finally:
        client.close()
        fake.close()


if __name__ == "__main__":  # pragma: no cover - manual benchmark
    import json

    print(json.dumps(bench_fake_px4(), indent=2))
