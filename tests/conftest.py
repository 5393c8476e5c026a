"""Shared test settings: hypothesis runs derandomised, so every run checks the same cases."""

from hypothesis import HealthCheck, settings

settings.register_profile("uds", derandomize=True, database=None, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("uds")
