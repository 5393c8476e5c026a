"""Shared test settings: hypothesis runs derandomised, so every run checks the same cases."""

from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile("uds", derandomize=True, database=None, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("uds")


@pytest.fixture(scope="session")
def recorded_flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One lock-step race flown by UDS with `uds sim --record DIR`: DIR/flight.jsonl and DIR/flight.rec
    (shared by the replay and the flight-log tests)."""
    from app.cli import main

    out = tmp_path_factory.mktemp("recorded")
    assert main(["sim", "--planner", "uds", "--transport", "lockstep", "--track", "paper", "--seed", "1000000",
                 "--noise", "paper", "--record", str(out), "--quiet"]) == 0
    return out
