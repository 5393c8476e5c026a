"""The one place that chooses implementations from the configuration and puts a flight together.

`uds fly` (the drone, or `uds sitl` on loopback), `uds sim --transport mavlink` and the lock-step race
all build their pipeline, selector, limits, mission rules and the shell's settings here, so they fly the
same program. The configuration's defaults (`app.flight.config`) are the only defaults: the parts built here take
every configured value explicitly.
"""

from __future__ import annotations

import math
from dataclasses import asdict
from pathlib import Path

import numpy as np

from app.core.freshness import FreshnessRules
from app.core.mission import MissionRules
from app.core.pipeline import FixedSelector, Pipeline, PipelineConfig, Selector
from app.core.planners import Strategy
from app.core.safety import Fence, GeofenceKind, Limits, box_fence, course_fence, cylinder_fence
from app.flight.config import ConfigError, FlyConfig, GeofenceConfig, SafetyConfig
from app.flight.course import Course
from app.flight.flight_core import FlightCore
from app.flight.flight_log import FlightLog
from app.flight.preflight import fence_problems
from app.flight.program import FlightSettings
from app.flight.signals import StartTrigger
from models.runtime.perception import Perception


def make_selector(planner: str, switcher_path: str | Path | None = None) -> Selector:
    """A fixed strategy, `uds` (the switcher MLP, per tick), `uds-dwell` (the same, each choice held for a
    minimum dwell), `uds-hyst` (the same, changing only for a clear margin) or `threshold` (the σ²_sum rule
    stored with it)."""
    if planner == "uds-dwell":
        from app.core.switching import DwellSelector

        return DwellSelector(make_selector("uds", switcher_path), name="uds-dwell")
    if planner == "uds-hyst":
        from app.core.switching import HysteresisSelector

        return HysteresisSelector(make_selector("uds", switcher_path), name="uds-hyst")
    if planner in ("uds", "threshold"):
        from models.runtime.switcher import SwitcherSelector, ThresholdSelector, default_switcher_path, load_switcher

        weights, ckpt = load_switcher(switcher_path or default_switcher_path())
        if planner == "uds":
            return SwitcherSelector(weights)
        th = ckpt.get("threshold")
        if not isinstance(th, dict):
            raise ValueError(f"{switcher_path or default_switcher_path()}: holds no threshold rule")
        a, b, c = (Strategy(n) for n in th["strategies"])
        return ThresholdSelector((float(th["thresholds"][0]), float(th["thresholds"][1])), (a, b, c))
    try:
        return FixedSelector(Strategy(planner))
    except ValueError:
        raise ValueError(f"planner {planner!r}: not a strategy, uds or threshold") from None


def load_models(cfg: FlyConfig) -> tuple[Perception, Selector]:
    """Perception and the selector from `[models]` / `[planner]` (an empty weights folder: the shipped one)."""
    from models.runtime.perception import load_perception

    weights = cfg.models.weights or None
    perception = load_perception(cfg.models.backend, threads=cfg.models.threads, weights_dir=weights,
                                 provider=cfg.models.provider, provider_fallback=cfg.models.provider_fallback)
    switcher: str | Path | None = cfg.models.switcher or None
    if switcher is None and weights is not None:
        switcher = Path(weights) / "switcher.npz"
    return perception, make_selector(cfg.planner.name, switcher)


def fence_for(cfg: GeofenceConfig, course: Course) -> Fence:
    if cfg.kind is GeofenceKind.BOX:
        return box_fence(cfg.north_m, cfg.east_m, cfg.alt_max_m)
    if cfg.kind is GeofenceKind.CYLINDER:
        return cylinder_fence(cfg.radius_m, cfg.alt_max_m)
    pts = np.array([g.pos for g in course.gates] + [course.start.pos])
    return course_fence(pts, cfg.margin_m)


def check_fence(cfg: FlyConfig, course: Course) -> None:
    """ConfigError (one line) when the configured geofence cannot hold the course: nothing is armed then."""
    problems = fence_problems(fence_for(cfg.safety.geofence, course), course.start.pos,
                              [(g.pos, float(g.yaw_rad)) for g in course.gates], PipelineConfig().confirm_beyond_m)
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise ConfigError(f"safety.geofence ({cfg.safety.geofence.kind}) cannot hold the course: "
                          f"{problems[0]}{more}")


def freshness_rules(cfg: SafetyConfig) -> FreshnessRules:
    return FreshnessRules(frozen_s=cfg.telemetry_frozen_s, max_age_s=cfg.telemetry_max_age_s)


def limits_for(cfg: SafetyConfig, course: Course) -> Limits:
    return Limits(fence_for(cfg.geofence, course), cfg.max_speed_m_s, math.radians(cfg.max_tilt_deg))


def mission_rules(cfg: FlyConfig) -> MissionRules:
    m, s = cfg.mission, cfg.safety
    return MissionRules(climb_timeout_s=m.climb_timeout_s, time_limit_s=m.time_limit_s,
                        finish_hover_s=m.finish_hover_s, land_timeout_s=m.land_timeout_s,
                        hold_before_land_s=s.hold_before_land_s, link_loss_s=s.link_loss_s,
                        land_after_loss_s=s.land_after_loss_s, battery_land_pct=s.battery_land_pct,
                        disarm_after_s=m.disarm_after_s)


def flight_settings(cfg: FlyConfig) -> FlightSettings:
    link, s = cfg.link, cfg.safety
    return FlightSettings(link_url=link.url, connect_timeout_s=link.connect_timeout_s,
                          health_timeout_s=link.health_timeout_s, command_timeout_s=link.command_timeout_s,
                          start_trigger=StartTrigger.parse(cfg.mission.start),
                          setpoint_hz=cfg.planner.setpoint_hz,
                          tick_hz=cfg.planner.tick_hz, camera_fps=cfg.camera.fps, watchdog_s=s.watchdog_s,
                          px4_offboard_loss_max_s=s.px4_offboard_loss_max_s,
                          link_latency_max_s=s.link_latency_max_s,
                          config_record=asdict(cfg))


def build_core(cfg: FlyConfig, course: Course, perception: Perception, selector: Selector, log: FlightLog,
               priors: list[tuple[np.ndarray, float]] | None = None) -> FlightCore:
    """The flight core for one flight. `priors` replaces the course file's gate positions (the simulator
    passes the organisers' approximate positions, perturbed from the truth)."""
    gates = priors if priors is not None else \
        [(g.pos, float(g.yaw_rad)) for g in course.gates] * cfg.course.laps  # laps: the gates again, in order
    perception.reset()
    pipe = Pipeline(perception, selector, gates, PipelineConfig(use_filter=cfg.planner.use_filter,
                                                                unfamiliar_nu=cfg.planner.unfamiliar_nu,
                                                                max_var_sum=cfg.planner.max_var_sum))
    return FlightCore(pipe, mission_rules(cfg), limits_for(cfg.safety, course), log,
                      camera_loss_s=cfg.safety.camera_loss_s, freshness=freshness_rules(cfg.safety),
                      abort_switch=StartTrigger.parse(cfg.mission.start))
