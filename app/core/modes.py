"""The autopilot's flight modes and landed states, as every implementation reports them (the MAVSDK link, the
lock-step simulator, the fake PX4), and the modes that mean a pilot flies the vehicle."""

from __future__ import annotations

from enum import Enum


class NamedEnum(str, Enum):
    """A str enum that prints as its value, so a message says "POSCTL", not "FlightMode.POSCTL"."""

    def __str__(self) -> str:
        return str(self.value)


class FlightMode(NamedEnum):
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

    @classmethod
    def named(cls, name: str) -> FlightMode:
        return cls.__members__.get(name, cls.UNKNOWN)


class LandedState(NamedEnum):
    ON_GROUND = "ON_GROUND"
    TAKING_OFF = "TAKING_OFF"
    IN_AIR = "IN_AIR"
    LANDING = "LANDING"
    UNKNOWN = "UNKNOWN"

    @classmethod
    def named(cls, name: str) -> LandedState:
        return cls.__members__.get(name, cls.UNKNOWN)


# Modes the program never asks for: seeing one means a pilot (or PX4 itself) took the vehicle.
PILOT_MODES = frozenset({FlightMode.MANUAL, FlightMode.POSCTL, FlightMode.ALTCTL, FlightMode.STABILIZED,
                         FlightMode.ACRO, FlightMode.RTL, FlightMode.MISSION, FlightMode.TAKEOFF})
