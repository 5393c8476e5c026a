"""`uds replay REC`: re-run every perception tick of a recording through the flight's per-tick core.

The recording (`--record`: `app.flight.recorder`) holds, per tick, the tick's time, the mission phase, the
frame it used (lossless) and the telemetry it read. Replay builds the same core from the recorded config,
gate priors and models, feeds it those inputs on the recorded clock, and compares what it decides with the
flight log's tick records: the strategy that flies, the switcher's pick, the target gate, the tick's
reason, and the pose estimate. A recording replayed by the version that made it differs nowhere; a new
model or planner shows, tick by tick, where it would have decided otherwise.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.core.mission import Phase
from app.core.modes import FlightMode, LandedState
from app.core.pipeline import Pipeline, PipelineConfig
from app.core.results import Result
from app.core.safety import Fence, Limits
from app.flight.assemble import freshness_rules, load_models, make_selector, mission_rules
from app.flight.config import ConfigError, parse_config
from app.flight.flight_core import FlightCore
from app.flight.flight_log import FlightLog, read_log
from app.flight.recorder import RECORDING_FORMAT, RECORDING_VERSION, read_frame
from firmware_interface.protocol import VehicleTelemetry

COMPARED = ("strategy", "chosen", "target_gate", "reason")
SHOWN_DIFFERENCES = 20


class ReplayError(ValueError):
    """A recording that cannot be replayed: one line."""


@dataclass(frozen=True)
class ReplayResult(Result):
    recording: str
    log: str
    ticks: int  # recorded ticks
    decisions: int  # ticks that ran the pipeline, in the log and in the replay
    decisions_differing: int  # decisions where any of COMPARED differs
    max_pose_diff: float | None  # the largest |Δ| over the pose estimates (m and rad)
    frames_missing: int  # ticks whose frame the recording dropped (replayed without it)
    differences: tuple[dict[str, Any], ...]  # the first few: time, field, logged, replayed


def telemetry_from_record(rec: dict[str, Any]) -> VehicleTelemetry:
    """A recorded telemetry record (`app.flight.recorder.telemetry_record`) back as VehicleTelemetry."""
    def num(v: Any) -> float:
        return math.nan if v is None else float(v)

    def vec(v: list[Any]) -> np.ndarray:
        return np.array([num(x) for x in v], float)

    return VehicleTelemetry(
        num(rec["t_s"]), vec(rec["pos_ned_m"]), vec(rec["vel_ned_m_s"]), vec(rec["quat_wxyz"]),
        vec(rec["omega_body_rad_s"]), bool(rec["armed"]), FlightMode.named(rec["flight_mode"]),
        LandedState.named(rec["landed_state"]), bool(rec["in_air"]), bool(rec["connected"]), num(rec["battery_pct"]),
        num(rec["autopilot_t_s"]), num(rec["clock_offset_s"]), num(rec["link_rtt_s"]),
        tuple(int(x) for x in rec.get("rc_us") or ()), num(rec.get("rc_t_s")))


def load_recording(folder: Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """A recording's meta.json and its tick records; ReplayError (one line) otherwise."""
    try:
        meta = json.loads((folder / "meta.json").read_text())
    except FileNotFoundError:
        raise ReplayError(f"{folder}: not a recording (no meta.json); record with --record") from None
    except (OSError, ValueError) as exc:
        raise ReplayError(f"{folder}/meta.json: unreadable ({exc})") from None
    if meta.get("format") != RECORDING_FORMAT or meta.get("version") != RECORDING_VERSION:
        raise ReplayError(f"{folder}: recording format {meta.get('format')!r} v{meta.get('version')}, this UDS "
                          f"replays {RECORDING_FORMAT} v{RECORDING_VERSION}")
    try:
        with (folder / "ticks.jsonl").open() as fh:
            ticks = [json.loads(line) for line in fh if line.strip()]
    except (OSError, ValueError) as exc:
        raise ReplayError(f"{folder}/ticks.jsonl: unreadable ({exc})") from None
    return meta, ticks


def _close(a: Any, b: Any) -> float:
    if a is None or b is None:
        return 0.0 if a is b else math.inf
    return float(np.max(np.abs(np.asarray(a, float) - np.asarray(b, float))))


def replay(folder: Path, log_path: Path | None = None, weights: str | None = None, switcher: str | None = None,
           ticks_csv: Path | None = None) -> ReplayResult:
    """Replay `folder` against its flight log (meta.json's, or `log_path`); `weights` replaces the models,
    `switcher` the switcher file (what another switcher would have chosen). `ticks_csv`: write one row per
    decision there (time, then each compared field as logged and as replayed)."""
    meta, ticks = load_recording(folder)
    log_file = Path(log_path or meta.get("log") or folder.with_suffix(".jsonl"))
    if not log_file.is_file():
        raise ReplayError(f"{log_file}: the recording's flight log is missing (give it with --log)")
    try:
        cfg = parse_config(meta["config"])
    except (ConfigError, KeyError) as exc:
        raise ReplayError(f"{folder}/meta.json: its config does not load ({exc})") from None
    if weights is not None:
        from dataclasses import replace

        cfg = replace(cfg, models=replace(cfg.models, weights=weights))
    perception, selector = load_models(cfg)
    planner = str(meta.get("planner") or cfg.planner.name)
    if switcher is not None:
        selector = make_selector(planner if planner in ("uds-dwell", "uds-hyst", "threshold") else "uds", switcher)
    elif meta.get("switcher") and weights is None:
        selector = make_selector(planner, meta["switcher"])
    priors = [(np.asarray(p, float), float(y)) for p, y in meta["priors"]]
    log = FlightLog(None, keep=True)
    inf3 = (math.inf, math.inf, math.inf)
    core = FlightCore(Pipeline(perception, selector, priors, PipelineConfig(use_filter=cfg.planner.use_filter)),
                      mission_rules(cfg), Limits(Fence((-math.inf,) * 3, inf3), math.inf, math.pi / 2), log,
                      camera_loss_s=cfg.safety.camera_loss_s, freshness=freshness_rules(cfg.safety))
    missing = 0
    for rec in ticks:
        core.mission.phase = Phase(rec["phase"])  # the phase the flight was in: the 50 Hz machine is not replayed
        seq = rec["frame_seq"]
        image = None
        if seq is not None:
            image = read_frame(folder, int(seq))
            missing += image is None
        hw = rec["native_hw"]
        core.perception_tick(float(rec["t_s"]), image, math.nan if rec["frame_t_s"] is None else rec["frame_t_s"],
                             -1 if seq is None else int(seq), telemetry_from_record(rec["telemetry"]),
                             None if hw is None else (int(hw[0]), int(hw[1])))
    logged = [r for r in read_log(log_file) if r["kind"] == "tick"]
    replayed = [r for r in log.records if r["kind"] == "tick"]
    diffs: list[dict[str, Any]] = []
    differing, worst = 0, 0.0
    for a, b in zip(logged, replayed, strict=False):
        bad = [k for k in COMPARED if a.get(k) != b.get(k)]
        worst = max(worst, _close(a.get("pose"), b.get("pose")))
        if bad:
            differing += 1
            if len(diffs) < SHOWN_DIFFERENCES:
                diffs.append({"t_s": a["t_s"], **{k: {"logged": a.get(k), "replayed": b.get(k)} for k in bad}})
    if len(logged) != len(replayed):
        differing += abs(len(logged) - len(replayed))
        diffs.append({"decisions": {"logged": len(logged), "replayed": len(replayed)}})
    if ticks_csv is not None:
        import csv

        ticks_csv.parent.mkdir(parents=True, exist_ok=True)
        with ticks_csv.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["t", *(f"{k}_{side}" for k in COMPARED for side in ("logged", "replayed")), "same"])
            for a, b in zip(logged, replayed, strict=False):
                w.writerow([a["t_s"], *(x for k in COMPARED for x in (a.get(k), b.get(k))),
                            int(all(a.get(k) == b.get(k) for k in COMPARED))])
    return ReplayResult(str(folder), str(log_file), len(ticks), min(len(logged), len(replayed)), differing,
                        None if not logged else worst, missing, tuple(diffs))
