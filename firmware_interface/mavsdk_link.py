"""`Autopilot` over MAVSDK 4.1 (native binding): the only module in UDS that imports mavsdk.

Design choices, from what was measured against MAVSDK 4.1:
- Commands (arm, mode changes, takeoff, land) use the plugins' callback `_async`
  calls, awaited through futures: no thread of the default pool is held while
  an ack is awaited, so a timed-out command cannot starve anything else.
- Setpoints are the plugin's synchronous call (~0.1 ms, sends one MAVLink
  message), made directly from the caller's thread: never queued behind commands.
- Telemetry streams run in background tasks that `close()` cancels and awaits.
- `close()` lets in-flight commands finish (or time out) before `destroy()`,
  which otherwise hangs the process at exit.
- MAVSDK's own log goes to the Python logger "mavsdk" instead of coloured stdout.
- MAVSDK re-sends the last setpoint at 20 Hz until offboard is stopped: a
  stalled app keeps flying a stale target, so the app's watchdog must hold or
  stop offboard well inside COM_OF_LOSS_T.
- Freshness: MAVSDK's position telemetry carries no timestamp, so the raw
  LOCAL_POSITION_NED (its `time_boot_ms`) comes through the `mavlink_direct`
  plugin, and a TIMESYNC request every `timesync_period_s` measures the round
  trip and the offset between the autopilot's clock and ours (PX4 answers a
  request, tc1 = 0, with its own boot time in ns). The offset is taken from the
  fastest of the recent round trips, where the one-way delays are most nearly
  symmetric.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import logging
import math
import threading
import time
from collections.abc import AsyncIterator, Callable
from typing import Any

import mavsdk
import numpy as np
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkConnectionError
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.action import Action
from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage
from mavsdk.plugins.mavlink_direct_server import MavlinkDirectServer
from mavsdk.plugins.mavlink_direct_server import MavlinkMessage as ServerMessage
from mavsdk.plugins.offboard import (
    AccelerationNed,
    Offboard,
    OffboardError,
    PositionNedYaw,
    VelocityNedYaw,
)
from mavsdk.plugins.param import Param, ParamError, ParamResult

from app.core.modes import FlightMode, LandedState
from firmware_interface.protocol import AutopilotError, FloatArray, Health, NedSetpoint, VehicleTelemetry

log = logging.getLogger(__name__)
_mavsdk_log = logging.getLogger("mavsdk")
_LOG_LEVELS = {0: logging.DEBUG, 1: logging.INFO, 2: logging.WARNING, 3: logging.ERROR}
_MODE_NAMES = {"RETURN_TO_LAUNCH": "RTL"}  # MAVSDK's names that differ from FlightMode's
_log_routed = False
TIMESYNC_KEEP = 8  # the offset comes from the fastest of this many recent round trips


def _route_mavsdk_log() -> None:
    global _log_routed
    if _log_routed:
        return

    def handler(level: Any, message: str, file: str | None, line: int) -> bool:
        _mavsdk_log.log(_LOG_LEVELS.get(int(level), logging.INFO), "%s", message)
        return True  # suppress MAVSDK's own coloured stdout

    mavsdk.log_subscribe(handler)
    _log_routed = True


def _settle(fut: asyncio.Future[Any], result: Any) -> None:
    if not fut.done():
        fut.set_result(result)


class _Cache:
    """Newest telemetry values, written by the subscription tasks (all on the event loop)."""

    def __init__(self) -> None:
        nan3 = (math.nan, math.nan, math.nan)
        self.t_s = math.nan
        self.pos_ned_m: tuple[float, ...] = nan3
        self.vel_ned_m_s: tuple[float, ...] = nan3
        self.quat_wxyz: tuple[float, ...] = (math.nan,) * 4
        self.omega_body_rad_s: tuple[float, ...] = nan3
        self.armed = False
        self.flight_mode = FlightMode.UNKNOWN
        self.landed_state = LandedState.UNKNOWN
        self.in_air = False
        self.connected = False
        self.battery_pct = math.nan
        self.health = Health(False, False, False, False)
        # Written from MAVSDK's own thread (mavlink_direct callbacks); single assignments only.
        self.autopilot_t_s = math.nan
        self.clock_offset_s = math.nan
        self.link_rtt_s = math.nan
        self.rc_us: tuple[int, ...] = ()
        self.rc_t_s = math.nan
        self.user_commands = 0


MAV_CMD_USER_1 = 31010  # the ground station's start command (a QGroundControl custom action sends it)
MAV_RESULT_ACCEPTED = 0
OWN_COMPONENT_ID = 195  # MAVSDK's id as a companion computer (MAV_COMP_ID_PATHPLANNER); system id 1
_RC_UNUSED = 65535  # RC_CHANNELS: channel not present


class MavsdkAutopilot:
    """An `Autopilot` for PX4 through MAVSDK: a Pixhawk on serial, or the fake PX4 / SITL on UDP."""

    def __init__(
        self,
        command_timeout_s: float = 10.0,
        offboard_prestream_s: float = 1.2,
        close_timeout_s: float = 5.0,
        confirm_timeout_s: float = 3.0,
        route_log: bool = True,
        timesync_period_s: float = 0.5,
    ) -> None:
        self.command_timeout_s = command_timeout_s
        self.confirm_timeout_s = confirm_timeout_s
        self.offboard_prestream_s = offboard_prestream_s
        self.close_timeout_s = close_timeout_s
        self.route_log = route_log
        self.timesync_period_s = timesync_period_s
        self._mavsdk: Mavsdk | None = None
        self._direct: MavlinkDirect | None = None
        self._param: Param | None = None
        self._direct_subs: list[Any] = []
        self._server: MavlinkDirectServer | None = None
        self._server_subs: list[Any] = []
        self._timesync_sent: dict[int, float] = {}  # ts1 (local ns) of the requests still unanswered
        self._timesync_lock = threading.Lock()  # the answers arrive on MAVSDK's thread
        self._timesync: collections.deque[tuple[float, float]] = collections.deque(maxlen=TIMESYNC_KEEP)
        self._action: Action | None = None
        self._offboard: Offboard | None = None
        self._telemetry: TelemetryAsync | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._inflight: set[asyncio.Future[Any]] = set()
        self._cache = _Cache()
        self._stream_since_s: float | None = None  # monotonic time of this stream's first setpoint

    # ------------------------------------------------------------------ lifecycle
    async def connect(self, url: str, timeout_s: float = 10.0) -> None:
        if self._mavsdk is not None:
            raise AutopilotError("ALREADY_CONNECTED", "connect")
        if self.route_log:
            _route_mavsdk_log()
        self._mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
        try:
            await self._mavsdk.add_any_connection(url)
        except MavsdkConnectionError as exc:
            await self.close()
            raise AutopilotError("CONNECTION_FAILED", "connect", f"{url}: {exc}") from None
        system = await self._mavsdk.first_autopilot(timeout_s)
        if system is None:
            await self.close()
            raise AutopilotError("NO_AUTOPILOT", "connect",
                                 f"no autopilot heartbeat on {url} within {timeout_s} s")
        # The callback (`_async`) and synchronous calls live on the plain plugins; the asyncio
        # wrappers would put every call on the default thread pool.
        self._action = Action(system._system)
        self._offboard = Offboard(system._system)
        self._telemetry = TelemetryAsync(system)
        self._param = Param(system._system)
        self._start_freshness(system._system)
        self._start_ground_link(await self._mavsdk.server_component())
        self._cache.connected = True
        tel = self._telemetry
        self._spawn(tel.subscribe_position_velocity_ned(), self._on_position_velocity)
        self._spawn(tel.subscribe_attitude_quaternion(), self._on_quaternion)
        self._spawn(tel.subscribe_attitude_angular_velocity_body(), self._on_rates)
        self._spawn(tel.subscribe_armed(), self._on_armed)
        self._spawn(tel.subscribe_flight_mode(), self._on_flight_mode)
        self._spawn(tel.subscribe_landed_state(), self._on_landed_state)
        self._spawn(tel.subscribe_in_air(), self._on_in_air)
        self._spawn(tel.subscribe_health(), self._on_health)
        self._spawn(tel.subscribe_battery(), self._on_battery)
        self._spawn(system.is_connected_state(), self._on_connected)

    async def close(self) -> None:
        direct, self._direct = self._direct, None
        subs, self._direct_subs = self._direct_subs, []
        for sub in subs:
            with contextlib.suppress(Exception):
                assert direct is not None
                direct.unsubscribe_message(sub)
        server, self._server = self._server, None
        server_subs, self._server_subs = self._server_subs, []
        for sub in server_subs:
            with contextlib.suppress(Exception):
                assert server is not None
                server.unsubscribe_message(sub)
        tasks, self._tasks = self._tasks, []
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        if self._inflight:
            # destroy() with a command awaiting its ack hangs: let MAVSDK finish or time it out first.
            await asyncio.wait(list(self._inflight), timeout=self.close_timeout_s)
        mav, self._mavsdk = self._mavsdk, None
        self._action = self._offboard = self._telemetry = None
        self._param = None
        self._stream_since_s = None
        self._cache.connected = False
        if mav is not None:
            await asyncio.get_running_loop().run_in_executor(None, mav.destroy)

    async def __aenter__(self) -> MavsdkAutopilot:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # ------------------------------------------------------------------ telemetry
    def _spawn(self, stream: AsyncIterator[Any], on_item: Callable[[Any], None]) -> None:
        async def consume() -> None:
            try:
                async for item in stream:
                    on_item(item)
            except Exception:  # a dead stream would leave telemetry silently stale: say so
                log.exception("MAVSDK telemetry stream %s failed", on_item.__name__)
                raise

        self._tasks.append(asyncio.get_running_loop().create_task(consume()))

    def _on_position_velocity(self, pv: Any) -> None:
        c = self._cache
        c.t_s = time.monotonic()
        c.pos_ned_m = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
        c.vel_ned_m_s = (pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s)

    def _on_quaternion(self, q: Any) -> None:
        self._cache.quat_wxyz = (q.w, q.x, q.y, q.z)

    def _on_rates(self, w: Any) -> None:
        self._cache.omega_body_rad_s = (w.roll_rad_s, w.pitch_rad_s, w.yaw_rad_s)

    def _on_armed(self, armed: bool) -> None:
        self._cache.armed = bool(armed)

    def _on_flight_mode(self, mode: Any) -> None:
        self._cache.flight_mode = FlightMode.named(_MODE_NAMES.get(mode.name, mode.name))

    def _on_landed_state(self, state: Any) -> None:
        self._cache.landed_state = LandedState.named(state.name)

    def _on_in_air(self, in_air: bool) -> None:
        self._cache.in_air = bool(in_air)

    def _on_health(self, h: Any) -> None:
        self._cache.health = Health(bool(h.is_local_position_ok), bool(h.is_global_position_ok),
                                    bool(h.is_home_position_ok), bool(h.is_armable))

    def _on_battery(self, b: Any) -> None:
        pct = float(b.remaining_percent)
        self._cache.battery_pct = pct if math.isfinite(pct) and 0.0 <= pct <= 100.0 else math.nan

    def _on_connected(self, connected: bool) -> None:
        self._cache.connected = bool(connected)

    # ------------------------------------------------------------------ freshness (the autopilot's clock)
    def _start_freshness(self, system: Any) -> None:
        try:
            self._direct = MavlinkDirect(system)
            self._direct_subs = [
                self._direct.subscribe_message("LOCAL_POSITION_NED", self._on_raw_position),
                self._direct.subscribe_message("TIMESYNC", self._on_timesync),
                self._direct.subscribe_message("RC_CHANNELS", self._on_rc_channels),
            ]
        except (RuntimeError, ValueError) as exc:  # a MAVSDK without the plugin: the preflight check refuses
            log.warning("MAVSDK mavlink_direct unavailable (%s): link latency and telemetry age cannot be "
                        "measured", exc)
            self._direct = None
            return
        self._tasks.append(asyncio.get_running_loop().create_task(self._timesync_loop()))

    def _on_raw_position(self, msg: Any, _user_data: Any) -> None:
        try:
            self._cache.autopilot_t_s = float(json.loads(msg.fields_json)["time_boot_ms"]) / 1000.0
        except (ValueError, KeyError, TypeError):
            pass

    def _start_ground_link(self, component: Any) -> None:
        """Commands from the ground station come from its own system (QGroundControl: 255), which the
        autopilot's plugins do not see: a server component hears every system."""
        try:
            self._server = MavlinkDirectServer(component)
            self._server_subs = [self._server.subscribe_message("COMMAND_LONG", self._on_command_long)]
        except (RuntimeError, ValueError) as exc:
            log.warning("MAVSDK mavlink_direct_server unavailable (%s): ground station commands are not heard",
                        exc)
            self._server = None

    def _on_rc_channels(self, msg: Any, _user_data: Any) -> None:
        try:
            f = json.loads(msg.fields_json)
            n = min(int(f["chancount"]), 18)
            us = tuple(int(f[f"chan{k}_raw"]) for k in range(1, 19))
        except (ValueError, KeyError, TypeError):
            return
        c = self._cache
        c.rc_us = tuple(0 if v == _RC_UNUSED or k >= n else v for k, v in enumerate(us))
        c.rc_t_s = time.monotonic()

    def _on_command_long(self, msg: Any, _user_data: Any) -> None:
        """MAV_CMD_USER_1 for this program (its component, or all components): counted and acknowledged."""
        try:
            f = json.loads(msg.fields_json)
            command, comp = int(f["command"]), int(f["target_component"])
        except (ValueError, KeyError, TypeError):
            return
        if command != MAV_CMD_USER_1 or comp not in (0, OWN_COMPONENT_ID):
            return
        self._cache.user_commands += 1
        ack = {"command": command, "result": MAV_RESULT_ACCEPTED, "progress": 0, "result_param2": 0,
               "target_system": int(msg.system_id), "target_component": int(msg.component_id)}
        server = self._server
        if server is not None:
            with contextlib.suppress(Exception):  # a lost ACK: the ground station says "no response"
                server.send_message(ServerMessage("COMMAND_ACK", 0, 0, int(msg.system_id),
                                                  int(msg.component_id), json.dumps(ack)))

    def _send_direct(self, msg: Any) -> None:
        direct = self._direct
        if direct is None:
            return
        try:
            direct.send_message(msg)
        except Exception as exc:  # noqa: BLE001 - a lost message is what a lossy link does anyway
            log.debug("%s send failed: %s", msg.message_name, exc)

    # ------------------------------------------------------------------ the ground station (GroundLink)
    def user_commands(self) -> int:
        return self._cache.user_commands

    def send_statustext(self, severity: int, text: str, chunk_id: int = 0, chunk_seq: int = 0) -> None:
        fields = {"severity": int(severity), "text": text[:50], "id": int(chunk_id), "chunk_seq": int(chunk_seq)}
        self._send_direct(MavlinkMessage("STATUSTEXT", 0, 0, 0, 0, json.dumps(fields)))

    def _on_timesync(self, msg: Any, _user_data: Any) -> None:
        now_ns = time.monotonic_ns()
        try:
            fields = json.loads(msg.fields_json)
            tc1, ts1 = int(fields["tc1"]), int(fields["ts1"])
        except (ValueError, KeyError, TypeError):
            return
        with self._timesync_lock:
            ours = tc1 != 0 and self._timesync_sent.pop(ts1, None) is not None
        if not ours:
            return  # a request, or an answer to someone else's request (MAVSDK's own, a ground station's)
        rtt_s = (now_ns - ts1) * 1e-9
        # local = autopilot + offset, with the answer taken half-way through the round trip
        offset_s = 0.5 * (ts1 + now_ns) * 1e-9 - tc1 * 1e-9
        self._timesync.append((rtt_s, offset_s))
        c = self._cache
        best = min(self._timesync)  # the fastest recent round trip: one delayed answer is not the link
        c.link_rtt_s, c.clock_offset_s = best

    async def _timesync_loop(self) -> None:
        while True:
            direct = self._direct
            if direct is not None:
                ts1 = time.monotonic_ns()
                with self._timesync_lock:
                    if len(self._timesync_sent) > 64:  # answers lost on the link: forget the oldest
                        self._timesync_sent.pop(next(iter(self._timesync_sent)))
                    self._timesync_sent[ts1] = time.monotonic()
                msg = MavlinkMessage("TIMESYNC", 0, 0, 0, 0, json.dumps({"tc1": 0, "ts1": ts1}))
                try:
                    direct.send_message(msg)
                except Exception as exc:  # noqa: BLE001 - a failed send only leaves the offset older
                    log.debug("TIMESYNC send failed: %s", exc)
            await asyncio.sleep(self.timesync_period_s)

    def telemetry(self) -> VehicleTelemetry:
        c = self._cache
        pos, vel, quat, omega = (np.asarray(v, float) for v in (c.pos_ned_m, c.vel_ned_m_s, c.quat_wxyz,
                                                               c.omega_body_rad_s))
        return VehicleTelemetry(c.t_s, pos, vel, quat, omega, c.armed,
                                c.flight_mode, c.landed_state, c.in_air, c.connected, c.battery_pct,
                                c.autopilot_t_s, c.clock_offset_s, c.link_rtt_s, c.rc_us, c.rc_t_s)

    async def get_param(self, name: str) -> float | None:
        param = self._require(self._param, "get_param")
        loop = asyncio.get_running_loop()
        last: ParamError | None = None
        # PX4 parameters are REAL32 or INT32; MAVSDK asks for one type and says WRONG_TYPE for the other.
        for getter in (param.get_param_float, param.get_param_int):
            # The blocking read runs on a pool thread; close() waits for it (destroy() under it would hang).
            fut = loop.run_in_executor(None, getter, name)
            self._inflight.add(fut)
            fut.add_done_callback(self._inflight.discard)
            try:
                return float(await asyncio.shield(fut))
            except ParamError as exc:
                last = exc
                if exc.result == ParamResult.WRONG_TYPE:
                    continue
                if exc.result == ParamResult.DOES_NOT_EXIST:
                    return None
                break
        assert last is not None
        raise AutopilotError(last.result.name, "get_param", name)

    async def wait_healthy(self, timeout_s: float = 10.0) -> Health:
        end = time.monotonic() + timeout_s
        while True:
            h = self._cache.health
            if h.local_position_ok and h.home_position_ok and h.armable:
                return h
            if time.monotonic() >= end:
                missing = [name for name, ok in (("local position", h.local_position_ok),
                                                 ("home position", h.home_position_ok),
                                                 ("arming checks", h.armable)) if not ok]
                raise AutopilotError("TIMEOUT", "wait_healthy", "not ok: " + ", ".join(missing))
            await asyncio.sleep(0.05)

    # ------------------------------------------------------------------ commands
    def _require(self, plugin: Any, origin: str) -> Any:
        if plugin is None:
            raise AutopilotError("NOT_CONNECTED", origin)
        return plugin

    async def _call(self, origin: str, start: Callable[..., None], *args: Any) -> None:
        """Run one MAVSDK `_async` call; raise AutopilotError unless it reports SUCCESS."""
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[Any] = loop.create_future()

        def done(result: Any, _user_data: Any) -> None:
            with contextlib.suppress(RuntimeError):  # the loop may be gone if the app exited without close()
                loop.call_soon_threadsafe(_settle, fut, result)

        try:
            start(*args, done)
        except RuntimeError as exc:  # the plugin or system is already destroyed
            raise AutopilotError("NOT_CONNECTED", origin, str(exc)) from None
        self._inflight.add(fut)
        fut.add_done_callback(self._inflight.discard)
        try:
            result = await asyncio.wait_for(asyncio.shield(fut), self.command_timeout_s)
        except asyncio.TimeoutError:
            raise AutopilotError("TIMEOUT", origin, f"no result within {self.command_timeout_s} s") from None
        if result.name != "SUCCESS":
            raise AutopilotError(result.name, origin)

    async def _confirm(self, origin: str, what: str, done: Callable[[_Cache], bool]) -> None:
        """Wait until telemetry shows an acknowledged command took effect (the ack precedes the heartbeat)."""
        end = time.monotonic() + self.confirm_timeout_s
        while not done(self._cache):
            if time.monotonic() >= end:
                raise AutopilotError("NOT_CONFIRMED", origin, f"acknowledged, but telemetry shows no {what} "
                                                              f"within {self.confirm_timeout_s} s")
            await asyncio.sleep(0.02)

    async def arm(self) -> None:
        await self._call("arm", self._require(self._action, "arm").arm_async)
        await self._confirm("arm", "armed state", lambda c: c.armed)

    async def disarm(self) -> None:
        await self._call("disarm", self._require(self._action, "disarm").disarm_async)
        await self._confirm("disarm", "disarmed state", lambda c: not c.armed)

    async def takeoff(self, alt_m: float) -> None:
        action = self._require(self._action, "takeoff")
        await self._call("takeoff", action.set_takeoff_altitude_async, float(alt_m))
        await self._call("takeoff", action.takeoff_async)

    async def hold(self) -> None:
        await self._call("hold", self._require(self._action, "hold").hold_async)
        await self._confirm("hold", "HOLD mode", lambda c: c.flight_mode is FlightMode.HOLD)

    async def land(self) -> None:
        await self._call("land", self._require(self._action, "land").land_async)

    def request_hold(self) -> None:
        # The plain plugins' callback calls are thread-safe and return at once; nothing waits on the loop.
        # Stopping offboard also ends MAVSDK's 20 Hz re-send of the last setpoint: should HOLD itself be
        # lost, PX4 then sees the stream stop and its own offboard-loss failsafe (COM_OF_LOSS_T) acts,
        # instead of flying the stale setpoint for as long as the program is stalled.
        def report(what: str) -> Callable[[Any, Any], None]:
            return lambda result, _user_data: log.warning("watchdog %s: %s", what, result.name) \
                if result.name != "SUCCESS" else None

        offboard, action = self._offboard, self._action
        try:
            if offboard is not None:
                offboard.stop_async(report("offboard stop"))
            if action is not None:
                action.hold_async(report("HOLD"))
        except RuntimeError:  # already destroyed
            pass

    async def start_offboard(self, initial: NedSetpoint) -> None:
        offboard = self._require(self._offboard, "start_offboard")
        if initial.acc_ned_m_s2 is None:
            self.set_position_velocity_ned(initial.pos_ned_m, initial.vel_ned_m_s, initial.yaw_rad)
        else:
            self.set_position_velocity_acceleration_ned(initial.pos_ned_m, initial.vel_ned_m_s,
                                                        initial.acc_ned_m_s2, initial.yaw_rad)
        # MAVSDK now repeats the setpoint at 20 Hz; PX4 accepts offboard only after > 1 s of stream.
        assert self._stream_since_s is not None
        wait_s = self.offboard_prestream_s - (time.monotonic() - self._stream_since_s)
        if wait_s > 0:
            await asyncio.sleep(wait_s)
        await self._call("start_offboard", offboard.start_async)
        await self._confirm("start_offboard", "OFFBOARD mode", lambda c: c.flight_mode is FlightMode.OFFBOARD)

    async def stop_offboard(self) -> None:
        offboard = self._require(self._offboard, "stop_offboard")
        try:
            await self._call("stop_offboard", offboard.stop_async)
        finally:
            self._stream_since_s = None
        await self._confirm("stop_offboard", "mode other than OFFBOARD",
                            lambda c: c.flight_mode is not FlightMode.OFFBOARD)

    # ------------------------------------------------------------------ setpoints (synchronous)
    def _setpoint(self, origin: str, send: Callable[[], Any]) -> None:
        self._require(self._offboard, origin)
        try:
            send()
        except OffboardError as exc:
            raise AutopilotError(exc.result.name, origin) from None
        if self._stream_since_s is None:
            self._stream_since_s = time.monotonic()

    def set_position_velocity_ned(self, pos_ned_m: FloatArray, vel_ned_m_s: FloatArray,
                                  yaw_rad: float) -> None:
        p, v = np.asarray(pos_ned_m, dtype=float), np.asarray(vel_ned_m_s, dtype=float)
        yaw_deg = math.degrees(yaw_rad)  # MAVSDK's edge wants degrees
        pos = PositionNedYaw(float(p[0]), float(p[1]), float(p[2]), yaw_deg)
        vel = VelocityNedYaw(float(v[0]), float(v[1]), float(v[2]), yaw_deg)
        offboard = self._require(self._offboard, "set_position_velocity_ned")
        self._setpoint("set_position_velocity_ned", lambda: offboard.set_position_velocity_ned(pos, vel))

    def set_position_velocity_acceleration_ned(self, pos_ned_m: FloatArray, vel_ned_m_s: FloatArray,
                                               acc_ned_m_s2: FloatArray, yaw_rad: float) -> None:
        p, v = np.asarray(pos_ned_m, dtype=float), np.asarray(vel_ned_m_s, dtype=float)
        a = np.asarray(acc_ned_m_s2, dtype=float)
        yaw_deg = math.degrees(yaw_rad)
        pos = PositionNedYaw(float(p[0]), float(p[1]), float(p[2]), yaw_deg)
        vel = VelocityNedYaw(float(v[0]), float(v[1]), float(v[2]), yaw_deg)
        acc = AccelerationNed(float(a[0]), float(a[1]), float(a[2]))
        offboard = self._require(self._offboard, "set_position_velocity_acceleration_ned")
        self._setpoint("set_position_velocity_acceleration_ned",
                       lambda: offboard.set_position_velocity_acceleration_ned(pos, vel, acc))
