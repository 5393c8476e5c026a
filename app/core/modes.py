"""The autopilot's flight modes and landed states, as every implementation reports them (the MAVSDK link, the
lock-step simulator, the fake PX4), and the modes that mean a pilot flies the vehicle."""

from __future__ import annotations

from enum import Enum
from typing import TypeVar

_R = TypeVar("_R", bound="Reported")


class NamedEnum(str, Enum):
    """A str enum that prints as its value, so a message says "POSCTL", not "FlightMode.POSCTL"."""

    def __str__(self) -> str:
        return str(self.value)


class Reported(NamedEnum):
    """A state an autopilot reports by name: a name the enum does not know reads as its UNKNOWN member."""

    @classmethod
    def named(cls: type[_R], name: str) -> _R:
        return cls.__members__.get(name, cls.__members__["UNKNOWN"])


class FlightMode(Reported):
    """PX4's flight modes as every autopilot implementation reports them (a mode it does not name: UNKNOWN)."""

    MANUAL = "MANUAL"
    HOLD = "HOLD"
    TAKEOFF = "TAKEOFF"
    LAND = "LAND"
    RTL = "RTL"
    OFFBOARD = "OFFBOARD"
    MISSION = "MISSION"
    POSCTL = "POSCTL"
    ALTCTL = "ALTCTL"
    STABILIZED = "STABILIZED"
    ACRO = "ACRO"
    READY = "READY"
    UNKNOWN = "UNKNOWN"


class LandedState(Reported):
    ON_GROUND = "ON_GROUND"
    TAKING_OFF = "TAKING_OFF"
    IN_AIR = "IN_AIR"
    LANDING = "LANDING"
    UNKNOWN = "UNKNOWN"


# Modes the program never asks for: seeing one means a pilot (or PX4 itself) took the vehicle.
PILOT_MODES = frozenset({FlightMode.MANUAL, FlightMode.POSCTL, FlightMode.ALTCTL, FlightMode.STABILIZED,
                         FlightMode.ACRO, FlightMode.RTL, FlightMode.MISSION, FlightMode.TAKEOFF})
