"""`uds dry-run VIDEO`: the flight's perception and planner switching on a recorded video, no vehicle.

Each frame is read with the camera code the flight uses (`firmware_interface.camera`, every frame handed over,
none dropped) and prepared by the same function (`firmware_interface.camera_geometry.FramePreparer`: any size,
grey or colour, mapped through the camera's geometry to the network's 200×200 RGB camera; the geometry comes
from `--config`'s [camera] table, or is a 90° pinhole). Frame times are the video's own. At the flight's tick
rate (15 Hz on the video's clock) the newest frame goes through the flight's per-tick pipeline
(`app.core.pipeline.Pipeline`: DroNet, CovNet, the gate filter, the switcher, the safe mode), exactly as in
the air.

The vehicle's state comes from `--telemetry CSV` (interpolated at each tick), or, without it, the vehicle
stands at the origin, level, facing north, at rest: the velocity and body-rate features are then zero, and
the switcher sees a hovering drone. The gate priors come from `--course` (with telemetry), or one gate 6 m
ahead: without a course the pipeline keeps its first gate, which is the gate it sees.

Outputs in `--out DIR`: `frames.csv` (one row per frame: `t`, the newest tick's pose `r, theta, psi, phi`,
`var_r, var_theta, var_psi, var_phi`, `var_sum`, the `strategy` that flies, the switcher's pick `chosen`, the
tick's `reason`, the class probabilities `p_<strategy>`, then `frame`, `ticked`, `gate_prob`, `novelty`,
`unfamiliarity`, `contrast` (the frame's block contrast, grey levels; under 1 the frame is blank: no gate)),
`annotated.mp4` (the frame with the gate estimate, the variance bars and the strategy), `timeline.png` (the
variances and the strategy over time) and `summary.json` (also `result.json`, as every command's result).
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from app.core.frames import FloatArray, quat_to_rot, spherical_to_cart
from app.core.pipeline import Pipeline, PipelineConfig, Selector, TickOutput, VehicleState
from app.core.planners import SWITCHER_CLASSES
from app.core.results import Result
from firmware_interface.camera import CameraError, OpenCVCamera
from firmware_interface.camera_geometry import CameraGeometry
from models.runtime.perception import Perception

TICK_HZ = 15.0
AHEAD_PRIOR_M = 6.0
HFOV_RAD = math.radians(90.0)  # the network's camera: a 90° pinhole, 200×200
VIDEO_PX = 400  # the annotated video's side
TELEMETRY_COLUMNS = ("t_s", "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s", "qw", "qx", "qy", "qz",
                     "p_rad_s", "q_rad_s", "r_rad_s")
# The per-frame CSV's columns (the command-line contract): t and the pose in s, m and rad, the variances in
# m² and rad², then what flies and the class probabilities p_<strategy>.
VAR_NAMES = ("var_r", "var_theta", "var_psi", "var_phi")


class DryRunError(ValueError):
    """Bad input to the dry run (a video or telemetry file it cannot read): one line."""


@dataclass(frozen=True)
class DryRunResult(Result):
    video: str
    frames: int
    fps: float  # the video's frame rate, from its own timestamps
    ticks: int
    video_s: float
    wall_s: float
    realtime_factor: float
    native_hw: tuple[int, int]
    telemetry: str | None
    var_sum_mean: float | None
    strategy_share: dict[str, float]  # of the ticks, by what flies
    outputs: dict[str, str]


class Telemetry:
    """A telemetry CSV (`TELEMETRY_COLUMNS`, a header row, times in seconds on the video's clock)."""

    def __init__(self, path: Path) -> None:
        try:
            with path.open(newline="") as fh:
                rows = list(csv.DictReader(fh))
            missing = [c for c in TELEMETRY_COLUMNS if rows and c not in rows[0]]
            if not rows or missing:
                raise DryRunError(f"{path}: telemetry needs a header with {', '.join(TELEMETRY_COLUMNS)}"
                                  + (f" (missing {', '.join(missing)})" if missing else " and rows"))
            self.table = np.array([[float(r[c]) for c in TELEMETRY_COLUMNS] for r in rows], float)
        except (OSError, UnicodeDecodeError) as exc:
            raise DryRunError(f"{path}: cannot read the telemetry ({exc})") from None
        except ValueError as exc:
            if isinstance(exc, DryRunError):
                raise
            raise DryRunError(f"{path}: telemetry values must be numbers ({exc})") from None
        if not np.all(np.isfinite(self.table)) or np.any(np.diff(self.table[:, 0]) <= 0):
            raise DryRunError(f"{path}: telemetry must be finite, with increasing times")

    def at(self, t_s: float) -> VehicleState:
        tt = self.table[:, 0]
        row = np.array([np.interp(t_s, tt, self.table[:, k]) for k in range(self.table.shape[1])])
        q = row[7:11] / max(float(np.linalg.norm(row[7:11])), 1e-9)
        return VehicleState(row[1:4], row[4:7], q, row[11:14])


AT_REST = VehicleState(np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3))


def _open(video: Path, geometry: CameraGeometry) -> OpenCVCamera:
    if not video.is_file():
        raise DryRunError(f"{video}: no such video file")
    cam = OpenCVCamera(str(video), 200, 200, realtime=False, geometry=geometry)
    try:
        cam.open()
    except CameraError as exc:
        raise DryRunError(f"{video}: not a video OpenCV can read ({exc})") from None
    return cam


def _row(t_s: float, seq: int, ticked: bool, out: TickOutput | None) -> dict[str, Any]:
    est = None if out is None else out.estimate
    pose = est.pose if est is not None else (math.nan,) * 4
    var = est.var if est is not None and est.var is not None else (math.nan,) * 4
    probs = out.probs if out is not None and out.probs is not None else [math.nan] * len(SWITCHER_CLASSES)
    row: dict[str, Any] = {"t": round(t_s, 4), "r": pose[0], "theta": pose[1], "psi": pose[2], "phi": pose[3]}
    row.update(dict(zip(VAR_NAMES, var, strict=True)))
    row["var_sum"] = float(sum(var))
    row["strategy"] = "" if out is None else out.strategy.value
    row["chosen"] = "" if out is None or out.chosen is None else out.chosen.value
    row["reason"] = "" if out is None else out.reason.value
    row.update({f"p_{c.value}": float(p) for c, p in zip(SWITCHER_CLASSES, probs, strict=True)})
    row.update({"frame": seq, "ticked": int(ticked), "gate_prob": None if est is None else round(est.gate_prob, 4),
                "novelty": None if est is None or est.novelty is None else round(est.novelty, 4),
                "unfamiliarity": None if est is None or est.unfamiliarity is None else round(est.unfamiliarity, 4),
                "contrast": None if est is None or est.contrast is None else round(est.contrast, 2)})
    return row


def _annotate(image_rgb: np.ndarray, out: TickOutput | None) -> np.ndarray:
    big = cv2.resize(cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR), (VIDEO_PX, VIDEO_PX),
                     interpolation=cv2.INTER_NEAREST)
    est = None if out is None else out.estimate
    f = (VIDEO_PX / 2) / math.tan(HFOV_RAD / 2)
    if est is not None and est.gate_visible:
        x, y, z = spherical_to_cart(*est.pose[:3])  # body FRD: the camera looks along x
        if x > 0.1:
            u, v = int(VIDEO_PX / 2 + f * y / x), int(VIDEO_PX / 2 + f * z / x)
            radius = int(max(4.0, f * 0.8 / x))  # a 1.6 m gate
            cv2.circle(big, (u, v), radius, (0, 255, 0), 2)
            cv2.drawMarker(big, (u, v), (0, 255, 0), cv2.MARKER_CROSS, 12, 2)
    if est is not None and est.var is not None:
        for k, (name, value) in enumerate(zip(("r", "th", "ps", "ph"), est.var, strict=True)):
            # log scale: 1e-4 → empty, 1e1 → full
            frac = float(np.clip((math.log10(max(value, 1e-12)) + 4.0) / 5.0, 0.0, 1.0))
            y0 = VIDEO_PX - 20 - 18 * k
            cv2.rectangle(big, (50, y0 - 12), (50 + int(150 * frac), y0), (0, 200, 255), -1)
            cv2.putText(big, name, (10, y0), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1)
    label = "warming up" if out is None else f"{out.strategy.value} ({out.reason.value})"
    cv2.putText(big, label, (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2)
    return big


def dry_run(video: Path, out_dir: Path, perception: Perception, selector: Selector,
            telemetry: Path | None = None, course_priors: list[tuple[FloatArray, float]] | None = None,
            progress: bool = True, plot: bool = True, geometry: CameraGeometry | None = None) -> DryRunResult:
    """Run the flight's per-tick pipeline over `video` (filmed by a camera of `geometry`) and write the
    outputs to `out_dir`."""
    from tqdm import tqdm

    tel = Telemetry(telemetry) if telemetry is not None else None
    cam = _open(video, geometry or CameraGeometry())
    out_dir.mkdir(parents=True, exist_ok=True)
    start = tel.at(float(tel.table[0, 0])) if tel is not None else AT_REST
    fwd = quat_to_rot(start.quat_wxyz)[:, 0]
    yaw = math.atan2(float(fwd[1]), float(fwd[0]))  # one gate ahead, facing the way the vehicle faces
    ahead = np.array([math.cos(yaw), math.sin(yaw), 0.0]) * AHEAD_PRIOR_M
    priors = course_priors or [(np.asarray(start.pos_ned_m, float) + ahead, yaw)]
    perception.reset()
    pipe = Pipeline(perception, selector, priors, PipelineConfig())
    probe = cv2.VideoCapture(str(video))
    n_total = int(probe.get(cv2.CAP_PROP_FRAME_COUNT)) or None  # for the progress bar only
    fps_in = float(probe.get(cv2.CAP_PROP_FPS))
    probe.release()
    csv_path, mp4_path = out_dir / "frames.csv", out_dir / "annotated.mp4"
    writer = cv2.VideoWriter(str(mp4_path), cv2.VideoWriter.fourcc(*"mp4v"),
                             fps_in if math.isfinite(fps_in) and fps_in > 0 else 30.0, (VIDEO_PX, VIDEO_PX))
    rows: list[dict[str, Any]] = []
    out: TickOutput | None = None
    next_tick, ticks, native = 0.0, 0, (0, 0)
    t0 = time.perf_counter()
    bar = tqdm(total=n_total, unit="frame", desc="dry-run", disable=not progress)
    try:
        while True:
            frame = cam.wait_latest(5.0)
            if frame is None:
                break
            t_s = frame.source_t_s if frame.source_t_s is not None else frame.seq / 30.0
            native = frame.native_hw or native
            ticked = t_s >= next_tick - 1e-9
            if ticked:
                out = pipe.tick(t_s, frame.image_rgb, tel.at(t_s) if tel is not None else AT_REST)
                ticks += 1
                next_tick = max(next_tick + 1.0 / TICK_HZ, t_s)
            rows.append(_row(t_s, frame.seq, ticked, out))
            writer.write(_annotate(frame.image_rgb, out))
            bar.update(1)
    finally:
        bar.close()
        cam.close()
        writer.release()
    wall = time.perf_counter() - t0
    if not rows:
        raise DryRunError(f"{video}: no frame could be read")
    with csv_path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    outputs = {"csv": str(csv_path), "video": str(mp4_path)}
    if plot:
        from app.field.plots import dry_run_timeline

        outputs["timeline"] = str(dry_run_timeline(rows, out_dir / "timeline.png", str(video)))
    ticked_rows = [r for r in rows if r["ticked"]]
    var_sums = [r["var_sum"] for r in ticked_rows if math.isfinite(r["var_sum"])]
    share: dict[str, float] = {}
    for r in ticked_rows:
        share[r["strategy"]] = share.get(r["strategy"], 0.0) + 1.0 / len(ticked_rows)
    span = float(rows[-1]["t"] - rows[0]["t"])
    fps = (len(rows) - 1) / span if span > 0 else 30.0
    video_s = span + 1.0 / fps
    result = DryRunResult(str(video), len(rows), round(fps, 3), ticks, round(video_s, 3), round(wall, 2),
                          round(video_s / max(wall, 1e-9), 2), native,
                          None if telemetry is None else str(telemetry),
                          round(float(np.mean(var_sums)), 5) if var_sums else None,
                          {k: round(v, 4) for k, v in sorted(share.items())}, outputs)
    (out_dir / "summary.json").write_text(json.dumps(result.to_json(), indent=2) + "\n")
    return result
