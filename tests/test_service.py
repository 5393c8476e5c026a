"""The systemd notify protocol: what the flight program tells the service manager, on a real unix datagram
socket that the test binds where systemd would."""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from firmware_interface.sd_notify import NoServiceManager, SystemdNotifier, service_manager, watchdog_interval_s


class NotifySocket:
    """The service manager's end: every datagram with its arrival time (monotonic)."""

    def __init__(self, path: Path | str) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.1)
        self.messages: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            self.messages.append((time.monotonic(), data.decode()))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.sock.close()

    def times(self, message: str) -> list[float]:
        return [t for t, m in self.messages if m == message]


def _wait_for(cond: Any, timeout_s: float = 2.0) -> None:
    end = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < end:
        time.sleep(0.01)


def test_the_watchdog_interval_is_read_for_this_process_only() -> None:
    assert watchdog_interval_s({"WATCHDOG_USEC": "3000000"}, 42) == 3.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "3000000", "WATCHDOG_PID": "42"}, 42) == 3.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "3000000", "WATCHDOG_PID": "41"}, 42) is None  # a parent's
    for bad in ({}, {"WATCHDOG_USEC": "0"}, {"WATCHDOG_USEC": "soon"}):
        assert watchdog_interval_s(bad, 42) is None


def test_outside_systemd_nothing_is_sent() -> None:
    sm = service_manager({})
    assert isinstance(sm, NoServiceManager) and sm.watchdog_interval_s is None


def test_messages_reach_a_path_socket(tmp_path: Path) -> None:
    end = NotifySocket(tmp_path / "notify")
    try:
        sm = service_manager({"NOTIFY_SOCKET": str(tmp_path / "notify"), "WATCHDOG_USEC": "500000"})
        assert isinstance(sm, SystemdNotifier) and sm.watchdog_interval_s == 0.5
        sm.status("waiting for\nthe autopilot " + "x" * 300)
        sm.ready()
        sm.watchdog()
        sm.stopping()
        _wait_for(lambda: len(end.messages) == 4)
        got = [m for _, m in end.messages]
        assert got[1:] == ["READY=1", "WATCHDOG=1", "STOPPING=1"]
        assert got[0].startswith("STATUS=waiting for the autopilot x") and "\n" not in got[0] and len(got[0]) <= 207
    finally:
        end.close()


def test_messages_reach_an_abstract_socket() -> None:
    name = f"uds-test-{time.monotonic_ns()}"
    end = NotifySocket("\0" + name)
    try:
        sm = service_manager({"NOTIFY_SOCKET": "@" + name})
        sm.ready()
        _wait_for(lambda: bool(end.messages))
        assert [m for _, m in end.messages] == ["READY=1"]
    finally:
        end.close()


def test_a_missing_socket_loses_the_message_and_does_not_raise(tmp_path: Path) -> None:
    sm = SystemdNotifier(str(tmp_path / "nobody"))
    sm.ready()
    sm.watchdog()
    assert sm.sent == 0 and sm.lost == 2


class HangAt:
    """Real perception whose `at`-th call hangs for `hang_s` (a stuck inference)."""

    def __init__(self, inner: Any, at: int, hang_s: float) -> None:
        self.inner, self.at, self.hang_s, self.calls = inner, at, hang_s, 0

    def step(self, image: Any) -> Any:
        self.calls += 1
        if self.calls == self.at:
            time.sleep(self.hang_s)
        return self.inner.step(image)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


@pytest.mark.e2e
def test_ready_after_connect_then_pings_that_stop_when_the_program_stalls(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from app.flight.assemble import make_selector
    from app.flight.flight_log import read_log
    from models.runtime.perception import load_perception
    from sim_bridge.bench.link_audit import SEED, TWO_GATES, audit_config
    from sim_bridge.flights.mavlink_race import fly_mavlink

    end = NotifySocket(tmp_path / "notify")
    monkeypatch.setenv("NOTIFY_SOCKET", str(tmp_path / "notify"))
    monkeypatch.setenv("WATCHDOG_USEC", "300000")
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    try:
        cfg = audit_config()
        log = tmp_path / "flight.jsonl"
        # the 60th tick, 4 s into the race at 15 Hz, hangs for longer than the program's watchdog allows
        result = fly_mavlink(TWO_GATES, cfg, HangAt(load_perception("onnx"), at=60, hang_s=3.0),
                             make_selector(cfg.planner.name), SEED, "none", log_path=log)
    finally:
        end.close()
    records = read_log(log)
    health = next(r["t_s"] for r in records if r["kind"] == "command" and r["command"] == "health")
    trip = next(r["t_s"] for r in records if r["kind"] == "safety" and r["event"] == "watchdog")
    ready = end.times("READY=1")
    pings = end.times("WATCHDOG=1")
    assert len(ready) == 1 and ready[0] >= health  # READY once connected and healthy, not before
    statuses = [m for _, m in end.messages if m.startswith("STATUS=")]
    assert any("waiting for the autopilot" in s for s in statuses)
    assert any("waiting for the start" in s for s in statuses)
    assert any("racing: gate" in s for s in statuses)
    assert len([t for t in pings if t < trip]) >= 10  # every 0.1 s while healthy, waiting included
    assert not [t for t in pings if t > trip + 0.15], "watchdog pings went on after the program stalled"
    assert end.times("STOPPING=1") and result.exit_code == 3
