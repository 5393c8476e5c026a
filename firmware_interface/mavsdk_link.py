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
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import AsyncIterator, Callable
from typing import Any

import mavsdk
import numpy as np
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkConnectionError
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.action import Action
from mavsdk.plugins.offboard import (
    AccelerationNed,
    Offboard,
    OffboardError,
    PositionNedYaw,
    VelocityNedYaw,
)

from firmware_interface.protocol import AutopilotError, FloatArray, Health, NedSetpoint, VehicleTelemetry

log = logging.getLogger(__name__)
_mavsdk_log = logging.getLogger("mavsdk")
_LOG_LEVELS = {0: logging.DEBUG, 1: logging.INFO, 2: logging.WARNING, 3: logging.ERROR}
_MODE_NAMES = {"RETURN_TO_LAUNCH": "RTL"}  # MAVSDK's names → protocol.FLIGHT_MODES
_log_routed = False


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
        self.flight_mode = "UNKNOWN"
        self.landed_state = "UNKNOWN"
        self.in_air = False
        self.connected = False
        self.battery_pct = math.nan
        self.health = Health(False, False, False, False)


class MavsdkAutopilot:
    """An `Autopilot` for PX4 through MAVSDK: a Pixhawk on serial, or the fake PX4 / SITL on UDP."""

    def __init__(
        self,
        command_timeout_s: float = 10.0,
        offboard_prestream_s: float = 1.2,
        close_timeout_s: float = 5.0,
        confirm_timeout_s: float = 3.0,
        route_log: bool = True,
    ) -> None:
        self.command_timeout_s = command_timeout_s
        self.confirm_timeout_s = confirm_timeout_s
        self.offboard_prestream_s = offboard_prestream_s
        self.close_timeout_s = close_timeout_s
        self.route_log = route_log
        self._mavsdk: Mavsdk | None = None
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
        tasks, self._tasks = self._tasks, []
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        if self._inflight:
            # destroy() with a command awaiting its ack hangs: let MAVSDK finish or time it out first.
            await asyncio.wait(list(self._inflight), timeout=self.close_timeout_s)
        mav, self._mavsdk = self._mavsdk, None
        self._action = self._offboard = self._telemetry = None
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
        self._cache.flight_mode = _MODE_NAMES.get(mode.name, mode.name)

    def _on_landed_state(self, state: Any) -> None:
        self._cache.landed_state = state.name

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

    def telemetry(self) -> VehicleTelemetry:
        c = self._cache
        pos, vel, quat, omega = (np.asarray(v, float) for v in (c.pos_ned_m, c.vel_ned_m_s, c.quat_wxyz,
                                                               c.omega_body_rad_s))
        return VehicleTelemetry(c.t_s, pos, vel, quat, omega, c.armed,
                                c.flight_mode, c.landed_state, c.in_air, c.connected, c.battery_pct)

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
        await self._confirm("hold", "HOLD mode", lambda c: c.flight_mode == "HOLD")

    async def land(self) -> None:
        await self._call("land", self._require(self._action, "land").land_async)

    def request_hold(self) -> None:
        # The plain plugin's callback call is thread-safe and returns at once; nothing waits on the loop.
        action = self._action
        if action is None:
            return
        try:
            action.hold_async(lambda result, _user_data: log.warning("watchdog HOLD: %s", result.name)
                              if result.name != "SUCCESS" else None)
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
        await self._confirm("start_offboard", "OFFBOARD mode", lambda c: c.flight_mode == "OFFBOARD")

    async def stop_offboard(self) -> None:
        offboard = self._require(self._offboard, "stop_offboard")
        try:
            await self._call("stop_offboard", offboard.stop_async)
        finally:
            self._stream_since_s = None
        await self._confirm("stop_offboard", "mode other than OFFBOARD",
                            lambda c: c.flight_mode != "OFFBOARD")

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
