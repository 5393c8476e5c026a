"""The flight program's asyncio shell: one process that flies the course through an `Autopilot`.

It reads top to bottom — connect → health → start trigger → arm → offboard → climb → race → land —
with failures handled where they happen. While flying, four things run at once:

- the camera's reader thread (`firmware_interface.camera`), which keeps only the newest frame;
- the perception tick (15 Hz): the newest frame, `FlightCore.perception_tick` in a one-thread executor
  (inference never runs on the event loop), frames that are too old are not used;
- the setpoint streamer (50 Hz, and at once when a tick has made a new plan): `FlightCore.control` at
  monotonic "now", then the setpoint or the mission's command (HOLD, LAND, STOP) — commands are awaited in
  their own tasks, never in the streamer;
- a telemetry task that logs the vehicle's state at 10 Hz;

plus the watchdog thread, which asks the autopilot for HOLD itself if the streamer or the perception tick
stops for `safety.watchdog_s`. `stop` (set on SIGTERM, SIGINT, SIGHUP and SIGQUIT: `Signals`) makes the
mission hold, land and disarm, in every phase: before arming it ends the wait at once (connect included).

Nothing ends the process without a landing. The tasks are supervised: a perception or telemetry task that
fails tells the mission (hold, then land); a streamer that fails hands the vehicle to
`app.flight.emergency` (HOLD, LAND, disarm once on the ground), which needs nothing but the autopilot.
Before arming, the preflight checks (`app.flight.preflight`) read PX4's offboard-loss failsafe parameters,
measure the link's latency and check that the vehicle stands inside the geofence.
All tasks are cancelled and awaited before `run` returns; the autopilot is closed by the caller.

The same object flies the simulator in lock-step (`sim_bridge.world.lockstep_loop`): there the event loop's clock
is the simulator's, inference runs inline and there is no watchdog thread. `fly` is the flight in the air on
its own, so a copied flight can be resumed from its `Schedule`.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Awaitable, Callable
from concurrent.futures import Executor, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from app.core.mission import Command, Phase, Reason
from app.core.modes import PILOT_MODES, FlightMode
from app.core.pipeline import TickOutput
from app.flight.emergency import emergency_landing
from app.flight.flight_core import FlightCore
from app.flight.flight_log import FlightLog
from app.flight.preflight import PX4_PARAMS, latency_problem, position_problem, px4_param_problems
from app.flight.recorder import FlightRecorder
from app.flight.signals import Signals, StartTrigger, unless_stopped, wait_for_start
from app.flight.watchdog import Watchdog
from firmware_interface.camera import Frame, FrameSource
from firmware_interface.protocol import Autopilot, AutopilotError, NedSetpoint, VehicleTelemetry
from firmware_interface.sd_notify import NoServiceManager, ServiceManager

STATE_LOG_PERIOD_S = 0.1
FRESH_FRAME_S = 0.005  # a frame this young is used at once
START_SAFE_TRIES = 3  # after a refused start: attempts to disarm, and to leave offboard, before saying so
STATE_SETTLE_S = 1.5  # PX4 reports the armed state and the mode in its 1 Hz heartbeat
LATENCY_WAIT_S = 3.0  # before arming: how long to wait for the first TIMESYNC answer
EXECUTOR_JOIN_S = 5.0  # at the end: how long to wait for the perception worker
PARAM_TRIES = 3  # before arming: reads of each PX4 parameter (MAVSDK retries each read itself, ~3 s)
DUE_TOL_S = 1e-6  # a timer fires up to the loop's clock resolution early, and sums of periods round
STREAMER_ERRORS_MAX = 3  # consecutive failed streamer steps before the emergency landing takes over
@dataclass(frozen=True)
class FlightResult:
    exit_code: int
    phase: Phase
    reason: Reason | None
    detail: str

    def to_json(self) -> dict[str, Any]:
        return {"exit_code": self.exit_code, "phase": self.phase.value,
                "reason": None if self.reason is None else self.reason.value, "detail": self.detail}


@dataclass(frozen=True)
class FlightSettings:
    """What the shell itself reads from the configuration (`app.flight.assemble.flight_settings` makes it); the
    core's rules and limits come in with the core."""

    link_url: str
    connect_timeout_s: float
    health_timeout_s: float
    command_timeout_s: float
    start_trigger: StartTrigger
    setpoint_hz: float
    tick_hz: float
    camera_fps: float
    watchdog_s: float
    px4_offboard_loss_max_s: float
    link_latency_max_s: float
    config_record: dict[str, Any] = field(default_factory=dict)  # the whole config, for the log's start record


@dataclass(frozen=True)
class Schedule:
    """When each periodic task of a flight runs next (on the flight's clock), and the frame the perception
    tick used last: with the core and the vehicle, all a flight in the air needs to be resumed elsewhere
    (the lock-step simulator branches a flight this way)."""

    next_stream_t_s: float
    next_tick_t_s: float
    next_state_t_s: float
    frame: Frame | None


class Flight:
    """One flight: the collaborators come in ready-made (`app.flight.assemble` builds them from the config).

    The clock and the executor are injected: on the drone, the monotonic clock and a worker thread for
    inference (with the watchdog thread watching both); in the lock-step simulator, an event loop whose
    clock is the simulator's, inference inline and no watchdog thread (nothing can stall there)."""

    def __init__(self, settings: FlightSettings, autopilot: Autopilot, camera: FrameSource, core: FlightCore,
                 log: FlightLog, clock: Callable[[], float] = time.monotonic,
                 on_setpoint: Callable[[float], None] | None = None, signals: Signals | None = None,
                 executor: Executor | None = None, watchdog_thread: bool = True,
                 on_tick: Callable[[float, TickOutput], None] | None = None,
                 service: ServiceManager | None = None, recorder: FlightRecorder | None = None) -> None:
        self.settings = settings
        self.service: ServiceManager = service or NoServiceManager()
        self.signals = signals
        self._on_setpoint = on_setpoint  # called with the send time of every setpoint (audits, benchmarks)
        self._on_tick = on_tick  # called in the perception worker after each tick that ran the pipeline
        self.ap = autopilot
        self.camera = camera
        self.core = core
        self.log = log
        self.clock = clock
        self.watchdog = Watchdog(settings.watchdog_s, self._on_watchdog)
        self._watchdog_thread = watchdog_thread
        self._executor: Executor = executor or ThreadPoolExecutor(1, thread_name_prefix="uds-perception")
        self._frame: Frame | None = None
        self._next_stream_t = self._next_tick_t = self._next_state_t = math.nan
        self._watching = False
        self._recorder = recorder  # `--record`: what `uds replay` needs to re-run every tick
        self._commands: set[asyncio.Task[None]] = set()
        self._done = asyncio.Event()
        self._new_plan = False  # a tick has made a new plan: the streamer sends it at once
        self._wake: asyncio.Future[None] | None = None  # what the streamer waits on between sends

    # ------------------------------------------------------------------ the flight, top to bottom
    async def run(self, stop: asyncio.Event) -> FlightResult:
        st = self.settings
        self.log.write("start", self.clock(), config=st.config_record,
                       gates=[{"pos_ned_m": p, "yaw_rad": y} for p, y in self.core.pipeline.priors])
        try:
            for what, step, waiting in (
                    ("connect", lambda: self.ap.connect(st.link_url, timeout_s=st.connect_timeout_s),
                     f"waiting for the autopilot on {st.link_url}"),
                    ("health", lambda: self.ap.wait_healthy(timeout_s=st.health_timeout_s),
                     "waiting for the autopilot's position, home and arming checks")):
                self._tell(waiting)
                finished, _ = await unless_stopped(stop, step())
                if not finished:
                    return self._preflight_end(Reason.SHUTDOWN, f"stopped during {what}", exit_code=0)
                self._command_log(what, "ok")  # after health: connected, healthy, models loaded
        except AutopilotError as exc:
            return self._preflight_end(Reason.LINK_LOST, f"{exc}")
        self.service.ready()
        self._tell(f"ready, waiting for the start: {st.start_trigger.describe()}")
        if not await wait_for_start(st.start_trigger, stop, signals=self.signals, autopilot=self.ap,
                                    clock=self.clock):
            return self._preflight_end(Reason.SHUTDOWN, "stopped before the start trigger", exit_code=0)
        self._tell("start: preflight checks, then arming")
        refused = await self._preflight_checks(stop)
        if stop.is_set():
            return self._preflight_end(Reason.SHUTDOWN, "stopped during the preflight checks", exit_code=0)
        if refused is not None:
            return refused
        tel = self.ap.telemetry()
        if not np.all(np.isfinite(tel.pos_ned_m)):
            return self._preflight_end(Reason.TELEMETRY_INVALID, "no valid position before arming")
        here = NedSetpoint(tel.pos_ned_m, _yaw_of(tel.quat_wxyz))
        try:
            await self.ap.arm()
            self._command_log("arm", "ok")
        except AutopilotError as exc:
            left = await self._make_safe_after_refused_start()  # the arm may have landed, its ack lost
            return self._preflight_end(Reason.COMMAND_FAILED, f"arming refused: {exc}{left}")
        if stop.is_set():  # stopped while arming: disarm, never take off
            left = await self._make_safe_after_refused_start()
            return self._preflight_end(Reason.SHUTDOWN, f"stopped while arming{left}", exit_code=3 if left else 0)
        try:
            await self.ap.start_offboard(here)
            self._command_log("offboard", "ok")
        except AutopilotError as exc:
            left = await self._make_safe_after_refused_start(offboard=True)
            return self._preflight_end(Reason.COMMAND_FAILED, f"offboard refused: {exc}{left}")
        self.core.start(self.clock(), self.ap.telemetry())
        now = self.clock()
        return await self.fly(stop, Schedule(now, now, now, None))

    def schedule(self) -> Schedule:
        return Schedule(self._next_stream_t, self._next_tick_t, self._next_state_t, self._frame)

    async def fly(self, stop: asyncio.Event, schedule: Schedule) -> FlightResult:
        """The flight in the air, from `schedule` on (armed, in offboard, the core started): the periodic
        tasks until the mission is done, then their cancellation. `run` calls it after the offboard switch;
        the lock-step simulator calls it to resume a flight it has copied."""
        self._next_stream_t, self._next_tick_t = schedule.next_stream_t_s, schedule.next_tick_t_s
        self._next_state_t, self._frame = schedule.next_state_t_s, schedule.frame
        self.watchdog.arm("streamer")
        if self._watchdog_thread:
            self.watchdog.start()
        streamer = asyncio.create_task(self._streamer(stop), name="uds-streamer")
        tasks = [streamer, asyncio.create_task(self._perception(), name="uds-perception"),
                 asyncio.create_task(self._telemetry_log(), name="uds-telemetry")]
        try:
            await self._supervise(streamer, tasks)
        finally:
            self.watchdog.stop()
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            if self._commands:
                await asyncio.wait(list(self._commands), timeout=self.settings.command_timeout_s + 1.0)
            # A hung inference must not hang the ending: wait for the worker a bounded time.
            if isinstance(self._executor, ThreadPoolExecutor):
                with contextlib.suppress(asyncio.TimeoutError):
                    await asyncio.wait_for(asyncio.get_running_loop().run_in_executor(None, self._executor.shutdown),
                                           EXECUTOR_JOIN_S)
            else:
                self._executor.shutdown()
            if self._recorder is not None:
                self._recorder.close(self.log.path)
        m = self.core.mission
        self.core.end_record(self.clock())
        self.service.status(f"flight ended: {m.phase.value}, {m.reason.value if m.reason else ''} {m.detail}")
        return FlightResult(m.exit_code, m.phase, m.reason, m.detail)

    async def _preflight_checks(self, stop: asyncio.Event) -> FlightResult | None:
        """PX4's failsafe parameters, the vehicle inside the fence (exit 2: the setup is wrong), the link's
        latency and parameters it could not read (exit 3: the link is at fault); None when all pass."""
        st = self.settings
        params: dict[str, float | None] = {}
        unread: list[str] = []  # the link lost the reads (exit 3); a parameter PX4 lacks is a setup problem
        for name in PX4_PARAMS:
            value, lost = None, ""
            for _ in range(PARAM_TRIES):  # a lossy link can lose a read and its retries
                try:
                    finished, value = await unless_stopped(stop, self.ap.get_param(name))
                except AutopilotError as exc:
                    lost = exc.reason
                    continue
                if not finished:
                    return None
                lost = ""
                break
            params[name] = value
            if lost:
                unread.append(f"PX4 parameter {name} could not be read ({lost})")
        end = self.clock() + LATENCY_WAIT_S
        while not math.isfinite(self.ap.telemetry().link_rtt_s) and self.clock() < end and not stop.is_set():
            await asyncio.sleep(0.05)
        tel = self.ap.telemetry()
        setup = px4_param_problems(params, st.px4_offboard_loss_max_s)
        outside = position_problem(self.core.limits.fence, tel.pos_ned_m) \
            if np.all(np.isfinite(tel.pos_ned_m)) else None  # an unknown position is refused at arming
        setup += [outside] if outside is not None else []
        latency = latency_problem(tel.link_rtt_s, st.link_latency_max_s)
        self.log.write("preflight", self.clock(), params=params, link_rtt_s=tel.link_rtt_s,
                       problems=setup + ([latency] if latency else []))
        if unread:  # a link that loses what it is asked: a fault, not a setup to fix
            return self._preflight_end(Reason.PREFLIGHT_REFUSED, "; ".join(unread))
        if setup:
            return self._preflight_end(Reason.PREFLIGHT_REFUSED, "; ".join(setup), exit_code=2)
        if latency is not None:
            return self._preflight_end(Reason.PREFLIGHT_REFUSED, latency)
        return None

    async def _supervise(self, streamer: asyncio.Task[None], tasks: list[asyncio.Task[None]]) -> None:
        """Wait for the flight to end. A task that fails is reported to the mission (hold, then land); a
        streamer that fails is replaced by the emergency landing."""
        done_wait = asyncio.create_task(self._done.wait())
        pending: set[asyncio.Task[Any]] = set(tasks)
        try:
            while not self._done.is_set():
                finished, _ = await asyncio.wait(pending | {done_wait}, return_when=asyncio.FIRST_COMPLETED)
                for task in finished - {done_wait}:
                    pending.discard(task)
                    exc = None if task.cancelled() else task.exception()
                    if exc is None and task is streamer and self._done.is_set():
                        continue
                    what = f"{task.get_name()} failed: {type(exc).__name__}: {_first_line(exc)}" if exc \
                        else f"{task.get_name()} ended"
                    self.core.report_fault(what)
                    self.log.write("safety", self.clock(), event="internal_fault", detail=what)
                    if task is streamer:
                        await self._emergency_landing(what)
                    elif task.get_name() == "uds-perception":
                        self.watchdog.disarm("perception")  # the fault is known: hold and land, no trip
        finally:
            done_wait.cancel()

    async def _emergency_landing(self, why: str) -> None:
        """The streamer is gone: `emergency_landing` lands the vehicle through the autopilot alone."""
        self.watchdog.disarm("streamer")  # HOLD is asked for there; the watchdog must not ask again mid-landing
        await emergency_landing(self.ap, self.core, self.clock, self.settings.command_timeout_s,
                                self._command_log, why)
        self._done.set()

    async def _make_safe_after_refused_start(self, offboard: bool = False) -> str:
        """Leave the vehicle disarmed, and out of offboard, after a refused start. On a lossy link a command
        can take effect while its acknowledgement is lost, so a "refused" arm may have armed and a "refused"
        offboard switch may have switched: retry each until the autopilot confirms or telemetry agrees, and
        say what is left if neither does."""
        left: list[str] = []
        if not await self._until_settled("disarm", self.ap.disarm, lambda tel: not tel.armed):
            left.append(f"the vehicle is still ARMED after {START_SAFE_TRIES} disarm attempts")
        # Leaving offboard also ends the setpoint stream the offboard start began; a disarmed vehicle left in
        # OFFBOARD would take the next stream it hears as commands.
        if offboard and not await self._until_settled("stop_offboard", self.ap.stop_offboard,
                                                      lambda tel: tel.flight_mode is not FlightMode.OFFBOARD):
            left.append(f"the vehicle is still in OFFBOARD after {START_SAFE_TRIES} attempts to leave it")
        if not left:
            return ""
        detail = "; ".join(left)
        self.log.write("safety", self.clock(), event="unsafe_after_refused_start", detail=detail)
        return f"; {detail}"

    async def _until_settled(self, command: str, call: Callable[[], Awaitable[None]],
                             settled: Callable[[VehicleTelemetry], bool]) -> bool:
        """Run `call` until the autopilot confirms it, or until it fails while telemetry shows `settled` for
        a whole heartbeat period (a command that did land shows at the next heartbeat); at most
        START_SAFE_TRIES attempts. Returns whether the vehicle ended settled."""
        for _ in range(START_SAFE_TRIES):
            try:
                await call()
                self._command_log(command, "ok")
                return True
            except AutopilotError as exc:
                self._command_log(command, f"failed: {exc}")
            end = self.clock() + STATE_SETTLE_S
            while settled(self.ap.telemetry()) and self.clock() < end:
                await asyncio.sleep(0.05)
            if settled(self.ap.telemetry()):
                return True
        return settled(self.ap.telemetry())

    def _tell(self, text: str) -> None:
        """What the program is doing or waiting for: to the service manager, and as a `status` record
        (which the pilot's announcer, listening to the log, sends to the ground station)."""
        self.service.status(text)
        self.log.write("status", self.clock(), text=text)

    def healthy(self) -> bool:
        """Whether the program still runs as it should: its own watchdog (streamer, perception) has not
        tripped. The service manager's watchdog pings depend on it."""
        return not self.watchdog.tripped

    def _preflight_end(self, reason: Reason, detail: str, exit_code: int = 3) -> FlightResult:
        self.service.status(f"not flown: {detail}")
        self.log.write("end", self.clock(), phase=Phase.PREFLIGHT, reason=reason, detail=detail,
                       exit_code=exit_code, ticks=0)
        return FlightResult(exit_code, Phase.PREFLIGHT, reason, detail)

    def _command_log(self, command: str, result: str) -> None:
        self.log.write("command", self.clock(), command=command, result=result)

    # ------------------------------------------------------------------ the watchdog (its own thread)
    def _on_watchdog(self, channel: str) -> None:
        # HOLD first: the log may sit on a slow disk. request_hold may raise; the watchdog then calls this
        # again next period. A pilot's mode (as last seen) is left alone.
        mode = self.ap.telemetry().flight_mode
        try:
            if mode not in PILOT_MODES:
                self.ap.request_hold()
        finally:
            self.log.write("safety", self.clock(), event="watchdog", channel=channel,
                           detail=f"{channel} silent for more than {self.settings.watchdog_s} s: "
                                  + ("HOLD requested" if mode not in PILOT_MODES else f"{mode}: left to the pilot"))

    # ------------------------------------------------------------------ 50 Hz
    async def _streamer(self, stop: asyncio.Event) -> None:
        period = 1.0 / self.settings.setpoint_hz
        errors = 0
        while True:
            delay = self._next_stream_t - self.clock()
            if delay > DUE_TOL_S and not self._new_plan:
                await self._sleep_unless_new_plan(delay)
            else:
                await asyncio.sleep(0)  # late: still let the other tasks run
            self._new_plan = False
            try:
                self._stream_step(stop)
                errors = 0
            except Exception as exc:  # noqa: BLE001 - a failed step holds and lands; repeated, the task fails
                errors += 1
                self.core.report_fault(f"streamer step failed: {type(exc).__name__}: {_first_line(exc)}")
                if errors >= STREAMER_ERRORS_MAX:
                    raise
            if self.core.mission.done:
                self._done.set()
                return
            if self.clock() >= self._next_stream_t - DUE_TOL_S:  # the scheduled send, not one for a new plan
                self._next_stream_t += period
            if self._next_stream_t < self.clock() - period:  # late by more than a period: don't burst
                self._next_stream_t = self.clock()

    async def _sleep_unless_new_plan(self, delay_s: float) -> None:
        # A future and a timer: cheaper than wait_for on an Event, at 50 Hz.
        loop = asyncio.get_running_loop()
        self._wake = wake = loop.create_future()
        timer = loop.call_later(delay_s, lambda: None if wake.done() else wake.set_result(None))
        try:
            await wake
        finally:
            timer.cancel()
            self._wake = None

    def _stream_step(self, stop: asyncio.Event) -> None:
        now = self.clock()
        tel = self.ap.telemetry()
        if self._recorder is not None:
            self._recorder.step(now, tel)
        ctl = self.core.control(now, tel, self.watchdog.tripped, stop.is_set())
        if ctl.command is Command.STREAM and ctl.setpoint is not None:
            sp = ctl.setpoint
            try:
                self.ap.set_position_velocity_acceleration_ned(sp.pos_ned_m, sp.vel_ned_m_s, sp.acc_ned_m_s2,
                                                               sp.yaw_rad)
                if self._on_setpoint is not None:
                    self._on_setpoint(now)
            except AutopilotError as exc:
                self.log.write("safety", now, event="setpoint_refused", detail=str(exc))
        elif ctl.command in (Command.HOLD, Command.LAND, Command.DISARM):
            self._spawn_command(ctl.command)
        self.watchdog.kick("streamer")

    def _spawn_command(self, command: Command) -> None:
        calls: dict[Command, Callable[[], Awaitable[None]]] = {
            Command.HOLD: self.ap.hold, Command.LAND: self.ap.land, Command.DISARM: self.ap.disarm}
        call = calls[command]

        async def run() -> None:
            try:
                await call()
                self._command_log(command.value, "ok")
            except AutopilotError as exc:
                self._command_log(command.value, f"failed: {exc}")
                self.core.mission.command_failed(self.clock(), command, str(exc))

        task = asyncio.create_task(run(), name=f"uds-{command.value}")
        self._commands.add(task)
        task.add_done_callback(self._commands.discard)

    # ------------------------------------------------------------------ 15 Hz
    def _tick_job(self, now: float) -> None:
        # Plan on a frame that has just arrived: the tick and camera clocks keep a fixed phase, so without this
        # every tick of a flight would start on a frame up to one frame period (33 ms at 30 Hz) old. A frame
        # older than FRESH_FRAME_S is replaced by the next one if it comes within a frame period.
        frame = self.camera.read_latest()
        period = 1.0 / self.settings.camera_fps
        if frame is None or self.clock() - frame.t_s > FRESH_FRAME_S:
            frame = self.camera.wait_latest(1.2 * period) or frame
        now = self.clock()
        if frame is not None:
            self._frame = frame
        f, tel = self._frame, self.ap.telemetry()
        if self._recorder is not None:
            self._recorder.tick(now, self.core.phase.value, f, tel)
        out = self.core.perception_tick(now, None if f is None else f.image_rgb, math.nan if f is None else f.t_s,
                                        -1 if f is None else f.seq, tel, None if f is None else f.native_hw)
        if out is not None and self._on_tick is not None:
            self._on_tick(now, out)

    async def _perception(self) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / self.settings.tick_hz
        while True:
            await asyncio.sleep(max(0.0, self._next_tick_t - self.clock()))
            racing = self.core.phase in (Phase.RACE, Phase.FINISH)
            if racing and not self._watching:
                self.watchdog.arm("perception")
            elif not racing and self._watching:
                self.watchdog.disarm("perception")
            self._watching = racing
            if racing:
                await loop.run_in_executor(self._executor, self._tick_job, self.clock())
                self.watchdog.kick("perception")
                self._new_plan = True  # the streamer sends the new plan now, not at its next slot
                if self._wake is not None and not self._wake.done():
                    self._wake.set_result(None)
            self._next_tick_t += period
            if self._next_tick_t < self.clock():  # a late tick is dropped, never queued
                self._next_tick_t = self.clock()

    # ------------------------------------------------------------------ 10 Hz
    async def _telemetry_log(self) -> None:
        said = ""
        while True:
            await asyncio.sleep(max(0.0, self._next_state_t - self.clock()))
            self._next_state_t = max(self._next_state_t + STATE_LOG_PERIOD_S, self.clock())
            doing = self._doing()
            if doing != said:
                self.service.status(doing)
                said = doing
            tel = self.ap.telemetry()
            self.log.write("state", self.clock(), pos_ned_m=tel.pos_ned_m, vel_ned_m_s=tel.vel_ned_m_s,
                           quat_wxyz=tel.quat_wxyz, mode=tel.flight_mode, armed=tel.armed,
                           landed=tel.landed_state, battery_pct=tel.battery_pct, connected=tel.connected,
                           phase=self.core.phase)


    def _doing(self) -> str:
        m, pipe = self.core.mission, self.core.pipeline
        if m.phase is Phase.RACE:
            return f"racing: gate {min(pipe.target + 1, len(pipe.priors))} of {len(pipe.priors)}"
        why = f" ({m.reason.value}{': ' + m.detail if m.detail else ''})" if m.reason is not None else ""
        return f"{m.phase.value}{why}"


def _first_line(exc: BaseException | None) -> str:
    text = str(exc) if exc is not None else ""
    return text.splitlines()[0][:200] if text else ""


def _yaw_of(quat_wxyz: Any) -> float:
    w, x, y, z = (float(v) for v in quat_wxyz)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return yaw if math.isfinite(yaw) else 0.0
