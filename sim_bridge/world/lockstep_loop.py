"""The flight program (`app.flight.program.Flight`) flown on the lock-step simulator's clock.

`Flight` is the same object that flies the drone: the same start (connect, health, preflight checks, arm,
offboard), the same 15 Hz perception tick, 50 Hz setpoint stream and mission commands, the same supervision.
Only three things are chosen differently here:

- the event loop's clock is the simulator's: when every task waits, the loop advances the simulation to the
  next timer instead of sleeping (`LockstepLoop`), so a flight runs as fast as the CPU allows and is
  deterministic per seed;
- inference runs inline (`InlineExecutor`), and there is no watchdog thread (nothing stalls in lock-step);
- the autopilot and the camera are the simulator's (`LockstepAutopilot`, `LockstepCamera`): the program sees
  the vehicle only as PX4 reports it.

A `LockstepFlight` can be paused between events (`run_until`) and copied (`branch`): the copy resumes the
flight in the air from the same state and schedule, in its own loop. That is how the label rollouts and the
oracle try every strategy from one state.
"""

from __future__ import annotations

import asyncio
import copy
import selectors
from collections import deque
from collections.abc import Callable
from concurrent.futures import Executor, Future
from typing import Any

from app.core.pipeline import Selector, TickOutput
from app.flight.assemble import flight_settings
from app.flight.config import FlyConfig
from app.flight.flight_core import FlightCore
from app.flight.flight_log import FlightLog
from app.flight.program import Flight, FlightResult, FlightSettings, Schedule
from app.flight.recorder import FlightRecorder
from firmware_interface.camera import Frame
from sim_bridge.world.lockstep import LockstepAutopilot, LockstepSim

Predicate = Callable[[], bool]


class InlineExecutor(Executor):
    """Runs each job at once, on the caller's thread (the lock-step loop's inference)."""

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future[Any]:
        fut: Future[Any] = Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - handed to the awaiting task, as a thread pool would
            fut.set_exception(exc)
        return fut


class _SimSelector(selectors.BaseSelector):
    """A selector whose idle wait advances the simulation instead of sleeping. Real file descriptors (the
    loop's self-pipe) are still polled, without blocking."""

    def __init__(self, sim: LockstepSim) -> None:
        self.sim = sim
        self.real = selectors.DefaultSelector()
        self.loop: asyncio.AbstractEventLoop | None = None
        self.pause: Predicate | None = None

    def register(self, fileobj: Any, events: int, data: Any = None) -> selectors.SelectorKey:
        return self.real.register(fileobj, events, data)

    def unregister(self, fileobj: Any) -> selectors.SelectorKey:
        return self.real.unregister(fileobj)

    def modify(self, fileobj: Any, events: int, data: Any = None) -> selectors.SelectorKey:
        return self.real.modify(fileobj, events, data)

    def get_map(self) -> Any:
        return self.real.get_map()

    def close(self) -> None:
        self.real.close()

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        events = self.real.select(0)
        if events or timeout == 0:
            return events
        assert self.loop is not None
        if self.pause is not None and self.pause():
            self.loop.stop()
            return []
        if timeout is None:
            raise RuntimeError("lock-step flight: every task waits on something other than time")
        # Step past the timer by half a physics tick: with the loop's clock half a tick ahead of the
        # vehicle, a timer fires on the physics tick nearest to it.
        self.sim.step(timeout + self.sim.vehicle.dt_s)
        return []


class LockstepLoop(asyncio.SelectorEventLoop):
    """An asyncio loop on the simulator's clock (half a physics tick ahead of the vehicle's time, so that
    an event is due on the physics tick nearest to it)."""

    def __init__(self, sim: LockstepSim) -> None:
        self._sim_selector = _SimSelector(sim)
        super().__init__(self._sim_selector)
        self._sim_selector.loop = self
        self.sim = sim
        self._half_tick_s = 0.5 * sim.vehicle.dt_s

    def time(self) -> float:
        return self.sim.t_s + self._half_tick_s

    def run_until(self, task: asyncio.Future[Any], pause: Predicate | None = None) -> None:
        """Run until `task` is done, or until `pause()` holds while every task waits (checked before each
        step of the simulation: at least at the 50 Hz setpoint rate while flying)."""
        if task.done():
            return
        self._sim_selector.pause = pause

        def stop(_: asyncio.Future[Any]) -> None:
            self.stop()

        task.add_done_callback(stop)
        try:
            self.run_forever()
        finally:
            task.remove_done_callback(stop)
            self._sim_selector.pause = None


class LockstepCamera:
    """`firmware_interface.camera.FrameSource` over the simulator's camera: the newest rendered frame, once."""

    def __init__(self, sim: LockstepSim, last_seq: int = -1) -> None:
        self.sim = sim
        self.last_seq = last_seq

    def open(self) -> None:
        return None

    def read_latest(self) -> Frame | None:
        f = self.sim.latest_frame()
        if f is None or f.seq == self.last_seq:
            return None
        self.last_seq = f.seq
        return Frame(f.image_rgb, f.t_s, f.seq)

    def wait_latest(self, timeout_s: float) -> Frame | None:
        return self.read_latest()  # nothing arrives while the simulation stands still

    def close(self) -> None:
        return None


class LockstepFlight:
    """One `Flight` on a `LockstepSim`, in its own `LockstepLoop`: started with `start` (the whole flight
    from connect) or made by `branch` (a copy, resumed in the air)."""

    def __init__(self, sim: LockstepSim, cfg: FlyConfig, core: FlightCore,
                 on_tick: Callable[[float, TickOutput], None] | None = None, camera_seq: int = -1,
                 settings: FlightSettings | None = None, recorder: FlightRecorder | None = None) -> None:
        self.sim = sim
        self.cfg = cfg
        self.core = core
        self.loop = LockstepLoop(sim)
        self.camera = LockstepCamera(sim, camera_seq)
        self.flight = Flight(settings or flight_settings(cfg), LockstepAutopilot(sim), self.camera, core, core.log,
                             clock=self.loop.time,
                             executor=InlineExecutor(), watchdog_thread=False, on_tick=on_tick, recorder=recorder)
        self.stop = asyncio.Event()
        self.task: asyncio.Task[FlightResult] | None = None

    def start(self) -> LockstepFlight:
        self.task = self.loop.create_task(self.flight.run(self.stop))
        return self

    def resume(self, schedule: Schedule) -> LockstepFlight:
        self.task = self.loop.create_task(self.flight.fly(self.stop, schedule))
        return self

    @property
    def done(self) -> bool:
        return self.task is not None and self.task.done()

    def run_until(self, pause: Predicate | None = None) -> None:
        assert self.task is not None, "start or resume the flight first"
        self.loop.run_until(self.task, pause)

    def result(self) -> FlightResult | None:
        if self.task is None or not self.task.done() or self.task.cancelled():
            return None
        return self.task.result()

    def branch(self, selector: Selector | None = None, on_tick: Callable[[float, TickOutput], None] | None = None,
               noise_draw: int = 0) -> LockstepFlight:
        """A copy of this paused flight, resumed in the air (same vehicle, pipeline, mission, schedule), that
        logs nothing. It shares the read-only parts: the networks, the renderer, the noise schedule. The
        networks' ring buffer is one object: restore it (`perception.restore`) before running either flight.
        `selector` replaces the copy's; `noise_draw` > 0 gives its camera another sensor-noise draw."""
        sim, core = self.sim, self.core
        perception = core.pipeline.perception
        inner = getattr(perception, "inner", perception)
        memo: dict[int, Any] = {id(inner): inner, id(sim.cfg): sim.cfg, id(self.cfg): self.cfg,
                                id(core.log): FlightLog(None, discard=True),
                                id(core.frame_to_setpoint_s): deque(maxlen=core.frame_to_setpoint_s.maxlen)}
        if selector is not None:
            memo[id(core.pipeline.selector)] = selector
        cam = sim.camera
        if cam is not None:
            memo.update({id(cam.renderer): cam.renderer, id(cam.schedule): cam.schedule})
        schedule = self.flight.schedule()
        sim_c, core_c, frame_c = copy.deepcopy((sim, core, schedule.frame), memo)
        if noise_draw > 0 and sim_c.camera is not None:
            sim_c.camera.seed = int(sim_c.camera.seed) * 64 + noise_draw  # another draw, same episodes
        twin = LockstepFlight(sim_c, self.cfg, core_c, on_tick, self.camera.last_seq, self.flight.settings)
        return twin.resume(Schedule(schedule.next_stream_t_s, schedule.next_tick_t_s, schedule.next_state_t_s,
                                    frame_c))

    def close(self) -> None:
        """Cancel the flight if it still runs, close the loop, and raise what the flight raised."""
        if self.task is not None and not self.task.done():
            self.task.cancel()
            self.loop.run_until(self.task)
        failed = self.task.exception() if self.task is not None and not self.task.cancelled() else None
        self.loop.close()
        if failed is not None:  # a flight that raised is a bug, in a branch as in the race: never hidden
            raise failed

