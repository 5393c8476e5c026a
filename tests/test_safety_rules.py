"""The pure safety rules behind the flight program, one table per class: freshness of telemetry and frames,
preflight checks (PX4's failsafe parameters, fences, latency), the log that cannot be written, the
watchdog thread that cannot die, and the process's signals."""

from __future__ import annotations

import asyncio
import io
import math
import signal
import threading
import time
from typing import Any

import numpy as np
import pytest

from app.core.freshness import FrameFreshness, FreshnessRules, TelemetryFreshness
from app.core.safety import box_fence, course_fence, cylinder_fence
from app.flight.flight_log import FlightLog
from app.flight.preflight import fence_problems, latency_problem, position_problem, px4_param_problems
from app.flight.signals import IGNORED_SIGNALS, SHUTDOWN_SIGNALS, Signals, StartTrigger, wait_for_start
from app.flight.watchdog import Watchdog

RULES = FreshnessRules(frozen_s=0.5, max_age_s=0.25)
HOVER = np.array([0.0, 0.0, -2.0])
FAST = np.array([4.0, 0.0, 0.0])


def run_telemetry(samples: list[dict[str, Any]], dt: float = 0.02) -> list[str | None]:
    """Feed `samples` (each a dict of check()'s keyword arguments, t_s filled in) at `dt` spacing."""
    mon = TelemetryFreshness(RULES)
    out = []
    for k, s in enumerate(samples):
        args = {"pos_ned_m": HOVER, "vel_ned_m_s": np.zeros(3), "in_air": True, "autopilot_t_s": math.nan,
                "sample_age_s": math.nan, "cmd_pos_ned_m": HOVER, "cmd_vel_ned_m_s": np.zeros(3), **s}
        out.append(mon.check(k * dt, **args))
    return out


def moving(k: int, **kw: Any) -> dict[str, Any]:
    return {"pos_ned_m": HOVER + FAST * 0.02 * k, "vel_ned_m_s": FAST, "autopilot_t_s": 10.0 + 0.02 * k, **kw}


TELEMETRY = [  # (case, samples, stale at the end?)
    ("moving, fresh", [moving(k, sample_age_s=0.01) for k in range(60)], False),
    ("hovering on target, values repeat", [{"autopilot_t_s": 10 + 0.02 * k} for k in range(60)], False),
    ("values frozen while flying fast", [moving(min(k, 10)) | {"autopilot_t_s": 10 + 0.02 * k}
                                         for k in range(60)], True),
    ("values frozen, commanded away", [{"autopilot_t_s": 10 + 0.02 * k, "cmd_pos_ned_m": HOVER + 3.0}
                                       for k in range(60)], True),
    ("values frozen on the ground, commanded up", [{"autopilot_t_s": 10 + 0.02 * k, "in_air": False,
                                                    "cmd_pos_ned_m": HOVER - 2.0} for k in range(60)], False),
    ("timestamps stop", [moving(k) | {"autopilot_t_s": 10.0 + 0.02 * min(k, 10)} for k in range(60)], True),
    ("a reordered sample a few ms old", [moving(k) for k in range(30)] + [moving(28)]
     + [moving(k) for k in range(31, 40)], False),
    ("nothing arrives (the link-loss rule's case)", [{"autopilot_t_s": 10.0, "arrival_t_s": 0.0}
                                                     for _ in range(60)], False),
    ("too old", [moving(k, sample_age_s=0.4) for k in range(3)], True),
    ("age unknown", [moving(k) for k in range(60)], False),
]


@pytest.mark.parametrize(("case", "samples", "stale"), TELEMETRY, ids=[c[0] for c in TELEMETRY])
def test_telemetry_freshness(case: str, samples: list[dict[str, Any]], stale: bool) -> None:
    assert (run_telemetry(samples)[-1] is not None) is stale


def test_timestamps_that_go_backwards_are_stale() -> None:
    out = run_telemetry([moving(0), moving(1), moving(2) | {"autopilot_t_s": 1.0}])
    assert out[-1] is not None and "backwards" in out[-1]


def frame(value: int, shape: tuple[int, ...] = (200, 200, 3), dtype: Any = np.uint8) -> np.ndarray:
    img = np.random.default_rng(value).integers(0, 255, shape).astype(dtype)
    return img


FRAMES = [  # (case, [(image, t_s, seq, native_hw)], problem with the last one?)
    ("new frames", [(frame(1), 0.0, 1, None), (frame(2), 0.033, 2, None)], False),
    ("the same frame object again (no newer one)", [(frame(1), 0.0, 1, None), (frame(1), 0.0, 1, None)], False),
    ("same pixels, new timestamp", [(frame(1), 0.0, 1, None), (frame(1), 0.033, 2, None)], True),
    ("timestamp goes back", [(frame(1), 1.0, 1, None), (frame(2), 0.5, 2, None)], True),
    ("wrong shape", [(frame(1, (100, 200, 3)), 0.0, 1, None)], True),
    ("wrong dtype", [(frame(1, dtype=np.float32), 0.0, 1, None)], True),
    ("1x1 capture stretched", [(frame(1), 0.0, 1, (1, 1))], True),
    ("a 640x480 capture", [(frame(1), 0.0, 1, (480, 640))], False),
    ("no timestamp", [(frame(1), math.nan, 1, None)], True),
]


@pytest.mark.parametrize(("case", "frames", "bad"), FRAMES, ids=[c[0] for c in FRAMES])
def test_frame_freshness(case: str, frames: list[Any], bad: bool) -> None:
    mon = FrameFreshness(RULES)
    problems = [mon.check(*f)[0] for f in frames]
    assert (problems[-1] is not None) is bad, problems


def test_a_repeated_frame_keeps_the_age_of_its_first_appearance() -> None:
    mon = FrameFreshness(RULES)
    img = frame(3)
    assert mon.check(img, 1.0, 1) == (None, 1.0)
    problem, first = mon.check(img, 1.5, 2)
    assert problem is not None and first == 1.0


# ---------------------------------------------------------------------------- preflight

PARAMS = [  # (case, values, words in the problem, or "" for none)
    ("PX4 defaults", {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0.0}, ""),
    ("land", {"COM_OF_LOSS_T": 0.5, "COM_OBL_RC_ACT": 4.0}, ""),
    ("hold", {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 5.0}, ""),
    ("timeout too long", {"COM_OF_LOSS_T": 60.0, "COM_OBL_RC_ACT": 5.0}, "COM_OF_LOSS_T = 60"),
    ("timeout zero", {"COM_OF_LOSS_T": 0.0, "COM_OBL_RC_ACT": 5.0}, "COM_OF_LOSS_T = 0"),
    ("timeout missing", {"COM_OF_LOSS_T": None, "COM_OBL_RC_ACT": 5.0}, "no parameter COM_OF_LOSS_T"),
    ("at the bound, read as float32", {"COM_OF_LOSS_T": 1.0000000119, "COM_OBL_RC_ACT": 5.0}, ""),
    ("return", {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 3.0}, "Return"),
    ("terminate", {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 6.0}, "Terminate"),
    ("disarm", {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 7.0}, "Disarm"),
    ("manual", {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 2.0}, "Manual"),
    ("unknown action", {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 42.0}, "unknown"),
    ("action missing", {"COM_OF_LOSS_T": 1.0}, "no parameter COM_OBL_RC_ACT"),
]


@pytest.mark.parametrize(("case", "values", "words"), PARAMS, ids=[c[0] for c in PARAMS])
def test_px4_failsafe_parameters(case: str, values: dict[str, float | None], words: str) -> None:
    problems = px4_param_problems(values, max_loss_s=1.0)
    assert (problems == []) is (words == "")
    assert all("\n" not in p for p in problems) and (not words or words in " ".join(problems))


GATES = [(np.array([6.0, 0.0, -2.0]), 0.0), (np.array([11.0, 3.0, -2.5]), 0.96)]
START = np.zeros(3)
FENCES = [  # (case, fence, words in the first problem, or "")
    ("the course's own box", course_fence(np.array([g for g, _ in GATES] + [START]), 5.0), ""),
    ("a roomy box", box_fence((-10.0, 30.0), (-10.0, 30.0), 10.0), ""),
    ("a roomy cylinder", cylinder_fence(30.0, 10.0), ""),
    ("a box that excludes home", box_fence((3.0, 30.0), (-10.0, 30.0), 10.0), "take-off"),
    ("a ceiling below the gates", box_fence((-10.0, 30.0), (-10.0, 30.0), 1.5), "climb"),
    ("a 1 m cylinder", cylinder_fence(1.0, 10.0), "gate 1"),
    ("a box ending at the last gate", box_fence((-10.0, 11.5), (-10.0, 30.0), 10.0), "beyond the last gate"),
]


@pytest.mark.parametrize(("case", "fence", "words"), FENCES, ids=[c[0] for c in FENCES])
def test_fences_that_cannot_hold(case: str, fence: Any, words: str) -> None:
    problems = fence_problems(fence, START, GATES, confirm_beyond_m=1.5)
    assert (problems == []) is (words == ""), problems
    assert not words or words in problems[0]


def test_the_vehicle_must_stand_inside_the_fence() -> None:
    fence = box_fence((-10.0, 30.0), (-10.0, 30.0), 10.0)
    assert position_problem(fence, np.array([0.0, 0.0, 0.0])) is None
    assert "outside" in str(position_problem(fence, np.array([-20.0, 0.0, 0.0])))
    assert "not known" in str(position_problem(fence, np.array([math.nan, 0.0, 0.0])))


@pytest.mark.parametrize(("rtt_s", "bad"), [(0.002, False), (0.19, False), (0.8, True), (math.nan, True)])
def test_latency(rtt_s: float, bad: bool) -> None:
    assert (latency_problem(rtt_s, max_one_way_s=0.1) is not None) is bad


# ---------------------------------------------------------------------------- the log, the watchdog

class FullDisk(io.StringIO):
    def __init__(self, room: int) -> None:
        super().__init__()
        self.room = room

    def write(self, text: str) -> int:
        if self.tell() + len(text) > self.room:
            raise OSError(28, "No space left on device")
        return super().write(text)


def test_a_log_that_cannot_be_written_degrades_to_stderr(tmp_path: Any, capsys: pytest.CaptureFixture[str]) -> None:
    log = FlightLog(tmp_path / "f.jsonl")
    log._file = FullDisk(300)  # the real file is replaced by one on a disk with 300 bytes left
    log.write("start", 0.0, config={"a": 1})
    assert not log.failed
    for k in range(20):
        log.write("tick", 0.1 * k, pose=[1.0, 2.0, 3.0, 4.0])
    log.write("mission", 3.0, to="hold", reason="log_failed")
    log.write("end", 4.0, exit_code=3)
    log.close()
    err = capsys.readouterr().err.splitlines()
    assert log.failed and "No space left on device" in (log.failure or "")
    assert err[0].startswith("uds: flight log cannot be written")
    assert any('"kind":"mission"' in line for line in err) and any('"kind":"end"' in line for line in err)
    assert not any('"kind":"tick"' in line for line in err) and log.dropped > 0


def test_the_watchdog_thread_survives_a_callback_that_raises() -> None:
    calls: list[float] = []

    def on_trip(channel: str) -> None:
        calls.append(time.monotonic())
        if len(calls) < 3:
            raise OSError("log or link failed")

    dog = Watchdog(0.05, on_trip, period_s=0.01).start()
    dog.arm("streamer")
    deadline = time.monotonic() + 5.0
    while len(calls) < 3 and time.monotonic() < deadline:
        time.sleep(0.01)
    alive = dog._thread is not None and dog._thread.is_alive()
    dog.stop()
    assert len(calls) == 3 and alive and dog.errors == 2  # retried until the HOLD request went out


# ---------------------------------------------------------------------------- signals

@pytest.mark.parametrize("sig", SHUTDOWN_SIGNALS + IGNORED_SIGNALS, ids=lambda s: s.name)
def test_every_handled_signal_stops_or_is_ignored(sig: signal.Signals) -> None:
    async def main() -> tuple[bool, list[dict[str, Any]]]:
        stop = asyncio.Event()
        log = FlightLog(None)
        sigs = Signals(stop, log)
        sigs.install(asyncio.get_running_loop())
        try:
            signal.raise_signal(sig)  # the process must survive every one of them
            await asyncio.sleep(0.05)
        finally:
            sigs.uninstall(asyncio.get_running_loop())
        return stop.is_set(), log.records

    assert threading.current_thread() is threading.main_thread()
    stopped, records = asyncio.run(main())
    assert stopped is (sig in SHUTDOWN_SIGNALS)
    assert records[-1]["signal"] == sig.name


def test_sigusr1_starts_only_while_the_start_waits_for_it() -> None:
    async def main() -> tuple[bool, list[str]]:
        stop = asyncio.Event()
        log = FlightLog(None)
        sigs = Signals(stop, log)
        sigs.install(asyncio.get_running_loop())
        try:
            signal.raise_signal(signal.SIGUSR1)  # before the wait: ignored
            await asyncio.sleep(0.02)
            asyncio.get_running_loop().call_later(0.1, signal.raise_signal, signal.SIGUSR1)
            started = await asyncio.wait_for(wait_for_start(StartTrigger.parse("sigusr1"), stop, signals=sigs), 5.0)
            signal.raise_signal(signal.SIGUSR1)  # after the start: ignored again
            await asyncio.sleep(0.02)
        finally:
            sigs.uninstall(asyncio.get_running_loop())
        return started, [r["event"] for r in log.records]

    started, events = asyncio.run(main())
    assert started and events == ["signal_ignored", "signal", "signal_ignored"]
