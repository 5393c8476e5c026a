"""A watchdog in its own thread: if a watched loop stops kicking it, it asks the autopilot to HOLD.

MAVSDK re-sends the last offboard setpoint at 20 Hz until offboard is stopped, so an app whose event
loop or perception worker stalls keeps the drone flying a stale target. The watchdog does not count on
the event loop: its thread checks every `period_s` and, when an armed channel (e.g. "streamer",
"perception") has not been kicked for `limit_s`, it sets `tripped` and calls `on_trip(channel)` once,
from its own thread (the callback must be thread-safe and must not wait on the event loop).

The thread cannot die: an exception from a check or from the callback is printed as one line on stderr
and the callback is tried again at the next period (until it returns), so a HOLD request that failed
once is repeated.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable


class Watchdog:
    def __init__(self, limit_s: float, on_trip: Callable[[str], None], period_s: float = 0.02,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.limit_s = limit_s
        self.period_s = period_s
        self._on_trip = on_trip
        self._clock = clock
        self._kicks: dict[str, float] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.tripped_by: str | None = None
        self.tripped_at_s: float | None = None
        self._delivered = False  # on_trip has returned for the trip
        self.errors = 0

    @property
    def tripped(self) -> bool:
        return self.tripped_by is not None

    def arm(self, channel: str) -> None:
        """Start watching `channel` (counts as a kick)."""
        self.kick(channel)

    def disarm(self, channel: str | None = None) -> None:
        """Stop watching one channel, or all of them."""
        with self._lock:
            if channel is None:
                self._kicks.clear()
            else:
                self._kicks.pop(channel, None)

    def kick(self, channel: str) -> None:
        with self._lock:
            self._kicks[channel] = self._clock()

    def check(self) -> str | None:
        """One check (the thread calls this; tests may call it directly). Returns the channel that tripped."""
        if self.tripped_by is not None:
            if not self._delivered:  # the callback raised last time: try it again
                self._deliver(self.tripped_by)
            return None
        now = self._clock()
        with self._lock:
            late = [c for c, t in self._kicks.items() if now - t > self.limit_s]
        if not late:
            return None
        self.tripped_by, self.tripped_at_s = late[0], now
        self._deliver(late[0])
        return late[0]

    def _deliver(self, channel: str) -> None:
        self._on_trip(channel)
        self._delivered = True

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                self.check()
            except Exception as exc:  # noqa: BLE001 - the thread that must not die
                self.errors += 1
                if self.errors <= 3:
                    try:
                        print(f"uds: watchdog: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
                              f"{' (further errors are only counted)' if self.errors == 3 else ''}",
                              file=sys.stderr, flush=True)
                    except (OSError, ValueError):
                        pass

    def start(self) -> Watchdog:
        self._thread = threading.Thread(target=self._run, name="uds-watchdog", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
