"""Fault injection and bad input on a running fake PX4, seen by a raw pymavlink client; `uds sitl` entry."""

from __future__ import annotations

import io
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.px4.fake_px4 import FakePx4
from sim_bridge.px4.mavlink_io import NO_FAULTS, FaultConfig, PortInUseError, UdpMavClient
from sim_bridge.px4.sitl import bench_fake_px4, run_sitl
from sim_bridge.world.tracks import paper_track
from sim_bridge.world.vehicle import SimVehicle

pytestmark = pytest.mark.e2e
REPO = Path(__file__).resolve().parents[1]
NAN7 = [float("nan")] * 7  # MAVSDK leaves unused command params NaN


def _start(faults: FaultConfig = NO_FAULTS) -> tuple[FakePx4, UdpMavClient]:
    fake = FakePx4(SimVehicle(paper_track(), seed=1), "udpin://127.0.0.1:0", faults).start()
    client = UdpMavClient(("127.0.0.1", fake.bound_port))
    return fake, client


@pytest.fixture
def stop_all() -> Iterator[list[object]]:
    things: list[object] = []
    yield things
    for thing in things:
        thing.close()  # type: ignore[attr-defined]


def _count(client: UdpMavClient, seconds: float) -> Counter[str]:
    counts: Counter[str] = Counter()
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for msg in client.receive(0.05):
            counts[msg.get_type()] += 1
    return counts


def test_nominal_rates(stop_all: list[object]) -> None:
    fake, client = _start()
    stop_all += [client, fake]
    client.heartbeat()
    client.receive(0.5)
    counts = _count(client, 2.0)
    assert 45 <= counts["LOCAL_POSITION_NED"] / 2.0 <= 55
    assert 45 <= counts["ATTITUDE_QUATERNION"] / 2.0 <= 55
    assert 9 <= counts["HEARTBEAT"] / 2.0 <= 11
    assert counts["SYS_STATUS"] >= 3 and counts["HOME_POSITION"] >= 1 and counts["EXTENDED_SYS_STATE"] >= 10


def test_packet_loss_roughly_as_configured(stop_all: list[object]) -> None:
    fake, client = _start(FaultConfig(packet_loss_pct=30.0, seed=5))
    stop_all += [client, fake]
    for _ in range(20):  # the fake learns its peer from the first packet that survives
        client.heartbeat()
    client.receive(0.5)
    counts = _count(client, 3.0)
    rate_hz = counts["LOCAL_POSITION_NED"] / 3.0
    assert 0.55 * 50 <= rate_hz <= 0.85 * 50, rate_hz
    for _ in range(400):
        client.heartbeat()
    time.sleep(0.3)
    stats = fake.link_stats
    ratio_in = stats["dropped_in"] / (stats["dropped_in"] + stats["received"])
    assert 0.2 < ratio_in < 0.4, stats


def test_added_latency_delays_command_acks(stop_all: list[object]) -> None:
    fake, client = _start(FaultConfig(latency_ms=150.0))
    stop_all += [client, fake]
    t0 = time.monotonic()
    ack = client.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, float(mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    rtt_s = time.monotonic() - t0
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED
    assert 0.3 <= rtt_s < 0.6, rtt_s  # 150 ms each way
    version = client.wait_for("AUTOPILOT_VERSION", 1.0)
    assert version is not None and version.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2


def test_command_rejection_gives_denied(stop_all: list[object]) -> None:
    fake, client = _start(FaultConfig(reject_command_ids=(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,)))
    stop_all += [client, fake]
    ack = client.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_DENIED
    assert ack.target_system == 255 and ack.target_component == 190
    ack = client.command(mavlink2.MAV_CMD_DO_SET_MODE, 1.0, 4.0, 3.0)
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED
    fake.set_faults(FaultConfig(reject_commands=True))
    ack = client.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, 148.0, use_int=True)
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_DENIED
    assert not fake.snapshot().armed


def test_commands_without_fault(stop_all: list[object]) -> None:
    fake, client = _start()
    stop_all += [client, fake]
    ack = client.command(mavlink2.MAV_CMD_DO_SET_MODE, 1.0, 6.0, 0.0)  # offboard without a stream
    assert ack.result == mavlink2.MAV_RESULT_DENIED
    text = client.wait_for("STATUSTEXT", 1.0)
    assert text is not None and "offboard" in text.text
    assert client.command(mavlink2.MAV_CMD_DO_SET_MODE, 1.0, 3.0, 0.0).result == mavlink2.MAV_RESULT_DENIED
    assert client.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).result == mavlink2.MAV_RESULT_ACCEPTED
    assert client.command(mavlink2.MAV_CMD_NAV_TAKEOFF, *NAN7).result == mavlink2.MAV_RESULT_ACCEPTED
    assert client.command(mavlink2.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1.0).result == \
        mavlink2.MAV_RESULT_UNSUPPORTED
    assert client.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, 397.0).result == mavlink2.MAV_RESULT_UNSUPPORTED
    assert client.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 32.0, 1e6).result == \
        mavlink2.MAV_RESULT_ACCEPTED
    client.receive(0.3)
    counts = _count(client, 2.0)
    assert 1 <= counts["LOCAL_POSITION_NED"] <= 3  # now 1 Hz
    assert fake.snapshot().mode.name == "TAKEOFF" and fake.snapshot().armed


def test_link_drop_silences_the_link_then_recovers(stop_all: list[object]) -> None:
    fake, client = _start(FaultConfig(link_drop_at_s=1.0, link_drop_s=1.0))
    stop_all += [client, fake]
    client.heartbeat()
    arrivals: list[float] = []
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        arrivals += [m.recv_mono_s - fake.t0_mono_s for m in client.receive(0.05)]
        client.heartbeat()
    inside = [t for t in arrivals if 1.02 < t < 1.98]
    assert inside == []
    assert any(t < 1.0 for t in arrivals) and any(t > 2.0 for t in arrivals)
    gaps = [b - a for a, b in zip(arrivals, arrivals[1:], strict=False)]
    assert max(gaps) >= 0.95


@pytest.mark.parametrize("mode", ["stale", "silent"])
def test_telemetry_freeze(stop_all: list[object], mode: str) -> None:
    fake, client = _start(FaultConfig(freeze_telemetry_at_s=0.5, freeze_telemetry_s=10.0, freeze_mode=mode))
    stop_all += [client, fake]
    client.heartbeat()
    # Arm and take off so the true state moves during the freeze.
    assert client.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).result == mavlink2.MAV_RESULT_ACCEPTED
    assert client.command(mavlink2.MAV_CMD_NAV_TAKEOFF, *NAN7).result == mavlink2.MAV_RESULT_ACCEPTED
    while fake.now_s() < 0.6:
        client.receive(0.05)
    positions = []
    counts: Counter[str] = Counter()
    end = time.monotonic() + 1.5
    while time.monotonic() < end:
        for m in client.receive(0.05):
            counts[m.get_type()] += 1
            if m.get_type() == "LOCAL_POSITION_NED":
                positions.append((m.time_boot_ms, m.z))
    assert counts["HEARTBEAT"] >= 10
    assert fake.snapshot().pos_ned_m[2] < -0.5  # the truth climbed
    if mode == "silent":
        assert counts["LOCAL_POSITION_NED"] == 0 and counts["ATTITUDE_QUATERNION"] == 0
    else:
        assert len(positions) > 50
        assert len({z for _, z in positions}) == 1  # stale values …
        assert positions[-1][0] - positions[0][0] > 1000  # … with fresh timestamps


def test_port_in_use_is_one_clear_error() -> None:
    blocker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    blocker.bind(("127.0.0.1", 0))
    port = blocker.getsockname()[1]
    try:
        fake = FakePx4(SimVehicle(paper_track()), f"udpin://127.0.0.1:{port}")
        with pytest.raises(PortInUseError, match="already in use") as info:
            fake.start()
        assert "\n" not in str(info.value)
        err = io.StringIO()
        assert run_sitl(mavlink_url=f"udpin://127.0.0.1:{port}", out=io.StringIO(), err=err) == 2
        assert err.getvalue().count("\n") == 1 and "already in use" in err.getvalue()
    finally:
        blocker.close()


def test_bad_url_and_bad_track_are_user_errors() -> None:
    with pytest.raises(ValueError, match="IP required"):
        FakePx4(SimVehicle(paper_track()), "udpin://:14540")
    for kwargs in ({"mavlink_url": "udp://:14540"}, {"track": "no-such-track"}, {"noise": "loud"}):
        err = io.StringIO()
        assert run_sitl(out=io.StringIO(), err=err, **kwargs) == 2
        assert err.getvalue().startswith("uds sitl: error: ") and err.getvalue().count("\n") == 1


def test_run_sitl_in_thread_stops_on_event() -> None:
    stop = threading.Event()
    out = io.StringIO()
    ready: list[FakePx4] = []
    code: list[int] = []
    thread = threading.Thread(target=lambda: code.append(run_sitl(
        mavlink_url="udpin://127.0.0.1:0", ready_callback=ready.append, stop_event=stop, out=out)))
    thread.start()
    deadline = time.monotonic() + 10.0
    while not ready and time.monotonic() < deadline:
        time.sleep(0.01)
    assert ready, "run_sitl never became ready"
    client = UdpMavClient(("127.0.0.1", ready[0].bound_port))
    client.heartbeat()
    assert client.wait_for("HEARTBEAT", 2.0) is not None
    client.close()
    stop.set()
    thread.join(10.0)
    assert code == [0]
    assert out.getvalue().startswith("uds sitl: listening on udpin://127.0.0.1:")


def test_run_sitl_subprocess_prints_port_and_exits_on_sigint() -> None:
    code = "from sim_bridge.px4.sitl import run_sitl; raise SystemExit(run_sitl(mavlink_url='udpin://127.0.0.1:0'))"
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        line = proc.stdout.readline()  # type: ignore[union-attr]
        assert line.startswith("uds sitl: listening on udpin://127.0.0.1:"), line
        port = int(line.rsplit(":", 1)[1])
        client = UdpMavClient(("127.0.0.1", port))
        client.heartbeat()
        hb = client.wait_for("HEARTBEAT", 5.0)
        client.close()
        assert hb is not None and hb.autopilot == mavlink2.MAV_AUTOPILOT_PX4
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10.0) == 0
        assert "stopped" in proc.stdout.read()  # type: ignore[union-attr]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_bench_reports_rates_and_latency() -> None:
    result = bench_fake_px4(seconds=1.5)
    assert 45 <= result["local_position_ned_hz"] <= 55
    assert result["setpoint_to_consumed_ms"]["n"] >= 2
    assert result["setpoint_to_consumed_ms"]["max"] < 50.0
    assert result["setpoint_to_response_ms"]["n"] >= 2


def test_on_tick_hook_runs_at_its_period(stop_all: list[object]) -> None:
    fake, client = _start()
    stop_all += [client, fake]
    calls: list[float] = []
    every: list[float] = []
    def each(now_s: float, vehicle: SimVehicle) -> None:
        every.append(now_s)

    fake.on_tick(lambda now_s, vehicle: calls.append(vehicle.t_s), period_s=1 / 30)
    fake.on_tick(each)
    time.sleep(1.0)
    fake.remove_on_tick(each)
    n_every = len(every)
    time.sleep(0.2)
    assert 27 <= len(calls) / 1.2 <= 33, len(calls)
    assert n_every > 300 and len(every) == n_every


def test_disabled_stream_does_not_spin_the_loop(stop_all: list[object]) -> None:
    fake, client = _start()
    stop_all += [client, fake]
    ack = client.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 31.0, -1.0)  # ATTITUDE_QUATERNION off
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED
    it0, t0 = fake.iterations, fake.now_s()
    counts = _count(client, 1.0)
    rate = (fake.iterations - it0) / (fake.now_s() - t0)
    assert counts["ATTITUDE_QUATERNION"] == 0 and counts["LOCAL_POSITION_NED"] >= 45
    assert rate < 1000, rate  # ~400 Hz loop, not a busy spin


def test_simulated_time_mode_runs_without_the_wall_clock(stop_all: list[object]) -> None:
    fake = FakePx4(SimVehicle(paper_track(), seed=1), "udpin://127.0.0.1:0", realtime=False).start()
    stop_all.append(fake)
    time.sleep(0.5)
    t = fake.now_s()
    assert t > 0.1 and fake.snapshot().t_s == pytest.approx(t, abs=0.01)
