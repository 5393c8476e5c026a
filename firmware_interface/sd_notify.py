"""systemd's service-manager notifications (`Type=notify`): READY, STATUS, WATCHDOG and STOPPING.

The protocol is one datagram per message on the unix socket systemd names in `$NOTIFY_SOCKET` (a path, or
an abstract name starting with "@"), each "KEY=value" lines. The watchdog interval comes in
`$WATCHDOG_USEC` (for the process `$WATCHDOG_PID`, when set); systemd restarts the service when no
WATCHDOG=1 arrives within it. Outside systemd (no `$NOTIFY_SOCKET`) `service_manager()` gives a notifier
that sends nothing.

A send never raises: a notification that cannot be delivered is lost (systemd then acts as if the
program were silent, which for the watchdog is the safe reading).
"""

from __future__ import annotations

import asyncio
import os
import socket
from collections.abc import Callable, Mapping
from typing import Protocol

STATUS_MAX_CHARS = 200  # systemctl status shows one line; keep it short


class ServiceManager(Protocol):
    """What the flight program tells the service manager."""

    @property
    def watchdog_interval_s(self) -> float | None:
        """How often systemd expects WATCHDOG=1, or None when it does not watch."""

    def ready(self) -> None:
        """Started: connected, healthy and loaded."""

    def status(self, text: str) -> None:
        """One line for `systemctl status`: what the program is doing or waiting for."""

    def watchdog(self) -> None:
        """The program is healthy (send only then)."""

    def stopping(self) -> None:
        """Shutting down."""


class NoServiceManager:
    """Not started by systemd: every notification is dropped."""

    watchdog_interval_s: float | None = None

    def ready(self) -> None:
        pass

    def status(self, text: str) -> None:
        pass

    def watchdog(self) -> None:
        pass

    def stopping(self) -> None:
        pass


class SystemdNotifier:
    """Notifications on the `$NOTIFY_SOCKET` datagram socket."""

    def __init__(self, address: str, watchdog_interval_s: float | None = None) -> None:
        # "@name" is Linux's abstract namespace: a leading NUL byte on the wire.
        self.address = "\0" + address[1:] if address.startswith("@") else address
        self.watchdog_interval_s = watchdog_interval_s
        self.sent = 0
        self.lost = 0
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.setblocking(False)  # never wait on the service manager from the event loop

    def _send(self, message: str) -> None:
        try:
            self._sock.sendto(message.encode("utf-8", "replace"), self.address)
            self.sent += 1
        except OSError:
            self.lost += 1

    def ready(self) -> None:
        self._send("READY=1")

    def status(self, text: str) -> None:
        line = " ".join(text.split())[:STATUS_MAX_CHARS]
        self._send(f"STATUS={line}")

    def watchdog(self) -> None:
        self._send("WATCHDOG=1")

    def stopping(self) -> None:
        self._send("STOPPING=1")

    def close(self) -> None:
        self._sock.close()


def watchdog_interval_s(env: Mapping[str, str], pid: int) -> float | None:
    """`$WATCHDOG_USEC` in seconds, when it is meant for this process; None otherwise."""
    usec, for_pid = env.get("WATCHDOG_USEC", ""), env.get("WATCHDOG_PID", "")
    if for_pid and for_pid != str(pid):
        return None
    try:
        value = int(usec)
    except ValueError:
        return None
    return value / 1e6 if value > 0 else None


def service_manager(env: Mapping[str, str] | None = None) -> ServiceManager:
    """The notifier for this process: systemd's when `$NOTIFY_SOCKET` is set, else one that sends nothing."""
    env = os.environ if env is None else env
    address = env.get("NOTIFY_SOCKET", "")
    if not address:
        return NoServiceManager()
    return SystemdNotifier(address, watchdog_interval_s(env, os.getpid()))


async def keep_alive(service: ServiceManager, healthy: Callable[[], bool]) -> None:
    """WATCHDOG=1 three times per watchdog interval while `healthy()`; returns at once when systemd does not
    watch. A program whose event loop stalls sends nothing, and neither does one that reports itself
    unhealthy: systemd then restarts it."""
    interval = service.watchdog_interval_s
    if interval is None:
        return
    while True:
        if healthy():
            service.watchdog()
        await asyncio.sleep(interval / 3.0)
