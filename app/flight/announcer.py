"""What the pilot hears: the flight's state changes and safety events as STATUSTEXT on the ground station.

It listens to the flight log (`FlightLog.listen`) and says, in a few words each:
- ready and waiting for the start trigger (and which);
- armed and climbing; racing, gate k of n;
- a safe hover and why; landing and why; landed; the end of the program;
- a hold because the scene looks unlike anything DroNet was trained on, and its end;
- every safety event (a stale link, a rejected frame, the watchdog, a limited setpoint, a signal).

Severity is MAVLink's MAV_SEVERITY, used as QGroundControl uses it: it speaks NOTICE and above aloud and
flags ERROR and above as critical. So the normal story is NOTICE, a fault that the program handles is
WARNING, a fault that cuts the flight short is ERROR or CRITICAL, detail nobody should hear is INFO.

A STATUSTEXT holds 50 characters; a longer line goes as chunks that share an id (MAVLink 2). Messages are
rate-limited (a burst, then a steady rate): the pilot hears the first of a flood and a count of the rest.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from enum import IntEnum
from typing import Any

from firmware_interface.protocol import GroundLink

STATUSTEXT_CHARS = 50
MAX_CHUNKS = 4  # a line longer than 4 × 50 characters is cut


class Severity(IntEnum):
    """MAV_SEVERITY."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


def chunks(text: str) -> list[str]:
    """`text` (ASCII; other characters become "?") as STATUSTEXT chunks of 50 characters. A text that fills
    its last chunk exactly gets an empty one after it, so a receiver knows it has ended."""
    ascii_text = text.encode("ascii", "replace").decode("ascii")[:STATUSTEXT_CHARS * MAX_CHUNKS]
    parts = [ascii_text[k:k + STATUSTEXT_CHARS] for k in range(0, len(ascii_text), STATUSTEXT_CHARS)] or [""]
    if len(parts) > 1 and len(parts[-1]) == STATUSTEXT_CHARS and len(parts) < MAX_CHUNKS:
        parts.append("")
    return parts


# Safety events (the log's `safety` records) as the pilot hears them: severity and words.
SAFETY_WORDS: dict[str, tuple[Severity, str]] = {
    "watchdog": (Severity.CRITICAL, "watchdog: program stalled, HOLD"),
    "internal_fault": (Severity.CRITICAL, "internal fault"),
    "telemetry_stale": (Severity.ERROR, "telemetry stale"),
    "land_timeout": (Severity.ERROR, "still armed after landing"),
    "frame_rejected": (Severity.WARNING, "camera frame rejected"),
    "setpoint_refused": (Severity.WARNING, "setpoint refused"),
    "signal": (Severity.WARNING, "signal"),
    "unsafe_after_refused_start": (Severity.CRITICAL, "unsafe after a refused start"),
    "setpoint_limited": (Severity.INFO, "setpoint limited"),
}
FAULT_ENDINGS = ("watchdog", "internal_fault", "link_lost", "telemetry_stale", "telemetry_invalid",
                 "camera_lost", "perception_lost", "geofence", "log_failed", "command_failed")


class Announcer:
    """A flight log listener that tells the ground station (`GroundLink.send_statustext`)."""

    def __init__(self, link: GroundLink, gates_total: int, prefix: str = "UDS: ", burst: int = 8,
                 per_s: float = 2.0, clock: Callable[[], float] = time.monotonic) -> None:
        self.link = link
        self.gates_total = gates_total
        self.prefix = prefix
        self.burst, self.per_s = burst, per_s
        self._clock = clock
        self._tokens = float(burst)
        self._refill_t = clock()
        self._dropped = 0
        self._next_id = 1
        self._gate: int | None = None
        self._unfamiliar = False  # the last race tick held because the scene looked unfamiliar
        self._lock = threading.Lock()  # the log is written from the event loop and the watchdog thread
        self.said: list[tuple[Severity, str]] = []

    # ------------------------------------------------------------------ the log's records
    def __call__(self, rec: dict[str, Any]) -> None:
        kind = rec.get("kind")
        if kind == "status":
            self.say(Severity.NOTICE, str(rec.get("text", "")))
        elif kind == "mission":
            self._phase(rec)
        elif kind == "tick" and rec.get("phase") == "race":
            gate = rec.get("target_gate")
            if isinstance(gate, int) and gate != self._gate:
                self._gate = gate
                if gate < self.gates_total:
                    self.say(Severity.INFO, f"gate {gate + 1} of {self.gates_total}")
            unfamiliar = rec.get("reason") == "unfamiliar"
            if unfamiliar and not self._unfamiliar:
                nu = rec.get("unfamiliarity")
                self.say(Severity.WARNING, "unfamiliar scene, holding" + (f" (nu {nu:.1f})"
                                                                          if isinstance(nu, float) else ""))
            elif self._unfamiliar and not unfamiliar:
                self.say(Severity.NOTICE, "scene familiar again, flying on")
            self._unfamiliar = unfamiliar
        elif kind == "safety":
            event = str(rec.get("event", ""))
            severity, words = SAFETY_WORDS.get(event, (Severity.WARNING, event.replace("_", " ")))
            detail = rec.get("detail") or rec.get("signal") or rec.get("limits") or ""
            self.say(severity, f"{words}: {detail}" if detail else words)
        elif kind == "end":
            code = rec.get("exit_code")
            self.say(Severity.NOTICE if code == 0 else Severity.ERROR,
                     f"done: {rec.get('phase')}, {rec.get('reason')} (exit {code})")

    def _phase(self, rec: dict[str, Any]) -> None:
        to, reason, detail = rec.get("to"), str(rec.get("reason") or ""), str(rec.get("detail") or "")
        why = reason.replace("_", " ") + (f": {detail}" if detail else "")
        if to == "climb":
            self.say(Severity.NOTICE, "armed, climbing to the first gate")
        elif to == "race":
            self._gate = 0
            self.say(Severity.NOTICE, f"racing, gate 1 of {self.gates_total}")
        elif to == "finish":
            self.say(Severity.NOTICE, "course done, hovering")
        elif to == "hold":
            self.say(Severity.ERROR if reason in FAULT_ENDINGS else Severity.WARNING, f"safe hover: {why}")
        elif to == "landing":
            self.say(Severity.NOTICE if reason in ("finished", "held", "shutdown", "pilot_abort")
                     else Severity.WARNING, f"landing: {why}")
        elif to == "landed":
            self.say(Severity.NOTICE, "landed, disarmed")
        elif to == "aborted":
            self.say(Severity.CRITICAL, f"aborted: {why}")

    # ------------------------------------------------------------------ sending
    def say(self, severity: Severity, text: str) -> None:
        """One line to the ground station, rate-limited; never raises."""
        with self._lock:
            now = self._clock()
            self._tokens = min(float(self.burst), self._tokens + (now - self._refill_t) * self.per_s)
            self._refill_t = now
            if self._tokens < 1.0:
                self._dropped += 1
                return
            self._tokens -= 1.0
            if self._dropped:
                text = f"{text} (+{self._dropped} not sent)"
                self._dropped = 0
            self.said.append((severity, text))
            parts = chunks(self.prefix + text)
            chunk_id = 0
            if len(parts) > 1:
                chunk_id, self._next_id = self._next_id, self._next_id % 65535 + 1
            for seq, part in enumerate(parts):
                try:
                    self.link.send_statustext(int(severity), part, chunk_id, seq)
                except Exception:  # noqa: BLE001 - the pilot's messages never stop the flight
                    pass
