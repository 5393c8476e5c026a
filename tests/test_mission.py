"""The mission machine: every safety rule, one table row each, on a synthetic clock."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from app.core.mission import Command, Mission, MissionInputs, MissionRules, Phase, Reason
from app.core.modes import FlightMode

RULES = MissionRules(climb_timeout_s=8.0, time_limit_s=60.0, finish_hover_s=1.0, land_timeout_s=20.0,
                     hold_before_land_s=2.0, link_loss_s=1.0, land_after_loss_s=3.0, battery_land_pct=20.0,
                     disarm_after_s=3.0)


def ok(t: float, **kw: object) -> MissionInputs:
    base = MissionInputs(t_s=t, connected=True, telemetry_age_s=0.02, telemetry_finite=True, armed=True,
                         flight_mode=FlightMode.OFFBOARD, battery_pct=90.0, in_fence=True, climb_reached=False,
                         course_done=False, frame_age_s=0.03, perception_age_s=0.07)
    return replace(base, **kw)  # type: ignore[arg-type]


def racing(t0: float = 0.0) -> Mission:
    m = Mission(RULES)
    m.start(t0)
    assert m.update(ok(t0 + 0.1, climb_reached=True)) is Command.STREAM
    assert m.phase is Phase.RACE
    return m


def test_preflight_commands_nothing() -> None:
    m = Mission(RULES)
    assert m.update(ok(0.0)) is Command.NONE
    assert m.phase is Phase.PREFLIGHT


def test_clean_course_ends_landed_with_exit_0() -> None:
    m = racing()
    assert m.update(ok(5.0)) is Command.STREAM
    assert m.update(ok(6.0, course_done=True)) is Command.STREAM
    assert m.phase is Phase.FINISH
    assert m.update(ok(6.5)) is Command.STREAM
    assert m.update(ok(7.1)) is Command.LAND
    assert m.phase is Phase.LANDING
    # still OFFBOARD until the LAND shows: stream a fresh hover target, never a stale one
    assert m.update(ok(7.15)) is Command.STREAM
    assert m.update(ok(7.2, flight_mode=FlightMode.LAND)) is Command.NONE
    assert m.update(ok(12.0, flight_mode=FlightMode.LAND, armed=False)) is Command.NONE
    assert m.phase is Phase.LANDED and m.done
    assert m.reason is Reason.COURSE_DONE and m.exit_code == 0


def test_climb_timeout_starts_the_race_anyway() -> None:
    m = Mission(RULES)
    m.start(0.0)
    m.update(ok(7.9))
    assert m.phase is Phase.CLIMB
    m.update(ok(8.1))
    assert m.phase is Phase.RACE


# (inputs that break a rule while racing, the phase it leads to, the reason, the command)
FAULTS = [
    ({"connected": False}, Phase.ABORTED, Reason.LINK_LOST, Command.STOP),
    ({"telemetry_age_s": 1.5}, Phase.ABORTED, Reason.LINK_LOST, Command.STOP),
    ({"armed": False}, Phase.ABORTED, Reason.DISARMED, Command.STOP),
    ({"watchdog_tripped": True}, Phase.HOLD, Reason.WATCHDOG, Command.HOLD),
    ({"flight_mode": FlightMode.POSCTL}, Phase.ABORTED, Reason.TAKEOVER, Command.STOP),
    ({"flight_mode": FlightMode.HOLD}, Phase.ABORTED, Reason.TAKEOVER, Command.STOP),
    ({"shutdown": True}, Phase.HOLD, Reason.SHUTDOWN, Command.HOLD),
    ({"battery_pct": 15.0}, Phase.LANDING, Reason.LOW_BATTERY, Command.LAND),
    ({"in_fence": False}, Phase.HOLD, Reason.GEOFENCE, Command.HOLD),
    ({"frame_age_s": 3.5}, Phase.HOLD, Reason.CAMERA_LOST, Command.HOLD),
    ({"perception_age_s": 3.5}, Phase.HOLD, Reason.PERCEPTION_LOST, Command.HOLD),
]


@pytest.mark.parametrize(("change", "phase", "reason", "command"), FAULTS,
                         ids=[f[2].value + "-" + next(iter(f[0])) for f in FAULTS])
def test_each_rule_while_racing(change: dict[str, object], phase: Phase, reason: Reason, command: Command) -> None:
    m = racing()
    assert m.update(ok(2.0, **change)) is command
    assert m.phase is phase and m.reason is reason


def test_non_finite_telemetry_holds_only_when_it_persists() -> None:
    m = racing()
    assert m.update(ok(2.0, telemetry_finite=False)) is Command.STREAM
    assert m.update(ok(2.9, telemetry_finite=False)) is Command.STREAM
    assert m.update(ok(3.1, telemetry_finite=False)) is Command.HOLD
    assert m.reason is Reason.TELEMETRY_INVALID


def test_short_camera_loss_keeps_racing() -> None:
    m = racing()
    assert m.update(ok(2.0, frame_age_s=2.9)) is Command.STREAM
    assert m.phase is Phase.RACE


def test_time_limit() -> None:
    m = racing()
    assert m.update(ok(59.0)) is Command.STREAM
    assert m.update(ok(60.2)) is Command.HOLD
    assert m.reason is Reason.TIME_LIMIT


def test_fault_holds_then_lands_and_exits_3() -> None:
    m = racing()
    assert m.update(ok(2.0, watchdog_tripped=True)) is Command.HOLD
    # still OFFBOARD until the HOLD shows: stream a fresh hover target, never a stale one
    assert m.update(ok(2.1, watchdog_tripped=True)) is Command.STREAM
    assert m.update(ok(2.2, flight_mode=FlightMode.HOLD, watchdog_tripped=True)) is Command.NONE
    assert m.update(ok(4.1, flight_mode=FlightMode.HOLD)) is Command.LAND
    assert m.update(ok(5.0, flight_mode=FlightMode.LAND)) is Command.NONE
    assert m.update(ok(9.0, flight_mode=FlightMode.LAND, armed=False)) is Command.NONE
    assert m.phase is Phase.LANDED and m.reason is Reason.WATCHDOG and m.exit_code == 3


def test_shutdown_lands_with_exit_0() -> None:
    m = racing()
    m.update(ok(2.0, shutdown=True))
    m.update(ok(4.1, flight_mode=FlightMode.HOLD, shutdown=True))
    m.update(ok(9.0, flight_mode=FlightMode.LAND, armed=False, shutdown=True))
    assert m.phase is Phase.LANDED and m.exit_code == 0


def test_hold_command_is_resent_while_offboard_persists() -> None:
    m = racing()
    assert m.update(ok(2.0, shutdown=True)) is Command.HOLD
    assert m.update(ok(2.5, shutdown=True)) is Command.STREAM
    assert m.update(ok(3.6, shutdown=True)) is Command.HOLD


def test_refused_hold_goes_to_landing() -> None:
    m = racing()
    m.update(ok(2.0, shutdown=True))
    m.command_failed(2.3, Command.HOLD, "TIMEOUT")
    assert m.phase is Phase.LANDING
    assert m.update(ok(4.0, flight_mode=FlightMode.OFFBOARD)) is Command.LAND
    assert m.update(ok(4.1, flight_mode=FlightMode.OFFBOARD)) is Command.STREAM


def test_land_is_resent_until_it_shows_and_an_overdue_landing_is_kept_up() -> None:
    m = racing()
    m.update(ok(2.0, course_done=True))
    assert m.update(ok(3.1)) is Command.LAND
    assert m.update(ok(3.5, flight_mode=FlightMode.HOLD)) is Command.NONE
    assert m.update(ok(4.7, flight_mode=FlightMode.HOLD)) is Command.LAND
    # Past the land timeout the program says so, and never walks away from an armed vehicle.
    assert m.update(ok(30.0, flight_mode=FlightMode.LAND)) is Command.NONE
    assert m.overdue and m.phase is Phase.LANDING
    assert m.update(ok(40.0, flight_mode=FlightMode.HOLD)) is Command.LAND


def test_landed_but_still_armed_is_disarmed() -> None:
    m = racing()
    m.update(ok(2.0, course_done=True))
    assert m.update(ok(3.1)) is Command.LAND
    assert m.update(ok(4.0, flight_mode=FlightMode.LAND)) is Command.NONE
    assert m.update(ok(9.0, flight_mode=FlightMode.LAND, on_ground=True)) is Command.NONE  # PX4 may disarm itself
    assert m.update(ok(11.9, flight_mode=FlightMode.LAND, on_ground=True)) is Command.NONE
    assert m.update(ok(12.1, flight_mode=FlightMode.LAND, on_ground=True)) is Command.DISARM
    assert m.update(ok(12.5, flight_mode=FlightMode.LAND, on_ground=True)) is Command.NONE
    assert m.update(ok(13.7, flight_mode=FlightMode.LAND, on_ground=True)) is Command.DISARM  # retried
    assert m.update(ok(14.0, flight_mode=FlightMode.LAND, on_ground=True, armed=False)) is Command.NONE
    assert m.phase is Phase.LANDED and m.exit_code == 0


def test_on_the_ground_in_hold_is_disarmed_too() -> None:
    # A landing that ends in HOLD on the ground (a fence clamp, a LAND that never showed) still disarms.
    m = racing()
    m.update(ok(2.0, shutdown=True))
    m.update(ok(4.1, flight_mode=FlightMode.HOLD))
    assert m.phase is Phase.LANDING
    m.update(ok(5.0, flight_mode=FlightMode.HOLD, on_ground=True))
    assert m.update(ok(8.1, flight_mode=FlightMode.HOLD, on_ground=True)) is Command.DISARM


@pytest.mark.parametrize(("inputs", "reason"), [
    ({"telemetry_stale": "position and velocity frozen for 0.6 s"}, Reason.TELEMETRY_STALE),
    ({"internal_fault": "uds-perception failed: RuntimeError"}, Reason.INTERNAL_FAULT),
    ({"log_failed": True}, Reason.LOG_FAILED),
], ids=["stale-telemetry", "internal-fault", "log-failed"])
def test_new_faults_hold_then_land(inputs: dict[str, object], reason: Reason) -> None:
    m = racing()
    assert m.update(ok(2.0, **inputs)) is Command.HOLD
    assert m.phase is Phase.HOLD and m.reason is reason
    assert m.update(ok(2.1, **inputs)) is Command.STREAM  # still OFFBOARD: a fresh hover target
    assert m.update(ok(4.1, flight_mode=FlightMode.HOLD, **inputs)) is Command.LAND
    assert m.exit_code == 3


def test_pilot_mode_while_landing_is_a_takeover_and_the_app_stays_out() -> None:
    m = racing()
    m.update(ok(2.0, course_done=True))
    m.update(ok(3.1))
    assert m.update(ok(3.5, flight_mode=FlightMode.POSCTL)) is Command.STOP
    assert m.reason is Reason.TAKEOVER
    for t in (4.0, 5.0, 10.0):  # never re-engages, whatever comes next
        assert m.update(ok(t, flight_mode=FlightMode.OFFBOARD)) is Command.NONE


def test_first_cause_is_kept() -> None:
    m = racing()
    m.update(ok(2.0, in_fence=False))
    m.update(ok(2.1, in_fence=False, shutdown=True, battery_pct=10.0, flight_mode=FlightMode.HOLD))
    assert m.reason is Reason.GEOFENCE


def test_link_loss_has_priority_over_everything() -> None:
    m = racing()
    assert m.update(ok(2.0, connected=False, shutdown=True, watchdog_tripped=True, in_fence=False)) is Command.STOP
    assert m.reason is Reason.LINK_LOST


def test_unknown_battery_is_not_low() -> None:
    m = racing()
    assert m.update(ok(2.0, battery_pct=math.nan)) is Command.STREAM
