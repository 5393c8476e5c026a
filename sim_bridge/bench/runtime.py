"""`uds bench runtime`: the flight program's timing and footprint, flying a real race in real time.

The fake PX4 runs in its own process (`uds sitl`, as PX4 runs on its own processor), so every figure is
the flight program's alone: this process holds MAVSDK, the camera reader (MJPEG over HTTP decoded by
OpenCV), the perception tick and the streamer.

- frame → setpoint: from the camera reader receiving a frame to the first setpoint sent from the plan
  that frame produced (median, p99);
- setpoint period while racing (perception running): p50, p99, max of the gaps between sends;
- perception + planning per tick: the log's latencies;
- CPU %: this process's user + system time over the flight's wall time (100 % = one core);
- RSS: peak resident memory of this process;
- start → ready: from this process's start to connected, healthy, models loaded (ready to arm).
"""

from __future__ import annotations

import asyncio
import os
import resource
import socket
import subprocess
import sys
import time
from dataclasses import dataclass

import numpy as np

from app.core.results import Percentiles, Result
from app.flight.assemble import load_models
from app.flight.config import parse_config
from app.flight.flight_core import FlightCore
from app.flight.flight_log import FlightLog
from app.flight.fly import fly_once
from app.flight.program import FlightResult
from sim_bridge.world.tracks import load_track


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _process_age_s() -> float:
    """Seconds since this process started (Linux /proc)."""
    with open("/proc/self/stat") as fh:
        start_ticks = float(fh.read().rsplit(")", 1)[1].split()[19])
    with open("/proc/uptime") as fh:
        uptime = float(fh.read().split()[0])
    return uptime - start_ticks / os.sysconf("SC_CLK_TCK")


def _peak_rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) / 1024.0
    return float("nan")


@dataclass(frozen=True)
class RuntimeBench(Result):
    """One MAVLink flight's timings, flown by `uds fly`'s code against `uds sitl` in another process."""

    track: str
    noise: str
    planner: str
    seed: int
    flight: FlightResult
    frame_to_setpoint_ms: Percentiles
    setpoint_period_ms: Percentiles  # while racing
    perception_ms: Percentiles
    pipeline_ms: Percentiles
    cpu_pct: float  # of one core
    rss_peak_mb: float
    start_to_ready_s: float | None


def run_bench_runtime(track: str = "paper", noise: str = "paper", planner: str = "uds",
                      seed: int = 1_000_000) -> RuntimeBench:
    process_t0 = time.monotonic() - _process_age_s()
    udp, cam = _free_port(socket.SOCK_DGRAM), _free_port(socket.SOCK_STREAM)
    sitl = subprocess.Popen([sys.executable, "-m", "app", "sitl", "--mavlink", f"udpout://127.0.0.1:{udp}",
                             "--camera-port", str(cam), "--track", track, "--noise", noise, "--seed", str(seed)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        assert sitl.stdout is not None
        for line in sitl.stdout:
            if "camera on" in line:
                break
        cfg = parse_config({"link": {"url": f"udpin://127.0.0.1:{udp}"},
                            "camera": {"source": f"http://127.0.0.1:{cam}/stream.mjpg"},
                            "planner": {"name": planner}, "mission": {"start": "immediately", "time_limit_s": 90.0}})
        perception, selector = load_models(cfg)
        log = FlightLog(None)
        sent: list[float] = []
        cores: list[FlightCore] = []
        ru0, w0 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
        result = asyncio.run(fly_once(cfg, load_track(track), perception, selector, log,
                                      on_setpoint=sent.append, on_core=cores.append))
        ru1, w1 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
    finally:
        sitl.terminate()
        sitl.wait(timeout=10)
    recs = log.records
    ready = next((r["t_s"] for r in recs if r["kind"] == "command" and r["command"] == "health"), None)
    race0 = next((r["t_s"] for r in recs if r["kind"] == "mission" and r["to"] == "race"), None)
    race1 = next((r["t_s"] for r in recs if r["kind"] == "mission" and r["from"] == "race"), None)
    gaps: list[float] = []
    if race0 is not None and race1 is not None:
        s = np.asarray([t for t in sent if race0 <= t <= race1])
        gaps = list(1e3 * np.diff(s))
    ticks = [r for r in recs if r["kind"] == "tick"]
    f2s = [1e3 * v for v in cores[0].frame_to_setpoint_s] if cores else []
    return RuntimeBench(
        track=track, noise=noise, planner=planner, seed=seed, flight=result,
        frame_to_setpoint_ms=Percentiles.of(f2s),
        setpoint_period_ms=Percentiles.of(gaps),
        perception_ms=Percentiles.of([r["latency_ms"]["perception"] for r in ticks
                                      if r["latency_ms"]["perception"] is not None]),
        pipeline_ms=Percentiles.of([r["latency_ms"]["pipeline"] for r in ticks]),
        cpu_pct=round(100.0 * ((ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)) / (w1 - w0), 1),
        rss_peak_mb=round(_peak_rss_mb(), 1),
        start_to_ready_s=None if ready is None else round(ready - process_t0, 2),
    )


def print_bench(r: RuntimeBench) -> None:
    f, p, pe, pi = r.frame_to_setpoint_ms, r.setpoint_period_ms, r.perception_ms, r.pipeline_ms
    reason = None if r.flight.reason is None else r.flight.reason.value
    print(f"flight: {r.flight.phase.value}, {reason} (track {r.track}, noise {r.noise}, "
          f"planner {r.planner})")
    print(f"frame -> setpoint: median {f.median} ms, p99 {f.p99} ms (n={f.n})")
    print(f"setpoint period while racing: median {p.median} ms, p99 {p.p99} ms, max {p.max} ms")
    print(f"perception per tick: median {pe.median} ms, p99 {pe.p99} ms; "
          f"pipeline per tick: median {pi.median} ms, p99 {pi.p99} ms")
    print(f"CPU {r.cpu_pct} % of one core, peak RSS {r.rss_peak_mb} MB, start -> ready {r.start_to_ready_s} s")
