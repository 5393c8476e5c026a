"""The flight log: JSON Lines, one record per line, line-buffered (a SIGKILL loses at most the last line).

Record kinds (`"kind"`), every record with `t_s` (the flight's clock: monotonic seconds in flight,
simulator seconds in the lock-step race):

- `start`:   the configuration the flight runs with, and the gates it flies to (`gates`: the course's
             positions, NED m, and yaws);
- `mission`: a phase change: `from`, `to`, `reason`, `detail`;
- `status`:  what the program is doing or waiting for, in words (`text`), before the flight;
- `command`: a command sent to the autopilot (`hold`, `land`, `stop`, `arm`, `offboard`) and its result;
- `tick`:    one perception + planning tick: `phase`, `frame_seq`, `frame_age_s`, `pose` [r m, θ, ψ, φ rad],
             `gate_prob`, `var` [σ²_r m², σ²_θ, σ²_ψ, σ²_φ rad²] (null while warming up), `novelty` (ν, how
             unlike clean training frames the frame looks; ≤ 1 on 99 % of them), `unfamiliarity` (ν_all, the
             same against every training frame, disturbed ones included: the hold's), `contrast` (the frame's
             block contrast in grey levels; under 1 the frame is blank and counts as showing no gate),
             `features` (17),
             `strategy` (what flies), `chosen` (the selector's pick), `probs`, `reason` (track, coast,
             commit, search, fault, done), `target_gate`, `gate_pos_ned_m`, `setpoint` {pos, vel, acc, yaw},
             `limited` (the setpoint limits that acted), `latency_ms` {perception, pipeline, tick};
- `state`:   telemetry at 10 Hz: position, velocity, attitude quaternion, mode, armed, battery;
- `safety`:  a safety event: the watchdog, a limit that clipped a setpoint, a refused command;
- `end`:     the ending: `phase`, `reason`, `detail`, `exit_code`.

Non-finite numbers are written as null (JSON has no NaN).

A log that cannot be written (a full disk, a file-size limit, a vanished folder) never stops the flight
program: the first failure prints one line on stderr, `failed` turns true (the mission then holds and
lands), and from then on the records that tell the flight's story (`start`, `mission`, `command`,
`safety`, `end`) go to stderr as JSON lines; the per-tick and telemetry records are only counted
(`dropped`).
"""

from __future__ import annotations

import json
import math
import sys
import threading
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np


def _clean(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, np.ndarray):
        return [_clean(float(v)) if np.issubdtype(value.dtype, np.floating) else _clean(v) for v in value.tolist()] \
            if value.ndim == 1 else [_clean(v) for v in value]
    if isinstance(value, np.generic):
        return _clean(value.item())
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if hasattr(value, "value") and isinstance(value.value, str):  # enums
        return value.value
    return value


def json_ready(value: Any) -> Any:
    """`value` as the log writes it: NaN as null, arrays as lists, enums by value."""
    return _clean(value)


def _line(rec: dict[str, Any]) -> str:
    return json.dumps(rec, separators=(",", ":")) + "\n"


class FlightLog:
    """Writes records to `path` (created with its folder), or only keeps them in memory when path is None."""

    def __init__(self, path: str | Path | None = None, keep: bool = False, discard: bool = False) -> None:
        self.path = Path(path) if path is not None else None
        self.records: list[dict[str, Any]] = []
        self._keep = (keep or path is None) and not discard
        self._discard = discard and path is None  # keeps nothing, writes nothing (a simulator's branch)
        self._lock = threading.Lock()
        self._file: IO[str] | None = None
        self.failure: str | None = None  # why the log stopped being written, None while it is
        self.dropped = 0
        self._stderr: IO[str] = sys.stderr
        self._listeners: list[Callable[[dict[str, Any]], None]] = []
        self.listener_errors = 0
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "a", buffering=1, encoding="utf-8")  # noqa: SIM115 - closed in close()

    @property
    def failed(self) -> bool:
        return self.failure is not None

    def listen(self, listener: Callable[[dict[str, Any]], None]) -> None:
        """Call `listener(record)` after each record is written (from the writer's thread; it must be quick
        and thread-safe). A listener that raises is counted in `listener_errors`, never felt by the writer."""
        self._listeners.append(listener)

    def write(self, kind: str, t_s: float, **fields: Any) -> None:
        """Append one record; never raises for a write that fails (see the module's docstring)."""
        if self._discard:
            return
        rec = {"kind": kind, "t_s": _clean(float(t_s)), **{k: _clean(v) for k, v in fields.items()}}
        try:
            self._write(kind, rec)
        finally:
            for listener in self._listeners:
                try:
                    listener(rec)
                except Exception:  # noqa: BLE001 - telling the pilot must never stop the flight's own record
                    self.listener_errors += 1

    def _write(self, kind: str, rec: dict[str, Any]) -> None:
        with self._lock:
            if self._keep:
                self.records.append(rec)
            if self._file is not None and self.failure is None:
                try:
                    self._file.write(_line(rec))
                    return
                except (OSError, ValueError) as exc:  # ENOSPC, EFBIG (a file-size limit), a closed file
                    self._fail(exc)
            if self.failure is not None:
                if kind in _STDERR_KINDS:
                    self._to_stderr(_line(rec))
                else:
                    self.dropped += 1

    def _fail(self, exc: BaseException) -> None:
        why = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
        self.failure = f"{self.path}: {why}"
        self._to_stderr(f"uds: flight log cannot be written ({self.failure}); "
                        "flight events go to stderr from here\n")
        file, self._file = self._file, None
        if file is not None:
            try:
                file.close()
            except (OSError, ValueError):
                pass

    def _to_stderr(self, text: str) -> None:
        try:
            self._stderr.write(text)
            self._stderr.flush()
        except (OSError, ValueError):
            pass  # nowhere left to write: the flight goes on regardless

    def close(self) -> None:
        with self._lock:
            file, self._file = self._file, None
            if file is not None:
                try:
                    file.flush()
                    file.close()
                except (OSError, ValueError) as exc:
                    if self.failure is None:
                        self._fail(exc)

    def __enter__(self) -> FlightLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_STDERR_KINDS = frozenset({"start", "mission", "command", "safety", "end"})


def read_log(path: str | Path) -> list[dict[str, Any]]:
    """Every record of a flight log; a torn last line (the process was killed mid-write) is skipped."""
    out = []
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def planner_share(records: list[dict[str, Any]]) -> dict[str, float]:
    """The fraction of racing ticks each strategy flew."""
    counts = Counter(r["strategy"] for r in records if r["kind"] == "tick" and r.get("phase") == "race")
    total = sum(counts.values()) or 1
    return {k: round(v / total, 4) for k, v in sorted(counts.items())}


def summary(records: list[dict[str, Any]]) -> dict[str, Any]:
    """What the log says about the flight: ending, ticks, strategy shares, safety events."""
    end = next((r for r in reversed(records) if r["kind"] == "end"), None)
    ticks = [r for r in records if r["kind"] == "tick"]
    return {
        "ended": None if end is None else end.get("reason"),
        "phase": None if end is None else end.get("phase"),
        "exit_code": None if end is None else end.get("exit_code"),
        "ticks": len(ticks),
        "planner_share": planner_share(records),
        "safety_events": sum(1 for r in records if r["kind"] == "safety"),
    }
