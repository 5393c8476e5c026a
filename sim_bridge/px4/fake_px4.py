"""The fake PX4: a MAVLink 2 endpoint over UDP in front of a `SimVehicle`.

Any MAVLink client (MAVSDK, MAVProxy, QGroundControl, pymavlink) sees a PX4
v1.14 quadrotor: system 1, component 1, HEARTBEAT at 10 Hz with PX4 custom
modes, COMMAND_ACK for the commands MAVSDK sends, the PARAM protocol over the
vehicle's parameters, offboard setpoints via SET_POSITION_TARGET_LOCAL_NED,
and telemetry streams. The commander rules (offboard needs a > 2 Hz stream
alive > 1 s, offboard-loss failsafe, land and auto-disarm) live in the vehicle;
this module only translates.

One thread runs the loop at ~400 Hz: read the socket (select with a short
timeout), advance the vehicle to the wall clock, send what is due, run the
on_tick hooks (e.g. the camera renderer at 30 Hz). The vehicle is touched only
from that thread, under `lock`; other threads read `snapshot()`.

    with FakePx4(SimVehicle(paper_track()), "udpin://127.0.0.1:0") as fake:
        print(fake.client_url)   # udpout://127.0.0.1:PORT, for MAVSDK

`realtime=False` runs simulated time as fast as the loop goes (1/loop_hz per
iteration, no sleeping): only for clients that do not time out on the wall clock.
Faults (mavlink_io.FaultConfig) act on the link and on commands/telemetry; the
offboard-loss failsafe is the vehicle's own behaviour, not a fault.

Everything that arrives is untrusted. Commands and parameters follow PX4's rules
(`sim_bridge.px4.commands`): a bad command is denied or unsupported, a refused
PARAM_SET echoes the old value. Invalid setpoints (±inf, beyond
codec.SETPOINT_LIMITS) are ignored. Should a message still raise while it is handled, the loop drops that
message, warns once per message type (STATUSTEXT and one stderr line) and goes on.
"""

from __future__ import annotations

import collections
import math
import sys
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from app.core.frames import FloatArray
from app.core.modes import FlightMode, LandedState
from sim_bridge.px4 import codec as codec
from sim_bridge.px4.commands import ParamTable, dispatch
from sim_bridge.px4.mavlink_io import (
    NO_FAULTS,
    Address,
    FaultConfig,
    FaultyUdpLink,
    MavlinkUrl,
    parse_mavlink_url,
)
from sim_bridge.px4.streams import (
    DEFAULT_RATES,
    STATE_IDS,
    STREAM_IDS,
    TelemetryRates,
    live_sample,
    vehicle_message,
)
from sim_bridge.world.controller import Setpoint
from sim_bridge.world.referee import Outcome
from sim_bridge.world.vehicle import SimVehicle

_JOIN_TIMEOUT_S = 5.0

_EVENT_SEVERITY = {
    "failsafe": mavlink2.MAV_SEVERITY_WARNING,
    "gate_collision": mavlink2.MAV_SEVERITY_CRITICAL,
    "missed_gate": mavlink2.MAV_SEVERITY_CRITICAL,
    "ground": mavlink2.MAV_SEVERITY_CRITICAL,
    "geofence": mavlink2.MAV_SEVERITY_CRITICAL,
    "timeout": mavlink2.MAV_SEVERITY_WARNING,
}


@dataclass(frozen=True)
class VehicleSnapshot:
    """A consistent copy of the vehicle, safe to read from any thread."""

    t_s: float
    pos_ned_m: FloatArray
    vel_ned_m_s: FloatArray
    quat_wxyz: FloatArray
    omega_body_rad_s: FloatArray
    armed: bool
    mode: FlightMode
    landed_state: LandedState
    gates_passed: int
    gates_total: int
    outcome: Outcome | None


@dataclass(frozen=True)
class SetpointReceipt:
    """One offboard setpoint: when the fake took it off the link and when the controller first flew it.

    Times are the fake's clock (`now_s`, = monotonic − t0 in real time). `consumed_s`
    is the end of the first physics step that ran with it (None until then).
    """

    setpoint: Setpoint
    received_s: float
    consumed_s: float | None = None


@dataclass(frozen=True)
class HeardText:
    """A STATUSTEXT a client sent (the companion computer's messages to the pilot), as the fake received it."""

    t_s: float
    severity: int
    text: str
    chunk_id: int
    chunk_seq: int
    src_component: int


GCS_SYSTEM_ID, GCS_COMPONENT_ID = 255, 190  # QGroundControl's ids, for the commands the fake relays from it
RC_CHANNELS_USED = 8
RC_UNUSED = 65535


@dataclass
class _TickHook:
    callback: Callable[[float, SimVehicle], None]
    period_s: float | None
    next_s: float = 0.0


class FakePx4:
    """MAVLink endpoint for a SimVehicle. `start()` runs it in a thread; `run_forever()` in the caller's."""

    def __init__(
        self,
        vehicle: SimVehicle,
        url: str,
        faults: FaultConfig = NO_FAULTS,
        realtime: bool = True,
        loop_hz: float = 400.0,
        rates: TelemetryRates = DEFAULT_RATES,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not (math.isfinite(loop_hz) and loop_hz > 0):
            raise ValueError(f"loop_hz must be a finite number > 0, got {loop_hz}")
        self.vehicle = vehicle
        self.url: MavlinkUrl = parse_mavlink_url(url)
        self.faults = faults
        vehicle.auto_disarm = not faults.no_auto_disarm
        self._took_over = False
        self.realtime = realtime
        self.loop_period_s = 1.0 / loop_hz
        self.lock = threading.RLock()
        self.error: BaseException | None = None
        self.iterations = 0
        self.counters: collections.Counter[str] = collections.Counter()
        self.recent_setpoints: collections.deque[SetpointReceipt] = collections.deque(maxlen=256)
        self._clock = clock
        self._link: FaultyUdpLink | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._hooks: list[_TickHook] = []
        self._tx = mavlink2.MAVLink(None, srcSystem=codec.SYSTEM_ID, srcComponent=codec.COMPONENT_ID)
        self._gcs_tx = mavlink2.MAVLink(None, srcSystem=GCS_SYSTEM_ID, srcComponent=GCS_COMPONENT_ID)
        # The RC receiver: sticks centred, switches (channels 5-8) low; set_rc moves them.
        self.rc_us = [1500, 1500, 1000, 1500] + [1000] * (RC_CHANNELS_USED - 4)
        self.heard_texts: list[HeardText] = []
        self.gcs_acks: list[tuple[float, int, int]] = []  # (t, command, result) the companion acknowledged
        self._rx = mavlink2.MAVLink(None)
        self._rx.robust_parsing = True
        self._period_s = {mid: (1.0 / getattr(rates, name) if getattr(rates, name) > 0 else math.inf)
                          for name, mid in STREAM_IDS.items()}
        self._default_period_s = dict(self._period_s)
        # Disabled streams are due never, so they cannot shorten the loop's sleep.
        self._next_s = {mid: (0.0 if math.isfinite(p) else math.inf) for mid, p in self._period_s.items()}
        self._t0_mono_s = 0.0
        self._now_s = vehicle.t_s
        self._events_forwarded = len(vehicle.events)
        self._frozen: codec.StateSample | None = None
        self._pending: list[tuple[SetpointReceipt, float]] = []  # with the vehicle time at receipt
        self._warned: set[str] = set()
        self.params = ParamTable(vehicle)
        self._snapshot = self._take_snapshot()

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> FakePx4:
        """Bind the socket (PortInUseError / ValueError here). Idempotent."""
        if self._link is None:
            self._link = FaultyUdpLink(self.url, self.faults)
            # The fake's clock continues the vehicle's: now_s = monotonic − t0.
            self._t0_mono_s = self._clock() - self.vehicle.t_s
        return self

    def start(self) -> FakePx4:
        """Bind and run the loop in a daemon thread; returns self."""
        self.open()
        if self._thread is None:
            self._thread = threading.Thread(target=self._thread_main, name="fake-px4", daemon=True)
            self._thread.start()
        return self

    def run_forever(self, stop_event: threading.Event | None = None) -> None:
        """Run the loop in this thread until stop_event (or close()) is set."""
        link = self.open()._link
        assert link is not None
        while not self._stop.is_set() and not (stop_event is not None and stop_event.is_set()):
            now_s = self._advance_clock()
            with self.lock:
                self._step(now_s)
            if self.realtime:
                wake_s = min(now_s + self.loop_period_s, min(self._next_s.values()))
                link.wait(wake_s - self.now_s(), self.now_s())

    def close(self) -> None:
        """Stop the loop, join its thread, close the socket; re-raises a loop failure."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(_JOIN_TIMEOUT_S)
            if self._thread.is_alive():  # pragma: no cover - a hook that never returns
                raise RuntimeError("fake PX4 loop did not stop within 5 s")
            self._thread = None
        if self._link is not None:
            self._link.close()
            self._link = None
        if self.error is not None:
            raise RuntimeError(f"fake PX4 loop failed: {self.error!r}") from self.error

    def __enter__(self) -> FakePx4:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _thread_main(self) -> None:
        try:
            self.run_forever()
        except BaseException as exc:  # noqa: BLE001 - reported by close(), printed now for the operator
            self.error = exc
            traceback.print_exc(file=sys.stderr)

    # ------------------------------------------------------------------ public read-outs
    @property
    def bound_port(self) -> int:
        if self._link is None:
            raise RuntimeError("fake PX4 is not open yet: call open() or start()")
        return self._link.bound_port

    @property
    def bound_url(self) -> str:
        """The URL actually in use (the real port when the request was port 0)."""
        if self.url.mode == "udpin":
            return f"udpin://{self.url.host}:{self.bound_port}"
        return str(self.url)

    @property
    def client_url(self) -> str:
        """What a MAVSDK client passes to add_any_connection to reach this fake."""
        if self.url.mode == "udpin":
            host = "127.0.0.1" if self.url.host in ("0.0.0.0", "") else self.url.host
            return f"udpout://{host}:{self.bound_port}"
        return f"udpin://{self.url.host}:{self.url.port}"

    @property
    def link_stats(self) -> dict[str, int]:
        if self._link is None:
            return {}
        return {f.name: getattr(self._link.stats, f.name) for f in fields(self._link.stats)}

    @property
    def t0_mono_s(self) -> float:
        """time.monotonic() at the fake's t = 0: a monotonic time m is fake time m − t0_mono_s (real time)."""
        return self._t0_mono_s

    def set_faults(self, faults: FaultConfig) -> None:
        """Change the injected faults while running (their times stay on the fake's clock)."""
        with self.lock:
            self.faults = faults
            self.vehicle.auto_disarm = not faults.no_auto_disarm
            if self._link is not None:
                self._link.faults = faults

    def now_s(self) -> float:
        """The fake's clock: seconds since the vehicle's t = 0, on the monotonic clock in real time."""
        return self._clock() - self._t0_mono_s if self.realtime else self._now_s

    def snapshot(self) -> VehicleSnapshot:
        return self._snapshot

    def on_tick(self, callback: Callable[[float, SimVehicle], None], period_s: float | None = None) -> None:
        """Call callback(now_s, vehicle) in the loop thread, under `lock`: each iteration or each period_s."""
        with self.lock:
            self._hooks.append(_TickHook(callback, period_s, self._now_s))

    def remove_on_tick(self, callback: Callable[[float, SimVehicle], None]) -> None:
        with self.lock:
            self._hooks = [h for h in self._hooks if h.callback is not callback]

    # ------------------------------------------------------------------ the loop
    def _advance_clock(self) -> float:
        if self.realtime:
            self._now_s = max(self._now_s, self._clock() - self._t0_mono_s)
        else:
            self._now_s += self.loop_period_s  # simulated time: as fast as the loop runs
        return self._now_s

    def _step(self, now_s: float) -> None:
        link = self._link
        assert link is not None
        self.iterations += 1
        for data, addr in link.receive(now_s):
            try:
                msgs = self._rx.parse_buffer(data) or []
            except Exception as exc:  # noqa: BLE001 - a hostile datagram must not end the loop
                self._malformed("datagram", exc, now_s)
                msgs = []
            if self._rx.buf_len() > 0:
                # Over UDP every datagram holds whole frames: a partial one is garbage, and kept it would
                # swallow the start of the next datagram.
                self.counters["partial_frames_dropped"] += 1
                self._reset_parser()
            for msg in msgs:
                try:
                    self._handle(msg, addr, now_s)
                except Exception as exc:  # noqa: BLE001 - last line of defence: drop this message only
                    self._malformed(msg.get_type(), exc, now_s)
        takeover = self.faults.takeover_at_s
        if takeover is not None and now_s >= takeover and not self._took_over:
            self._took_over = True
            self.vehicle.pilot_takeover()
        self.vehicle.advance_to(now_s)
        self._mark_consumed()
        self._forward_events(now_s)
        self._send_streams(now_s)
        for hook in self._hooks:
            if hook.period_s is None or now_s >= hook.next_s:
                if hook.period_s is not None:  # steady cadence; after a stall, skip rather than burst
                    nxt = hook.next_s + hook.period_s
                    hook.next_s = nxt if nxt > now_s else now_s + hook.period_s
                hook.callback(now_s, self.vehicle)
        link.flush(now_s)
        self._snapshot = self._take_snapshot()

    def _take_snapshot(self) -> VehicleSnapshot:
        v, s = self.vehicle, self.vehicle.state
        return VehicleSnapshot(v.t_s, s.pos_ned_m.copy(), s.vel_ned_m_s.copy(), s.quat_wxyz.copy(),
                               s.omega_body_rad_s.copy(), v.armed, v.mode, v.landed_state, v.gates_passed,
                               v.gates_total, v.outcome)

    def _mark_consumed(self) -> None:
        if not self._pending:
            return
        keep = []
        offboard = self.vehicle.mode is FlightMode.OFFBOARD
        for receipt, vehicle_t_s in self._pending:
            if offboard and self.vehicle.t_s > vehicle_t_s + 1e-9:  # a physics step has run with it
                flown = SetpointReceipt(receipt.setpoint, receipt.received_s, self.now_s())
                self.recent_setpoints.append(flown)
            elif offboard:
                keep.append((receipt, vehicle_t_s))
            else:
                self.recent_setpoints.append(receipt)  # streamed outside OFFBOARD: received, not flown
        self._pending = keep

    def _send(self, msg: Any, now_s: float, addr: Address | None = None) -> None:
        buf = msg.pack(self._tx)
        self._tx.seq = (self._tx.seq + 1) % 256
        assert self._link is not None
        self._link.send(buf, now_s, addr)

    def _statustext(self, severity: int, text: str, now_s: float) -> None:
        self._send(codec.statustext(self._tx, severity, text), now_s)

    def _forward_events(self, now_s: float) -> None:
        events = self.vehicle.events
        for ev in events[self._events_forwarded:]:
            text = f"{ev.kind}: {ev.detail}" if ev.detail else ev.kind
            self._statustext(_EVENT_SEVERITY.get(ev.kind, mavlink2.MAV_SEVERITY_INFO), text, now_s)
        self._events_forwarded = len(events)

    # ------------------------------------------------------------------ telemetry
    def _sample(self, now_s: float) -> codec.StateSample | None:
        """The state to report, honouring a telemetry-freeze fault (None = send nothing)."""
        if self.faults.telemetry_frozen(now_s):
            if self.faults.freeze_mode == "silent":
                return None
            if self._frozen is None:
                self._frozen = live_sample(self.vehicle)
            return self._frozen
        self._frozen = None
        return live_sample(self.vehicle)

    def _build(self, msg_id: int, now_s: float) -> Any | None:
        if msg_id == mavlink2.MAVLINK_MSG_ID_RC_CHANNELS:
            ch = self.rc_us + [RC_UNUSED] * (18 - len(self.rc_us))
            return self._tx.rc_channels_encode(int(now_s * 1e3) & 0xFFFFFFFF, len(self.rc_us), *ch, 255)
        sample = self._sample(now_s) if msg_id in STATE_IDS else None
        if msg_id in STATE_IDS and sample is None:
            return None
        echo = self.recent_setpoints[-1].setpoint if self.recent_setpoints else None
        stamp_s = sample.t_s if sample is not None and sample is self._frozen and \
            self.faults.freeze_mode == "stamped" else None
        return vehicle_message(self._tx, msg_id, self.vehicle, sample, echo, stamp_s)

    def _send_streams(self, now_s: float) -> None:
        for msg_id, period in self._period_s.items():
            if not math.isfinite(period) or now_s < self._next_s[msg_id]:
                continue
            # Keep a steady cadence; after a stall, restart from now instead of bursting.
            nxt = self._next_s[msg_id] + period
            self._next_s[msg_id] = nxt if nxt > now_s else now_s + period
            msg = self._build(msg_id, now_s)
            if msg is not None:
                self._send(msg, now_s)

    # ------------------------------------------------------------------ incoming
    def _handle(self, msg: Any, addr: Address, now_s: float) -> None:
        kind = msg.get_type()
        self.counters[kind] += 1
        if kind == "BAD_DATA":
            return
        if kind == "STATUSTEXT":
            text = msg.text.decode("utf-8", "replace") if isinstance(msg.text, bytes) else str(msg.text)
            self.heard_texts.append(HeardText(now_s, int(msg.severity), text.rstrip("\0"), int(msg.id),
                                              int(msg.chunk_seq), msg.get_srcComponent()))
            return
        if kind == "COMMAND_ACK" and msg.target_system == GCS_SYSTEM_ID:
            self.gcs_acks.append((now_s, int(msg.command), int(msg.result)))
            return
        target = getattr(msg, "target_system", None)
        if target not in (None, 0, codec.SYSTEM_ID):
            return  # for another vehicle on the same link
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._on_position_target(msg, now_s)
        elif kind == "COMMAND_LONG":
            self._on_command(msg.command, (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5,
                                           msg.param6, msg.param7), msg, addr, now_s)
        elif kind == "COMMAND_INT":
            # x, y are degE7 integers for global frames; no command the fake handles reads them.
            self._on_command(msg.command, (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x),
                                           float(msg.y), msg.z), msg, addr, now_s)
        elif kind == "PARAM_REQUEST_LIST":
            for index in range(len(self.params.names())):
                self._send_param(index, now_s, addr)
        elif kind == "PARAM_REQUEST_READ":
            self._on_param_read(msg, addr, now_s)
        elif kind == "PARAM_SET":
            self._on_param_set(msg, addr, now_s)
        elif kind == "TIMESYNC" and msg.tc1 == 0:  # a time-sync request: PX4 answers with its boot time in ns
            self._send(self._tx.timesync_encode(int(round(now_s * 1e9)), msg.ts1), now_s, addr)
        elif kind == "PING" and msg.target_system == 0:  # a ping request: answer to the sender, as PX4
            pong = self._tx.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent())
            self._send(pong, now_s, addr)
        elif kind == "SET_ATTITUDE_TARGET":
            self._warn_once("attitude", "fake PX4: SET_ATTITUDE_TARGET is not flown; use position/velocity",
                            now_s)

    def _reset_parser(self) -> None:
        rx = self._rx
        rx.buf = bytearray()
        rx.buf_index = 0
        rx.expected_length = mavlink2.HEADER_LEN_V1 + 2
        rx.have_prefix_error = False

    def _malformed(self, kind: str, exc: Exception, now_s: float) -> None:
        """A message that raised while handled: count it; warn once per message type (STATUSTEXT + stderr)."""
        self.counters["malformed"] += 1
        key = f"malformed:{kind}"
        if key not in self._warned:
            detail = str(exc).splitlines()[0] if str(exc) else ""
            print(f"fake PX4: ignored a malformed {kind} ({type(exc).__name__}: {detail}); "
                  f"further ones are only counted", file=sys.stderr, flush=True)
            self._warn_once(key, f"fake PX4: ignored malformed {kind}", now_s)

    def _warn_once(self, key: str, text: str, now_s: float) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self._statustext(mavlink2.MAV_SEVERITY_WARNING, text, now_s)

    def _on_position_target(self, msg: Any, now_s: float) -> None:
        pos, vel, acc = (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz), (msg.afx, msg.afy, msg.afz)
        problem = codec.setpoint_problem(msg.type_mask, pos, vel, acc, msg.yaw, msg.yaw_rate)
        if problem is not None:  # PX4 does not fly an invalid setpoint; the stream does not count it either
            self.counters["setpoints_invalid"] += 1
            self._warn_once("setpoint_invalid", f"fake PX4: setpoint ignored: {problem}", now_s)
            return
        sp = codec.setpoint_from_target(msg.type_mask, msg.coordinate_frame, pos, vel, acc, msg.yaw,
                                        msg.yaw_rate)
        if sp is None:
            self.counters["setpoints_ignored"] += 1
            if msg.coordinate_frame != mavlink2.MAV_FRAME_LOCAL_NED:
                self._warn_once("frame", f"fake PX4: setpoint frame {msg.coordinate_frame} ignored; "
                                         "use MAV_FRAME_LOCAL_NED", now_s)
            return
        self.counters["setpoints"] += 1
        self.vehicle.offboard_setpoint(sp)
        self._pending.append((SetpointReceipt(sp, now_s), self.vehicle.t_s))

    # ------------------------------------------------------------------ commands
    def _on_command(self, command: int, p: tuple[float, ...], msg: Any, addr: Address, now_s: float) -> None:
        if msg.target_component not in (0, codec.COMPONENT_ID):
            return
        self.counters[f"command_{command}"] += 1
        if self.faults.loses_first(command, self.counters[f"command_{command}"]):
            return
        follow_up: Any | None = None
        if self.faults.rejects(command):
            result, reason = mavlink2.MAV_RESULT_DENIED, "rejected by fault injection"
        else:
            result, reason, follow_up = dispatch(self.vehicle, command, p, lambda mid: self._build(mid, self._now_s),
                                                 self._set_interval)
        ack = self._tx.command_ack_encode(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        if not self.faults.loses_ack(command):
            self._send(ack, now_s, addr)
        if result != mavlink2.MAV_RESULT_ACCEPTED and reason:
            self._statustext(mavlink2.MAV_SEVERITY_CRITICAL, f"cmd {command} denied: {reason}", now_s)
        if follow_up is not None:
            self._send(follow_up, now_s, addr)

    def _set_interval(self, msg_id: int, interval_us: float) -> int:
        if msg_id not in self._period_s:
            return mavlink2.MAV_RESULT_UNSUPPORTED
        if interval_us < 0:  # -1: stop the stream
            self._period_s[msg_id] = math.inf
        elif interval_us == 0:  # 0: back to the default rate
            self._period_s[msg_id] = self._default_period_s[msg_id]
        else:
            self._period_s[msg_id] = max(interval_us * 1e-6, self.loop_period_s)
        self._next_s[msg_id] = self._now_s if math.isfinite(self._period_s[msg_id]) else math.inf
        return mavlink2.MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------------ the pilot's side
    def set_rc(self, channel: int, value_us: int) -> None:
        """Move an RC channel (1-based) to `value_us`, as a switch on the transmitter would."""
        with self.lock:
            if not 1 <= channel <= len(self.rc_us):
                raise ValueError(f"RC channel {channel}: the receiver has channels 1..{len(self.rc_us)}")
            self.rc_us[channel - 1] = int(value_us)

    def send_gcs_command(self, command: int, target_component: int = 0, *params: float) -> None:
        """A COMMAND_LONG from the ground station to the companion computer, as mavlink-router relays it."""
        p = (list(params) + [0.0] * 7)[:7]
        with self.lock:
            if self._link is None:
                raise RuntimeError("the fake PX4 is not open")
            msg = self._gcs_tx.command_long_encode(codec.SYSTEM_ID, target_component, command, 0, *p)
            buf = msg.pack(self._gcs_tx)
            self._gcs_tx.seq = (self._gcs_tx.seq + 1) % 256
            self._link.send(buf, self.now_s(), None)

    def texts(self) -> list[str]:
        """The companion's STATUSTEXT messages, chunks joined (by id; a single-chunk message has id 0)."""
        out: list[str] = []
        parts: dict[int, list[HeardText]] = {}
        for h in self.heard_texts:
            if h.chunk_id == 0:
                out.append(h.text)
                continue
            parts.setdefault(h.chunk_id, []).append(h)
            if len(h.text) < 50:  # the last chunk
                out.append("".join(p.text for p in sorted(parts.pop(h.chunk_id), key=lambda p: p.chunk_seq)))
        return out

    # ------------------------------------------------------------------ params
    def set_param(self, name: str, value: float) -> None:
        """Set one of the vehicle's parameters from outside the link (a test or `uds sitl --param`), as if
        it had been set on the ground; ValueError for an unknown name or a refused value."""
        with self.lock:
            self.params.set_local(name, value)

    def _send_param(self, index: int, now_s: float, addr: Address) -> None:
        names = self.params.names()
        value, ptype = self.params.get(names[index])
        msg = self._tx.param_value_encode(names[index].encode("ascii"), codec.encode_param(value, ptype),
                                          ptype, len(names), index)
        self._send(msg, now_s, addr)

    def _on_param_read(self, msg: Any, addr: Address, now_s: float) -> None:
        names = self.params.names()
        if msg.param_index >= 0:
            if msg.param_index < len(names):
                self._send_param(msg.param_index, now_s, addr)
            return
        name = codec.param_id_text(msg.param_id)
        if name in names:  # unknown names get no answer, as PX4
            self._send_param(names.index(name), now_s, addr)

    def _on_param_set(self, msg: Any, addr: Address, now_s: float) -> None:
        name = codec.param_id_text(msg.param_id)
        names = self.params.names()
        if name not in names:
            return
        refused = self.params.set_from_link(name, msg.param_value)
        if refused is not None:
            self.counters["param_set_refused"] += 1
            self._statustext(mavlink2.MAV_SEVERITY_WARNING, refused, now_s)
        self._send_param(names.index(name), now_s, addr)  # the current value: echo on success, old on refusal
